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
by the caller's ``clear``; the caller rebuilds the travel graph and re-balances the routes.
Deterministic (no time limits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import sparse

__all__ = ["RefinedStops", "refine_stops"]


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
    candidates_per_move: int = 3,
    margin: float = 1e-3,
    min_gain_s: float = 0.05,
    max_passes: int = 3,
) -> RefinedStops | None:
    """Refine ``routes`` (per UAV, candidate pose indices in flight order) as the module
    docstring says.

    ``leg_time(a, b)``: the rest-to-rest time between nodes ``a`` and ``b`` (``a < 0``: home
    ``-1 - a``; else a candidate pose), ``inf`` when the leg is not known clear. ``per: (V,
    M)`` perception of each landmark from every candidate pose (views below the lowest level
    removed); ``positions: (V, 3)`` the poses, ``homes: (N, 3)`` the points the routes start
    from (to rank replacements by their straight detour). Tries at most
    ``candidates_per_move`` new poses per move, ``max_passes`` sweeps over the stops. None
    when the first LP does not solve."""
    import highspy  # optional solver dependency, as in setcover

    per = sparse.csr_matrix(per, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    V, M = per.shape
    R = len(rows)
    rowpos = np.full(M, -1, dtype=np.int64)
    rowpos[rows] = np.arange(R)
    sub = sparse.csr_matrix(per[:, rows])  # (V, R)
    sub_c = sparse.csc_matrix(sub)
    target = C_star * (1.0 + margin)
    routes = [[int(v) for v in r] for r in routes]
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("solver", "simplex")
    h.setOptionValue("random_seed", 0)
    h.addRows(
        R,
        np.full(R, target),
        np.full(R, highspy.kHighsInf),
        0,
        np.zeros(0, np.int32),
        np.zeros(0, np.int32),
        np.zeros(0),
    )
    col_of: dict[int, int] = {}

    def column(c: int) -> int:
        if c not in col_of:
            lo, hi = sub.indptr[c], sub.indptr[c + 1]
            h.addCol(1.0, 0.0, 0.0, hi - lo, sub.indices[lo:hi].astype(np.int32), sub.data[lo:hi])
            col_of[c] = len(col_of)
        return col_of[c]

    def set_open(c: int, is_open: bool) -> None:
        h.changeColBounds(column(c), 0.0, float(max_hover) if is_open else 0.0)

    stops = sorted({v for r in routes for v in r})
    for c in stops:
        set_open(c, True)
    h.run()
    solves = 1
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    hover = float(h.getInfo().objective_function_value)
    seen_by = np.asarray((sub[stops] > 0).sum(axis=0)).ravel()  # stops seeing each row
    moves = {"drop": 0, "replace": 0, "merge": 0}
    gain_total = 0.0
    home_xyz = np.asarray(homes, dtype=np.float64)

    def xyz(node: int) -> np.ndarray:
        return home_xyz[-1 - node] if node < 0 else positions[node]

    def trial(close: list[int], add: int | None) -> float:
        """Least hover with ``close`` shut and ``add`` open (inf: infeasible); restored after."""
        nonlocal solves
        for c in close:
            set_open(c, False)
        if add is not None:
            set_open(add, True)
        h.run()
        solves += 1
        ok = h.getModelStatus() == highspy.HighsModelStatus.kOptimal
        value = float(h.getInfo().objective_function_value) if ok else np.inf
        if add is not None:
            set_open(add, False)
        for c in close:
            set_open(c, True)
        return value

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

    for _ in range(int(max_passes)):
        improved = False
        for i in range(len(routes)):
            k = 0
            while k < len(routes[i]):
                route = routes[i]
                seq = [-1 - i, *route, -1 - i]
                u, v, w = seq[k], seq[k + 1], seq[k + 2]
                x = seq[k + 3] if k + 3 < len(seq) else None
                taken = {s for r in routes for s in r}
                best: tuple[float, str, int | None, float] | None = None
                old = leg_time(u, v) + leg_time(v, w)
                # Drop v.
                value = trial([v], None)
                delta = value - hover + leg_time(u, w) - old
                if delta < -min_gain_s:
                    best = (delta, "drop", None, value)
                # Replace v by a new pose c.
                for c in replacements([v], u, w, taken):
                    t_new = leg_time(u, c) + leg_time(c, w)
                    if not np.isfinite(t_new) or t_new - old >= -min_gain_s + (best[0] if best else 0.0):
                        continue
                    value = trial([v], c)
                    delta = value - hover + t_new - old
                    if delta < -min_gain_s and (best is None or delta < best[0]):
                        best = (delta, "replace", c, value)
                # Merge v and w (both poses) into one new pose c.
                if x is not None and w >= 0:
                    old2 = old + leg_time(w, x)
                    for c in replacements([v, w], u, x, taken):
                        t_new = leg_time(u, c) + leg_time(c, x)
                        if not np.isfinite(t_new):
                            continue
                        value = trial([v, w], c)
                        delta = value - hover + t_new - old2
                        if delta < -min_gain_s and (best is None or delta < best[0]):
                            best = (delta, "merge", c, value)
                if best is None:
                    k += 1
                    continue
                delta, kind, new_pose, value = best
                closed = [v] if kind != "merge" else [v, w]
                for s in closed:
                    set_open(s, False)
                    seen_by[sub.indices[sub.indptr[s] : sub.indptr[s + 1]]] -= 1
                replaced = [] if new_pose is None else [new_pose]
                if new_pose is not None:
                    set_open(new_pose, True)
                    seen_by[sub.indices[sub.indptr[new_pose] : sub.indptr[new_pose + 1]]] += 1
                routes[i] = route[:k] + replaced + route[k + len(closed) :]
                hover = value
                gain_total -= delta
                moves[kind] += 1
                improved = True
                if kind == "drop":
                    continue  # the stop now at k is a new one
                k += 1
        if not improved:
            break
    h.run()
    solves += 1
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    x_all = np.asarray(h.getSolution().col_value, dtype=np.float64)
    kept = np.asarray(sorted({v for r in routes for v in r}), dtype=np.int64)
    dwell = np.clip(np.array([x_all[col_of[c]] for c in kept]), 0.0, float(max_hover))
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
