"""The tour-and-cover LP bound (:func:`planner.planners.viewpoints.bound.tour_cover_bound`):
below the brute-force optimum of tiny stop-and-shoot instances, and its travel part below
the flight of the planner's own routes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import sparse

from planner.perception import make_perception
from planner.planners.viewpoints.bound import tour_cover_bound
from planner.planners.viewpoints.config import ViewpointsConfig
from planner.planners.viewpoints.routing import pair_turn_angles, rest_to_rest_time
from planner.planners.viewpoints.run import plan_viewpoints
from planner.scenario import config_from_dict

from .conftest import make_problem, random_blocks

V_MAX, A_MAX, OMEGA = 3.0, 2.0, 0.8


def _tiny(seed: int):
    """5 poses x 2 levels seeing 7 landmarks, 2 homes; the low level (longer hover) sees a
    superset of the high one, as for real perception."""
    rng = np.random.default_rng(seed)
    V, M = 5, 7
    points = rng.uniform(-6.0, 6.0, (V, 3))
    dirs = rng.normal(size=(V, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    high = rng.random((V, M)) < 0.3
    low = high | (rng.random((V, M)) < 0.3)
    for j in np.flatnonzero(~low.any(axis=0)):
        low[rng.integers(V), j] = True
    A = sparse.csr_matrix(np.vstack([low, high]))
    hover = np.concatenate([np.full(V, 3.0), np.full(V, 1.5)])
    homes = np.array([[-8.0, 0.0, 0.0], [8.0, 1.0, 0.0]])
    return A, hover, np.ones(M, dtype=np.int64), points, dirs, homes


def _brute_force_makespan(A, hover, need, points, dirs, homes) -> float:
    """Every choice of (no stop | level) per pose that covers, every split into the UAVs'
    ordered routes, with leg times at the bound's own lower bounds."""
    V, N = len(points), len(homes)
    dense = A.toarray()

    def leg(u, v):
        d = float(np.linalg.norm(points[u] - points[v]))
        turn = float(pair_turn_angles(dirs[u][None], dirs[v][None])[0]) / OMEGA
        return max(float(rest_to_rest_time(d, V_MAX, A_MAX)), turn)

    def home_leg(i, v):
        return float(rest_to_rest_time(np.linalg.norm(homes[i] - points[v]), V_MAX, A_MAX))

    def route_time(i, route):
        if not route:
            return 0.0
        t = home_leg(i, route[0]) + home_leg(i, route[-1])
        return t + sum(leg(u, v) for u, v in zip(route[:-1], route[1:]))

    best = np.inf
    for choice in itertools.product((None, *range(A.shape[0] // V)), repeat=V):
        stops = [v for v in range(V) if choice[v] is not None]
        rows = [choice[v] * V + v for v in stops]
        if not rows or (dense[rows].sum(axis=0) < need).any():
            continue
        work = {v: hover[choice[v] * V + v] for v in stops}
        for owner in itertools.product(range(N), repeat=len(stops)):
            mine = [[v for v, o in zip(stops, owner) if o == i] for i in range(N)]
            span = 0.0
            for i in range(N):
                shortest = min(route_time(i, list(r)) for r in itertools.permutations(mine[i])) if mine[i] else 0.0
                span = max(span, shortest + sum(work[v] for v in mine[i]))
                if span >= best:
                    break
            best = min(best, span)
    return best


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_tour_bound_is_below_the_brute_force_optimum(seed):
    A, hover, need, points, dirs, homes = _tiny(seed)
    optimum = _brute_force_makespan(A, hover, need, points, dirs, homes)
    for k, cuts, solver in (
        (1, 0, "simplex"),
        (2, 0, "simplex"),
        (4, 0, "simplex"),
        (4, 0, "ipm"),
        (2, 10, "simplex"),
        (4, 10, "simplex"),
    ):
        bound = tour_cover_bound(
            A,
            hover,
            need,
            points,
            dirs,
            homes,
            v_max=V_MAX,
            a_max=A_MAX,
            omega_max=OMEGA,
            neighbours=k,
            cut_rounds=cuts,
            solver=solver,
        )
        assert bound.exact
        assert 0 < bound.value_s <= optimum + 1e-6, (k, cuts, solver, bound.value_s, optimum)
        # W(n) never falls as n grows, though only some n are solved (the others from duals).
        assert np.all(np.diff(bound.work_s) >= 0)
        # W(n) / n is the busiest of n UAVs' share at best: the minimum over n is reported.
        assert bound.value_s == pytest.approx(min(w / n for n, w in enumerate(bound.work_s, start=1)))


def test_tour_bound_counts_the_legs_home_of_a_lone_pose():
    # One pose 10 m from the only home, seen at one level: the mission is out, hover, back.
    A = sparse.csr_matrix(np.ones((1, 3), dtype=bool))
    homes = np.zeros((1, 3))
    points = np.array([[10.0, 0.0, 0.0]])
    bound = tour_cover_bound(
        A,
        np.array([2.0]),
        np.ones(3, np.int64),
        points,
        np.array([[1.0, 0, 0]]),
        homes,
        v_max=V_MAX,
        a_max=A_MAX,
        omega_max=OMEGA,
    )
    assert bound.value_s == pytest.approx(2.0 + 2 * float(rest_to_rest_time(10.0, V_MAX, A_MAX)))


@pytest.mark.parametrize("seed", [1, 2])
def test_tour_bound_travel_is_below_the_flight_of_the_plans_routes(tmp_path, seed):
    problem = make_problem(tmp_path, random_blocks(seed), agents=2, landmarks=70, seed=seed)
    config = config_from_dict(ViewpointsConfig, problem.scenario.section("viewpoints"), "viewpoints")
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    vp = plan_viewpoints(problem, config, model, 1.0)
    vehicle = problem.scenario.vehicle
    T = vp.graph.time
    N = len(problem.starts)
    flight = 0.0
    for i, sorties in enumerate(vp.routing.sorties):
        for s in sorties:
            stops = [i, *s, i]
            flight += float(sum(T[a, b] for a, b in zip(stops[:-1], stops[1:])))
    working = sum(1 for r in vp.routing.routes if r)
    hover = np.repeat([h for _, h in vp.levels], len(vp.candidates.p))
    fixed = tour_cover_bound(
        vp.A,
        hover,
        vp.need,
        vp.candidates.p,
        vp.candidates.n,
        problem.starts,
        v_max=vehicle.v_max,
        a_max=vehicle.a_max,
        omega_max=vehicle.omega_max,
        neighbours=config.tour_bound_neighbours,
        fixed=vp.options,
    )
    # The fixed options' hover is the cover's (each option alone at C*, the longest per
    # pose); the plan's views add up, so it hovers no longer than that at the same poses.
    per_pose = np.zeros(len(vp.candidates.p))
    np.maximum.at(per_pose, vp.options % len(vp.candidates.p), hover[vp.options])
    assert sorted(np.unique(vp.options % len(vp.candidates.p))) == sorted(vp.chosen)
    assert fixed.hover_s == pytest.approx(float(per_pose.sum()))
    assert float(vp.dwell.sum()) < fixed.hover_s
    travel_bound = fixed.work_s[working - 1] - fixed.hover_s
    assert 0 < travel_bound <= flight + 1e-6
    # The plan's bound: the tour LP's value is part of it, and below the flown makespan.
    makespan = max(float(tr.t[-1]) for tr in vp.trajectories)
    assert vp.cover["tour_bound_s"] <= vp.stop_and_shoot_bound_s <= makespan
    assert N == len(vp.routing.routes)


def test_tour_bound_charges_far_legs_half_the_next_nearest_at_each_end():
    # Pairs of poses 0.5 m apart, 20 m from each other, the home between them; each pose sees
    # a landmark of its own; k = 1. The best tour: home -> A -> B -> C -> D -> home. The LP's
    # best: A entered from home, A -> B, B back home (one take-off, one landing), C -> D
    # with C's entry and D's exit far legs at half their 2nd nearest (B, 19.5 m; B, 20 m).
    points = np.array([[0.0, 0, 0], [0.5, 0, 0], [20.0, 0, 0], [20.5, 0, 0]])
    dirs = np.tile([0.0, 0.0, -1.0], (4, 1))
    homes = np.array([[10.0, 0, 0]])
    A = sparse.csr_matrix(np.eye(4, dtype=bool))
    hover = np.full(4, 1.0)
    need = np.ones(4, np.int64)
    bound = tour_cover_bound(
        A, hover, need, points, dirs, homes, v_max=V_MAX, a_max=A_MAX, omega_max=OMEGA, neighbours=1
    )
    optimum = _brute_force_makespan(A, hover, need, points, dirs, homes)

    def t(d):
        return float(rest_to_rest_time(d, V_MAX, A_MAX))

    assert optimum == pytest.approx(4.0 + t(10.0) + 2 * t(0.5) + t(19.5) + t(10.5))
    assert bound.value_s == pytest.approx(4.0 + t(10.0) + 2 * t(0.5) + t(9.5) + 0.5 * t(19.5) + 0.5 * t(20.0))
    assert bound.value_s < optimum


def test_interior_point_and_simplex_give_the_same_bound_and_a_bad_solver_is_refused():
    A, hover, need, points, dirs, homes = _tiny(5)
    kw = dict(v_max=V_MAX, a_max=A_MAX, omega_max=OMEGA, neighbours=3)
    simplex = tour_cover_bound(A, hover, need, points, dirs, homes, **kw)
    ipm = tour_cover_bound(A, hover, need, points, dirs, homes, solver="ipm", **kw)
    assert ipm.exact and simplex.exact
    assert ipm.value_s == pytest.approx(simplex.value_s, rel=1e-6)
    with pytest.raises(ValueError, match="solver"):
        tour_cover_bound(A, hover, need, points, dirs, homes, solver="barrier", **kw)


def _tiny_summed(seed: int):
    """5 poses seeing 6 landmarks at perceptions 0.3..1 (each landmark seen by two poses at
    least), views that add up, at most ``max_hover`` s per pose; C* = 1."""
    rng = np.random.default_rng(seed)
    V, M = 5, 6
    points = rng.uniform(-6.0, 6.0, (V, 3))
    dirs = rng.normal(size=(V, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    seen = rng.random((V, M)) < 0.45
    for j in range(M):
        while seen[:, j].sum() < 2:
            seen[rng.integers(V), j] = True
    per = np.where(seen, rng.uniform(0.3, 1.0, (V, M)), 0.0)
    homes = np.array([[-8.0, 0.0, 0.0], [8.0, 1.0, 0.0]])
    return per, points, dirs, homes, 1.0 / 0.3


def _brute_force_summed_makespan(per, points, dirs, homes, max_hover) -> float:
    """Every set of stops, every split into the UAVs' ordered routes, and for each the
    hovers of least makespan (an LP: min T, each UAV's flight + hovers <= T, the views of
    every landmark adding up to 1), legs at the bound's own lower bounds."""
    from scipy.optimize import linprog

    V, N = len(points), len(homes)

    def leg(u, v):
        d = float(np.linalg.norm(points[u] - points[v]))
        turn = float(pair_turn_angles(dirs[u][None], dirs[v][None])[0]) / OMEGA
        return max(float(rest_to_rest_time(d, V_MAX, A_MAX)), turn)

    def home_leg(i, v):
        return float(rest_to_rest_time(np.linalg.norm(homes[i] - points[v]), V_MAX, A_MAX))

    def flight(i, route):
        if not route:
            return 0.0
        return home_leg(i, route[0]) + home_leg(i, route[-1]) + sum(leg(u, v) for u, v in zip(route[:-1], route[1:]))

    best = np.inf
    for mask in itertools.product((False, True), repeat=V):
        stops = [v for v in range(V) if mask[v]]
        if not stops or (per[stops].sum(axis=0) * max_hover < 1.0).any():
            continue
        for owner in itertools.product(range(N), repeat=len(stops)):
            mine = [[v for v, o in zip(stops, owner) if o == i] for i in range(N)]
            fly = [
                min(flight(i, list(r)) for r in itertools.permutations(mine[i])) if mine[i] else 0.0 for i in range(N)
            ]
            if max(fly) >= best:
                continue
            # Variables: the stops' hovers, then T.
            S = len(stops)
            a_ub = [np.concatenate([-per[stops, j], [0.0]]) for j in range(per.shape[1])]
            b_ub = [-1.0] * per.shape[1]
            for i in range(N):
                a_ub.append(np.concatenate([[1.0 if owner[k] == i else 0.0 for k in range(S)], [-1.0]]))
                b_ub.append(-fly[i])
            res = linprog(
                np.concatenate([np.zeros(S), [1.0]]),
                A_ub=np.array(a_ub),
                b_ub=np.array(b_ub),
                bounds=[(0.0, max_hover)] * S + [(0.0, None)],
                method="highs",
            )
            if res.status == 0:
                best = min(best, float(res.fun))
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_summed_views_tour_bound_is_below_the_brute_force_optimum(seed):
    per, points, dirs, homes, max_hover = _tiny_summed(seed)
    optimum = _brute_force_summed_makespan(per, points, dirs, homes, max_hover)
    assert np.isfinite(optimum)
    visits = np.minimum(1.0, per * max_hover)
    for k in (1, 2, 4):
        bound = tour_cover_bound(
            sparse.csr_matrix(visits),
            np.zeros(len(points)),
            np.ones(per.shape[1], dtype=np.int64),
            points,
            dirs,
            homes,
            v_max=V_MAX,
            a_max=A_MAX,
            omega_max=OMEGA,
            neighbours=k,
            summed=sparse.csr_matrix(per),
            max_hover=max_hover,
        )
        assert bound.exact
        assert 0 < bound.value_s <= optimum + 1e-6, (k, bound.value_s, optimum)
    # Summed views without a hover limit have no bound: refused.
    with pytest.raises(ValueError, match="summed"):
        tour_cover_bound(
            sparse.csr_matrix(visits), np.zeros(len(points)), np.ones(per.shape[1], dtype=np.int64),
            points, dirs, homes, v_max=V_MAX, a_max=A_MAX, omega_max=OMEGA,
            summed=sparse.csr_matrix(per), max_hover=0.0,
        )  # fmt: skip


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_summed_hover_bound_is_below_the_least_hover_for_any_prices(seed):
    from scipy.optimize import linprog

    from planner.planners.viewpoints.bound import hover_caps, summed_hover_bound
    from planner.planners.viewpoints.setcover import shortest_dwells

    rng = np.random.default_rng(seed)
    V, M = 12, 20
    per = np.where(rng.random((V, M)) < 0.35, rng.uniform(0.3, 1.0, (V, M)), 0.0)
    per[rng.integers(V, size=M), np.arange(M)] = rng.uniform(0.3, 1.0, M)
    rows = np.arange(M)
    least = linprog(np.ones(V), A_ub=-per.T, b_ub=-np.ones(M), bounds=[(0.0, 1 / 0.3)] * V, method="highs").fun
    prices = [rng.random(M) for _ in range(5)] + [np.ones(M)]
    bound = summed_hover_bound(sparse.csr_matrix(per), rows, 1.0, 1 / 0.3, prices)
    assert 0 < bound <= least + 1e-9
    # Each pose capped at what brings its weakest landmark to C*: tighter, still below.
    caps = hover_caps(sparse.csr_matrix(per), 1 / 0.3)
    assert (caps < 1 / 0.3 - 1e-9).any()
    capped = summed_hover_bound(sparse.csr_matrix(per), rows, 1.0, caps, prices)
    assert bound - 1e-9 <= capped <= least + 1e-9
    # The planner's shared hovers: feasible (every landmark's views add up to C*), and
    # within the margin of the least.
    d = shortest_dwells(sparse.csr_matrix(per), rows, 1.0, 1 / 0.3)
    assert d is not None and (per.T @ d >= 1.0).all() and (d <= 1 / 0.3 + 1e-12).all()
    assert d.sum() <= least * (1 + 1e-3) + 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_summed_stop_bound_is_below_every_set_of_stops(seed):
    """Hovers plus the shortest hop into every stop: below the best over every set of stops
    (each with its least hovers, an LP), whatever the prices."""
    from scipy.optimize import linprog

    from planner.planners.viewpoints.bound import hover_caps, summed_stop_bound

    rng = np.random.default_rng(seed)
    V, M, max_hover = 8, 12, 1 / 0.3
    per = np.where(rng.random((V, M)) < 0.4, rng.uniform(0.3, 1.0, (V, M)), 0.0)
    per[rng.integers(V, size=M), np.arange(M)] = rng.uniform(0.3, 1.0, M)
    hop = rng.uniform(0.5, 4.0, V)
    best = np.inf
    for mask in itertools.product((False, True), repeat=V):
        stops = np.flatnonzero(mask)
        if not len(stops) or (per[stops].sum(axis=0) * max_hover < 1.0).any():
            continue
        res = linprog(np.ones(len(stops)), A_ub=-per[stops].T, b_ub=-np.ones(M), bounds=[(0, max_hover)] * len(stops))
        if res.status == 0:
            best = min(best, float(res.fun + hop[stops].sum()))
    prices = [np.ones(M), rng.random(M)]
    visit_prices = [rng.random(M) * 3]
    bound = summed_stop_bound(sparse.csr_matrix(per), np.arange(M), 1.0, max_hover, hop, prices, visit_prices)
    assert 0 < bound <= best + 1e-9
    # With per-pose hover caps: tighter, still below.
    caps = hover_caps(sparse.csr_matrix(per), max_hover)
    capped = summed_stop_bound(sparse.csr_matrix(per), np.arange(M), 1.0, caps, hop, prices, visit_prices)
    assert bound - 1e-9 <= capped <= best + 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_capped_hovers_and_landmark_cuts_keep_the_summed_bound_below_the_brute_force_optimum(seed):
    """Per-pose hover caps (:func:`hover_caps`) and landmark cuts (every plan leaves the
    poses that see a landmark at least once) only tighten the LP: the bound rises or stays,
    and stays below the brute-force optimum."""
    from planner.planners.viewpoints.bound import hover_caps

    per, points, dirs, homes, max_hover = _tiny_summed(seed)
    optimum = _brute_force_summed_makespan(per, points, dirs, homes, max_hover)
    caps = hover_caps(sparse.csr_matrix(per), max_hover)
    # A pose's cap brings its weakest landmark to C* from there alone.
    weakest = np.where(per > 0, per, np.inf).min(axis=1)
    assert np.allclose(caps, np.minimum(max_hover, 1.0 / weakest))
    need = np.ones(per.shape[1], dtype=np.int64)
    for k in (1, 2, 4):
        common = dict(v_max=V_MAX, a_max=A_MAX, omega_max=OMEGA, neighbours=k, summed=sparse.csr_matrix(per))
        plain = tour_cover_bound(
            sparse.csr_matrix(np.minimum(1.0, per * max_hover)), np.zeros(len(points)), need, points, dirs, homes,
            max_hover=max_hover, **common,
        )  # fmt: skip
        tight = tour_cover_bound(
            sparse.csr_matrix(np.minimum(1.0, per * caps[:, None])), np.zeros(len(points)), need, points, dirs, homes,
            max_hover=caps, cut_rounds=4, landmark_cuts=10, **common,
        )  # fmt: skip
        assert plain.exact and tight.exact
        assert plain.value_s - 1e-6 <= tight.value_s <= optimum + 1e-6, (k, plain.value_s, tight.value_s, optimum)
    # A pose cap of zero would forbid its views: refused.
    with pytest.raises(ValueError, match="summed"):
        tour_cover_bound(
            sparse.csr_matrix(per), np.zeros(len(points)), need, points, dirs, homes,
            max_hover=np.zeros(len(points)), **common,
        )  # fmt: skip


def test_landmark_cuts_stop_the_lp_circling_among_close_poses_far_from_home():
    """Two clusters of three close poses, each cluster alone seeing its landmarks, one far
    from the only home: without cuts the LP covers the far cluster by a third of a stop at
    each pose and a cycle among them, never flying there; a landmark cut makes it leave
    (hence reach) the far cluster once. The bound rises and stays below the brute force."""
    ring = np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [0.3, 0.5, 0.0]])
    points = np.vstack([ring + [-3.0, 0.0, 0.0], ring + [9.0, 0.0, 0.0]])
    dirs = np.tile([1.0, 0.0, 0.0], (6, 1))
    per = np.zeros((6, 4))
    per[:3, :2] = 0.5
    per[3:, 2:] = 0.5
    homes = np.array([[-8.0, 0.0, 0.0]])
    max_hover = 2.0
    optimum = _brute_force_summed_makespan(per, points, dirs, homes, max_hover)
    need = np.ones(4, dtype=np.int64)
    common = dict(v_max=V_MAX, a_max=A_MAX, omega_max=OMEGA, neighbours=2, summed=sparse.csr_matrix(per))
    visits = sparse.csr_matrix(np.minimum(1.0, per * max_hover))
    plain = tour_cover_bound(visits, np.zeros(6), need, points, dirs, homes, max_hover=max_hover, **common)
    cut = tour_cover_bound(
        visits, np.zeros(6), need, points, dirs, homes, max_hover=max_hover, cut_rounds=3, landmark_cuts=4, **common
    )
    assert cut.exact and cut.cuts > 0
    # The far cluster is 17 m from home: there and back at least twice its free-flight time.
    far_trip = 2.0 * float(rest_to_rest_time(np.linalg.norm(points[3] - homes[0]), V_MAX, A_MAX))
    assert plain.value_s < far_trip <= cut.value_s <= optimum + 1e-6, (plain.value_s, cut.value_s, optimum)
