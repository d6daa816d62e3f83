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
- ``stop``      present when the mission was asked to stop (:meth:`request_stop`);
- ``seq``       a hash agent id -> number of that agent's sequenced accesses applied (see below).

One access is a single Lua script, so Redis runs it atomically: no lost update however
many processes access at once, and no retry loop. Lua numbers are IEEE doubles, so the
update ``max(0, e - c)`` is bit-for-bit the in-memory one.

Faults. Every client is made by :func:`connect` with explicit socket timeouts, a health check
and one quick retry, so a black-holed server costs a bounded time per call and never a hang;
a call that cannot reach the server raises :class:`RepositoryUnavailable` (the caller decides
whether to wait: agents keep flying, observers wait). A *sequenced* access
(``access(..., seq=n + 1)``, the agent's n+1-th) is idempotent -- retried after a lost reply it
is applied once -- and tells a rolled-back server apart: when the server holds fewer of the
agent's accesses than the agent had acknowledged (a restart without persistence, or AOF's
last second lost), it raises :class:`RepositoryRolledBack` with the count the server holds,
and the agent re-sends what was lost (:mod:`planner.distributed.link`). Because
``max(0, e - c1 - c2) = max(0, max(0, e - c1) - c2)`` for ``c >= 0``, re-sending lost
contributions in any order restores exactly the estimates the server would have had.
"""

from __future__ import annotations

import json
import time
from contextlib import contextmanager
from urllib.parse import urlparse

import numpy as np

from planner.cloud.repository import CloudAccess, CloudError, _check_contributions

__all__ = [
    "RedisRepository",
    "RepositoryUnavailable",
    "RepositoryRolledBack",
    "connect",
    "Backoff",
    "SOCKET_TIMEOUT_S",
    "CONNECT_TIMEOUT_S",
    "HEALTH_CHECK_INTERVAL_S",
]

SOCKET_TIMEOUT_S = 3.0
"""Longest wait for one reply (s): above every blocking read the code makes (<= 1 s)."""
CONNECT_TIMEOUT_S = 2.0
"""Longest wait for a TCP connection (s): a black-holed server fails a call after this."""
HEALTH_CHECK_INTERVAL_S = 10
"""A pooled connection idle this long (s) is PINGed before use (drops half-open ones)."""


class RepositoryUnavailable(CloudError):
    """The Redis server could not be reached (refused, timed out, loading, or reset)."""


class RepositoryRolledBack(CloudError):
    """The server holds fewer of this agent's sequenced accesses than it had acknowledged
    (``acknowledged``), or none of the mission at all (``acknowledged = None``)."""

    def __init__(self, message: str, acknowledged: int | None):
        super().__init__(message)
        self.acknowledged = acknowledged


def connect(
    url: str,
    *,
    socket_timeout: float = SOCKET_TIMEOUT_S,
    connect_timeout: float = CONNECT_TIMEOUT_S,
    health_check_interval: int = HEALTH_CHECK_INTERVAL_S,
):
    """A redis-py client for ``url`` with every timeout explicit (none left to the client's
    version-dependent defaults) and ONE immediate retry on a connection error -- the first
    command after a server restart meets a reset pooled connection -- so a call takes at
    most about ``2 * (connect_timeout + socket_timeout)``."""
    import redis
    from redis.backoff import ConstantBackoff
    from redis.retry import Retry

    return redis.Redis.from_url(
        url,
        socket_timeout=socket_timeout,
        socket_connect_timeout=connect_timeout,
        health_check_interval=health_check_interval,
        socket_keepalive=True,
        retry=Retry(ConstantBackoff(0.05), retries=1),
        # Not on TimeoutError: a timed-out command may have run (sequenced accesses are
        # idempotent, other writes are not), so the caller decides.
        retry_on_error=[redis.ConnectionError],
    )


def transient_errors() -> tuple[type[BaseException], ...]:
    """redis-py's exceptions meaning "the server is not there right now" (not a bad request)."""
    import redis

    return (redis.ConnectionError, redis.TimeoutError, OSError)


