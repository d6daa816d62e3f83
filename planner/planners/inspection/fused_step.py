"""The ordinary step of the chapter 7 team in one compiled call (:mod:`planner._jit`).

A step of a team whose agents all fly the gradient flow (or have landed) and where no
discrete event happens is a fixed sequence of kernels: the pairs' perception and its sums
(:func:`~planner.planners.inspection.kernels.pair_evaluate_kernel`), the mode-switch test,
the controls (``gradient_controls_kernel`` / ``limit_controls_kernel``), the line search
(``line_search_kernel``), the coverage update (``coverage_kernel``), the motion step
(:func:`~planner.planners.inspection.move_kernel.move_kernel`), the progress watch
(``watch_kernel``) and the access trigger. :func:`gradient_step_kernel` calls them in that
order with the arguments the team's Python methods give them, so a step it completes is the
one the team's methods make (the same compiled arithmetic: bit for bit, tested in
``tests/planner/planners/test_inspection_fused.py``). It returns to them on the steps where
something discrete happens:

- before any state changes, when an agent is in another mode (pose, transit, homing) or
  its rate fell below epsilon (a mode switch): :meth:`FusedStep.step` then hands the
  evaluated pairs to the team's ``step``, which goes on from there;
- after the step, with flags: landmarks an agent now believes finished (its view lists are
  filtered in Python), an agent whose progress watch ran out (re-planning), an access
  trigger (the cloud access itself is Python: the repository is any object).

Why (cProfile of the thesis §7.6 scenario, 319 steps of 4 UAVs at 100 landmarks): the
kernels themselves took ~42 ms of a 0.17 s plan; the rest was the Python around them, ~10
kernel dispatches, ~6 numpy reductions and ~8 array copies a step. The event path is the
reference and stays the ``PLANNER_JIT=0`` path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from planner._jit import compiled
from planner.planners.inspection.config import DONE, GRADIENT
from planner.planners.inspection.kernels import (
    coverage_kernel,
    gradient_controls_kernel,
    limit_controls_kernel,
    line_search_kernel,
    pair_evaluate_kernel,
    watch_kernel,
)
from planner.planners.inspection.move_kernel import move_kernel
from planner.planners.inspection.motion import ASCENT_FRACTIONS

Team = Any
"""An :class:`planner.planners.inspection.team.InspectionTeam` (not imported: the team
imports this module, and the package's modules form no import cycle)."""

__all__ = ["FusedStep", "gradient_step_kernel", "EVENT", "DROPPED", "STALLED", "ACCESS"]

EVENT = -1
""":func:`gradient_step_kernel` stopped after the pairs' evaluation: the team's methods make
the step (an agent outside the gradient flow, or a mode switch)."""
DROPPED = 1
"""Flag: some agent now believes landmarks finished (``crossed``): filter its view lists."""
STALLED = 2
"""Flag: some agent's progress watch ran out (``stalled``): re-plan it."""
ACCESS = 4
"""Flag: some agent's access trigger holds: the cloud accesses of the step."""

STEP_PARAMS = (
    "dt",
    "epsilon",
    "varsigma_prime",
    "gain_p",
    "gain_n",
    "v_max",
    "omega_max",
    "has_band",
    "band_lo",
    "band_hi",
    "line_search",
    "watch_near",
    "stall_timeout",
)
"""The entries of :func:`gradient_step_kernel`'s ``cprm`` array, in order (flags as 0.0 / 1.0)."""


@compiled
def gradient_step_kernel(
    kind,
    prm,
    q,
    m,
    a,
    lm,
    cprm,
    fractions,
    lim,
    band,
    mesh,
    move_prm,
    others,
    p,
    n,
    velocity,
    acceleration,
    mode,
    homing,
    target,
    e_hat,
    contrib,
    gamma,
    scratch,
    C,
    contributed,
    n_unfinished,
    stuck,
    sync_request,
    heading,
    d_lb,
    watch_goal,
    watch_best,
    watch_since,
    t,
    per,
    dp,
    dn,
    sums,
    target_rate,
    contributing,
    crossed,
    stalled,
    out_p,
    out_n,
    out_vel,
    out_acc,
):
    """One step of the team (``InspectionTeam.step`` after its view refresh, the reference)
    when every agent flies the gradient flow or has landed and none switches mode; else
    :data:`EVENT` after the pairs' evaluation (``per, dp, dn, sums`` written, nothing else).

    The pairs ``a, lm (P,)`` (in agent order) of the perception model ``kind, prm`` at the
    landmarks ``q, m (M, 3)``; ``cprm`` the :data:`STEP_PARAMS`; ``fractions, lim, band`` the
    line search's (motion ``_ascent_line_search_compiled``); ``mesh, move_prm, others`` the
    motion step's (``CompiledMove``); then the team's state, updated in place as its
    methods do (``e_hat, contrib, gamma, C, contributed, n_unfinished, d_lb`` and the
    watch); the new poses, velocities and accelerations are made in the work arrays ``out_p,
    out_n, out_vel, out_acc`` and copied into ``p, n, velocity, acceleration`` at the end;
    the step's ``target_rate``, ``contributing``, ``crossed``, ``stalled`` are written.
    Returns the flags :data:`DROPPED`, :data:`STALLED`, :data:`ACCESS`."""
    N = p.shape[0]
    rate, gp, gn = sums
    for i in range(N):
        rate[i] = 0.0
        for c in range(3):
            gp[i, c] = 0.0
            gn[i, c] = 0.0
    pair_evaluate_kernel(kind, prm, p, n, q, m, a, lm, per, dp, dn, sums)
    dt, epsilon, varsigma_prime = cprm[0], cprm[1], cprm[2]
    all_gradient = True
    for i in range(N):
        if homing[i] or (mode[i] != GRADIENT and mode[i] != DONE):
            return EVENT
        if mode[i] == GRADIENT:
            if rate[i] < epsilon and n_unfinished[i] > 0:
                return EVENT  # the switch to the pose mode (switching ``_switch``)
        else:
            all_gradient = False
    # The step's rates (team ``step``).
    for i in range(N):
        target_rate[i] = 0.0
        contributing[i] = rate[i] > 0
    for k in range(a.shape[0]):
        if target[a[k]] == lm[k]:
            target_rate[a[k]] += per[k]
    # Controls (motion ``_controls``): every agent in the gradient flow, or some landed.
    gain_p, gain_n, v_max, omega_max = cprm[3], cprm[4], cprm[5], cprm[6]
    has_band, lo, hi = cprm[7] > 0.0, cprm[8], cprm[9]
    v, ndot = np.zeros((N, 3)), np.zeros((N, 3))
    for i in range(N):
        heading[i, 0] = heading[i, 1] = heading[i, 2] = np.nan
    if all_gradient:
        gradient_controls_kernel(n, gp, gn, gain_p, gain_n, v_max, omega_max, has_band, lo, hi, v, ndot)
    else:
        grad = np.empty(N, np.bool_)
        for i in range(N):
            grad[i] = mode[i] == GRADIENT
        held = np.zeros(N, np.bool_)  # no pose mode here: the goal arrays are not read
        limit_controls_kernel(
            n, gp, gn, grad, held, p, heading, heading, 0.0, gain_p, gain_n, v_max, omega_max, has_band, lo, hi, v,
            ndot, heading,
        )  # fmt: skip
    # Step control (motion ``_ascent_line_search``).
    if cprm[10] > 0.0:
        count = 0
        for i in range(N):
            if mode[i] == GRADIENT and rate[i] > 0:
                count += 1
        if count:
            grad_rows = np.empty(count, np.int64)
            count = 0
            for i in range(N):
                if mode[i] == GRADIENT and rate[i] > 0:
                    grad_rows[count] = i
                    count += 1
            starts = np.searchsorted(a, np.arange(N + 1))
            out = (v.copy(), ndot.copy())
            line_search_kernel(
                kind, prm, p, n, q, m, lm, starts, grad_rows, v, ndot, rate, gp, gn, velocity, acceleration,
                fractions, lim, band, out,
            )  # fmt: skip
            v, ndot = out
    # Coverage over [t, t + dt] (team ``_cover_compiled``).
    flags = 0
    for i in range(N):
        C[i] += rate[i] * dt
        contributed[i] += rate[i] * dt
    if a.shape[0]:
        for i in range(N):
            crossed[i] = 0
        if coverage_kernel(a, lm, per, dt, e_hat, contrib, gamma, scratch, crossed):
            for i in range(N):
                n_unfinished[i] -= crossed[i]
            flags |= DROPPED
    # Motion (``CompiledMove._whole``; no agent homes, so none lands).
    move_kernel(p, n, v, ndot, others, mode, heading, d_lb, velocity, acceleration, mesh, move_prm, out_p, out_n,
                out_vel, out_acc)  # fmt: skip
    # Progress watch at the step's end (motion ``_watch_progress``).
    for i in range(N):
        stalled[i] = False
    if watch_kernel(heading, out_p, mode, watch_goal, watch_best, watch_since, t + dt, cprm[11], cprm[12], stalled):
        flags |= STALLED
    # The access trigger (team ``_accesses``).
    for i in range(N):
        if homing[i] or mode[i] == DONE:
            continue
        if n_unfinished[i] == 0 or C[i] >= varsigma_prime * (n_unfinished[i] + 1) or stuck[i] or sync_request[i]:
            flags |= ACCESS
    # The new state into the team's arrays (the same objects step after step: the caller's
    # argument test skips them; the numpy path edits them in place too).
    for i in range(N):
        for c in range(3):
            p[i, c], n[i, c] = out_p[i, c], out_n[i, c]
            velocity[i, c], acceleration[i, c] = out_vel[i, c], out_acc[i, c]
    return flags


@dataclass(frozen=True)
class FusedStep:
    """The compiled ordinary step of one team (:meth:`for_team`), made by :meth:`step`."""

    kernel: Callable
    """:func:`gradient_step_kernel` (its ahead-of-time export or numba dispatcher)."""
    cprm: np.ndarray
    """``(len(STEP_PARAMS),)`` its parameters."""
    line_search: tuple[np.ndarray, np.ndarray, np.ndarray]
    """``(fractions, lim, band)`` of the line search."""
    mesh: tuple
    move_prm: np.ndarray
    scratch: dict
    """Work arrays kept between steps (the same objects each call: the ahead-of-time
    wrapper's argument test skips them): the pairs' ``per, dp, dn`` (by count), the sums,
    ``crossed``, ``stalled``, no other UAVs, the motion step's outputs."""

    @classmethod
    def for_team(cls, team: Team) -> FusedStep | None:
        """The fused step of ``team``, or None when its steps are the team's methods only:
        ``PLANNER_JIT=0`` or a one-agent team (no compiled pair kernels), a perception model
        without them, ``trigger_sum="all"``, a warm start (its goal lists switch modes in
        Python), or a structure whose closest points are queried outside the motion kernel."""
        cfg, veh = team.config, team.vehicle
        if not gradient_step_kernel.enabled or team._pair_kernels is None or team._coverage_kernel is None:
            return None
        if team._count_all or team.goals is not None or team._controls_kernel is None:
            return None
        if team._limit_controls_kernel is None or team._watch_kernel is None:
            return None
        move = team._move_args()
        if move is None or not move.whole:
            return None
        lo, hi = team.band if team.band is not None else (-1.0, 1.0)
        values = {
            "dt": cfg.dt,
            "epsilon": cfg.epsilon,
            "varsigma_prime": team.varsigma_prime,
            "gain_p": cfg.gain_p,
            "gain_n": cfg.gain_n,
            "v_max": veh.v_max,
            "omega_max": veh.omega_max,
            "has_band": float(team.band is not None),
            "band_lo": lo,
            "band_hi": hi,
            "line_search": float(cfg.ascent_line_search),
            "watch_near": max(0.5, 2 * veh.v_max * cfg.dt),
            "stall_timeout": cfg.stall_timeout,
        }
        cprm = np.array([float(values[k]) for k in STEP_PARAMS])
        lim, band = team._line_search_arrays()
        N = team.N
        scratch = {
            "sums": (np.empty(N), np.empty((N, 3)), np.empty((N, 3))),
            "crossed": np.empty(N, dtype=np.int64),
            "stalled": np.empty(N, dtype=np.bool_),
            "no_others": np.zeros((0, 3)),
            "motion": tuple(np.empty((N, 3)) for _ in range(4)),
            "pairs": (np.empty(0), np.empty((0, 3)), np.empty((0, 3))),
        }
        return cls(gradient_step_kernel.get(), cprm, (ASCENT_FRACTIONS, lim, band), move.mesh, move.prm, scratch)

    def step(self, team: Team, a: np.ndarray, lm: np.ndarray, others: np.ndarray | None):
        """One step of ``team`` (after its view refresh) on the pairs ``a, lm (P,)``: the
        step's cloud accesses (a list) when the kernel made it, else the evaluated pairs
        ``(a, lm, per, dp, dn)`` the team's ``step`` goes on from (``team._pair_sums`` set)."""
        N, P = team.N, len(a)
        kind, prm = team._pair_model
        scratch = self.scratch
        if len(scratch["pairs"][0]) != P:  # read within the step only: kept while P is
            scratch["pairs"] = (np.empty(P), np.empty((P, 3)), np.empty((P, 3)))
        per, dp, dn = scratch["pairs"]
        sums, crossed, stalled = scratch["sums"], scratch["crossed"], scratch["stalled"]
        out_p, out_n, out_vel, out_acc = scratch["motion"]  # copied into the team's arrays
        # Kept by the team after the step: new arrays.
        target_rate, contributing = np.empty(N), np.empty(N, dtype=np.bool_)
        fractions, lim, band = self.line_search
        gamma = team.gamma if team.gamma is not None else team._no_truth
        if others is None:
            others_ = scratch["no_others"]
        else:
            others_ = np.ascontiguousarray(others, dtype=np.float64).reshape(-1, 3)
        flags = self.kernel(
            kind,
            prm,
            team.q,
            team.m,
            a,
            lm,
            self.cprm,
            fractions,
            lim,
            band,
            self.mesh,
            self.move_prm,
            others_,
            team.p,
            team.n,
            team.velocity,
            team.acceleration,
            team.mode,
            team.homing,
            team.target,
            team.e_hat,
            team.contrib,
            gamma,
            team._scratch,
            team.C,
            team.contributed_total,
            team.n_unfinished,
            team.stuck,
            team.sync_request,
            team._heading,
            team._d_lb,
            team._watch_goal,
            team._watch_best,
            team._watch_since,
            float(team.t),
            per,
            dp,
            dn,
            sums,
            target_rate,
            contributing,
            crossed,
            stalled,
            out_p,
            out_n,
            out_vel,
            out_acc,
        )
        rate = sums[0].copy()  # the team keeps it (team.rate)
        team._pair_sums = (rate, sums[1], sums[2])
        if flags == EVENT:
            return a, lm, per, dp, dn
        team.rate, team.target_rate, team.contributing = rate, target_rate, contributing
        team.step_mode = team.mode.copy()
        team.t += team.config.dt
        if flags & DROPPED:
            team._drop_finished(np.flatnonzero(crossed))
        if flags & STALLED:
            team._replan_stalled(np.flatnonzero(stalled))
            return team._accesses()  # re-planning may change what the trigger tests
        return team._accesses() if flags & ACCESS else []
