"""A straightforward reference implementation of the chapter 7 inspection controllers.

One Python loop over agents, one over landmarks, scalar arithmetic per (agent, landmark)
pair, no spatial index, no vectorisation: the way the algorithm reads in the seed (eqs
7.1, 7.6, 7.11-7.12, 7.16, 7.18-7.19, 7.21-7.22 with the DESIGN §4.1/§5 sign
corrections). It exists only to measure the speed-up of :mod:`planner.planners.inspection` and to
cross-check it (``tests/planner/planners/test_inspection_reference.py``); it knows nothing about
structures, clearance or separation, so compare it with ``InspectionTeam(...,
surface=None)`` and ``min_separation = 0``.

Usage::

    ref = ReferenceInspection(q, m, starts, dirs, r=1.0, R=2.0, config=cfg, v_max=1.0, omega_max=1.0)
    while not ref.all_done and ref.t < cfg.t_max:
        ref.step()
"""

from __future__ import annotations

import math

GRADIENT, POSE, DONE, TRANSIT = 0, 1, 2, 3  # the codes of planner.scenario.MODE_NAMES

SEED_DYNAMICS = {"ascent_line_search": False, "limit_acceleration": False, "safety_filter": "barrier"}
"""InspectionConfig options that make InspectionTeam run the seed's controllers as printed
(plain explicit Euler steps of 7.18, no acceleration limit): what this reference implements."""


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _scale(a, s):
    return [a[0] * s, a[1] * s, a[2] * s]


def _add(a, b):
    return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _norm(a):
    return math.sqrt(_dot(a, a))


def _saturate(v, limit):
    nv = _norm(v)
    return _scale(v, limit / nv) if nv > limit else v


def _tangent(n, g):
    return _sub(g, _scale(n, _dot(n, g)))


def perception(p, n, q, m, r, R):
    """Seed eqs 7.21-7.22 for one pair: ``(per, dper_dp, dper_dn)``."""
    d = [q[0] - p[0] - r * n[0], q[1] - p[1] - r * n[1], q[2] - p[2] - r * n[2]]
    s = _dot(d, n)
    dd = _dot(d, d)
    c = 1.0 / (r * r) - 1.0 / (R * R)
    f = 1.0 - dd / (R * R)
    if s <= 0:
        f -= c * s * s
    inc = -_dot(n, m)
    if f <= 0 or inc <= 0:
        return 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    f_p = _scale(d, 2.0 / (R * R))
    f_n = _scale(d, 2.0 * r / (R * R))
    if s <= 0:
        f_p = _add(f_p, _scale(n, 2.0 * c * s))
        f_n = _sub(f_n, _scale(_sub(d, _scale(n, r)), 2.0 * c * s))
    return f * inc, _scale(f_p, inc), _sub(_scale(f_n, inc), _scale(m, f))


def _rotate(n, ndot, dt):
    speed = _norm(ndot)
    if speed > 1e-12:
        u = _scale(ndot, 1.0 / speed)
        a = speed * dt
        n = _add(_scale(n, math.cos(a)), _scale(u, math.sin(a)))
    return _scale(n, 1.0 / _norm(n))


