"""A networked cloud repository on Redis, for agents running as separate OS processes.

Same protocol as :class:`planner.cloud.repository.InMemoryRepository` (one access = upload this
agent's contributions, floor every estimate at 0, download the estimates), so the
inspection controllers do not know which one they talk to.

Storage per mission ``ID`` (several missions share one server), all under the prefix
``inspection:{ID}:``:

- ``est``       the ``M`` estimates as ONE binary string of little-endian float64;
- ``accesses``  a list of access records ``"t agent uploaded remaining"``;
- ``meta``      a hash with ``n_landmarks`` and ``created``;
- ``poses:{I}`` a stream of pose samples published by agent I (see :meth:`publish_pose`);
- ``events``    ONE stream per mission, in service order, of what the agent processes did:
  their pose batches (:meth:`publish_event`, see :mod:`planner.distributed.agent`) and every access
  (written by the access script itself, with the estimates right after it). Because Redis
  orders the stream, an observer replaying it sees each access after the poses whose
  coverage it uploads, which is what checking "true error <= every estimate" needs;
- ``status``    a hash agent id -> JSON status (heartbeat, mode, pid), :meth:`set_status`;
- ``progress``  progress events an observer re-publishes for the API/viewer (optional);
- ``stop``      present when the mission was asked to stop (:meth:`request_stop`).

One access is a single Lua script, so Redis runs it atomically: no lost update however
many processes access at once, and no retry loop. Lua numbers are IEEE doubles, so the
update ``max(0, e - c)`` is bit-for-bit the in-memory one.
"""

from __future__ import annotations

import json
import time
from urllib.parse import urlparse

import numpy as np

from planner.cloud.repository import CloudAccess, CloudError, _check_contributions

__all__ = ["RedisRepository"]

# KEYS[1] = est, KEYS[2] = accesses, KEYS[3] = events stream;
# ARGV[1] = contributions blob, ARGV[2] = t, ARGV[3] = agent.
_ACCESS_LUA = """
local est = redis.call('GET', KEYS[1])
if not est then return redis.error_reply('mission not initialised') end
local c = ARGV[1]
if #c ~= #est then return redis.error_reply('contributions length mismatch') end
local n = #est / 8
local out = {}
local uploaded, remaining = 0.0, 0.0
for k = 0, n - 1 do
  local pos = 8 * k + 1
  local e = struct.unpack('<d', est, pos)
  local ck = struct.unpack('<d', c, pos)
  local v = e - ck
  if v < 0 then v = 0.0 end
  uploaded = uploaded + ck
  remaining = remaining + v
  out[k + 1] = struct.pack('<d', v)
end
local blob = table.concat(out)
redis.call('SET', KEYS[1], blob)
redis.call('RPUSH', KEYS[2], ARGV[2] .. ' ' .. ARGV[3] .. ' ' .. string.format('%.17g', uploaded)
           .. ' ' .. string.format('%.17g', remaining))
if KEYS[3] then
  redis.call('XADD', KEYS[3], '*', 'kind', 'access', 'agent', ARGV[3], 't', ARGV[2],
             'uploaded', string.format('%.17g', uploaded), 'remaining', string.format('%.17g', remaining),
             'est', blob)
end
return blob
"""


def _decode(blob: bytes) -> np.ndarray:
    return np.frombuffer(blob, dtype="<f8").astype(np.float64)


