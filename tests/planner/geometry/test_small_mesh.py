"""SmallMesh: exact closest points and ray hits, compiled and numpy paths, against brute
force and open3d."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner._jit import jit_enabled
from planner.geometry.small_mesh import LEAF_SIZE, SmallMesh, closest_on_triangles, ray_triangle_t
from planner.geometry.structure import load_structure
from planner.geometry.surface import SMALL_MESH_FACES, SurfaceQuery, o3d_tensor, raycasting_scene

ASSETS = Path(__file__).resolve().parents[3] / "assets"


def _sinusoid():
    s = load_structure(ASSETS / "thesis_sinusoid.ply")
    return s.vertices, s.faces


def _queries(v, count, seed):
    rng = np.random.default_rng(seed)
    lo, hi = v.min(axis=0) - 2.0, v.max(axis=0) + 2.0
    p = rng.uniform(lo, hi, (count, 3))
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return p, d


def _brute_closest(p, v, f):
    pairs_p = np.repeat(p, len(f), axis=0)
    face = np.tile(np.arange(len(f)), len(p))
    c = closest_on_triangles(pairs_p, v[f[face, 0]], v[f[face, 1]], v[f[face, 2]])
    return np.linalg.norm(pairs_p - c, axis=1).reshape(len(p), len(f)).min(axis=1)


def _brute_first_hit(o, d, v, f):
    face = np.tile(np.arange(len(f)), len(o))
    t = ray_triangle_t(np.repeat(o, len(f), 0), np.repeat(d, len(f), 0), v[f[face, 0]], v[f[face, 1]], v[f[face, 2]])
    return t.reshape(len(o), len(f)).min(axis=1)


@pytest.mark.parametrize("jit", ["1", "0"])
def test_closest_is_the_minimum_over_every_triangle(jit, monkeypatch):
    monkeypatch.setenv("PLANNER_JIT", jit)
    v, f = _sinusoid()
    mesh = SmallMesh(v, f)
    assert (mesh._kernels is not None) == (jit == "1" and jit_enabled())
    p, _ = _queries(v, 200, seed=1)
    d, c, face = mesh.closest(p)
    np.testing.assert_allclose(d, _brute_closest(p, v, f), rtol=0, atol=1e-12)
    # The returned point is on the returned face, at the returned distance.
    np.testing.assert_allclose(np.linalg.norm(p - c, axis=1), d, atol=1e-12)
    on_face = closest_on_triangles(p, v[f[face, 0]], v[f[face, 1]], v[f[face, 2]])
    np.testing.assert_allclose(on_face, c, atol=1e-12)


def test_compiled_and_numpy_paths_agree(monkeypatch):
    pytest.importorskip("numba")  # both paths, whatever PLANNER_JIT says outside
    v, f = _sinusoid()
    p, d = _queries(v, 500, seed=2)
    t_max = np.where(np.arange(len(p)) % 2 == 0, np.inf, 2.5)
    out = {}
    for jit in ("1", "0"):
        monkeypatch.setenv("PLANNER_JIT", jit)
        mesh = SmallMesh(v, f)
        out[jit] = (*mesh.closest(p), mesh.first_hit(p, d, t_max))
    np.testing.assert_allclose(out["1"][0], out["0"][0], atol=1e-12)
    np.testing.assert_allclose(out["1"][1], out["0"][1], atol=1e-12)
    assert np.array_equal(out["1"][2], out["0"][2])  # same face (ties to the lowest index)
    hit1, hit0 = np.isfinite(out["1"][3]), np.isfinite(out["0"][3])
    assert np.array_equal(hit1, hit0) and hit1.sum() > 30
    np.testing.assert_allclose(out["1"][3][hit1], out["0"][3][hit0], atol=1e-12)


@pytest.mark.parametrize("jit", ["1", "0"])
def test_first_hit_is_the_nearest_crossing_within_reach(jit, monkeypatch):
    monkeypatch.setenv("PLANNER_JIT", jit)
    v, f = _sinusoid()
    mesh = SmallMesh(v, f)
    o, d = _queries(v, 150, seed=3)
    # Axis-aligned rays too (zero direction components take the slab test's special case).
    o = np.vstack([o, [[0.3, 0.2, 5.0], [0.3, 3.0, 3.0], [-7.0, 0.1, 1.0]]])
    d = np.vstack([d, [[0.0, 0.0, -1.0], [0.0, -0.6, -0.8], [1.0, 0.0, 0.0]]])
    brute = _brute_first_hit(o, d, v, f)
    t = mesh.first_hit(o, d, np.full(len(o), np.inf))
    assert np.array_equal(np.isfinite(t), np.isfinite(brute)) and np.isfinite(t).sum() > 20
    np.testing.assert_allclose(t[np.isfinite(t)], brute[np.isfinite(brute)], atol=1e-12)
    assert np.isfinite(t[-3:]).all()  # the three axis-aligned rays cross the sheet
    reach = np.where(np.isfinite(brute), brute, 1.0) * 0.999
    assert np.isinf(mesh.first_hit(o, d, reach)).all()  # nothing before the first hit


def test_agrees_with_open3d_to_its_float32_rounding():
    """open3d works in float32: distances agree to ~1e-6 m (points a little more, where two
    triangles are almost equally close); rays hit and miss alike except within ~1e-5 of a
    triangle edge seen edge-on (grazing), none of which these random rays come near."""
    v, f = _sinusoid()
    mesh = SmallMesh(v, f)
    p, d = _queries(v, 400, seed=4)
    scene = raycasting_scene(v, f, np.zeros(3))
    ans = scene.compute_closest_points(o3d_tensor(p.astype(np.float32)))
    c_o3d = ans["points"].numpy().astype(np.float64)
    dist, _, _ = mesh.closest(p)
    np.testing.assert_allclose(np.linalg.norm(p - c_o3d, axis=1), dist, atol=2e-6)
    rays = np.concatenate([p, d], axis=1).astype(np.float32)
    t_o3d = scene.cast_rays(o3d_tensor(rays))["t_hit"].numpy().astype(np.float64)
    t = mesh.first_hit(p, d, np.full(len(p), np.inf))
    assert np.array_equal(np.isfinite(t), np.isfinite(t_o3d))
    np.testing.assert_allclose(t[np.isfinite(t)], t_o3d[np.isfinite(t_o3d)], atol=1e-5)


def test_degenerate_triangle_gives_its_edge_point():
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2]])  # collinear: a segment
    for jit in ("1", "0"):
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("PLANNER_JIT", jit)
            d, c, _ = SmallMesh(v, f).closest(np.array([[1.5, 2.0, 0.0], [-1.0, 0.0, 0.0]]))
        np.testing.assert_allclose(d, [2.0, 1.0], atol=1e-12)
        np.testing.assert_allclose(c, [[1.5, 0.0, 0.0], [0.0, 0.0, 0.0]], atol=1e-12)


def test_bad_faces_raise():
    with pytest.raises(ValueError, match="faces"):
        SmallMesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=int))


def test_surface_query_uses_it_for_small_meshes_and_open3d_for_inside_of_closed_ones():
    v, f = _sinusoid()
    assert len(f) <= SMALL_MESH_FACES
    surface = SurfaceQuery.from_mesh(v + 100.0, f)  # away from the origin: the shift is applied
    assert surface._small is not None and surface._scene is None
    p, _ = _queries(v + 100.0, 50, seed=5)
    np.testing.assert_allclose(surface.distance(p), _brute_closest(p, v + 100.0, f), atol=1e-9)
    # A closed cube: inside() is open3d's parity test, built on first use.
    cube_v = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    cube_f = np.array(
        [
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ]
    )
    cube = SurfaceQuery.from_mesh(cube_v, cube_f)
    assert cube.closed and cube._small is not None
    assert cube.inside(np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5]])).tolist() == [True, False]
    assert cube.segments_cross(np.array([[0.5, 0.5, -1.0]]), np.array([[0.5, 0.5, 2.0]])).tolist() == [True]
    np.testing.assert_allclose(cube.distance(np.array([[0.5, 0.5, 3.0]])), [2.0], atol=1e-12)


def test_hierarchy_partitions_the_faces_into_nested_boxes():
    v, f = _sinusoid()
    mesh = SmallMesh(v, f)
    t = mesh.tree
    leaf = t["left"] < 0
    assert sorted(t["perm"].tolist()) == list(range(len(f)))
    assert t["count"][leaf].sum() == len(f) and t["count"][leaf].max() <= LEAF_SIZE
    assert t["count"][leaf].min() >= LEAF_SIZE // 2
    for k in np.flatnonzero(leaf):  # each leaf's box holds its triangles
        faces = t["perm"][t["start"][k] : t["start"][k] + t["count"][k]]
        corners = np.concatenate([mesh.a[faces], mesh.b[faces], mesh.c[faces]])
        assert np.all(corners >= t["lo"][k]) and np.all(corners <= t["hi"][k])
    inner = np.flatnonzero(~leaf)
    for child in (t["left"][inner], t["right"][inner]):  # children inside their parent
        assert np.all(t["lo"][child] >= t["lo"][inner]) and np.all(t["hi"][child] <= t["hi"][inner])
    assert len(np.unique(np.r_[t["left"][inner], t["right"][inner]])) == 2 * len(inner) == len(t["lo"]) - 1


def _hard_mesh(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """More faces than SMALL_MESH_FACES (so the large-mesh path) and hard on a hierarchy:
    a fine grid folded over itself 1 mm apart, 60 m slivers across it, degenerate faces
    (a point, collinear corners), repeated faces and isolated triangles far out."""
    rng = np.random.default_rng(seed)
    k = 50
    x, y = np.meshgrid(np.linspace(0, 10, k), np.linspace(0, 10, k))
    grid = np.column_stack([x.ravel(), y.ravel(), 0.2 * np.sin(x.ravel())])
    quads = [(r * k + c, r * k + c + 1, (r + 1) * k + c) for r in range(k - 1) for c in range(k - 1)]
    quads += [(r * k + c + 1, (r + 1) * k + c + 1, (r + 1) * k + c) for r in range(k - 1) for c in range(k - 1)]
    f_grid = np.array(quads)
    v = [grid, grid + [0.0, 0.0, 1e-3]]  # the fold: the same sheet 1 mm above
    f = [f_grid, f_grid + len(grid)]
    base = 2 * len(grid)
    slivers = []
    for s in range(40):
        a = rng.uniform(-2, 12, 3)
        slivers += [a, a + rng.normal(0, 30, 3), a + rng.normal(0, 0.01, 3)]
    v.append(np.array(slivers))
    f.append(base + np.arange(120).reshape(40, 3))
    base += 120
    odd = np.array(
        [[3.0, 3.0, 0.5], [3.0, 3.0, 0.5], [3.0, 3.0, 0.5], [0.0, 0.0, 2.0], [1.0, 1.0, 2.0], [2.0, 2.0, 2.0]]
    )
    far = rng.uniform(50, 60, (30, 3))
    v += [odd, far]
    f += [base + np.array([[0, 1, 2], [3, 4, 5], [3, 4, 5]]), base + 6 + np.arange(30).reshape(10, 3)]
    f_all = np.concatenate(f + [f_grid[:50]])  # and 50 faces twice
    return np.concatenate(v), f_all


@pytest.mark.parametrize("jit", ["1", "0"])
def test_large_meshes_get_exact_closest_points_from_the_hierarchy_and_rays_from_open3d(jit, monkeypatch):
    """A mesh above SMALL_MESH_FACES: closest points are the exact minimum over every triangle
    from the compiled walk, under PLANNER_JIT=0 too (the numpy walk takes ~0.7 ms a point
    there; open3d would give that path float32 numbers), its rays open3d's; away from the
    origin, where open3d's float32 alone would be off by ~1e-5. The numpy walk itself on the
    same mesh: the same numbers to 1e-12."""
    monkeypatch.setenv("PLANNER_JIT", jit)
    v, f = _hard_mesh(seed=7)
    assert len(f) > SMALL_MESH_FACES
    shift = np.array([3000.0, -2000.0, 50.0])
    surface = SurfaceQuery.from_mesh(v + shift, f)
    assert surface._small is None and surface._scene is not None and surface._closest_mesh is not None
    assert surface.casts_with_open3d
    assert surface._closest_mesh._kernels is not None  # compiled, whatever PLANNER_JIT says
    rng = np.random.default_rng(8)
    p = rng.uniform(v.min(axis=0) - 3.0, v.max(axis=0) + 3.0, (150, 3))
    p[:40] = v[rng.choice(len(v), 40)] + rng.normal(0, 1e-3, (40, 3))  # on and next to the sheets
    d, c, normal = surface.closest(p + shift)
    np.testing.assert_allclose(d, _brute_closest(p, v, f), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(p + shift - c, axis=1), d, atol=1e-9)
    # The normal is the unit normal of a face at that distance.
    assert np.all(np.abs(np.linalg.norm(normal, axis=1) - 1.0) < 1e-9)
    numpy_walk = SmallMesh(v + shift - surface.origin, f, compiled=False)  # the surface's frame
    assert numpy_walk._kernels is None
    d_np, c_np, face_np = numpy_walk.closest(p + shift - surface.origin)
    np.testing.assert_allclose(d_np, d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c_np + surface.origin, c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(numpy_walk.normals[face_np], normal, rtol=0, atol=1e-12)


def test_turbine_closest_points_match_trimesh_and_open3d():
    """The turbine (11,916 faces, open3d's rays): closest points from the hierarchy equal
    trimesh's exact ones, and open3d's to its float32 rounding -- up to ~0.12 mm next to the
    tower's 62.5 m slivers (0.3 m wide), where float32 products of their edges lose that much;
    elsewhere a few micrometres."""
    import trimesh

    s = load_structure(ASSETS / "wind_turbine.ply")
    surface = s.surface_query()
    assert surface._closest_mesh is not None and surface.casts_with_open3d
    rng = np.random.default_rng(9)
    lo, hi = s.vertices.min(axis=0) - 12.0, s.vertices.max(axis=0) + 12.0
    p = rng.uniform(lo, hi, (300, 3))
    d, c, _ = surface.closest(p)
    mesh = trimesh.Trimesh(s.vertices, s.faces, process=False)
    c_tm, d_tm, _ = trimesh.proximity.closest_point(mesh, p)
    np.testing.assert_allclose(d, d_tm, rtol=0, atol=1e-9)
    ans = surface._scene.compute_closest_points(o3d_tensor((p - surface.origin).astype(np.float32)))
    d_o3d = np.linalg.norm(p - surface.origin - ans["points"].numpy().astype(np.float64), axis=1)
    np.testing.assert_allclose(d, d_o3d, rtol=0, atol=5e-4)
    assert np.median(np.abs(d - d_o3d)) < 1e-5