class Backoff:
    """Bounded exponential backoff: ``next()`` gives ``base, 2 base, ...`` capped at ``cap``
    seconds, with +-25 % jitter (processes that lost the server together do not come back in
    lockstep); :meth:`reset` after a success."""

    def __init__(self, base: float = 0.2, cap: float = 2.0, seed: int | None = None):
        self.base, self.cap = float(base), float(cap)
        self._n = 0
        self._rng = np.random.default_rng(seed)

    def next(self) -> float:
        delay = min(self.cap, self.base * 2.0**self._n)
        self._n = min(self._n + 1, 30)
        return float(delay * self._rng.uniform(0.75, 1.25))

    def reset(self) -> None:
        self._n = 0


# KEYS[1] = est, KEYS[2] = accesses, KEYS[3] = events stream, KEYS[4] = seq hash;
# ARGV[1] = contributions blob, ARGV[2] = t, ARGV[3] = agent, ARGV[4] = this access's sequence
# number ('' = unsequenced), ARGV[5] = how many the agent believes the server holds.
_ACCESS_LUA = """
local est = redis.call('GET', KEYS[1])
if not est then return redis.error_reply('mission not initialised') end
if ARGV[4] ~= '' then
  local have = tonumber(redis.call('HGET', KEYS[4], ARGV[3]) or '0')
  if have >= tonumber(ARGV[4]) then return est end
  if have ~= tonumber(ARGV[5]) then return redis.error_reply('rolled back ' .. have) end
  redis.call('HSET', KEYS[4], ARGV[3], ARGV[4])
end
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


@contextmanager
def unavailable_as(what: str):
    """Turn redis-py's connection errors and timeouts into :class:`RepositoryUnavailable`
    (one line naming ``what``)."""
    try:
        yield
    except transient_errors() as exc:
        raise RepositoryUnavailable(f"{what}: Redis unreachable ({type(exc).__name__}: {exc})") from None


class _Guarded:
    """A redis-py client whose commands raise :class:`RepositoryUnavailable` instead of
    redis-py's connection errors (pipelines and scripts are guarded where they are used)."""

    def __init__(self, client, what: str):
        self.raw = client
        self._what = what

    def __getattr__(self, name):
        attr = getattr(self.raw, name)
        if not callable(attr) or name in ("pipeline", "register_script", "scan_iter"):
            return attr

        def call(*args, **kwargs):
            with unavailable_as(self._what):
                return attr(*args, **kwargs)

        return call


def new_generation() -> str:
    """A random id of one incarnation of a mission's data (meta ``generation``): it changes
    when the mission had to be created again (the server lost it)."""
    import secrets

    return secrets.token_hex(6)


