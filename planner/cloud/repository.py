"""The shared repository ("cloud") of the chapter 7 inspection planner.

The agents never talk to each other. Each one keeps its own estimates of the remaining
coverage error of every landmark and, now and then, *accesses* the repository: it uploads
the coverage it contributed since its previous access and downloads the repository's
current estimates (seed eqs 7.15-7.16)::

    estimate_j <- max(0, estimate_j - c_j)       for every landmark j
    return estimate                              (the agent adopts it)

Accesses are instantaneous and serialised: two agents accessing "at the same time" are
served one after the other. The repository only stores ``M`` numbers, whatever the
number of agents or the mission length (plus an access log for reporting).

:class:`CloudRepository` is the seam: the planner accepts any object with this shape, so
a networked implementation (e.g. Redis, one agent per OS process) can replace
:class:`InMemoryRepository` without touching the controllers.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from planner.errors import InputError

__all__ = ["CloudAccess", "CloudRepository", "InMemoryRepository", "CloudError"]


class CloudError(InputError):
    """An access was malformed (wrong length, negative or non-finite contributions)."""


@dataclass(frozen=True)
class CloudAccess:
    """One served access, as recorded in :attr:`CloudRepository.access_log`."""

    t: float
    """Simulated time of the access, s."""
    agent: int
    """Id of the accessing agent."""
    uploaded: float
    """Sum of the uploaded contributions."""
    remaining: float
    """Sum of the repository's estimates right after the access (its total error)."""


@runtime_checkable
class CloudRepository(Protocol):
    """What the inspection planner needs from a shared repository.

    Implementations must make :meth:`access` atomic (one agent at a time).
    """

    n_landmarks: int
    """Number of landmarks ``M`` (length of every estimate vector)."""
    access_log: list[CloudAccess]
    """Every access served so far, in service order."""

    def access(self, agent_id: int, contributions: np.ndarray, t: float) -> np.ndarray:
        """Upload ``contributions: (M,) float >= 0`` of ``agent_id`` since its previous
        access, apply ``estimate <- max(0, estimate - contributions)`` and return a copy of
        the updated estimates ``(M,)``."""
        ...

    def estimates(self) -> np.ndarray:
        """A copy of the current estimates ``(M,)``."""
        ...


def _check_contributions(contributions: np.ndarray, n_landmarks: int) -> np.ndarray:
    c = np.asarray(contributions, dtype=np.float64)
    if c.shape != (n_landmarks,):
        raise CloudError(f"contributions: expected shape ({n_landmarks},), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise CloudError("contributions: must be finite")
    if np.any(c < 0):
        raise CloudError("contributions: must be >= 0")
    return c


class InMemoryRepository:
    """A repository held in this process, guarded by a lock.

    ``initial: (M,) float`` initial estimates (``C*`` for every landmark in the thesis), or
    a scalar together with ``n_landmarks``.
    """

    def __init__(self, initial: np.ndarray | float, n_landmarks: int | None = None):
        if np.ndim(initial) == 0:
            if n_landmarks is None:
                raise CloudError("n_landmarks: required with a scalar initial estimate")
            initial = np.full(int(n_landmarks), float(initial))
        est = np.array(initial, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(est)) or np.any(est < 0):
            raise CloudError("initial: estimates must be finite and >= 0")
        self._estimates = est
        self.n_landmarks = len(est)
        self.access_log: list[CloudAccess] = []
        self._lock = threading.Lock()

    def access(self, agent_id: int, contributions: np.ndarray, t: float) -> np.ndarray:
        c = _check_contributions(contributions, self.n_landmarks)
        with self._lock:
            est = self._estimates
            np.subtract(est, c, out=est)
            np.maximum(est, 0.0, out=est)
            self.access_log.append(
                CloudAccess(t=float(t), agent=int(agent_id), uploaded=float(c.sum()), remaining=float(est.sum()))
            )
            return est.copy()

    def estimates(self) -> np.ndarray:
        with self._lock:
            return self._estimates.copy()

    def total(self) -> float:
        """Sum of the current estimates (the repository's estimate of the total error)."""
        with self._lock:
            return float(self._estimates.sum())
