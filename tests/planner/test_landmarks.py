"""Oriented landmarks: outward normals on meshes and point clouds (sphere, cylinder, wind
turbine), Poisson spacing, determinism, filters, area weights, files."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy import sparse as _sparse
from scipy.sparse import csgraph as _csgraph
from scipy.spatial import cKDTree

from planner.assets import find_structure
from planner.landmarks import (
    _breadth_first_tree,
    _components,
    _consistent_winding,
    LandmarkError,
    Landmarks,
    load_landmarks,
    outward_face_normals,
    sample_landmarks,
    save_landmarks,
)
from planner.geometry.structure import Structure, load_structure


def _mesh(tm: trimesh.Trimesh) -> Structure:
    return Structure(kind="mesh", vertices=np.asarray(tm.vertices, float), faces=np.asarray(tm.faces, np.int64))


def _cloud(points: np.ndarray) -> Structure:
    return Structure(kind="points", points=np.asarray(points, float))


def _sphere(radius: float = 2.0) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=radius)


def _scramble(s: Structure, frac: float, seed: int = 0) -> Structure:
    """The same surface with the winding of a random fraction of faces reversed."""
    f = s.faces.copy()
    flip = np.random.default_rng(seed).random(len(f)) < frac
    f[flip] = f[flip, ::-1]
    return Structure(kind="mesh", vertices=s.vertices, faces=f)


def _min_distance(q: np.ndarray) -> float:
    d, _ = cKDTree(q).query(q, k=2)
    return float(d[:, 1].min())


def _sphere_outward(lm: Landmarks) -> float:
    return float((np.einsum("ij,ij->i", lm.m, lm.q) > 0).mean())


def _cylinder_truth(q: np.ndarray, radius: float, z0: float, z1: float) -> np.ndarray:
    """Outward normal of the closed cylinder face each point lies on (nearest face)."""
    rho = np.linalg.norm(q[:, :2], axis=1)
    d_side, d_bot, d_top = np.abs(rho - radius), np.abs(q[:, 2] - z0), np.abs(q[:, 2] - z1)
    side = np.c_[q[:, :2] / np.maximum(rho, 1e-12)[:, None], np.zeros(len(q))]
    truth = np.where(
        (d_side <= np.minimum(d_bot, d_top))[:, None],
        side,
        np.where((d_bot < d_top)[:, None], [0.0, 0.0, -1.0], [0.0, 0.0, 1.0]),
    )
    return truth


# ------------------------------------------------------------------------------ meshes


def test_sphere_mesh_normals_outward_even_with_scrambled_or_inverted_winding():
    s = _mesh(_sphere())
    for variant in (s, _scramble(s, 0.4), _scramble(s, 1.0)):
        lm = sample_landmarks(variant, count=800, seed=1)
        assert len(lm) == 800
        np.testing.assert_allclose(np.linalg.norm(lm.q, axis=1), 2.0, atol=0.02)  # on the surface
        np.testing.assert_allclose(np.linalg.norm(lm.m, axis=1), 1.0, atol=1e-9)
        assert _sphere_outward(lm) >= 0.99


def test_cylinder_mesh_normals_outward():
    s = load_structure(find_structure("thesis_cylinder_experiment"))  # r 0.165, 0.1 <= z <= 1.1
    for variant in (s, _scramble(s, 0.5, seed=3)):
        lm = sample_landmarks(variant, count=600, seed=2)
        truth = _cylinder_truth(lm.q, 0.165, 0.1, 1.1)
        assert (np.einsum("ij,ij->i", lm.m, truth) > 0.9).mean() >= 0.99


def test_open_tube_is_oriented_by_visibility():
    """An open pipe wound inwards: the outer side is the one seen from outside."""
    tube = trimesh.creation.cylinder(radius=0.5, height=4.0, sections=48)
    keep = np.abs(tube.face_normals[:, 2]) < 0.5  # drop the caps
    v, f = tube.vertices, tube.faces[keep][:, ::-1]
    s = Structure(kind="mesh", vertices=np.asarray(v, float), faces=np.asarray(f, np.int64))
    assert not s.is_watertight
    lm = sample_landmarks(s, count=300, seed=0)
    radial = lm.q[:, :2] / np.linalg.norm(lm.q[:, :2], axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", lm.m[:, :2], radial) > 0.9).mean() >= 0.99


def test_open_sheet_keeps_file_winding():
    """Both sides of a sheet are visible: the file's winding (normals +z here) is kept."""
    s = load_structure(find_structure("thesis_sinusoid"))
    lm = sample_landmarks(s, count=200, seed=0)
    assert (lm.m[:, 2] > 0).all()


