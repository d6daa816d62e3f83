"""Event-triggered, model-based pinning control of a switching network (seed ch. 3).

``N`` agents ``x_i' = f(t, x_i) + u_i`` (eq. 3.1) must synchronise onto a reference
``r' = f(t, r)`` (eq. 3.3). Each agent holds its control constant (eq. 3.5) at

    u_i,k = sum_j w_ij C (x_j - x_i) + p_i K (r - x_i)        (eq. 3.6, at t_i,k)

and recomputes it only when the mismatch with the continuously updated value ``z_i(t)``
(eq. 3.7) reaches the threshold ``varsigma(t) = varsigma_0 exp(-lambda_varsigma t)``
(eq. 3.8), or when its own couplings ``w_ij(t)`` / pin ``p_i(t)`` switch (eq. 3.9).

Model-based implementation (Algorithm 1): an agent never streams its state. When it
updates its control it broadcasts the new value to its neighbours; a neighbour's state is
acquired only when a coupling to it appears (and the reference's when the agent becomes
pinned); in between every agent predicts its neighbours (and the reference) by integrating
the known dynamics with the broadcast controls. With an exact model these predictions
coincide with the true states, so :func:`simulate_pinning` integrates the true network
once and counts the messages Algorithm 1 would send.

Guarantees (Theorem 3.1, checked by the tests): if the time average of ``lambda(t) = min
eig(L(t) kron C + P(t) kron K)`` exceeds ``lambda_f + lambda_varsigma``, the error decays
at least like ``exp(-lambda_varsigma t)`` (eq. 3.18) and the updates are not Zeno.

Seed fidelity (Table 3.1, checked by :mod:`planner.thesis.ch3`): with every printed
constant used literally, lambda(t) = 6.14 / 2.88 / 0 is exact (and only with unit weights,
the plain Laplacian L = D - W and C = 5 I, K = 30 I: a degree-normalised L gives 2.20).
With update instants located exactly (the default) the pinned nodes 1-2 average 0.056 /
0.050 s between updates over [0, 30] s (seed 0.061 / 0.054), but the unpinned nodes 3-5
only 0.082-0.090 s against the printed 0.115-0.123 s, and their inter-event time is
stationary after a few seconds (0.084-0.097 s) whatever the initial conditions, the
threshold decay, the trigger norm or a fixed-step RK4 or Euler check down to 0.1 ms. The
other information patterns do not match either: neighbour states held at their broadcasts
give 0.018 s on every node; polled at one's own updates, the pinned nodes fall to about half
the seed's values over [0, 30] s (the unpinned ones pass through 0.08-0.15 s, not
stationary). Traced cause: the seed's numbers come out when the trigger is checked only at the
accepted steps of an adaptive solver restarted at every update (``event_detection=
"solver_steps"``, RK45 at rtol 1e-6 / atol 1e-9, the usual MATLAB ode45 loop without event
location): 0.058 / 0.052 / 0.110 / 0.107 / 0.116 s over three initial conditions. The
detection is late by up to one solver step (the mismatch reaches up to ~60 x the threshold
before it is seen), which lengthens every interval; how much depends on the tolerance
(rtol 1e-4: 0.045 s, 1e-7: 0.13 s), so this shows the mechanism, not the seed's exact
settings, which it does not print. The seed's lambda_f = 3.54 is a conservative constant:
the exact one for a = b = 0.9 is 1.98.

Integration: classical RK4 with step ``dt``, never stepping over a topology switch; an
update instant inside a step is located by bracketing root finding on the step length (Illinois regula falsi, to ``event_tol``)
so that the event times are not quantised to the grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import RK45

from planner.scenario import check

__all__ = [
    "ChuaParams",
    "chua",
    "PinningConfig",
    "PinningRun",
    "seed_pin_schedule",
    "connectivity",
    "simulate_pinning",
    "SEED_TABLE_3_1",
]

SEED_TABLE_3_1 = (0.061, 0.054, 0.115, 0.123, 0.115)
"""Average inter-event times per node printed in the seed's Table 3.1, s."""


