"""Surface queries: distances, inside tests, segment clearance and visibility."""

import numpy as np
import pytest
import trimesh

from planner.geometry.surface import SurfaceQuery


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
