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
- :func:`lp_bound` -- the LP relaxation with HiGHS: a lower bound on every cover's cost.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass

import numpy as np
from scipy import sparse

_IPM_TOL = 1e-8
"""Relative optimality tolerance of the interior point LP."""

__all__ = ["CoverResult", "greedy_cover", "exact_cover", "lp_bound", "harmonic", "cover_counts"]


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
    h.passModel(lp)
    return h


def lp_bound(A, cost, need, *, time_limit_s: float | None = None) -> float:
    """Optimal value of the LP relaxation (0 <= x <= 1): a lower bound on every cover.

    Solved by HiGHS' interior point method (large covering LPs are far faster that way than
    with simplex), simplex when IPM does not certify optimality; the value is lowered by the
    relative optimality tolerance so it stays a bound. Raises RuntimeError when HiGHS does not reach
    optimality (e.g. ``time_limit_s``)."""
    import highspy

    A, cost, need = _check(A, cost, need)
    if not (need > 0).any():
        return 0.0
    status = None
    for solver in ("ipm", "simplex"):
        # IPM first (fast on large covering LPs); simplex when it does not certify optimality.
        h = _highs_model(A, cost, need, integer=False)
        h.setOptionValue("solver", solver)
        h.setOptionValue("ipm_optimality_tolerance", _IPM_TOL)
        if time_limit_s is not None:
            h.setOptionValue("time_limit", float(time_limit_s))
        h.run()
        status = h.getModelStatus()
        if status == highspy.HighsModelStatus.kOptimal:
            break
    if status != highspy.HighsModelStatus.kOptimal:
        raise RuntimeError(f"set cover LP: HiGHS ended with {h.modelStatusToString(status)}")
    return float(h.getInfo().objective_function_value) * (1.0 - 10 * _IPM_TOL)


def exact_cover(A, cost, need, *, time_limit_s: float = 10.0) -> CoverResult:
    """0/1 ILP optimum with HiGHS within ``time_limit_s`` (else the incumbent, flagged not
    optimal, with HiGHS' dual bound)."""
    import highspy

    t0 = time.perf_counter()
    A, cost, need = _check(A, cost, need)
    if not (need > 0).any():
        return CoverResult(np.zeros(0, dtype=np.int64), 0.0, 0.0, True, 0.0)
    h = _highs_model(A, cost, need, integer=True)
    h.setOptionValue("time_limit", float(time_limit_s))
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
        selected=sel, cost=float(cost[sel].sum()), bound=bound, optimal=optimal, wall_time_s=time.perf_counter() - t0
    )
