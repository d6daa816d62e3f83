"""The clearance queries of a point-cloud structure (:class:`CloudSurfaceQuery`): its pruned,
memoised segment minimum is the base class's sampled minimum, bit for bit."""

from __future__ import annotations

import numpy as np

from planner.geometry.structure import Structure
from planner.geometry.surface import SurfaceQuery
from tests.support import scans
from tests.planner.mission.test_flight_ready import STRUCTURES


def _cloud_query():
    mesh = STRUCTURES["statue"]()
    scan = scans.lidar_scan(mesh, stations=6, points=40_000, seed=0, ground_z=float(mesh.bounds[0][2]))
    return Structure(kind="points", points=scan.points, sensors=scan.sensors).surface_query(), mesh


def test_segment_minimum_is_the_sampled_minimum_and_is_remembered():
    q, mesh = _cloud_query()
    rng = np.random.default_rng(3)
    lo, hi = mesh.bounds
    # Long legs anywhere around the statue, and short ones just off the scanned surface.
    a = lo - 4 + rng.random((150, 3)) * (hi - lo + 8)
    b = lo - 4 + rng.random((150, 3)) * (hi - lo + 8)
    k = rng.integers(0, len(q.points), 150)
    off = rng.normal(size=(150, 3))
    near = q.points[k] + 1.5 * off / np.linalg.norm(off, axis=1, keepdims=True)
    a, b = np.concatenate([a, near]), np.concatenate([b, near + rng.normal(size=(150, 3))])
    expected = SurfaceQuery.segment_min_distance(q, a, b, step=0.1)
    assert (expected < 2.0).any() and (expected > 2.0).any()  # legs on both sides of a clearance
    got = q.segment_min_distance(a, b, step=0.1)
    np.testing.assert_array_equal(got, expected)
    # Asked again, partly and in another order (the memo), and with another step (not the memo's).
    order = rng.permutation(len(a))[:100]
    np.testing.assert_array_equal(q.segment_min_distance(a[order], b[order], step=0.1), expected[order])
    np.testing.assert_array_equal(
        q.segment_min_distance(a[:20], b[:20], step=0.3), SurfaceQuery.segment_min_distance(q, a[:20], b[:20], step=0.3)
    )
    # The bound the pruning relies on: no point of the surface is farther than reach from a raw point,
    # but for the loose triangles it leaves to an exact query.
    tight = q.faces[~_loose_mask(q)]
    corners = q.vertices[tight].reshape(-1, 3)
    centroids = q.vertices[tight].mean(axis=1)
    for probe in (corners, centroids):
        d, _ = q._raw_tree.query(probe - q.origin)
        assert d.max() <= q.reach + 1e-9


def _loose_mask(q) -> np.ndarray:
    if q._loose is None:
        return np.zeros(len(q.faces), dtype=bool)
    keys = {tuple(f) for f in q._loose.faces.tolist()}
    return np.array([tuple(f) in keys for f in q.faces.tolist()])
