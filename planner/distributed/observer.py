"""The true coverage of a distributed inspection, rebuilt from what the agents publish.

In a distributed run (:mod:`planner.distributed.agent`) nobody holds the true coverage: each agent
knows its own estimates, the repository knows the merged ones. The observer replays the
mission's event stream (planner.cloud.redis_repository: pose batches and accesses, in the order Redis
served them) and integrates every published pose with the perception model, exactly as
the controller integrates its own coverage (the pose at the start of a step, times dt)::

    gamma_j += sum_samples per(p, n, q_j, m_j) dt

It counts everything a camera sees, including landmarks its agent already believes
finished, so ``gamma`` is the physical coverage (>= what the agents count).

Invariant (seed 7.17b), checked at every entry: the published estimates never
under-estimate the true remaining error, per landmark,
``C* - gamma_j <= e_hat_ij`` (each agent's own estimates, at each pose batch) and
``C* - gamma_j <= e_cloud_j`` (the repository, at each access). Because the stream puts
every access after the poses whose coverage it uploads, this is checked against the
coverage the repository can know of, not a later one.

Redis faults: :meth:`MissionObserver.follow` waits for a server that does not answer (bounded
backoff, explicit socket timeouts, see planner.cloud.redis_repository) and reports every outage in
the summary (``redis_outages``: start, how long Redis was away, whether the mission's data
was lost; ``redis_unavailable_s`` in all). Agents re-publish what a server without
persistence lost (planner.distributed.link); the observer integrates each agent's poses once,
by the agent's local time, and does not call an agent lost for ``lost_after`` seconds after
the server came back (its heartbeat could not get through meanwhile).

Progress events (:meth:`MissionObserver.progress_event`) have the payload of
planner.plan's ``progress`` callback -- the one the API stores and streams as server-sent
events -- with ``t`` the wall-clock seconds since the mission was created (the agents'
clocks differ; each agent's own time is ``agents[k].t_local``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree
from planner.distributed.agent import FINAL_STATES

__all__ = ["MissionObserver", "AgentView"]

# A landmark counts as finished at this fraction of C* (sums in different orders).
_DONE_RTOL = 1e-9


@dataclass
class AgentView:
    """What the observer knows of one agent."""

    id: int
    state: str = "unknown"
    """``waiting``, ``running``, ``done``, ``stopped``, ``failed`` (planner.distributed.agent) or
    ``lost`` (no heartbeat for ``lost_after`` seconds while not in a final state)."""
    mode: str | None = None
    p: list | None = None
    n: list | None = None
    t_local: float = 0.0
    """The agent's own simulated time at its last published pose, s."""
    E_hat: float | None = None
    """Its estimated total error at its last pose batch."""
    cloud_accesses: int = 0
    pose_samples: int = 0
    coverage: float = 0.0
    """Perception x time it delivered (all landmarks, as seen by the camera)."""
    coverage_since_access: float = 0.0
    """Of which since its last access: what the repository does not know of yet (all of
    it is lost to the mission if the agent dies now, and will be redone by others)."""
    wall: float | None = None
    """Wall-clock time (epoch s) of its last heartbeat."""
    pid: int | None = None

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "state": self.state,
            "mode": self.mode,
            "p": self.p,
            "n": self.n,
            "t_local": self.t_local,
            "E_hat": self.E_hat,
            "cloud_accesses": self.cloud_accesses,
            "pose_samples": self.pose_samples,
            "coverage": self.coverage,
            "coverage_since_access": self.coverage_since_access,
        }


