"""A triangle surface from scanned points, for occlusion, clearance and the roadmap.

- :func:`splat_surface`: one small square (two triangles) per point, in its tangent plane, wide
  enough to overlap its neighbours; needs no normal orientation, so it is what the
  orientation votes ray cast against, and it fills in where Poisson loses thin parts;
- :func:`reconstruct_surface`: screened Poisson (open3d) from the oriented points, trimmed
  where the octree density is low and where the surface strays from the data (Poisson closes
  every hole with a membrane; a membrane over an unscanned side would block views that are
  not blocked), plus a splat per point, set half a spacing inside (Poisson rounds corners and
  loses parts thinner than the noise, such as panels). The open boundary left by the trimming
  is reported as holes;
- :class:`CloudSurfaceQuery`: the structure's :class:`planner.geometry.surface.SurfaceQuery`
  over that surface; its distances are the smaller of the distance to the surface and to the
  raw points, a conservative clearance where the surface is trimmed or smoothed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from typing import TYPE_CHECKING

import numpy as np

from planner.geometry.surface import SurfaceQuery, o3d_tensor, raycasting_scene, segment_samples

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = ["splat_surface", "reconstruct_surface", "SurfaceReport", "CloudSurfaceQuery", "RayCaster"]


def splat_surface(points: np.ndarray, normals: np.ndarray, radius: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (4P, 3), faces (2P, 3))``: a square of half-width ``radius`` (m, scalar or
    (P,)) around each point, in the plane normal to its (unoriented) normal."""
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(normals, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(normals, a)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(points),))[:, None]
    v = np.stack([points + r * a, points + r * b, points - r * a, points - r * b], axis=1).reshape(-1, 3)
    base = 4 * np.arange(len(points))[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    return v, f.astype(np.int64)


class RayCaster:
    """First-hit distances against a triangle set (open3d ``RaycastingScene``, float32 about the
    box centre)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.origin = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        self._scene = raycasting_scene(vertices, faces, self.origin)

    def __call__(self, origins: np.ndarray, dirs: np.ndarray, reach: float) -> np.ndarray:
        """``(R,)`` distance along unit ``dirs`` from ``origins`` to the first hit; inf if none."""
        rays = np.concatenate([origins - self.origin, dirs], axis=1).astype(np.float32)
        t = self._scene.cast_rays(o3d_tensor(rays))["t_hit"].numpy().astype(np.float64)
        t[t > reach] = np.inf
        return t


@dataclass
class SurfaceReport:
    """How the surface was made."""

    method: str
    """"poisson+splats" or "splats"."""
    poisson_depth: int
    """Octree depth of the Poisson solve (0: not run)."""
    triangles: int
    """Triangles of the trimmed Poisson surface."""
    splats: int
    """Points the trimmed Poisson surface does not come near (every point has a splat)."""
    trimmed_fraction: float
    """Share of the Poisson triangles removed (low density or far from the data)."""
    holes: int
    """Boundary loops of the trimmed Poisson surface (holes in the data: shadows, the base)."""
    hole_perimeter_m: float
    """Total length of those boundaries, m."""
    warnings: list[str] = field(default_factory=list)
    """Things worth telling the user."""


def reconstruct_surface(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    spacing: float,
    oriented: np.ndarray | None = None,
    splat_radius: float | np.ndarray | None = None,
    depth: int | None = None,
    max_depth: int = 8,
    density_quantile: float = 0.02,
    max_gap: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, SurfaceReport]:
    """Screened Poisson surface of oriented ``points (P, 3)`` / ``normals (P, 3)`` (spacing about
    ``spacing`` m), trimmed and completed with splats (see the module doc). Only the points
    marked ``oriented`` (default: all) enter the Poisson solve (a wrong sign dents it); every point
    the trimmed surface misses gets a splat. ``depth``: octree depth (default: a cell of about two
    spacings, at most ``max_depth``: each level costs ~4x). ``max_gap``: triangles farther than
    ``max_gap`` cells from every point are removed. Returns ``(vertices, faces, report)``."""
    import open3d as o3d

    warnings: list[str] = []
    extent = float(np.ptp(points, axis=0).max())
    if depth is None:
        # An octree cell of about two point spacings, within what a solve costs.
        depth = int(np.clip(np.ceil(np.log2(extent / (2.0 * spacing))), 5, max_depth))
    cell = extent / 2**depth
    splat_radius = 1.25 * spacing if splat_radius is None else splat_radius
    use = np.ones(len(points), dtype=bool) if oriented is None else oriented
    origin = points.mean(axis=0)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(points[use] - origin)
    pc.normals = o3d.utility.Vector3dVector(normals[use])
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth, linear_fit=True)
    v = np.asarray(mesh.vertices, dtype=np.float64) + origin
    f = np.asarray(mesh.triangles, dtype=np.int64)
    density_values = np.asarray(density, dtype=np.float64)
    n_poisson = len(f)
    if len(f):
        from scipy.spatial import cKDTree  # deferred: scipy only for point clouds

        tree = cKDTree(points)
        low = density_values < np.quantile(density_values, density_quantile)
        centroid = v[f].mean(axis=1)
        gap = max_gap * max(cell, spacing)
        far = tree.query(centroid, distance_upper_bound=gap)[0] > gap
        drop = low[f].any(axis=1) | far
        f = f[~drop]
        used, f = np.unique(f, return_inverse=True)
        f = f.reshape(-1, 3)
        v = v[used]
    trimmed = 1.0 - len(f) / n_poisson if n_poisson else 1.0
    holes, perimeter = _boundary_loops(v, f)
    # Every point also gets a splat, half a spacing inside along its oriented normal: the data
    # itself then blocks rays (Poisson rounds corners and thin edges off), yet a camera ray to
    # a landmark on the data surface does not graze its neighbours' splats.
    if len(f):
        uncovered = SurfaceQuery.from_mesh(v, f).distance(points) > max(1.5 * spacing, 0.5 * cell)
    else:
        uncovered = np.ones(len(points), dtype=bool)
    inward = np.where(use[:, None], -0.5 * spacing * normals, 0.0)
    radius = np.broadcast_to(np.asarray(splat_radius, dtype=np.float64), (len(points),)).copy()
    # A point whose normal is not trusted has a splat in a plane that may be tilted: as wide as
    # sparse scan lines are apart, it stands up off the surface and hides the landmarks around
    # it from cameras above (a ghost ceiling over a bridge deck): it gets a narrow one (such
    # points sit on edges and corners, which Poisson rounds off: rays there need a splat).
    doubtful = ~use
    radius[doubtful] = np.minimum(radius[doubtful], 2.5 * spacing)
    sv, sf = splat_surface(points + inward, normals, radius)
    if uncovered.mean() > 0.2:
        warnings.append(
            f"{100 * uncovered.mean():.0f} % of the points are not on the Poisson surface "
            "(thin parts or sparse data); they are represented by splats"
        )
    if holes:
        warnings.append(f"the surface has {holes} holes (unscanned areas, total boundary {perimeter:.1f} m)")
    vertices = np.concatenate([v, sv]) if len(sv) else v
    faces = np.concatenate([f, sf + len(v)]) if len(sf) else f
    report = SurfaceReport(
        "poisson+splats" if len(f) else "splats",
        depth,
        len(f),
        int(uncovered.sum()),
        float(trimmed),
        holes,
        perimeter,
        warnings,
    )
    return vertices, faces, report


def _boundary_loops(v: np.ndarray, f: np.ndarray) -> tuple[int, float]:
    """Number of boundary loops (connected sets of edges used by one face) and their length, m."""
    if len(f) == 0:
        return 0, 0.0
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    border = uniq[counts == 1]
    if len(border) == 0:
        return 0, 0.0
    nodes, idx = np.unique(border, return_inverse=True)
    idx = idx.reshape(-1, 2)
    g = coo_matrix((np.ones(len(idx)), (idx[:, 0], idx[:, 1])), shape=(len(nodes), len(nodes)))
    n_loops, _ = connected_components(g, directed=False)
    length = float(np.linalg.norm(v[border[:, 0]] - v[border[:, 1]], axis=1).sum())
    return int(n_loops), length


_BOUND_EPS = 0.05
"""Relative error of the approximate raw-point distances that bound a segment's samples."""
_MEMO_SIZE = 500_000
"""Segments (and points) whose minimum distance a :class:`CloudSurfaceQuery` keeps (~100 bytes each)."""


class CloudSurfaceQuery(SurfaceQuery):
    """The :class:`SurfaceQuery` of a point-cloud structure: rays and closest points against the
    reconstructed ``vertices (V, 3)`` / ``faces (F, 3)``; distances (and so clearances and
    segment distances) the smaller of the distance to that surface and to the raw ``points (P, 3)``."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, points: np.ndarray):
        super().__init__(vertices=vertices, faces=faces)
        self.points = np.asarray(points, dtype=np.float64)
        from scipy.spatial import cKDTree  # deferred: scipy only for point clouds

        self._raw_tree = cKDTree(self.points - self.origin)
        # Splats and membranes make no closed solid: "inside" is not defined.
        self.closed = False
        sample = self.points[:: max(1, len(self.points) // 5000)] - self.origin
        d, _ = self._raw_tree.query(sample, k=min(2, len(self.points)))
        spacing = float(np.median(d.reshape(len(sample), -1)[:, -1])) if len(sample) > 1 else 0.0
        self.target_margin = 1.5 * spacing
        """Least distance before a target at which a hit counts as blocking, m: a landmark is a
        (noisy) data point, and the surface passes within about a spacing of it (Poisson
        smooths, splats sit half a spacing inside); a hit there is the landmark's own surface."""
        self.reach, loose = _surface_reach(self.vertices, self.faces, self._raw_tree, self.origin)
        """Farthest any point of the surface but the ``loose`` triangles is from a raw point, m (an
        upper bound): the distance to the surface is at least the raw-point distance less this
        (or the distance to a loose triangle), which is what lets :meth:`segment_min_distance`
        skip the closest-point queries far from the minimum."""
        self._segment_memo: dict[bytes, float] = {}
        self._point_memo: dict[bytes, float] = {}
        self._loose = SurfaceQuery.from_mesh(self.vertices, self.faces[loose]) if loose.any() else None

    def visible(self, origins: np.ndarray, targets: np.ndarray, *, target_margin: float = 1e-3) -> np.ndarray:
        """As :meth:`SurfaceQuery.visible`, with a margin of at least ``target_margin`` (the
        attribute: 1.5 point spacings)."""
        return super().visible(origins, targets, target_margin=max(target_margin, self.target_margin))

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Unsigned distance ``(N,)`` from ``p: (N, 3)`` to the surface or the nearest raw point."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros(0)
        # Remembered per point, like the segments: the same transit ends and levels come back.
        keys = np.ascontiguousarray(p).view("V24").ravel().tolist()
        memo = self._point_memo
        out = np.array([memo.get(k, np.nan) for k in keys])
        todo = np.flatnonzero(np.isnan(out))
        if len(todo):
            d_raw, _ = self._raw_tree.query(p[todo] - self.origin)
            out[todo] = np.minimum(super().distance(p[todo]), d_raw)
            if len(memo) + len(todo) > _MEMO_SIZE:
                memo.clear()
            memo.update(zip((keys[i] for i in todo), out[todo].tolist()))
        return out

    def segment_min_distance(self, a: np.ndarray, b: np.ndarray, *, step: float = 0.25) -> np.ndarray:
        """As :meth:`SurfaceQuery.segment_min_distance` (the same samples, the same result), with
        closest points on the surface only where they can matter. The raw-point distance ``r``
        (a KD-tree query, several times cheaper than a closest point on the splats, whose
        squares overlap) bounds the distance: ``r - reach <= d <= r``. A sample whose lower
        bound, and whose pair terms' lower bounds, stay above the segment's upper bound cannot
        set the minimum: it keeps ``r``; the other samples and their neighbours get ``d``."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        if len(a) == 0:
            return np.zeros(0)
        # The same legs come back many times (a fleet's de-confliction re-plans the same
        # transits in every round, each export format validates the same inspection legs):
        # results are kept per segment and step.
        keys = np.ascontiguousarray(np.hstack([a, b, np.full((len(a), 1), float(step))])).view("V56").ravel().tolist()
        memo = self._segment_memo
        out = np.array([memo.get(k, np.nan) for k in keys])
        todo = np.flatnonzero(np.isnan(out))
        if len(todo):
            out[todo] = self._segment_min_distance(a[todo], b[todo], step)
            if len(memo) + len(todo) > _MEMO_SIZE:
                memo.clear()
            memo.update(zip((keys[i] for i in todo), out[todo].tolist()))
        return out

    def _segment_min_distance(self, a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
        pts, seg_id, _local_k, _n_sub, h = segment_samples(a, b, step)
        same = seg_id[1:] == seg_id[:-1]

        def segment_minimum(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            # Per segment the least sample and Lipschitz pair bound (the base class's rule);
            # also each pair's bound, for the pruning.
            pair = np.where(same, 0.5 * (d[1:] + d[:-1] - h[1:]), np.inf)
            out = np.full(len(a), np.inf)
            np.minimum.at(out, seg_id, d)
            np.minimum.at(out, seg_id[1:], pair)
            return out, pair

        # An approximate nearest raw point (within 1 + eps of the nearest: a far query then
        # visits a few KD-tree leaves, not every nearly equidistant point) is still a raw point.
        d, _ = self._raw_tree.query(pts - self.origin, eps=_BOUND_EPS)
        upper, _ = segment_minimum(d)  # the distance is at most this
        low = d / (1.0 + _BOUND_EPS) - self.reach
        if self._loose is not None:
            low = np.minimum(low, self._loose.distance(pts))
        _, low_pair = segment_minimum(low)
        bound = upper[seg_id]
        need = low <= bound
        need[1:] |= low_pair <= bound[1:]
        need[:-1] |= low_pair <= bound[:-1]
        # A pair term needs both of its samples exact.
        need[1:] |= need[:-1] & same
        need[:-1] |= need[1:] & same
        if need.any():
            d[need] = self.distance(pts[need])
        out, _ = segment_minimum(d)
        out[self.segments_cross(a, b)] = 0.0
        return np.maximum(out, 0.0)


def _surface_reach(
    vertices: np.ndarray, faces: np.ndarray, raw_tree: "cKDTree", origin: np.ndarray, share: float = 0.005
) -> tuple[float, np.ndarray]:
    """``(reach, loose (F,) bool)``: an upper bound (m) on the distance from any point of the
    triangles not ``loose`` to the nearest point of ``raw_tree`` (coordinates about ``origin``),
    and the widest ``share`` of the triangles (sparse splats, Poisson membranes over gaps), left
    out so that they do not set the bound for all. A triangle lies within the ball about any
    point that holds its three corners (convexity); the candidates are the raw points nearest
    to its centroid and to each corner."""
    if len(faces) == 0:
        return 0.0, np.zeros(0, dtype=bool)
    local = vertices - origin
    corners = local[faces]  # (F, 3, 3)
    bound = np.full(len(faces), np.inf)
    for probe in (corners.mean(axis=1), local):
        _, idx = raw_tree.query(probe)
        nearest = raw_tree.data[idx]
        if probe is local:  # the raw point nearest each corner, tried for its triangles
            for k in range(3):
                far = np.linalg.norm(corners - nearest[faces[:, k]][:, None, :], axis=2).max(axis=1)
                bound = np.minimum(bound, far)
        else:
            bound = np.minimum(bound, np.linalg.norm(corners - nearest[:, None, :], axis=2).max(axis=1))
    reach = float(np.quantile(bound, 1.0 - share))
    loose = bound > reach
    return reach, loose
