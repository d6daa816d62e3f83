"""Ring geometry of seed ch. 5: gaps between consecutive UAVs, winding, random starts."""

from __future__ import annotations


import numpy as np


from planner.planners.circumnavigation.config import TWO_PI


def ring_gaps(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Counterclockwise angles subtended at the target by consecutive UAVs (eq. 5.2).

    ``y: (N, 2)`` positions, ``x: (2,)`` target; returns ``(N,)`` in [0, 2 pi):
    gap ``i`` goes from UAV ``i`` to UAV ``(i + 1) % N``.
    """
    d = np.asarray(y, dtype=np.float64)[:, :2] - np.asarray(x, dtype=np.float64)[:2]
    ang = np.arctan2(d[:, 1], d[:, 0])
    return np.mod(np.roll(ang, -1) - ang, TWO_PI)


def ring_winding(gaps: np.ndarray) -> int:
    """How many times the ring 1 -> 2 -> ... -> N -> 1 winds around the target: ``gaps:
    (N,)`` counterclockwise gaps (:func:`ring_gaps`), which sum to 2 pi times it."""
    return max(1, int(round(float(np.sum(gaps)) / TWO_PI)))


def gap_target(gaps: np.ndarray) -> float:
    """Common value the gaps converge to (eq. 5.4b): ``2 pi w / N`` for winding ``w``."""
    return TWO_PI * ring_winding(gaps) / len(gaps)


def random_circle_starts(n: int, *, radius: float = 1.0, centre=(0.0, 0.0), seed: int = 0) -> np.ndarray:
    """``(n, 2)`` random points on a circle, in counterclockwise order of their index (so
    the ring of gaps winds once, as the seed's Monte Carlo assumes)."""
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0.0, TWO_PI, n))
    return np.asarray(centre, dtype=np.float64) + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
