"""Simulation of a team (:func:`simulate`), trajectory metrics and the planner entry point
(:func:`plan`, :func:`run_to_result`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from planner.metrics import trajectory_clearance
from planner.cloud.repository import CloudRepository, InMemoryRepository
from planner.planners.inspection.config import DEFAULT_PERCEPTION, AccessEvent, InspectionConfig, warm_started
from planner.planners.inspection.kinematics import _norm
from planner.planners.inspection.team import InspectionTeam
from planner.scenario import MODE_NAMES, AgentTrajectory, PlanResult, VehicleLimits, config_from_dict
from planner.perception import make_perception


@dataclass
class InspectionRun:
    """Everything :func:`simulate` records. Samples are per step ``k`` (``T`` samples)."""

    t: np.ndarray
    """``(T,)`` sample times, s."""
    p: np.ndarray
    """``(T, N, 3)`` positions."""
    n: np.ndarray
    """``(T, N, 3)`` camera axes."""
    mode: np.ndarray
    """``(T, N)`` mode codes (indices into planner.scenario.MODE_NAMES)."""
    contributing: np.ndarray
    """``(T, N) bool``: the agent adds coverage to a landmark it thinks unfinished."""
    rate: np.ndarray
    """``(T, N)`` perception rate of the agent over the landmarks it thinks unfinished
    (the rate that drove the step starting at that sample)."""
    events: list[AccessEvent]
    history: dict
    """``t``, ``E_true``, ``E_cloud``, ``coverage_fraction``, ``E_agents`` (per agent),
    ``coverage_per_agent`` (cumulated contribution of each agent)."""
    team: InspectionTeam
    completed: bool
    t_complete: float | None
    """When the repository's estimated total error reached 0, s."""
    t_true_complete: float | None
    """When the true total error reached 0, s."""
    stopped: bool = False
    """True when ``should_stop`` ended the run early."""
    extra: dict = field(default_factory=dict)


def _agents_payload(team: InspectionTeam) -> list[dict]:
    return [
        {
            "id": team.agent_ids[i],
            "mode": MODE_NAMES[int(team.mode[i])],
            "p": team.p[i].tolist(),
            "n": team.n[i].tolist(),
        }
        for i in range(team.N)
    ]