@dataclass(frozen=True)
class ChuaParams:
    """Chua oscillator of seed eq. 3.64-3.65 (defaults: §3.9)."""

    a: float = 0.9
    b: float = 0.9
    m0: float = -1.34
    m1: float = -0.73


def chua(x: np.ndarray, params: ChuaParams = ChuaParams()) -> np.ndarray:
    """Chua vector field: ``x: (..., 3)`` -> ``(..., 3)`` (eq. 3.64)."""
    x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
    g = params.m1 * x1 + 0.5 * (params.m0 - params.m1) * (np.abs(x1 + 1) - np.abs(x1 - 1))
    out = np.empty(np.shape(x))  # filled column by column (np.stack costs more here)
    out[..., 0] = params.a * (x2 - x1 - g)
    out[..., 1] = x1 - x2 + x3
    out[..., 2] = -params.b * x2
    return out


def seed_pin_schedule(t: float, n_agents: int = 5) -> np.ndarray:
    """Pins of §3.9: ``p_1 = p_2 = 1`` on [0, 0.75), ``p_2 = 1`` on [0.75, 0.9), none on
    [0.9, 1), repeated every time unit. Returns ``(N,)``."""
    phase = t - math.floor(t + 1e-12)
    p = np.zeros(n_agents)
    if phase < 0.75 - 1e-12:
        p[:2] = 1.0
    elif phase < 0.9 - 1e-12:
        p[1] = 1.0
    return p


def seed_switch_times(t_final: float) -> np.ndarray:
    """Instants at which :func:`seed_pin_schedule` changes, in (0, t_final]."""
    k = np.arange(0, math.ceil(t_final) + 1)
    times = np.concatenate([k + 0.75, k + 0.9, k + 1.0])
    return np.unique(times[(times > 0) & (times <= t_final + 1e-12)])


def connectivity(W: np.ndarray, p: np.ndarray, C: np.ndarray, K: np.ndarray) -> float:
    """``lambda = min eig(L kron C + P kron K)`` (eq. 3.16): ``W: (N, N)`` symmetric
    couplings, ``p: (N,)`` pins, ``C, K: (n, n)``."""
    L = np.diag(W.sum(axis=1)) - W
    A = np.kron(L, C) + np.kron(np.diag(p), K)
    return float(np.linalg.eigvalsh(0.5 * (A + A.T)).min())


