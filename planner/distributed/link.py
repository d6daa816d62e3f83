"""An agent's link to the Redis repository, surviving Redis faults.

The controller of one agent (:mod:`planner.distributed.agent`) accesses the repository when its
trigger says so and expects the merged estimates back. When Redis is away (restarted, black-
holed, overloaded), :class:`AgentLink` keeps the agent flying its own plan:

- an access that cannot reach the server returns the agent's own view,
  ``max(0, last downloaded estimates - every contribution not yet acknowledged)`` -- what the
  server would answer if nobody else had accessed -- and the contribution is kept; the next
  access that gets through uploads all of it (no lost contribution);
- pose batches and statuses wait in an outbox, published in order once the server is back
  (the observer dedupes re-published poses by the agent's local time);
- while the server is away the link tries again only after a bounded, growing delay
  (:class:`planner.cloud.redis_repository.Backoff`), so the control loop is not slowed by a
  connect timeout at every step.

Accesses are sequenced (1, 2, ... per agent, see planner.cloud.redis_repository): a retried
access whose reply was lost is applied once, and a server that lost acknowledged accesses
(restart without persistence: the whole mission is gone; with AOF: maybe its last second)
says how many it holds. The link then re-sends what the server lost -- the sum of the lost
accesses' contributions, kept as running totals -- and re-publishes the pose batches behind
them, after re-creating the mission if it is gone. Since ``max(0, e - a - b)`` does not
depend on the order of ``a, b >= 0``, once every agent has come back the server holds
exactly the estimates it would have had without the fault; before that, an upper bound of
the true error, as the invariant needs.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Callable

import numpy as np

from planner.cloud.redis_repository import Backoff, RepositoryRolledBack, RepositoryUnavailable

__all__ = ["AgentLink"]

# Running totals kept to re-send what a rolled-back server lost (older ones: only 0 is kept).
_TOTALS_KEPT = 256
# Pose batches kept to re-publish after a roll-back (each is ~ M * 8 bytes + the poses).
_BATCHES_KEPT = 20_000


class AgentLink:
    """The repository as one agent's controller sees it (``access``/``estimates``), plus the
    agent runtime's outbox (:meth:`send`, :meth:`sync`).

    ``repo``: a :class:`planner.cloud.redis_repository.RedisRepository`; ``recreate()`` makes the
    mission again on a server that lost it (the agent's ``open_mission``); ``before_access()``
    is called before each access (the runtime queues its pending poses there).
    """

    def __init__(
        self,
        repo,
        agent: int,
        *,
        recreate: Callable[[], None],
        before_access: Callable[[], None] = lambda: None,
        backoff: Backoff | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self._repo = repo
        self.agent = int(agent)
        self.n_landmarks = repo.n_landmarks
        self._recreate = recreate
        self._before_access = before_access
        self._backoff = backoff or Backoff(seed=agent)
        self._clock = clock
        self._retry_at = -np.inf
        M = self.n_landmarks
        self.acknowledged = 0
        """Sequenced accesses the server confirmed."""
        self._last_cloud: np.ndarray | None = None
        self._unsent = np.zeros(M)
        """Contributions the controller handed over that no access has delivered yet."""
        self._total = np.zeros(M)
        """Sum of every acknowledged contribution (what a server that lost all must get again)."""
        self._totals: deque[tuple[int, np.ndarray]] = deque(maxlen=_TOTALS_KEPT)
        self._outbox: deque[tuple[str, dict, int | None]] = deque()
        """(kind, fields, tag): tag = the acknowledged count a re-published batch belongs to."""
        self._sent: deque[tuple[int, dict]] = deque(maxlen=_BATCHES_KEPT)
        """Published pose batches, tagged with the acknowledged count when they were queued."""
        self.access_log: list = []
        """(The repository keeps the access log; the controller only needs the attribute.)"""
        self.offline_since: float | None = None
        self.outages: list[dict] = []
        """``{"start", "duration_s", "rolled_back"}`` per outage (start: wall epoch s)."""
        self._rolled_back = False
        self._last_t = 0.0
        self.offline_accesses = 0
        """Accesses answered from the agent's own view because the server was away."""
        try:  # the view it flies on if the server is away at its first access
            self._last_cloud = repo.estimates()
        except RepositoryUnavailable as exc:
            self._down(exc)

    # ------------------------------------------------------------------ state

    @property
    def online(self) -> bool:
        return self.offline_since is None

    def estimates(self) -> np.ndarray:
        return self._own_view() if self._last_cloud is not None else self._repo.estimates()

    def _own_view(self) -> np.ndarray:
        return np.maximum(self._last_cloud - self._unsent, 0.0)

    def pending(self) -> bool:
        """Something (a contribution, a pose batch, a status) is not on the server yet."""
        return bool(self._outbox) or bool(self._unsent.any())

    def _down(self, exc: Exception | None = None) -> None:
        if self.offline_since is None:  # from when the failing call was made (a timeout is slow)
            self._t_down = getattr(self, "_tried_at", self._clock())
            self.offline_since = time.time() - (self._clock() - self._t_down)
        self._retry_at = self._clock() + self._backoff.next()

    def _up(self) -> None:
        if self.offline_since is not None:
            self.outages.append(
                {
                    "start": self.offline_since,
                    "duration_s": self._clock() - self._t_down,
                    "rolled_back": self._rolled_back,
                }
            )
            self.offline_since = None
            self._rolled_back = False
        self._backoff.reset()

    def due(self) -> bool:
        """The server may be tried now (online, or the backoff delay has passed)."""
        self._tried_at = self._clock()
        return self.online or self._tried_at >= self._retry_at

    # ------------------------------------------------------------------ outbox

    def send(self, kind: str, fields: dict) -> None:
        """Queue a pose batch (``kind="poses"``) or status (``kind="status"``, latest wins) and
        publish what is due."""
        if kind == "status":
            self._outbox = deque(e for e in self._outbox if e[0] != "status")
        self._outbox.append((kind, fields, None))
        self.sync()

    def sync(self) -> bool:
        """Publish the outbox in order and deliver unsent contributions; True when everything
        is on the server. Does nothing (False) while the backoff delay runs."""
        if not self.due():
            return False
        try:
            delivered = not self.online and self._verify()
            self._flush_outbox()
            if self._unsent.any() and not delivered:
                self._deliver(self._last_t)
        except RepositoryUnavailable as exc:
            self._down(exc)
            return False
        self._up()
        return True

    def _flush_outbox(self) -> None:
        while self._outbox:
            kind, fields, tag = self._outbox[0]
            if kind == "status":
                self._repo.set_status(self.agent, fields)
            else:
                self._repo.publish_event(kind, self.agent, fields)
                self._sent.append((self.acknowledged if tag is None else tag, fields))
            self._outbox.popleft()

    def call(self, fn: Callable, default=None):
        """``fn()`` against the server if it is due, else (or when it fails) ``default``."""
        if not self.due():
            return default
        try:
            out = fn()
        except RepositoryUnavailable as exc:
            self._down(exc)
            return default
        if not self.online:
            self.sync()
        return out

    # ------------------------------------------------------------------ access

    def access(self, agent_id: int, contributions: np.ndarray, t: float) -> np.ndarray:
        """The controller's access: delivered when the server answers, else kept for the next
        one; the estimates returned are the server's, or the agent's own view."""
        self._before_access()
        self._last_t = float(t)
        self._unsent = self._unsent + np.asarray(contributions, dtype=np.float64)
        if self.due():
            try:
                if not (not self.online and self._verify()):
                    self._flush_outbox()
                    self._deliver(t)
                self._up()
                assert self._last_cloud is not None  # set by the delivery
                return self._last_cloud
            except RepositoryUnavailable as exc:
                self._down(exc)
        self.offline_accesses += 1
        if self._last_cloud is None:  # never reached the server: start from C* (the creation's)
            raise RepositoryUnavailable("repository: unreachable before the agent's first access")
        return self._own_view()

    def _verify(self) -> bool:
        """Back from an outage: does the server still hold every access it acknowledged? If
        not, re-send now (also when this agent has nothing new: it may access no more).
        True when that delivered the unsent contributions too."""
        have = self._repo.applied(self.agent)
        if have is not None and have >= self.acknowledged:
            return False
        self._flush_outbox()
        self._deliver(self._last_t)
        return True

    def _deliver(self, t: float) -> np.ndarray:
        """Upload the unsent contributions as the next sequenced access; after a roll-back,
        first re-create the mission if needed and re-send what the server lost."""
        extra = np.zeros(self.n_landmarks)
        base = self.acknowledged
        for _ in range(3):
            try:
                est = self._repo.access(
                    self.agent, self._unsent + extra, t, seq=self.acknowledged + 1, acknowledged=base
                )
                break
            except RepositoryRolledBack as exc:
                self._rolled_back = True
                if self.online and self.outages:  # found out after the link came back
                    self.outages[-1]["rolled_back"] = True
                if exc.acknowledged is None:
                    self._recreate()
                    have = 0
                else:
                    have = int(exc.acknowledged)
                extra = self._total - self._total_at(have)
                base = have
                self._republish_after(have)
                self._flush_outbox()
        else:
            raise RepositoryUnavailable("repository: the mission keeps disappearing")
        self._total = self._total + self._unsent
        self.acknowledged += 1
        self._totals.append((self.acknowledged, self._total.copy()))
        self._unsent = np.zeros(self.n_landmarks)
        self._last_cloud = est
        return est

    def _total_at(self, count: int) -> np.ndarray:
        """The running total after ``count`` acknowledged accesses: exact when kept, else the
        oldest kept one (re-sending less keeps the server's estimates upper bounds)."""
        if count <= 0:
            return np.zeros(self.n_landmarks)
        for n, total in self._totals:
            if n >= count:
                return total
        return self._total

    def _republish_after(self, count: int) -> None:
        """Queue again, ahead of everything, the pose batches published after access ``count``
        (the server lost them with the accesses they back)."""
        lost = [(tag, f) for tag, f in self._sent if tag >= count]
        self._sent = deque(((tag, f) for tag, f in self._sent if tag < count), maxlen=_BATCHES_KEPT)
        self._outbox.extendleft(("poses", f, count) for _, f in reversed(lost))

    # ------------------------------------------------------------------ end

    def reconcile(self, timeout: float, sleep: Callable[[float], None] = time.sleep) -> bool:
        """Keep trying (with the backoff) until nothing is pending or ``timeout`` wall seconds
        passed; True when everything reached the server."""
        deadline = self._clock() + timeout
        while True:
            if self.sync() and not self.pending():
                return True
            if self._clock() >= deadline:
                return False
            sleep(max(0.01, min(self._retry_at - self._clock(), deadline - self._clock())))

    def report(self) -> dict:
        return {
            "outages": self.outages,
            "redis_unavailable_s": sum(o["duration_s"] for o in self.outages),
            "offline_accesses": self.offline_accesses,
            "rolled_back": any(o["rolled_back"] for o in self.outages),
        }