def simulate(
    q,
    m,
    starts,
    dirs,
    model,
    config: InspectionConfig,
    vehicle: VehicleLimits | None = None,
    surface=None,
    *,
    repository: CloudRepository | None = None,
    homes=None,
    floor: float | None = None,
    roadmap=None,
    progress: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    goals=None,
    goal_poses=None,
    tracks=None,
) -> InspectionRun:
    """Run the chapter 7 controllers of ``N`` agents until every agent is done (and home)
    or ``config.t_max``.

    ``q, m: (M, 3)`` landmarks, ``starts, dirs: (N, 3)``; see :class:`InspectionTeam` for
    the other arguments. ``progress`` receives the planner.plan event payload every
    ``config.progress_interval`` simulated seconds and at the end.
    """
    vehicle = vehicle if vehicle is not None else VehicleLimits(min_clearance=0.0, min_separation=0.0)
    team = InspectionTeam(
        q,
        m,
        model,
        config,
        vehicle,
        starts=starts,
        dirs=dirs,
        surface=surface,
        repository=repository,
        homes=homes,
        floor=floor,
        roadmap=roadmap,
        goals=goals,
        goal_poses=goal_poses,
        tracks=tracks,
    )
    dt = config.dt
    n_max = int(math.ceil(config.t_max / dt))
    hist_every = max(1, int(round(config.history_interval / dt)))
    prog_every = max(1, int(round(config.progress_interval / dt)))
    ts, ps, ns, modes, contributing, rates = [], [], [], [], [], []
    hist: dict[str, list] = {
        "t": [],
        "E_true": [],
        "E_cloud": [],
        "coverage_fraction": [],
        "E_agents": [],
        "coverage_per_agent": [],
    }
    events: list[AccessEvent] = []
    pending: list[AccessEvent] = []
    t_complete = t_true_complete = None
    n_progress = 0
    stopped = False

    def record_history():
        e_cloud = float(team.repository.estimates().sum())
        hist["t"].append(team.t)
        hist["E_true"].append(team.true_error())
        hist["E_cloud"].append(e_cloud)
        hist["coverage_fraction"].append(team.finished_count() / team.M)  # finished().mean()
        hist["E_agents"].append(team.estimated_errors.tolist())
        hist["coverage_per_agent"].append(team.contributed_total.tolist())

    def emit():
        nonlocal n_progress, pending
        if progress is None:
            return
        payload = {
            "t": team.t,
            "coverage_fraction": team.finished_count() / team.M,
            "E_true": team.true_error(),
            "E_cloud": float(team.repository.estimates().sum()),
            "agents": _agents_payload(team),
            "cloud_accesses": [{"t": e.t, "agent": e.agent, "reason": e.reason} for e in pending],
        }
        every = config.landmark_coverage_every
        if every and n_progress % every == 0:
            payload["landmark_coverage"] = np.minimum(team.gamma / config.C_star, 1.0).astype(np.float32).tolist()
        progress(payload)
        pending = []
        n_progress += 1

    record_history()
    for k in range(n_max):
        if should_stop is not None and should_stop():
            stopped = True
            break
        ts.append(team.t)
        ps.append(team.p.copy())
        ns.append(team.n.copy())
        new = team.step()
        # The mode / rate that drove step k, recorded with its starting sample.
        modes.append(team.step_mode)
        contributing.append(team.contributing.copy())
        rates.append(team.rate.copy())
        events.extend(new)
        pending.extend(new)
        if t_true_complete is None and team.finished_count() == team.M:
            t_true_complete = team.t
        # Complete when the cloud lists nothing a UAV can still perceive: landmarks no safe
        # pose perceives are reported as unreachable, not waited for until t_max.
        if t_complete is None and new and not (team.repository.estimates()[~team.no_safe_pose()] > 0).any():
            t_complete = team.t
        if (k + 1) % hist_every == 0 or new:
            record_history()
        if (k + 1) % prog_every == 0:
            emit()
        if team.all_landed:
            break
    # Final sample.
    ts.append(team.t)
    ps.append(team.p.copy())
    ns.append(team.n.copy())
    modes.append(team.mode.copy())
    contributing.append(np.zeros(team.N, dtype=bool))
    rates.append(np.zeros(team.N))
    if not hist["t"] or hist["t"][-1] != team.t:
        record_history()
    emit()
    completed = t_complete is not None
    return InspectionRun(
        t=np.asarray(ts),
        p=np.asarray(ps),
        n=np.asarray(ns),
        mode=np.asarray(modes),
        contributing=np.asarray(contributing),
        rate=np.asarray(rates),
        events=events,
        history=hist,
        team=team,
        completed=completed,
        t_complete=t_complete,
        t_true_complete=t_true_complete,
        stopped=stopped,
        extra={"warnings": list(team.warnings)},
    )


# ------------------------------------------------------------------------------ metrics


def min_pairwise_distance(p: np.ndarray) -> float:
    """Smallest distance between two agents over straight segments between samples.

    ``p: (T, N, 3)``; the relative position of each pair is linear along a step, so the
    minimum over the step is found in closed form.
    """
    T, N, _ = p.shape
    if N < 2:
        return math.inf
    ii, jj = np.triu_indices(N, 1)
    rel = p[:, ii, :] - p[:, jj, :]  # (T, P, 3)
    if T < 2:
        return float(_norm(rel.reshape(-1, 3)).min())
    r0, r1 = rel[:-1], rel[1:]
    d = r1 - r0
    dd = np.einsum("tpk,tpk->tp", d, d)
    s = np.clip(-np.einsum("tpk,tpk->tp", r0, d) / np.maximum(dd, 1e-300), 0.0, 1.0)
    closest = r0 + s[..., None] * d
    return float(np.sqrt(np.einsum("tpk,tpk->tp", closest, closest)).min())


def peak_acceleration_and_jerk(p: np.ndarray, dt: float) -> tuple[float, float]:
    """Largest ``|a|`` (m/s2) and ``|jerk|`` (m/s3) of the positions ``p: (T, 3)`` sampled every
    ``dt``, by second and third finite differences (0 where there are too few samples)."""
    acc = np.diff(p, n=2, axis=0) / dt**2
    jerk = np.diff(acc, axis=0) / dt
    return (float(_norm(acc).max()) if len(acc) else 0.0, float(_norm(jerk).max()) if len(jerk) else 0.0)


# ------------------------------------------------------------------------------ planner entry


