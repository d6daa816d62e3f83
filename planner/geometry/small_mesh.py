"""Closest-point and ray queries against a small triangle mesh, in numpy (float64).

For meshes of up to a few thousand triangles (the thesis sinusoid surface has 5,120, the
thesis rooms 2) :class:`planner.geometry.surface.SurfaceQuery` uses this instead of an
open3d ``RaycastingScene``: importing open3d costs about a second of CPU (its pybind module
and the dash/plotly visualisation it imports itself) and each of its queries ~0.2 ms of fixed
cost, against a whole thesis plan of a few hundred milliseconds.

The triangles are grouped into leaves of at most :data:`LEAF_SIZE` by recursive median
splits of their centroids; each leaf has a bounding box. A query evaluates the exact
point-triangle distance (or ray-triangle intersection) only for the triangles of the leaves
whose box can still hold the answer, so the result is the one of testing every triangle
(``tests/planner/geometry/test_small_mesh.py`` checks it against the brute force and against
open3d, which computes in float32).
"""

from __future__ import annotations

import math

import numpy as np

from planner._jit import compiled, kernels_available

__all__ = ["LEAF_SIZE", "SmallMesh", "closest_on_triangles", "ray_triangle_t"]

LEAF_SIZE = 8
"""Triangles per leaf of the hierarchy (at most)."""

_CHUNK = 2048
"""Queries per batch (bounds the (queries, leaves) work arrays)."""


