"""The makespan polish of the routes (:func:`planner.planners.viewpoints.routing.balance_routes`)
and the single-route 2-opt / or-opt (:func:`improve_route`), against tours and splits whose
optimum is known by construction or by brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.planners.viewpoints.routing import balance_routes, improve_route, route_time


def _travel(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)


def _circle(n: int, seed: int) -> tuple[np.ndarray, list[int]]:
    """Points on a circle (stop 0 the home), and a shuffled route through the others."""
    angles = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    points = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(n)]) * 10.0
    route = list(np.random.default_rng(seed).permutation(np.arange(1, n)))
    return points, [int(v) for v in route]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_improve_route_untangles_a_shuffled_circle_into_the_circle(seed):
    points, route = _circle(14, seed)
    travel = _travel(points)
    better = improve_route(route, 0, travel)
    assert sorted(better) == sorted(route)
    # The convex polygon is the shortest closed tour: its perimeter, either way round.
    assert better in (list(range(1, 14)), list(range(13, 0, -1)))


def _brute_force_split(travel, service, N) -> float:
    """Min makespan over every assignment of the stops to the N homes, each route ordered
    optimally."""
    stops = list(range(N, len(travel)))
    best = np.inf
    for owner in itertools.product(range(N), repeat=len(stops)):
        span = 0.0
        for i in range(N):
            mine = [v for v, o in zip(stops, owner) if o == i]
            span = max(span, min(route_time(list(r), i, travel, service) for r in itertools.permutations(mine)))
        best = min(best, span)
    return best


def test_balance_routes_splits_two_clusters_between_their_homes():
    # Home 0 at x = 0 with stops at x = 1..4, home 1 at x = 100 with stops at x = 101..104;
    # every stop starts on UAV 0's route.
    xs = [0.0, 100.0, 1.0, 2.0, 3.0, 4.0, 101.0, 102.0, 103.0, 104.0]
    points = np.column_stack([xs, np.zeros(10), np.zeros(10)])
    travel = _travel(points)
    service = np.concatenate([[0.0, 0.0], np.full(8, 2.0)])
    routes = balance_routes([[6, 2, 8, 4, 7, 3, 9, 5], []], travel, service)
    assert sorted(routes[0]) == [2, 3, 4, 5] and sorted(routes[1]) == [6, 7, 8, 9]
    spans = [route_time(r, i, travel, service) for i, r in enumerate(routes)]
    assert max(spans) == pytest.approx(8.0 + 8.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_balance_routes_never_lengthens_the_makespan_and_keeps_every_stop_once(seed):
    rng = np.random.default_rng(seed)
    N, P = 2, 9
    points = rng.uniform(-10, 10, (P, 3))
    travel = _travel(points)
    service = np.concatenate([np.zeros(N), rng.uniform(0.5, 4.0, P - N)])
    start = [list(range(N, P)), []]
    before = route_time(start[0], 0, travel, service)
    routes = balance_routes(start, travel, service)
    assert sorted(v for r in routes for v in r) == list(range(N, P))
    span = max(route_time(r, i, travel, service) for i, r in enumerate(routes))
    optimum = _brute_force_split(travel, service, N)
    assert optimum - 1e-9 <= span < before
    # A local search, not an exact one: on these small instances within 15 % of the optimum.
    assert span <= 1.15 * optimum
