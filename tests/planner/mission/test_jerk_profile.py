"""Jerk-limited leg timing of the missions (issue 16 item 3), scored against ruckig's
time-optimal 1-DOF profiles (an independent solver), and the motion model flown within
a_max and j_max along every leg."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.mission.profile import cruise_for_time, fastest_cruise, leg_position, leg_time, reachable_speed_scalar
from planner.mission.timing import held_speeds, time_parametrise
from tests.support.jerk import ruckig_leg_bound, ruckig_time

pytest.importorskip("ruckig")

A_MAX, J_MAX, V_MAX = 2.0, 8.0, 3.0


def test_leg_times_are_ruckigs_time_optimal_ones():
    rng = np.random.default_rng(3)
    for _ in range(200):
        L = float(rng.choice([rng.uniform(0.01, 0.5), rng.uniform(0.5, 30.0)]))
        v0 = float(rng.uniform(0.0, V_MAX))
        # An exit speed the junction passes would allow: reachable from v0 and braking to v0.
        v1 = float(rng.uniform(0.0, min(V_MAX, reachable_speed_scalar(v0, L, A_MAX, J_MAX))))
        if reachable_speed_scalar(v1, L, A_MAX, J_MAX) < v0:
            continue
        vc = fastest_cruise(L, v0, v1, V_MAX, A_MAX, J_MAX)
        ours = float(leg_time(L, v0, v1, vc, A_MAX, J_MAX))
        assert ours == pytest.approx(ruckig_time(L, v0, v1, V_MAX, A_MAX, J_MAX), rel=2e-3, abs=2e-3)


@pytest.mark.parametrize("j_max", [J_MAX, 1.0, math.inf])
def test_a_leg_slowed_to_a_given_time_lasts_that_time(j_max):
    # The closed form of cruise_for_time against leg_time (bisected before): legs from 1 cm
    # to 50 m, slowed from their fastest time up to 20x, and asked faster than possible.
    rng = np.random.default_rng(5)
    L = np.concatenate([rng.uniform(1e-4, 0.05, 200), rng.uniform(0.05, 50.0, 2000)])
    fastest = leg_time(L, 0.0, 0.0, fastest_cruise(L, 0.0, 0.0, V_MAX, A_MAX, j_max), A_MAX, j_max)
    T = fastest * rng.uniform(1.0, 20.0, L.size)
    vc = cruise_for_time(L, T, V_MAX, A_MAX, j_max)
    assert np.all(vc > 0) and np.all(vc <= V_MAX)
    np.testing.assert_allclose(leg_time(L, 0.0, 0.0, vc, A_MAX, j_max), T, rtol=1e-9, atol=1e-9)
    one_at_a_time = [float(cruise_for_time(float(x), float(y), V_MAX, A_MAX, j_max)) for x, y in zip(L[::10], T[::10])]
    np.testing.assert_allclose(one_at_a_time, vc[::10], rtol=1e-12, atol=1e-12)  # the scalar path
    too_fast = cruise_for_time(L, 0.5 * fastest, V_MAX, A_MAX, j_max)
    np.testing.assert_allclose(too_fast, fastest_cruise(L, 0.0, 0.0, V_MAX, A_MAX, j_max), rtol=1e-9)


def test_time_parametrised_path_is_flown_within_a_max_and_j_max():
    # A zig-zag with short and long legs, sharp and shallow corners.
    rng = np.random.default_rng(0)
    p = np.cumsum(rng.uniform(-4.0, 4.0, size=(40, 3)) * rng.choice([0.05, 1.0], size=(40, 1)), axis=0)
    n = np.tile([1.0, 0.0, 0.0], (40, 1))
    t, v_j, speed, hold = time_parametrise(
        p, n, v_max=V_MAX, a_max=A_MAX, yaw_rate_max=0.5, omega_max=0.8, corner_radius=1.0, j_max=J_MAX
    )
    trapezoid, *_ = time_parametrise(p, n, v_max=V_MAX, a_max=A_MAX, yaw_rate_max=0.5, omega_max=0.8, corner_radius=1.0)
    assert t[-1] > trapezoid[-1]  # the jerk limit costs time
    for k in range(1, len(p)):
        L = float(np.linalg.norm(p[k] - p[k - 1]))
        T = t[k] - t[k - 1] - hold[k - 1]
        assert T >= ruckig_leg_bound(L, v_j[k - 1], v_j[k], speed[k], A_MAX, J_MAX) * (1 - 1e-3) - 1e-3
        tau = np.linspace(0.0, T, 4001)
        s = leg_position(tau, T, L, v_j[k - 1], v_j[k], speed[k], A_MAX, J_MAX)
        v = np.gradient(s, tau)
        a = np.gradient(v, tau)
        jerk = np.gradient(a, tau)[3:-3]
        assert s[-1] == pytest.approx(L)
        assert v[0] == pytest.approx(v_j[k - 1], abs=0.02) and v[-1] == pytest.approx(v_j[k], abs=0.02)
        assert v.max() <= V_MAX + 1e-6 and np.abs(a).max() <= A_MAX * 1.01
        assert np.abs(jerk).max() <= J_MAX * 1.05 or math.isclose(T, 0.0)


@pytest.mark.parametrize("j_max", [J_MAX, math.inf])
def test_compiled_and_numpy_timing_agree(monkeypatch, j_max):
    """The compiled junction passes and cruise bisection give the numpy reference's numbers."""
    from planner._jit import kernels_available

    if not kernels_available():
        pytest.skip("no compiled kernels (numba missing, none built)")
    rng = np.random.default_rng(11)
    p = np.cumsum(rng.normal(size=(300, 3)) * rng.choice([0.05, 1.0, 8.0], size=(300, 1)), axis=0)
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    limits = dict(v_max=V_MAX, a_max=A_MAX, yaw_rate_max=1.0, omega_max=1.5, j_max=j_max, speed_min=0.05)
    stop = rng.random(300) < 0.2
    L, v0 = rng.uniform(0.01, 20.0, 500), rng.uniform(0.0, V_MAX, 500)
    v1 = np.minimum(rng.uniform(0.0, V_MAX, 500), [reachable_speed_scalar(a, b, A_MAX, j_max) for a, b in zip(v0, L)])
    rng_speeds = rng.choice([0.1, 1.0, 2.0, 3.0], 400) + rng.uniform(0.0, 0.2, 400)
    out = {}
    for value in ("0", "1"):
        monkeypatch.setenv("PLANNER_JIT", value)
        out[value] = (
            time_parametrise(p, n, stop=stop, speed_step=0.25, corner_radius=1.0, **limits),
            fastest_cruise(L, v0, v1, V_MAX, A_MAX, j_max),
            held_speeds(np.concatenate([[0.0], rng_speeds]), 0.25, floor=0.3),
        )
    (numpy_timing, numpy_cruise, numpy_held), (jit_timing, jit_cruise, jit_held) = out["0"], out["1"]
    np.testing.assert_array_equal(jit_held, numpy_held)
    assert (numpy_held[1:] < rng_speeds).any()  # runs were held
    np.testing.assert_allclose(jit_cruise, numpy_cruise, rtol=1e-12, atol=1e-12)
    for jit_array, numpy_array in zip(jit_timing, numpy_timing):
        np.testing.assert_allclose(jit_array, numpy_array, rtol=1e-12, atol=1e-12)
