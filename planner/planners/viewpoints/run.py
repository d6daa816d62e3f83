"""The ``viewpoints`` planner end to end: candidates -> cover -> routes -> trajectories.

One module because it only wires the stages, whose work lives in their own modules
(candidates, setcover, bound, routing, schedule): the bounds, the routing's starting value
and the result all read the same intermediate results (the cover LP and its rows, the
travel graph), which one function passes along instead of a dozen small ones re-reading them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from planner.metrics import cumulated_coverage
from planner.planners.viewpoints.bound import (
    hover_caps,
    makespan_lower_bound,
    summed_hover_bound,
    summed_stop_bound,
    tour_cover_bound,
)
from planner.geometry.roadmap import Roadmap
from planner.planners.viewpoints.candidates import CandidateSet, SafeSet, generate_candidates
from planner.planners.viewpoints.config import ViewpointsConfig
from planner.planners.viewpoints.routing import (
    RoutingError,
    RoutingResult,
    TravelGraph,
    mission_time,
    rest_to_rest_time,
    solve_min_makespan,
    split_sorties,
    travel_graph,
)
from planner.planners.viewpoints.pruning import refined_routing
from planner.planners.viewpoints.schedule import deconflict, orient_routes, stops_from_sorties
from planner.planners.viewpoints.setcover import (
    LPRelaxation,
    cover_counts,
    exact_cover,
    greedy_cover,
    harmonic,
    lp_relaxation,
    lp_rounding,
    shortest_dwells,
)
from planner.metrics import trajectory_clearance
from planner.scenario import PlanResult, ScenarioError, config_from_dict
from planner.perception import make_perception
from planner.metrics import min_separation, path_dynamics

__all__ = [
    "plan",
    "ViewpointPlan",
    "plan_viewpoints",
    "safe_set_for",
    "camera_geometry",
    "prune_cover",
    "problem_lower_bound",
]

# The camera axes kept this far inside a gimbal limit that is not straight down / up, as
# the inspection planner does (missions interpolate axes between waypoints).
_PITCH_MARGIN_DEG = 1.0

_CORE_X = 0.1
"""Options the LP gives more than this share go into the first, smaller ILP."""
_TOUR_SIMPLEX_NONZEROS = 100_000
"""The tour-and-cover LP by dual simplex up to this many perception nonzeros, by interior
point above (CPU s, simplex / interior point: open tower 54k 2.2 / 11.5, statue 29k 5.0 / 4.0,
quick wind turbine 128k 39 / 11.6)."""
_TOUR_CUT_ROUNDS, _TOUR_LANDMARK_CUTS = 2, 200
"""Rounds of cuts of the tour-and-cover LP (on the dual simplex path, which re-solves warm)
and landmark cuts per round: open tower (quick bench) 85.0 -> 89.6 s of bound for 8 -> 18 s
CPU, statue 53.5 -> 54.7 s (three rounds of 300: 55.5 s)."""
_LP_STALL = 5e-3
"""Row generation stops once a round raises the LP bound by less than this fraction (the
turbine at 20k landmarks: 761.45 s after 5 rounds against 762.0 s after 6 at 1e-3, 0.8 s CPU
less; 759.1 after 5 rounds against 762.1 at the end, 3 s CPU less, when measured first)."""


def safe_set_for(problem, config: ViewpointsConfig) -> SafeSet:
    """Clearance (+ margin), floor (structure base + min AGL) and gimbal band of a problem."""
    vehicle = problem.scenario.vehicle
    base = float(np.asarray(problem.structure.bounds[0])[2])
    min_agl = getattr(vehicle, "min_agl", None)
    floor = base + (config.min_agl_m if min_agl is None else float(min_agl))
    lo, hi = vehicle.gimbal_pitch_min_deg, vehicle.gimbal_pitch_max_deg
    lo = lo if lo <= -90 else lo + _PITCH_MARGIN_DEG
    hi = hi if hi >= 90 else hi - _PITCH_MARGIN_DEG
    if lo > hi:
        lo = hi = 0.5 * (vehicle.gimbal_pitch_min_deg + vehicle.gimbal_pitch_max_deg)
    return SafeSet(
        surface=problem.surface,
        clearance=vehicle.min_clearance + config.clearance_margin_m,
        floor=floor,
        pitch_min=math.radians(lo),
        pitch_max=math.radians(hi),
    )


def camera_geometry(model) -> tuple[float, float, float]:
    """``(standoff, max_distance, footprint_radius)`` of a perception model, m."""
    q = np.zeros((1, 3))
    m = np.array([[1.0, 0.0, 0.0]])
    p_star, _ = model.optimal_pose(q, m)
    standoff = float(np.linalg.norm(np.asarray(p_star)[0]))
    d_max = float(model.sensing_radius)
    half = getattr(model, "half_fov", None)
    footprint = standoff * math.tan(half) if half is not None else 0.5 * (d_max - standoff)
    return standoff, d_max, max(footprint, 0.1)


def prune_cover(A, cost: np.ndarray, need: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """Drop chosen candidates, most expensive first, while the cover still meets ``need``."""
    sel = list(np.asarray(selected)[np.argsort(-cost[selected], kind="stable")])
    counts = cover_counts(A, np.asarray(sel, dtype=np.int64))
    keep = []
    for v in sel:
        cols = A.indices[A.indptr[v] : A.indptr[v + 1]]
        if np.all(counts[cols] - 1 >= need[cols]):
            counts[cols] -= 1
        else:
            keep.append(v)
    return np.asarray(sorted(keep), dtype=np.int64)


def _candidates_for(problem, config: ViewpointsConfig, model, C_star: float):
    """Candidates of a problem, its hover levels and the lowest level."""
    levels = config.levels(C_star)
    if max(level for level, _ in levels) > 1.0:
        raise ScenarioError(
            f"viewpoints.dwell_s: {config.dwell_s} s x {config.overlap} view(s) cannot reach "
            f"C* = {C_star} (perception is at most 1); raise dwell_s or leave it unset"
        )
    standoff, d_max, footprint = camera_geometry(model)
    lowest = min(level for level, _ in levels)
    cands = generate_candidates(
        problem.q,
        problem.m,
        model,
        safe_set_for(problem, config),
        standoff=standoff,
        max_distance=d_max,
        threshold=lowest,
        tilts_deg=config.tilts_deg,
        azimuths=config.azimuths,
        cluster_m=config.cluster_m or footprint,
    )
    return cands, levels, lowest


def problem_lower_bound(problem, model, C_star: float, config: ViewpointsConfig | None = None) -> float:
    """The any-planner makespan lower bound (:mod:`.bound`) for bringing every landmark a
    safe pose can see to ``C_star``, s."""
    config = config or config_from_dict(ViewpointsConfig, problem.scenario.section("viewpoints"), "viewpoints")
    cands, _, lowest = _candidates_for(problem, config, model, C_star)
    reachable = np.asarray(cands.sees(lowest).sum(axis=0)).ravel() > 0
    vehicle = problem.scenario.vehicle
    return makespan_lower_bound(
        problem.q[reachable], problem.starts, model, C_star, v_max=vehicle.v_max, a_max=vehicle.a_max
    )["lower_bound_s"]


@dataclass
class ViewpointPlan:
    """Everything the planner computed (for the result, tests and the warm start)."""

    candidates: CandidateSet
    A: sparse.csr_matrix
    """(options, M) perception of each option (pose x hover level)."""
    need: np.ndarray
    """(M,) views each landmark needs (the overlap, or fewer where fewer poses see it)."""
    reachable: np.ndarray
    """(M,) bool: some candidate pose perceives the landmark."""
    cost: np.ndarray
    """(options,) hover plus shortest reaching hop of each option, s."""
    levels: list[tuple[float, float]]
    """(perception level, hover s) of each option row block."""
    options: np.ndarray
    chosen: np.ndarray
    """Indices of the chosen candidate poses."""
    dwell: np.ndarray
    """Hover at each chosen pose, s."""
    cover: dict[str, Any]
    graph: TravelGraph
    routing: RoutingResult
    schedules: list[Any]
    trajectories: list[Any]
    waits: int
    orientation: dict[str, Any]
    """What :func:`orient_routes` did: ``runs``, ``flipped`` UAVs, fleet end ``before_s`` / ``after_s``."""
    bounds: dict[str, Any]
    stop_and_shoot_bound_s: float
    timing: dict[str, float]
    safe: SafeSet
    roadmap: Roadmap


def plan_viewpoints(problem, config: ViewpointsConfig, model, C_star: float, *, should_stop=None) -> ViewpointPlan:
    """Candidates, cover, routes and trajectories for ``problem``."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    vehicle = problem.scenario.vehicle
    q, _m, homes = problem.q, problem.m, problem.starts
    N = len(homes)
    safe = safe_set_for(problem, config)
    cands, levels, lowest = _candidates_for(problem, config, model, C_star)
    timing["candidates_s"] = time.perf_counter() - t0
    if should_stop is not None and should_stop():
        raise _Stopped()

    # Options: every pose at every level (row k V + v: pose v hovering levels[k]).
    t1 = time.perf_counter()
    V = len(cands.p)
    A = sparse.vstack([cands.sees(level) for level, _ in levels]).tocsr()
    seen_by = np.asarray(cands.sees(lowest).sum(axis=0)).ravel().astype(np.int64)
    need = np.minimum(seen_by, config.overlap)
    reachable = seen_by > 0
    # Cost of an option: its hover plus the shortest rest-to-rest hop that can reach the pose.
    others = np.vstack([cands.p, homes])
    nn = cKDTree(others).query(cands.p, k=2)[0][:, 1] if V else np.zeros(0)
    hop = rest_to_rest_time(nn, vehicle.v_max, vehicle.a_max)
    hover = np.repeat([h for _, h in levels], V)
    cost = hover + np.tile(hop, len(levels))
    useful = np.flatnonzero(np.diff(A.indptr) > 0)
    greedy = greedy_cover(A, cost, need)
    cover: dict[str, Any] = {
        "greedy_cost_s": greedy.cost,
        "greedy_count": int(len(greedy.selected)),
        "max_set_size": int(np.diff(A.indptr).max()) if A.nnz else 0,
        "n_options": int(A.shape[0]),
    }
    cover["log_guarantee"] = harmonic(int(cover["max_set_size"]))
    chosen = prune_cover(A, cost, need, greedy.selected)
    lp = None
    relaxation: LPRelaxation | None = None
    try:
        relaxation = lp_relaxation(
            A[useful], cost[useful], need, time_limit_s=config.lp_time_limit_s, stall=_LP_STALL, seed=config.seed
        )
    except RuntimeError as exc:
        cover["lp_error"] = str(exc)
    else:
        lp = relaxation.value
        cover.update(
            lp_bound_s=lp,
            lp_exact=relaxation.exact,
            lp_rows=relaxation.rows,
            lp_rounds=relaxation.rounds,
            lp_stopped_by=relaxation.stopped_by,
        )
        rounded = prune_cover(A, cost, need, useful[lp_rounding(A[useful], cost[useful], need, relaxation.x)])
        cover["lp_rounding_cost_s"] = float(cost[rounded].sum())
        if cost[rounded].sum() < cost[chosen].sum():
            chosen = rounded
    # The exact ILP over every option on small instances; on large ones over the options the
    # LP gives more than _CORE_X and the best cover so far (its incumbent): the LP's support
    # holds nearly every option of a good cover, and that ILP has a few hundred columns.
    # (Turbine at 20k landmarks: cover cost 869 s LP rounding -> 789.5 s, optimal over the
    # 391 options above _CORE_X in 2 s; over the 812 above 0.01 the root node alone
    # takes over 30 s, and HiGHS has no deterministic limit on it, so that stage is gone.)
    # Each stage ends at ilp_max_nodes (deterministic), its wall-clock cap being a safety net.
    scopes: list[tuple[str, np.ndarray]] = []
    if (need > 0).any() and config.exact_max_candidates > 0:
        if relaxation is not None:
            scopes.append(("lp_core", np.union1d(useful[relaxation.x > _CORE_X], chosen)))
        if len(useful) <= config.exact_max_candidates:
            scopes.append(("all", useful))
    scopes = [(name, opts) for name, opts in scopes if len(opts) <= config.exact_max_candidates]
    t_ilp = time.perf_counter()
    for scope, options in scopes:
        # chosen is among the options of every scope (each holds the best cover so far).
        options = np.union1d(options, chosen)
        try:
            exact = exact_cover(
                A[options],
                cost[options],
                need,
                time_limit_s=config.ilp_time_limit_s,
                max_nodes=config.ilp_max_nodes,
                start=np.searchsorted(options, chosen),
            )
        except RuntimeError as exc:
            cover["ilp_error"] = str(exc)
            continue
        cover.update(
            {
                "ilp_scope": scope,
                "ilp_options": int(len(options)),
                "ilp_cost_s": min(exact.cost, float(cost[chosen].sum())),
                "ilp_count": int(len(exact.selected)),
                "ilp_optimal": exact.optimal,
                "ilp_bound_s": exact.bound,
                "ilp_wall_time_s": time.perf_counter() - t_ilp,
                "ilp_status": [*cover.get("ilp_status", []), exact.status],
                "ilp_nodes": [*cover.get("ilp_nodes", []), exact.nodes],
                "ilp_stage_s": [*cover.get("ilp_stage_s", []), exact.wall_time_s],
                "ilp_stage_options": [*cover.get("ilp_stage_options", []), int(len(options))],
            }
        )
        if exact.cost < cost[chosen].sum():
            chosen = options[exact.selected]
    chosen = prune_cover(A, cost, need, chosen)
    cover["selected_cost_s"] = float(cost[chosen].sum())
    # Two levels of one pose: one stop hovering the longer time sees what both see.
    pose_of = chosen % max(V, 1)
    hover_of = hover[chosen]
    poses = np.unique(pose_of)
    dwell = np.zeros(V)
    np.maximum.at(dwell, pose_of, hover_of)
    dwell = dwell[poses]
    # Views add up: the chosen poses' hovers re-shared so that each landmark's views
    # together reach C* (a landmark two poses see at 0.5 needs 1 s at each, not 2 s at one).
    # Not with a fixed dwell_s or with overlap (distinct views each worth C* / overlap).
    # Only views at the lowest level or better count (as in the cover): weaker ones would
    # make the summed problem's LPs (:func:`shortest_dwells`, the bounds) many times larger.
    summed = config.summed_views and config.dwell_s is None and config.overlap == 1
    max_hover = max(h for _, h in levels)
    counted = cands.per.copy()
    counted.data[counted.data < lowest] = 0.0
    counted.eliminate_zeros()
    if summed and len(poses):
        shared = shortest_dwells(counted[poses], np.flatnonzero(need > 0), C_star, max_hover)
        if shared is not None and shared.sum() < dwell.sum():
            cover["hover_per_option_s"] = float(dwell.sum())
            keep = shared > 0
            poses, dwell = poses[keep], shared[keep]
            chosen = chosen[np.isin(chosen % max(V, 1), poses)]
    cover["hover_s"] = float(dwell.sum())
    cover["selected_count"] = int(len(poses))
    timing["cover_s"] = time.perf_counter() - t1

    # Routes on clear travel times; stops 0..N-1 are the homes.
    t2 = time.perf_counter()
    # Paths keep half the margin less than the viewpoints, so that a viewpoint right at its
    # clearance still connects (the segment check is conservative by half a step).
    roadmap = Roadmap.build(
        problem.surface,
        clearance=vehicle.min_clearance + 0.5 * config.clearance_margin_m,
        spacing=config.roadmap_spacing_m,
        floor=safe.floor - 1e-6,
    )
    standoff, d_max, _ = camera_geometry(model)

    def graph_of(poses: np.ndarray) -> TravelGraph:
        return travel_graph(
            np.vstack([homes, cands.p[poses]]),
            np.vstack([problem.start_directions, cands.n[poses]]),
            roadmap,
            v_max=vehicle.v_max,
            a_max=vehicle.a_max,
            omega_max=vehicle.omega_max,
            ground=homes,
            direct_radius=max(3.0 * d_max, 4.0 * roadmap.spacing),
        )

    graph = graph_of(poses)
    points = graph.points
    unconnected = np.flatnonzero(~np.isfinite(graph.time[:N]).all(axis=0))
    if len(unconnected):
        raise RoutingError(f"viewpoint at {np.round(points[unconnected[0]], 2).tolist()}: no clear path from the homes")
    timing["travel_s"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    service = np.concatenate([np.zeros(N), dwell])
    bounds = makespan_lower_bound(q[reachable], homes, model, C_star, v_max=vehicle.v_max, a_max=vehicle.a_max)
    # Without the LP, the greedy's guarantee still bounds the optimal cover from below.
    cover_bound = lp if lp is not None else greedy.cost / max(cover["log_guarantee"], 1.0)
    # Every UAV that works flies home at the end, from rest at its last viewpoint: a return
    # the cover's costs (hover plus the hop *into* each viewpoint) do not contain. The
    # busiest UAV's share is then at least cover/N plus the shortest such return.
    useful_poses = np.unique(useful % V) if V else np.zeros(0, int)
    home_return = (
        float(np.min(rest_to_rest_time(cKDTree(cands.p[useful_poses]).query(homes)[0], vehicle.v_max, vehicle.a_max)))
        if len(useful_poses)
        else 0.0
    )
    if summed:
        # Views that add up need less hover than the cover's costs count: the bound of that
        # problem's hover alone, priced by the cover LP's duals (and uniformly).
        rows = np.flatnonzero(need > 0)
        # Also each landmark at the rate of the pose that sees the most (1 / the largest
        # summed perception of a pose seeing it): no pose then earns more than 1 per second.
        sub = sparse.csc_matrix(counted[:, rows])
        rate_sum = np.asarray(sub.sum(axis=1)).ravel()
        marked = sub.copy()
        marked.data = rate_sum[marked.indices]
        busiest = np.asarray(marked.max(axis=0).todense()).ravel()
        prices = [np.ones(len(rows)), np.where(busiest > 0, 1.0 / np.maximum(busiest, 1e-12), 0.0)]
        prices += [relaxation.duals[rows]] if relaxation is not None else []
        # Each pose hovers at most what brings its weakest landmark to C* (hover_caps).
        caps = hover_caps(counted / C_star, max_hover)
        cover_bound = summed_hover_bound(counted, rows, C_star, caps, prices)
        if relaxation is not None:
            # With the shortest hop into every stop, the cover LP's duals pricing the visits.
            cover_bound = max(
                cover_bound,
                summed_stop_bound(counted, rows, C_star, caps, hop, prices, [relaxation.duals[rows]]),
            )
        cover["summed_hover_bound_s"] = cover_bound
    stop_bound = max(bounds["reach_bound_s"], cover_bound / N + home_return)
    if config.tour_bound_neighbours > 0 and (need > 0).any() and A.nnz <= config.tour_bound_max_nonzeros:
        # The cover and the tours' degrees in one LP, on the landmark rows the cover LP held
        # (all of them on small instances; fewer rows, still a relaxation).
        if summed:
            rate = sparse.csr_matrix(counted, dtype=np.float64) / C_star
            # Each pose hovers at most what brings its weakest landmark to C*.
            tour_max_hover: float | np.ndarray = hover_caps(rate, max_hover)
            visits = rate.copy()
            visits.data = np.minimum(1.0, visits.data * np.repeat(tour_max_hover, np.diff(visits.indptr)))
            tour_options, tour_hover = visits.tocsr(), np.zeros(V)
        else:
            rate, tour_options, tour_hover, tour_max_hover = None, A, hover, max_hover
        simplex = A.nnz <= _TOUR_SIMPLEX_NONZEROS
        tour = tour_cover_bound(
            tour_options,
            tour_hover,
            need,
            cands.p,
            cands.n,
            homes,
            v_max=vehicle.v_max,
            a_max=vehicle.a_max,
            omega_max=vehicle.omega_max,
            neighbours=config.tour_bound_neighbours,
            rows=relaxation.active if relaxation is not None else None,
            time_limit_s=config.tour_bound_time_s,
            max_iterations=config.tour_bound_iterations,
            solver="simplex" if simplex else "ipm",
            cut_rounds=_TOUR_CUT_ROUNDS if simplex else 0,
            landmark_cuts=_TOUR_LANDMARK_CUTS,
            summed=rate,
            max_hover=tour_max_hover,
        )
        cover.update(
            tour_bound_s=tour.value_s,
            tour_bound_work_s=tour.work_s,
            tour_bound_exact=tour.exact,
            tour_bound_columns=tour.columns,
            tour_bound_wall_time_s=tour.wall_time_s,
            tour_bound_hover_s=tour.hover_s,
            tour_bound_stops=tour.stops,
            tour_bound_cuts=tour.cuts,
            tour_bound_time_limited=tour.time_limited,
            tour_bound_iterations=tour.iterations,
        )
        stop_bound = max(stop_bound, tour.value_s)
        timing["tour_bound_s"] = tour.wall_time_s
    routing = solve_min_makespan(
        graph.time,
        service,
        N,
        budget_s=config.routing_time_s,
        battery=config.max_sortie_time_s,
        turnaround=config.sortie_turnaround_s,
        seed=config.seed,
        lower=stop_bound,
        iterations=config.routing_iterations,
    )
    refined = None
    if summed and config.refine_stops and len(poses):
        refined = refined_routing(
            routing, graph, graph_of, poses, counted, need, C_star, max_hover, cands, roadmap, vehicle, config, cover
        )
    timing["routing_s"] = time.perf_counter() - t3 - timing.get("tour_bound_s", 0.0)
    t4 = time.perf_counter()

    def fly_all(routing: RoutingResult, graph: TravelGraph, service: np.ndarray):
        """The routes oriented against separation waits and flown: ``(routing, orientation,
        schedules, trajectories, waits)``."""
        # Separation waits lengthen sorties: cut them for a battery lowered by the overshoot
        # until every airborne stretch fits (a few rounds).
        flown: dict[tuple, tuple] = {}

        def fly(sorties: list[list[list[int]]]):
            # Remembered: the orientation search has already flown the choice it keeps.
            key = tuple(tuple(map(tuple, u)) for u in sorties)
            if key not in flown:
                flown[key] = _fly(sorties)
            return flown[key]

        def _fly(sorties: list[list[list[int]]]):
            schedules = [stops_from_sorties(i, sorties[i], service, config.sortie_turnaround_s) for i in range(N)]
            trajectories, waits = deconflict(
                schedules,
                graph,
                v_max=vehicle.v_max,
                a_max=vehicle.a_max,
                dt=config.sample_dt_s,
                min_separation=vehicle.min_separation,
            )
            return schedules, trajectories, waits

        orientation = orient_routes(routing, fly, config.orientation_trials)
        if routing.solver_routes is not None and routing.solver_makespan < orientation["after_s"] - 1e-6:
            # The polish shortened the planned makespan but its routes meet more (separation
            # waits): the solver's own routes may still fly shorter (thesis sinusoid: polished
            # 44.9 s planned, 49.1 s flown; the solver's 45.4 s planned, 46.5 s flown).
            sorties = [
                split_sorties(r, i, graph.time, service, config.max_sortie_time_s)
                for i, r in enumerate(routing.solver_routes)
            ]
            unpolished = RoutingResult(
                routes=routing.solver_routes,
                sorties=sorties,
                times=np.array(
                    [mission_time(s, i, graph.time, service, config.sortie_turnaround_s) for i, s in enumerate(sorties)]
                ),
                makespan=routing.solver_makespan,
                solves=routing.solves,
                wall_time_s=routing.wall_time_s,
                solver_makespan=routing.solver_makespan,
            )
            # Within the orientation search's own budget of de-confliction runs (one at least).
            other = orient_routes(unpolished, fly, max(config.orientation_trials - orientation["runs"], 1))
            orientation["unpolished_after_s"] = other["after_s"]
            if other["after_s"] < orientation["after_s"] - 1e-6:
                routing, orientation = unpolished, {**other, "unpolished": True}
        battery = config.max_sortie_time_s
        for _ in range(4):
            schedules, trajectories, waits = fly(routing.sorties)
            over = (
                max(max(sortie_times(tr, homes[i]), default=0.0) for i, tr in enumerate(trajectories))
                - config.max_sortie_time_s
            )
            if over <= 1e-6:
                break
            battery -= over + 1.0
            routing.sorties = [split_sorties(r, i, graph.time, service, battery) for i, r in enumerate(routing.routes)]
        else:
            raise RoutingError(
                f"separation waits make a sortie {over:.0f} s longer than the battery ({config.max_sortie_time_s:.0f} s)"
            )

        return routing, orientation, schedules, trajectories, waits

    if refined is None:
        routing, orientation, schedules, trajectories, waits = fly_all(routing, graph, service)
    else:
        # The refined routes flown first; the unrefined ones too when they plan shorter than
        # the refined ones fly (separation waits included: the thesis sinusoid's refinement
        # planned 41.2 s against 41.4 s but flew 51.4 s); the shorter mission is kept.
        r_routing, r_poses, r_dwell, r_graph = refined
        r_service = np.concatenate([np.zeros(N), r_dwell])
        flown_r = fly_all(r_routing, r_graph, r_service)
        after = max(float(tr.t[-1]) for tr in flown_r[3])
        before = math.inf
        if routing.makespan < after - 1e-6:
            flown_u = fly_all(routing, graph, service)
            before = max(float(tr.t[-1]) for tr in flown_u[3])
            cover["unrefined_makespan_s"] = before
        cover["refined_makespan_s"] = after
        if after >= before - 1e-6:
            routing, orientation, schedules, trajectories, waits = flown_u
        else:
            routing, orientation, schedules, trajectories, waits = flown_r
            poses, dwell, graph, service = r_poses, r_dwell, r_graph, r_service
            # Options of the poses kept; a pose the refinement brought in counts as its
            # longest hover (the level that alone sees most).
            kept = chosen[np.isin(chosen % max(V, 1), poses)]
            longest = int(np.argmax([h for _, h in levels]))
            chosen = np.sort(np.concatenate([kept, longest * V + np.setdiff1d(poses, kept % max(V, 1))]))
            cover["hover_s"] = float(dwell.sum())
            cover["selected_count"] = int(len(poses))
    timing["trajectories_s"] = time.perf_counter() - t4
    return ViewpointPlan(
        candidates=cands,
        A=A,
        need=need,
        reachable=reachable,
        cost=cost,
        levels=levels,
        options=chosen,
        chosen=poses,
        dwell=dwell,
        cover=cover,
        graph=graph,
        routing=routing,
        schedules=schedules,
        trajectories=trajectories,
        waits=waits,
        orientation=orientation,
        bounds=bounds,
        stop_and_shoot_bound_s=stop_bound,
        timing=timing,
        safe=safe,
        roadmap=roadmap,
    )


def sortie_times(tr, home: np.ndarray) -> list[float]:
    """Airborne stretches of a trajectory between two stays at ``home``, s."""
    at_home = np.linalg.norm(tr.p - home, axis=1) < 1e-6
    edges = np.flatnonzero(np.diff(at_home.astype(np.int8)) != 0)
    leave, back = tr.t[edges[::2]], tr.t[edges[1::2] + 1]
    return (back - leave[: len(back)]).tolist()


class _Stopped(Exception):
    pass


def plan(problem, *, progress=None, should_stop=None) -> PlanResult:
    """Plan ``problem`` (a :class:`planner.plan.PlanningProblem`) with the global viewpoint
    planner and score the result with the scenario's perception model."""

    t0 = time.perf_counter()
    scenario = problem.scenario
    config = config_from_dict(ViewpointsConfig, scenario.section("viewpoints"), "viewpoints")
    C_star = config.C_star or float(scenario.section("inspection").get("C_star", 2.0))
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    try:
        vp = plan_viewpoints(problem, config, model, C_star, should_stop=should_stop)
    except _Stopped:
        return PlanResult(
            planner="viewpoints",
            completed=False,
            t_complete=None,
            n_landmarks=len(problem.q),
            coverage_fraction=0.0,
            wall_time_s=time.perf_counter() - t0,
            agents=[],
            min_separation_m=None,
            history={"t": [0.0]},
            extra={"stopped": True},
        )
    except RoutingError as exc:
        raise ScenarioError(f"viewpoints: {exc}") from None
    trajectories = vp.trajectories
    if config.score_full_trajectory:
        coverage = cumulated_coverage(trajectories, problem.q, problem.m, model)
    else:
        # The hover views alone, from the perception already computed for the candidates.
        coverage = np.asarray(vp.candidates.per[vp.chosen].T @ vp.dwell).ravel()
    done = coverage >= C_star * (1 - 1e-9)
    makespan = max(float(tr.t[-1]) for tr in trajectories)
    agents = []
    for i, tr in enumerate(trajectories):
        clear = trajectory_clearance(problem.surface, tr.p)
        _, acc, jerk = path_dynamics(tr.t, tr.p)
        agents.append(
            {
                "id": i,
                "cloud_accesses": 0,
                "path_length_m": tr.path_length,
                "flight_time_s": float(tr.t[-1]),
                "min_clearance_m": clear if math.isfinite(clear) else None,
                "photos": int(len(vp.routing.routes[i])),
                "sorties": len(vp.routing.sorties[i]),
                "viewpoints": [int(v) for v in vp.routing.routes[i]],
                "peak_accel_mps2": acc,
                "peak_jerk_mps3": jerk,
            }
        )
    lower = vp.bounds["lower_bound_s"]
    reachable_done = bool(done[vp.reachable].all())
    if progress is not None:
        progress(
            {
                "t": makespan,
                "coverage_fraction": float(done.mean()),
                "E_true": None,
                "E_cloud": None,
                "agents": [
                    {"id": i, "mode": "done", "p": tr.p[-1].tolist(), "n": tr.n[-1].tolist()}
                    for i, tr in enumerate(trajectories)
                ],
                "cloud_accesses": [],
                "landmark_coverage": np.minimum(coverage / C_star, 1.0).tolist(),
            }
        )
    chosen = vp.chosen
    N = len(problem.starts)
    # Per UAV, its viewpoints in flight order as indices into ``viewpoints.poses``.
    order = [[v - N for v in route] for route in vp.routing.routes]
    extra = {
        "mission_time_s": makespan,
        "lower_bound_s": lower,
        "optimality_gap": makespan / lower - 1.0 if lower > 0 else None,
        "lower_bounds": {**vp.bounds, "stop_and_shoot_bound_s": vp.stop_and_shoot_bound_s},
        "viewpoints": {
            "C_star": C_star,
            "levels": [{"perception": lv, "hover_s": h} for lv, h in vp.levels],
            "overlap": config.overlap,
            "hover_s_total": float(vp.dwell.sum()),
            "n_candidates": int(len(vp.candidates.p)),
            "n_selected": int(len(chosen)),
            "cover": vp.cover,
            "routing_solves": vp.routing.solves,
            "routing_iterations": vp.routing.iterations,
            "routing_time_stopped": vp.routing.time_stopped,
            "planned_makespan_s": vp.routing.makespan,
            "separation_waits": vp.waits,
            "route_orientation": vp.orientation,
            "timing": vp.timing,
            "poses": {
                "p": vp.candidates.p[chosen].tolist(),
                "n": vp.candidates.n[chosen].tolist(),
                "hover_s": vp.dwell.tolist(),
            },
            "agent_order": [[int(v) for v in o] for o in order],
        },
        "landmark_coverage": coverage.tolist(),
        "unreachable_landmarks": np.flatnonzero(~vp.reachable).tolist(),
        "photos": int(sum(len(r) for r in vp.routing.routes)),
    }
    return PlanResult(
        planner="viewpoints",
        completed=reachable_done,
        t_complete=makespan,
        n_landmarks=len(problem.q),
        coverage_fraction=float(done.mean()),
        wall_time_s=time.perf_counter() - t0,
        agents=agents,
        min_separation_m=min_separation(trajectories),
        history={"t": [0.0, makespan]},
        trajectories=trajectories,
        extra=extra,
    )
