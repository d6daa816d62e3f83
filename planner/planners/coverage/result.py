"""Planner entry point: perception model, surveillance missions and the :class:`PlanResult`."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from planner.scenario import (
    AgentTrajectory,
    PlanResult,
    config_from_dict,
)
from planner.planners.coverage.config import CoverageConfig, MODE_HOLD, MODE_TRANSIT
from planner.planners.coverage.run import CoverageRun, simulate
from planner.perception import make_perception


def make_model(spec: dict | None, *, surface=None):
    """The perception model of a coverage scenario (default ``footprint6``)."""

    return make_perception(spec or {}, surface=surface, default_model="footprint6")


def surveillance_missions(run: CoverageRun, *, hold_s: float) -> list[AgentTrajectory]:
    """One mission per UAV from a run: the simulated path to the final station (transit),
    a hold of ``hold_s`` at the station, and the way back along the same path with the
    stationary samples removed (transit; the path is collision-free by construction and
    is flown back at the outbound speeds)."""
    missions = []
    t_end = float(run.t[-1])
    for i in range(run.p.shape[1]):
        p_out, n_out, t_out = run.p[:, i], run.n[:, i], run.t
        moving = np.concatenate([[True], np.linalg.norm(np.diff(p_out, axis=0), axis=1) > 1e-4])
        kept = np.flatnonzero(moving)
        if kept[-1] != len(t_out) - 1:
            kept = np.append(kept, len(t_out) - 1)
        back_dur = np.diff(t_out[kept])[::-1]
        t_back = t_end + hold_s + np.concatenate([[0.0], np.cumsum(back_dur)])
        p_back, n_back = p_out[kept][::-1], n_out[kept][::-1]
        hold = [t_end + hold_s] if hold_s > 0 else []
        t_all = np.concatenate([t_out, hold, t_back[1:]])
        p_all = np.concatenate([p_out, p_out[-1:][: len(hold)], p_back[1:]])
        n_all = np.concatenate([n_out, n_out[-1:][: len(hold)], n_back[1:]])
        mode = np.full(len(t_all), MODE_TRANSIT, dtype=np.int64)
        if hold:
            mode[len(t_out) - 1 : len(t_out) + 1] = MODE_HOLD
        missions.append(AgentTrajectory(t=t_all, p=p_all, n=n_all, mode=mode, contributing=mode == MODE_HOLD))
    return missions


def plan(
    problem, *, progress: Callable[[dict], None] | None = None, should_stop: Callable[[], bool] | None = None
) -> PlanResult:
    """Run the coverage planner on a :class:`planner.plan.PlanningProblem`."""
    scenario = problem.scenario
    config = config_from_dict(CoverageConfig, scenario.section("coverage"), "coverage")
    model = make_model(scenario.perception, surface=problem.surface)
    run = simulate(
        problem.q,
        problem.m,
        problem.starts,
        problem.start_directions,
        model,
        config,
        vehicle=scenario.vehicle,
        surface=problem.surface,
        progress=progress,
        should_stop=should_stop,
        floor=scenario.safe_floor(problem.structure),
    )
    result = result_from_run(run, config, problem.surface, n_landmarks=len(problem.q))
    if math.isfinite(float(getattr(model, "sensing_radius", math.inf))) and run.gamma_coverage.max() <= 0:
        # A bounded-range model (camera) gives no gradient when no landmark is in range:
        # the agents stay put at a trivial tessellation. Not a useful plan.
        result.completed = False
        result.t_complete = None
        result.extra["warnings"] = [
            f"no UAV perceives any landmark along the run: with the {getattr(model, 'name', 'chosen')} model "
            f"(range {model.sensing_radius:g} m) the starts must be within range of the structure, or use "
            "footprint6"
        ]
    return result


def result_from_run(run: CoverageRun, config: CoverageConfig, surface, *, n_landmarks: int) -> PlanResult:
    """Package a :class:`CoverageRun` as a :class:`PlanResult` (result.json contract)."""
    missions = surveillance_missions(run, hold_s=config.hold_s)
    if surface is not None:
        sizes = [len(tr.p) for tr in missions]
        dist = surface.distance(np.concatenate([tr.p for tr in missions]))
        clearances: list[float | None] = [float(c.min()) for c in np.split(dist, np.cumsum(sizes)[:-1])]
    else:
        clearances = [None] * len(missions)
    n_agents = run.p.shape[1]
    initiated = np.bincount([c["from"] for c in run.communications], minlength=n_agents)
    agents = []
    for i, tr in enumerate(missions):
        given = sum(h["count"] for h in run.handovers if h["from"] == i)
        taken = sum(h["count"] for h in run.handovers if h["to"] == i)
        agents.append(
            {
                "id": i,
                "cloud_accesses": int(initiated[i]),
                "communications_initiated": int(initiated[i]),
                "landmarks_given": int(given),
                "landmarks_received": int(taken),
                "landmarks_owned": int(np.count_nonzero(run.owner == i)),
                "gamma_final": float(run.gamma_per_agent[-1, i]),
                "station": {"p": run.p[-1, i].tolist(), "n": run.n[-1, i].tolist()},
                "path_length_m": tr.path_length,
                "flight_time_s": float(tr.t[-1] - tr.t[0]),
                "min_clearance_m": clearances[i],
            }
        )
    comm_gaps = []
    for i in range(n_agents):
        times = np.array([c["t"] for c in run.communications if c["from"] == i])
        comm_gaps.append(float(np.diff(times).min()) if len(times) > 1 else None)
    well = 1.0 - run.residuals.misassigned / max(n_landmarks, 1)
    history = {
        "t": run.t.tolist(),
        "gamma": run.gamma.tolist(),
        "gamma_per_agent": run.gamma_per_agent.tolist(),
        "gamma_coverage": run.gamma_coverage.tolist(),
    }
    extra = {
        "converged": run.converged,
        "stopped": run.stopped,
        "handovers": run.handovers,
        "communications": len(run.communications),
        "min_communication_interval_s": comm_gaps,
        "partition": run.owner.tolist(),
        "initial_partition_counts": np.bincount(run.owner_initial, minlength=n_agents).tolist(),
        "voronoi_residuals": run.residuals.to_dict(),
        "voronoi_tolerances": {
            "grad_position_per_landmark": config.tol_grad_position,
            "grad_orientation_per_landmark": config.tol_grad_orientation,
            "misassigned": 0,
        },
        "stations": [{"agent": i, "p": run.p[-1, i].tolist(), "n": run.n[-1, i].tolist()} for i in range(n_agents)],
        "gamma_final": float(run.gamma[-1]),
        "max_flow_drop_relative": run.max_flow_drop,
        "min_handover_gain": min((h["gain"] for h in run.handovers), default=None),
        "min_landmark_distance_m": run.min_landmark_distance,
        "simulated_s": float(run.t[-1]),
    }
    return PlanResult(
        planner="coverage",
        completed=bool(run.converged and not run.stopped),
        t_complete=run.t_converged if run.converged else None,
        n_landmarks=n_landmarks,
        coverage_fraction=well,
        wall_time_s=0.0,
        agents=agents,
        min_separation_m=run.min_separation if math.isfinite(run.min_separation) else None,
        history=history,
        trajectories=missions,
        extra=extra,
    )
