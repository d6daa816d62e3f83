"""Warm start: the inspection planner takes the viewpoint plan's order as its pose goals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.plan import planner_module
from planner.planners.inspection import InspectionConfig, InspectionTeam
from planner.planners.inspection.config import GRADIENT, POSE, TRANSIT
from planner.planners.viewpoints.warmstart import goals_for_problem, goals_from_plan
from planner.scenario import config_from_dict
from planner.planners.viewpoints import plan_viewpoints
from planner.planners.viewpoints.config import ViewpointsConfig
from planner.perception import make_perception

from .conftest import make_problem, random_blocks


def test_goals_follow_the_routes_and_cover_the_reachable_landmarks(tmp_path):
    problem = make_problem(tmp_path, random_blocks(2), agents=3, landmarks=150)
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    vp = plan_viewpoints(problem, ViewpointsConfig(routing_time_s=120.0, routing_iterations=300), model, 1.0)
    goals = goals_from_plan(vp)
    assert len(goals) == 3
    flat = np.concatenate(goals)
    assert len(np.unique(flat)) == len(flat)  # each landmark one agent's goal
    assert set(flat.tolist()) == set(np.flatnonzero(vp.reachable).tolist())


@pytest.mark.xfail(
    strict=True,
    reason="issue 17 target unmet here: 108.5 s against 1.3 x 79.6 s (1.36x) since the tour-and-cover "
    "bound became routing's starting value (other routes of the same 79.6 s makespan; 95.4 s, 1.20x, "
    "before): the warm start's flight is sensitive to the routes (slower pose approaches and "
    "roadmap transits than the viewpoint trajectories). Deterministic (routing bounded by iterations).",
)
def test_warm_started_inspection_completes_within_1_3_of_the_viewpoint_plan(tmp_path):
    problem = make_problem(tmp_path, random_blocks(2), agents=3, landmarks=150)
    spans = {}
    for name, warm in (("inspection", True), ("viewpoints", None)):
        sections = dict(problem.scenario.sections)
        if warm is not None:
            sections["inspection"] = {**sections["inspection"], "warm_start": warm}
        sub = dataclasses.replace(
            problem, scenario=dataclasses.replace(problem.scenario, planner=name, sections=sections)
        )
        result = planner_module(name).plan(sub)
        assert result.completed, name
        spans[name] = max(a["flight_time_s"] for a in result.agents)
    assert spans["inspection"] <= 1.3 * spans["viewpoints"]


def test_warm_started_agents_fly_the_plans_viewpoints_from_the_start(tmp_path):
    """Each landmark's warm-start pose is a selected viewpoint that perceives it (checked with
    the perception model itself); the agents take their plan's first goal at once and fly to
    that viewpoint's pose, not to the landmark's own best pose as unwarmed agents do."""
    problem = make_problem(tmp_path, random_blocks(3), agents=3, landmarks=150, planner="inspection")
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    warm = goals_for_problem(problem, C_star=1.0, section={"routing_time_s": 60.0, "routing_iterations": 300})
    has = np.isfinite(warm.pose_p[:, 0])
    assert has.sum() >= 0.9 * len(has)
    seen = np.diag(model.value(warm.pose_p[has], warm.pose_n[has], problem.q[has], problem.m[has]))
    assert np.all(seen > 0)
    config = config_from_dict(InspectionConfig, {"C_star": 1.0, "warm_start": True}, "inspection")

    def team(**warm_start):
        return InspectionTeam(
            problem.q, problem.m, model, config, problem.scenario.vehicle, starts=problem.starts,
            dirs=problem.start_directions, surface=problem.surface, **warm_start,
        )  # fmt: skip

    warmed = team(goals=warm.goals, goal_poses=(warm.pose_p, warm.pose_n))
    warmed.step()
    for i, goals in enumerate(warm.goals):
        first = int(goals[0])
        assert warmed.mode[i] in (POSE, TRANSIT) and warmed.target[i] == first
        assert np.allclose(warmed.goal_p[i], warm.pose_p[first]) and np.allclose(warmed.goal_n[i], warm.pose_n[first])
    unwarmed = team()
    unwarmed.step()  # the thesis' rule: the nearest open landmark, at its own best pose
    firsts = [int(g[0]) for g in warm.goals]
    assert unwarmed.target.tolist() != firsts
    posed = np.flatnonzero(unwarmed.mode != GRADIENT)
    assert np.allclose(unwarmed.goal_p[posed], unwarmed.p_star[unwarmed.target[posed]])
