"""The makespan lower bound is below every planner's makespan for what that planner
covered, on random small instances (viewpoints, orbit, inspection)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.metrics import cumulated_coverage
from planner.perception import make_perception
from planner.plan import planner_module
from planner.planners.viewpoints.bound import free_end_time, makespan_lower_bound, reach_bound
from planner.planners.viewpoints.routing import rest_to_rest_time

from .conftest import make_problem, random_blocks


def test_motion_time_formulas():
    v, a = 3.0, 2.0
    # Short: triangular; long: trapezoid; continuous at the switch length.
    assert rest_to_rest_time(1.0, v, a) == pytest.approx(2 * np.sqrt(0.5))
    assert rest_to_rest_time(30.0, v, a) == pytest.approx(10.0 + 1.5)
    L = v**2 / a
    assert rest_to_rest_time(L - 1e-9, v, a) == pytest.approx(rest_to_rest_time(L, v, a))
    assert free_end_time(L / 2, v, a) == pytest.approx(v / a)
    assert free_end_time(0.0, v, a) == 0.0


def test_reach_bound_of_a_far_landmark():
    homes = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    q = np.array([[50.0, 0.0, 0.0]])
    # 50 m away, perceivable from 10 m: 40 m out and back at best, plus C*/N of viewing.
    b = reach_bound(q, homes, 10.0, 2.0, v_max=4.0, a_max=2.0)
    assert b == pytest.approx(2 * (40.0 / 4.0 + 4.0 / 4.0) + 1.0)


@pytest.mark.parametrize("seed", [1, 2])
def test_lower_bound_below_every_planners_makespan(tmp_path, seed):
    problem = make_problem(tmp_path, random_blocks(seed), agents=2, landmarks=70, seed=seed)
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    vehicle = problem.scenario.vehicle
    for name in ("viewpoints", "orbit", "inspection"):
        sub = dataclasses.replace(problem, scenario=dataclasses.replace(problem.scenario, planner=name))
        result = planner_module(name).plan(sub)
        coverage = cumulated_coverage(result.trajectories, problem.q, problem.m, model)
        covered = coverage >= 1.0
        makespan = max(float(tr.t[-1] - tr.t[0]) for tr in result.trajectories)
        bound = makespan_lower_bound(
            problem.q[covered], problem.starts, model, 1.0, v_max=vehicle.v_max, a_max=vehicle.a_max
        )
        assert 0 < bound["lower_bound_s"] <= makespan, name
        if name == "viewpoints":
            assert result.extra["lower_bound_s"] <= makespan
            assert result.extra["lower_bounds"]["stop_and_shoot_bound_s"] <= makespan