class RedisRepository:
    """Chapter 7 repository of one mission on a Redis server.

    ``url``: ``redis://HOST:PORT/DB``. Create the mission once with :meth:`create` (the
    initial estimates, ``C*`` per landmark); every agent process then opens it with
    ``RedisRepository(url, mission)``.
    """

    def __init__(self, url: str, mission: str, *, client=None):
        import redis

        parsed = urlparse(url)
        if parsed.scheme not in ("redis", "rediss", "unix"):
            raise CloudError(f"repository: expected a redis:// URL, got {url!r}")
        if not mission or any(ch in mission for ch in " \t\n{}"):
            raise CloudError(f"mission: invalid mission id {mission!r}")
        self.url = url
        self.mission = mission
        self._redis = client or redis.Redis.from_url(url)
        self._prefix = f"inspection:{mission}:"
        self._script = self._redis.register_script(_ACCESS_LUA)
        n = self._redis.hget(self._key("meta"), "n_landmarks")
        self.n_landmarks = int(n) if n is not None else 0

    def _key(self, name: str) -> str:
        return self._prefix + name

    @classmethod
    def create(cls, url: str, mission: str, initial: np.ndarray, *, overwrite: bool = False) -> "RedisRepository":
        """Initialise mission ``mission`` with estimates ``initial: (M,)`` and open it.

        Refuses to overwrite an existing mission unless ``overwrite``.
        """
        import redis

        est = np.asarray(initial, dtype="<f8").reshape(-1)
        if not np.all(np.isfinite(est)) or np.any(est < 0):
            raise CloudError("initial: estimates must be finite and >= 0")
        client = redis.Redis.from_url(url)
        prefix = f"inspection:{mission}:"
        if not overwrite and client.exists(prefix + "est"):
            raise CloudError(f"mission {mission!r} already exists on {url}")
        keys = [k for k in client.scan_iter(match=prefix + "*")]
        pipe = client.pipeline(transaction=True)
        if keys:
            pipe.delete(*keys)
        pipe.set(prefix + "est", est.tobytes())
        pipe.hset(prefix + "meta", mapping={"n_landmarks": len(est), "created": time.time()})
        pipe.execute()
        return cls(url, mission, client=client)

    # ---------------------------------------------------------------- protocol

    def access(self, agent_id: int, contributions: np.ndarray, t: float) -> np.ndarray:
        c = _check_contributions(contributions, self.n_landmarks)
        import redis

        try:
            blob = self._script(
                keys=[self._key("est"), self._key("accesses"), self._key("events")],
                args=[c.astype("<f8").tobytes(), repr(float(t)), int(agent_id)],
            )
        except redis.ResponseError as exc:
            raise CloudError(f"repository: {exc}") from None
        return _decode(blob)

    def estimates(self) -> np.ndarray:
        blob = self._redis.get(self._key("est"))
        if blob is None:
            raise CloudError(f"mission {self.mission!r} does not exist")
        return _decode(blob)

    def total(self) -> float:
        return float(self.estimates().sum())

    @property
    def access_log(self) -> list[CloudAccess]:
        rows = self._redis.lrange(self._key("accesses"), 0, -1)
        log = []
        for row in rows:
            t, agent, uploaded, remaining = row.decode().split()
            log.append(CloudAccess(t=float(t), agent=int(agent), uploaded=float(uploaded), remaining=float(remaining)))
        return log

    # ---------------------------------------------------------------- poses

    def publish_pose(self, agent_id: int, sample: dict) -> None:
        """Append one pose sample (``{"t", "p", "n", "mode", ...}``, JSON-serialisable)
        to agent ``agent_id``'s stream."""
        self._redis.xadd(self._key(f"poses:{int(agent_id)}"), {"s": json.dumps(sample)})

    def read_poses(self, agent_id: int, *, after: str = "0-0", count: int | None = None) -> list[tuple[str, dict]]:
        """Pose samples of ``agent_id`` published after stream id ``after``: ``[(id, sample)]``."""
        entries = self._redis.xrange(
            self._key(f"poses:{int(agent_id)}"), min=f"({after}" if after != "0-0" else "-", count=count
        )
        return [(eid.decode(), json.loads(fields[b"s"])) for eid, fields in entries]

    def publish_event(self, kind: str, agent_id: int, fields: dict) -> str:
        """Append an entry ``{"kind": kind, "agent": agent_id, **fields}`` (values: str,
        bytes or numbers) to the mission's event stream; returns its stream id."""
        entry = {"kind": kind, "agent": int(agent_id), **fields}
        return self._redis.xadd(self._key("events"), entry).decode()

    def read_events(
        self, *, after: str = "0-0", count: int = 500, block_ms: int | None = None
    ) -> list[tuple[str, dict]]:
        """Entries of the event stream after stream id ``after``, oldest first:
        ``[(id, {field: bytes})]`` (field names decoded). ``block_ms`` waits that long for
        new entries when there are none."""
        if block_ms is None:
            entries = self._redis.xrange(self._key("events"), min=f"({after}" if after != "0-0" else "-", count=count)
        else:
            reply = self._redis.xread({self._key("events"): after}, count=count, block=block_ms)
            entries = reply[0][1] if reply else []
        return [(eid.decode(), {k.decode(): v for k, v in fields.items()}) for eid, fields in entries]

    def publish_progress(self, payload: str, *, kind: str = "progress", maxlen: int = 10_000) -> str:
        """Append one JSON event to the mission's ``progress`` stream (capped at about
        ``maxlen`` entries) for a relay to server-sent events: ``kind`` ``progress``
        (planner.plan payload) or ``end`` (the last one, with the outcome)."""
        return self._redis.xadd(
            self._key("progress"), {"kind": kind, "data": payload}, maxlen=maxlen, approximate=True
        ).decode()

    def read_progress(self, *, after: str = "0-0", count: int = 200) -> list[tuple[str, str, str]]:
        """Entries of the ``progress`` stream after stream id ``after``: ``[(id, kind, json)]``."""
        entries = self._redis.xrange(self._key("progress"), min=f"({after}" if after != "0-0" else "-", count=count)
        return [(eid.decode(), f[b"kind"].decode(), f[b"data"].decode()) for eid, f in entries]

    def exists(self) -> bool:
        """The mission has been created on the server."""
        return bool(self._redis.exists(self._key("est")))

    def request_stop(self) -> None:
        """Ask every agent process of this mission to stop (they poll it)."""
        self._redis.set(self._key("stop"), b"1")

    def stop_requested(self) -> bool:
        return bool(self._redis.exists(self._key("stop")))

    def meta(self) -> dict[str, str]:
        """The mission's meta hash (``n_landmarks``, ``created``, and what :meth:`set_meta` added)."""
        return {k.decode(): v.decode() for k, v in self._redis.hgetall(self._key("meta")).items()}

    def set_meta(self, **fields) -> None:
        self._redis.hset(self._key("meta"), mapping={k: str(v) for k, v in fields.items()})

    def set_status(self, agent_id: int, status: dict) -> None:
        """Record an agent's status (mode, finished, pid, ...) in the mission's status hash."""
        self._redis.hset(self._key("status"), str(int(agent_id)), json.dumps(status))

    def statuses(self) -> dict[int, dict]:
        raw = self._redis.hgetall(self._key("status"))
        return {int(k): json.loads(v) for k, v in raw.items()}

    def delete(self) -> None:
        """Remove every key of this mission."""
        keys = list(self._redis.scan_iter(match=self._prefix + "*"))
        if keys:
            self._redis.delete(*keys)
