"""Straightforward per-landmark reference of the chapter 6 coverage simulation.

This is the loop-per-landmark implementation one would write first from the thesis (for
each agent, for each of its landmarks: footprint and gradient; for each landmark body:
barrier; for each landmark of a giver at a communication: compare two footprints), with
numpy only for the 3-vectors. It implements exactly the algorithm of
:func:`planner.planners.coverage.simulate` with the ``footprint6`` model -- same gains, saturation,
barrier step cap, trigger rule, cyclic recipients, handover, safety projection and
convergence test -- so :mod:`bench.coverage` can check that both give the same Gamma
history and then compare their speed. It is not used by the planner.
"""

from __future__ import annotations

import math

import numpy as np

from planner.planners.coverage import CoverageConfig
from planner.scenario import ScenarioError, VehicleLimits

__all__ = ["footprint_pair", "simulate_reference"]


def _g(w, u, alpha, beta):
    """g of eq. 6.10b for one offset ``w`` and direction ``u``: value, dg/dw, dg/du."""
    r = math.sqrt(float(np.dot(w, w)))
    uw = float(np.dot(u, w))
    g = alpha * r * r + beta * r * uw
    cos_part = uw / r if r > 0 else 0.0
    dg_dw = (2 * alpha + beta * cos_part) * w + beta * r * u
    dg_du = beta * r * w
    return g, dg_dw, dg_du


def footprint_pair(p, x, q, m, D, alpha, beta, gamma):
    """Footprint (6.10) of one landmark ``(q, m)`` (outward normal) seen from ``(p, x)``:
    ``(f, df/dp, df/dx)`` with 3-vectors."""
    g1, dg1_dw, dg1_du = _g(p + D * x - q, x, alpha, beta)
    f = -g1
    df_dp = -dg1_dw
    df_dx = -(D * dg1_dw + dg1_du)
    if gamma > 0:
        g2, dg2_dw, _ = _g(p - D * m - q, -m, alpha, beta)
        f -= gamma * g2
        df_dp = df_dp - gamma * dg2_dw
    return f, df_dp, df_dx


def _barrier(d, rho, smooth):
    d = max(d, 1e-9)
    if d > rho:
        return 0.0, 0.0
    phi = 1 / rho**2 - 1 / d**2
    slope = 2 / d**3
    if smooth:
        phi += 2 * (rho - d) / rho**3
        slope -= 2 / rho**3
    return phi, slope


