"""Continuous controls, motion and safety of the chapter 7 controllers: velocity and turn
commands, barriers, sliding, the safety projection and the speed/turn limits.

One module because every safety step of a move (filters, slide, projection, displacement
and acceleration keepers) reads and corrects the others' result on the same state, in
one order; split, the order would be spread over files."""

from __future__ import annotations

import math

import numpy as np

from planner.planners.inspection.follow import FollowMixin
from planner.planners.inspection.config import DONE, GRADIENT, POSE
from planner.planners.inspection.kernels import separation_kernel, separation_numpy
from planner.planners.inspection.compiled_move import CompiledMove
from planner.planners.inspection.move_kernel import ACCELERATION_EXCESS
from planner.planners.inspection.kinematics import (
    _any_orthogonal,
    _band_tangent,
    _barrier_speed,
    _clip_pitch,
    _norm,
    _rotate,
    _saturate,
    _tangent,
    _unit,
)


def _limit_turn(n: np.ndarray, out: np.ndarray, limit: float) -> np.ndarray:
    """Axes ``(N, 3)``: ``out`` where it is within the angle ``limit`` of ``n``, else the
    axis at exactly that angle from ``n`` towards ``out`` in pitch-heading coordinates: the
    pitch moves towards ``out``'s by at most ``limit`` and the heading turns the same way
    as ``out``'s by what is left (closed form of ``cos(limit) = sin(a0) sin(a1) +
    cos(a0) cos(a1) cos(dheading)``). Its pitch lies between those of ``n`` and ``out``, so
    in the band when both are. Replaces a 30-step bisection on the turn rate."""
    cos_limit = math.cos(limit * (1.0 - 1e-9))
    far = np.flatnonzero(np.einsum("ij,ij->i", n, out) < cos_limit)
    if not len(far):
        return out
    nf, of = n[far], out[far]
    pitch0 = np.arcsin(np.clip(nf[:, 2], -1.0, 1.0))
    pitch_goal = np.arcsin(np.clip(of[:, 2], -1.0, 1.0))
    pitch1 = pitch0 + np.clip(pitch_goal - pitch0, -limit, limit)
    s0, c0, s1, c1 = np.sin(pitch0), np.cos(pitch0), np.sin(pitch1), np.cos(pitch1)
    cos_dh = (cos_limit - s0 * s1) / np.maximum(c0 * c1, 1e-300)
    dh = np.arccos(np.clip(cos_dh, -1.0, 1.0))
    h0 = np.arctan2(nf[:, 1], nf[:, 0])
    h_goal = np.arctan2(of[:, 1], of[:, 0])
    turn = np.angle(np.exp(1j * (h_goal - h0)))  # signed heading change, (-pi, pi]
    heading = np.where(c0 < 1e-9, h_goal, h0 + np.sign(turn) * np.minimum(dh, np.abs(turn)))
    res = out.copy()
    res[far] = np.column_stack([c1 * np.cos(heading), c1 * np.sin(heading), s1])
    return res


ASCENT_FRACTIONS = np.array([1.0, 0.5, 0.25, 0.125, 0.0625, 0.0])
"""Step fractions the gradient flow's line search tries, longest first."""


_ACCELERATION_EXCESS = tuple(ACCELERATION_EXCESS.tolist())
"""Multiples of a_max tried, in order, when the step within a_max is not safe."""


