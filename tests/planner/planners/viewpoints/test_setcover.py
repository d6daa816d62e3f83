"""Set cover: LP <= ILP <= greedy <= H(d) LP on random instances; every cover is a cover."""

import numpy as np
import pytest
from scipy import sparse

from planner.planners.viewpoints.setcover import cover_counts, exact_cover, greedy_cover, harmonic, lp_bound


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