def simulate_reference(
    q,
    m,
    starts,
    directions,
    model,
    config: CoverageConfig,
    *,
    vehicle: VehicleLimits,
    surface=None,
    t_final: float | None = None,
) -> dict:
    """Run the coverage controller with per-landmark loops for ``t_final`` simulated
    seconds (default ``config.t_final``; never stops early). ``model`` is a
    :class:`planner.perception.footprint6.Footprint6`. Returns ``{"t", "gamma", "p", "n",
    "owner", "communications"}`` sampled every ``config.record_every_s``."""
    D, alpha, beta, gamma_w = model.D, model.alpha, model.beta, model.gamma
    q = [np.asarray(v, dtype=float) for v in q]
    m = [np.asarray(v, dtype=float) for v in m]
    p = [np.asarray(v, dtype=float) for v in starts]
    n = [np.asarray(v, dtype=float) / np.linalg.norm(v) for v in directions]
    N, M = len(p), len(q)
    dt = config.dt
    smooth = config.barrier_shape == "c1"
    w = config.barrier_weight
    lm_rho = config.landmark_barrier_radius if config.landmark_barrier else None
    use_surface = surface if config.surface_barrier else None
    ag_rho = config.agent_barrier_radius if config.agent_barrier else None
    clearance, separation = vehicle.min_clearance, vehicle.min_separation

    def f_of(i, j):
        return footprint_pair(p[i], n[i], q[j], m[j], D, alpha, beta, gamma_w)[0]

    # Initial partition (same rules as the planner).
    if config.initial_assignment == "single":
        if config.initial_agent >= N:
            raise ScenarioError("coverage.initial_agent: must be < the number of UAVs")
        owner = [config.initial_agent] * M
    else:
        owner = []
        for j in range(M):
            dist = [np.linalg.norm(p[i] - q[j]) for i in range(N)]
            nearest = int(np.argmin(dist))
            if config.initial_assignment == "nearest":
                owner.append(nearest)
            else:
                vals = [f_of(i, j) for i in range(N)]
                owner.append(int(np.argmax(vals)) if max(vals) > min(vals) else nearest)

    def closest(i):
        d, c, nrm = use_surface.closest(p[i][None])
        return float(d[0]), c[0], nrm[0]

    def state():
        """Gamma, per-agent gradients, step room and counts at the current poses."""
        total = 0.0
        grad_p, grad_n, room, counts = [], [], [], []
        for i in range(N):
            gp = np.zeros(3)
            gn = np.zeros(3)
            r = math.inf
            count = 0
            for j in range(M):
                if owner[j] == i:
                    f, df_dp, df_dn = footprint_pair(p[i], n[i], q[j], m[j], D, alpha, beta, gamma_w)
                    total += f
                    gp += df_dp
                    gn += df_dn
                    count += f != 0  # perceived landmarks normalise the gains
            if lm_rho is not None:
                for j in range(M):
                    diff = p[i] - q[j]
                    d = float(np.linalg.norm(diff))
                    if d <= lm_rho:
                        phi, slope = _barrier(d, lm_rho, smooth)
                        total += w * phi
                        gp += w * slope / max(d, 1e-12) * diff
                        r = min(r, d)
            if use_surface is not None:
                d, c, nrm = closest(i)
                gap = d - clearance
                phi, slope = _barrier(gap, use_surface_radius, smooth)
                direction = (p[i] - c) / max(d, 1e-12) if d > 1e-9 else nrm
                total += w * phi
                gp += w * slope * direction
                if 0 < gap <= use_surface_radius:
                    r = min(r, gap)
            grad_p.append(gp)
            grad_n.append(gn - float(np.dot(gn, n[i])) * n[i])
            room.append(r)
            counts.append(count)
        if N > 1:
            dmin = min(np.linalg.norm(p[i] - p[k]) for i in range(N) for k in range(N) if i != k)
            if ag_rho is not None and dmin - separation <= ag_rho:
                for i in range(N):
                    for k in range(N):
                        if i == k:
                            continue
                        diff = p[i] - p[k]
                        d = float(np.linalg.norm(diff))
                        gap = d - separation
                        phi, slope = _barrier(gap, ag_rho, smooth)
                        if i < k:
                            total += w * phi
                        grad_p[i] = grad_p[i] + w * slope / max(d, 1e-12) * diff
                        if 0 < gap <= ag_rho:
                            room[i] = min(room[i], 0.5 * gap)
        return total, grad_p, grad_n, room, counts

    use_surface_radius = config.surface_barrier_radius

    def controls(grad_p, grad_n, room, counts):
        v, nd = [], []
        for i in range(N):
            s = 1.0 / max(counts[i], 1) if config.normalise_gain else 1.0
            vi = config.gain_position * s * grad_p[i]
            ni = config.gain_orientation * s * grad_n[i]
            limit = min(vehicle.v_max, 0.25 * room[i] / dt)
            speed = float(np.linalg.norm(vi))
            if speed > limit:
                vi = vi * (limit / max(speed, 1e-300))
            rate = float(np.linalg.norm(ni))
            if rate > vehicle.omega_max:
                ni = ni * (vehicle.omega_max / max(rate, 1e-300))
            v.append(vi)
            nd.append(ni)
        return v, nd

    n_steps = int(math.ceil((config.t_final if t_final is None else t_final) / dt - 1e-9))
    record_every = max(1, int(round(config.record_every_s / dt)))
    last_comm = [0.0] * N
    cycle = [0] * N
    comms = []
    rec = {"t": [], "gamma": [], "p": [], "n": []}
    t = 0.0
    for k in range(n_steps + 1):
        total, grad_p, grad_n, room, counts = state()
        v, nd = controls(grad_p, grad_n, room, counts)
        if N > 1:
            ready = [
                t - last_comm[i] > config.eps_t - 1e-9
                and np.linalg.norm(v[i]) < config.eps_v
                and np.linalg.norm(nd[i]) < config.eps_omega
                for i in range(N)
            ]
            changed = False
            for i in range(N):
                if not ready[i]:
                    continue
                j = (i + 1 + cycle[i] % (N - 1)) % N
                cycle[i] += 1
                last_comm[i] = t
                moved = 0
                for h in range(M):
                    if owner[h] == i and f_of(j, h) > f_of(i, h):
                        owner[h] = j
                        moved += 1
                comms.append({"t": t, "from": i, "to": j, "count": moved})
                changed |= moved > 0
            if changed:
                total, grad_p, grad_n, room, counts = state()
                v, nd = controls(grad_p, grad_n, room, counts)
        if k % record_every == 0:
            rec["t"].append(t)
            rec["gamma"].append(total)
            rec["p"].append(np.array(p))
            rec["n"].append(np.array(n))
        if k == n_steps:
            break
        # Flow: rotation of the camera axis, Euler step, safety projection.
        for i in range(N):
            rate = float(np.linalg.norm(nd[i]))
            theta = rate * dt
            axis = nd[i] / max(rate, 1e-300)
            out = n[i] * math.cos(theta) + axis * math.sin(theta)
            n[i] = out / np.linalg.norm(out)
        old = [pi.copy() for pi in p]
        new = [old[i] + v[i] * dt for i in range(N)]
        while True:
            bad = []
            for i in range(N):
                if np.all(new[i] == old[i]):
                    continue
                worse = False
                if use_surface is not None:
                    d_new = float(use_surface.closest(new[i][None])[0][0])
                    d_old = float(use_surface.closest(old[i][None])[0][0])
                    worse |= d_new < clearance and d_new < d_old
                if ag_rho is not None and separation > 0:
                    for k2 in range(N):
                        if k2 != i:
                            dn_ = np.linalg.norm(new[i] - new[k2])
                            worse |= dn_ < separation and dn_ < np.linalg.norm(old[i] - old[k2])
                if worse:
                    bad.append(i)
            if not bad:
                break
            for i in bad:
                new[i] = old[i].copy()
        p = new
        t = (k + 1) * dt
    return {
        "t": np.array(rec["t"]),
        "gamma": np.array(rec["gamma"]),
        "p": np.array(rec["p"]),
        "n": np.array(rec["n"]),
        "owner": np.array(owner),
        "communications": comms,
    }
