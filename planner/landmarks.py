"""Oriented landmarks on a structure: positions ``q (M, 3)``, outward unit normals ``m (M, 3)``
and area weights ``area (M,)`` (the surface each landmark stands for, m^2).

Meshes: Poisson-disk sampling (dart throwing among area-uniform candidates, resolved in
parallel rounds: a candidate is kept when no undecided candidate within the spacing has a
smaller random priority, which gives the same set as sequential dart throwing in priority
order) with face normals made outward first: the winding is made consistent across shared
edges, closed components are flipped to positive volume, and open components are flipped
when most of their surface is visible from outside only on the other side. Samples inside
another closed part (a blade root inside the hub) can never be seen and are dropped.

Point clouds: cleaned (voxel down-sampling, ground plane, outliers) and given PCA normals
oriented outward by what the data offers (file normals, scanner positions), else by
visibility votes against a surface made from the points, with tangent-plane propagation as a
refinement (:mod:`planner.geometry.pointcloud`); points no source orients confidently are
never landmarks.

Filters: a height band, downward-facing landmarks below a height (ground contact), a box.
Everything is deterministic for a given ``seed``.

It is one module because both inputs end in the same ``Landmarks`` arrays through the same
spacing and normal rules; it crossed ~600 lines only when the formatter expanded its calls.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from planner._jit import compiled
from planner.errors import InputError

from planner.geometry.pointcloud.normals import visibility_sign
from planner.geometry.surface import o3d_tensor, raycasting_scene
from planner.geometry.exchange.ply import PLY_TYPES, binary_columns
from planner.geometry.exchange import ply
from planner.geometry.exchange.common import StructureError, StructureLimits
from planner.geometry.neighbours import PointIndex, pairs_within

__all__ = [
    "Landmarks",
    "LandmarkError",
    "sample_landmarks",
    "grid_landmarks",
    "save_landmarks",
    "load_landmarks",
    "outward_face_normals",
]

# Candidates per landmark slot: MIS of 4x oversampled uniform candidates keeps about
# _YIELD * area / r^2 points (measured; random sequential adsorption would reach ~0.55).
_CANDIDATE_DENSITY = 2.8
_YIELD = 0.50
MAX_CANDIDATES = 6_000_000
DOWNWARD_NZ = -0.7
"""A normal with z component below this (within ~45 deg of straight down) faces downward."""


class LandmarkError(InputError):
    """Landmark sampling cannot do what was asked (the message says which option)."""


@dataclass
class Landmarks:
    """Oriented landmarks."""

    q: np.ndarray
    """(M, 3) float positions on the surface, m."""
    m: np.ndarray
    """(M, 3) float outward unit normals."""
    area: np.ndarray
    """(M,) float surface area each landmark stands for, m^2."""
    spacing: float | None = None
    """Poisson-disk radius used (every pair of landmarks is at least this far apart), m."""

    def __len__(self) -> int:
        return len(self.q)

    def subset(self, keep: np.ndarray) -> "Landmarks":
        """The landmarks selected by a boolean mask or index array."""
        return Landmarks(self.q[keep], self.m[keep], self.area[keep], self.spacing)


# ======================================================================================
# Public API
# ======================================================================================


def sample_landmarks(
    structure,
    *,
    count: int | None = None,
    spacing: float | None = None,
    seed: int = 0,
    height_band: tuple[float, float] | None = None,
    drop_downward_below: float | None = None,
    region: tuple | None = None,
    drop_hidden: bool = True,
) -> Landmarks:
    """Poisson-disk landmarks on ``structure`` (a :class:`planner.geometry.structure.Structure`).

    Give ``count`` (about that many landmarks, exactly that many when reachable) or
    ``spacing`` (minimum distance between landmarks, m). Filters: ``height_band = (lo, hi)``
    keeps lo <= z <= hi; ``drop_downward_below = h`` drops downward-facing landmarks
    (normal z < -0.7) with z < h; ``region = (lo (3,), hi (3,))`` keeps a box.
    ``drop_hidden`` drops samples lying inside another closed part of a mesh.
    """
    if (count is None) == (spacing is None):
        raise LandmarkError("give exactly one of count or spacing")
    if count is not None and (int(count) != count or count < 1):
        raise LandmarkError(f"count must be a positive integer, got {count!r}")
    if spacing is not None and not (np.isfinite(spacing) and spacing > 0):
        raise LandmarkError(f"spacing must be a positive number, got {spacing!r}")
    keep_fn = _filter(height_band, drop_downward_below, region)
    rng = np.random.default_rng(seed)
    if structure.kind == "mesh":
        return _sample_mesh(structure, count=count, spacing=spacing, rng=rng, keep_fn=keep_fn, drop_hidden=drop_hidden)
    return _sample_points(structure, count=count, spacing=spacing, rng=rng, keep_fn=keep_fn)


def grid_landmarks(structure, *, shape: tuple[int, int] = (25, 25)) -> Landmarks:
    """A regular ``nx x ny`` grid of landmarks over the structure's footprint, on its top
    surface, with normals +z (the thesis' planar room: 25 x 25 tiles on a 6 x 6 m square).

    Grid points are tile centres of the bounding box footprint; each is dropped onto the
    highest surface below it (points without surface below are left out).
    """
    nx, ny = int(shape[0]), int(shape[1])
    if nx < 1 or ny < 1:
        raise LandmarkError(f"grid shape must be two positive integers, got {shape!r}")
    lo, hi = structure.bounds
    dx, dy = (hi[0] - lo[0]) / nx, (hi[1] - lo[1]) / ny
    x = lo[0] + (np.arange(nx) + 0.5) * dx
    y = lo[1] + (np.arange(ny) + 0.5) * dy
    gx, gy = np.meshgrid(x, y, indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    height = float(hi[2] - lo[2])
    if structure.kind == "mesh":
        top = hi[2] + 1.0 + height
        a = np.column_stack([xy, np.full(len(xy), top)])
        b = np.column_stack([xy, np.full(len(xy), lo[2] - 1.0)])
        frac = structure.surface_query().first_hit_fraction(a, b)
        ok = np.isfinite(frac)
        z = top + frac * (b[:, 2] - top)
        if height == 0:  # flat plate: ray hits in float32 are exact enough, snap anyway
            z = np.full(len(xy), lo[2])
    else:
        pts = structure.points
        # deferred: scipy only for point clouds
        from scipy.spatial import cKDTree

        tree = cKDTree(pts[:, :2])
        r = 0.75 * max(dx, dy)
        near = tree.query_ball_point(xy, r)
        ok = np.array([len(n) > 0 for n in near])
        z = np.array([pts[n, 2].max() if n else np.nan for n in near])
    q = np.column_stack([xy, z])[ok]
    m = np.tile([0.0, 0.0, 1.0], (len(q), 1))
    return Landmarks(q, m, np.full(len(q), dx * dy), None)


def save_landmarks(lm: Landmarks, path) -> Path:
    """Write landmarks to ``.npz`` (q, m, area) or ``.ply`` (binary point cloud with normals
    and an ``area`` property)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".npz":
        np.savez_compressed(path, q=lm.q, m=lm.m, area=lm.area, spacing=np.nan if lm.spacing is None else lm.spacing)
    elif ext == ".ply":
        rec = np.zeros(
            len(lm.q),
            dtype=[
                ("x", "<f8"),
                ("y", "<f8"),
                ("z", "<f8"),
                ("nx", "<f4"),
                ("ny", "<f4"),
                ("nz", "<f4"),
                ("area", "<f4"),
            ],
        )
        for i, c in enumerate("xyz"):
            rec[c] = lm.q[:, i]
            rec["n" + c] = lm.m[:, i]
        rec["area"] = lm.area
        header = (
            "ply\nformat binary_little_endian 1.0\ncomment oriented landmarks (inspection-planner)\n"
            + (f"comment spacing {lm.spacing}\n" if lm.spacing else "")
            + f"element vertex {len(lm.q)}\nproperty double x\nproperty double y\nproperty double z\n"
            "property float nx\nproperty float ny\nproperty float nz\nproperty float area\nend_header\n"
        )
        with open(path, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(rec.tobytes())
    else:
        raise LandmarkError(f"landmark file must end in .ply or .npz, got {path.name}")
    return path


def load_landmarks(path) -> Landmarks:
    """Read landmarks written by :func:`save_landmarks` (or any PLY/NPZ with positions
    and normals)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".npz":
        with np.load(path) as z:
            q, m = np.asarray(z["q"], float), np.asarray(z["m"], float)
            area = np.asarray(z["area"], float) if "area" in z else np.ones(len(q))
            sp = float(z["spacing"]) if "spacing" in z else np.nan
        spacing = None if not np.isfinite(sp) else sp
    elif ext == ".ply":
        data = path.read_bytes()
        try:
            raw = ply.read(data, limits=StructureLimits(), path=path)
        except StructureError as exc:
            raise LandmarkError(f"{path.name}: {exc}") from None
        if raw.normals is None:
            raise LandmarkError(f"{path.name}: landmark PLY needs nx, ny, nz normals")
        if raw.points is None:
            raise LandmarkError(f"{path.name}: landmark PLY has no vertices")
        q, m = raw.points, raw.normals
        area = _ply_property(data, "area", len(q))
        spacing = None
        for line in data[: data.find(b"end_header")].decode("ascii", "replace").splitlines():
            if line.startswith("comment spacing "):
                spacing = float(line.split()[2])
    else:
        raise LandmarkError(f"landmark file must end in .ply or .npz, got {path.name}")
    norm = np.linalg.norm(m, axis=1, keepdims=True)
    if len(q) and not (np.isfinite(q).all() and (norm > 0).all()):
        raise LandmarkError(f"{path.name}: landmark positions must be finite and normals non-zero")
    return Landmarks(q, m / np.where(norm > 0, norm, 1.0), area, spacing)


def _ply_property(data: bytes, name: str, n: int) -> np.ndarray:

    end = data.find(b"end_header")
    header = data[:end].decode("ascii", "replace")
    if f"property float {name}" not in header or "binary_little_endian" not in header:
        return np.ones(n)
    props = [ln.split() for ln in header.splitlines() if ln.startswith("property ")]
    el = {"name": "vertex", "count": n, "props": [(p[2], PLY_TYPES[p[1]], None) for p in props]}
    body = data[data.find(b"\n", end) + 1 :]
    return np.asarray(binary_columns(body, [el], "<")[0]["vertex"][name], dtype=np.float64)


# ======================================================================================
# Meshes
# ======================================================================================


def outward_face_normals(structure) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outward unit face normals of a mesh structure (cached on the structure).

    Returns ``(normals (F, 3), component (F,) int, closed (C,) bool)``: the winding is made
    consistent within each edge-connected component; closed components point away from
    their enclosed volume, open ones towards the side from which they are visible.
    """
    cache = structure._cache
    if "outward" in cache:
        return cache["outward"]
    v, f = structure.vertices, structure.faces
    flip, comp, closed = _consistent_winding(f)
    loose = ~closed[comp]
    if loose.any():
        # Open parts again with connectivity through positions: files that repeat a vertex
        # for every face (triangle soups) then still form closable surfaces. Parts already
        # closed are left alone (touching parts must not merge into one non-manifold one).
        _, same = np.unique(v, axis=0, return_inverse=True)
        flip2, comp2, closed2 = _consistent_winding(same.ravel()[f[loose]])
        flip = flip.copy()
        flip[loose] = flip2
        label = comp.copy()
        label[loose] = comp.max() + 1 + comp2
        _, comp = np.unique(label, return_inverse=True)
        comp = comp.ravel()
        closed = np.zeros(int(comp.max()) + 1, dtype=bool)
        closed[comp[~loose]] = True
        closed[comp[loose]] = closed2[comp2]
    ff = np.where(flip[:, None], f[:, ::-1], f)
    cross = np.cross(v[ff[:, 1]] - v[ff[:, 0]], v[ff[:, 2]] - v[ff[:, 0]])
    n_comp = int(comp.max()) + 1 if len(comp) else 0
    # Signed volume of each component (divergence theorem), about its own centroid.
    centre = v.mean(axis=0)
    vol_f = np.einsum("ij,ij->i", v[ff[:, 0]] - centre, cross) / 6.0
    vol = np.bincount(comp, weights=vol_f, minlength=n_comp)
    sign = np.where(vol < 0, -1.0, 1.0)
    sign[~closed] = _open_component_sign(structure, ff, cross, comp, ~closed)[~closed]
    normals = cross * sign[comp][:, None]
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = normals / np.where(norm > 0, norm, 1.0)
    cache["outward"] = (normals, comp, closed)
    return cache["outward"]


def _consistent_winding(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which faces to flip so that neighbours across every manifold edge agree.

    Returns ``(flip (F,) bool, component (F,) int, closed (C,) bool)``; a component is
    closed when each of its edges is shared by exactly two faces.
    """
    n_f = len(f)
    directed = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    face_of = np.repeat(np.arange(n_f), 3)
    lo = directed.min(axis=1)
    hi = directed.max(axis=1)
    forward = directed[:, 0] < directed[:, 1]
    key = lo * (int(f.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    uniq_start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    counts = np.diff(np.r_[uniq_start, len(ks)])
    # Manifold edges: exactly two faces.
    two = uniq_start[counts == 2]
    a, b = order[two], order[two + 1]
    fa, fb = face_of[a], face_of[b]
    parity = (forward[a] == forward[b]).astype(np.int8)  # same direction -> inconsistent
    ok = fa != fb
    fa, fb, parity = fa[ok], fb[ok], parity[ok]
    # Union of edge-sharing faces (any edge count) gives the components, numbered by their
    # lowest face (as scipy's connected_components numbers them).
    comp = _components(n_f, fa, fb)
    n_comp = int(comp.max()) + 1 if n_f else 0
    # Spanning forest from a virtual root (index n_f) linked to one face per component.
    first = np.unique(comp, return_index=True)[1]
    rows = np.r_[fa, fb, np.full(len(first), n_f)]
    cols = np.r_[fb, fa, first]
    vals = np.r_[parity, parity, np.zeros(len(first), np.int8)].astype(np.float64) + 1.0
    # Duplicate pairs (two shared edges) sum, capped at 2 -> keep a flag.
    pred, pred_val = _breadth_first_tree(n_f + 1, rows, cols, vals, n_f, cap=2.0)
    ptr = pred.copy()
    ptr[n_f] = n_f
    ptr[ptr < 0] = np.flatnonzero(ptr < 0)
    nodes = np.arange(n_f + 1)
    edge_par = np.zeros(n_f + 1, np.int8)
    has = nodes != ptr
    edge_par[has] = (pred_val[has] - 1.0).astype(np.int8)
    acc = edge_par.copy()
    # Pointer jumping: acc[n] becomes the parity of the whole path from n to the root.
    while True:
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            break
        acc = acc ^ acc[ptr]
        ptr = nxt
    flip = acc[:n_f].astype(bool)
    # Closedness per component: every edge of the component used exactly twice.
    edge_comp = comp[face_of[order[uniq_start]]]
    bad = np.bincount(edge_comp[counts != 2], minlength=n_comp) > 0
    return flip, comp, ~bad


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n,) int``: connected component of each node of the undirected graph with edges
    ``a[k] - b[k]``, numbered in the order of their lowest node (scipy's
    ``connected_components`` numbering). Minimum-label propagation with pointer jumping: a
    label is always a node of the same component and only decreases, so at the fixed point
    every component carries its lowest node."""
    label = np.arange(n)
    while len(a):
        low = np.minimum(label[a], label[b])
        np.minimum.at(label, a, low)
        np.minimum.at(label, b, low)
        while True:
            jumped = label[label]
            if np.array_equal(jumped, label):
                break
            label = jumped
        if np.array_equal(label[a], label[b]):
            break
    return np.unique(label, return_inverse=True)[1].ravel()


def _breadth_first_tree(
    n: int, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, root: int, cap: float
) -> tuple[np.ndarray, np.ndarray]:
    """Breadth-first tree from ``root`` of the directed graph on ``n`` nodes with edges
    ``rows[k] -> cols[k]`` (duplicates' values summed, capped at ``cap``): ``(predecessor
    (n,) int, -9999 where unreached or the root; value (n,) of the edge from the
    predecessor)``. The tree of scipy's ``breadth_first_order`` on the CSR matrix of those
    edges: nodes leave the queue level by level in discovery order and look at their
    neighbours in increasing index, the first to find a node is its predecessor."""
    key = rows.astype(np.int64) * n + cols
    uniq, inverse = np.unique(key, return_inverse=True)
    value = np.minimum(np.bincount(inverse.ravel(), weights=vals, minlength=len(uniq)), cap)
    src, dst = uniq // n, uniq % n
    indptr = np.r_[0, np.cumsum(np.bincount(src, minlength=n))]
    pred = np.full(n, -9999, dtype=np.int64)
    pred_val = np.zeros(n)
    if _breadth_first_kernel.enabled:
        # A mesh strip's tree is hundreds of levels deep: a numpy pass per level is most of
        # the thesis sinusoid's landmark sampling.
        _breadth_first_kernel(indptr.astype(np.int64), dst.astype(np.int64), value, root, pred, pred_val)
        return pred, pred_val
    seen = np.zeros(n, dtype=bool)
    seen[root] = True
    frontier = np.array([root])
    while len(frontier):
        start, count = indptr[frontier], indptr[frontier + 1] - indptr[frontier]
        edge = np.repeat(start - np.cumsum(count) + count, count) + np.arange(int(count.sum()))
        new = ~seen[dst[edge]]
        edge = edge[new]
        _, first = np.unique(dst[edge], return_index=True)
        edge = edge[np.sort(first)]  # discovery order
        found = dst[edge]
        pred[found], pred_val[found] = src[edge], value[edge]
        seen[found] = True
        frontier = found
    return pred, pred_val


@compiled
def _breadth_first_kernel(indptr, dst, value, root, pred, pred_val):  # pragma: no cover - compiled
    """:func:`_breadth_first_tree`'s walk on the CSR graph ``indptr (n + 1,)``, ``dst (E,)``,
    ``value (E,)``: a first-in first-out queue visits the nodes in the numpy loop's order
    (level by level, in discovery order), so each node gets the same predecessor. Writes
    ``pred, pred_val (n,)``."""
    n = len(indptr) - 1
    seen = np.zeros(n, np.bool_)
    queue = np.empty(n, np.int64)
    seen[root] = True
    queue[0] = root
    head, tail = 0, 1
    while head < tail:
        u = queue[head]
        head += 1
        for e in range(indptr[u], indptr[u + 1]):
            w = dst[e]
            if not seen[w]:
                seen[w] = True
                pred[w] = u
                pred_val[w] = value[e]
                queue[tail] = w
                tail += 1


def _open_component_sign(structure, ff, cross, comp, open_mask) -> np.ndarray:
    """+1/-1 per component: the side of the (consistently wound) surface that is visible
    from outside (:func:`planner.geometry.pointcloud.normals.visibility_sign` at area-weighted
    sample points, summed per component); when the votes tie the file's winding wins."""
    n_comp = len(open_mask)
    sign = np.ones(n_comp)
    if not open_mask.any():
        return sign
    rng = np.random.default_rng(12345)
    v = structure.vertices
    area2 = np.linalg.norm(cross, axis=1)
    # Up to k area-weighted faces per open component, all components at once (weighted
    # sampling without replacement: the k largest keys log(u) / w of each component).
    idx = np.flatnonzero(open_mask[comp])
    key = np.log(rng.random(len(idx))) / np.maximum(area2[idx], 1e-300)
    order = np.lexsort((-key, comp[idx]))
    grouped = comp[idx][order]
    rank = np.arange(len(order)) - np.searchsorted(grouped, grouped, side="left")
    sizes = np.bincount(grouped)
    k = 400
    while k > 1 and np.minimum(sizes, k).sum() > 200_000:
        k //= 2
    faces = idx[order[rank < k]]
    bary = rng.dirichlet([1, 1, 1], size=len(faces))
    tri = v[ff[faces]]
    q = np.einsum("ij,ijk->ik", bary, tri)
    n = cross[faces] / np.maximum(area2[faces], 1e-300)[:, None]
    diag = float(np.linalg.norm(structure.extent))
    sq = structure.surface_query()

    def first_hit(o, d, reach):
        return sq.first_hit_fraction(o, o + reach * d) * reach

    # Ray votes in a cone on both sides; rays leaving downward get half credit (there is no
    # ground in a mesh file, but a structure stands on one): the underside of a thin panel
    # must not look as open as its top.
    side, sure = visibility_sign(
        first_hit, q, n, ground_z=None, reach=3.0 * diag, offset=1e-4 * diag, rays=4, seed=12345
    )
    tally = np.bincount(comp[faces], weights=side * sure, minlength=n_comp)
    sign[tally < 0] = -1.0
    return sign


def _sample_surface(v, f, areas, normals, n, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` area-uniform random points on the mesh: ``(q (n, 3), normals (n, 3), face (n,))``."""
    cdf = np.cumsum(areas)
    faces = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    faces = np.minimum(faces, len(f) - 1)
    u = rng.random((n, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    a = v[f[faces, 0]]
    q = a + u[:, :1] * (v[f[faces, 1]] - a) + u[:, 1:] * (v[f[faces, 2]] - a)
    return q, normals[faces], faces


def _hidden(structure, q, m, comp_of_point) -> np.ndarray:
    """``(K,) bool``: sample lies (just outside its own surface) inside another closed part."""
    normals, comp, closed = outward_face_normals(structure)
    hidden = np.zeros(len(q), dtype=bool)
    closed_ids = np.flatnonzero(closed)
    if len(closed_ids) < 1 or (len(closed_ids) == 1 and len(closed) == 1) or len(closed_ids) > 5000:
        return hidden
    v, f = structure.vertices, structure.faces
    eps = 1e-5 * float(np.linalg.norm(structure.extent)) + 1e-6
    probe = q + eps * m
    order = np.argsort(comp, kind="stable")
    starts = np.searchsorted(comp[order], np.arange(len(closed) + 1))
    for c in closed_ids:
        fc = f[order[starts[c] : starts[c + 1]]]
        vc = v[np.unique(fc)]
        lo, hi = vc.min(axis=0) - eps, vc.max(axis=0) + eps
        cand = np.flatnonzero((comp_of_point != c) & np.all((probe >= lo) & (probe <= hi), axis=1))
        if len(cand) == 0:
            continue
        origin = 0.5 * (lo + hi)
        scene = raycasting_scene(v, fc, origin)
        occ = scene.compute_occupancy(o3d_tensor((probe[cand] - origin).astype(np.float32)))
        hidden[cand[occ.numpy().astype(bool)]] = True
    return hidden


def _sample_mesh(structure, *, count, spacing, rng, keep_fn, drop_hidden) -> Landmarks:
    v, f = structure.vertices, structure.faces
    normals, comp, _ = outward_face_normals(structure)
    areas = structure.face_areas()
    total = float(areas.sum())

    def candidates(n):
        q, m, faces = _sample_surface(v, f, areas, normals, n, rng)
        ok = keep_fn(q, m)
        if drop_hidden:
            ok &= ~_hidden(structure, q, m, comp[faces])
        return q, m, ok

    if spacing is not None:
        r = float(spacing)
        frac = 1.0
    else:
        pq, pm, pok = candidates(min(20_000, max(2000, 20 * count)))
        frac = float(pok.mean())
        if frac == 0:
            raise LandmarkError(
                "no part of the surface passes the landmark filters (height band / region / downward / hidden)"
            )
        r = np.sqrt(_YIELD * total * frac / (1.05 * count))
    for _attempt in range(5):
        n_cand = int(np.ceil(_CANDIDATE_DENSITY * total / r**2)) + 16
        if n_cand > MAX_CANDIDATES:
            what = f"spacing {r:.3g} m" if spacing is not None else f"count {count}"
            raise LandmarkError(
                f"{what} on {total:.4g} m^2 needs {n_cand} candidate samples, more than "
                f"{MAX_CANDIDATES}; use a larger spacing or fewer landmarks"
            )
        q, m, ok = candidates(n_cand)
        q, m = q[ok], m[ok]
        kept = _poisson_select(q, r, rng)
        if count is None or len(kept) >= count:
            break
        r *= np.sqrt(len(kept) / count) * 0.97 if len(kept) else 0.5
    if count is not None:
        kept = kept[:count]
    if len(kept) == 0:
        return Landmarks(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), r)
    # Each landmark stands for the candidates nearest to it (the surface is uniformly
    # sampled by the candidates, so their share of the area is the count share).
    _, owner = PointIndex(q[kept]).query(q)
    area = np.bincount(owner, minlength=len(kept)) * (total / n_cand)
    return Landmarks(q[kept], m[kept], area, float(r))


def _poisson_select(q: np.ndarray, r: float, rng) -> np.ndarray:
    """Indices of a maximal subset of ``q: (K, 3)`` with pairwise distance >= r, in
    increasing random priority (so any prefix is spread over the whole surface)."""
    k = len(q)
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    priority = rng.permutation(k)
    pairs = pairs_within(q, r * (1 - 1e-9))
    first = priority[pairs[:, 0]] < priority[pairs[:, 1]]
    lo = np.where(first, pairs[:, 0], pairs[:, 1])
    hi = np.where(first, pairs[:, 1], pairs[:, 0])
    state = np.zeros(k, dtype=np.int8)  # 0 undecided, 1 kept, 2 removed
    while True:
        und = state == 0
        if not und.any():
            break
        active = und[lo] & und[hi]
        lo, hi = lo[active], hi[active]
        blocked = np.zeros(k, dtype=bool)
        blocked[hi] = True
        new = und & ~blocked
        state[new] = 1
        removed = np.zeros(k, dtype=bool)
        removed[hi[new[lo]]] = True
        removed[lo[new[hi]]] = True
        state[removed & (state == 0)] = 2
    kept = np.flatnonzero(state == 1)
    return kept[np.argsort(priority[kept], kind="stable")]


def _filter(height_band, drop_downward_below, region):
    if height_band is not None:
        lo_h, hi_h = float(height_band[0]), float(height_band[1])
        if not lo_h < hi_h:
            raise LandmarkError(f"height_band must be (lo, hi) with lo < hi, got {height_band!r}")
    if region is not None:
        r_lo, r_hi = np.asarray(region[0], float).reshape(3), np.asarray(region[1], float).reshape(3)
        if not np.all(r_lo < r_hi):
            raise LandmarkError(f"region must be (lo, hi) boxes with lo < hi on every axis, got {region!r}")

    def keep(q: np.ndarray, m: np.ndarray) -> np.ndarray:
        ok = np.ones(len(q), dtype=bool)
        if height_band is not None:
            # Inclusive, with float32 slack: a cap at z = 1.1 in an STL is stored as 1.1000000238.
            ok &= (q[:, 2] >= lo_h - 1e-6 * max(1.0, abs(lo_h))) & (q[:, 2] <= hi_h + 1e-6 * max(1.0, abs(hi_h)))
        if drop_downward_below is not None:
            ok &= ~((m[:, 2] < DOWNWARD_NZ) & (q[:, 2] < float(drop_downward_below)))
        if region is not None:
            ok &= np.all((q >= r_lo) & (q <= r_hi), axis=1)
        return ok

    return keep


# ======================================================================================
# Point clouds
# ======================================================================================


def _voxel_down(p: np.ndarray, size: float, normals: np.ndarray):
    """Centroids of ``p: (P, 3)`` per occupied voxel of side ``size`` and per signed axis the
    oriented ``normals (P, 3)`` are closest to (deterministic order), so the two faces of a part
    thinner than a voxel (a blade tip) stay two samples with opposite normals instead of one
    centroid in the middle. Returns ``(centroids (K, 3), mean unit normals (K, 3))``."""
    key = np.floor((p - p.min(axis=0)) / size).astype(np.int64)
    axis = np.argmax(np.abs(normals), axis=1)
    side = 2 * axis + (normals[np.arange(len(p)), axis] < 0)
    span = key.max(axis=0) + 1
    flat = ((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]) * 6 + side
    uniq, inv, cnt = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = np.stack([np.bincount(inv, weights=p[:, i]) for i in range(3)], axis=1) / cnt[:, None]
    n = np.stack([np.bincount(inv, weights=normals[:, i]) for i in range(3)], axis=1)
    # A side group with under a third of its voxel's points is noise at an edge, not a second
    # face: as its own candidate it would weigh as much as the voxel's real face.
    voxel = uniq // 6
    start = np.flatnonzero(np.r_[True, voxel[1:] != voxel[:-1]])
    per_voxel = np.add.reduceat(cnt, start)
    share = cnt / np.repeat(per_voxel, np.diff(np.r_[start, len(cnt)]))
    keep = share >= 1.0 / 3.0
    return out[keep], (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))[keep]


def _cloud_area(p: np.ndarray, rng, k: int = 16) -> tuple[float, float]:
    """``(surface area m^2, median spacing m)`` of the surface sampled by ``p (P, 3)``.

    Around a point of a surface sampled with density rho, the disc reaching its k-th neighbour
    holds about k - 1/2 other points (k - 1 inside, one on the rim), so each point stands for
    pi d_k^2 / (k - 1/2). Measured: +5 % on a sphere, +10 % on an open sheet (its border),
    exact on the turbine's visible surface.
    """
    k = min(k, len(p) - 1)
    # deferred: scipy only for point clouds
    from scipy.spatial import cKDTree

    d, _ = cKDTree(p).query(p[rng.choice(len(p), size=min(len(p), 5000), replace=False)], k=k + 1)
    return len(p) * float(np.mean(np.pi * d[:, k] ** 2)) / max(k - 0.5, 0.5), float(np.median(d[:, 1])) or 1e-3


def _sample_points(structure, *, count, spacing, rng, keep_fn) -> Landmarks:
    """Landmarks on a point cloud: cleaned and oriented once (:mod:`planner.geometry.pointcloud`),
    then Poisson-disk selection among the confidently oriented points (the others are dropped:
    :func:`planner.geometry.pointcloud.cloud_report` gives their share)."""

    # deferred: the point-cloud pipeline (scipy) only for point clouds
    from planner.geometry.pointcloud import prepare_cloud

    prepared = prepare_cloud(structure)
    p, n = prepared.points[prepared.confident], prepared.normals[prepared.confident]
    if len(p) < 4:
        raise LandmarkError(f"only {len(p)} points of the cloud could be oriented; no landmarks")
    area_total, base = _cloud_area(prepared.points, rng)
    area_est = area_total * len(p) / len(prepared.points)
    # Aim a little dense (1.15): one Poisson pass that overshoots and keeps the first ``count``
    # (spread over the whole surface) is cheaper than a second pass after falling short.
    r = float(spacing) if spacing is not None else np.sqrt(_YIELD * area_est / (1.15 * count))
    r = max(r, base)
    for _attempt in range(5):
        size = max(r / 2.5, prepared.spacing)
        cand, cand_n = _voxel_down(p, size, n) if size > prepared.spacing * 1.0001 else (p, n)
        ok = keep_fn(cand, cand_n)
        q, m = cand[ok], cand_n[ok]
        kept = _poisson_select(q, r, rng)
        if count is None or len(kept) >= count or r <= base * 1.0001:
            break
        r = max(base, r * (np.sqrt(len(kept) / count) * 0.97 if len(kept) else 0.5))
    if count is not None:
        kept = kept[:count]
    if len(kept) == 0:
        return Landmarks(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), r)
    _, owner = PointIndex(q[kept]).query(q)
    area = np.bincount(owner, minlength=len(kept)) * (area_est / max(len(cand), 1))
    return Landmarks(q[kept], m[kept], area, float(r))
