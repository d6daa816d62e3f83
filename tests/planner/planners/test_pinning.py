"""Seed ch. 3: event-triggered model-based pinning control (Theorem 3.1, §3.9)."""

import numpy as np
import pytest

from planner.planners.pinning import ChuaParams, PinningConfig, chua, connectivity, seed_pin_schedule, simulate_pinning
from planner.scenario import ScenarioError

T_FINAL = 6.0


def _ics(seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (5, 3)), np.array([0.5, 0.1, -0.2])


@pytest.fixture(scope="module")
def switching():
    return simulate_pinning(*_ics(), config=PinningConfig(t_final=T_FINAL, event_tol=1e-8))


@pytest.fixture(scope="module")
def fixed():
    return simulate_pinning(
        *_ics(),
        config=PinningConfig(t_final=T_FINAL, event_tol=1e-8),
        pins=lambda t: np.array([1.0, 1.0, 0, 0, 0]),
        switch_times=[],
    )


def test_connectivity_of_the_seed_schedule():
    W = np.ones((5, 5)) - np.eye(5)
    C, K = 5 * np.eye(3), 30 * np.eye(3)
    lams = [connectivity(W, seed_pin_schedule(t), C, K) for t in (0.1, 0.8, 0.95)]
    np.testing.assert_allclose(lams, [6.14, 2.88, 0.0], atol=5e-3)  # §3.9
    mean = 0.75 * lams[0] + 0.15 * lams[1] + 0.1 * lams[2]
    assert mean > 3.54 + 0.3  # condition (3.17)


def test_chua_field_is_lipschitz_with_the_seed_constant():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(-3, 3, (2, 2000, 3))
    ratio = np.linalg.norm(chua(a) - chua(b), axis=1) / np.linalg.norm(a - b, axis=1)
    assert ratio.max() <= 3.54  # lambda_f of §3.9
    assert np.allclose(chua(np.zeros(3)), 0.0)
    assert chua(np.ones((4, 3)), ChuaParams()).shape == (4, 3)


def test_mismatch_never_exceeds_threshold(switching):
    assert switching.max_mismatch_ratio <= 1.0 + 1e-4  # overshoot only within the bisection tolerance
    assert switching.max_mismatch_ratio >= 0.999  # ... and the threshold is what triggers


def test_error_decays_at_least_at_the_threshold_rate(switching):
    run = switching
    scaled = run.error_norm * np.exp(0.3 * run.t)  # eq. 3.18
    first = run.t <= T_FINAL / 2
    assert scaled[~first].max() <= scaled[first].max()
    assert run.error_norm[-1] < 1e-2 * run.error_norm[0]


def test_without_control_the_agents_do_not_synchronise():
    x0, r0 = _ics()
    run = simulate_pinning(x0, r0, config=PinningConfig(t_final=2.0, c_gain=1e-9, k_gain=1e-9, varsigma0=1e9))
    assert run.error_norm[-1] > 0.3 * run.error_norm[0]


def _no_accumulation(run):
    for times in run.update_times:
        counts = np.histogram(times, bins=int(T_FINAL), range=(0, T_FINAL))[0]
        assert counts[1:].max() <= counts[0]  # updates do not pile up
        gaps = np.diff(times)
        early = times[1:] <= 1.0
        assert gaps.min() >= 1e-4  # >> event_tol = 1e-8
        assert gaps[~early].min() >= 0.5 * gaps[early].min()  # gaps do not shrink to 0


def test_no_zeno_with_switching_pins(switching):
    _no_accumulation(switching)
    # pinned nodes also update at every switch of their pin
    assert "topology" in switching.update_reasons[0] and "topology" not in switching.update_reasons[3]


def test_fixed_topology_has_a_positive_inter_event_bound(fixed):
    _no_accumulation(fixed)
    assert all(r == "threshold" for reasons in fixed.update_reasons for r in reasons)
    assert fixed.error_norm[-1] < 1e-2 * fixed.error_norm[0]


def test_messages_counted_like_algorithm_1(switching):
    run = switching
    assert run.broadcasts == sum(len(u) for u in run.update_times)
    # couplings never change; the reference is acquired at t = 0 and whenever a pin reappears
    assert run.acquisitions == 20 + 2 + 2 * int(T_FINAL)


def test_bad_inputs():
    x0, r0 = _ics()
    with pytest.raises(ScenarioError, match="x0"):
        simulate_pinning(x0[:3], r0)
    with pytest.raises(ScenarioError, match="lambda_varsigma"):
        simulate_pinning(x0, r0, config=PinningConfig(lambda_varsigma=0.0))


def test_switching_couplings_force_updates_and_still_converge():
    x0, r0 = _ics(2)
    full = np.ones((5, 5)) - np.eye(5)
    ring = np.roll(np.eye(5), 1, axis=1) + np.roll(np.eye(5), -1, axis=1)

    def couplings(t):  # all-to-all on the first half of every second, a ring on the second
        return full if (t % 1.0) < 0.5 - 1e-12 else ring

    switches = np.arange(0.5, 3.0 + 1e-9, 0.5)
    run = simulate_pinning(
        x0,
        r0,
        config=PinningConfig(t_final=3.0, event_tol=1e-8),
        couplings=couplings,
        pins=lambda t: np.array([1.0, 1.0, 0, 0, 0]),
        switch_times=switches,
    )
    for reasons in run.update_reasons:
        assert reasons.count("topology") == len(switches)  # every agent's couplings change
    assert run.error_norm[-1] < 0.05 * run.error_norm[0]
    # a ring edge that reappears is a new connection: its state is acquired (Algorithm 1)
    new_edges = int(np.count_nonzero((full != 0) & (ring == 0)))
    assert run.acquisitions == 20 + 2 + new_edges * 3


def test_trigger_check_options():
    with pytest.raises(ScenarioError, match="event_detection"):
        PinningConfig(event_detection="exact").validate()
    with pytest.raises(ScenarioError, match="trigger_norm"):
        PinningConfig(trigger_norm="1").validate()
    x0, r0 = _ics()
    grid = simulate_pinning(x0, r0, config=PinningConfig(t_final=0.6, dt=0.01, event_detection="grid"))
    for times in grid.update_times:  # a fixed-step check only updates on the step grid
        np.testing.assert_allclose(times / 0.01, np.round(times / 0.01), atol=1e-6)
    assert grid.max_mismatch_ratio > 1.0  # ... and overshoots the threshold in between
    exact = simulate_pinning(x0, r0, config=PinningConfig(t_final=0.6, trigger_norm="inf"))
    assert exact.max_mismatch_ratio <= 1.0 + 1e-4