def plan(problem, *, progress=None, should_stop=None, repository: CloudRepository | None = None) -> PlanResult:
    """Run the inspection planner on a :class:`planner.plan.PlanningProblem`."""

    t0 = time.perf_counter()
    scenario = problem.scenario
    config = config_from_dict(InspectionConfig, scenario.section("inspection"), "inspection")
    vehicle = scenario.vehicle
    model = make_perception(scenario.perception, surface=problem.surface, default_model=DEFAULT_PERCEPTION)
    floor = problem.scenario.safe_floor(problem.structure, config.z_min)  # declared ground + vehicle.min_agl
    q, m = problem.q, problem.m
    if repository is None:
        repository = InMemoryRepository(np.full(len(q), config.C_star))
    goals = goal_poses = tracks = None
    warm_warning = None
    if warm_started(config, model, problem.surface):
        # deferred: the viewpoint planner (its routing, its config) loads only for a warm start
        from planner.planners.viewpoints.routing import RoutingError
        from planner.planners.viewpoints.warmstart import goals_for_problem

        try:
            warm = goals_for_problem(problem, C_star=config.C_star, follow=config.warm_start_follow)
            goals, goal_poses, tracks = warm.goals, (warm.pose_p, warm.pose_n), warm.tracks
        except RoutingError as exc:  # the thesis' own rule needs no routes
            warm_warning = f"t=0.0: warm start skipped, the viewpoint plan failed: {exc}"
    run = simulate(
        q,
        m,
        problem.starts,
        problem.start_directions,
        model,
        config,
        vehicle,
        problem.surface,
        repository=repository,
        floor=floor,
        progress=progress,
        should_stop=should_stop,
        goals=goals,
        goal_poses=goal_poses,
        tracks=tracks,
    )
    if warm_warning is not None:
        run.extra["warnings"] = [warm_warning, *run.extra.get("warnings", [])]
    return run_to_result(run, surface=problem.surface, wall_time=time.perf_counter() - t0)


def run_to_result(run: InspectionRun, *, surface=None, wall_time: float = 0.0) -> PlanResult:
    """Summarise an :class:`InspectionRun` as a :class:`PlanResult` (DESIGN §8 fields)."""
    team = run.team
    cfg = team.config
    trajectories = []
    agents = []
    min_intervals = []
    for i in range(team.N):
        traj = AgentTrajectory(
            t=run.t.copy(),
            p=run.p[:, i].copy(),
            n=run.n[:, i].copy(),
            mode=run.mode[:, i].astype(np.int64),
            contributing=run.contributing[:, i].copy(),
        )
        trajectories.append(traj)
        times = np.asarray(team.access_times[i])
        interval = float(np.diff(times).min()) if len(times) > 1 else None
        if interval is not None:
            min_intervals.append(interval)
        landed = team.landed_t[i]
        flight = float(landed) if np.isfinite(landed) else float(run.t[-1])
        clearance = trajectory_clearance(surface, traj.p)
        acc_peak, jerk_peak = peak_acceleration_and_jerk(traj.p, cfg.dt)
        agents.append(
            {
                "id": team.agent_ids[i],
                "cloud_accesses": len(times),
                "path_length_m": traj.path_length,
                "flight_time_s": flight,
                "min_clearance_m": None if not math.isfinite(clearance) else clearance,
                "min_access_interval_s": interval,
                "t_done": None if not np.isfinite(team.done_t[i]) else float(team.done_t[i]),
                "final_mode": MODE_NAMES[int(team.mode[i])],
                "estimated_error_final": float(team.e_hat[i].sum()),
                "gave_up": bool(team.gave_up[i]),
                "replans": int(team.replans[i]),
                "peak_acceleration_mps2": acc_peak,
                "peak_jerk_mps3": jerk_peak,
            }
        )
    sep = min_pairwise_distance(run.p)
    finished = team.finished()
    extra = {
        "cloud_access_events": [e.to_dict() for e in run.events],
        "min_access_interval_s": min(min_intervals) if min_intervals else None,
        "t_true_complete": run.t_true_complete,
        "t_all_landed": float(np.nanmax(team.landed_t)) if np.all(np.isfinite(team.landed_t)) else None,
        "E_true_final": team.true_error(),
        "E_cloud_final": float(team.repository.estimates().sum()),
        "landmark_final_coverage": np.round(team._truth() / cfg.C_star, 4).tolist(),
        "stopped": run.stopped,
        # Not covered, and no agent has a pose that reaches them.
        "unreachable_landmarks": np.flatnonzero((team.star_value <= 0) & ~finished).tolist(),
    }
    if run.extra.get("warnings"):
        extra["warnings"] = run.extra["warnings"][:50]
    return PlanResult(
        planner="inspection",
        completed=run.completed and not run.stopped,
        t_complete=run.t_complete,
        n_landmarks=team.M,
        coverage_fraction=float(finished.mean()),
        wall_time_s=wall_time,
        agents=agents,
        min_separation_m=None if not math.isfinite(sep) else sep,
        history=run.history,
        trajectories=trajectories,
        extra=extra,
    )
