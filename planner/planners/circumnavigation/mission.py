"""Planner entry point: orbit geometry for a structure and :func:`plan`."""

from __future__ import annotations

import math
import time

import numpy as np

from planner.scenario import AgentTrajectory, PlanResult, ScenarioError, check, config_from_dict

from planner.planners.circumnavigation.config import TWO_PI, CircumnavigationConfig
from planner.planners.circumnavigation.rule_a import ring_bound_terms
from planner.planners.circumnavigation.simulation import simulate
from planner.metrics import cumulated_coverage
from planner.metrics import min_separation
from planner.perception import make_perception


def default_geometry(
    points: np.ndarray,
    cfg: CircumnavigationConfig,
    *,
    min_clearance: float,
    standoff: float | None = None,
    floor: float | None = None,
) -> tuple[np.ndarray, float, list[float]]:
    """Target axis, orbit radius and altitude levels for a structure.

    ``points: (P, 3)`` structure vertices or points. Returns ``(target (2,), D_star,
    altitudes)``; fields set in ``cfg`` win over the defaults documented there. The default
    levels start no lower than ``floor`` (m; :func:`plan` passes the declared ground +
    min_agl + half the UAVs' stagger spread, and refuses given levels below the floor).
    """
    pts = np.asarray(points, dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    target = np.asarray(cfg.target if cfg.target is not None else 0.5 * (lo[:2] + hi[:2]), dtype=np.float64)
    r_max = float(np.max(np.linalg.norm(pts[:, :2] - target, axis=1)))
    margin = max(standoff or 0.0, 2.0 * min_clearance, 1.0)
    D = float(cfg.D_star) if cfg.D_star is not None else r_max + margin
    if cfg.altitudes is not None:
        levels = [float(z) for z in cfg.altitudes]
    elif cfg.altitude is not None:
        levels = [float(cfg.altitude)]
    else:
        spacing = cfg.layer_spacing or 0.5 * D
        bottom = float(lo[2]) + max(min_clearance, 0.5 * spacing)
        if floor is not None:
            bottom = max(bottom, floor)
        top = float(hi[2])
        count = max(1, int(math.ceil((top - bottom) / spacing)) + 1) if top > bottom else 1
        levels = [bottom + k * spacing for k in range(count)] if count > 1 else [max(bottom, 0.5 * (lo[2] + hi[2]))]
    return target, D, levels


def _check_floor(levels: list[float], cfg: CircumnavigationConfig, n_agents: int, floor: float | None) -> None:
    """Orbit altitudes (with the stagger between UAVs) below the floor of the safe set are a
    planning error, named (DESIGN.md 8.1: never shifted silently)."""
    if floor is None or not levels:
        return
    low = min(levels) - 0.5 * max(n_agents - 1, 0) * cfg.stagger
    check(
        low >= floor - 1e-9,
        f"circumnavigation.altitudes: the lowest orbit ({low:.2f} m with the stagger) is below the floor "
        f"{floor:.2f} m (declared ground + vehicle.min_agl); raise the altitudes or lower vehicle.min_agl",
    )


def _thin(n: int, cap: int) -> np.ndarray:
    """Indices of at most ``cap`` evenly spread samples out of ``n`` (first and last kept)."""
    if n <= cap:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))


