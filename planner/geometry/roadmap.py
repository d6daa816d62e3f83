"""A roadmap on the free-space shell around a structure, for transit paths that go around
it instead of through it.

Nodes are the points of a regular grid that lie in a band of distances
``[clearance + spacing/2, clearance + 2.5 spacing]`` from the surface (a shell a few grid
cells thick, so it stays connected around edges and corners), above an optional floor.
Edges join grid neighbours (26-neighbourhood) whose straight segment keeps at least
``clearance`` from the surface, checked with
:meth:`planner.geometry.surface.SurfaceQuery.segment_min_distance` (conservative). A path query
joins the two end points to nearby visible nodes, runs Dijkstra
(``scipy.sparse.csgraph``) and shortcuts the result greedily, so the returned polyline
is short and every one of its segments is clear.

Usable by any planner: ``Roadmap.build(surface, clearance=5.0).path(a, b)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree
from planner._jit import kernel_operands
from planner.errors import InputError
from planner.geometry.surface import SurfaceQuery

__all__ = ["Roadmap", "RoadmapError"]

# Node band around the surface, in grid spacings beyond the clearance.
_BAND_LO = 0.5
_BAND_HI = 2.5
# Cap on the grid size; the spacing grows until the box fits.
_MAX_GRID_POINTS = 400_000


class RoadmapError(InputError):
    """No clear path exists on the roadmap (or an end point is too close to the surface)."""


@dataclass
class Roadmap:
    """Nodes ``(K, 3)`` and clear edges ``(E, 2)`` with lengths ``(E,)`` around a surface."""

    surface: SurfaceQuery
    """planner.geometry.surface.SurfaceQuery of the structure."""
    clearance: float
    """Minimum distance of every edge from the surface, m."""
    spacing: float
    """Grid spacing of the nodes, m."""
    nodes: np.ndarray
    edges: np.ndarray
    lengths: np.ndarray
    floor: float | None = None
    """Lowest allowed z of nodes and paths (None: no floor)."""

    # ------------------------------------------------------------------ build

    @classmethod
    def build(
        cls,
        surface,
        *,
        clearance: float,
        spacing: float | None = None,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
        floor: float | None = None,
    ) -> "Roadmap":
        """Grid roadmap around ``surface``.

        ``bounds`` (lo, hi) is the box of the structure (default: its vertices or points);
        ``spacing`` defaults to max(clearance, box diagonal / 40).
        """
        if not clearance >= 0:
            raise RoadmapError(f"clearance: must be >= 0, got {clearance}")
        if bounds is None:
            pts = surface.vertices if surface.kind == "mesh" else surface.points
            bounds = (pts.min(axis=0), pts.max(axis=0))
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        diag = float(np.linalg.norm(hi - lo))
        if spacing is None:
            spacing = max(clearance, diag / 40.0, 1e-3)
        pad = clearance + (_BAND_HI + 1.0) * spacing
        while True:
            axes = [np.arange(lo[k] - pad, hi[k] + pad + 1e-9, spacing) for k in range(3)]
            if np.prod([len(a) for a in axes]) <= _MAX_GRID_POINTS:
                break
            spacing *= 1.25
            pad = clearance + (_BAND_HI + 1.0) * spacing
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        if floor is not None:
            grid = grid[grid[:, 2] >= floor]
        d = surface.distance(grid)
        band = (d >= clearance + _BAND_LO * spacing) & (d <= clearance + _BAND_HI * spacing)
        band &= ~surface.inside(grid)
        nodes = grid[band]
        if len(nodes) < 2:
            raise RoadmapError("roadmap: no free-space node around the structure (spacing too coarse?)")
        pairs = cKDTree(nodes).query_pairs(r=spacing * 1.75, output_type="ndarray")
        if len(pairs):
            a, b = nodes[pairs[:, 0]], nodes[pairs[:, 1]]
            # The nodes' distances decide most edges without sampling (segments_keep: the
            # answers of segment_min_distance >= clearance).
            d_node = d[band]
            ok = surface.segments_keep(
                a, b, clearance, step=max(spacing / 4, 1e-3), d_a=d_node[pairs[:, 0]], d_b=d_node[pairs[:, 1]]
            )
            pairs = pairs[ok]
        lengths = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
        return cls(
            surface=surface,
            clearance=float(clearance),
            spacing=float(spacing),
            nodes=nodes,
            edges=pairs.reshape(-1, 2),
            lengths=lengths,
            floor=floor,
        )

    # ------------------------------------------------------------------ queries

    def segments_clear(self, a: np.ndarray, b: np.ndarray, *, fine: bool = False) -> np.ndarray:
        """``(S,) bool``: segment ``a[k] -> b[k]`` keeps ``clearance`` from the surface
        (and stays above the floor). ``a`` may broadcast as ``(1, 3)``. ``fine``: sample
        4x more densely (the check is conservative by about half a step, which matters
        for end points that sit just outside the clearance, e.g. in a narrow gap)."""
        a = np.atleast_2d(np.asarray(a, dtype=np.float64))
        b = np.atleast_2d(np.asarray(b, dtype=np.float64))
        a, b = kernel_operands(a, b)
        step = self._check_step() / (4.0 if fine else 1.0)
        ok = self.surface.segments_keep(a, b, self.clearance - 1e-9, step=step)
        if self.floor is not None:
            ok &= (a[:, 2] >= self.floor - 1e-9) & (b[:, 2] >= self.floor - 1e-9)
        return ok

    def _check_step(self) -> float:
        return max(min(self.spacing, max(self.clearance, 1e-3)) / 4, 1e-3)

    def path(self, a: np.ndarray, b: np.ndarray, *, k_connect: int = 24) -> np.ndarray:
        """Short clear polyline ``(W, 3)`` from ``a: (3,)`` to ``b: (3,)`` (both included).

        Raises :class:`RoadmapError` when no clear path is found.
        """
        a = np.asarray(a, dtype=np.float64).reshape(3)
        b = np.asarray(b, dtype=np.float64).reshape(3)
        if self.segments_clear(a[None], b[None], fine=True)[0]:
            return np.stack([a, b])
        K = len(self.nodes)
        tree = cKDTree(self.nodes)
        k = min(k_connect, K)
        ends = []
        for end in (a, b):
            # Nearest nodes first; in a recess of the structure look further out.
            for kk in (k, min(8 * k, K)):
                dist, idx = tree.query(end, k=kk)
                idx = np.atleast_1d(idx)
                dist = np.atleast_1d(dist)
                ok = self.segments_clear(end[None], self.nodes[idx], fine=True)
                if ok.any() or kk == K:
                    break
            if not ok.any():
                raise RoadmapError(f"roadmap: no clear connection from {np.round(end, 2).tolist()} to the roadmap")
            ends.append((idx[ok], dist[ok]))
        # Augmented graph: node K is a, node K+1 is b.
        rows = [self.edges[:, 0], ends[0][0] * 0 + K, ends[1][0]]
        cols = [self.edges[:, 1], ends[0][0], ends[1][0] * 0 + K + 1]
        w = [self.lengths, ends[0][1], ends[1][1]]
        graph = coo_matrix(
            (np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(K + 2, K + 2)
        ).tocsr()
        dist, pred = dijkstra(graph, directed=False, indices=K, return_predecessors=True)
        if not np.isfinite(dist[K + 1]):
            raise RoadmapError("roadmap: the two points are not connected around the structure")
        chain = [K + 1]
        while chain[-1] != K:
            chain.append(pred[chain[-1]])
        chain.reverse()
        all_pts = np.vstack([self.nodes, a[None], b[None]])
        return self.shortcut(all_pts[chain])

    def shortcut(self, waypoints: np.ndarray) -> np.ndarray:
        """Drop intermediate waypoints while the straight segment stays clear (greedy,
        farthest visible first). ``waypoints: (W, 3)``."""
        out = [waypoints[0]]
        i = 0
        W = len(waypoints)
        while i < W - 1:
            later = waypoints[i + 1 :]
            ok = self.segments_clear(waypoints[i][None], later)
            # The next waypoint is always reachable (a roadmap edge); take the farthest clear one.
            j = i + 1 + (int(np.flatnonzero(ok)[-1]) if ok.any() else 0)
            out.append(waypoints[j])
            i = j
        return np.asarray(out)

    @staticmethod
    def length(waypoints: np.ndarray) -> float:
        """Length of a polyline ``(W, 3)``, m."""
        return float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum()) if len(waypoints) > 1 else 0.0
