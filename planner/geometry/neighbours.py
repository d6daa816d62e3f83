"""Neighbour queries on point sets: numpy for small sets, scipy's ``cKDTree`` for large ones.

Importing ``scipy.spatial`` costs ~0.4 s of CPU (scipy's array-API layer, ``scipy.sparse``,
``scipy.linalg``), more than the whole thesis §7.6 plan, whose point sets hold a few hundred
points; there a distance matrix answers the same questions in microseconds. Sets larger than
:data:`SMALL_POINTS` use the KD-tree (imported then). The answers are the same sets (ball
queries, pairs) or the same nearest points (k-nearest, ties aside); the numpy answers list
indices in increasing order, the KD-tree's in its own
(``tests/planner/geometry/test_neighbours.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner._jit import compiled

__all__ = ["SMALL_POINTS", "PointIndex", "pairs_within"]

SMALL_POINTS = 2048
"""Point sets up to this size are searched with numpy."""

_BLOCK = 1 << 20
"""Distance-matrix entries per numpy block."""


class PointIndex:
    """Ball and k-nearest queries on ``points: (P, d)`` (the subset of ``cKDTree``'s
    interface the planners use)."""

    def __init__(self, points: np.ndarray):
        self.data = np.asarray(points, dtype=np.float64)
        if self.data.ndim != 2:
            raise ValueError(f"PointIndex needs points of shape (P, d), got {self.data.shape}")
        self._tree: Any = None
        if len(self.data) > SMALL_POINTS:
            # deferred: scipy only for large point sets (see the module docstring)
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.data)

    def __len__(self) -> int:
        return len(self.data)

    def query_ball_point(self, x: np.ndarray, r: float, return_sorted: bool | None = None) -> list[np.ndarray]:
        """Indices ``(K_i,) int`` of the points within ``r`` of each row of ``x: (Q, d)``
        (increasing for small sets; ``return_sorted`` is the KD-tree's option)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.data.shape[1])
        if self._tree is not None:
            lists = self._tree.query_ball_point(x, r=r, return_sorted=return_sorted)
            return [np.asarray(idx, dtype=np.int64) for idx in lists]
        out: list[np.ndarray] = []
        rows = max(1, _BLOCK // max(1, len(self.data)))
        for s in range(0, len(x), rows):
            d2 = _squared_distances(x[s : s + rows], self.data)
            out.extend(np.flatnonzero(row <= r * r) for row in d2)
        return out

    def query(self, x: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The ``k <= P`` nearest points of each row of ``x: (Q, d)`` (or of one point
        ``x: (d,)``), nearest first: ``(distances, indices)``, each ``(Q, k)``; ``(Q,)`` for
        ``k = 1``, and without the ``Q`` axis for one point (as ``cKDTree.query``)."""
        if not 1 <= k <= len(self.data):
            raise ValueError(f"k must be in [1, {len(self.data)}], got {k}")
        if self._tree is not None:
            return self._tree.query(x, k=k)
        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        xs = x.reshape(-1, self.data.shape[1])
        if k == 1 and _nearest_kernel.enabled and len(xs) * len(self.data) > 4096:
            # A path against the landmarks (thousands x hundreds): the kernel keeps no
            # distance matrix, ~15x the numpy blocks.
            dist1, idx1 = np.empty(len(xs)), np.empty(len(xs), dtype=np.int64)
            _nearest_kernel(np.ascontiguousarray(xs), self.data, dist1, idx1)
            return (dist1[0], idx1[0]) if single else (dist1, idx1)
        dist = np.empty((len(xs), k))
        idx = np.empty((len(xs), k), dtype=np.int64)
        rows = max(1, _BLOCK // max(1, len(self.data)))
        for s in range(0, len(xs), rows):
            d2 = _squared_distances(xs[s : s + rows], self.data)
            if k == 1:
                near = np.argmin(d2, axis=1)[:, None]
            else:
                near = np.argsort(d2, axis=1, kind="stable")[:, :k]
            idx[s : s + rows] = near
            dist[s : s + rows] = np.sqrt(np.take_along_axis(d2, near, axis=1))
        if k == 1:
            dist, idx = dist[:, 0], idx[:, 0]
        if single:
            return dist[0], idx[0]
        return dist, idx


def pairs_within(points: np.ndarray, r: float) -> np.ndarray:
    """``(K, 2) int``: the index pairs ``i < j`` of ``points: (P, d)`` at distance ``<= r``
    (``cKDTree.query_pairs``; sorted by ``i``, then ``j``, for small sets)."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) > SMALL_POINTS:
        # deferred: scipy only for large point sets (see the module docstring)
        from scipy.spatial import cKDTree

        return cKDTree(points).query_pairs(r, output_type="ndarray").astype(np.int64)
    if _pairs_within_kernel.enabled and len(points) > 64 and points.shape[1] == 3:
        count = _pairs_within_kernel(points, r * r, np.zeros((0, 2), dtype=np.int64))
        out = np.empty((count, 2), dtype=np.int64)
        _pairs_within_kernel(points, r * r, out)
        return out
    found = []
    rows = max(1, _BLOCK // max(1, len(points)))
    for s in range(0, len(points), rows):
        d2 = _squared_distances(points[s : s + rows], points)
        i, j = np.nonzero(d2 <= r * r)
        i += s
        keep = i < j
        found.append(np.column_stack([i[keep], j[keep]]))
    return np.concatenate(found).astype(np.int64) if found else np.zeros((0, 2), dtype=np.int64)


@compiled
def _nearest_kernel(x, y, dist, idx):  # pragma: no cover - compiled
    """Nearest row of ``y (P, d)`` to each row of ``x (Q, d)``: writes ``dist (Q,)`` and
    ``idx (Q,)`` (the first of equally near ones, as ``argmin``)."""
    for i in range(x.shape[0]):
        best, at = np.inf, 0
        for j in range(y.shape[0]):
            d2 = 0.0
            for c in range(x.shape[1]):
                diff = x[i, c] - y[j, c]
                d2 += diff * diff
            if d2 < best:
                best, at = d2, j
        dist[i], idx[i] = np.sqrt(best), at


@compiled
def _pairs_within_kernel(points, r2, out):  # pragma: no cover - compiled
    """The pairs ``i < j`` of ``points (P, 3)`` at squared distance ``<= r2``, sorted by
    ``i`` then ``j``, written into ``out (K, 2)`` when it has room for them all; returns
    ``K`` (a first call with an empty ``out`` counts them)."""
    k = 0
    fill = out.shape[0] > 0
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for j in range(i + 1, points.shape[0]):
            dx, dy, dz = points[j, 0] - x, points[j, 1] - y, points[j, 2] - z
            if dx * dx + dy * dy + dz * dz <= r2:
                if fill:
                    out[k, 0], out[k, 1] = i, j
                k += 1
    return k


def _squared_distances(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(len(x), len(y))`` squared distances, from the differences (exact to rounding; the
    expanded |x|^2 - 2 x.y + |y|^2 form loses small distances)."""
    diff = x[:, None, :] - y[None, :, :]
    return np.einsum("ijk,ijk->ij", diff, diff)
