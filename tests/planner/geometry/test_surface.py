"""Surface queries: distances, inside tests, segment clearance and visibility."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from planner.geometry.surface import SurfaceQuery, _is_closed

ASSETS = Path(__file__).resolve().parents[3] / "assets"


@pytest.fixture(scope="module")
def cube():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))  # [-1, 1]^3
    return SurfaceQuery.from_mesh(box.vertices, box.faces)


def test_distance_to_a_cube_matches_the_analytic_value(cube):
    rng = np.random.default_rng(0)
    p = rng.uniform(-4, 4, size=(500, 3))
    outside = np.abs(p).max(axis=1) > 1
    expected = np.linalg.norm(np.maximum(np.abs(p[outside]) - 1, 0), axis=1)
    np.testing.assert_allclose(cube.distance(p[outside]), expected, atol=1e-5)


def test_closedness_is_trimeshs_watertight_test():
    """Every edge in exactly two faces after merging equal positions: trimesh's
    ``is_watertight`` (its own vertex merge) on closed, holed, soup, doubled, degenerate and
    open meshes."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    v, f = sphere.vertices, sphere.faces
    soup = v[f].reshape(-1, 3)
    sinusoid = trimesh.load(ASSETS / "thesis_sinusoid.ply")
    cases = {
        "sphere": (v, f),
        "holed": (v, f[:-1]),
        "soup": (soup, np.arange(len(soup)).reshape(-1, 3)),
        "box": (trimesh.creation.box().vertices, trimesh.creation.box().faces),
        "two coincident spheres": (np.vstack([v, v]), np.vstack([f, f + len(v)])),
        "a face repeated": (v, np.vstack([f, f[:1]])),
        "open strip": (sinusoid.vertices, sinusoid.faces),
    }
    for name, (vertices, faces) in cases.items():
        expected = trimesh.Trimesh(vertices, faces, process=True).is_watertight
        assert _is_closed(np.asarray(vertices, dtype=np.float64), np.asarray(faces)) == expected, name
    assert sum(trimesh.Trimesh(*c, process=True).is_watertight for c in cases.values()) == 3


def test_inside_on_closed_meshes_and_never_on_open_ones(cube):
    assert cube.closed
    assert cube.inside([[0, 0, 0], [0.9, -0.9, 0.5], [1.5, 0, 0], [0, 0, -3]]).tolist() == [True, True, False, False]
    # A floor plate (two triangles) and a box without its lid have no inside.
    plate = SurfaceQuery.from_mesh(
        np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]])
    )
    assert not plate.closed and not plate.inside([[0, 0, 0.001], [0, 0, -0.001]]).any()
    box = trimesh.creation.box()
    lidless = SurfaceQuery.from_mesh(box.vertices, box.faces[box.face_normals[:, 2] < 0.5])
    assert not lidless.closed and not lidless.inside([[0, 0, 0]]).any()


def test_closed_detection_merges_repeated_vertices():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    soup = sphere.vertices[sphere.faces].reshape(-1, 3)  # STL-like: three vertices per face
    assert SurfaceQuery.from_mesh(soup, np.arange(len(soup)).reshape(-1, 3)).closed


def test_segment_clearance_is_conservative_and_zero_through_the_body(cube):
    a = np.array([[-3.0, 2.0, 0.0], [-3.0, 0.0, 0.0], [3.0, 3.0, 3.0]])
    b = np.array([[3.0, 2.0, 0.0], [3.0, 0.0, 0.0], [4.0, 3.0, 3.0]])
    d = cube.segment_min_distance(a, b, step=0.25)
    # Passing 1 m above the top face: true minimum 1; the bound is below it by < step / 2.
    assert 1.0 - 0.125 - 1e-6 <= d[0] <= 1.0 + 1e-6
    assert d[1] == 0.0  # straight through the cube
    assert np.sqrt(12.0) - 0.125 - 1e-6 <= d[2] <= np.sqrt(12.0) + 1e-6
    assert cube.segments_cross(a, b).tolist() == [False, True, False]


def _every_sample_min_distance(surface, a, b, step):
    """segment_min_distance as it was before its coarse-to-fine sampling: every sample
    queried (the reference the pruned version must equal)."""
    length = np.linalg.norm(b - a, axis=1)
    n_sub = np.maximum(1, np.ceil(length / step).astype(int))
    seg_id = np.repeat(np.arange(len(a)), n_sub + 1)
    starts = np.concatenate([[0], np.cumsum(n_sub + 1)[:-1]])
    local_k = np.arange(len(seg_id)) - np.repeat(starts, n_sub + 1)
    pts = a[seg_id] + (local_k / np.repeat(n_sub, n_sub + 1))[:, None] * (b - a)[seg_id]
    d = surface.distance(pts)
    h = np.repeat(length / n_sub, n_sub + 1)
    same = seg_id[1:] == seg_id[:-1]
    out = np.full(len(a), np.inf)
    np.minimum.at(out, seg_id, d)
    np.minimum.at(out, seg_id[1:], np.where(same, 0.5 * (d[1:] + d[:-1] - h[1:]), np.inf))
    out[surface.segments_cross(a, b)] = 0.0
    return np.maximum(out, 0.0)


