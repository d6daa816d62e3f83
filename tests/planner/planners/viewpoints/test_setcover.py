"""Set cover: LP <= ILP <= greedy <= H(d) LP on random instances; every cover is a cover."""

import numpy as np
import pytest
from scipy import sparse

from planner.planners.viewpoints.setcover import (
    _dual_bound,
    cover_counts,
    exact_cover,
    greedy_cover,
    harmonic,
    lp_bound,
    lp_relaxation,
    lp_rounding,
)


def _instance(seed: int, V: int = 70, M: int = 220, density: float = 0.05):
    rng = np.random.default_rng(seed)
    A = sparse.csr_matrix(rng.random((V, M)) < density)
    cost = rng.uniform(0.5, 4.0, V)
    return A, cost


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("overlap", [1, 2])
def test_lp_ilp_greedy_order_and_log_guarantee(seed, overlap):
    A, cost = _instance(seed)
    have = np.asarray(A.sum(axis=0)).ravel()
    need = np.minimum(have, overlap).astype(int)
    greedy = greedy_cover(A, cost, need)
    exact = exact_cover(A, cost, need, time_limit_s=30)
    lp = lp_bound(A, cost, need)
    assert exact.optimal
    # Both are covers (counted here from the matrix, not by the solvers).
    for sel in (greedy.selected, exact.selected):
        assert np.all(np.asarray(A[sel].sum(axis=0)).ravel() >= need)
        assert len(set(sel.tolist())) == len(sel)
    assert greedy.cost == pytest.approx(cost[greedy.selected].sum())
    d = int(np.diff(A.indptr).max())
    assert lp <= exact.cost + 1e-6
    assert exact.cost <= greedy.cost + 1e-9
    assert greedy.cost <= harmonic(d) * lp + 1e-6


def test_greedy_takes_the_cheap_big_set_and_lazy_updates_are_right():
    # Landmarks 0..5; set 0 covers all (cost 3), sets 1..6 cover one each (cost 1).
    rows = [[0, 1, 2, 3, 4, 5]] + [[j] for j in range(6)]
    A = sparse.lil_matrix((7, 6), dtype=bool)
    for v, cols in enumerate(rows):
        A[v, cols] = True
    cost = np.array([3.0] + [1.0] * 6)
    need = np.ones(6, dtype=int)
    g = greedy_cover(A.tocsr(), cost, need)
    assert g.selected.tolist() == [0]
    # Demand 2 everywhere: the big set plus all singles.
    g2 = greedy_cover(A.tocsr(), cost, np.full(6, 2))
    assert sorted(g2.selected.tolist()) == list(range(7))
    assert (cover_counts(A.tocsr(), g2.selected) >= 2).all()


def test_unservable_demand_and_bad_costs_are_refused():
    A = sparse.csr_matrix(np.array([[1, 0], [1, 0]], dtype=bool))
    with pytest.raises(ValueError, match="landmark 1"):
        greedy_cover(A, np.ones(2), np.array([1, 1]))
    with pytest.raises(ValueError, match="costs"):
        exact_cover(A, np.array([1.0, 0.0]), np.array([1, 0]))
    assert lp_bound(A, np.ones(2), np.array([0, 0])) == 0.0


def test_ilp_time_out_without_a_cover_is_an_error_not_an_empty_cover():
    A, cost = _instance(3, V=400, M=1500, density=0.01)
    need = (np.asarray(A.sum(axis=0)).ravel() > 0).astype(int)
    try:
        res = exact_cover(A, cost, need, time_limit_s=0.1)
    except RuntimeError as exc:
        assert "no cover" in str(exc)
    else:
        assert np.all(cover_counts(A, res.selected) >= need)


def _lp_by_scipy(A, cost, need) -> float:
    """The LP relaxation solved whole by scipy (an independent solve of the same LP)."""
    from scipy.optimize import linprog

    rows = np.flatnonzero(need > 0)
    res = linprog(
        cost,
        A_ub=-sparse.csr_matrix(A.T[rows], dtype=float),
        b_ub=-need[rows].astype(float),
        bounds=(0, 1),
        method="highs",
    )
    assert res.status == 0
    return float(res.fun)


@pytest.mark.parametrize("overlap", [1, 2])
def test_row_generation_reaches_the_whole_lp_and_every_round_is_a_bound(overlap):
    # More landmark rows than the first round holds, so rows are generated.
    A, cost = _instance(11, V=400, M=6000, density=0.01)
    have = np.asarray(A.sum(axis=0)).ravel()
    need = np.minimum(have, overlap).astype(int)
    whole = _lp_by_scipy(A, cost, need)
    relaxation = lp_relaxation(A, cost, need)
    assert relaxation.exact and relaxation.rounds > 1 and relaxation.rows < int((need > 0).sum())
    assert relaxation.value == pytest.approx(whole, rel=1e-6)
    assert relaxation.value <= whole + 1e-6
    # Its fractional solution is feasible for every row, rows never added included.
    assert np.all(A.T @ relaxation.x >= need - 1e-6)
    # Stopped after one round, the value is still below the whole LP, never above.
    one_round = lp_relaxation(A, cost, need, max_rounds=1)
    assert one_round.rounds == 1 and not one_round.exact
    assert 0.0 < one_round.value <= whole + 1e-6
    stalled = lp_relaxation(A, cost, need, stall=0.5)  # any second round gains less than half
    assert stalled.rounds == 2 and stalled.value <= whole + 1e-6


def test_dual_bound_holds_for_any_nonnegative_duals():
    A, cost = _instance(4)
    need = (np.asarray(A.sum(axis=0)).ravel() > 0).astype(int)
    exact = exact_cover(A, cost, need, time_limit_s=30)
    L = sparse.csr_matrix(A.T, dtype=float)
    rng = np.random.default_rng(0)
    for _ in range(20):
        y = rng.exponential(rng.uniform(0.01, 2.0), A.shape[1])
        assert _dual_bound(L, cost, need, y) <= exact.cost + 1e-9


def test_lp_rounding_is_a_cover_and_the_ilp_start_is_never_lost():
    A, cost = _instance(5, V=400, M=1500, density=0.01)
    need = (np.asarray(A.sum(axis=0)).ravel() > 0).astype(int)
    relaxation = lp_relaxation(A, cost, need)
    rounded = lp_rounding(A, cost, need, relaxation.x)
    assert np.all(np.asarray(A[rounded].sum(axis=0)).ravel() >= need)
    assert cost[rounded].sum() >= relaxation.value - 1e-6
    # A time limit too short to find anything still returns the start cover (or better).
    res = exact_cover(A, cost, need, time_limit_s=0.1, start=rounded)
    assert res.cost <= cost[rounded].sum() + 1e-9
    assert np.all(np.asarray(A[res.selected].sum(axis=0)).ravel() >= need)
