"""Transit roadmap on the free-space shell around a structure."""

from __future__ import annotations

import numpy as np
import pytest

from planner.geometry.roadmap import Roadmap, RoadmapError
from tests.planner.planners.inspection_fixtures import box_structure


@pytest.fixture(scope="module")
def box_roadmap():
    mesh, surface, q, m = box_structure(extents=(4.0, 4.0, 6.0), count=10)
    return Roadmap.build(surface, clearance=1.0, spacing=0.8, floor=0.0)


def test_nodes_lie_in_the_free_space_shell_and_edges_are_clear(box_roadmap):
    rm = box_roadmap
    d = rm.surface.distance(rm.nodes)
    assert len(rm.nodes) > 100 and len(rm.edges) > 3 * len(rm.nodes)
    assert d.min() >= rm.clearance + 0.5 * rm.spacing - 1e-9
    assert d.max() <= rm.clearance + 2.5 * rm.spacing + 1e-9
    assert not rm.surface.inside(rm.nodes).any()
    assert rm.nodes[:, 2].min() >= 0.0
    a, b = rm.nodes[rm.edges[:, 0]], rm.nodes[rm.edges[:, 1]]
    assert rm.surface.segment_min_distance(a, b, step=0.05).min() >= rm.clearance - 1e-9
    np.testing.assert_allclose(rm.lengths, np.linalg.norm(a - b, axis=1))


def test_path_goes_around_the_structure(box_roadmap):
    rm = box_roadmap
    a, b = np.array([-4.0, 0.3, 2.0]), np.array([4.0, -0.2, 3.0])
    assert rm.surface.segments_cross(a[None], b[None])[0]  # the straight line goes through
    path = rm.path(a, b)
    np.testing.assert_array_equal(path[0], a)
    np.testing.assert_array_equal(path[-1], b)
    assert len(path) >= 3
    assert not rm.surface.segments_cross(path[:-1], path[1:]).any()
    assert rm.surface.segment_min_distance(path[:-1], path[1:], step=0.05).min() >= rm.clearance - 1e-9
    assert path[:, 2].min() >= 0.0
    # Going round (over the top or past a side at >= 1 m from it) is longer than the straight
    # line; after the shortcut it stays well below the grid walk.
    straight = np.linalg.norm(b - a)
    length = Roadmap.length(path)
    print(f"straight {straight:.2f} m, roadmap path {length:.2f} m, {len(path)} waypoints")
    assert straight + 1.0 < length < 1.8 * straight


def test_visible_points_are_joined_directly(box_roadmap):
    a, b = np.array([-4.0, -4.0, 1.0]), np.array([-4.0, 4.0, 5.0])
    path = box_roadmap.path(a, b)
    assert path.shape == (2, 3)


def test_shortcut_keeps_only_needed_corners(box_roadmap):
    rm = box_roadmap
    line = np.linspace([-4.0, -4.0, 1.0], [-4.0, 4.0, 1.0], 9)
    out = rm.shortcut(line)
    np.testing.assert_array_equal(out, line[[0, -1]])


def test_unreachable_end_raises(box_roadmap):
    with pytest.raises(RoadmapError, match="no clear connection"):
        box_roadmap.path(np.array([0.0, 0.0, 3.0]), np.array([5.0, 5.0, 3.0]))  # inside the box


def test_bad_clearance_raises():
    mesh, surface, q, m = box_structure(count=10)
    with pytest.raises(RoadmapError, match="clearance"):
        Roadmap.build(surface, clearance=-1.0)


def test_default_spacing_and_grid_cap():
    mesh, surface, q, m = box_structure(extents=(4.0, 4.0, 6.0), count=10)
    rm = Roadmap.build(surface, clearance=0.5)
    diag = np.linalg.norm([4.0, 4.0, 6.0])
    assert rm.spacing >= max(0.5, diag / 40) - 1e-12
    assert len(rm.nodes) > 0