def plan(problem, *, progress=None, should_stop=None) -> PlanResult:
    """Plan a circumnavigation of ``problem`` (a :class:`planner.plan.PlanningProblem`).

    The UAVs take off from their starts, spiral out to the orbit of radius ``D_star``
    about the target axis, spread into a balanced polygon and fly the altitude levels in
    order. The trajectories are scored with the scenario's perception model like every
    other planner's (:func:`planner.metrics.cumulated_coverage`).
    """

    t0 = time.perf_counter()
    scenario = problem.scenario
    cfg = config_from_dict(CircumnavigationConfig, scenario.section("circumnavigation"), "circumnavigation")
    vehicle = scenario.vehicle
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    standoff = getattr(model, "standoff", None) or getattr(getattr(model, "config", None), "standoff_m", None)
    floor = scenario.safe_floor(problem.structure)
    spread = 0.5 * max(len(problem.starts) - 1, 0) * cfg.stagger
    target, D, levels = default_geometry(
        problem.structure.coordinates,
        cfg,
        min_clearance=vehicle.min_clearance,
        standoff=standoff,
        floor=None if floor is None else floor + spread,
    )
    _check_floor(levels, cfg, len(problem.starts), floor)
    r_struct = float(np.max(np.linalg.norm(problem.structure.coordinates[:, :2] - target, axis=1)))
    if D < r_struct + vehicle.min_clearance - 1e-9:
        raise ScenarioError(
            f"circumnavigation.D_star: {D:.2f} m is within vehicle.min_clearance = "
            f"{vehicle.min_clearance} m of the structure (its radius about the target is "
            f"{r_struct:.2f} m)"
        )
    cfg.D_star = D
    climb = cfg.climb_speed or 0.4 * vehicle.v_max
    check(climb < vehicle.v_max, f"circumnavigation.climb_speed: must be < vehicle.v_max = {vehicle.v_max}")
    # horizontal speed D * omega and climb speed together stay within v_max
    omega_max = math.sqrt(vehicle.v_max**2 - climb**2) / D
    notes = []
    if cfg.kappa * (cfg.alpha + TWO_PI) > omega_max:
        # Clipping omega would stall the consensus (all UAVs with a large gap ahead would
        # fly at the same capped speed); a smaller gain keeps the law linear instead.
        kappa = omega_max / (cfg.alpha + TWO_PI)
        notes.append(f"kappa lowered from {cfg.kappa:g} to {kappa:.4g} 1/s so that D* omega stays within vehicle.v_max")
        cfg.kappa = kappa
    if cfg.varsigma_inf is None:
        cfg.varsigma_inf = cfg.spacing_tolerance * TWO_PI / len(problem.starts)
    if cfg.rule == "A" and len(problem.starts) > 1:
        lam_ring = ring_bound_terms(len(problem.starts), cfg.kappa)[0]
        if cfg.lambda_varsigma >= cfg.kappa * lam_ring:  # Lemma 5.2 needs a slower threshold
            notes.append(
                f"lambda_varsigma lowered from {cfg.lambda_varsigma:g} to "
                f"{0.98 * cfg.kappa * lam_ring:.4g} 1/s (must stay below kappa lambda)"
            )
            cfg.lambda_varsigma = 0.98 * cfg.kappa * lam_ring
    run = simulate(
        problem.starts,
        config=cfg,
        target=target,
        altitudes=levels,
        climb_speed=climb,
        omega_max=omega_max,
        progress=progress,
        should_stop=should_stop,
    )
    trajectories = [
        AgentTrajectory(t=run.t.copy(), p=run.p[i], n=run.n[i], mode=run.mode[i]) for i in range(len(run.p))
    ]
    C_star = cfg.C_star or float(scenario.section("inspection").get("C_star", 2.0))
    coverage = cumulated_coverage(trajectories, problem.q, problem.m, model)
    surface = problem.surface
    agents = []
    for i, tr in enumerate(trajectories):
        clear = (
            float(surface.segment_min_distance(tr.p[:-1], tr.p[1:]).min())
            if len(tr.p) > 1
            else float(surface.distance(tr.p).min())
        )
        agents.append(
            {
                "id": i,
                "cloud_accesses": int(len(run.access_times[i])),
                "bearing_measurements": int(len(run.measurement_times[i])),
                "path_length_m": tr.path_length,
                "flight_time_s": float(tr.t[-1] - tr.t[0]),
                "min_clearance_m": clear,
            }
        )
    keep = _thin(len(run.t), 4000)
    history = {
        "t": run.t[keep],
        "radius_error": run.radius_error[keep],
        "spacing_error": run.spacing_error[keep],
        "beta": run.beta[keep],
        "level": run.level[keep],
    }
    completed = bool(run.completed and not run.stopped)
    min_sep = min_separation(trajectories)
    warnings = list(notes)
    if min_sep is not None and min_sep < vehicle.min_separation:
        # the seed's controller has no collision avoidance (its ch. 5 names it future work)
        warnings.append(
            f"UAVs come {min_sep:.2f} m close, below vehicle.min_separation = "
            f"{vehicle.min_separation} m, while converging to the orbit"
        )
    return PlanResult(
        planner="circumnavigation",
        completed=completed,
        t_complete=float(run.t_end) if completed else None,
        n_landmarks=len(problem.q),
        coverage_fraction=float(np.mean(coverage >= C_star)),
        wall_time_s=time.perf_counter() - t0,
        agents=agents,
        min_separation_m=min_sep,
        history=history,
        trajectories=trajectories,
        extra={
            "circumnavigation": {
                "rule": cfg.rule,
                "D_star_m": D,
                "target_xy_m": target.tolist(),
                "altitudes_m": levels,
                "stagger_m": cfg.stagger,
                "kappa": cfg.kappa,
                "alpha": cfg.alpha,
                "omega_max_rad_s": omega_max,
                "kappa_requested": float(scenario.section("circumnavigation").get("kappa", 1.0)),
                "t_converged_s": run.t_converged,
                "accesses_before_convergence": run.accesses_before_convergence,
                "level_done_times_s": run.level_done_times,
                "C_star": C_star,
                "final_radius_error_m": float(run.radius_error[-1]),
                "final_spacing_error_rad": float(run.spacing_error[-1]),
            },
            "cloud_access_events": [
                {"t": e["t"], "agent": e["agent"], "reason": e["reason"]} for e in run.access_log[:20000]
            ],
            "landmark_coverage": coverage.tolist(),
            "warnings": warnings,
        },
    )
