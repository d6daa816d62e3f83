"""PointIndex and pairs_within: the numpy answers for small sets are scipy's KD-tree's."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from planner.geometry import neighbours
from planner.geometry.neighbours import SMALL_POINTS, PointIndex, pairs_within


def _cloud(n, seed):
    return np.random.default_rng(seed).uniform(-5.0, 5.0, (n, 3))


@pytest.mark.parametrize("n", [1, 7, 300, SMALL_POINTS + 10])
def test_ball_lists_are_the_kd_trees(n):
    pts = _cloud(n, seed=n)
    x = _cloud(40, seed=n + 1)
    index = PointIndex(pts)
    assert (index._tree is None) == (n <= SMALL_POINTS)
    ours = index.query_ball_point(x, r=2.5)
    ref = cKDTree(pts).query_ball_point(x, r=2.5)
    assert len(ours) == len(x)
    assert [sorted(o.tolist()) for o in ours] == [sorted(r) for r in ref]
    assert sum(len(o) for o in ours) > 0 or n == 1


@pytest.mark.parametrize("jit", ["1", "0"])  # k = 1 on 60 x 500: the compiled search, or numpy's blocks
@pytest.mark.parametrize("k", [1, 5])
def test_nearest_are_the_kd_trees(k, jit, monkeypatch):
    monkeypatch.setenv("PLANNER_JIT", jit)
    pts = _cloud(500, seed=3)
    x = _cloud(60, seed=4)
    d, i = PointIndex(pts).query(x, k=k)
    d_ref, i_ref = cKDTree(pts).query(x, k=k)
    assert d.shape == d_ref.shape and i.shape == i_ref.shape
    np.testing.assert_allclose(d, d_ref, rtol=1e-12)
    assert np.array_equal(i, i_ref)  # random points: no ties
    d1, i1 = PointIndex(pts).query(x[0], k=k)  # one point: no query axis
    np.testing.assert_allclose(d1, d_ref[0], rtol=1e-12)
    assert np.array_equal(i1, i_ref[0])


@pytest.mark.parametrize("jit", ["1", "0"])  # the compiled scan or numpy's blocks
def test_pairs_are_the_kd_trees_in_both_regimes(jit, monkeypatch):
    monkeypatch.setenv("PLANNER_JIT", jit)
    pts = _cloud(800, seed=5)
    ref = {tuple(p) for p in cKDTree(pts).query_pairs(1.0, output_type="ndarray").tolist()}
    ours = pairs_within(pts, 1.0)
    assert ours.dtype == np.int64 and np.all(ours[:, 0] < ours[:, 1])
    assert np.array_equal(ours, np.array(sorted(ref)))  # sorted by i, then j
    assert {tuple(p) for p in ours.tolist()} == ref and len(ref) > 100
    monkeypatch.setattr(neighbours, "SMALL_POINTS", 100)  # the KD-tree path of the same call
    assert {tuple(p) for p in pairs_within(pts, 1.0).tolist()} == ref


def test_blocks_cover_every_query(monkeypatch):
    """Queries are answered in blocks of the distance matrix: a block boundary drops none."""
    monkeypatch.setattr(neighbours, "_BLOCK", 1000)
    pts = _cloud(300, seed=6)
    x = _cloud(25, seed=7)
    ours = PointIndex(pts).query_ball_point(x, r=3.0)
    ref = cKDTree(pts).query_ball_point(x, r=3.0)
    assert [o.tolist() for o in ours] == [sorted(r) for r in ref]
    assert {tuple(p) for p in pairs_within(pts, 1.5).tolist()} == {
        tuple(p) for p in cKDTree(pts).query_pairs(1.5, output_type="ndarray").tolist()
    }
    assert np.array_equal(PointIndex(pts).query(x)[1], cKDTree(pts).query(x)[1])


def test_bad_input_raises():
    with pytest.raises(ValueError, match="shape"):
        PointIndex(np.zeros(3))
    with pytest.raises(ValueError, match="k must be"):
        PointIndex(np.zeros((2, 3))).query(np.zeros(3), k=3)
    assert pairs_within(np.zeros((0, 3)), 1.0).shape == (0, 2)