class MissionObserver:
    """Follows one mission of a :class:`planner.cloud.redis_repository.RedisRepository`.

    ``q, m: (M, 3)`` the mission's landmarks, ``model`` its perception model, ``C_star``
    the required coverage, ``n_agents`` how many agents the mission has (they may not have
    started yet). ``tol``: absolute slack allowed in the invariant (float sums in another
    order), default ``1e-9 C*``.
    """

    def __init__(
        self,
        repository,
        q,
        m,
        model,
        C_star: float,
        *,
        n_agents: int,
        lost_after: float = 5.0,
        tol: float | None = None,
        wall_clock: Callable[[], float] = time.time,
    ):
        self.repository = repository
        self.q = np.ascontiguousarray(q, dtype=np.float64)
        self.m = np.ascontiguousarray(m, dtype=np.float64)
        self.model = model
        self.C_star = float(C_star)
        self.M = len(self.q)
        self.tol = 1e-9 * self.C_star if tol is None else float(tol)
        self.lost_after = float(lost_after)
        self._wall = wall_clock
        self.gamma = np.zeros(self.M)
        self.cloud = np.full(self.M, self.C_star)
        self.agents = {i: AgentView(id=i) for i in range(int(n_agents))}
        self.last_id = "0-0"
        self.entries = 0
        self.checks = 0
        """Number of (entry, estimate vector) invariant checks made."""
        self.violations: list[dict] = []
        self.min_slack = math.inf
        """Smallest ``estimate_j - (C* - gamma_j)`` over every check (>= -tol when the
        invariant holds)."""
        self.access_log: list[dict] = []
        self.history: dict[str, list] = {"t": [], "E_true": [], "E_cloud": [], "coverage_fraction": []}
        self._pending: list[dict] = []
        self.t_complete: float | None = None
        """Wall seconds from mission creation to the access that zeroed the repository."""
        self.t_true_complete: float | None = None
        self.t_first_pose: float | None = None
        """Wall seconds from mission creation to the first published pose (the first
        agent running: process start-up and start delays come before)."""
        meta = repository.meta()
        self.created = float(meta.get("created", self._wall()))
        self.generation = meta.get("generation")
        self.outages: list[dict] = []
        """Redis outages seen: ``start`` (s since creation), ``duration_s``, ``data_lost``."""
        self._online_since = -math.inf
        self._last_t: dict[int, float] = {}
        """Per agent, the local time of the last pose integrated (re-published ones are skipped)."""
        self._tree = cKDTree(self.q)
        self._radius = float(model.sensing_radius)
        self._n_events = 0

    # ------------------------------------------------------------------ state

    def true_error(self) -> float:
        """Total true remaining error ``sum_j max(0, C* - gamma_j)``."""
        return float(np.maximum(self.C_star - self.gamma, 0.0).sum())

    def finished(self) -> np.ndarray:
        """``(M,) bool`` landmarks whose true coverage reached C*."""
        return self.gamma >= self.C_star * (1 - _DONE_RTOL)

    @property
    def complete(self) -> bool:
        """The repository's estimates are all 0 (the inspection is known complete)."""
        return not self.cloud.any()

    @property
    def invariant_holds(self) -> bool:
        return not self.violations

    def _now(self) -> float:
        return self._wall() - self.created

    # ------------------------------------------------------------------ replay

    def poll(self, *, block_ms: int | None = None, count: int = 1000) -> int:
        """Apply the stream entries published since the previous poll; returns how many."""
        total = 0
        while True:
            entries = self.repository.read_events(
                after=self.last_id, count=count, block_ms=block_ms if total == 0 else None
            )
            for eid, fields in entries:
                self._apply(eid, fields)
                self.last_id = eid
            total += len(entries)
            if len(entries) < count:
                break
        if total:
            self._record_history()
        if self.generation is None:  # the mission was made again after a loss: learn its id
            self.generation = self.repository.meta().get("generation")
        self.refresh_statuses()
        return total

    def _apply(self, eid: str, fields: dict) -> None:
        kind = fields.get("kind", b"").decode()
        agent = int(fields.get("agent", b"-1"))
        view = self.agents.setdefault(agent, AgentView(id=agent))
        self.entries += 1
        if kind == "poses":
            if self.t_first_pose is None:
                self.t_first_pose = self._stream_seconds(eid)
            data = json.loads(fields["data"])
            t = np.asarray(data["t"], dtype=np.float64)
            new = t > self._last_t.get(agent, -math.inf)  # a batch re-published after a roll-back
            if not new.any():
                return
            self._last_t[agent] = float(t[-1])
            delivered = self._integrate(
                np.asarray(data["p"], dtype=np.float64).reshape(-1, 3)[new],
                np.asarray(data["n"], dtype=np.float64).reshape(-1, 3)[new],
                float(data["dt"]),
            )
            view.coverage += delivered
            view.coverage_since_access += delivered
            view.p, view.n = data["p"][-1], data["n"][-1]
            view.mode = data["mode"][-1]
            view.t_local = float(data["t"][-1])
            view.E_hat = float(data["E_hat"])
            view.pose_samples += int(new.sum())
            if "est" in fields:
                self._check(np.frombuffer(fields["est"], dtype="<f8"), eid, f"agent {agent}")
        elif kind == "access":
            est = np.frombuffer(fields["est"], dtype="<f8").astype(np.float64)
            self.cloud = est
            view.cloud_accesses += 1
            view.coverage_since_access = 0.0
            rec = {
                "t": float(fields["t"]),
                "agent": agent,
                "reason": "access",
                "uploaded": float(fields["uploaded"]),
                "remaining": float(fields["remaining"]),
                "wall": self._stream_seconds(eid),
            }
            self.access_log.append(rec)
            self._pending.append({"t": rec["t"], "agent": agent, "reason": "access"})
            self._check(est, eid, "cloud")
            if self.t_complete is None and not est.any():
                self.t_complete = self._stream_seconds(eid)
        if self.t_true_complete is None and self.finished().all():
            self.t_true_complete = self._stream_seconds(eid)

    def _stream_seconds(self, eid: str) -> float:
        """Seconds from the mission's creation to the server time of stream entry ``eid``."""
        return int(eid.split("-")[0]) / 1000.0 - self.created

    def _integrate(self, p: np.ndarray, n: np.ndarray, dt: float) -> float:
        """Add the coverage of the samples ``p, n: (B, 3)``; returns its total."""
        lists = self._tree.query_ball_point(p, r=self._radius)
        union = np.unique(np.concatenate([np.asarray(x, dtype=np.int64) for x in lists]))
        if len(union) == 0:
            return 0.0
        per = np.asarray(self.model.value(p, n, self.q[union], self.m[union]), dtype=np.float64)
        added = per.sum(axis=0) * dt
        self.gamma[union] += added
        return float(added.sum())

    def _check(self, est: np.ndarray, eid: str, who: str) -> None:
        if len(est) != self.M:
            self.violations.append({"id": eid, "who": who, "error": f"{len(est)} estimates, expected {self.M}"})
            return
        slack = est - (self.C_star - self.gamma)
        k = int(np.argmin(slack))
        self.min_slack = min(self.min_slack, float(slack[k]))
        self.checks += 1
        if slack[k] < -self.tol:
            self.violations.append(
                {
                    "id": eid,
                    "who": who,
                    "landmark": k,
                    "estimate": float(est[k]),
                    "true_error": float(self.C_star - self.gamma[k]),
                }
            )

    def refresh_statuses(self) -> None:
        """Read the agents' status hash; flag agents whose heartbeat stopped as ``lost``."""

        now = self._wall()
        for agent, st in self.repository.statuses().items():
            view = self.agents.setdefault(agent, AgentView(id=agent))
            view.wall, view.pid = st.get("wall"), st.get("pid")
            state = st.get("state", "unknown")
            heard = max(view.wall or -math.inf, self._online_since)
            if state not in FINAL_STATES and view.wall is not None and now - heard > self.lost_after:
                state = "lost"
            view.state = state
            if view.p is None:
                view.p, view.n, view.mode = st.get("p"), st.get("n"), st.get("mode")

    def _record_history(self) -> None:
        h = self.history
        h["t"].append(self._now())
        h["E_true"].append(self.true_error())
        h["E_cloud"].append(float(self.cloud.sum()))
        h["coverage_fraction"].append(float(self.finished().mean()))

    @property
    def settled(self) -> bool:
        """Every agent is in a final state or lost: nothing more will be published."""

        return all(v.state in FINAL_STATES or v.state == "lost" for v in self.agents.values())

    # ------------------------------------------------------------------ output

    def progress_event(self, *, landmark_coverage: bool = True) -> dict:
        """A progress payload like planner.plan's (accesses since the previous event)."""
        event = {
            "t": self._now(),
            "coverage_fraction": float(self.finished().mean()),
            "E_true": self.true_error(),
            "E_cloud": float(self.cloud.sum()),
            "agents": [v.to_dict() for _, v in sorted(self.agents.items())],
            "cloud_accesses": self._pending,
            "source": "observer",
        }
        self._pending = []
        if landmark_coverage:
            event["landmark_coverage"] = np.minimum(self.gamma / self.C_star, 1.0).astype(np.float32).tolist()
        self._n_events += 1
        return event

    def summary(self) -> dict:
        """Mission summary (result.json-like field names where they exist)."""
        return {
            "completed": self.complete,
            "t_complete": self.t_complete,
            "t_true_complete": self.t_true_complete,
            "t_first_pose": self.t_first_pose,
            "n_landmarks": self.M,
            "coverage_fraction": float(self.finished().mean()),
            "E_true_final": self.true_error(),
            "E_cloud_final": float(self.cloud.sum()),
            "invariant_holds": self.invariant_holds,
            "invariant_checks": self.checks,
            "invariant_min_slack": None if not math.isfinite(self.min_slack) else self.min_slack,
            "violations": self.violations[:20],
            "stream_entries": self.entries,
            "unfinished_in_cloud": np.flatnonzero(self.cloud > 0).tolist(),
            "agents": [v.to_dict() for _, v in sorted(self.agents.items())],
            "cloud_access_events": self.access_log,
            "history": self.history,
            "redis_outages": self.outages,
            "redis_unavailable_s": float(sum(o["duration_s"] for o in self.outages)),
        }

    def follow(
        self,
        *,
        timeout: float,
        on_event: Callable[[dict], None] | None = None,
        event_interval: float = 0.5,
        coverage_every: int = 5,
        until_complete: bool = False,
    ) -> dict:
        """Poll until every agent is settled (final or lost), or until the repository is
        complete when ``until_complete``, or ``timeout`` wall seconds; emit a progress
        event every ``event_interval`` seconds to ``on_event``. Returns :meth:`summary`."""
        deadline = time.monotonic() + timeout
        next_event = 0.0
        k = 0
        while True:
            if not self._poll_or_wait(block_ms=max(1, int(1000 * min(event_interval, 0.5))), deadline=deadline):
                break
            now = time.monotonic()
            done = self.settled and self.entries > 0 or (until_complete and self.complete)
            if on_event is not None and (now >= next_event or done):
                on_event(self.progress_event(landmark_coverage=bool(coverage_every) and k % coverage_every == 0))
                k += 1
                next_event = now + event_interval
            if done or now >= deadline:
                break
        self._poll_or_wait(deadline=time.monotonic() + 10.0)
        if on_event is not None and self._pending:  # accesses the final read brought: one last event
            on_event(self.progress_event(landmark_coverage=True))
        return self.summary()

    def _poll_or_wait(self, *, deadline: float, block_ms: int | None = None) -> bool:
        """:meth:`poll`; while Redis does not answer, wait (bounded backoff) and record the
        outage. False when ``deadline`` (monotonic) passed without the server coming back."""
        # deferred: redis is the optional [distributed] extra
        from planner.cloud.redis_repository import Backoff, RepositoryUnavailable

        backoff = Backoff(base=0.1, cap=1.0)
        down_at: float | None = None
        down_wall = 0.0
        while True:
            # A black-holed call fails only after the socket timeout: the outage began when
            # the failing call was made.
            tried_at, tried_wall = time.monotonic(), self._wall()
            try:
                if down_at is not None:  # a cheap probe first: the outage ends when it answers
                    self._back(down_at, down_wall, self.repository.meta())
                    down_at = None
                self.poll(block_ms=block_ms)
                return True
            except RepositoryUnavailable:
                if down_at is None:
                    down_at, down_wall = tried_at, tried_wall
                if time.monotonic() >= deadline:
                    self._back(down_at, down_wall, None)
                    return False
                time.sleep(min(backoff.next(), max(0.0, deadline - time.monotonic())))

    def _back(self, down_at: float, down_wall: float, meta: dict | None) -> None:
        """Record one outage (``meta``: the mission's meta once the server answered again,
        None when it did not); whether the mission's data survived it (its generation)."""
        returned = meta is not None
        data_lost = None
        if meta is not None:
            now_gen = meta.get("generation")
            data_lost = now_gen != self.generation
            self.generation = now_gen  # None until an agent made the mission again
            self._online_since = self._wall()
        self.outages.append(
            {
                "start": down_wall - self.created,
                "duration_s": time.monotonic() - down_at,
                "data_lost": data_lost,
                "returned": returned,
            }
        )
