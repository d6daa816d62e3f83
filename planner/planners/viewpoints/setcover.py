"""Weighted set (multi)cover: choose viewpoints of least total cost that see every
reachable landmark at least ``need`` times.

``A: (V, M)`` sparse bool (candidate v sees landmark j), ``cost: (V,) > 0``, ``need:
(M,)`` int (0 for a landmark nobody can see enough: it is not asked for).

- :func:`greedy_cover` -- the classic greedy (best cost per newly served demand), with lazy
  evaluation: gains only shrink, so a heap of stale ratios is re-checked only at its top.
  Its cost is at most ``H(d) = 1 + 1/2 + ... + 1/d`` times the LP optimum, ``d`` the largest
  number of landmarks one candidate serves (Chvatal 1979; Dobson 1982 for multicover);
- :func:`exact_cover` -- the 0/1 ILP with HiGHS (``highspy``), with a time limit; reports
  the optimum (or the incumbent and the dual bound on time-out);
- :func:`lp_relaxation` / :func:`lp_bound` -- the LP relaxation with HiGHS by warm-started
  row generation: a certified lower bound on every cover's cost, and a fractional solution
  that :func:`lp_rounding` turns into a cover and whose support bounds the ILP on large instances;
- :func:`shortest_dwells` -- once the poses are chosen, the least total hover that brings
  every landmark to C* with the poses' views *added up* (coverage is cumulative: two views
  of a landmark each at half of C* complete it, which the cover's one-option-per-landmark
  costing does not count).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

__all__ = [
    "CoverResult",
    "LPRelaxation",
    "greedy_cover",
    "exact_cover",
    "lp_relaxation",
    "lp_bound",
    "lp_rounding",
    "harmonic",
    "cover_counts",
    "shortest_dwells",
]


@dataclass
class CoverResult:
    """A cover and how good it is."""

    selected: np.ndarray
    """Indices of the chosen candidates."""
    cost: float
    """Total cost of the chosen candidates."""
    bound: float
    """A lower bound on the optimal cost (the LP value, the ILP's dual bound, or 0)."""
    optimal: bool
    """The cover is proven optimal."""
    wall_time_s: float
    status: str = ""
    """How the solver ended (HiGHS' model status), e.g. ``Optimal``, ``Time limit reached``."""
    nodes: int = 0
    """Branch-and-bound nodes the ILP explored."""


def harmonic(d: int) -> float:
    """``H(d) = sum_{k=1..d} 1/k`` (0 for d = 0)."""
    return float(np.sum(1.0 / np.arange(1, d + 1))) if d > 0 else 0.0


def cover_counts(A: sparse.csr_matrix, selected: np.ndarray) -> np.ndarray:
    """``(M,)`` how many of the ``selected`` candidates see each landmark."""
    if len(selected) == 0:
        return np.zeros(A.shape[1], dtype=np.int64)
    return np.asarray(A[np.asarray(selected)].sum(axis=0)).ravel().astype(np.int64)


def _check(A, cost, need):
    A = sparse.csr_matrix(A, dtype=bool)
    cost = np.asarray(cost, dtype=np.float64)
    need = np.asarray(need, dtype=np.int64)
    if cost.shape != (A.shape[0],) or need.shape != (A.shape[1],):
        raise ValueError("set cover: cost must be (V,), need (M,) for A (V, M)")
    if (cost <= 0).any():
        raise ValueError("set cover: costs must be > 0")
    have = np.asarray(A.sum(axis=0)).ravel()
    if (need > have).any():
        j = int(np.flatnonzero(need > have)[0])
        raise ValueError(f"set cover: landmark {j} needs {need[j]} views but only {have[j]} candidates see it")
    return A, cost, need


def greedy_cover(A, cost, need) -> CoverResult:
    """Lazy greedy weighted multicover (see the module docstring)."""
    t0 = time.perf_counter()
    A, cost, need = _check(A, cost, need)
    remaining = need.copy()
    indptr, indices = A.indptr, A.indices
    gain0 = np.add.reduceat(
        np.concatenate([(remaining[indices] > 0).astype(np.int64), [0]]), np.minimum(indptr[:-1], len(indices))
    )[: A.shape[0]]
    gain0[np.diff(indptr) == 0] = 0
    heap = [(cost[v] / g, v) for v, g in enumerate(gain0) if g > 0]
    heapq.heapify(heap)
    selected = []
    left = int(remaining.sum())
    while left > 0 and heap:
        ratio, v = heapq.heappop(heap)
        cols = indices[indptr[v] : indptr[v + 1]]
        gain = int(np.count_nonzero(remaining[cols] > 0))
        if gain == 0:
            continue
        fresh = cost[v] / gain
        if heap and fresh > heap[0][0] + 1e-12:
            heapq.heappush(heap, (fresh, v))  # stale: re-queue with its true ratio
            continue
        selected.append(v)
        served = cols[remaining[cols] > 0]
        remaining[served] -= 1
        left -= len(served)
    sel = np.asarray(sorted(selected), dtype=np.int64)
    return CoverResult(
        selected=sel, cost=float(cost[sel].sum()), bound=0.0, optimal=False, wall_time_s=time.perf_counter() - t0
    )


def _highs_model(A, cost, need, integer: bool):
    import highspy

    rows = np.flatnonzero(need > 0)
    V = A.shape[0]
    lp = highspy.HighsLp()
    lp.num_col_ = V
    lp.num_row_ = len(rows)
    lp.col_cost_ = cost.astype(np.float64)
    lp.col_lower_ = np.zeros(V)
    lp.col_upper_ = np.ones(V)
    lp.row_lower_ = need[rows].astype(np.float64)
    lp.row_upper_ = np.full(len(rows), highspy.kHighsInf)
    # Constraint matrix (landmark rows x candidate columns), column-wise: column v lists
    # the landmarks candidate v sees.
    csc = sparse.csc_matrix(sparse.csr_matrix(A[:, rows], dtype=np.float64).T)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = csc.indptr.astype(np.int32)
    lp.a_matrix_.index_ = csc.indices.astype(np.int32)
    lp.a_matrix_.value_ = csc.data
    lp.a_matrix_.num_col_ = V
    lp.a_matrix_.num_row_ = len(rows)
    if integer:
        lp.integrality_ = [highspy.HighsVarType.kInteger] * V
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("random_seed", 0)  # HiGHS' default, fixed: the MIP's search is seeded
    h.passModel(lp)
    return h


@dataclass
class LPRelaxation:
    """The set cover's LP relaxation (0 <= x <= 1) as far as it was solved."""

    value: float
    """A certified lower bound on every cover's cost: the dual bound of the last LP round
    (see :func:`lp_relaxation`); the LP optimum itself when ``exact``."""
    x: np.ndarray
    """``(V,)`` the last round's fractional solution (it may leave late rows uncovered)."""
    exact: bool
    """Every landmark's row holds at ``x``: the last round is the whole LP."""
    rows: int
    """Landmark rows in the last round's LP."""
    rounds: int
    active: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Indices of those landmark rows (every cover meets them: a relaxation holding only
    them is still a relaxation)."""
    duals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``(M,)`` the row duals of the round with the best bound (0 on rows not held)."""
    stopped_by: str = "optimal"
    """What ended row generation: ``"optimal"`` (the whole LP), ``"stall"``, ``"rounds"``,
    ``"iterations"`` (a round's simplex iteration limit) or ``"time"`` (the wall-clock cap: only
    then does the value depend on the machine's speed and load)."""


_FIRST_ROWS = 2000
"""Row generation starts from all rows up to this many, else a seeded sample of this many (or 5 %)."""


def _dual_bound(L: sparse.csr_matrix, cost: np.ndarray, need: np.ndarray, y: np.ndarray) -> float:
    """``need . y - sum_v max(0, (A y)_v - cost_v)`` for row duals ``y >= 0``: a lower bound on
    ``cost . x`` for every ``x`` in [0, 1]^V with ``A^T x >= need`` (weak duality with the upper
    bounds), whatever rows ``y`` came from and whatever the solver's tolerances."""
    excess = np.maximum(L.T @ y - cost, 0.0)
    return float(need @ y - excess.sum())


def run_within(h, t0: float, time_limit_s: float | None) -> bool:
    """Run HiGHS model ``h`` with what is left of ``time_limit_s`` since ``t0``
    (``time.perf_counter()``); False (not run) when nothing is left."""
    if time_limit_s is not None:
        left = time_limit_s - (time.perf_counter() - t0)
        if left <= 0:
            return False
        h.setOptionValue("time_limit", float(left))
    h.run()
    return True


def lp_relaxation(
    A,
    cost,
    need,
    *,
    time_limit_s: float | None = None,
    max_rounds: int | None = None,
    stall: float = 0.0,
    seed: int = 0,
) -> LPRelaxation:
    """The LP relaxation by row generation with HiGHS' dual simplex, warm-started.

    The first round holds a seeded sample of the landmark rows (all of them on small
    instances); each later round adds the uncovered rows the last solution misses most (half
    of them, at least 500) to the same model, whose basis stays dual feasible, so the dual
    simplex resumes instead of solving afresh -- on the turbine at 20k landmarks (18.5k options,
    2.4M nonzeros) the whole LP in ~11 s CPU against ~37 s for one interior-point or simplex
    solve. Every round's dual bound (:func:`_dual_bound`) is a bound on the full LP, so a
    time limit (or ``max_rounds``, or a round that raised the bound by less than the fraction
    ``stall``) leaves a weaker but valid value; RuntimeError when not even the first round
    solves within ``time_limit_s``."""
    import highspy

    t0 = time.perf_counter()
    A, cost, need = _check(A, cost, need)
    V = A.shape[0]
    rows = np.flatnonzero(need > 0)
    if len(rows) == 0:
        return LPRelaxation(0.0, np.zeros(V), True, 0, 0)
    L = sparse.csr_matrix(A.T, dtype=np.float64)  # (M, V): landmark rows
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)  # as every HiGHS model here: its scheduler is process-wide
    h.setOptionValue("solver", "simplex")
    h.addCols(V, cost, np.zeros(V), np.ones(V), 0, np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0))
    added: list[np.ndarray] = []

    def add(batch: np.ndarray) -> None:
        block = L[batch]
        h.addRows(
            len(batch),
            need[batch].astype(np.float64),
            np.full(len(batch), highspy.kHighsInf),
            block.nnz,
            block.indptr[:-1].astype(np.int32),
            block.indices.astype(np.int32),
            block.data,
        )
        added.append(batch)

    if len(rows) <= _FIRST_ROWS:
        first = rows
    else:
        rng = np.random.default_rng(seed)
        first = np.sort(rng.choice(rows, max(_FIRST_ROWS, len(rows) // 20), replace=False))
    active = np.zeros(A.shape[1], dtype=bool)
    active[first] = True
    add(first)
    best, x, exact, rounds = -np.inf, np.zeros(V), False, 0
    duals = np.zeros(A.shape[1])
    stopped_by = "time"
    while True:
        if not run_within(h, t0, time_limit_s):
            break
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            if rounds == 0:
                raise RuntimeError(f"set cover LP: HiGHS ended with {h.modelStatusToString(h.getModelStatus())}")
            stopped_by = "time" if h.getModelStatus() == highspy.HighsModelStatus.kTimeLimit else "iterations"
            break
        rounds += 1
        solution = h.getSolution()
        x = np.clip(np.asarray(solution.col_value), 0.0, 1.0)
        y = np.zeros(A.shape[1])
        y[np.concatenate(added)] = np.maximum(np.asarray(solution.row_dual), 0.0)
        bound = _dual_bound(L, cost, need, y)
        if bound > best:
            duals = y
        previous, best = best, max(best, bound)
        shortfall = need - L @ x
        missed = np.flatnonzero((shortfall > 1e-7) & ~active)
        if len(missed) == 0:
            exact, stopped_by = True, "optimal"
            break
        if max_rounds is not None and rounds >= max_rounds:
            stopped_by = "rounds"
            break
        if stall > 0 and best - previous < stall * best:
            stopped_by = "stall"
            break
        worst = np.sort(missed[np.argsort(-shortfall[missed], kind="stable")][: max(500, len(missed) // 2)])
        active[worst] = True
        add(worst)
    return LPRelaxation(
        max(best, 0.0), x, exact, int(active.sum()), rounds, np.flatnonzero(active), duals, stopped_by=stopped_by
    )


def lp_bound(A, cost, need, *, time_limit_s: float | None = None) -> float:
    """A certified lower bound on every cover's cost: :func:`lp_relaxation`'s value."""
    return lp_relaxation(A, cost, need, time_limit_s=time_limit_s).value


def lp_rounding(A, cost, need, x: np.ndarray) -> np.ndarray:
    """A cover from a fractional ``x``: candidates in decreasing ``x`` (cheaper first on ties)
    while they serve a landmark still short of its need (the caller prunes what became
    redundant). ``(k,)`` sorted indices."""
    A, cost, need = _check(A, cost, need)
    remaining = need.copy()
    chosen = []
    for v in np.lexsort((cost, -np.asarray(x))):
        if not remaining.any():
            break
        cols = A.indices[A.indptr[v] : A.indptr[v + 1]]
        short = cols[remaining[cols] > 0]
        if len(short):
            chosen.append(v)
            remaining[short] -= 1
    return np.asarray(sorted(chosen), dtype=np.int64)


def exact_cover(
    A,
    cost,
    need,
    *,
    time_limit_s: float = 10.0,
    max_nodes: int | None = None,
    start: np.ndarray | None = None,
) -> CoverResult:
    """0/1 ILP optimum with HiGHS within ``max_nodes`` branch-and-bound nodes and
    ``time_limit_s`` (else the incumbent, flagged not optimal, with HiGHS' dual bound; the
    node limit is deterministic, the time limit is not). ``start``, a cover, is handed to
    HiGHS as its first incumbent, so the answer is never worse than it."""
    import highspy

    t0 = time.perf_counter()
    A, cost, need = _check(A, cost, need)
    if not (need > 0).any():
        return CoverResult(np.zeros(0, dtype=np.int64), 0.0, 0.0, True, 0.0)
    h = _highs_model(A, cost, need, integer=True)
    h.setOptionValue("time_limit", float(time_limit_s))
    if max_nodes is not None:
        h.setOptionValue("mip_max_nodes", int(max_nodes))
    if start is not None:
        incumbent = highspy.HighsSolution()
        values = np.zeros(A.shape[0])
        values[np.asarray(start, dtype=np.int64)] = 1.0
        incumbent.col_value = values.tolist()
        incumbent.value_valid = True
        h.setSolution(incumbent)
    h.setOptionValue("mip_rel_gap", 1e-9)
    h.run()
    status = h.getModelStatus()
    x = np.asarray(h.getSolution().col_value)
    if len(x) != A.shape[0] or not np.isfinite(x).all():
        raise RuntimeError(f"set cover ILP: no solution ({h.modelStatusToString(status)})")
    sel = np.flatnonzero(x > 0.5)
    if not np.all(cover_counts(A, sel) >= need):
        # Time limit before any incumbent: HiGHS hands back a non-solution.
        raise RuntimeError(f"set cover ILP: no cover found ({h.modelStatusToString(status)})")
    info = h.getInfo()
    optimal = status == highspy.HighsModelStatus.kOptimal
    bound = float(cost[sel].sum()) if optimal else float(info.mip_dual_bound)
    return CoverResult(
        selected=sel,
        cost=float(cost[sel].sum()),
        bound=bound,
        optimal=optimal,
        wall_time_s=time.perf_counter() - t0,
        status=h.modelStatusToString(status),
        nodes=int(info.mip_node_count),
    )


def shortest_dwells(
    per: sparse.csr_matrix, rows: np.ndarray, C_star: float, max_hover: float, *, margin: float = 1e-3
) -> np.ndarray | None:
    """``(K,)`` hover per pose minimising their sum with ``per: (K, M)`` (perception of each
    landmark from each pose) adding up to ``C* (1 + margin)`` on every landmark of ``rows``,
    each hover in ``[0, max_hover]`` (an LP, HiGHS' dual simplex). The margin keeps a
    landmark completed exactly at the LP's optimum completed under the solver's tolerances and
    an independent re-evaluation of the perception. None when the LP does not solve or its
    answer misses a row (the caller keeps the hovers it had)."""
    import highspy  # optional solver dependency, as in the rest of this module

    per = sparse.csr_matrix(per, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    K = per.shape[0]
    if K == 0 or len(rows) == 0:
        return np.zeros(K)
    L = sparse.csr_matrix(per[:, rows].T)  # (R, K): landmark rows
    target = C_star * (1.0 + margin)
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("solver", "simplex")
    h.addCols(
        K,
        np.ones(K),
        np.zeros(K),
        np.full(K, float(max_hover)),
        0,
        np.zeros(0, np.int32),
        np.zeros(0, np.int32),
        np.zeros(0),
    )
    h.addRows(
        len(rows),
        np.full(len(rows), target),
        np.full(len(rows), highspy.kHighsInf),
        L.nnz,
        L.indptr[:-1].astype(np.int32),
        L.indices.astype(np.int32),
        L.data,
    )
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    d = np.clip(np.asarray(h.getSolution().col_value, dtype=np.float64), 0.0, float(max_hover))
    # Hovers the solver left at a few microseconds are no stop worth flying to: dropped,
    # and kept only if the rows still hold without them.
    trimmed = np.where(d > 1e-6 * max_hover, d, 0.0)
    for candidate in (trimmed, d):
        if (L @ candidate >= C_star).all():
            return candidate
    return None