class MotionMixin(FollowMixin):
    """Controls, motion and safety of :class:`InspectionTeam` (state lives there)."""

    # ------------------------------------------------------------------ continuous controls

    def _controls(self, gp: np.ndarray, gn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg, veh = self.config, self.vehicle
        N = self.N
        v = np.zeros((N, 3))
        ndot = np.zeros((N, 3))
        grad = self.mode == GRADIENT
        self._heading[:] = np.nan
        if self._controls_kernel is not None and grad.all():
            # The gradient flow of every agent (the thesis scenario's whole run): one call.
            lo, hi = self.band if self.band is not None else (-1.0, 1.0)
            return self._controls_kernel(
                self.n, gp, gn, cfg.gain_p, cfg.gain_n, veh.v_max, veh.omega_max, self.band is not None, lo, hi, v, ndot
            )
        limits = self._limit_controls_kernel
        if grad.any() and limits is None:
            v[grad] = _saturate(cfg.gain_p * gp[grad], veh.v_max)
            ndot[grad] = _saturate(cfg.gain_n * _tangent(self.n[grad], gn[grad]), veh.omega_max)
        held = np.zeros(N, dtype=bool)
        if limits is not None:
            # Pose mode at its goal pose's approach (no route, not rotating): the kernel's.
            held = (self.mode == POSE) & ~self.homing & ~self.rotating
            held &= np.fromiter((r is None for r in self.routes), dtype=bool, count=N)
        for i in np.flatnonzero(~grad & ~held).tolist():
            if self.mode[i] == DONE:
                continue
            if self._follow_controls(i, v, ndot):  # warm start: a leg of the plan (follow.py)
                continue
            if self.homing[i]:
                goal, n_goal = self.homes[i], None
            else:
                goal, n_goal = self.goal_p[i], self.goal_n[i]
            route = self.routes[i]
            if route is not None:
                tol = max(1.5 * veh.v_max * cfg.dt, 1e-3)
                while self.route_k[i] < len(route) - 1 and np.linalg.norm(route[self.route_k[i]] - self.p[i]) < tol:
                    self.route_k[i] += 1
                w = route[self.route_k[i]]
                if self.route_k[i] == len(route) - 1:  # last leg: the ordinary controller
                    self.routes[i] = None
                    if not self.homing[i]:
                        self.mode[i] = POSE
                    v[i] = cfg.pose_gain * (goal - self.p[i])
                else:
                    d = w - self.p[i]
                    v[i] = veh.v_max * d / max(np.linalg.norm(d), 1e-12)
                    goal = w
            elif self.homing[i]:
                dist = max(float(np.linalg.norm(goal - self.p[i])), 1e-12)
                # Full speed, then a braking approach (sqrt(a_max d): half the deceleration
                # the vehicle has, room for the jerk limit) so that it stops at home.
                speed = veh.v_max if not cfg.limit_acceleration else min(veh.v_max, math.sqrt(veh.a_max * dist))
                v[i] = speed * (goal - self.p[i]) / dist
            else:
                v[i] = cfg.pose_gain * (goal - self.p[i])
            self._heading[i] = goal
            if n_goal is not None:
                if self.rotating[i] and (self.n[i] @ n_goal >= -cfg.varsigma or self._yaw_aligned(i, n_goal)):
                    self.rotating[i] = False
                if self.rotating[i]:
                    ndot[i] = veh.omega_max * np.cross(self.rot_axis[i], self.n[i])
                else:
                    ndot[i] = _tangent(self.n[i][None], n_goal[None])[0]
        if limits is not None:  # the gradient rows, the limits and the band in one call
            lo, hi = self.band if self.band is not None else (-1.0, 1.0)
            gain_p, gain_n = cfg.gain_p, cfg.gain_n
            return limits(
                self.n,
                gp,
                gn,
                grad,
                held,
                self.p,
                self.goal_p,
                self.goal_n,
                cfg.pose_gain,
                gain_p,
                gain_n,
                veh.v_max,
                veh.omega_max,
                self.band is not None,
                lo,
                hi,
                v,
                ndot,
                self._heading,
            )
        moving = self.mode != GRADIENT
        v[moving] = _saturate(v[moving], veh.v_max)
        ndot[moving] = _saturate(ndot[moving], veh.omega_max)
        # The gimbal's pitch range: no turning out of it at its edge. Like the speed limit,
        # this can stop an ascent (the rate then stays flat; it never decreases by it).
        ndot = _band_tangent(self.n, ndot, self.band)
        return v, ndot

    def _watch_progress(self) -> None:
        """Re-plan for every goal-directed agent that has not got 0.25 m closer to the point
        it flies to (waypoint or goal) within ``stall_timeout``: whatever holds it (a UAV
        that does not give way, a route leg the safety shell cuts off), a fresh route from
        where it is, or another view of its target, gets it going again."""
        if self._watch_kernel is not None:
            stalled = np.zeros(self.N, dtype=bool)
            near = max(0.5, 2 * self.vehicle.v_max * self.config.dt)
            if self._watch_kernel(
                self._heading,
                self.p,
                self.mode,
                self._watch_goal,
                self._watch_best,
                self._watch_since,
                self.t,
                near,
                self.config.stall_timeout,
                stalled,
            ):
                self._replan_stalled(np.flatnonzero(stalled))
            return
        heading = self._heading
        active = np.isfinite(heading[:, 0]) & (self.mode != DONE)
        if not active.any():  # nobody flies to a point (the gradient flow): every watch resets
            self._watch_goal[:] = heading
            self._watch_best[:] = np.inf
            self._watch_since[:] = self.t
            return
        d = np.full(self.N, np.inf)
        d[active] = _norm(heading[active] - self.p[active])
        # Agents at their goal (pose mode holding its target) are not stalled.
        active &= d > max(0.5, 2 * self.vehicle.v_max * self.config.dt)
        same = np.all(heading == self._watch_goal, axis=1)
        reset = ~active | ~same | (d < self._watch_best - 0.25)
        self._watch_goal[reset] = heading[reset]
        self._watch_best[reset] = d[reset]
        self._watch_since[reset] = self.t
        self._replan_stalled(np.flatnonzero(active & (self.t - self._watch_since >= self.config.stall_timeout - 1e-9)))

    def _replan_stalled(self, stalled: np.ndarray) -> None:
        """The re-planning of :meth:`_watch_progress` for the agents ``stalled``."""
        for i in stalled.tolist():
            # Counted, not a warning: among busy neighbours it is part of normal flight.
            self.replans[i] += 1
            if self.homing[i]:
                self._set_route(i, self.homes[i], force=True)
            elif self._follows(i):
                # Warm start, holding a stop of the plan (follow.py): a route to its viewpoint.
                self._aim(i, force_route=True)
            else:
                self._retarget_t[i] = -np.inf
                if not self._avoid_occupied_goal(i, stalled=True):
                    self._aim(i, force_route=True)
            self._watch_goal[i] = np.nan
            self._watch_since[i] = self.t

    # ------------------------------------------------------------------ motion + safety

    def _move(self, v: np.ndarray, ndot: np.ndarray, others: np.ndarray | None) -> None:
        cfg, veh = self.config, self.vehicle
        move = self._move_args()
        if move is not None:
            move.step(self, v, ndot, others, self._keepers)
            self._land()
            return
        v = v + self._barriers(others, v)
        v = _saturate(v, veh.v_max)
        v[self.mode == DONE] = 0.0
        if cfg.limit_acceleration:
            v = self._limit_acceleration(v, np.arange(self.N))
        if cfg.safety_filter == "velocity":
            v = self._separation_filter(v, others)
        v = self._slide(v)
        step = v * cfg.dt
        p_old = self.p.copy()
        self.p = self.p + step
        self._d_lb -= _norm(step)
        self.n = self._turn(self.n, ndot, cfg.dt)
        self._project(np.ones(self.N, dtype=bool), others)
        self._keepers(p_old, others)
        self._land()

    def _keepers(self, p_old: np.ndarray, others: np.ndarray | None) -> None:
        """The displacement and acceleration keepers of a step from ``p_old (N, 3)``, then
        the velocities and accelerations it flew."""
        self._limit_displacement(p_old)
        if self.config.limit_acceleration:
            self._keep_acceleration(p_old, others)
        velocity = (self.p - p_old) / self.config.dt
        self.acceleration = (velocity - self.velocity) / self.config.dt
        self.velocity = velocity

    def _move_args(self) -> CompiledMove | None:
        """The team's compiled motion step (:class:`CompiledMove`), built at the first call;
        None when the numpy :meth:`_move` runs."""
        if not hasattr(self, "_move_cache"):
            self._move_cache = CompiledMove.for_team(self, self._approach_rate())
        return self._move_cache

    def _land(self) -> None:
        """Returning agents land when close to home."""
        cfg = self.config
        if not self.homing.any():
            return
        for i in np.flatnonzero(self.homing & (self.mode != DONE)):
            if np.linalg.norm(self.p[i] - self.homes[i]) <= max(cfg.home_tolerance, self.vehicle.v_max * cfg.dt):
                self.mode[i] = DONE
                self.landed_t[i] = self.t + cfg.dt

    def _limit_acceleration(self, v: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The commanded velocities ``v: (K, 3)`` of agents ``rows: (K,)`` as the vehicle can
        fly them from its current velocity and acceleration: the acceleration towards the
        command is ``(v - velocity) / tau`` (``tau`` = the step, or the time the jerk limit
        needs to take a_max away, so the command is met without overshoot), at most
        ``a_max`` and moved from the previous step's by at most ``jerk_max dt``. The speed
        limit still holds (both ends of the move lie in the ball of radius v_max)."""
        cfg, veh = self.config, self.vehicle
        dt = cfg.dt
        vel = self.velocity[rows]
        jerk_max = veh.j_max if cfg.jerk_max is None else cfg.jerk_max
        if jerk_max <= 0:
            return vel + _saturate(v - vel, veh.a_max * dt)
        tau = max(dt, 2.0 * veh.a_max / jerk_max)
        wanted = _saturate((v - vel) / tau, veh.a_max)
        acc = self.acceleration[rows]
        acc = _saturate(acc + _saturate(wanted - acc, jerk_max * dt), veh.a_max)
        return _saturate(vel + acc * dt, veh.v_max)

    def _ascent_line_search(
        self,
        a: np.ndarray,
        lm: np.ndarray,
        rate: np.ndarray,
        gp: np.ndarray,
        gn: np.ndarray,
        v: np.ndarray,
        ndot: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Step control of the gradient flow: the longest fraction of the ascent step
        ``(v, ndot)`` among ``ASCENT_FRACTIONS`` whose end pose raises the agent's rate by at
        least half the first-order prediction (Armijo's condition with c = 1/2, which on a
        quadratic never steps past the maximum), else the candidate with the highest rate.

        ``a, lm: (P,)`` the pairs evaluated this step, ``rate: (N,)``, ``gp, gn: (N, 3)`` the
        rate's gradients. With ``limit_acceleration`` the candidates are the velocities the
        acceleration limit lets the agent fly (from its current velocity towards each
        fraction), so the chosen step is the one flown. Without step control a saturated
        step (v_max dt) jumps over the maximum of the rate and back every step
        (chattering; thesis scenario: a reversal on 89 % of the gradient steps, |a| = 10 m/s2
        where a_max = 2)."""
        grad = np.flatnonzero((self.mode == GRADIENT) & (rate > 0))
        if not len(grad):
            return v, ndot
        dt = self.config.dt
        if self._pair_kernels is not None:
            return self._ascent_line_search_compiled(grad, a, lm, rate, gp, gn, v, ndot)
        fractions = ASCENT_FRACTIONS
        K = len(fractions)
        G = len(grad)
        row = np.full(self.N, -1)
        row[grad] = np.arange(G)
        keep = row[a] >= 0
        vc = fractions[None, :, None] * v[grad][:, None, :]  # (G, K, 3)
        if self.config.limit_acceleration:
            vc = self._limit_acceleration(vc.reshape(-1, 3), np.repeat(grad, K)).reshape(G, K, 3)
        nd = fractions[None, :, None] * ndot[grad][:, None, :]  # (G, K, 3)
        # Position steps at the current axis and axis steps at the current position: the
        # two parts of the step are controlled separately (a turn that overshoots must not
        # hold back a translation that does not).
        p_now = np.repeat(self.p[grad], K, axis=0)
        n_now = np.repeat(self.n[grad], K, axis=0)
        pc = p_now + vc.reshape(-1, 3) * dt
        if self._turn_kernel is not None:
            lo, hi = self.band if self.band is not None else (-1.0, 1.0)
            nc = self._turn_kernel(
                n_now, nd.reshape(-1, 3), dt, self.band is not None, lo, hi, False, -1.0, np.empty_like(n_now)
            )
        else:
            nc = _clip_pitch(_rotate(n_now, nd.reshape(-1, 3), dt), self.band)
        rows, lms = row[a[keep]], lm[keep]
        r0 = rate[grad, None]
        tol = 1e-12 * np.abs(r0)
        # Armijo's thresholds of every candidate: the rate must reach them.
        thr_p = r0 + 0.5 * dt * np.einsum("gkj,gj->gk", vc, gp[grad]) - tol
        thr_n = r0 + 0.5 * dt * np.einsum("gkj,gj->gk", nd, gn[grad]) - tol
        both = self._pair_rates(rows, lms, np.vstack([pc, p_now]), np.vstack([n_now, nc]), K, n_blocks=2)
        rate_p, rate_n = both[: G * K].reshape(G, K), both[G * K :].reshape(G, K)
        ok_p, ok_n = rate_p >= thr_p, rate_n >= thr_n
        pick_p = np.where(ok_p.any(axis=1), np.argmax(ok_p, axis=1), np.argmax(rate_p, axis=1))
        pick_n = np.where(ok_n.any(axis=1), np.argmax(ok_n, axis=1), np.argmax(rate_n, axis=1))
        v, ndot = v.copy(), ndot.copy()
        v[grad] = vc[np.arange(G), pick_p]
        ndot[grad] = nd[np.arange(G), pick_n]
        return v, ndot

    def _ascent_line_search_compiled(
        self,
        grad: np.ndarray,
        a: np.ndarray,
        lm: np.ndarray,
        rate: np.ndarray,
        gp: np.ndarray,
        gn: np.ndarray,
        v: np.ndarray,
        ndot: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_ascent_line_search` in one compiled call (kernels.line_search_kernel; the
        numpy method is its reference): the same candidates, thresholds and choice, each
        agent's candidates evaluated in order until one passes."""
        lim_array, band_array = self._line_search_arrays()
        kind, prm = self._pair_model
        out = (v.copy(), ndot.copy())
        self._pair_kernels[1](
            kind,
            prm,
            self.p,
            self.n,
            self.q,
            self.m,
            lm,
            np.searchsorted(a, np.arange(self.N + 1)),  # pairs are in agent order
            grad,
            np.ascontiguousarray(v),
            np.ascontiguousarray(ndot),
            rate,
            gp,
            gn,
            self.velocity,
            self.acceleration,
            ASCENT_FRACTIONS,
            lim_array,
            band_array,
            out,
        )
        return out

    def _line_search_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lim, band)`` of kernels.line_search_kernel: ``(acc_mode, dt, tau, a_max,
        jerk_max dt, v_max)`` and ``(has_band, lo, hi)``, built once (constant for the team)."""
        limits = getattr(self, "_line_search_limits", None)
        if limits is None:
            cfg, veh = self.config, self.vehicle
            dt = cfg.dt
            jerk_max = veh.j_max if cfg.jerk_max is None else cfg.jerk_max
            if not cfg.limit_acceleration:
                lim = (0.0, dt, dt, veh.a_max, 0.0, veh.v_max)
            elif jerk_max <= 0:
                lim = (1.0, dt, dt, veh.a_max, 0.0, veh.v_max)
            else:
                lim = (2.0, dt, max(dt, 2.0 * veh.a_max / jerk_max), veh.a_max, jerk_max * dt, veh.v_max)
            band = (1.0, *self.band) if self.band is not None else (0.0, -1.0, 1.0)
            limits = self._line_search_limits = (np.array(lim), np.array(band))
        return limits

    def _turn(self, n: np.ndarray, ndot: np.ndarray, dt: float) -> np.ndarray:
        """Rotate the axes ``n: (N, 3)`` by ``ndot`` for ``dt``, then back into the gimbal's
        pitch band (a step that started inside the band can cross its edge by a sliver);
        see :func:`_limit_turn` for the axes that clipping moved further than
        ``omega_max dt`` from ``n``."""
        if self._turn_kernel is not None:
            lo, hi = self.band if self.band is not None else (-1.0, 1.0)
            return self._turn_kernel(
                n, ndot, dt, self.band is not None, lo, hi, True, self.vehicle.omega_max * dt, np.empty_like(n)
            )
        out = _clip_pitch(_rotate(n, ndot, dt), self.band, heading=n)
        if self.band is None:
            return out
        return _limit_turn(n, out, self.vehicle.omega_max * dt)

    def _slide(self, v: np.ndarray) -> np.ndarray:
        """Remove the part of ``v: (N, 3)`` that would take an agent inside the sample
        safety distance within this step (it slides along the safety shell instead of
        being pushed back by the projection); the descent towards the floor is limited the
        same way. Removing a component never lengthens v.
        With ``safety_filter="velocity"`` the approach speed falls linearly with the
        distance left, at a rate the vehicle's a_max allows (see :meth:`_approach_rate`);
        with ``"barrier"`` it is cut in the last step (``kappa = 1 / dt``)."""
        kappa = self._approach_rate()
        if self.floor is not None:
            # The floor is a barrier like the shell: the descent speed falls with the height
            # left above it (a projection onto it alone stops a descent in one step).
            allowed_down = kappa * np.maximum(self.p[:, 2] - self.floor, 0.0)
            v = v.copy()
            v[:, 2] = np.maximum(v[:, 2], -allowed_down)
        if self.surface is None:
            return v
        near = np.flatnonzero(self._d_lb < self.d_safe + self.vehicle.v_max / kappa)
        if not len(near):
            return v
        # The part of the surface ahead (a face rising in front while the agent slides along
        # another, in a concave corner) is not the closest yet: its constraint, from the
        # closest point to where the agent would be in 1 / kappa, would otherwise start only
        # when that face becomes the closest and cut the approach in one step. One query
        # for both points (each call has a fixed cost well above a point's).
        ahead = self.p[near] + v[near] / kappa
        d, c, _ = self.surface.closest(np.vstack([self.p[near], ahead]))
        d, c, c_ahead = d[: len(near)], c[: len(near)], c[len(near) :]
        self._d_lb[near] = d
        u = (self.p[near] - c) / np.maximum(d, 1e-12)[:, None]
        u_ahead = ahead - c_ahead
        u_ahead /= np.maximum(_norm(u_ahead), 1e-12)[:, None]
        d_ahead = np.einsum("ij,ij->i", self.p[near] - c_ahead, u_ahead)  # to its tangent plane
        v = v.copy()
        vn = v[near]
        for _ in range(2):  # cyclic projection on the two half-spaces
            for normal, dist in ((u, d), (u_ahead, d_ahead)):
                # Allowed approach speed kappa (d - d_safe): d decays at most exponentially
                # towards d_safe (a discrete control barrier function), no overshoot as kappa dt <= 1.
                allowed = -kappa * np.maximum(dist - self.d_safe, 0.0)
                cut = np.minimum(np.einsum("ij,ij->i", vn, normal) - allowed, 0.0)
                vn -= cut[:, None] * normal
        v[near] = vn
        return v

    def _limit_displacement(self, p_old: np.ndarray) -> None:
        """Keep the speed limit after the safety projection: a projected step longer than
        ``v_max dt`` is shortened along itself; if the shortened point is not safe the agent
        holds its (safe) previous position for this step."""
        lim = self.vehicle.v_max * self.config.dt
        disp = self.p - p_old
        length = _norm(disp)
        over = np.flatnonzero(length > lim)
        if not len(over):
            return
        cand = p_old[over] + disp[over] * (lim / length[over])[:, None]
        for _ in range(3):
            # Shortened points may dip under the safety distance (curved surface): push
            # them out again and re-shorten, slightly more each time.
            ok = self._clear_of_structure(cand)
            if ok.all():
                break
            bad = ~ok
            cand[bad] = self._safe_points(cand[bad])
            step = cand[bad] - p_old[over][bad]
            cand[bad] = p_old[over][bad] + _saturate(step, lim * (1 - 1e-3))
        else:
            ok = self._clear_of_structure(cand)
        self.p[over] = np.where(ok[:, None], cand, p_old[over])  # last resort: hold this step
        self._d_lb[over] = -np.inf

    def _keep_acceleration(self, p_old: np.ndarray, others: np.ndarray | None) -> None:
        """Keep ``a_max`` after the safety filters and the projection: an agent whose flown
        velocity changed by more than ``a_max dt`` this step (the slide along a curved shell,
        a separation cut, a projection or a held step) flies instead the velocity within
        ``a_max dt`` of its previous one that is nearest to the safe one, when that position
        is safe too (floor, clearance, separation from every other UAV's new position). When
        it is not, the smallest excess of :data:`_ACCELERATION_EXCESS` that is safe (the
        statue's concave corners: 2.15 m/s^2 against 2 when safety had the last word at once);
        else safety has the last word. Two passes: an agent clamped in the first may make
        room for a neighbour in the second."""
        veh, dt = self.vehicle, self.config.dt
        limit = veh.a_max * dt
        for _ in range(2):
            flown = (self.p - p_old) / dt
            change = flown - self.velocity
            over = np.flatnonzero((_norm(change) > limit * (1 + 1e-6)) & (self.mode != DONE))
            if not len(over):
                return
            for excess in _ACCELERATION_EXCESS:
                cand = p_old[over] + (self.velocity[over] + _saturate(change[over], limit * excess)) * dt
                ok = self._safe_positions(cand, over, others)
                self.p[over[ok]] = cand[ok]
                self._d_lb[over[ok]] = -np.inf
                over = over[~ok]
                if not len(over):
                    break

    def _clear_of_structure(self, cand: np.ndarray) -> np.ndarray:
        """``cand: (K, 3)`` -> ``(K,)`` bool: above the floor and clear of the surface."""
        ok = np.ones(len(cand), dtype=bool)
        if self.floor is not None:
            ok &= cand[:, 2] >= self.floor - 1e-12
        if self.surface is not None and len(cand):
            ok &= self.surface.distance(cand) >= self.d_safe
        return ok

    def _safe_positions(self, cand: np.ndarray, agents: np.ndarray, others: np.ndarray | None) -> np.ndarray:
        """``cand: (K, 3)`` new positions of ``agents: (K,)`` -> ``(K,)`` bool: above the
        floor, clear of the surface and separated from every other UAV's current position."""
        ok = self._clear_of_structure(cand)
        if self.sep_safe > 0 and len(agents):
            trial = self.p.copy()
            trial[agents] = cand
            pts = trial if others is None or len(others) == 0 else np.vstack([trial, others])
            gap = np.linalg.norm(cand[:, None, :] - pts[None, :, :], axis=2)
            gap[np.arange(len(agents)), agents] = np.inf
            ok &= gap.min(axis=1) >= self.sep_safe
        return ok

    def _approach_rate(self) -> float:
        """``kappa``, 1/s: the safety filters let an agent close a gap ``h`` at most at
        ``kappa h``. ``a_max / v_max`` (a full-speed approach then slows at <= a_max, so the
        filter does not break the acceleration limit), never above ``1 / dt`` (no
        overshoot of the shell in one step); the barrier filter keeps its ``1 / dt``."""
        dt = self.config.dt
        if self.config.safety_filter == "barrier":
            return 1.0 / dt
        return min(1.0 / dt, self.vehicle.a_max / self.vehicle.v_max)

    def _separation_filter(self, v: np.ndarray, others: np.ndarray | None) -> np.ndarray:
        """Velocities ``(N, 3)``: ``v`` without the part that would close the gap ``h`` to
        another UAV faster than its share of ``kappa h`` (``safety_filter="velocity"``, a
        control barrier function on each pair: half each inside the team, all of it against
        a landed team member or a UAV outside the team). Only approach components are cut,
        so the gradient flow is never pushed back and forth at a barrier's edge (the
        cause of the chattering of the radial barrier field)."""
        if self.sep_safe <= 0 or self.N + (0 if others is None else len(others)) < 2:
            return v
        pts = self.p if others is None or len(others) == 0 else np.vstack([self.p, others])
        share = np.ones((self.N, len(pts)))
        share[:, : self.N] = np.where((self.mode == DONE)[None, :], 1.0, 0.5)
        # Half the shell's rate: a pair closes at up to 2 v_max and a neighbour held by its own
        # a_max may not take its share of the cut, so each keeps half its a_max in reserve
        # (the turbine: 2.21 m/s^2 against 2 with the full rate).
        kappa = 0.5 * self._approach_rate()
        # Cyclic projection on the half-spaces of the neighbours in reach (converges into
        # their intersection; cutting all at once over-corrects between several neighbours
        # and flips the velocity every step).
        # One-agent teams (an agent process of a distributed run) keep numpy: importing
        # numba would pause a process that must heartbeat from its first step.
        if separation_kernel.enabled and self.N > 1:
            return separation_kernel(
                self.p, pts, np.ascontiguousarray(v), share, self.sep_safe, kappa, self.vehicle.v_max, np.empty_like(v)
            )
        return separation_numpy(self.p, pts, v, share, self.sep_safe, kappa, self.vehicle.v_max)

    def _barriers(self, others: np.ndarray | None, v: np.ndarray) -> np.ndarray:
        """Barrier velocities ``(N, 3)`` near the structure and near other UAVs, for the
        commanded velocities ``v: (N, 3)``. With ``safety_filter="velocity"`` only the
        sideways detour term (:meth:`_detour`) is added here; the approach limits are
        :meth:`_separation_filter` and :meth:`_slide`."""
        cfg, veh = self.config, self.vehicle
        push = np.zeros((self.N, 3))
        radial = cfg.safety_filter == "barrier"
        if radial and self.surface is not None and cfg.barrier_width > 0:
            # Only the gradient flow needs it: pose targets and roadmap routes are safe by
            # construction (and the projection guards every sample), while a barrier there
            # would hold the agent off targets that sit at the safety distance.
            near = np.flatnonzero((self._d_lb < self.d_safe + cfg.barrier_width) & (self.mode == GRADIENT))
            if len(near):
                d, c, _ = self.surface.closest(self.p[near])
                self._d_lb[near] = d
                speed = _barrier_speed(d - self.d_safe, cfg.barrier_width, cfg.barrier_gain, veh.v_max)
                u = (self.p[near] - c) / np.maximum(d, 1e-12)[:, None]
                push[near] += speed[:, None] * u
        # The velocity filter adds only the detour term, for goal-directed agents.
        detours = radial or np.isfinite(self._heading[:, 0]).any()
        if self.sep_safe > 0 and cfg.barrier_width > 0 and detours:
            pts = self.p if others is None or len(others) == 0 else np.vstack([self.p, others])
            diff = self.p[:, None, :] - pts[None, :, :]
            dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
            dist[np.arange(self.N), np.arange(self.N)] = np.inf
            speed = _barrier_speed(dist - self.sep_safe, cfg.barrier_width, cfg.barrier_gain, veh.v_max)
            speed[~np.isfinite(dist)] = 0.0
            if radial:
                push += np.einsum("ij,ijk->ik", speed / np.maximum(dist, 1e-12), diff)
            push += self._detour(diff, dist, speed, v)
        return push

    def _detour(self, diff: np.ndarray, dist: np.ndarray, speed: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Sideways barrier term ``(N, 3)`` that takes a goal-directed agent (pose, transit,
        homing) around a UAV standing between it and the point it flies to.

        ``diff: (N, K, 3)`` offsets from the K UAVs, ``dist, speed: (N, K)`` their distances
        and radial barrier speeds, ``v: (N, 3)`` the commanded velocities. The radial push
        alone grows without bound, so flying straight at a UAV that does not move (a
        finished one hovering, a slow one in a distributed run) ends in a dead stop where
        the push equals v_max (a saddle, but an exact one on the line). The term is as
        strong as the radial push, along the part of ``v`` across the line to the other
        UAV, or to the agent's left (about +z) when it flies straight at it; head-on pairs
        thus pass each other on opposite sides. Gradient-mode agents get none (their flow
        is the seed's ascent)."""
        out = np.zeros((self.N, 3))
        goal = self._heading
        rows = np.flatnonzero(np.isfinite(goal[:, 0]) & (speed > 0).any(axis=1))
        for i in rows:
            u = diff[i] / np.maximum(dist[i], 1e-12)[:, None]  # (K, 3) away from them
            to_goal = goal[i] - self.p[i]
            # Only UAVs the agent approaches and that stand before its goal, or whose safety
            # sphere the straight way to it enters (two UAVs holding on both sides of the
            # way wedge an agent whose goal is nearer than they are).
            offset = -diff[i]  # (K, 3) towards them
            along = np.clip(offset @ to_goal / max(float(to_goal @ to_goal), 1e-12), 0.0, 1.0)
            way = _norm(offset - along[:, None] * to_goal[None, :])
            ahead = (speed[i] > 0) & (u @ v[i] < 0) & ((-(u @ to_goal) > dist[i]) | (way < self.sep_safe))
            if not ahead.any():
                continue
            uk = u[ahead]
            side = v[i][None, :] - (uk @ v[i])[:, None] * uk  # part of v across the line
            head_on = _norm(side) < 0.05 * max(float(np.linalg.norm(v[i])), 1e-12)
            if head_on.any():
                left = np.cross(uk[head_on], np.array([0.0, 0.0, 1.0]))  # agent's left, about +z
                vertical = _norm(left) < 1e-6
                if vertical.any():
                    left[vertical] = _any_orthogonal(uk[head_on][vertical][0])
                side[head_on] = left
            out[i] = np.einsum("k,kj->j", speed[i, ahead], _unit(side))
        return out

    def _project(self, which: np.ndarray, others: np.ndarray | None = None) -> None:
        """Safety projection: clearance from the surface, floor, separation."""
        for _ in range(3):
            changed = False
            if self.floor is not None:
                low = self.p[:, 2] < self.floor
                if low.any():
                    self.p[low, 2] = self.floor
                    changed = True
            if self.surface is not None:
                check_ = np.flatnonzero(which & (self._d_lb < self.d_safe))
                if len(check_):
                    d, c, normal = self.surface.closest(self.p[check_])
                    self._d_lb[check_] = d
                    bad = d < self.d_safe
                    if bad.any():
                        idx = check_[bad]
                        u = self.p[idx] - c[bad]
                        nu = _norm(u)
                        u = np.where(nu[:, None] > 1e-9, u / np.maximum(nu, 1e-12)[:, None], normal[bad])
                        self.p[idx] = c[bad] + u * (self.d_safe * (1 + 1e-6))
                        self._d_lb[idx] = -np.inf  # re-check: another part may now be nearer
                        changed = True
            if self.sep_safe > 0 and self.N + (0 if others is None else len(others)) > 1:
                changed |= self._separate(others)
            if not changed:
                break

    def _separate(self, others: np.ndarray | None) -> bool:
        """Move pairs closer than the safety separation apart (half each; all of it when
        the other UAV is outside the team)."""
        n_in = self.N
        pts = self.p if others is None or len(others) == 0 else np.vstack([self.p, others])
        diff = self.p[:, None, :] - pts[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        dist[np.arange(n_in), np.arange(n_in)] = np.inf
        deficit = np.where(dist < self.sep_safe, self.sep_safe * (1 + 1e-6) - dist, 0.0)
        if not deficit.any():
            return False
        share = np.ones_like(dist)
        share[:, :n_in] = 0.5
        share[:, :n_in][self.mode == DONE, :] = 0.0  # landed agents do not move ...
        share[:, :n_in][:, self.mode == DONE] = 1.0  # ... the other one moves all the way
        share[np.ix_(self.mode == DONE, self.mode == DONE)] = 0.5
        safe_dist = np.maximum(dist, 1e-9)
        u = diff / safe_dist[:, :, None]
        coincident = dist < 1e-9
        if coincident.any():
            u[coincident] = np.array([1.0, 0, 0])
        moved = np.einsum("ij,ijk->ik", deficit * share, u)
        self.p = self.p + moved
        self._d_lb -= _norm(moved)
        return True
