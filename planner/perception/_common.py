"""Small helpers shared by the perception models: input checking and C^1 bumps."""

from __future__ import annotations

import numpy as np

__all__ = ["as_points", "as_pose_arrays", "bump", "bump_and_slope"]


def as_points(a, name: str) -> np.ndarray:
    """``a`` as a float64 ``(N, 3)`` array (a single ``(3,)`` point becomes one row)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a.reshape(1, -1)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {np.shape(a)}")
    return a


def as_pose_arrays(p, n, q, m) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Check and convert poses ``p, n: (N, 3)`` and landmarks ``q, m: (K, 3)``."""
    p, n, q, m = (as_points(a, name) for a, name in ((p, "p"), (n, "n"), (q, "q"), (m, "m")))
    if len(p) != len(n):
        raise ValueError(f"p and n must have the same length, got {len(p)} and {len(n)}")
    if len(q) != len(m):
        raise ValueError(f"q and m must have the same length, got {len(q)} and {len(m)}")
    return p, n, q, m


def bump(x: np.ndarray) -> np.ndarray:
    """``(1 - x^2)^2`` on ``|x| < 1``, else 0: C^1, peak 1 at 0, value and slope 0 at +-1."""
    t = np.clip(1.0 - x * x, 0.0, None)
    return t * t


def bump_and_slope(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bump` and its derivative ``-4 x (1 - x^2)`` (0 outside ``|x| < 1``)."""
    t = np.clip(1.0 - x * x, 0.0, None)
    return t * t, -4.0 * x * t