@dataclass
class PinningConfig:
    """Parameters of the §3.9 experiment (defaults are the seed's)."""

    n_agents: int = 5
    """Number of agents N."""
    c_gain: float = 5.0
    """Coupling matrix C = c_gain * I [C = 5 I]."""
    k_gain: float = 30.0
    """Pinning matrix K = k_gain * I [K = 30 I]."""
    varsigma0: float = 1.0
    """Threshold at t = 0 [varsigma_0]."""
    lambda_varsigma: float = 0.3
    """Decay rate of the threshold, 1/s [lambda_varsigma]."""
    t_final: float = 30.0
    """Simulated time, s."""
    dt: float = 1e-3
    """RK4 step, s."""
    event_tol: float = 1e-9
    """Tolerance on located update instants, s (> 0)."""
    event_detection: str = "bisection"
    """How an update instant is found: "bisection" (located inside the step to event_tol by
    bracketing root finding)
    or "grid" (the trigger is only checked at the end of each RK4 step, as a fixed-step
    simulation does; used to test whether the seed's Table 3.1 reflects such a check)
    or "solver_steps" (an adaptive RK45 solver, restarted after every update and switch like
    a MATLAB ode45 loop, with the trigger checked only at its accepted steps: the
    implementation that reproduces Table 3.1, see the module docstring)."""
    solver_rtol: float = 1e-6
    """Relative tolerance of the adaptive solver (event_detection="solver_steps")."""
    solver_atol: float = 1e-9
    """Absolute tolerance of the adaptive solver (event_detection="solver_steps")."""
    trigger_norm: str = "2"
    """Norm of the mismatch u_i - z_i compared with the threshold: "2" (Euclidean, the
    seed's ||.||) or "inf" (max norm; a sensitivity check for Table 3.1)."""
    neighbour_states: str = "predicted"
    """States of the neighbours in u_i and z_i: "predicted" (Algorithm 1: exact predictions,
    i.e. their current states) or "broadcast" (each agent's state as it was at its own last
    update, held in between: the classical zero-order-hold variant; a Table 3.1 check) or
    "polled" (agent i reads its neighbours' states and controls only at its own updates and
    predicts them in between with those controls held, missing their later broadcasts; a
    Table 3.1 check)."""
    integrator: str = "rk4"
    """Integration scheme: "rk4" (classical Runge-Kutta) or "euler" (forward Euler, as a
    plain fixed-step simulation would do; combine with event_detection="grid")."""

    def validate(self) -> None:
        check(self.n_agents >= 1, f"n_agents: must be >= 1, got {self.n_agents}")
        for name in (
            "c_gain",
            "k_gain",
            "varsigma0",
            "lambda_varsigma",
            "t_final",
            "dt",
            "event_tol",
            "solver_rtol",
            "solver_atol",
        ):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        check(self.dt < self.t_final, "dt: must be < t_final")
        check(
            self.event_detection in ("bisection", "grid", "solver_steps"),
            f"event_detection: must be 'bisection', 'grid' or 'solver_steps', got {self.event_detection!r}",
        )
        check(self.trigger_norm in ("2", "inf"), f"trigger_norm: must be '2' or 'inf', got {self.trigger_norm!r}")
        check(
            self.neighbour_states in ("predicted", "broadcast", "polled"),
            f"neighbour_states: must be 'predicted', 'broadcast' or 'polled', got {self.neighbour_states!r}",
        )
        check(self.integrator in ("rk4", "euler"), f"integrator: must be 'rk4' or 'euler', got {self.integrator!r}")

    def varsigma(self, t):
        """Threshold function (eq. 3.8)."""
        return self.varsigma0 * np.exp(-self.lambda_varsigma * np.asarray(t))


@dataclass
class PinningRun:
    """What :func:`simulate_pinning` returns (``T`` output samples)."""

    t: np.ndarray
    """(T,) sample times, s"""
    x: np.ndarray
    """(T, N, n) agent states"""
    r: np.ndarray
    """(T, n) reference"""
    error_norm: np.ndarray
    """(T,) ||e(t)|| = ||1 kron r - x|| (eq. 3.14)"""
    lam: np.ndarray
    """(T,) connectivity lambda(t) (eq. 3.16d)"""
    update_times: list[np.ndarray]
    """per agent, (K_i,) control update instants (t = 0 included)"""
    update_reasons: list[list[str]]
    """per agent, "threshold" or "topology" for each update after t = 0"""
    broadcasts: int = 0
    """control values broadcast (one per update, Algorithm 1)"""
    acquisitions: int = 0
    """state measurements acquired from a neighbour or the reference (new connections)"""
    max_mismatch_ratio: float = 0.0
    """max over samples of ||u_i - z_i|| / varsigma(t); <= 1 by construction"""
    extra: dict = field(default_factory=dict)

    def mean_inter_event(self) -> np.ndarray:
        """(N,) average time between consecutive updates of each agent (Table 3.1)."""
        return np.array([np.diff(u).mean() if len(u) > 1 else np.nan for u in self.update_times])


def _euler(fun, y, h):
    return y + h * fun(y)


