"""Distance, clearance and visibility queries against a structure's surface.

One :class:`SurfaceQuery` wraps either a triangle mesh or a point cloud (scipy ``cKDTree``;
the surface is the points, so distances are to the nearest point). A mesh of up to
:data:`SMALL_MESH_FACES` triangles is queried by :class:`planner.geometry.small_mesh.SmallMesh`
(float64: no open3d import, ~1 s of CPU, and no 0.2 ms fixed cost per query) when numba is
installed (compiled kernels; their numpy reference under ``PLANNER_JIT=0``, the same numbers,
~50x slower), a larger one -- or any mesh without numba -- by an open3d ``RaycastingScene``.
The closest points of a larger mesh of up to :data:`CLOSEST_MESH_FACES` triangles come from a
:class:`~planner.geometry.small_mesh.SmallMesh` too (its rays stay on open3d, whose threaded
Embree casts the thousands of line-of-sight rays of a refresh faster than the compiled walk):
a planner step asks for the closest points of a few agents at a time, where open3d's fixed
cost per call (~0.14 ms, the turbine) is ~50 queries of the compiled walk.
Every planner and the mission validator use it for clearance, and the camera perception
model for occlusion.

Coordinates are shifted by ``origin`` (the centre of the bounding box) before they reach
open3d, which works in float32, so that structures far from the origin keep millimetre
precision.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner._jit import kernel_operands, kernels_available

__all__ = [
    "CLOSEST_MESH_FACES",
    "LIPSCHITZ_SLACK",
    "SMALL_MESH_FACES",
    "SurfaceQuery",
    "o3d_tensor",
    "raycasting_scene",
]

SMALL_MESH_FACES = 8192
"""Meshes with at most this many triangles use :class:`planner.geometry.small_mesh.SmallMesh`
(the thesis sinusoid has 5,120; the wind turbine asset, 11,916, casts its rays on open3d)."""

CLOSEST_MESH_FACES = 1_000_000
"""Meshes with more triangles than :data:`SMALL_MESH_FACES` and at most this many get their
closest points from a :class:`planner.geometry.small_mesh.SmallMesh` (when numba is installed)
and their rays from open3d; larger ones everything from open3d (the hierarchy and its triangle
copies take ~150 bytes a face)."""

_COARSE = 8
"""segment_min_distance queries every ``_COARSE``-th sample first."""
_CROSS_CHECK_BELOW = 1e-2
"""m: segment_min_distance casts the ray of a segment only when its bound is below this (a
segment that crosses the surface has a bound <= 0 up to float32 rounding, ~1e-6 m)."""
LIPSCHITZ_SLACK = 1e-4
"""m: a stretch is queried unless its Lipschitz bound beats the segment's best by this much
(open3d computes in float32: its distances are 1-Lipschitz only to ~1e-6 m)."""


def o3d_tensor(array: np.ndarray) -> Any:
    """An open3d tensor copied from ``array`` (float32 or int32; open3d's stubs type its numpy
    constructor too narrowly for a checker, hence the ``Any``)."""
    import open3d as o3d

    return o3d.core.Tensor(array)  # type: ignore[call-overload]


def raycasting_scene(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray) -> Any:
    """An open3d ``RaycastingScene`` of ``vertices: (V, 3) float`` and ``faces: (F, 3) int``, in
    float32 about ``origin: (3,)`` (float32 keeps millimetres only near the origin)."""
    import open3d as o3d

    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d_tensor((vertices - origin).astype(np.float32))
    mesh.triangle.indices = o3d_tensor(faces.astype(np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene


class SurfaceQuery:
    """Nearest-surface and ray queries.

    Build with :meth:`from_mesh` (``vertices: (V, 3) float``, ``faces: (F, 3) int``) or
    :meth:`from_points` (``points: (P, 3) float``). All query methods take and return
    float64 arrays in the structure's frame.
    """

    def __init__(
        self,
        *,
        vertices: np.ndarray | None = None,
        faces: np.ndarray | None = None,
        points: np.ndarray | None = None,
        point_radius: float = 0.0,
    ):
        if vertices is not None:
            vertices = np.asarray(vertices, dtype=np.float64)
            self.faces = np.asarray(faces, dtype=np.int64)
            self.vertices = vertices
            self.origin = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
            self.kind = "mesh"
            self._scene = None
            self._small = None
            self._closest_mesh = None
            """The :class:`~planner.geometry.small_mesh.SmallMesh` that answers :meth:`closest`
            (``_small`` itself for a small mesh; None: open3d's scene does)."""
            n_faces = len(self.faces)
            if 0 < n_faces <= SMALL_MESH_FACES and kernels_available():
                # deferred: numpy-only unless the mesh is small enough for it
                from planner.geometry.small_mesh import SmallMesh

                self._small = self._closest_mesh = SmallMesh(vertices - self.origin, self.faces)
            else:
                self._scene = raycasting_scene(vertices, self.faces, self.origin)
                if 0 < n_faces <= CLOSEST_MESH_FACES and kernels_available():
                    # deferred: as above (numba's kernels only when they are available)
                    from planner.geometry.small_mesh import SmallMesh

                    # Compiled whatever PLANNER_JIT says: the numpy walk takes ~0.7 ms a
                    # point on the turbine, and open3d instead would give the numpy path of
                    # the planners other (float32) numbers than the compiled one.
                    self._closest_mesh = SmallMesh(vertices - self.origin, self.faces, compiled=True)
            self._tree = None
            self.closed = _is_closed(vertices, self.faces)
        elif points is not None:
            points = np.asarray(points, dtype=np.float64)
            self.points = points
            self.origin = 0.5 * (points.min(axis=0) + points.max(axis=0))
            self.kind = "points"
            # deferred: scipy only for point clouds
            from scipy.spatial import cKDTree

            self._tree = cKDTree(points - self.origin)
            self._scene = None
            self._small = None
            self._closest_mesh = None
            self.closed = False
            # A point cloud has no surface between its points; treat each point as a ball of
            # this radius for ray blocking (about the sampling spacing).
            if point_radius <= 0:
                d, _ = self._tree.query(points[: min(len(points), 2000)] - self.origin, k=2)
                point_radius = float(np.median(d[:, 1])) if len(points) > 1 else 0.05
            self.point_radius = point_radius
        else:
            raise ValueError("SurfaceQuery needs vertices+faces or points")

    @classmethod
    def from_mesh(cls, vertices: np.ndarray, faces: np.ndarray) -> "SurfaceQuery":
        return cls(vertices=vertices, faces=faces)

    @classmethod
    def from_points(cls, points: np.ndarray, point_radius: float = 0.0) -> "SurfaceQuery":
        return cls(points=points, point_radius=point_radius)

    # ------------------------------------------------------------------ distances

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest surface points of ``p: (N, 3)``.

        Returns ``(distance (N,), closest (N, 3), normal (N, 3))``; for meshes the normal is
        the face normal of the closest triangle (its sign follows the face winding), for
        point clouds the unit vector from the closest point to the query.
        """
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        local = p - self.origin
        if self._closest_mesh is not None:
            dist, c, face = self._closest_mesh.closest(local)
            return dist, c + self.origin, self._closest_mesh.normals[face]
        if self._scene is not None:
            ans = self._scene.compute_closest_points(o3d_tensor(local.astype(np.float32)))
            c = ans["points"].numpy().astype(np.float64)
            normal = ans["primitive_normals"].numpy().astype(np.float64)
            dist = np.linalg.norm(local - c, axis=1)
            return dist, c + self.origin, normal
        assert self._tree is not None  # a point-cloud query
        dist, idx = self._tree.query(local)
        c = self._tree.data[idx]
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = (local - c) / dist[:, None]
        normal[~np.isfinite(normal)] = 0.0
        return dist, c + self.origin, normal

    @property
    def ray_check_below(self) -> float:
        """A segment whose Lipschitz bound on its distance is below this (m) may cross the
        surface (a point cloud has gaps up to ``point_radius`` wide): only such segments cast
        a ray in :meth:`segment_min_distance`, and may then be answered 0."""
        return _CROSS_CHECK_BELOW + (self.point_radius if self.kind == "points" else 0.0)

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Unsigned distance ``(N,)`` from ``p: (N, 3)`` to the surface."""
        return self.closest(p)[0]

    def inside(self, p: np.ndarray) -> np.ndarray:
        """``(N,) bool``: inside a closed mesh (parity of ray crossings). Always False for
        point clouds and open meshes (a floor plate, a facade), which have no inside: the
        parity test would call points beside them "inside" at random."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if self.kind != "mesh" or not self.closed or len(p) == 0:
            return np.zeros(len(p), dtype=bool)
        if self._scene is None:
            # A closed small mesh: open3d's parity test, built at the first inside() call.
            self._scene = raycasting_scene(self.vertices, self.faces, self.origin)
        occ = self._scene.compute_occupancy(o3d_tensor((p - self.origin).astype(np.float32)))
        return occ.numpy().astype(bool)

    def segment_min_distance(self, a: np.ndarray, b: np.ndarray, *, step: float = 0.25) -> np.ndarray:
        """Minimum distance to the surface along each segment ``a[k] -> b[k]``.

        ``a, b: (S, 3)``; returns ``(S,)``. Samples each segment every ``step`` metres and
        then refines: between two samples at distances d0, d1 and spacing h, the true
        minimum is at least ``(d0 + d1 - h) / 2`` (the distance is 1-Lipschitz), which the
        result never exceeds, so it is conservative. A segment that crosses the surface
        returns 0.

        The samples are queried coarse to fine (every ``_COARSE``-th first): a stretch
        between two coarse samples whose Lipschitz bound is above the segment's smallest
        coarse distance cannot hold the minimum, so its samples are not queried; and only
        segments whose bound is within ``_CROSS_CHECK_BELOW`` of 0 (of ``point_radius``
        for a point cloud) cast a ray (the others cannot cross the surface) -- the result is the one of querying every sample and
        casting every ray.
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        if len(a) == 0:
            return np.zeros(0)
        pts, seg_id, local_k, n_sub, h = segment_samples(a, b, step)
        d = self._sample_distances(pts, seg_id, local_k, n_sub, h)
        # Lipschitz lower bound between consecutive samples of the same segment.
        same = seg_id[1:] == seg_id[:-1]
        lower = np.where(same, 0.5 * (d[1:] + d[:-1] - h[1:]), np.inf)
        out = np.full(len(a), np.inf)
        np.minimum.at(out, seg_id, d)
        np.minimum.at(out, seg_id[1:], lower)
        # A segment that crosses the surface has d = 0 between two samples, so its bound is
        # <= 0 (up to the distances' float32 rounding): only segments whose bound is about
        # that small can cross, and only they need a ray. A point cloud blocks rays within
        # point_radius of its points: there the bound is below that radius.
        reach = self.ray_check_below
        near = np.flatnonzero(out < reach)
        if len(near):
            out[near[self.segments_cross(a[near], b[near])]] = 0.0
        return np.maximum(out, 0.0)

    def segments_keep(
        self,
        a: np.ndarray,
        b: np.ndarray,
        clearance: float,
        *,
        step: float = 0.25,
        d_a: np.ndarray | None = None,
        d_b: np.ndarray | None = None,
    ) -> np.ndarray:
        """``(S,) bool``: ``segment_min_distance(a, b, step=step) >= clearance``, the same
        answers, deciding from the ends alone every segment whose ends are too far from the
        surface for the distance to fall to ``clearance`` in between: the distance is
        1-Lipschitz, so it is at least ``(d_a + d_b - length) / 2`` along the segment, a bound
        the sampled result never falls below (each pair term is at least it). A margin keeps
        clear of rounding and of the reach where the sampled check casts rays (a crossing
        segment there returns 0). ``d_a, d_b (S,)``: the ends' distances when known
        (:meth:`distance` otherwise)."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        if d_a is None or d_b is None:
            d = self.distance(np.vstack([a, b]))
            d_a, d_b = d[: len(a)], d[len(a) :]
        reach = self.ray_check_below
        bound = 0.5 * (np.asarray(d_a) + np.asarray(d_b) - np.linalg.norm(b - a, axis=1))
        sure = bound >= max(float(clearance), reach) + LIPSCHITZ_SLACK
        out = sure.copy()
        rest = np.flatnonzero(~sure)
        if len(rest):
            out[rest] = self.segment_min_distance(a[rest], b[rest], step=step) >= clearance
        return out

    def _sample_distances(
        self, pts: np.ndarray, seg_id: np.ndarray, local_k: np.ndarray, n_sub: np.ndarray, h: np.ndarray
    ) -> np.ndarray:
        """Distances ``(P,)`` of the samples ``pts`` of :meth:`segment_min_distance` (sample
        ``local_k`` of ``n_sub`` on segment ``seg_id``, spacing ``h``), ``inf`` where a
        sample cannot change its segment's result. Every sample's distance is at least
        ``(d0 + d1 - H) / 2`` between coarse samples at d0, d1 a stretch ``H`` apart, and
        each bound between two samples of it at least that minus ``h / 2``; stretches where
        this exceeds the smallest coarse distance of the segment are skipped (with a margin
        for open3d's float32 rounding)."""
        coarse = (local_k % _COARSE == 0) | (local_k == n_sub)
        if coarse.all():
            return self._distinct_distances(pts)
        d = np.full(len(pts), np.inf)
        ci = np.flatnonzero(coarse)
        d[ci] = self._distinct_distances(pts[ci])
        upper = np.full(int(seg_id[-1]) + 1, np.inf)
        np.minimum.at(upper, seg_id[ci], d[ci])
        # Consecutive coarse samples of one segment bound a stretch.
        same = seg_id[ci[1:]] == seg_id[ci[:-1]]
        span = (local_k[ci[1:]] - local_k[ci[:-1]]) * h[ci[1:]]
        bound = 0.5 * (d[ci[1:]] + d[ci[:-1]] - span) - 0.5 * h[ci[1:]]
        refine = same & (bound < upper[seg_id[ci[1:]]] + LIPSCHITZ_SLACK)
        if refine.any():
            lo, hi = ci[:-1][refine], ci[1:][refine]
            counts = hi - lo - 1
            inner = np.repeat(lo + 1, counts) + (
                np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
            )
            if len(inner):
                d[inner] = self.distance(pts[inner])
        return d

    def _distinct_distances(self, pts: np.ndarray) -> np.ndarray:
        """:meth:`distance` of ``pts: (P, 3)``, each run of equal consecutive points queried
        once: a polyline's segments end where the next one starts (``a + (b - a)`` is ``b``
        exactly for nearby points), so its samples come in pairs (the clearance of a
        trajectory: half the queries). A query's answer does not depend on the others of
        its batch, so the distances are those of querying every point."""
        if len(pts) > 1:
            repeat = (pts[1:] == pts[:-1]).all(axis=1)
            if repeat.any():
                first = np.flatnonzero(np.concatenate([[True], ~repeat]))
                return np.repeat(self.distance(pts[first]), np.diff(np.append(first, len(pts))))
        return self.distance(pts)

    # ------------------------------------------------------------------ rays

    def segments_cross(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``(S,) bool``: the open segment ``a[k] -> b[k]`` hits the surface."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        return self.first_hit_fraction(a, b) < 1.0

    def first_hit_fraction(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Fraction in [0, 1] along ``a -> b`` of the first surface hit; ``inf`` if none.

        ``a, b: (S, 3)`` (``a`` may broadcast as ``(1, 3)``).
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        a, b = kernel_operands(a, b)
        d = b - a
        length = np.linalg.norm(d, axis=1)
        out = np.full(len(a), np.inf)
        ok = length > 1e-12
        if not ok.any():
            return out
        if self._small is not None:
            unit = d[ok] / length[ok, None]
            t_hit = self._small.first_hit(a[ok] - self.origin, unit, length[ok])
            frac = t_hit / length[ok]
            frac[~np.isfinite(frac) | (frac >= 1.0)] = np.inf
            out[ok] = frac
            return out
        if self._scene is not None:
            rays = np.concatenate([a[ok] - self.origin, d[ok] / length[ok, None]], axis=1).astype(np.float32)
            t_hit = self._scene.cast_rays(o3d_tensor(rays))["t_hit"].numpy().astype(np.float64)
            frac = t_hit / length[ok]
            frac[~np.isfinite(frac) | (frac >= 1.0)] = np.inf
            out[ok] = frac
            return out
        return self._points_first_hit(a[ok], b[ok], length[ok], out, ok)

    @property
    def casts_with_open3d(self) -> bool:
        """:meth:`visible` is this class's and casts the rays of :meth:`first_hit_fraction` on
        an open3d scene (a mesh larger than :data:`SMALL_MESH_FACES`, or any mesh without
        numba): see :meth:`hit_distances`. Not for a subclass with its own ``visible`` or
        ``first_hit_fraction`` (a scan's reconstructed surface blocks rays its own way)."""
        cls = type(self)
        own = cls.visible is SurfaceQuery.visible and cls.first_hit_fraction is SurfaceQuery.first_hit_fraction
        return own and self._small is None and self._scene is not None

    def hit_distances(self, rays: np.ndarray) -> np.ndarray:
        """``(S,) float32`` distance to the first hit (``inf``: none) of ``rays: (S, 6)
        float32`` (start in the frame shifted by ``origin``, unit direction): the open3d call
        :meth:`first_hit_fraction` makes, for callers that build the rays themselves (the
        inspection team's line-of-sight refresh). Needs :attr:`casts_with_open3d`."""
        if not self.casts_with_open3d or self._scene is None:
            raise ValueError("hit_distances needs the open3d scene of a large mesh")
        return self._scene.cast_rays(o3d_tensor(rays))["t_hit"].numpy()

    def _points_first_hit(self, a, b, length, out, ok):
        # March along each ray with the KD-tree: a ray is blocked where it passes within
        # point_radius of a point. Steps of point_radius keep this exact enough.
        r = self.point_radius
        n_steps = np.maximum(2, np.ceil(length / r).astype(int) + 1)
        frac_res = np.full(len(a), np.inf)
        idx = np.repeat(np.arange(len(a)), n_steps)
        starts = np.concatenate([[0], np.cumsum(n_steps)[:-1]])
        k = np.arange(len(idx)) - np.repeat(starts, n_steps)
        frac = k / np.repeat(n_steps - 1, n_steps)
        pts = a[idx] + frac[:, None] * (b - a)[idx] - self.origin
        dist, _ = self._tree.query(pts, distance_upper_bound=r)
        hit = np.isfinite(dist) & (frac > 1e-9) & (frac < 1 - 1e-9)
        np.minimum.at(frac_res, idx[hit], frac[hit])
        out[ok] = frac_res
        return out

    def visible(self, origins: np.ndarray, targets: np.ndarray, *, target_margin: float = 1e-3) -> np.ndarray:
        """``(S,) bool``: nothing blocks the straight line from ``origins[k]`` to ``targets[k]``.

        Hits within ``target_margin`` metres of the target (the target's own surface) do
        not count, so a landmark on the surface is visible from outside.
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        targets = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
        origins, targets = kernel_operands(origins, targets)
        length = np.linalg.norm(targets - origins, axis=1)
        frac = self.first_hit_fraction(origins, targets)
        margin = target_margin if self.kind == "mesh" else max(target_margin, 1.5 * self.point_radius)
        return ~(frac * length < length - margin)


def segment_samples(a: np.ndarray, b: np.ndarray, step: float):
    """Samples at most ``step`` apart, ends included, on the segments ``a -> b: (S, 3)``:
    ``pts (P, 3)``, and per sample its segment ``seg_id (P,)``, index on it ``local_k (P,)``,
    the segment's number of intervals ``n_sub (P,)`` and their length ``h (P,)``."""
    length = np.linalg.norm(b - a, axis=1)
    intervals = np.maximum(1, np.ceil(length / step).astype(int))
    seg_id = np.repeat(np.arange(len(a)), intervals + 1)
    starts = np.concatenate([[0], np.cumsum(intervals + 1)[:-1]])
    local_k = np.arange(len(seg_id)) - np.repeat(starts, intervals + 1)
    n_sub = np.repeat(intervals, intervals + 1)
    pts = a[seg_id] + (local_k / n_sub)[:, None] * (b - a)[seg_id]
    return pts, seg_id, local_k, n_sub, np.repeat(length / intervals, intervals + 1)


def _is_closed(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether every edge of the mesh is shared by exactly two faces, after merging
    vertices at equal positions (STL files repeat them per face).

    ``vertices: (V, 3) float``, ``faces: (F, 3) int``.
    """
    if len(faces) == 0:
        return False
    # Equal positions get one label: rows sorted lexicographically, a new label where a
    # row differs from the one before (np.unique(axis=0) does the same, ~10x slower).
    rounded = np.round(vertices, 9)
    order = np.lexsort(rounded.T[::-1])
    new = np.r_[True, np.any(rounded[order[1:]] != rounded[order[:-1]], axis=1)]
    merged = np.empty(len(vertices), dtype=np.int64)
    merged[order] = np.cumsum(new) - 1
    f = merged[faces]
    lo = np.minimum(f, np.roll(f, -1, axis=1)).ravel()  # edges (0 1), (1 2), (2 0)
    hi = np.maximum(f, np.roll(f, -1, axis=1)).ravel()
    keep = lo != hi
    _, counts = np.unique(lo[keep] * (int(merged.max()) + 1) + hi[keep], return_counts=True)
    return bool(len(counts)) and bool(np.all(counts == 2))
