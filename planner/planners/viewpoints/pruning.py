"""Travel-aware refinement of the routed viewpoints: drop, replace or merge stops.

The cover chooses poses by hover plus the shortest hop into each (a few tenths of a second
between neighbouring candidates); once routed, a stop costs its detour -- the legs into and
out of it less the leg that skips it, rest to rest, typically 2-5 s. With views that add
up, other poses can often make up for a stop's views: :func:`refine_stops` walks the routes
and, per stop ``v`` (between ``u`` and ``w`` on its route), tries

- *drop*: ``v`` out, the other stops' hovers re-shared;
- *replace*: ``v`` by a candidate pose nearer the leg ``u -> w`` that sees every landmark
  only ``v`` sees among the stops;
- *merge*: ``v`` and ``w`` by one candidate pose that sees what only they see;

and makes the best move that shortens the team's total time (hover plus flight). The hovers
are always the least total hover of the stops kept (the LP of
:func:`planner.planners.viewpoints.setcover.shortest_dwells`, re-solved warm by HiGHS' dual
simplex as columns are fixed to 0 or added), so every landmark of ``rows`` stays at
``C* (1 + margin)`` from the hovers alone. Legs to new poses are straight and checked clear
by the caller's ``clear``. :func:`refined_routing` runs it on a routed plan and rebuilds
what follows from the stops kept (their travel graph, the routes re-balanced on it, the
sorties). Deterministic (no time limits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import sparse

from planner.planners.viewpoints.routing import (
    RoutingResult,
    balance_routes,
    mission_time,
    pair_turn_angles,
    rest_to_rest_time,
    split_sorties,
)
from planner.planners.viewpoints.setcover import shortest_dwells

__all__ = ["RefinedStops", "refine_stops", "refined_routing"]


@dataclass
class RefinedStops:
    """What :func:`refine_stops` did."""

    routes: list[list[int]]
    """Per UAV its poses in flight order (candidate pose indices; homes not listed)."""
    poses: np.ndarray
    """Sorted candidate pose indices of the stops kept."""
    dwell: np.ndarray
    """Hover at each of ``poses``, s."""
    moves: dict[str, int]
    """Moves made, by kind (``drop``, ``replace``, ``merge``)."""
    gain_s: float
    """Team time (hover plus estimated flight) saved, s."""
    solves: int


def refine_stops(
    routes: list[list[int]],
    leg_time: Callable[[int, int], float],
    per: sparse.csr_matrix,
    rows: np.ndarray,
    C_star: float,
    max_hover: float,
    *,
    positions: np.ndarray,
    homes: np.ndarray,
    candidates_per_move: int = 2,
    margin: float = 1e-3,
    min_gain_s: float = 0.05,
    max_passes: int = 3,
    max_solves: int = 150,
) -> RefinedStops | None:
    """Refine ``routes`` (per UAV, candidate pose indices in flight order) as the module
    docstring says.

    ``leg_time(a, b)``: the rest-to-rest time between nodes ``a`` and ``b`` (``a < 0``: home
    ``-1 - a``; else a candidate pose), ``inf`` when the leg is not known clear. ``per: (V,
    M)`` perception of each landmark from every candidate pose (views below the lowest level
    removed); ``positions: (V, 3)`` the poses, ``homes: (N, 3)`` the points the routes start
    from (to rank replacements by their straight detour). Tries at most
    ``candidates_per_move`` new poses per move, ``max_passes`` sweeps over the stops (largest
    detour first), at most ``max_solves`` LPs in all (a deterministic budget). None when the
    first LP does not solve."""

    per = sparse.csr_matrix(per, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    V = per.shape[0]
    R = len(rows)
    sub = sparse.csr_matrix(per[:, rows])  # (V, R)
    sub_c = sparse.csc_matrix(sub)
    target = C_star * (1.0 + margin)
    routes = [[int(v) for v in r] for r in routes]
    stops = np.asarray(sorted({v for r in routes for v in r}), dtype=np.int64)
    first = shortest_dwells(sub[stops], np.arange(R), C_star, max_hover, margin=margin)
    solves = 1
    if first is None:
        return None
    d = np.zeros(V)
    d[stops] = first
    is_open = np.zeros(V, dtype=bool)
    is_open[stops] = True
    contrib = np.asarray(sub.T @ d).ravel()  # (R,) coverage of each row from the hovers
    seen_by = np.asarray((sub[stops] > 0).sum(axis=0)).ravel()  # stops seeing each row
    moves = {"drop": 0, "replace": 0, "merge": 0}
    gain_total = 0.0
    home_xyz = np.asarray(homes, dtype=np.float64)

    def xyz(node: int) -> np.ndarray:
        return home_xyz[-1 - node] if node < 0 else positions[node]

    def rows_of(vs) -> np.ndarray:
        return np.unique(np.concatenate([sub.indices[sub.indptr[v] : sub.indptr[v + 1]] for v in vs]))

    def trial(close: list[int], add: int | None) -> tuple[float, np.ndarray, np.ndarray]:
        """The least hover change with ``close`` shut and ``add`` open, re-sharing only the
        hovers of the open stops that see what they see (the others kept: a restriction of
        the whole LP, so its answer is feasible there and its change no better than the
        whole LP's): ``(change, stops re-shared, their hovers)``; change inf when infeasible."""
        nonlocal solves
        touched = close + ([add] if add is not None else [])
        near = np.unique(sub_c[:, rows_of(touched)].indices)
        free = near[is_open[near] & ~np.isin(near, close)]
        if add is not None:
            free = np.union1d(free, [add])
        if len(free) == 0:
            return np.inf, free, np.zeros(0)
        hit = rows_of(list(free) + close)
        block = sub[free][:, hit]  # (F, H)
        # What the hovers kept bring to those rows.
        rest = (
            contrib[hit] - np.asarray(block.T @ d[free]).ravel() - np.asarray(sub[close][:, hit].T @ d[close]).ravel()
        )
        shares = _least_hover(block, target - rest, max_hover)
        solves += 1
        if shares is None:
            return np.inf, free, np.zeros(0)
        return float(shares.sum() - d[free].sum() - d[close].sum()), free, shares

    def private(vs: list[int]) -> np.ndarray:
        """Rows that only the stops ``vs`` see."""
        mine = np.zeros(R, dtype=np.int64)
        for v in vs:
            mine[sub.indices[sub.indptr[v] : sub.indptr[v + 1]]] += 1
        return np.flatnonzero((mine > 0) & (mine == seen_by))

    def replacements(vs: list[int], u: int, w: int, taken: set[int]) -> list[int]:
        """Candidate poses seeing every row only ``vs`` see, nearest the straight leg u -> w."""
        need = private(vs)
        if len(need):
            block = sub_c[:, need]
            count = np.diff(sparse.csr_matrix(block > 0).indptr)
            pool = np.flatnonzero(count == len(need))
        else:
            pool = np.flatnonzero(np.diff(sub.indptr) > 0)
        pool = np.array([c for c in pool if c not in taken], dtype=np.int64)
        if len(pool) == 0:
            return []
        a, b = xyz(u), xyz(w)
        detour = np.linalg.norm(positions[pool] - a, axis=1) + np.linalg.norm(positions[pool] - b, axis=1)
        return [int(c) for c in pool[np.argsort(detour, kind="stable")[: int(candidates_per_move)]]]

    def position(v: int) -> tuple[int, int]:
        for i, r in enumerate(routes):
            if v in r:
                return i, r.index(v)
        return -1, -1

    def detour_of(v: int) -> float:
        i, k = position(v)
        seq = [-1 - i, *routes[i], -1 - i]
        return leg_time(seq[k], v) + leg_time(v, seq[k + 2]) - leg_time(seq[k], seq[k + 2])

    for _ in range(int(max_passes)):
        improved = False
        # Largest detours first: with a budget of LP solves, the stops most worth moving.
        order = sorted((v for r in routes for v in r), key=lambda v: (-detour_of(v), v))
        for v0 in order:
            if solves >= max_solves:
                break
            i, k = position(v0)
            if i < 0:
                continue  # merged away
            route = routes[i]
            seq = [-1 - i, *route, -1 - i]
            u, v, w = seq[k], seq[k + 1], seq[k + 2]
            x = seq[k + 3] if k + 3 < len(seq) else None
            taken = {s for r in routes for s in r}
            best: tuple[float, str, int | None, list[int], np.ndarray, np.ndarray] | None = None
            old = leg_time(u, v) + leg_time(v, w)
            # Drop v (only when no landmark is left to it alone).
            if len(private([v])) == 0:
                change, free, shares = trial([v], None)
                delta = change + leg_time(u, w) - old
                if delta < -min_gain_s:
                    best = (delta, "drop", None, [v], free, shares)
            # Replace v by a new pose c.
            for c in replacements([v], u, w, taken):
                t_new = leg_time(u, c) + leg_time(c, w)
                if not np.isfinite(t_new) or t_new - old >= -min_gain_s + (best[0] if best else 0.0):
                    continue
                change, free, shares = trial([v], c)
                delta = change + t_new - old
                if delta < -min_gain_s and (best is None or delta < best[0]):
                    best = (delta, "replace", c, [v], free, shares)
            # Merge v and w (both poses) into one new pose c.
            if x is not None and w >= 0:
                old2 = old + leg_time(w, x)
                for c in replacements([v, w], u, x, taken):
                    t_new = leg_time(u, c) + leg_time(c, x)
                    if not np.isfinite(t_new) or t_new - old2 >= -min_gain_s + (best[0] if best else 0.0):
                        continue
                    change, free, shares = trial([v, w], c)
                    delta = change + t_new - old2
                    if delta < -min_gain_s and (best is None or delta < best[0]):
                        best = (delta, "merge", c, [v, w], free, shares)
            if best is None:
                continue
            delta, kind, new_pose, closed, free, shares = best
            moved = np.union1d(free, closed).astype(np.int64)
            contrib -= np.asarray(sub[moved].T @ d[moved]).ravel()
            for c in closed:
                is_open[c] = False
                seen_by[sub.indices[sub.indptr[c] : sub.indptr[c + 1]]] -= 1
                d[c] = 0.0
            if new_pose is not None:
                is_open[new_pose] = True
                seen_by[sub.indices[sub.indptr[new_pose] : sub.indptr[new_pose + 1]]] += 1
            d[free] = shares
            contrib += np.asarray(sub[moved].T @ d[moved]).ravel()
            routes[i] = route[:k] + ([] if new_pose is None else [new_pose]) + route[k + len(closed) :]
            gain_total -= delta
            moves[kind] += 1
            improved = True
        if not improved or solves >= max_solves:
            break
    kept = np.asarray(sorted({v for r in routes for v in r}), dtype=np.int64)
    dwell = np.clip(d[kept], 0.0, float(max_hover))
    # The whole LP over the stops kept: the local re-shares may leave some hover to gain.
    whole = shortest_dwells(sub[kept], np.arange(R), C_star, max_hover, margin=margin) if sum(moves.values()) else None
    solves += whole is not None
    if whole is not None and whole.sum() < dwell.sum():
        dwell = whole
    check = sparse.csr_matrix(sub[kept].T)  # (R, K)
    # Hovers the solver left at a few microseconds: no stop worth flying to (as in
    # shortest_dwells), dropped where the rows still hold without them.
    trimmed = np.where(dwell > 1e-6 * max_hover, dwell, 0.0)
    if (check @ trimmed >= C_star).all():
        dwell = trimmed
    if not (check @ dwell >= C_star).all():
        return None
    live = dwell > 0
    gone = set(kept[~live].tolist())
    routes = [[v for v in r if v not in gone] for r in routes]
    return RefinedStops(
        routes=routes, poses=kept[live], dwell=dwell[live], moves=moves, gain_s=gain_total, solves=solves
    )


def _least_hover(block: sparse.csr_matrix, need: np.ndarray, max_hover: float) -> np.ndarray | None:
    """``(F,)`` least total hover ``d`` in ``[0, max_hover]`` with ``block.T @ d >= need``
    (``block: (F, H)``), by HiGHS' dual simplex; None when infeasible."""
    from scipy.optimize import linprog  # HiGHS through scipy: small LPs, little set-up

    active = need > 0
    F = block.shape[0]
    if not active.any():
        return np.zeros(F)
    A = sparse.csr_matrix(block[:, np.flatnonzero(active)].T)  # (H', F)
    res = linprog(np.ones(F), A_ub=-A, b_ub=-need[active], bounds=(0.0, float(max_hover)), method="highs-ds")
    if res.status != 0:
        return None
    d = np.clip(res.x, 0.0, float(max_hover))
    return d if (A @ d >= need[active] - 1e-9 * max(1.0, float(need.max()))).all() else None


def refined_routing(
    routing, graph, graph_of, poses, counted, need, C_star, max_hover, cands, roadmap, vehicle, config, cover
):
    """:func:`refine_stops` on the routes, then the travel graph of the stops kept and the
    routes re-balanced on it: ``(routing, poses, dwell, graph)``, or None when the
    refinement made no move or failed."""
    N = len(graph.ground)
    stop_of = {int(c): N + k for k, c in enumerate(poses)}
    lift = graph.points[:N]
    climb = rest_to_rest_time(lift[:, 2] - graph.ground[:, 2], vehicle.v_max, vehicle.a_max)
    home_dirs = graph.dirs[:N]
    cache: dict[tuple[int, int], float] = {}

    def where(node: int) -> tuple[np.ndarray, np.ndarray]:
        return (lift[-1 - node], home_dirs[-1 - node]) if node < 0 else (cands.p[node], cands.n[node])

    def leg_time(a: int, b: int) -> float:
        if a == b:
            return 0.0
        sa = -1 - a if a < 0 else stop_of.get(a)
        sb = -1 - b if b < 0 else stop_of.get(b)
        if sa is not None and sb is not None:
            return float(graph.time[sa, sb])
        key = (min(a, b), max(a, b))
        if key not in cache:
            (pa, na), (pb, nb) = where(a), where(b)
            clear = not roadmap.surface.segments_cross(pa[None], pb[None])[0] and bool(
                roadmap.segments_clear(pa[None], pb[None])[0]
            )
            t = max(
                float(rest_to_rest_time(np.linalg.norm(pa - pb), vehicle.v_max, vehicle.a_max)),
                float(pair_turn_angles(na[None], nb[None])[0]) / vehicle.omega_max,
            )
            t += sum(float(climb[-1 - n]) for n in (a, b) if n < 0)
            cache[key] = t if clear else np.inf
        return cache[key]

    routes = [[int(poses[v - N]) for v in r] for r in routing.routes]
    refined = refine_stops(
        routes,
        leg_time,
        counted,
        np.flatnonzero(need > 0),
        C_star,
        max_hover,
        positions=cands.p,
        homes=lift,
    )
    if refined is None or not sum(refined.moves.values()):
        return None
    cover.update(refined_moves=refined.moves, refined_gain_s=refined.gain_s, refine_solves=refined.solves)
    new_poses, new_dwell = refined.poses, refined.dwell
    new_graph = graph_of(new_poses)
    index = {int(c): N + k for k, c in enumerate(new_poses)}
    service = np.concatenate([np.zeros(N), new_dwell])
    routes = balance_routes([[index[c] for c in r] for r in refined.routes], new_graph.time, service)
    sorties = [split_sorties(r, i, new_graph.time, service, config.max_sortie_time_s) for i, r in enumerate(routes)]
    times = np.array(
        [mission_time(s, i, new_graph.time, service, config.sortie_turnaround_s) for i, s in enumerate(sorties)]
    )
    cover["refined_planned_makespan_s"] = float(times.max())
    cover["unrefined_planned_makespan_s"] = float(routing.makespan)
    refined_routing = RoutingResult(
        routes=routes,
        sorties=sorties,
        times=times,
        makespan=float(times.max()),
        solves=routing.solves,
        wall_time_s=routing.wall_time_s,
        solver_makespan=routing.solver_makespan,
        iterations=routing.iterations,
        time_stopped=routing.time_stopped,
    )
    return refined_routing, new_poses, new_dwell, new_graph
