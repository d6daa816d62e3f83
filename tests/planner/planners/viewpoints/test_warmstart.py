"""Warm start: the inspection planner takes the viewpoint plan's order as its pose goals."""

from __future__ import annotations

import dataclasses

import numpy as np

from planner.plan import planner_module
from planner.planners.viewpoints.warmstart import goals_from_plan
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