def _rk4(fun, y, h):
    k1 = fun(y)
    k2 = fun(y + 0.5 * h * k1)
    k3 = fun(y + 0.5 * h * k2)
    k4 = fun(y + h * k3)
    return y + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def simulate_pinning(
    x0: np.ndarray,
    r0: np.ndarray,
    *,
    config: PinningConfig | None = None,
    f: Callable[[np.ndarray], np.ndarray] = chua,
    couplings: Callable[[float], np.ndarray] | None = None,
    pins: Callable[[float], np.ndarray] | None = None,
    switch_times: np.ndarray | None = None,
    sample_every: int = 10,
) -> PinningRun:
    """Simulate the closed loop of seed ch. 3.

    ``x0: (N, n)`` agent initial states, ``r0: (n,)`` reference initial state, ``f``:
    autonomous vector field on ``(..., n)`` arrays. ``couplings(t) -> (N, N)`` symmetric
    ``w_ij`` (default all-to-all 1) and ``pins(t) -> (N,)`` (default the §3.9 schedule) are
    piecewise constant and switch only at ``switch_times`` (default those of the seed
    schedule). States are recorded every ``sample_every`` steps and at every update.
    """
    cfg = config or PinningConfig()
    cfg.validate()
    x0 = np.asarray(x0, dtype=np.float64)
    r0 = np.asarray(r0, dtype=np.float64)
    N, n = x0.shape
    check(N == cfg.n_agents, f"x0: expected {cfg.n_agents} agents, got {N}")
    check(r0.shape == (n,), f"r0: must have shape ({n},), got {r0.shape}")
    C = cfg.c_gain * np.eye(n)
    K = cfg.k_gain * np.eye(n)
    if couplings is None:
        W_all = np.ones((N, N)) - np.eye(N)
        couplings = lambda t: W_all  # noqa: E731
    if pins is None:
        pins = lambda t: seed_pin_schedule(t, N)  # noqa: E731
        if switch_times is None:
            switch_times = seed_switch_times(cfg.t_final)
    switches = list(np.asarray(switch_times if switch_times is not None else [], dtype=np.float64))
    switches = [s for s in sorted(switches) if 0 < s <= cfg.t_final] + [math.inf]

    held = cfg.neighbour_states == "broadcast"
    polled = cfg.neighbour_states == "polled"
    x_sent = x0.copy()  # each agent's state at its last update (used when held)
    u_seen = np.zeros((N, N, n))  # polled: the controls agent i last read, [i, j]
    step_fn = _rk4 if cfg.integrator == "rk4" else _euler

    def neighbour_sum(y: np.ndarray, W: np.ndarray) -> np.ndarray:
        """(N, n) sum_j w_ij x_j as each agent i knows it."""
        if polled:  # agent i's own predictions of every x_j, stacked after the reference
            return np.einsum("ij,ijk->ik", W, y[N + 1 :].reshape(N, N, n))
        return W @ (x_sent if held else y[:N])

    def z_of(y: np.ndarray, W: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(N, n) continuously updated controls (eq. 3.7) for the stacked state y."""
        x, r = y[:N], y[N]
        return (neighbour_sum(y, W) - W.sum(axis=1)[:, None] * x) @ C.T + p[:, None] * ((r - x) @ K.T)

    norm_ord = 2 if cfg.trigger_norm == "2" else np.inf

    def mismatch(y, u, W, p, t) -> np.ndarray:
        return np.linalg.norm(u - z_of(y, W, p), ord=norm_ord, axis=1) - cfg.varsigma(t)

    y = np.vstack([x0, r0[None]] + ([np.tile(x0, (N, 1))] if polled else []))  # agents, reference[, predictions]
    t = 0.0
    W, p = couplings(0.0), pins(0.0)
    u = z_of(y, W, p)  # every agent updates at t = 0
    u_seen[:] = u[None]
    updates: list[list[float]] = [[0.0] for _ in range(N)]
    reasons: list[list[str]] = [[] for _ in range(N)]
    broadcasts = N
    acquisitions = int(np.count_nonzero(W)) + int(np.count_nonzero(p))
    out_t, out_y, out_lam = [0.0], [y.copy()], [connectivity(W, p, C, K)]
    worst = 0.0
    step = 0
    si = 0

    def rhs_factory(u_hold):
        def rhs(yy):
            dy = f(yy)
            dy[:N] += u_hold
            if polled:
                dy[N + 1 :] += u_seen.reshape(N * N, n)
            return dy

        return rhs

    adaptive = cfg.event_detection == "solver_steps"
    solver = None  # adaptive: the RK45 run since the last update or switch
    while t < cfg.t_final - 1e-12:
        rhs = rhs_factory(u)
        if adaptive:
            if solver is None:
                shape = y.shape
                solver = RK45(
                    lambda _t, yy: rhs(yy.reshape(shape)).ravel(),
                    t,
                    y.ravel(),
                    min(switches[si], cfg.t_final),
                    rtol=cfg.solver_rtol,
                    atol=cfg.solver_atol,
                )
            solver.step()
            h = solver.t - t
            y_new = solver.y.reshape(y.shape).copy()
        else:
            h = min(cfg.dt, switches[si] - t, cfg.t_final - t)
            y_new = step_fn(rhs, y, h)
        g = mismatch(y_new, u, W, p, t + h)
        if np.any(g >= 0) and cfg.event_detection in ("grid", "solver_steps"):
            fired = np.flatnonzero(g >= 0)
        elif np.any(g >= 0):
            # first instant in the step where a trigger fires: Illinois (bracketing regula
            # falsi) on the largest mismatch, to event_tol
            lo, hi = 0.0, h
            g_lo, g_hi = float(np.max(mismatch(y, u, W, p, t))), float(np.max(g))
            side = 0
            while hi - lo > cfg.event_tol:
                mid = hi - g_hi * (hi - lo) / (g_hi - g_lo) if g_hi > g_lo else 0.5 * (lo + hi)
                if not lo < mid < hi:
                    mid = 0.5 * (lo + hi)
                g_mid = float(np.max(mismatch(step_fn(rhs, y, mid), u, W, p, t + mid)))
                if g_mid >= 0:
                    hi, g_hi = mid, g_mid
                    if side == -1:
                        g_lo *= 0.5
                    side = -1
                else:
                    lo, g_lo = mid, g_mid
                    if side == 1:
                        g_hi *= 0.5
                    side = 1
            h = hi
            y_new = step_fn(rhs, y, h)
            g = mismatch(y_new, u, W, p, t + h)
            fired = np.flatnonzero(g >= -1e-12 * cfg.varsigma0)
            if len(fired) == 0:
                fired = np.array([int(np.argmax(g))])
        else:
            fired = np.array([], dtype=np.int64)
        worst = max(worst, float(np.max((g + cfg.varsigma(t + h)) / cfg.varsigma(t + h))))
        y, t = y_new, (float(solver.t) if solver is not None else t + h)  # the solver's t exactly
        step += 1
        changed = np.zeros(N, dtype=bool)
        if abs(t - switches[si]) <= 1e-12:  # topology switch: the affected agents update
            W_new, p_new = couplings(t), pins(t)
            changed = np.any(W_new != W, axis=1) | (p_new != p)
            acquisitions += int(np.count_nonzero((W_new != 0) & (W == 0)) + np.count_nonzero((p_new != 0) & (p == 0)))
            W, p = W_new, p_new
            si += 1
        due = changed.copy()
        due[fired] = True
        while due.any():
            if held:  # the updating agents send their current states first
                x_sent[due] = y[:N][due]
            if polled:  # the updating agents read every neighbour's true state
                y[N + 1 :].reshape(N, N, n)[due] = y[:N]
            z = z_of(y, W, p)
            for i in np.flatnonzero(due):
                u[i] = z[i]
                updates[i].append(t)
                reasons[i].append("topology" if changed[i] else "threshold")
                broadcasts += 1
            if polled:  # ... and the controls in force now, held in their predictions
                u_seen[due] = u[None]
            due = np.zeros(N, dtype=bool)
            if held:  # a neighbour's new state can push another agent over its threshold at once
                due = mismatch(y, u, W, p, t) >= 0
        if len(fired) or changed.any() or (solver is not None and solver.status != "running"):
            solver = None  # the held controls changed, or the solver reached its bound: restart
        if len(fired) or changed.any() or step % sample_every == 0:
            out_t.append(t)
            out_y.append(y.copy())
            out_lam.append(connectivity(W, p, C, K))
    Y = np.asarray(out_y)
    X, R = Y[:, :N], Y[:, N]
    err = np.linalg.norm((R[:, None, :] - X).reshape(len(Y), -1), axis=1)
    return PinningRun(
        t=np.asarray(out_t),
        x=X,
        r=R,
        error_norm=err,
        lam=np.asarray(out_lam),
        update_times=[np.asarray(u_) for u_ in updates],
        update_reasons=reasons,
        broadcasts=broadcasts,
        acquisitions=acquisitions,
        max_mismatch_ratio=worst,
    )