class RedisRepository:
    """Chapter 7 repository of one mission on a Redis server.

    ``url``: ``redis://HOST:PORT/DB``. Create the mission once with :meth:`create` (the
    initial estimates, ``C*`` per landmark); every agent process then opens it with
    ``RedisRepository(url, mission)``.
    """

    def __init__(self, url: str, mission: str, *, client=None):
        parsed = urlparse(url)
        if parsed.scheme not in ("redis", "rediss", "unix"):
            raise CloudError(f"repository: expected a redis:// URL, got {url!r}")
        if not mission or any(ch in mission for ch in " \t\n{}"):
            raise CloudError(f"mission: invalid mission id {mission!r}")
        self.url = url
        self.mission = mission
        raw = client or connect(url)
        self._redis = _Guarded(raw, f"repository {url} (mission {mission})")
        self._prefix = f"inspection:{mission}:"
        self._script = raw.register_script(_ACCESS_LUA)
        n = self._redis.hget(self._key("meta"), "n_landmarks")
        self.n_landmarks = int(n) if n is not None else 0

    @property
    def client(self):
        """The redis-py client (made by :func:`connect`)."""
        return self._redis.raw

    def _key(self, name: str) -> str:
        return self._prefix + name

    @classmethod
    def create(cls, url: str, mission: str, initial: np.ndarray, *, overwrite: bool = False) -> "RedisRepository":
        """Initialise mission ``mission`` with estimates ``initial: (M,)`` and open it.

        Refuses to overwrite an existing mission unless ``overwrite``.
        """
        est = np.asarray(initial, dtype="<f8").reshape(-1)
        if not np.all(np.isfinite(est)) or np.any(est < 0):
            raise CloudError("initial: estimates must be finite and >= 0")
        client = connect(url)
        prefix = f"inspection:{mission}:"
        with unavailable_as(f"repository {url}"):
            if not overwrite and client.exists(prefix + "est"):
                raise CloudError(f"mission {mission!r} already exists on {url}")
            keys = [k for k in client.scan_iter(match=prefix + "*")]
            pipe = client.pipeline(transaction=True)
            if keys:
                pipe.delete(*keys)
            pipe.set(prefix + "est", est.tobytes())
            pipe.hset(
                prefix + "meta",
                mapping={"n_landmarks": len(est), "created": time.time(), "generation": new_generation()},
            )
            pipe.execute()
        return cls(url, mission, client=client)

    # ---------------------------------------------------------------- protocol

    def access(
        self, agent_id: int, contributions: np.ndarray, t: float, *, seq: int | None = None, acknowledged: int = 0
    ) -> np.ndarray:
        """One access (see the module docstring). ``seq``: this access's number among the
        agent's sequenced ones (1, 2, ...) and ``acknowledged`` how many of them the agent
        saw applied: applied at most once, :class:`RepositoryRolledBack` when the server
        holds fewer than ``acknowledged`` or no mission."""
        c = _check_contributions(contributions, self.n_landmarks)
        import redis

        try:
            with unavailable_as(f"access of agent {agent_id}"):
                blob = self._script(
                    keys=[self._key("est"), self._key("accesses"), self._key("events"), self._key("seq")],
                    args=[
                        c.astype("<f8").tobytes(),
                        repr(float(t)),
                        int(agent_id),
                        "" if seq is None else int(seq),
                        int(acknowledged),
                    ],
                )
        except redis.ResponseError as exc:
            text = str(exc)
            if seq is not None and text.startswith("rolled back "):
                have = int(text.split()[-1])
                raise RepositoryRolledBack(f"repository holds {have} of {acknowledged} accesses", have) from None
            if seq is not None and "not initialised" in text:
                raise RepositoryRolledBack(f"mission {self.mission!r} is gone from the server", None) from None
            raise CloudError(f"repository: {exc}") from None
        return _decode(blob)

    def applied(self, agent_id: int) -> int | None:
        """How many of ``agent_id``'s sequenced accesses the server holds; None when the
        mission is gone (a restart without persistence)."""
        with unavailable_as(f"repository {self.url}"):
            pipe = self.client.pipeline(transaction=False)
            pipe.exists(self._key("est"))
            pipe.hget(self._key("seq"), str(int(agent_id)))
            exists, have = pipe.execute()
        return None if not exists else int(have or 0)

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

    def share(self, name: str, payload: bytes) -> bytes:
        """The mission's value of ``name``: ``payload`` if nobody set it yet, else what was set
        first (one SET NX, then GET), so that every agent works from the same value whatever
        each one computed (the warm start's viewpoint plan: its time limits make plans that
        agents compute at once under different loads differ)."""
        key = self._key(f"shared:{name}")
        self._redis.set(key, payload, nx=True)
        value = self._redis.get(key)
        return payload if value is None else bytes(value)

    def set_status(self, agent_id: int, status: dict) -> None:
        """Record an agent's status (mode, finished, pid, ...) in the mission's status hash."""
        self._redis.hset(self._key("status"), str(int(agent_id)), json.dumps(status))

    def statuses(self) -> dict[int, dict]:
        raw = self._redis.hgetall(self._key("status"))
        return {int(k): json.loads(v) for k, v in raw.items()}

    def delete(self) -> None:
        """Remove every key of this mission."""
        with unavailable_as(f"delete mission {self.mission}"):
            keys = list(self._redis.scan_iter(match=self._prefix + "*"))
            if keys:
                self._redis.delete(*keys)
