"""Multi-UAV routing through the selected viewpoints: collision-free travel times, a
min-makespan VRP, battery sorties.

It is one module because the travel graph's times, the VRP's integer matrices and the
sortie cuts are one chain: each reads the previous one's arrays and units.

**Travel times.** Between two stops (homes and viewpoints) the UAV flies the straight
segment when it keeps the clearance (and the floor), else the shortest path on the
free-space roadmap (:class:`planner.geometry.roadmap.Roadmap`, Dijkstra from every stop on
the roadmap graph augmented with the stops, each joined to its nearest clear roadmap
nodes). A leg starts and ends at rest (the camera hovers for its photos): its time is
the trapezoidal profile ``L / v_max + v_max / a_max`` (triangular ``2 sqrt(L / a_max)``
when too short to reach ``v_max``), and never less than the camera's turn between the two
view directions at ``omega_max`` (heading and pitch turned together, ``hypot`` of the two).

**Solver: PyVRP** (a metaheuristic -- hybrid genetic search, iterated local search since
0.12 -- at the state of the art on CVRP benchmarks; each solve ends after a fixed number of
iterations, so the routes do not depend on the machine's speed), chosen over
OR-Tools because it takes the travel-time matrix as a numpy array (OR-Tools calls a Python
callback per arc or needs nested lists, slow for thousands of stops), has per-vehicle
start/end depots (every UAV its own home) and per-vehicle shift durations with penalised
overtime, and is a small, well-kept wheel (numpy only). PyVRP minimises a sum of costs, not
the makespan; the makespan is searched for by bisection on a common shift duration ``T``:
each solve minimises total flight time plus a heavy penalty on time beyond ``T``, and the
smallest ``T`` the solver meets is kept (warm-started from the previous best). Below the
smallest feasible ``T`` the linear overtime penalty only counts total overtime, which it may
put on one UAV (the quick wind turbine: one route 89 s, five ~205 s); so the best routes are
then polished for the makespan itself (:func:`balance_routes`: 2-opt / or-opt per route,
stops moved or swapped off the longest route, sum-shortening moves that keep slack).

**Battery.** A route longer than ``max_sortie_time_s`` is cut into sorties: before each
viewpoint the UAV checks that it can still fly there, hover, and fly home within the
battery; if not it flies home, waits ``sortie_turnaround_s`` and starts the next sortie
there. Routes are scored by their makespan with sorties.
"""

from __future__ import annotations

import math
import time
from typing import Any
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planner.geometry.roadmap import Roadmap

__all__ = [
    "rest_to_rest_time",
    "pair_turn_angles",
    "TravelGraph",
    "travel_graph",
    "solve_min_makespan",
    "split_sorties",
    "mission_time",
    "RoutingResult",
    "RoutingError",
    "balance_routes",
    "improve_route",
    "route_time",
    "iterations_for",
]

# Time unit of the integer VRP matrices, s.
_TICK = 0.01
# Penalty per unit of time beyond the shift duration, relative to one unit of flight time.
_OVERTIME_COST = 200
# VRP solves of the makespan search (the budget split evenly between them).
_MAKESPAN_SOLVES = 6


class RoutingError(ValueError):
    """A stop cannot be reached (no clear path) or does not fit the battery."""


def rest_to_rest_time(length, v_max: float, a_max: float) -> np.ndarray:
    """Shortest time to fly ``length`` m from rest to rest with ``|v| <= v_max`` and
    ``|a| <= a_max`` (trapezoidal, or triangular when ``length < v_max^2 / a_max``)."""
    L = np.asarray(length, dtype=np.float64)
    return np.where(L >= v_max**2 / a_max, L / v_max + v_max / a_max, 2.0 * np.sqrt(np.maximum(L, 0.0) / a_max))


