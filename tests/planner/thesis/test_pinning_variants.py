"""The Table 3.1 variants of the pinning simulator (issue 22): option validation, the
seed-like adaptive-solver detection against an independent re-implementation, and the
neighbour-state variants' defining property (the trigger still holds)."""

import numpy as np
import pytest
from scipy.integrate import RK45

from planner.planners.pinning import PinningConfig, chua, seed_pin_schedule, seed_switch_times, simulate_pinning
from planner.scenario import ScenarioError
from planner.thesis.ch3 import initial_states


def _independent_solver_steps(x0, r0, t_final, rtol, atol):
    """Written from the thesis' eqs. 3.5-3.10 only: RK45 restarted at every update and
    switch, trigger ||u_i - z_i|| >= exp(-0.3 t) checked at accepted steps."""
    N, n = x0.shape
    W = np.ones((N, N)) - np.eye(N)

    def z_of(y, p):
        x, r = y[:N], y[N]
        return 5.0 * (W @ x - 4.0 * x) + 30.0 * p[:, None] * (r - x)

    y, t = np.vstack([x0, r0[None]]), 0.0
    p = seed_pin_schedule(0.0)
    u = z_of(y, p)
    counts = np.ones(N, dtype=int)
    bounds = list(seed_switch_times(t_final)) + [t_final]
    while t < t_final - 1e-12:
        tb = min(b for b in bounds if b > t + 1e-12)
        held = u.copy()
        solver = RK45(
            lambda _t, v: (chua(v.reshape(N + 1, n)) + np.vstack([held, np.zeros((1, n))])).ravel(),
            t,
            y.ravel(),
            tb,
            rtol=rtol,
            atol=atol,
        )
        fired = np.zeros(N, dtype=bool)
        while solver.status == "running" and not fired.any():
            solver.step()
            fired = np.linalg.norm(u - z_of(solver.y.reshape(N + 1, n), p), axis=1) >= np.exp(-0.3 * solver.t)
        t, y = solver.t, solver.y.reshape(N + 1, n).copy()
        due = fired.copy()
        if abs(t - tb) < 1e-12 and tb < t_final:
            p_new = seed_pin_schedule(t + 1e-9)
            due |= p_new != p
            p = p_new
        u[due] = z_of(y, p)[due]
        counts += due
    return counts


def test_solver_steps_matches_an_independent_implementation():
    x0, r0 = initial_states(0)
    cfg = PinningConfig(t_final=5.0, event_detection="solver_steps", solver_rtol=1e-6, solver_atol=1e-9)
    run = simulate_pinning(x0, r0, config=cfg)
    ours = np.array([len(u) for u in run.update_times])
    ref = _independent_solver_steps(x0, r0, 5.0, 1e-6, 1e-9)
    assert np.all(np.abs(ours - ref) <= 1), (ours, ref)
    for u in run.update_times:
        assert np.all(np.diff(u) > 0)


@pytest.mark.parametrize("states", ["broadcast", "polled"])
def test_neighbour_state_variants_keep_the_trigger_and_converge(states):
    x0, r0 = initial_states(0)
    run = simulate_pinning(x0, r0, config=PinningConfig(t_final=1.0, neighbour_states=states))
    assert run.max_mismatch_ratio <= 1.0 + 1e-5  # located to event_tol = 1e-9 s, as by default
    assert run.error_norm[-1] < 0.2 * run.error_norm[0]
    base = simulate_pinning(x0, r0, config=PinningConfig(t_final=1.0))
    # both variants act on information the exact model has better: more updates for the same job
    assert sum(map(len, run.update_times)) > sum(map(len, base.update_times))


def test_euler_grid_is_first_order_close_to_rk4():
    x0, r0 = initial_states(0)
    cfg = dict(t_final=1.0, event_detection="grid", dt=1e-3)
    e = simulate_pinning(x0, r0, config=PinningConfig(integrator="euler", **cfg))
    k = simulate_pinning(x0, r0, config=PinningConfig(integrator="rk4", **cfg))
    assert abs(e.error_norm[-1] - k.error_norm[-1]) < 0.05 * k.error_norm[0]


def test_variant_options_are_validated():
    for kw, word in (
        ({"neighbour_states": "stale"}, "neighbour_states"),
        ({"integrator": "rk2"}, "integrator"),
        ({"event_detection": "ode45"}, "event_detection"),
        ({"solver_rtol": 0.0}, "solver_rtol"),
    ):
        with pytest.raises(ScenarioError, match=word):
            PinningConfig(**kw).validate()