class ReferenceInspection:
    """The controllers of ``N`` agents and the cloud, one pair at a time."""

    def __init__(self, q, m, starts, dirs, *, r, R, config, v_max, omega_max):
        self.q = [list(map(float, x)) for x in q]
        self.m = [list(map(float, x)) for x in m]
        self.p = [list(map(float, x)) for x in starts]
        self.n = [_scale(list(map(float, x)), 1.0 / _norm(list(map(float, x)))) for x in dirs]
        self.homes = [list(x) for x in self.p]
        self.r, self.R = float(r), float(R)
        self.cfg = config
        self.v_max, self.omega_max = float(v_max), float(omega_max)
        N, M = len(self.p), len(self.q)
        self.N, self.M = N, M
        self.t = 0.0
        self.cloud = [float(config.C_star)] * M
        self.e_hat = [[float(config.C_star)] * M for _ in range(N)]
        self.contrib = [[0.0] * M for _ in range(N)]
        self.C = [0.0] * N
        self.n_unfinished = [M] * N
        self.mode = [GRADIENT] * N
        self.homing = [False] * N
        self.target = [-1] * N
        self.rotating = [False] * N
        self.rot_axis = [[0.0, 0.0, 0.0] for _ in range(N)]
        self.pose_since = [0.0] * N
        self.excluded = [set() for _ in range(N)]
        self.gamma = [0.0] * M
        self.events = []  # (t, agent, reason)
        self.p_star = [_add(q_, _scale(m_, self.r)) for q_, m_ in zip(self.q, self.m)]
        self.n_star = [_scale(m_, -1.0) for m_ in self.m]

    @property
    def all_done(self) -> bool:
        return all(mode == DONE for mode in self.mode)

    def step(self):
        cfg, dt, N, M = self.cfg, self.cfg.dt, self.N, self.M
        rates, gps, gns, pers = [], [], [], []
        for i in range(N):
            rate, gp, gn, per_i = 0.0, [0.0] * 3, [0.0] * 3, [0.0] * M
            if self.mode[i] != DONE and not self.homing[i]:
                for j in range(M):
                    if self.e_hat[i][j] <= 0:
                        continue
                    per, dp, dn = perception(self.p[i], self.n[i], self.q[j], self.m[j], self.r, self.R)
                    per_i[j] = per
                    rate += per
                    gp = _add(gp, dp)
                    gn = _add(gn, dn)
            rates.append(rate)
            gps.append(gp)
            gns.append(gn)
            pers.append(per_i)
        for i in range(N):
            self._switch(i, rates[i])
        controls = [self._control(i, gps[i], gns[i]) for i in range(N)]
        for i in range(N):
            for j in range(M):
                w = pers[i][j] * dt
                if w == 0.0:
                    continue
                old = self.e_hat[i][j]
                new = max(old - w, 0.0)
                self.e_hat[i][j] = new
                self.contrib[i][j] += w
                self.gamma[j] += w
                if old > 0 and new <= 0:
                    self.n_unfinished[i] -= 1
            self.C[i] += rates[i] * dt
        for i in range(N):
            v, ndot = controls[i]
            if self.mode[i] == DONE:
                v = [0.0, 0.0, 0.0]
            self.p[i] = _add(self.p[i], _scale(v, dt))
            self.n[i] = _rotate(self.n[i], ndot, dt)
            if self.homing[i] and self.mode[i] != DONE:
                if _norm(_sub(self.p[i], self.homes[i])) <= max(cfg.home_tolerance, self.v_max * dt):
                    self.mode[i] = DONE
        self.t += dt
        self._accesses()

    def _switch(self, i, rate):
        cfg = self.cfg
        if self.mode[i] == DONE or self.homing[i]:
            return
        if self.mode[i] == GRADIENT:
            if rate < cfg.epsilon and self.n_unfinished[i] > 0:
                self._enter_pose(i)
            return
        j = self.target[i]
        if self.e_hat[i][j] <= 0 or rate >= cfg.epsilon_prime:
            self._leave_pose(i)
        elif self.t - self.pose_since[i] > cfg.pose_timeout:
            self.excluded[i].add(j)
            self._leave_pose(i)
            if rate < cfg.epsilon:
                self._enter_pose(i)

    def _leave_pose(self, i):
        self.mode[i] = GRADIENT
        self.target[i] = -1
        self.rotating[i] = False

    def _enter_pose(self, i):
        best, best_d = -1, math.inf
        for pass_ in (0, 1):  # skip excluded targets unless nothing else is open
            for j in range(self.M):
                if self.e_hat[i][j] <= 0 or (pass_ == 0 and j in self.excluded[i]):
                    continue
                d = _norm(_sub(self.p_star[j], self.p[i]))
                if d < best_d:
                    best, best_d = j, d
            if best >= 0:
                break
        self.target[i] = best
        self.mode[i] = POSE
        self.pose_since[i] = self.t
        n_star = self.n_star[best]
        if _dot(self.n[i], n_star) < -self.cfg.varsigma:
            z = _cross(self.n[i], n_star)
            nz = _norm(z)
            if nz <= 1e-9:
                other = [1.0, 0.0, 0.0] if abs(self.n[i][0]) < 0.9 else [0.0, 1.0, 0.0]
                z = _cross(self.n[i], other)
                nz = _norm(z)
            self.rot_axis[i] = _scale(z, 1.0 / nz)
            self.rotating[i] = True
        else:
            self.rotating[i] = False

    def _control(self, i, gp, gn):
        cfg = self.cfg
        if self.mode[i] == GRADIENT:
            v = _saturate(_scale(gp, cfg.gain_p), self.v_max)
            ndot = _saturate(_scale(_tangent(self.n[i], gn), cfg.gain_n), self.omega_max)
            return v, ndot
        if self.mode[i] == DONE:
            return [0.0] * 3, [0.0] * 3
        if self.homing[i]:
            to = _sub(self.homes[i], self.p[i])
            return _saturate(_scale(to, self.v_max / max(_norm(to), 1e-12)), self.v_max), [0.0] * 3
        j = self.target[i]
        v = _saturate(_scale(_sub(self.p_star[j], self.p[i]), cfg.pose_gain), self.v_max)
        n_goal = self.n_star[j]
        if self.rotating[i] and _dot(self.n[i], n_goal) >= -cfg.varsigma:
            self.rotating[i] = False
        if self.rotating[i]:
            ndot = _scale(_cross(self.rot_axis[i], self.n[i]), self.omega_max)
        else:
            ndot = _tangent(self.n[i], n_goal)
        return v, _saturate(ndot, self.omega_max)

    def _accesses(self):
        cfg = self.cfg
        for i in range(self.N):
            if self.homing[i] or self.mode[i] == DONE:
                continue
            done = self.n_unfinished[i] == 0
            varsigma_prime = cfg.varsigma_prime if cfg.varsigma_prime is not None else 0.1 * cfg.C_star
            if not (done or self.C[i] >= varsigma_prime * (self.n_unfinished[i] + 1)):
                continue
            for j in range(self.M):
                self.cloud[j] = max(0.0, self.cloud[j] - self.contrib[i][j])
                self.e_hat[i][j] = self.cloud[j]
                self.contrib[i][j] = 0.0
            self.C[i] = 0.0
            self.n_unfinished[i] = sum(1 for e in self.cloud if e > 0)
            self.excluded[i].clear()
            self.events.append((self.t, i, "done" if done else "threshold"))
            if self.n_unfinished[i] == 0:
                self.target[i] = -1
                self.rotating[i] = False
                if cfg.return_home and _norm(_sub(self.p[i], self.homes[i])) > cfg.home_tolerance:
                    self.homing[i] = True
                    self.mode[i] = TRANSIT
                else:
                    self.mode[i] = DONE
            elif self.mode[i] in (POSE, TRANSIT) and self.e_hat[i][self.target[i]] <= 0:
                self._leave_pose(i)
