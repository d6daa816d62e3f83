"""Seed ch. 4: cloud-supported formation (Theorem 4.1 and the §4.8 simulations)."""

import numpy as np
import pytest

from planner.planners.formation import (
    FormationConfig,
    FormationGraph,
    practical_radius,
    seed_disturbance,
    seed_graph,
    simulate_formation,
)


def _starts(seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-5, 5, (4, 2)), rng.uniform(-1, 1, (4, 2))


@pytest.fixture(scope="module")
def practical():
    cfg = FormationConfig(t_final=20.0, dt=2e-3)  # §4.8 first simulation
    return cfg, simulate_formation(*_starts(), config=cfg)


@pytest.fixture(scope="module")
def asymptotic():
    cfg = FormationConfig(t_final=20.0, dt=2e-3, delta_inf=0.0, varsigma_inf=0.0)  # second one
    return cfg, simulate_formation(*_starts(), config=cfg)


def test_seed_graph_matches_eq_4_71():
    g = seed_graph()
    np.testing.assert_allclose(g.R, [[2, 0, -1], [-1, 2, 1], [0, -1, 1]], atol=1e-12)
    assert np.linalg.norm(g.B_T) == pytest.approx(2.45, abs=5e-3)


def test_lambda_of_seed_gains(practical):
    _, run = practical
    assert run.lam == pytest.approx(0.5, abs=1e-9)  # §4.8: lambda = 0.5
    assert run.c_F > 1.0  # F is not normal: the seed's c_F = 1 is optimistic


def test_disturbance_respects_its_bound():
    cfg = FormationConfig()
    t = np.linspace(0, 30, 301)
    d = seed_disturbance(t, 4, cfg)
    assert np.all(np.linalg.norm(d, axis=2) <= cfg.delta(t)[:, None] + 1e-12)


def test_mismatch_stays_below_threshold(practical, asymptotic):
    for cfg, run in (practical, asymptotic):  # Lemma 4.3
        assert np.all(run.u_tilde <= cfg.varsigma(run.t)[:, None] + 1e-9)


def test_eta_hat_bounds_disagreement_at_every_access(practical):
    _, run = practical  # Lemma 4.1
    log = np.asarray(run.eta_hat_at_access)
    assert len(log) > 20
    assert np.all(log[:, 2] <= log[:, 1] + 1e-9)


def test_practical_convergence_within_epsilon(practical):
    cfg, run = practical
    eps = practical_radius(cfg, seed_graph())  # eq. 4.17 (the seed's, without c_F)
    tail = run.t >= 15.0
    assert run.xi_norm[0] > 5.0
    assert run.xi_norm[tail].max() <= eps
    assert run.xi_norm[tail].max() < 0.01 * run.xi_norm[0]


def test_asymptotic_convergence_at_threshold_rate(asymptotic):
    cfg, run = asymptotic
    scaled = run.xi_norm * np.exp(cfg.lambda_varsigma * run.t)  # eq. 3.18-like: ||xi|| <= C e^{-lambda_s t}
    first = run.t <= 10.0
    assert scaled[~first].max() <= scaled[first].max()
    assert run.xi_norm[-1] < 1e-3 * run.xi_norm[0]


def test_accesses_do_not_accumulate(practical, asymptotic):
    for cfg, run in (practical, asymptotic):
        for times in run.access_times:
            gaps = np.diff(times)
            assert len(gaps) > 10
            assert gaps.min() >= 10 * cfg.dt  # positive minimum inter-access time
            half = times[1:] > 0.5 * cfg.t_final
            assert gaps[half].mean() >= gaps[~half].mean()  # they get sparser, not denser


def test_repository_keeps_one_packet_per_agent(practical):
    _, run = practical
    repo = run.repository
    assert len(repo.packets) == 4
    assert len(repo.access_log) == sum(len(a) for a in run.access_times)
    for i in range(4):
        np.testing.assert_allclose(repo.access_times(i), run.access_times[i])


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="spanning tree"):
        FormationGraph(4, [(0, 1), (1, 0), (2, 3)])
    with pytest.raises(ValueError, match="p0, v0"):
        simulate_formation(np.zeros((3, 2)), np.zeros((3, 2)))
    from planner.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="alpha"):
        simulate_formation(*_starts(), config=FormationConfig(alpha=1.5))
