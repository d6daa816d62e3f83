"""Small helpers shared by the perception models: input checking and C^1 bumps."""

from __future__ import annotations

import numpy as np

__all__ = ["as_points", "as_pose_arrays", "bump", "bump_and_slope", "pair_vectors"]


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


def pair_vectors(terms, shape: tuple[int, int], idx: np.ndarray | None = None) -> np.ndarray:
    """Per-pair vectors ``out[i, k] = sum_t coef_t[i, k] * vec_t[i or k]``, ``(N, K, 3)``.

    ``terms``: a list of ``(coef, vec, per_agent)`` with ``vec: (N, 3)`` when ``per_agent``
    else ``(K, 3)``. Dense form (``idx is None``): ``coef: (N, K)``. Sparse form: ``coef:
    (A,)`` holds the values at the flat pair indices ``idx: (A,)`` and the other pairs are
    zero. Both forms avoid building a ``(N, K, 3)`` temporary per term.
    """
    n_agents, n_landmarks = shape
    if idx is None:
        out = np.zeros((n_agents, n_landmarks, 3))
        tmp = np.empty((n_agents, n_landmarks))
        for c in range(3):
            out_c = out[:, :, c]
            for coef, vec, per_agent in terms:
                np.multiply(coef, vec[:, c, None] if per_agent else vec[None, :, c], out=tmp)
                out_c += tmp
        return out
    out = np.zeros((n_agents * n_landmarks, 3))
    if len(idx):
        i, k = np.divmod(idx, n_landmarks)
        acc = np.zeros((len(idx), 3))
        for coef, vec, per_agent in terms:
            acc += coef[:, None] * vec[i if per_agent else k]
        out[idx] = acc
    return out.reshape(n_agents, n_landmarks, 3)