def raycasting_scene(tm: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    """An open3d ray-casting scene of one trimesh mesh (ground truth for the tests)."""
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(tm.vertices, np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(tm.faces, np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene


def inside_any_part(parts: list[trimesh.Trimesh], x: np.ndarray) -> np.ndarray:
    """(K,) bool: ``x (K, 3)`` lies inside at least one of the closed ``parts`` (one scene
    a part: occupancy by ray parity would be wrong where parts overlap)."""
    out = np.zeros(len(x), dtype=bool)
    for part in parts:
        out |= raycasting_scene(part).compute_occupancy(o3d.core.Tensor(x.astype(np.float32))).numpy().astype(bool)
    return out


class _TurbineTruth:
    """Ground truth for the demo wind turbine: each part is closed and wound outwards in the
    file (checked: positive volume), so the outward normal at a surface point is the normal
    of the nearest triangle."""

    def __init__(self):
        self.structure = load_structure(find_structure("wind_turbine"))
        tm = self.structure.trimesh()
        parts = tm.split(only_watertight=False)
        assert len(parts) == 6 and all(p.is_watertight and p.volume > 0 for p in parts)
        self.face_normals = tm.face_normals
        self.scene = raycasting_scene(tm)
        self.parts = parts

    def inside_any_part(self, x: np.ndarray) -> np.ndarray:
        return inside_any_part(self.parts, x)

    def outward_fraction(self, lm: Landmarks) -> float:
        hit = self.scene.compute_closest_points(o3d.core.Tensor(lm.q.astype(np.float32)))
        truth = self.face_normals[hit["primitive_ids"].numpy()]
        return float((np.einsum("ij,ij->i", lm.m, truth) > 0).mean())


@pytest.fixture(scope="module")
def turbine() -> _TurbineTruth:
    return _TurbineTruth()


def test_wind_turbine_mesh_normals_outward(turbine):
    s = turbine.structure
    for variant in (s, _scramble(s, 0.3, seed=5)):
        lm = sample_landmarks(variant, count=2000, seed=0)
        assert len(lm) == 2000
        assert turbine.outward_fraction(lm) >= 0.99
    # Samples inside another part (blade roots inside the spinner) are never landmarks.
    lm = sample_landmarks(s, count=2000, seed=0)
    assert not turbine.inside_any_part(lm.q + 0.01 * lm.m).any()
    every = sample_landmarks(s, count=2000, seed=0, drop_hidden=False)
    assert turbine.inside_any_part(every.q + 0.01 * every.m).sum() >= 5


def test_triangle_soup_is_oriented_like_the_shared_mesh(turbine):
    """The turbine with a private copy of each vertex per face (how some exporters write
    meshes) and 30 % of the faces flipped: connectivity comes from positions."""
    s = turbine.structure
    v = s.vertices[s.faces].reshape(-1, 3)
    soup = _scramble(Structure(kind="mesh", vertices=v, faces=np.arange(len(v)).reshape(-1, 3)), 0.3, seed=2)
    _, comp, closed = outward_face_normals(soup)
    assert comp.max() + 1 == 6 and closed.all()
    lm = sample_landmarks(soup, count=1000, seed=0)
    assert turbine.outward_fraction(lm) >= 0.99


def test_outward_face_normals_agree_with_turbine_file(turbine):
    normals, comp, closed = outward_face_normals(_scramble(turbine.structure, 0.5, seed=9))
    assert closed.all() and comp.max() + 1 == 6
    assert (np.einsum("ij,ij->i", normals, turbine.face_normals) > 0.99).all()


# ------------------------------------------------------------------------------ point clouds


def test_sphere_point_cloud_normals_outward():
    pts, _ = trimesh.sample.sample_surface_even(_sphere(), 6000, seed=0)
    lm = sample_landmarks(_cloud(pts), count=500, seed=0)
    assert 450 <= len(lm) <= 500
    assert _sphere_outward(lm) >= 0.99


def test_cylinder_point_cloud_normals_outward():
    s = load_structure(find_structure("thesis_cylinder"))  # r 0.5, 0 <= z <= 1
    pts, _ = trimesh.sample.sample_surface_even(s.trimesh(), 8000, seed=1)
    lm = sample_landmarks(_cloud(pts), count=400, seed=0)
    truth = _cylinder_truth(lm.q, 0.5, 0.0, 1.0)
    assert (np.einsum("ij,ij->i", lm.m, truth) > 0).mean() >= 0.99


def test_wind_turbine_point_cloud_normals_outward(turbine):
    # A scan-like cloud: the visible surface only (no blade roots inside the spinner).
    scan = sample_landmarks(turbine.structure, spacing=0.15, seed=3)
    assert len(scan) > 20_000
    lm = sample_landmarks(_cloud(scan.q), count=2000, seed=0)
    assert len(lm) >= 1900
    assert turbine.outward_fraction(lm) >= 0.99


def test_open_sheet_point_cloud_faces_the_sky():
    """The thesis' sinusoid as a scan: both sides are free, so no side is 'inside'; crests
    and troughs alike must face up (a centroid rule would turn the troughs down)."""
    scan = sample_landmarks(load_structure(find_structure("thesis_sinusoid")), spacing=0.05, seed=0)
    lm = sample_landmarks(_cloud(scan.q), count=500, seed=0)
    assert (lm.m[:, 2] > 0).mean() >= 0.99
    trough = lm.q[:, 2] < 0.3
    assert trough.sum() > 20 and (lm.m[trough, 2] > 0).all()


def test_point_cloud_file_normals_are_used_and_oriented():
    pts, fid = trimesh.sample.sample_surface_even(_sphere(), 4000, seed=2)
    sphere = _sphere()
    nrm = sphere.face_normals[fid] * np.where(np.random.default_rng(0).random(len(fid)) < 0.5, -1, 1)[:, None]
    s = Structure(kind="points", points=pts, normals=nrm)  # unoriented file normals
    lm = sample_landmarks(s, count=300, seed=0)
    assert _sphere_outward(lm) >= 0.99


# ------------------------------------------------------------------------------ spacing, seeds


@pytest.mark.parametrize("structure_id", ["thesis_cylinder", "wind_turbine", "lattice_tower"])
def test_poisson_spacing_is_respected(structure_id):
    s = load_structure(find_structure(structure_id))
    spacing = {"thesis_cylinder": 0.05, "wind_turbine": 1.0, "lattice_tower": 0.4}[structure_id]
    lm = sample_landmarks(s, spacing=spacing, seed=4)
    assert len(lm) > 100
    assert lm.spacing == spacing
    assert _min_distance(lm.q) >= 0.7 * spacing
    by_count = sample_landmarks(s, count=500, seed=4)
    assert len(by_count) == 500
    assert _min_distance(by_count.q) >= 0.7 * by_count.spacing
    # Well spread: no big holes (every candidate surface point is near a landmark).
    probe = sample_landmarks(s, spacing=spacing / 4, seed=5)
    d, _ = cKDTree(lm.q).query(probe.q)
    assert np.quantile(d, 0.99) < 1.5 * spacing


def test_point_cloud_spacing_is_respected():
    pts, _ = trimesh.sample.sample_surface_even(_sphere(), 6000, seed=0)
    lm = sample_landmarks(_cloud(pts), spacing=0.3, seed=0)
    assert _min_distance(lm.q) >= 0.7 * 0.3


def test_same_seed_same_landmarks():
    s = load_structure(find_structure("bridge_pier"))
    a = sample_landmarks(s, count=300, seed=7)
    b = sample_landmarks(s, count=300, seed=7)
    c = sample_landmarks(s, count=300, seed=8)
    for x, y in ((a.q, b.q), (a.m, b.m), (a.area, b.area)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.q, c.q)
    pts, _ = trimesh.sample.sample_surface_even(_sphere(), 3000, seed=0)
    p1 = sample_landmarks(_cloud(pts), count=200, seed=3)
    p2 = sample_landmarks(_cloud(pts), count=200, seed=3)
    np.testing.assert_array_equal(p1.q, p2.q)
    np.testing.assert_array_equal(p1.m, p2.m)


def test_area_weights_sum_to_surface_area():
    s = _mesh(_sphere())
    lm = sample_landmarks(s, count=400, seed=0)
    assert lm.area.sum() == pytest.approx(s.area, rel=1e-9)
    assert (lm.area > 0).all()
    # A cloud only gives an estimate (nearest-neighbour discs): within 10 % on the sphere.
    pts, _ = trimesh.sample.sample_surface_even(_sphere(), 6000, seed=0)
    cl = sample_landmarks(_cloud(pts), count=400, seed=0)
    assert cl.area.sum() == pytest.approx(s.area, rel=0.1)
    # Filters keep the area of what they keep: the upper half of the sphere.
    upper = sample_landmarks(s, count=200, seed=0, height_band=(0.0, 3.0))
    assert upper.area.sum() == pytest.approx(s.area / 2, rel=0.05)


# ------------------------------------------------------------------------------ filters


def test_height_band_like_the_thesis_experiment():
    s = load_structure(find_structure("thesis_cylinder_experiment"))
    lm = sample_landmarks(s, count=200, seed=0, height_band=(0.5, 1.1))
    assert len(lm) == 200
    assert lm.q[:, 2].min() >= 0.5 - 1e-6 and lm.q[:, 2].max() <= 1.1 + 1e-6
    assert lm.q[:, 2].min() < 0.55 and lm.q[:, 2].max() > 1.0  # the whole band is used
    assert (lm.m[:, 2] > 0.9).sum() > 0  # the top cap (z = 1.1) is in the band


def test_ground_contact_drops_downward_landmarks_near_the_ground():
    s = load_structure(find_structure("thesis_cylinder"))  # bottom cap at z = 0
    every = sample_landmarks(s, spacing=0.05, seed=0)
    down = (every.m[:, 2] < -0.7) & (every.q[:, 2] < 0.05)
    assert down.sum() > 20
    lm = sample_landmarks(s, spacing=0.05, seed=0, drop_downward_below=0.05)
    assert not ((lm.m[:, 2] < -0.7) & (lm.q[:, 2] < 0.05)).any()
    assert (lm.m[:, 2] > 0.9).sum() > 20  # the top cap stays


def test_region_box():
    s = load_structure(find_structure("wind_turbine"))
    lo, hi = np.array([-20.0, -20.0, 0.0]), np.array([20.0, 20.0, 30.0])  # the lower tower
    lm = sample_landmarks(s, count=150, seed=0, region=(lo, hi))
    assert len(lm) == 150
    assert np.all((lm.q >= lo) & (lm.q <= hi))


def test_bad_arguments():
    s = _mesh(_sphere())
    for kwargs, phrase in [
        ({}, "exactly one"),
        ({"count": 10, "spacing": 1.0}, "exactly one"),
        ({"count": 0}, "positive integer"),
        ({"count": 2.5}, "positive integer"),
        ({"spacing": -1.0}, "positive number"),
        ({"spacing": float("nan")}, "positive number"),
        ({"count": 5, "height_band": (2, 1)}, "lo < hi"),
        ({"count": 5, "region": ([0, 0, 0], [1, -1, 1])}, "lo < hi"),
        ({"count": 5, "height_band": (10, 11)}, "no part of the surface"),
        ({"spacing": 1e-4}, "candidate samples"),
    ]:
        with pytest.raises(LandmarkError, match=phrase):
            sample_landmarks(s, **kwargs)


# ------------------------------------------------------------------------------ files


@pytest.mark.parametrize("ext", ["ply", "npz"])
def test_save_load_round_trip(tmp_path, ext):
    lm = sample_landmarks(_mesh(_sphere()), count=100, seed=0)
    path = save_landmarks(lm, tmp_path / f"lm.{ext}")
    back = load_landmarks(path)
    np.testing.assert_array_equal(back.q, lm.q)
    np.testing.assert_allclose(back.m, lm.m, atol=1e-6)  # float32 normals in PLY
    np.testing.assert_allclose(back.area, lm.area, rtol=1e-6)
    assert back.spacing == pytest.approx(lm.spacing)
    # The PLY is a normal point cloud other tools (open3d) read.
    if ext == "ply":
        pc = o3d.io.read_point_cloud(str(path))
        np.testing.assert_allclose(np.asarray(pc.points), lm.q)
        assert pc.has_normals()
    with pytest.raises(LandmarkError, match=".ply or .npz"):
        save_landmarks(lm, tmp_path / "lm.csv")


def test_panel_field_landmarks_face_up_like_their_faces():
    """Disjoint thin single-sided panels on nothing: a ground-less visibility vote must not count
    rays towards the base as free (one panel used to come out flipped downward)."""
    from tests.support.hard_structures import panel_field

    field = panel_field()
    s = _mesh(field)
    lm = sample_landmarks(s, count=600, seed=0)
    hit = raycasting_scene(field).compute_closest_points(o3d.core.Tensor(lm.q.astype(np.float32)))
    truth = field.face_normals[hit["primitive_ids"].numpy()]
    assert len(lm) == 600
    assert (np.einsum("ij,ij->i", lm.m, truth) > 0.99).all()


# ------------------------------------------------------------------ winding without scipy


def _scipy_winding(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scipy version of planner.landmarks._consistent_winding before it became numpy
    (connected_components and breadth_first_order on sparse matrices): the reference.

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
    # Union of edge-sharing faces (any edge count) gives the components.
    g = _sparse.coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(n_f, n_f)).tocsr()
    n_comp, comp = _csgraph.connected_components(g, directed=False)
    # Spanning forest from a virtual root (index n_f) linked to one face per component.
    first = np.unique(comp, return_index=True)[1]
    rows = np.r_[fa, fb, np.full(len(first), n_f)]
    cols = np.r_[fb, fa, first]
    vals = np.r_[parity, parity, np.zeros(len(first), np.int8)].astype(np.float64) + 1.0
    w = _sparse.coo_matrix((vals, (rows, cols)), shape=(n_f + 1, n_f + 1)).tocsr()
    w.sum_duplicates()
    w.data = np.minimum(w.data, 2.0)  # duplicate pairs (two shared edges) -> keep a flag
    _, pred = _csgraph.breadth_first_order(w, n_f, directed=True, return_predecessors=True)
    ptr = pred.copy()
    ptr[n_f] = n_f
    ptr[ptr < 0] = np.flatnonzero(ptr < 0)
    nodes = np.arange(n_f + 1)
    edge_par = np.zeros(n_f + 1, np.int8)
    has = nodes != ptr
    edge_par[has] = (np.asarray(w[ptr[has], nodes[has]]).ravel() - 1.0).astype(np.int8)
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


def _mobius(n: int = 24) -> np.ndarray:
    """Faces of a Moebius strip (non-orientable: no winding agrees everywhere)."""
    f = []
    for i in range(n):
        a, b = 2 * i, 2 * i + 1
        c, d = (2 * (i + 1), 2 * (i + 1) + 1) if i < n - 1 else (1, 0)  # the half twist
        f += [[a, b, c], [b, d, c]]
    return np.array(f)


def _winding_cases():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(0)
    scrambled = sphere.faces.copy()
    flip = rng.random(len(scrambled)) < 0.4
    scrambled[flip] = scrambled[flip][:, ::-1]
    box = trimesh.creation.box().faces
    two = np.vstack([sphere.faces, box + len(sphere.vertices)])
    soup = np.arange(3 * 30).reshape(30, 3)  # no shared vertex: 30 components
    doubled = np.array([[0, 1, 2], [2, 1, 0], [0, 1, 3]])  # two faces sharing all their edges
    turbine = load_structure(find_structure("wind_turbine")).faces
    return {
        "sphere": sphere.faces,
        "scrambled": scrambled,
        "two parts": two,
        "soup": soup,
        "moebius": _mobius(),
        "doubled": doubled,
        "turbine": turbine,
    }


@pytest.mark.parametrize("jit", ["1", "0"])
@pytest.mark.parametrize("case", list(_winding_cases()))
def test_numpy_winding_is_the_scipy_one(case, jit, monkeypatch):
    """Both walks of the spanning forest (compiled and numpy) give scipy's."""
    monkeypatch.setenv("PLANNER_JIT", jit)
    f = _winding_cases()[case]
    flip, comp, closed = _consistent_winding(f)
    ref_flip, ref_comp, ref_closed = _scipy_winding(f)
    assert np.array_equal(comp, ref_comp)
    assert np.array_equal(closed, ref_closed)
    assert np.array_equal(flip, ref_flip)  # the same spanning forest, even where no winding agrees


@pytest.mark.parametrize("jit", ["1", "0"])
def test_components_and_breadth_first_tree_match_scipy_on_random_graphs(jit, monkeypatch):
    monkeypatch.setenv("PLANNER_JIT", jit)
    rng = np.random.default_rng(1)
    for n in (1, 5, 60, 400):
        a, b = rng.integers(0, n, (2, n))
        comp = _components(n, a, b)
        g = _sparse.coo_matrix((np.ones(n), (a, b)), shape=(n, n)).tocsr()
        n_ref, ref = _csgraph.connected_components(g, directed=False)
        assert np.array_equal(comp, ref) and comp.max() + 1 == n_ref
        vals = rng.integers(1, 3, n).astype(np.float64)
        root = int(a[0])  # a node with an out-edge
        pred, val = _breadth_first_tree(n, a, b, vals, root, cap=2.0)
        w = _sparse.coo_matrix((vals, (a, b)), shape=(n, n)).tocsr()
        w.sum_duplicates()
        w.data = np.minimum(w.data, 2.0)
        _, ref_pred = _csgraph.breadth_first_order(w, root, directed=True, return_predecessors=True)
        assert np.array_equal(pred, ref_pred)
        has = np.flatnonzero(pred >= 0)
        assert len(has) > 0 or n == 1
        assert np.array_equal(val[has], np.array([w[pred[j], j] for j in has]))
