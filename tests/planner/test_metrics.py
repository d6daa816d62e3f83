"""The planner-independent coverage scorer (planner.metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.metrics import cumulated_coverage, sample_weights
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.scenario import AgentTrajectory


def _traj(t, p, n):
    t = np.asarray(t, dtype=float)
    return AgentTrajectory(t=t, p=np.asarray(p, dtype=float), n=np.asarray(n, dtype=float),
                           mode=np.zeros(len(t), dtype=np.int64))


def test_sample_weights_are_the_trapezoid_rule():
    w = sample_weights([0.0, 1.0, 3.0, 3.5])
    np.testing.assert_allclose(w, [0.5, 1.5, 1.25, 0.25])
    assert w.sum() == pytest.approx(3.5)
    assert sample_weights([2.0]).tolist() == [0.0]


def test_hovering_at_the_optimal_pose_accumulates_time():
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.0))
    q = np.array([[0.0, 0, 0], [10.0, 0, 0]])           # the second is out of range
    m = np.array([[0.0, 0, 1], [0.0, 0, 1]])
    t = np.linspace(0, 4, 9)
    traj = _traj(t, np.tile([0.0, 0, 1], (9, 1)), np.tile([0.0, 0, -1], (9, 1)))
    c = cumulated_coverage([traj, traj], q, m, model)
    np.testing.assert_allclose(c, [8.0, 0.0])           # per = 1 for 4 s, twice


def test_resampling_integrates_a_pass_more_finely():
    """A fly-over sampled coarsely: resampling to small steps converges to the integral
    of the perception along the straight segments."""
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.0))
    q, m = np.array([[0.0, 0, 0]]), np.array([[0.0, 0, 1]])
    t = np.array([0.0, 2.0, 4.0])
    p = np.array([[-2.0, 0, 1], [0.3, 0, 1], [2.0, 0, 1]])
    n = np.tile([0.0, 0, -1], (3, 1))
    fine_t = np.linspace(0, 4, 4001)
    fine_p = np.concatenate([np.linspace(p[0], p[1], 2001)[:-1], np.linspace(p[1], p[2], 2001)])
    exact = cumulated_coverage([_traj(fine_t, fine_p, np.tile([0.0, 0, -1], (4001, 1)))], q, m, model)[0]
    coarse = cumulated_coverage([_traj(t, p, n)], q, m, model)[0]
    resampled = cumulated_coverage([_traj(t, p, n)], q, m, model, max_step=0.01)[0]
    assert abs(resampled - exact) < 1e-3 * exact
    assert abs(coarse - exact) > 10 * abs(resampled - exact)