class SmallMesh:
    """Exact closest points and first ray hits on ``vertices: (V, 3) float``, ``faces: (F, 3)
    int`` (F >= 1), in the frame of the vertices."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, compiled: bool | None = None):
        """``compiled``: query with the compiled kernels (True: whenever they are available,
        whatever ``PLANNER_JIT`` says; None: as ``PLANNER_JIT`` says; False: the numpy path)."""
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError("SmallMesh needs faces of shape (F, 3) with F >= 1")
        self.a, self.b, self.c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(self.b - self.a, self.c - self.a)
        norm = np.linalg.norm(cross, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.normals = np.where(norm[:, None] > 0, cross / norm[:, None], 0.0)
        """(F, 3) unit face normals (their sign follows the winding; 0 for a degenerate face)"""
        self.tree = _bvh(self.a, self.b, self.c)
        # The numpy path walks the hierarchy a level at a time for all queries, then evaluates
        # the leaves' faces (padded to LEAF_SIZE with each leaf's first face) in one pass.
        leaf = np.flatnonzero(self.tree["left"] < 0)
        slot = np.minimum(np.arange(LEAF_SIZE)[None], self.tree["count"][leaf, None] - 1)
        self.leaf_faces = self.tree["perm"][self.tree["start"][leaf, None] + slot]
        self._leaf_row = np.full(len(self.tree["left"]), -1, dtype=np.int64)
        self._leaf_row[leaf] = np.arange(len(leaf))
        use = closest_kernel.enabled if compiled is None else (compiled and kernels_available())
        self._kernels = (closest_kernel.get(), first_hit_kernel.get()) if use else None
        t = self.tree
        # The triangles and the hierarchy, in the order both kernels take them.
        self._kernel_mesh = (
            self.a,
            self.b,
            self.c,
            *(t[k] for k in ("lo", "hi", "left", "right", "start", "count", "perm")),
        )

    # ------------------------------------------------------------------ distances

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``p: (N, 3)`` -> ``(distance (N,), closest point (N, 3), face index (N,))``; of
        triangles at the same distance, the lowest index."""
        p = np.ascontiguousarray(p, dtype=np.float64).reshape(-1, 3)
        dist = np.empty(len(p))
        point = np.empty((len(p), 3))
        face = np.empty(len(p), dtype=np.int64)
        if self._kernels is not None:
            self._kernels[0](p, *self._kernel_mesh, dist, point, face)
            return dist, point, face
        for s in range(0, len(p), _CHUNK):
            sl = slice(s, s + _CHUNK)
            dist[sl], point[sl], face[sl] = self._closest_chunk(p[sl])
        return dist, point, face

    def _closest_chunk(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(p)
        t = self.tree
        # An upper bound per query: the exact distance to the leaf reached by always taking
        # the child whose box is nearer.
        node = np.zeros(n, dtype=np.int64)
        while True:
            inner = np.flatnonzero(t["left"][node] >= 0)
            if not len(inner):
                break
            near_l, near_r = t["left"][node[inner]], t["right"][node[inner]]
            right_nearer = self._gap2(p[inner], near_r) < self._gap2(p[inner], near_l)
            node[inner] = np.where(right_nearer, near_r, near_l)
        first = self.leaf_faces[self._leaf_row[node]]
        q_first = np.repeat(np.arange(n), first.shape[1])
        upper = self._pair_distances(p[q_first], first.ravel())[0].reshape(n, -1).min(axis=1)
        # Every leaf whose box is within the bound (the compiled walk's test; a box at the
        # bound's distance stays in: rounding, and an extra leaf only costs its evaluation).
        bound = upper * upper * (1 + 1e-9) + 1e-300
        qi, li = self._leaves_where(lambda q, k: self._gap2(p[q], k) <= bound[q], n)
        size = self.leaf_faces.shape[1]
        q_pair = np.repeat(qi, size)
        f_pair = self.leaf_faces[li].ravel()
        d, c = self._pair_distances(p[q_pair], f_pair)
        order = np.lexsort((f_pair, d, q_pair))
        starts = np.flatnonzero(np.r_[True, q_pair[order][1:] != q_pair[order][:-1]])
        pick = order[starts]  # one per query (every query keeps at least its first leaf)
        return d[pick], c[pick], f_pair[pick]

    def _gap2(self, p: np.ndarray, node: np.ndarray) -> np.ndarray:
        """Squared distances ``(K,)`` from ``p: (K, 3)`` to the boxes of ``node: (K,)``."""
        gap = np.maximum(self.tree["lo"][node] - p, 0.0) + np.maximum(p - self.tree["hi"][node], 0.0)
        return np.einsum("ij,ij->i", gap, gap)

    def _leaves_where(self, keep, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The hierarchy walked for ``n`` queries at once, a level at a time: ``(query (K,),
        leaf row (K,))`` of every leaf reached through nodes where ``keep(query, node)``."""
        t = self.tree
        q, node = np.arange(n), np.zeros(n, dtype=np.int64)
        found_q, found_node = [], []
        while len(q):
            ok = keep(q, node)
            q, node = q[ok], node[ok]
            leaf = t["left"][node] < 0
            found_q.append(q[leaf])
            found_node.append(node[leaf])
            q_in, n_in = q[~leaf], node[~leaf]
            q, node = np.r_[q_in, q_in], np.r_[t["left"][n_in], t["right"][n_in]]
        return np.concatenate(found_q), self._leaf_row[np.concatenate(found_node)]

    def _pair_distances(self, p: np.ndarray, face: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = closest_on_triangles(p, self.a[face], self.b[face], self.c[face])
        return np.sqrt(((p - c) ** 2).sum(axis=1)), c

    # ------------------------------------------------------------------ rays

    def first_hit(self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """Distance ``t (S,)`` along ``origins + t * directions`` (unit ``directions: (S, 3)``)
        to the first triangle hit with ``0 < t <= t_max (S,)``; ``inf`` where none."""
        o = np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        t_max = np.ascontiguousarray(np.broadcast_to(np.asarray(t_max, dtype=np.float64), (len(o),)))
        out = np.full(len(o), np.inf)
        if self._kernels is not None:
            self._kernels[1](o, d, t_max, *self._kernel_mesh, out)
            return out
        for s in range(0, len(o), _CHUNK):
            sl = slice(s, s + _CHUNK)
            out[sl] = self._first_hit_chunk(o[sl], d[sl], t_max[sl])
        return out

    def _first_hit_chunk(self, o: np.ndarray, d: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        out = np.full(len(o), np.inf)
        t = self.tree
        pad = 1e-9 * (1.0 + np.abs(t["lo"]).max() + np.abs(t["hi"]).max())

        def crosses(q: np.ndarray, node: np.ndarray) -> np.ndarray:
            # Slab test (padded: the bounds are rounded, and an extra leaf only costs its
            # evaluation): the ray's parameter interval [t_in, t_out] inside the box.
            lo, hi = t["lo"][node] - pad, t["hi"][node] + pad
            oq, dq = o[q], d[q]
            with np.errstate(divide="ignore", invalid="ignore"):
                t0, t1 = (lo - oq) / dq, (hi - oq) / dq
            # A direction component of 0: no constraint inside the slab, no crossing outside.
            inside = (oq >= lo) & (oq <= hi)
            flat = dq == 0
            t_lo = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1)).max(axis=1)
            t_hi = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1)).min(axis=1)
            return (t_lo <= t_hi) & (t_hi > 0) & (t_lo <= t_max[q])

        qi, li = self._leaves_where(crosses, len(o))
        if len(qi) == 0:
            return out
        size = self.leaf_faces.shape[1]
        q_pair = np.repeat(qi, size)
        f_pair = self.leaf_faces[li].ravel()
        hit_t = ray_triangle_t(o[q_pair], d[q_pair], self.a[f_pair], self.b[f_pair], self.c[f_pair])
        hit_t[hit_t > t_max[q_pair]] = np.inf
        np.minimum.at(out, q_pair, hit_t)
        return out


def _bvh(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> dict[str, np.ndarray]:
    """A bounding-box hierarchy of the triangles: median splits of the centroids along their
    widest axis down to leaves of at most :data:`LEAF_SIZE`. Node ``k`` has the box
    ``lo[k], hi[k]``; an inner node its children ``left[k], right[k]``; a leaf ``left[k] = -1``
    and the faces ``perm[start[k] : start[k] + count[k]]``. Built a level at a time (every
    node of a level in one numpy pass over its faces)."""
    n_faces = len(a)
    centroid = (a + b + c) / 3.0
    tri_lo = np.minimum(np.minimum(a, b), c)
    tri_hi = np.maximum(np.maximum(a, b), c)
    capacity = 2 * max(1, -(-2 * n_faces // LEAF_SIZE)) + 1  # nodes: leaves hold >= LEAF_SIZE / 2
    lo, hi = np.empty((capacity, 3)), np.empty((capacity, 3))
    left = np.full(capacity, -1, dtype=np.int64)
    right = np.full(capacity, -1, dtype=np.int64)
    start = np.zeros(capacity, dtype=np.int64)
    count = np.zeros(capacity, dtype=np.int64)
    perm = np.arange(n_faces)
    # The nodes of the current level: their ids and face ranges [seg_lo, seg_hi) in perm.
    nodes, seg_lo, seg_hi = np.array([0]), np.array([0]), np.array([n_faces])
    n_nodes = 1
    while len(nodes):
        sizes = seg_hi - seg_lo
        face_seg = np.repeat(np.arange(len(nodes)), sizes)
        bounds = np.r_[0, np.cumsum(sizes)[:-1]]
        offsets = np.repeat(seg_lo - bounds, sizes) + np.arange(int(sizes.sum()))  # positions in perm
        faces = perm[offsets]
        lo[nodes] = np.minimum.reduceat(tri_lo[faces], bounds)
        hi[nodes] = np.maximum.reduceat(tri_hi[faces], bounds)
        start[nodes], count[nodes] = seg_lo, sizes
        split = sizes > LEAF_SIZE
        if not split.any():
            break
        # Widest centroid axis of each node; its faces sorted along it (stable) within the node.
        spread = np.maximum.reduceat(centroid[faces], bounds) - np.minimum.reduceat(centroid[faces], bounds)
        axis = np.argmax(spread, axis=1)
        key = centroid[faces, axis[face_seg]]
        order = np.lexsort((key, face_seg))
        perm[offsets] = faces[order]
        parents = nodes[split]
        half = sizes[split] // 2
        kids = n_nodes + 2 * np.arange(len(parents))
        left[parents], right[parents] = kids, kids + 1
        n_nodes += 2 * len(parents)
        mid = seg_lo[split] + half
        nodes = np.column_stack([kids, kids + 1]).ravel()
        seg_lo = np.column_stack([seg_lo[split], mid]).ravel()
        seg_hi = np.column_stack([mid, seg_hi[split]]).ravel()
    return {
        "lo": lo[:n_nodes],
        "hi": hi[:n_nodes],
        "left": left[:n_nodes],
        "right": right[:n_nodes],
        "start": start[:n_nodes],
        "count": np.where(left[:n_nodes] < 0, count[:n_nodes], 0),
        "perm": perm,
    }


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point ``(K, 3)`` of triangle ``(a[k], b[k], c[k])`` to ``p[k]`` (all ``(K, 3)``),
    by the Voronoi regions of the vertices, edges and face (Ericson, *Real-Time Collision
    Detection*, 5.1.5); a degenerate triangle gives its closest vertex or edge point."""
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = va + vb + vc
        out = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]
        # Later assignments win: the regions in reverse order of Ericson's tests.
        in_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out = np.where(in_bc[:, None], b + (c - b) * w_bc[:, None], out)
        in_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(in_ac[:, None], a + ac * (d2 / (d2 - d6))[:, None], out)
        out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
        in_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(in_ab[:, None], a + ab * (d1 / (d1 - d3))[:, None], out)
        out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
        out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        out[bad] = _closest_on_edges(p[bad], a[bad], b[bad], c[bad])
    return out


def _closest_on_edges(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point on the three edges (a degenerate triangle is its edges)."""
    best = np.full(len(p), np.inf)
    out = a.copy()
    for s, e in ((a, b), (b, c), (c, a)):
        se = e - s
        length2 = _dot(se, se)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(length2 > 0, np.clip(_dot(p - s, se) / length2, 0.0, 1.0), 0.0)
        x = s + t[:, None] * se
        dist2 = _dot(p - x, p - x)
        better = dist2 < best
        best = np.where(better, dist2, best)
        out[better] = x[better]
    return out


def ray_triangle_t(o: np.ndarray, d: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``t (K,)`` where ``o[k] + t d[k]`` crosses triangle ``(a[k], b[k], c[k])`` with ``t > 0``,
    ``inf`` where it does not (Moeller-Trumbore; edges and vertices count as the triangle's;
    a ray in the triangle's plane misses it)."""
    e1, e2 = b - a, c - a
    pv = np.cross(d, e2)
    det = _dot(e1, pv)
    scale = np.sqrt(_dot(e1, e1) * _dot(e2, e2))
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / det
        tv = o - a
        u = _dot(tv, pv) * inv
        qv = np.cross(tv, e1)
        v = _dot(d, qv) * inv
        t = _dot(e2, qv) * inv
        hit = (np.abs(det) > 1e-14 * scale) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(hit, t, np.inf)


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


# ---------------------------------------------------------------------------- compiled path
# Scalar versions of closest_on_triangles and ray_triangle_t (the same arithmetic in the
# same order) and a depth-first walk of the hierarchy, nearer child first, skipping boxes
# that cannot beat the best so far: the result is the numpy path's (the minimum over all
# triangles; ties to the lowest face index).

_STACK = 128
"""Walk stack depth (2 per level of a median-split tree: enough for 2**60 faces)."""


@compiled
def triangle_closest_kernel(px, py, pz, a, b, c, f):  # pragma: no cover - compiled
    """Closest point ``(x, y, z)`` of triangle ``f`` of ``a, b, c: (F, 3)`` to ``(px, py, pz)``."""
    abx, aby, abz = b[f, 0] - a[f, 0], b[f, 1] - a[f, 1], b[f, 2] - a[f, 2]
    acx, acy, acz = c[f, 0] - a[f, 0], c[f, 1] - a[f, 1], c[f, 2] - a[f, 2]
    apx, apy, apz = px - a[f, 0], py - a[f, 1], pz - a[f, 2]
    bpx, bpy, bpz = px - b[f, 0], py - b[f, 1], pz - b[f, 2]
    cpx, cpy, cpz = px - c[f, 0], py - c[f, 1], pz - c[f, 2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0 and d2 <= 0:
        return a[f, 0], a[f, 1], a[f, 2]
    if d3 >= 0 and d4 <= d3:
        return b[f, 0], b[f, 1], b[f, 2]
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        v = d1 / (d1 - d3) if d1 - d3 != 0 else math.nan
        x, y, z = a[f, 0] + abx * v, a[f, 1] + aby * v, a[f, 2] + abz * v
    elif d6 >= 0 and d5 <= d6:
        return c[f, 0], c[f, 1], c[f, 2]
    elif vb <= 0 and d2 >= 0 and d6 <= 0:
        w = d2 / (d2 - d6) if d2 - d6 != 0 else math.nan
        x, y, z = a[f, 0] + acx * w, a[f, 1] + acy * w, a[f, 2] + acz * w
    elif va <= 0 and d4 - d3 >= 0 and d5 - d6 >= 0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den != 0 else math.nan
        x = b[f, 0] + (c[f, 0] - b[f, 0]) * w
        y = b[f, 1] + (c[f, 1] - b[f, 1]) * w
        z = b[f, 2] + (c[f, 2] - b[f, 2]) * w
    else:
        den = va + vb + vc
        v = vb / den if den != 0 else math.nan
        w = vc / den if den != 0 else math.nan
        x = a[f, 0] + abx * v + acx * w
        y = a[f, 1] + aby * v + acy * w
        z = a[f, 2] + abz * v + acz * w
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return x, y, z
    # A degenerate triangle: its closest edge point.
    best = math.inf
    for e in range(3):
        if e == 0:
            sx, sy, sz, ex, ey, ez = a[f, 0], a[f, 1], a[f, 2], b[f, 0], b[f, 1], b[f, 2]
        elif e == 1:
            sx, sy, sz, ex, ey, ez = b[f, 0], b[f, 1], b[f, 2], c[f, 0], c[f, 1], c[f, 2]
        else:
            sx, sy, sz, ex, ey, ez = c[f, 0], c[f, 1], c[f, 2], a[f, 0], a[f, 1], a[f, 2]
        qx, qy, qz = ex - sx, ey - sy, ez - sz
        length2 = qx * qx + qy * qy + qz * qz
        t = 0.0
        if length2 > 0:
            t = min(max(((px - sx) * qx + (py - sy) * qy + (pz - sz) * qz) / length2, 0.0), 1.0)
        ox, oy, oz = sx + t * qx, sy + t * qy, sz + t * qz
        dist2 = (px - ox) * (px - ox) + (py - oy) * (py - oy) + (pz - oz) * (pz - oz)
        if dist2 < best:
            best = dist2
            x, y, z = ox, oy, oz
    return x, y, z


@compiled
def box_gap2_kernel(px, py, pz, lo, hi, k):  # pragma: no cover - compiled
    """Squared distance from ``(px, py, pz)`` to box ``k`` of ``lo, hi: (K, 3)``."""
    gx = max(lo[k, 0] - px, 0.0) + max(px - hi[k, 0], 0.0)
    gy = max(lo[k, 1] - py, 0.0) + max(py - hi[k, 1], 0.0)
    gz = max(lo[k, 2] - pz, 0.0) + max(pz - hi[k, 2], 0.0)
    return gx * gx + gy * gy + gz * gz


@compiled
def closest_point_kernel(px, py, pz, a, b, c, lo, hi, left, right, start, count, perm, stack):  # pragma: no cover
    """``(distance, face, x, y, z)``: the closest point of the mesh to ``(px, py, pz)`` (one
    query of :func:`closest_kernel`; ``stack`` a work array of ``_STACK`` int64)."""
    best, best_f = math.inf, -1
    bx, by, bz = 0.0, 0.0, 0.0
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        k = stack[top]
        if box_gap2_kernel(px, py, pz, lo, hi, k) > best * best * (1 + 1e-9) + 1e-300:
            continue
        if left[k] < 0:
            for j in range(start[k], start[k] + count[k]):
                f = perm[j]
                x, y, z = triangle_closest_kernel(px, py, pz, a, b, c, f)
                d = math.sqrt((px - x) * (px - x) + (py - y) * (py - y) + (pz - z) * (pz - z))
                if d < best or (d == best and f < best_f):
                    best, best_f, bx, by, bz = d, f, x, y, z
            continue
        near, far = left[k], right[k]
        if box_gap2_kernel(px, py, pz, lo, hi, far) < box_gap2_kernel(px, py, pz, lo, hi, near):
            near, far = far, near
        stack[top] = far
        stack[top + 1] = near
        top += 2
    return best, best_f, bx, by, bz


@compiled
def closest_kernel(p, a, b, c, lo, hi, left, right, start, count, perm, out_d, out_c, out_f):  # pragma: no cover
    """:meth:`SmallMesh.closest` of every row of ``p: (N, 3)`` into ``out_d (N,)``,
    ``out_c (N, 3)``, ``out_f (N,)``."""
    stack = np.empty(_STACK, np.int64)
    for i in range(p.shape[0]):
        best, best_f, bx, by, bz = closest_point_kernel(
            p[i, 0], p[i, 1], p[i, 2], a, b, c, lo, hi, left, right, start, count, perm, stack
        )
        out_d[i], out_f[i] = best, best_f
        out_c[i, 0], out_c[i, 1], out_c[i, 2] = bx, by, bz


@compiled
def ray_triangle_kernel(ox, oy, oz, dx, dy, dz, a, b, c, f):  # pragma: no cover - compiled
    """:func:`ray_triangle_t` of one ray and triangle ``f``."""
    e1x, e1y, e1z = b[f, 0] - a[f, 0], b[f, 1] - a[f, 1], b[f, 2] - a[f, 2]
    e2x, e2y, e2z = c[f, 0] - a[f, 0], c[f, 1] - a[f, 1], c[f, 2] - a[f, 2]
    pvx, pvy, pvz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
    det = e1x * pvx + e1y * pvy + e1z * pvz
    scale = math.sqrt((e1x * e1x + e1y * e1y + e1z * e1z) * (e2x * e2x + e2y * e2y + e2z * e2z))
    if not abs(det) > 1e-14 * scale:
        return math.inf
    inv = 1.0 / det
    tx, ty, tz = ox - a[f, 0], oy - a[f, 1], oz - a[f, 2]
    u = (tx * pvx + ty * pvy + tz * pvz) * inv
    qx, qy, qz = ty * e1z - tz * e1y, tz * e1x - tx * e1z, tx * e1y - ty * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    t = (e2x * qx + e2y * qy + e2z * qz) * inv
    if u >= 0 and v >= 0 and u + v <= 1 and t > 0:
        return t
    return math.inf


@compiled
def first_hit_kernel(o, d, t_max, a, b, c, lo, hi, left, right, start, count, perm, out):  # pragma: no cover
    """:meth:`SmallMesh.first_hit` of every ray into ``out (S,)``."""
    stack = np.empty(_STACK, np.int64)
    for i in range(o.shape[0]):
        ox, oy, oz = o[i, 0], o[i, 1], o[i, 2]
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        best = math.inf
        stack[0] = 0
        top = 1
        while top > 0:
            top -= 1
            k = stack[top]
            # Slab test (padded like the numpy path's): the ray's parameter interval in the box.
            pad = 1e-9 * (
                1.0 + max(abs(lo[k, 0]), abs(lo[k, 1]), abs(lo[k, 2]), abs(hi[k, 0]), abs(hi[k, 1]), abs(hi[k, 2]))
            )
            t_in, t_out = -math.inf, math.inf
            for axis in range(3):
                oa = ox if axis == 0 else (oy if axis == 1 else oz)
                da = dx if axis == 0 else (dy if axis == 1 else dz)
                la, ha = lo[k, axis] - pad, hi[k, axis] + pad
                if da == 0:
                    if oa < la or oa > ha:
                        t_in, t_out = math.inf, -math.inf
                    continue
                t0, t1 = (la - oa) / da, (ha - oa) / da
                t_in = max(t_in, min(t0, t1))
                t_out = min(t_out, max(t0, t1))
            if not (t_in <= t_out and t_out > 0 and t_in <= min(best, t_max[i])):
                continue
            if left[k] < 0:
                for j in range(start[k], start[k] + count[k]):
                    t = ray_triangle_kernel(ox, oy, oz, dx, dy, dz, a, b, c, perm[j])
                    if t <= t_max[i] and t < best:
                        best = t
                continue
            stack[top] = right[k]
            stack[top + 1] = left[k]
            top += 2
        out[i] = best