def _heading_pitch(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and pitch of unit axes ``n: (K, 3)`` (a vertical axis gets heading 0)."""
    horizontal = np.hypot(n[:, 0], n[:, 1]) > 1e-9
    return np.where(horizontal, np.arctan2(n[:, 1], n[:, 0]), 0.0), np.arcsin(np.clip(n[:, 2], -1.0, 1.0))


def _turn_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(A, B)`` angle swept by turning axis ``a[i]`` into ``b[j]`` with heading and pitch
    interpolated separately (as the schedules fly it): at most ``hypot(d heading, d pitch)``."""
    (ha, pa), (hb, pb) = _heading_pitch(a), _heading_pitch(b)
    dh = np.abs((hb[None, :] - ha[:, None] + np.pi) % (2 * np.pi) - np.pi)
    return np.hypot(dh, pb[None, :] - pa[:, None])


def pair_turn_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(K,)`` the turn of :func:`_turn_angles` from ``a[k]`` to ``b[k]`` (both ``(K, 3)``)."""
    (ha, pa), (hb, pb) = _heading_pitch(a), _heading_pitch(b)
    return np.hypot(np.abs((hb - ha + np.pi) % (2 * np.pi) - np.pi), pb - pa)


@dataclass
class TravelGraph:
    """Travel between stops ``points: (P, 3)`` with camera axes ``dirs: (P, 3)``."""

    points: np.ndarray
    dirs: np.ndarray
    length: np.ndarray
    """(P, P) length of the clear path, m (inf: not connected)."""
    time: np.ndarray
    """(P, P) rest-to-rest flight time, s."""
    direct: np.ndarray
    """(P, P) bool: the straight segment is clear."""
    roadmap: Roadmap
    ground: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(H, 3) take-off points of the first H stops (the homes), which stand for the points
    straight above them at the floor; legs from and to a home include that climb."""
    hops: dict = field(default_factory=dict)
    """stop ``i`` -> ``(K + P,)`` predecessors of the shortest paths from ``i`` on the
    roadmap graph augmented with the stops (``K`` roadmap nodes, then the stops); only for
    stops with a blocked straight leg."""
    _paths: dict = field(default_factory=dict)

    def position(self, i: int) -> np.ndarray:
        """Where a UAV is while at stop ``i`` (a home: on the ground)."""
        return self.ground[i] if i < len(self.ground) else self.points[i]

    def path(self, i: int, j: int) -> np.ndarray:
        """Clear polyline ``(W, 3)`` from stop ``i`` to stop ``j`` (take-off and landing
        included)."""
        key = (i, j)
        if key not in self._paths:
            a, b = self.points[i], self.points[j]
            if i == j or self.direct[i, j]:
                poly = np.stack([a, b])
            elif i in self.hops or j in self.hops:
                poly = self._hop_path(i, j) if i in self.hops else self._hop_path(j, i)[::-1]
            else:
                poly = self.roadmap.path(a, b)
            if i < len(self.ground) and np.linalg.norm(self.ground[i] - a) > 1e-9:
                poly = np.vstack([self.ground[i], poly])
            if j < len(self.ground) and np.linalg.norm(self.ground[j] - b) > 1e-9:
                poly = np.vstack([poly, self.ground[j]])
            self._paths[key] = poly
            self._paths[(j, i)] = poly[::-1]
        return self._paths[key]

    def _hop_path(self, i: int, j: int) -> np.ndarray:
        """The shortest path of the travel graph from stop ``i`` to stop ``j`` (via roadmap
        nodes and other stops), shortcut where straight segments stay clear."""
        K = len(self.roadmap.nodes)
        pred = self.hops[i]
        chain = [K + j]
        while chain[-1] != K + i:
            if pred[chain[-1]] < 0:
                raise RoutingError(f"stop {j} is not connected to stop {i}")
            chain.append(int(pred[chain[-1]]))
        return self.roadmap.shortcut(
            np.array([self.roadmap.nodes[c] if c < K else self.points[c - K] for c in chain[::-1]])
        )


def travel_graph(
    points: np.ndarray,
    dirs: np.ndarray,
    roadmap,
    *,
    v_max: float,
    a_max: float,
    omega_max: float,
    ground: np.ndarray | None = None,
    k_connect: int = 16,
    direct_radius: float = np.inf,
) -> TravelGraph:
    """Clear path lengths and flight times between all stops (see the module docstring).

    ``ground: (H, 3)``: the real take-off points of the first H stops (homes below the
    floor): each such stop is lifted straight up to the floor, and the climb (checked
    clear) is added to every leg from or to it. Straight legs are checked only up to
    ``direct_radius`` m (the clearance check of a long segment is the expensive part, and
    good routes hop between neighbours); longer pairs take the roadmap distance, which the
    flown path (shortcut, :meth:`TravelGraph.path`) never exceeds.
    """
    points = np.array(points, dtype=np.float64)
    P = len(points)
    ground = np.zeros((0, 3)) if ground is None else np.asarray(ground, dtype=np.float64)
    H = len(ground)
    if H:
        floor = roadmap.floor if roadmap.floor is not None else -np.inf
        points[:H, 2] = np.maximum(ground[:, 2], floor + 1e-6)
        climb_ok = roadmap.surface.segment_min_distance(ground, points[:H]) >= roadmap.clearance - 1e-9
        if not climb_ok.all():
            k = int(np.flatnonzero(~climb_ok)[0])
            raise RoutingError(f"home {k} at {np.round(ground[k], 2).tolist()}: the climb to the floor is not clear")
    iu, ju = np.triu_indices(P, k=1)
    direct = np.eye(P, dtype=bool)
    if len(iu):
        near = np.linalg.norm(points[iu] - points[ju], axis=1) <= direct_radius
        iu, ju = iu[near], ju[near]
    if len(iu):
        # One ray per pair first (cheap); the clearance check only for unblocked pairs.
        free = ~roadmap.surface.segments_cross(points[iu], points[ju])
        ok = np.zeros(len(iu), dtype=bool)
        if free.any():
            ok[free] = roadmap.segments_clear(points[iu[free]], points[ju[free]])
        direct[iu, ju] = ok
        direct[ju, iu] = ok
    euclid = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    length = np.where(direct, euclid, np.inf)
    blocked_rows = np.flatnonzero(~direct.all(axis=1))
    if len(blocked_rows):
        K = len(roadmap.nodes)
        tree = cKDTree(roadmap.nodes)
        k = min(k_connect, K)
        rows, cols, w = [roadmap.edges[:, 0]], [roadmap.edges[:, 1]], [roadmap.lengths]
        dist, idx = tree.query(points, k=k)
        dist, idx = np.atleast_2d(dist), np.atleast_2d(idx)
        flat_ok = roadmap.segments_clear(np.repeat(points, k, axis=0), roadmap.nodes[idx.ravel()], fine=True)
        ok = flat_ok.reshape(P, k)
        for s in np.flatnonzero(~ok.any(axis=1)):
            # In a recess: look further out, like Roadmap.path does.
            kk = min(8 * k, K)
            d2, i2 = tree.query(points[s], k=kk)
            o2 = roadmap.segments_clear(points[s][None], roadmap.nodes[i2], fine=True)
            rows.append(np.full(o2.sum(), K + s))
            cols.append(i2[o2])
            w.append(d2[o2])
        r, c = np.nonzero(ok)
        rows.append(K + r)
        cols.append(idx[r, c])
        w.append(dist[r, c])
        # Clear straight legs between stops are edges too: a stop cut off from the roadmap
        # (its band cut by the floor: the ch.7 sinusoid with the floor at the structure's
        # top) is reached through other stops.
        si, sj = np.nonzero(np.triu(direct, k=1))
        rows.append(K + si)
        cols.append(K + sj)
        w.append(euclid[si, sj])
        graph = coo_matrix(
            (np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(K + P, K + P)
        ).tocsr()
        d, pred = dijkstra(graph, directed=False, indices=K + blocked_rows, return_predecessors=True)
        hops = {int(s): pred[n] for n, s in enumerate(blocked_rows)}
        sub = length[blocked_rows]
        length[blocked_rows] = np.minimum(sub, d[:, K:])
        length = np.minimum(length, length.T)
    else:
        hops = {}
    flight = rest_to_rest_time(np.where(np.isfinite(length), length, 0.0), v_max, a_max)
    flight = np.maximum(flight, _turn_angles(dirs, dirs) / omega_max)
    if H:
        climb = rest_to_rest_time(points[:H, 2] - ground[:, 2], v_max, a_max)
        flight[:H] += climb[:, None]
        flight[:, :H] += climb[None, :]
    flight[~np.isfinite(length)] = np.inf
    np.fill_diagonal(flight, 0.0)
    return TravelGraph(
        points=points,
        dirs=dirs,
        length=length,
        time=flight,
        direct=direct,
        roadmap=roadmap,
        ground=ground,
        hops=hops,
    )


def split_sorties(
    route: list[int], home: int, travel: np.ndarray, service: np.ndarray, battery: float
) -> list[list[int]]:
    """Cut ``route`` (stop indices, in order, from and back to ``home``) into sorties that
    each fit ``battery`` s (flight and hover, home to home)."""
    sorties: list[list[int]] = []
    cur: list[int] = []
    t = 0.0
    last = home
    for v in route:
        need = travel[last, v] + service[v] + travel[v, home]
        if cur and t + need > battery + 1e-9:
            sorties.append(cur)
            cur, t, last = [], 0.0, home
            need = travel[home, v] + service[v] + travel[v, home]
        if need > battery + 1e-9:
            raise RoutingError(
                f"viewpoint {v}: home -> viewpoint -> home takes {need:.0f} s, more than the battery's {battery:.0f} s"
            )
        cur.append(v)
        t += travel[last, v] + service[v]
        last = v
    if cur:
        sorties.append(cur)
    return sorties


def mission_time(
    sorties: list[list[int]], home: int, travel: np.ndarray, service: np.ndarray, turnaround: float
) -> float:
    """Home-to-home time of a UAV's sorties, turnarounds included."""
    total = 0.0
    for s in sorties:
        stops = [home, *s, home]
        total += float(sum(travel[a, b] for a, b in zip(stops[:-1], stops[1:])) + service[s].sum())
    return total + turnaround * max(0, len(sorties) - 1)


@dataclass
class RoutingResult:
    """Routes per UAV (viewpoint stop indices, in order), their sorties and times."""

    routes: list[list[int]]
    sorties: list[list[list[int]]]
    times: np.ndarray
    """(N,) home-to-home time per UAV, s."""
    makespan: float
    solves: int
    wall_time_s: float
    solver_makespan: float = math.nan
    """Makespan of the VRP solver's routes before :func:`balance_routes`, s."""
    solver_routes: list[list[int]] | None = None
    """Those routes when the polish changed them (else None)."""
    iterations: list[int] = field(default_factory=list)
    """Iterations each VRP solve ran."""
    time_stopped: int = 0
    """VRP solves that the wall-clock cap ended before their iterations (their routes then
    depend on the machine's speed and load)."""


def solve_min_makespan(
    travel: np.ndarray,
    service: np.ndarray,
    n_homes: int,
    *,
    budget_s: float,
    battery: float,
    turnaround: float,
    seed: int = 0,
    lower: float = 0.0,
    iterations: int = 4000,
) -> RoutingResult:
    """Min-makespan routes for ``n_homes`` UAVs (stops ``0..n_homes-1`` are their homes;
    the others are viewpoints, each visited once). ``travel: (P, P)`` flight times, s, ``service: (P,)`` s."""
    import pyvrp
    from pyvrp import Client, Depot, Location, ProblemData, VehicleType
    from pyvrp.stop import MaxIterations, MaxRuntime, MultipleCriteria

    t0 = _now()
    P = len(travel)
    N = n_homes
    ran: list[int] = []
    per_solve = iterations_for(iterations, P - N)
    if P == N:
        return RoutingResult([[] for _ in range(N)], [[] for _ in range(N)], np.zeros(N), 0.0, 0, 0.0)
    if not np.isfinite(travel).all():
        bad = int(np.flatnonzero(~np.isfinite(travel).all(axis=0))[0])
        raise RoutingError(f"stop {bad}: not connected to the others by a clear path")
    ticks = np.rint(travel / _TICK).astype(np.int64)
    serv = np.rint(service / _TICK).astype(np.int64)
    locations = [Location(float(k), 0.0) for k in range(P)]
    depots = [Depot(k) for k in range(N)]
    clients = [Client(k, service_duration=int(serv[k])) for k in range(N, P)]

    def solve(shift: int | None, budget: float, initial=None):
        vts = [
            VehicleType(
                1,
                start_depot=i,
                end_depot=i,
                unit_distance_cost=1,
                shift_duration=shift if shift is not None else np.iinfo(np.int64).max,
                max_overtime=0 if shift is None else int(10 * ticks.max() * P),
                unit_overtime_cost=0 if shift is None else _OVERTIME_COST,
            )
            for i in range(N)
        ]
        matrices: list[Any] = [ticks]  # pyvrp's stubs want a narrower array type
        data = ProblemData(locations, clients, depots, vts, matrices, matrices)
        stop = MultipleCriteria([MaxIterations(per_solve), MaxRuntime(max(budget, 0.05))])
        res = pyvrp.solve(data, stop, seed=seed, display=False, collect_stats=False, initial_solution=initial)
        ran.append(int(res.num_iterations))
        best = res.best
        routes: list[list[int]] = [[] for _ in range(N)]
        for r in best.routes():
            # A client activity's idx is its index among the clients (stop N + idx).
            routes[r.vehicle_type()] = [N + a.idx for a in r.schedule() if a.is_client()]
        return best, routes

    def score(routes):
        sorties = [split_sorties(r, i, travel, service, battery) for i, r in enumerate(routes)]
        times = np.array([mission_time(s, i, travel, service, turnaround) for i, s in enumerate(sorties)])
        return sorties, times

    # Start: a shift at the average work (a lower-ish guess); then bisection on the shift.
    work = float(service[N:].sum() + np.sort(travel[N:, N:] + np.eye(P - N) * 1e18, axis=1)[:, 0].sum())
    guess = max(lower, work / N)
    n_solves = _MAKESPAN_SOLVES
    per = budget_s / n_solves
    best_sol, routes = solve(int(guess / _TICK), per)
    sorties, times = score(routes)
    best = (float(times.max()), routes, sorties, times)
    lo, hi = max(lower, 0.5 * guess), best[0]
    solves = 1
    while solves < n_solves and hi > 1.01 * lo:
        T = 0.5 * (lo + hi)
        sol, routes = solve(int(T / _TICK), per, initial=best_sol)
        solves += 1
        sorties, times = score(routes)
        span = float(times.max())
        if span < best[0]:
            best, best_sol = (span, routes, sorties, times), sol
        if span <= T * 1.005:
            hi = min(hi, span)
        else:
            lo = T
    # PyVRP minimises total time under a shift; the longest route is then polished directly.
    solved, solver_routes = best[0], best[1]
    polished = balance_routes(best[1], travel, service)
    sorties, times = score(polished)
    if float(times.max()) < best[0] - 1e-9:
        best = (float(times.max()), polished, sorties, times)
    return RoutingResult(
        routes=best[1],
        sorties=best[2],
        times=best[3],
        makespan=best[0],
        solves=solves,
        wall_time_s=_now() - t0,
        solver_makespan=solved,
        solver_routes=None if best[1] is solver_routes else solver_routes,
        iterations=ran,
        time_stopped=sum(k < per_solve for k in ran),
    )


_SMALL_VRP = 100
"""Viewpoints below which a VRP solve gets more iterations (an iteration costs about in
proportion to the stops, so up to ``_SMALL_FACTOR`` times as many at about the same time)."""
_SMALL_FACTOR = 4


def iterations_for(iterations: int, stops: int) -> int:
    """Iterations of each VRP solve over ``stops`` viewpoints: ``iterations``, times
    ``_SMALL_VRP / stops`` (at most ``_SMALL_FACTOR``) below ``_SMALL_VRP`` stops. A function
    of the instance alone, so the routes stay reproducible."""
    return int(iterations * min(_SMALL_FACTOR, max(1.0, _SMALL_VRP / max(stops, 1))))


def route_time(route: list[int], home: int, travel: np.ndarray, service: np.ndarray) -> float:
    """Home-to-home time of one route flown as a single sortie, s."""
    seq = [home, *route, home]
    return float(travel[seq[:-1], seq[1:]].sum() + service[route].sum())


def _two_opt(seq: list[int], travel: np.ndarray) -> list[int]:
    """Best-improvement 2-opt of a closed sequence ``seq`` (first and last stop fixed) on a
    symmetric ``travel``: reverse ``seq[i+1..j]`` while that shortens it."""
    s = np.asarray(seq)
    while len(s) >= 4:
        a, b = s[:-1], s[1:]
        # delta[i, j]: edges (a_i, b_i), (a_j, b_j) replaced by (a_i, a_j), (b_i, b_j).
        delta = (
            travel[a[:, None], a[None, :]]
            + travel[b[:, None], b[None, :]]
            - travel[a, b][:, None]
            - travel[a, b][None, :]
        )
        delta[np.tril_indices(len(a), k=1)] = 0.0
        i, j = np.unravel_index(int(np.argmin(delta)), delta.shape)
        if delta[i, j] >= -1e-9:
            break
        s = np.concatenate([s[: i + 1], s[i + 1 : j + 1][::-1], s[j + 1 :]])
    return s.tolist()


def _or_opt(seq: list[int], travel: np.ndarray, longest: int = 3) -> list[int]:
    """Best-improvement or-opt of a closed sequence: move a run of 1..``longest``
    consecutive stops (either way round) to another place while that shortens it."""
    s = np.asarray(seq)
    while True:
        n = len(s)
        best_delta, best_seq = -1e-9, None
        for L in range(1, min(longest, n - 2) + 1):
            for i in range(1, n - L):
                seg = s[i : i + L]
                prev, nxt = s[i - 1], s[i + L]
                gain = travel[prev, seg[0]] + travel[seg[-1], nxt] - travel[prev, nxt]
                rest = np.concatenate([s[:i], s[i + L :]])
                a, b = rest[:-1], rest[1:]
                base = travel[a, b]
                fwd = travel[a, seg[0]] + travel[seg[-1], b] - base
                fwd[i - 1] = np.inf  # back where it was
                bwd = travel[a, seg[-1]] + travel[seg[0], b] - base
                for cost, moved in ((fwd, seg), (bwd, seg[::-1])):
                    k = int(np.argmin(cost))
                    if cost[k] - gain < best_delta:
                        best_delta = float(cost[k] - gain)
                        best_seq = np.concatenate([rest[: k + 1], moved, rest[k + 1 :]])
        if best_seq is None:
            break
        s = best_seq
    return s.tolist()


def improve_route(route: list[int], home: int, travel: np.ndarray) -> list[int]:
    """``route`` reordered by 2-opt and or-opt until neither shortens it (travel must be
    symmetric for 2-opt's reversals; otherwise or-opt alone)."""
    if len(route) < 2:
        return list(route)
    seq = [home, *route, home]
    symmetric = bool(np.allclose(travel, travel.T))
    while True:
        before = float(travel[seq[:-1], seq[1:]].sum())
        if symmetric:
            seq = _two_opt(seq, travel)
        seq = _or_opt(seq, travel)
        if float(travel[seq[:-1], seq[1:]].sum()) >= before - 1e-9:
            break
    return seq[1:-1]


def _exchanges(k: int, j: int, routes, times, travel, service):
    """New times of routes ``k`` and ``j`` after each move of a stop of route ``k`` into
    route ``j`` (``relocate[i, e]``: stop ``i`` inserted before the ``e``-th leg of ``j``)
    and each swap of a stop of ``k`` with one of ``j`` (``swap[i, e]``: with stop ``e``), as
    ``(new_k, new_j)`` array pairs."""
    seq_k = np.array([k, *routes[k], k])
    u, pu, nu = seq_k[1:-1], seq_k[:-2], seq_k[2:]
    removal = travel[pu, u] + travel[u, nu] - travel[pu, nu] + service[u]
    seq_j = np.array([j, *routes[j], j])
    a, b = seq_j[:-1], seq_j[1:]
    insert = travel[u[:, None], a[None, :]] + travel[u[:, None], b[None, :]] - travel[a, b][None, :]
    relocate = (
        np.broadcast_to((times[k] - removal)[:, None], insert.shape),
        times[j] + insert + service[u][:, None],
    )
    v, pv, nv = seq_j[1:-1], seq_j[:-2], seq_j[2:]
    dk = travel[pu[:, None], v[None, :]] + travel[v[None, :], nu[:, None]] - (travel[pu, u] + travel[u, nu])[:, None]
    dj = travel[pv[None, :], u[:, None]] + travel[u[:, None], nv[None, :]] - (travel[pv, v] + travel[v, nv])[None, :]
    gain = service[v][None, :] - service[u][:, None]
    swap = (times[k] + dk + gain, times[j] + dj - gain)
    return relocate, swap


def balance_routes(
    routes: list[list[int]], travel: np.ndarray, service: np.ndarray, *, max_moves: int = 10_000
) -> list[list[int]]:
    """Local search on the makespan of ``routes`` (route ``i`` from and to home ``i``, each
    flown as one sortie), every route kept polished by 2-opt / or-opt. Moves: a stop moved
    to its cheapest place in another route, or swapped with a stop of another route. While
    one lowers the longest route without making the other as long, the best such is made;
    when none does, the move between any two routes that most shortens their sum while
    neither becomes longer than the longest (slack for the next round). Each move lowers
    the makespan, or the number of routes at it, or (at the same longest routes) the total
    time, so the search ends."""
    routes = [improve_route(r, i, travel) for i, r in enumerate(routes)]
    N = len(routes)
    times = np.array([route_time(r, i, travel, service) for i, r in enumerate(routes)])

    def best_of(k: int, j: int, score):
        """The move of a stop of ``k`` with ``j`` minimising ``score(new_k, new_j)``."""
        best = None
        for kind, (new_k, new_j) in zip(("move", "swap"), _exchanges(k, j, routes, times, travel, service)):
            if new_k.size == 0:
                continue
            value = score(new_k, new_j)
            i, e = np.unravel_index(int(np.argmin(value)), value.shape)
            if best is None or value[i, e] < best[0]:
                best = (float(value[i, e]), float(new_k[i, e]), float(new_j[i, e]), (kind, k, j, int(i), int(e)))
        return best

    for _ in range(max_moves):
        k = int(np.argmax(times))
        span = float(times[k])
        move = None
        if routes[k]:
            # Lower the longest route; ties by the pair's sum.
            for j in range(N):
                if j != k:
                    cand = best_of(k, j, lambda nk, nj: np.maximum(nk, nj) + 1e-6 * (nk + nj))
                    if cand is not None and max(cand[1], cand[2]) < span - 1e-6 and (move is None or cand[0] < move[0]):
                        move = cand
        if move is None:
            # Shorten some pair's sum, neither route becoming the longest.
            for k2 in range(N):
                for j in range(N):
                    if j == k2 or not routes[k2]:
                        continue
                    before = times[k2] + times[j]
                    cand = best_of(
                        k2, j, lambda nk, nj: np.where(np.maximum(nk, nj) < span - 1e-6, nk + nj - before, np.inf)
                    )
                    if cand is not None and cand[0] < -1e-6 and (move is None or cand[0] < move[0]):
                        move = cand
        if move is None:
            break
        kind, k, j, i, e = move[3]
        rk, rj = list(routes[k]), list(routes[j])
        stop = rk.pop(i)
        if kind == "move":
            rj.insert(e, stop)
        else:
            rk.insert(i, rj[e])
            rj[e] = stop
        routes[k], routes[j] = improve_route(rk, k, travel), improve_route(rj, j, travel)
        times[k] = route_time(routes[k], k, travel, service)
        times[j] = route_time(routes[j], j, travel, service)
    return routes


def _now() -> float:
    return time.perf_counter()