@pytest.mark.parametrize("kind", ["mesh", "points"])
def test_segment_clearance_equals_querying_every_sample(cube, kind):
    """The coarse-to-fine sampling skips only samples that cannot hold a segment's minimum:
    the same result as querying them all, on long and short segments, passing near and
    far from the body, through it and along it."""
    rng = np.random.default_rng(3)
    surface = (
        cube
        if kind == "mesh"
        else SurfaceQuery.from_points(trimesh.creation.box(extents=(2.0, 2.0, 2.0)).sample(3000, seed=0))
    )
    a = rng.uniform(-6, 6, (300, 3))
    b = a + rng.normal(size=(300, 3)) * rng.choice([0.1, 1.0, 8.0], (300, 1))
    a[:10], b[:10] = [-5.0, 1.2, 0.0], [5.0, 1.2, 0.3]  # along a face, just above it
    for step in (0.05, 0.25, 1.0):
        np.testing.assert_array_equal(
            surface.segment_min_distance(a, b, step=step), _every_sample_min_distance(surface, a, b, step)
        )


@pytest.mark.parametrize("kind", ["mesh", "points"])
def test_polyline_clearance_equals_querying_every_sample(cube, kind):
    """The segments of a polyline (a trajectory: each ends where the next starts, so their
    samples repeat) give the result of querying every sample, repeats included."""
    rng = np.random.default_rng(4)
    surface = (
        cube
        if kind == "mesh"
        else SurfaceQuery.from_points(trimesh.creation.box(extents=(2.0, 2.0, 2.0)).sample(3000, seed=0))
    )
    p = np.array([3.0, -2.0, 0.5]) + np.cumsum(rng.normal(scale=0.12, size=(400, 3)), axis=0)
    for step in (0.05, 0.25):
        np.testing.assert_array_equal(
            surface.segment_min_distance(p[:-1], p[1:], step=step),
            _every_sample_min_distance(surface, p[:-1], p[1:], step),
        )


def test_visibility_is_blocked_by_the_body(cube):
    origins = np.array([[-3.0, 0, 0], [-3.0, 0, 0], [0, 0, 3.0]])
    targets = np.array([[3.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])  # far face, near face, top face
    assert cube.visible(origins, targets).tolist() == [False, True, True]


def test_point_cloud_queries():
    # A unit sphere sampled evenly (Fibonacci lattice), like a voxel-down-sampled scan.
    k = np.arange(4000) + 0.5
    z = 1 - 2 * k / 4000
    phi = np.pi * (1 + 5**0.5) * k
    pts = np.c_[np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z]
    cloud = SurfaceQuery.from_points(pts)
    assert not cloud.closed and not cloud.inside([[0, 0, 0]]).any()
    np.testing.assert_allclose(cloud.distance([[0, 0, 3.0]]), 2.0, atol=0.05)
    # Rays through the middle of the sphere hit the point shell; rays beside it do not.
    rng = np.random.default_rng(1)
    u = rng.normal(size=(50, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    assert not cloud.visible(-3 * u, 3 * u).any()
    side = np.cross(u, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    assert cloud.visible(-3 * u + 1.5 * side, 3 * u + 1.5 * side).all()


@pytest.mark.parametrize("kind", ["mesh", "points"])
def test_segments_keep_answers_as_the_sampled_minimum(cube, kind):
    """segments_keep(a, b, c) is segment_min_distance(a, b) >= c for every segment, also the
    ones it decides from their ends' distances (most of those far from the body)."""
    surface = cube if kind == "mesh" else SurfaceQuery.from_points(cube.vertices)
    rng = np.random.default_rng(12)
    a = rng.uniform(-4.0, 5.0, (400, 3))
    b = a + rng.normal(0, 1.5, (400, 3))
    b[:50] = a[:50] + rng.normal(0, 0.05, (50, 3))  # short ones too
    for clearance in (1e-3, 0.3, 1.0, 2.5):  # (>= 0 holds for every segment)
        full = surface.segment_min_distance(a, b, step=0.1) >= clearance
        keep = surface.segments_keep(a, b, clearance, step=0.1)
        assert np.array_equal(keep, full)
        assert 0 < full.sum() < len(a)
    d = surface.distance(np.vstack([a, b]))
    known = surface.segments_keep(a, b, 1.0, step=0.1, d_a=d[:400], d_b=d[400:])
    assert np.array_equal(known, surface.segment_min_distance(a, b, step=0.1) >= 1.0)
    # The shortcut decided some: their ends bound the distance above the clearance.
    bound = 0.5 * (d[:400] + d[400:] - np.linalg.norm(b - a, axis=1))
    assert (bound > 1.1).sum() > 50
