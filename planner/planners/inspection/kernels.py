"""Compiled per-agent kernels of the chapter 7 controllers (:mod:`planner._jit`).

Each is the scalar version of a numpy method that stays the reference
(``tests/planner/test_jit.py`` holds them equal): at the thesis sizes (4 agents) the numpy
versions are dominated by the per-call overhead of small arrays.

It is one module because the kernels call each other's scalar pieces (``turn_axis``,
``saturate3``, ``band_tangent3``, ``camera_reach_kernel`` inside the line search) and a
compiled kernel can only inline compiled functions it imports at definition.

- :func:`separation_kernel`: the cyclic projection of
  :meth:`planner.planners.inspection.motion.MotionMixin._separation_filter` (agents are
  independent: each one's velocity is projected on its own neighbours' half-spaces);
- :func:`pair_evaluate_kernel`: perception and gradients of every (agent, landmark) pair
  for the camera and the ellipsoid models, with the per-agent sums (reference: the
  models' ``evaluate`` and ``np.bincount``);
- :func:`line_search_kernel`: the gradient flow's whole step control
  (``MotionMixin._ascent_line_search``), stopping at the first candidate that passes;
- :func:`turn_kernel`: the camera-axis step (kinematics ``_rotate`` and ``_clip_pitch``,
  motion ``_limit_turn`` in closed form);
- :func:`front_kernel`: the front-of-tangent-plane filter of the line-of-sight refresh;
- :func:`coverage_kernel`: the coverage update of a step (estimates, contributions, truth);
- :func:`watch_kernel`: the progress watch of goal-directed agents;
- :func:`refresh_kernel`: which agents' view lists a step refreshes.

Scalar helpers (:func:`pair_value`, :func:`turn_axis`, :func:`fly_command`,
:func:`saturate3`) are kernels too, so the kernels that call them compile them in.

Why (cProfile of the turbine at 20,000 landmarks x 6 UAVs before these kernels, 2-core
machine under load): 18 s of 44 went to the camera's numpy ``value`` called by the line
search, which evaluated all 12 candidate poses of every agent on every landmark in view.
"""

from __future__ import annotations

import math

import numpy as np

from planner._jit import compiled
from planner.planners.inspection.config import DONE
from planner.perception.pairs import PAIR_CAMERA, PAIR_ELLIPSOID, pair_model_params, pair_value

__all__ = [
    "separation_kernel",
    "SEPARATION_PASSES",
    "SEPARATION_TOL",
    "PAIR_CAMERA",
    "PAIR_ELLIPSOID",
    "pair_model_params",
    "pair_value",
]

SEPARATION_PASSES = 8
"""Passes of the cyclic projection (it converges in 1-3 with a few neighbours)."""
SEPARATION_TOL = 1e-9
"""An agent's projection stops after a pass whose largest cut is at most this, m/s."""


@compiled
def separation_kernel(p, pts, v, share, sep_safe, kappa, v_max, out):
    """``out (N, 3)``: ``v (N, 3)`` of the agents at ``p (N, 3)`` projected on the
    half-spaces ``closing speed to pts[k] <= share[i, k] kappa (dist - sep_safe)`` of every
    other point ``pts (K, 3)`` (the first N are the agents themselves) in reach, then
    saturated at ``v_max``."""
    N = p.shape[0]
    K = pts.shape[0]
    for i in range(N):
        vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
        for _ in range(SEPARATION_PASSES):
            worst = 0.0
            for k in range(K):
                if k == i:
                    continue
                dx, dy, dz = p[i, 0] - pts[k, 0], p[i, 1] - pts[k, 1], p[i, 2] - pts[k, 2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                if not dist - sep_safe < v_max / (kappa * share[i, k]):
                    continue
                inv = 1.0 / max(dist, 1e-12)
                ux, uy, uz = dx * inv, dy * inv, dz * inv
                allowed = share[i, k] * kappa * max(dist - sep_safe, 0.0)
                cut = max(-(ux * vx + uy * vy + uz * vz) - allowed, 0.0)
                vx += cut * ux
                vy += cut * uy
                vz += cut * uz
                worst = max(worst, cut)
            if worst <= SEPARATION_TOL:
                break
        speed2 = vx * vx + vy * vy + vz * vz
        scale = 1.0
        if speed2 > v_max * v_max:
            scale = v_max / math.sqrt(speed2)
        out[i, 0], out[i, 1], out[i, 2] = vx * scale, vy * scale, vz * scale
    return out


def separation_numpy(p, pts, v, share, sep_safe, kappa, v_max):
    """The numpy reference of :func:`separation_kernel` (same arithmetic, vectorised over
    agents, each agent stopping after its own converged pass)."""
    N = len(p)
    diff = p[:, None, :] - pts[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    dist[np.arange(N), np.arange(N)] = np.inf
    allowed = share * kappa * np.maximum(dist - sep_safe, 0.0)
    u = diff / np.maximum(dist, 1e-12)[:, :, None]
    u[~np.isfinite(dist)] = 0.0
    v = np.array(v, dtype=np.float64)
    in_reach = np.isfinite(dist) & (dist - sep_safe < v_max / (kappa * share))
    cols = np.flatnonzero(in_reach.any(axis=0))
    live = np.ones(N, dtype=bool)
    for _ in range(SEPARATION_PASSES):
        worst = np.zeros(N)
        for k in cols:
            closing = -(u[:, k, 0] * v[:, 0] + u[:, k, 1] * v[:, 1] + u[:, k, 2] * v[:, 2])
            cut = np.where(in_reach[:, k] & live, np.maximum(closing - allowed[:, k], 0.0), 0.0)
            v += cut[:, None] * u[:, k]
            worst = np.maximum(worst, cut)
        live &= worst > SEPARATION_TOL
        if not live.any():
            break
    speed = np.sqrt(np.einsum("ij,ij->i", v, v))
    scale = np.where(speed > v_max, v_max / np.maximum(speed, 1e-300), 1.0)
    return v * scale[:, None]


# ------------------------------------------------------------------------------ perception pairs
#
# The pair kernels below evaluate the two built-in perception models (planner.perception:
# camera and ellipsoid) pair by pair with the models' own formulas, so that the gradient
# step and its line search cost a few floating-point operations per (agent, landmark)
# pair instead of ~20 numpy passes over (poses, landmarks) fields. The scalar perception and
# ``pair_model_params`` are in planner.perception.pairs (the viewpoint planner uses them too);
# the numpy references are the models' ``evaluate`` and ``value``
# (tests/planner/test_jit.py holds them equal).


@compiled
def pair_evaluate_kernel(kind, prm, p, n, q, m, a, lm, per, dp, dn, sums):
    """``per (P,), dp, dn (P, 3)``: perception of landmark ``lm[k]`` from agent ``a[k]``'s
    pose ``(p, n) (N, 3)`` and its Euclidean gradients (the models' ``evaluate``); ``sums =
    (rate (N,), gp (N, 3), gn (N, 3))`` (zeroed by the caller) get their per-agent sums in
    pair order (what ``np.bincount`` over the pairs gives)."""
    rate, gp, gn = sums
    for k in range(a.shape[0]):
        i, j = a[k], lm[k]
        px, py, pz, nx, ny, nz = p[i, 0], p[i, 1], p[i, 2], n[i, 0], n[i, 1], n[i, 2]
        qx, qy, qz, mx, my, mz = q[j, 0], q[j, 1], q[j, 2], m[j, 0], m[j, 1], m[j, 2]
        per[k] = 0.0
        dp[k, 0] = dp[k, 1] = dp[k, 2] = 0.0
        dn[k, 0] = dn[k, 1] = dn[k, 2] = 0.0
        if kind == PAIR_CAMERA:
            wx, wy, wz = qx - px, qy - py, qz - pz
            rho2 = wx * wx + wy * wy + wz * wz
            if not (rho2 > prm[0] and rho2 < prm[1]):
                continue
            along = wx * nx + wy * ny + wz * nz
            if not (along > 0.0 and along * along > prm[2] * rho2):
                continue
            facing = -(wx * mx + wy * my + wz * mz)
            if not (facing > 0.0 and facing * facing > prm[3] * rho2):
                continue
            rho = math.sqrt(rho2)
            inv_rho = 1.0 / rho
            cos_axis, cos_inc = along * inv_rho, facing * inv_rho
            x, slope = 0.0, 0.0
            if rho < prm[4]:
                slope = prm[6]
                x = (rho - prm[4]) * slope
            elif rho > prm[5]:
                slope = prm[7]
                x = (rho - prm[5]) * slope
            t = max(1.0 - x * x, 0.0)
            b_d, s_d = t * t, -4.0 * x * t
            x = (1.0 - cos_axis) * prm[8]
            t = max(1.0 - x * x, 0.0)
            b_a, s_a = t * t, -4.0 * x * t
            x = (1.0 - cos_inc) * prm[9]
            t = max(1.0 - x * x, 0.0)
            b_i, s_i = t * t, -4.0 * x * t
            per[k] = b_d * b_a * b_i
            g_rho = (s_d * slope) * b_a * b_i
            g_axis = -(s_a * prm[8]) * b_d * b_i
            g_inc = -(s_i * prm[9]) * b_d * b_a
            coef_w = (-g_rho + (g_axis * cos_axis + g_inc * cos_inc) * inv_rho) * inv_rho
            coef_n = -g_axis * inv_rho
            coef_m = g_inc * inv_rho
            coef_wn = g_axis * inv_rho
            dp[k, 0] = coef_w * wx + coef_n * nx + coef_m * mx
            dp[k, 1] = coef_w * wy + coef_n * ny + coef_m * my
            dp[k, 2] = coef_w * wz + coef_n * nz + coef_m * mz
            dn[k, 0], dn[k, 1], dn[k, 2] = coef_wn * wx, coef_wn * wy, coef_wn * wz
            continue
        r, R, c = prm[0], prm[1], prm[2]
        dx, dy, dz = qx - px - r * nx, qy - py - r * ny, qz - pz - r * nz
        s = min(dx * nx + dy * ny + dz * nz, 0.0)
        f = max(1.0 - (dx * dx + dy * dy + dz * dz) / (R * R) - c * (s * s), 0.0)
        inc = max(-(nx * mx + ny * my + nz * mz), 0.0)
        per[k] = f * inc
        if per[k] > 0.0:
            alpha = (2.0 / (R * R)) * inc
            beta = 2.0 * c * inc * s
            dp[k, 0] = alpha * dx + beta * nx
            dp[k, 1] = alpha * dy + beta * ny
            dp[k, 2] = alpha * dz + beta * nz
            g = r * alpha - beta
            dn[k, 0] = g * dx + r * beta * nx - f * mx
            dn[k, 1] = g * dy + r * beta * ny - f * my
            dn[k, 2] = g * dz + r * beta * nz - f * mz
    for k in range(a.shape[0]):
        i = a[k]
        rate[i] += per[k]
        for c in range(3):
            gp[i, c] += dp[k, c]
            gn[i, c] += dn[k, c]
    return per, dp, dn


# ------------------------------------------------------------------------------ camera axes


@compiled
def turn_axis(n0x, n0y, n0z, wx, wy, wz, dt, has_band, lo, hi, heading_from_n, limit):
    """One axis of :func:`turn_kernel`: ``(ox, oy, oz)`` from ``n0`` turned by ``w``."""
    speed = math.sqrt(wx * wx + wy * wy + wz * wz)
    ox, oy, oz = n0x, n0y, n0z
    if speed > 1e-12:
        ang = speed * dt
        c, s = math.cos(ang), math.sin(ang)
        ox, oy, oz = n0x * c + wx / speed * s, n0y * c + wy / speed * s, n0z * c + wz / speed * s
    norm = math.sqrt(ox * ox + oy * oy + oz * oz)
    ox, oy, oz = ox / norm, oy / norm, oz / norm
    if not has_band:
        return ox, oy, oz
    z = min(max(oz, lo), hi)
    if z != oz:
        hx, hy = ox, oy
        hn = math.sqrt(hx * hx + hy * hy)
        if hn < 1e-9:
            hx, hy = 1.0, 0.0
            if heading_from_n:
                an = math.sqrt(n0x * n0x + n0y * n0y)
                if an > 1e-9:
                    hx, hy = n0x / max(an, 1e-12), n0y / max(an, 1e-12)
            hn = 1.0
        r = math.sqrt(max(1.0 - z * z, 0.0))
        ox, oy, oz = hx / hn * r, hy / hn * r, z
    cos_limit = math.cos(limit * (1.0 - 1e-9))
    if limit >= 0.0 and n0x * ox + n0y * oy + n0z * oz < cos_limit:
        pitch0 = math.asin(min(max(n0z, -1.0), 1.0))
        pitch_goal = math.asin(min(max(oz, -1.0), 1.0))
        pitch1 = pitch0 + min(max(pitch_goal - pitch0, -limit), limit)
        s0, c0, s1, c1 = math.sin(pitch0), math.cos(pitch0), math.sin(pitch1), math.cos(pitch1)
        cos_dh = (cos_limit - s0 * s1) / max(c0 * c1, 1e-300)
        dh = math.acos(min(max(cos_dh, -1.0), 1.0))
        h0 = math.atan2(n0y, n0x)
        h_goal = math.atan2(oy, ox)
        turn = math.atan2(math.sin(h_goal - h0), math.cos(h_goal - h0))
        if c0 < 1e-9:
            heading = h_goal
        else:
            sign = 1.0 if turn > 0 else (-1.0 if turn < 0 else 0.0)
            heading = h0 + sign * min(dh, abs(turn))
        ox, oy, oz = c1 * math.cos(heading), c1 * math.sin(heading), s1
    return ox, oy, oz


@compiled
def turn_kernel(n, ndot, dt, has_band, lo, hi, heading_from_n, limit, out):
    """``out (N, 3)``: the axes ``n (N, 3)`` rotated by the turn rates ``ndot`` for ``dt``
    (kinematics ``_rotate``), clipped into the pitch band ``[lo, hi]`` of ``n_z`` when
    ``has_band`` (``_clip_pitch``; a vertical axis takes the heading of ``n`` when
    ``heading_from_n``, else +x) and, when ``limit >= 0``, turned at most ``limit`` rad from
    ``n`` (motion ``_limit_turn``). Those functions are the numpy reference."""
    for i in range(n.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = turn_axis(
            n[i, 0], n[i, 1], n[i, 2], ndot[i, 0], ndot[i, 1], ndot[i, 2], dt, has_band, lo, hi, heading_from_n, limit
        )
    return out


@compiled
def saturate3(x, y, z, limit):
    """``(x, y, z)`` scaled down to norm <= ``limit`` (kinematics ``_saturate``)."""
    nv2 = x * x + y * y + z * z
    if nv2 <= limit * limit:
        return x, y, z
    nv = math.sqrt(nv2)
    if not nv > limit:
        return x, y, z
    scale = limit / max(nv, 1e-300)
    return x * scale, y * scale, z * scale


@compiled
def fly_command(vx, vy, vz, velx, vely, velz, accx, accy, accz, acc_mode, dt, tau, a_max, jerk_dt, v_max):
    """The velocity the vehicle flies for the command ``v`` from its velocity and
    acceleration (motion ``_limit_acceleration``): ``acc_mode`` 0 no limit, 1 a_max only,
    2 a_max and the jerk limit (``jerk_dt`` = jerk_max dt, ``tau`` its time constant)."""
    if acc_mode == 0:
        return vx, vy, vz
    if acc_mode == 1:
        dx, dy, dz = saturate3(vx - velx, vy - vely, vz - velz, a_max * dt)
        return velx + dx, vely + dy, velz + dz
    wx, wy, wz = saturate3((vx - velx) / tau, (vy - vely) / tau, (vz - velz) / tau, a_max)
    dx, dy, dz = saturate3(wx - accx, wy - accy, wz - accz, jerk_dt)
    ax, ay, az = saturate3(accx + dx, accy + dy, accz + dz, a_max)
    return saturate3(velx + ax * dt, vely + ay * dt, velz + az * dt, v_max)


@compiled
def camera_reach_kernel(prm, px, py, pz, nx, ny, nz, q, m, lm, lo, hi, reach, cos_turn, sel):
    """``sel[:count]`` (returned count): the landmarks ``lm[lo:hi]`` (in order) the camera
    (``prm`` of :func:`pair_model_params`) may perceive from some pose within ``reach`` m of
    ``p`` with an axis within the angle ``acos(cos_turn)`` of ``n``; the others have
    perception exactly 0 at every such pose. A candidate landmark at distance ``rho`` from
    ``p`` is seen from ``p'`` (``|p' - p| <= reach``) at most ``asin(reach / (rho_min -
    reach))`` off its direction from ``p`` (``rho_min``: the camera's least distance), so
    the field-of-view and incidence cones widen by that angle (and the turn), and the
    distance range by ``reach``; with a margin for rounding."""
    count = 0
    d_min, d_max = math.sqrt(prm[0]), math.sqrt(prm[1])
    if not reach < 0.5 * d_min:  # too close to bound the directions: every landmark
        for k in range(lo, hi):
            sel[count] = lm[k]
            count += 1
        return count
    slack = 1e-6
    shift = math.asin(reach / (d_min - reach)) + slack
    turn = math.acos(min(max(cos_turn, -1.0), 1.0)) + slack
    half_fov = math.acos(min(max(math.sqrt(prm[2]), 0.0), 1.0))
    max_inc = math.acos(min(max(math.sqrt(prm[3]), 0.0), 1.0))
    cos_axis = math.cos(min(half_fov + shift + turn, math.pi))
    cos_inc = math.cos(min(max_inc + shift, math.pi))
    r_lo, r_hi = d_min - reach - 1e-9, d_max + reach + 1e-9
    r_lo2, r_hi2 = r_lo * r_lo if r_lo > 0 else 0.0, r_hi * r_hi
    for k in range(lo, hi):
        j = lm[k]
        wx, wy, wz = q[j, 0] - px, q[j, 1] - py, q[j, 2] - pz
        rho2 = wx * wx + wy * wy + wz * wz
        if not (rho2 > r_lo2 and rho2 < r_hi2):
            continue
        rho = math.sqrt(rho2)
        if not wx * nx + wy * ny + wz * nz > rho * cos_axis:
            continue
        if not -(wx * m[j, 0] + wy * m[j, 1] + wz * m[j, 2]) > rho * cos_inc:
            continue
        sel[count] = j
        count += 1
    return count


@compiled
def ellipsoid_line_search(
    prm, px, py, pz, nx, ny, nz, q, m, lm, lo, hi, cos_turn, r0, tol, dt, gp, gn, cand_v, cand_w, cand_o, v_out, w_out
):
    """The choice of :func:`line_search_kernel` for one agent of the ellipsoid model at
    ``(p, n)`` over its landmarks ``lm[lo:hi]``: ``v_out, w_out (3,)`` the chosen position
    and axis steps among the candidates ``cand_v`` (velocities), ``cand_w`` (turn rates)
    and ``cand_o`` (their axes), whose widest turn from ``n`` has cosine ``cos_turn``.

    The sums are :func:`pair_value`'s, term by term in the same order, without the terms
    that are exactly 0: a position candidate keeps the axis ``n``, so a landmark with
    ``n . m >= 0`` adds ``f * 0.0``; an axis candidate ``o`` faces it at most ``|o - n|``
    more than ``n`` does (``|m| = 1``), so one with ``-(n . m) + |o - n| < 0`` (with a margin
    for rounding) adds 0 at every candidate. Skipping them (and computing ``max(-(n . m),
    0)`` once per landmark) leaves every partial sum the same, bit for bit. The landmarks
    kept are copied to contiguous arrays (for the axis candidates ``q - p``, the difference
    each of their terms starts with) and the model's formula is written out here (no model
    branch, no indirection per term): thesis §7.6 (where almost no landmark faces away; the
    position step passes at its first candidate, the axis step tries 5.4 of the 6 on
    average), 24 -> 15 us per call, min CPU over the 319 calls of a plan, the same choices."""
    r, R, c = prm[0], prm[1], prm[2]
    count, count_axis = 0, 0
    span = hi - lo
    qs, incs = np.empty((span, 3)), np.empty(span)
    wa, ma = np.empty((span, 3)), np.empty((span, 3))  # q - p (the same bits as in the sums) and m
    turn = math.sqrt(max(2.0 - 2.0 * cos_turn, 0.0)) + 1e-9
    for k in range(lo, hi):
        j = lm[k]
        facing = -(nx * m[j, 0] + ny * m[j, 1] + nz * m[j, 2])
        inc = max(facing, 0.0)
        if inc > 0.0:
            qs[count, 0], qs[count, 1], qs[count, 2] = q[j, 0], q[j, 1], q[j, 2]
            incs[count] = inc
            count += 1
        if facing + turn > 0.0:
            wa[count_axis, 0], wa[count_axis, 1], wa[count_axis, 2] = q[j, 0] - px, q[j, 1] - py, q[j, 2] - pz
            ma[count_axis, 0], ma[count_axis, 1], ma[count_axis, 2] = m[j, 0], m[j, 1], m[j, 2]
            count_axis += 1
    K = cand_v.shape[0]
    # Position steps at the current axis.
    best_rate, bx, by, bz = -1.0, 0.0, 0.0, 0.0
    for cnd in range(K):
        vx, vy, vz = cand_v[cnd, 0], cand_v[cnd, 1], cand_v[cnd, 2]
        cx, cy, cz = px + vx * dt, py + vy * dt, pz + vz * dt
        thr = r0 + 0.5 * dt * (vx * gp[0] + vy * gp[1] + vz * gp[2]) - tol
        total = 0.0
        for k in range(count):
            dx, dy, dz = qs[k, 0] - cx - r * nx, qs[k, 1] - cy - r * ny, qs[k, 2] - cz - r * nz
            s = min(dx * nx + dy * ny + dz * nz, 0.0)
            f = max(1.0 - (dx * dx + dy * dy + dz * dz) / (R * R) - c * (s * s), 0.0)
            total += f * incs[k]
        if total >= thr:
            bx, by, bz = vx, vy, vz
            break
        if total > best_rate:
            best_rate, bx, by, bz = total, vx, vy, vz
    v_out[0], v_out[1], v_out[2] = bx, by, bz
    # Axis steps at the current position.
    best_rate, bx, by, bz = -1.0, 0.0, 0.0, 0.0
    for cnd in range(K):
        wx, wy, wz = cand_w[cnd, 0], cand_w[cnd, 1], cand_w[cnd, 2]
        ox, oy, oz = cand_o[cnd, 0], cand_o[cnd, 1], cand_o[cnd, 2]
        thr = r0 + 0.5 * dt * (wx * gn[0] + wy * gn[1] + wz * gn[2]) - tol
        total = 0.0
        for k in range(count_axis):
            dx, dy, dz = wa[k, 0] - r * ox, wa[k, 1] - r * oy, wa[k, 2] - r * oz
            s = min(dx * ox + dy * oy + dz * oz, 0.0)
            f = max(1.0 - (dx * dx + dy * dy + dz * dz) / (R * R) - c * (s * s), 0.0)
            total += f * max(-(ox * ma[k, 0] + oy * ma[k, 1] + oz * ma[k, 2]), 0.0)
        if total >= thr:
            bx, by, bz = wx, wy, wz
            break
        if total > best_rate:
            best_rate, bx, by, bz = total, wx, wy, wz
    w_out[0], w_out[1], w_out[2] = bx, by, bz


@compiled
def line_search_kernel(
    kind, prm, p, n, q, m, lm, starts, grad, v, ndot, rate, gp, gn, velocity, acceleration, fractions, lim, band, out
):
    """The whole step control of the gradient flow (motion ``_ascent_line_search``, its
    numpy reference) for the agents ``grad``: per agent and per part of the step (position
    at the current axis, axis at the current position) the longest fraction of
    ``fractions`` whose end pose passes Armijo's test on the agent's landmarks
    ``lm[starts[i]:starts[i + 1]]``, else the one of highest rate; ``out = (v, ndot)`` get
    the chosen steps. ``lim = (acc_mode, dt, tau, a_max, jerk_max dt, v_max)``, ``band =
    (has_band, lo, hi)``. Candidates after the first that passes are not evaluated.

    The camera's candidates are summed over only the landmarks it may perceive from some
    candidate pose (:func:`camera_reach_kernel`, with the farthest candidate position and
    the widest candidate turn of the agent): the others add exactly 0, so the rates are
    those of the whole list, bit for bit (turbine 20k x 6: ~4,000 landmarks an agent in
    range and sight, a few hundred in reach of the camera's cones)."""
    v_out, ndot_out = out
    acc_mode, dt, tau, a_max, jerk_dt, v_max = int(lim[0]), lim[1], lim[2], lim[3], lim[4], lim[5]
    has_band, lo, hi = band[0] > 0.0, band[1], band[2]
    K = fractions.shape[0]
    cand_v, cand_w, cand_o = np.empty((K, 3)), np.empty((K, 3)), np.empty((K, 3))
    sel = np.empty(lm.shape[0], np.int64)
    for g in range(grad.shape[0]):
        i = grad[g]
        r0 = rate[i]
        tol = 1e-12 * abs(r0)
        px, py, pz, nx, ny, nz = p[i, 0], p[i, 1], p[i, 2], n[i, 0], n[i, 1], n[i, 2]
        # The candidates: velocities flown (position steps) and axes (axis steps).
        reach, cos_turn = 0.0, 1.0
        for c in range(K):
            f = fractions[c]
            vx, vy, vz = fly_command(
                f * v[i, 0], f * v[i, 1], f * v[i, 2],
                velocity[i, 0], velocity[i, 1], velocity[i, 2],
                acceleration[i, 0], acceleration[i, 1], acceleration[i, 2],
                acc_mode, dt, tau, a_max, jerk_dt, v_max,
            )  # fmt: skip
            cand_v[c, 0], cand_v[c, 1], cand_v[c, 2] = vx, vy, vz
            reach = max(reach, math.sqrt(vx * vx + vy * vy + vz * vz) * dt)
            wx, wy, wz = f * ndot[i, 0], f * ndot[i, 1], f * ndot[i, 2]
            cand_w[c, 0], cand_w[c, 1], cand_w[c, 2] = wx, wy, wz
            ox, oy, oz = turn_axis(nx, ny, nz, wx, wy, wz, dt, has_band, lo, hi, False, -1.0)
            cand_o[c, 0], cand_o[c, 1], cand_o[c, 2] = ox, oy, oz
            cos_turn = min(cos_turn, nx * ox + ny * oy + nz * oz)
        if kind == PAIR_ELLIPSOID:
            ellipsoid_line_search(prm, px, py, pz, nx, ny, nz, q, m, lm, starts[i], starts[i + 1], cos_turn,
                                  r0, tol, dt, gp[i], gn[i], cand_v, cand_w, cand_o, v_out[i], ndot_out[i])  # fmt: skip
            continue
        if kind == PAIR_CAMERA:
            count = camera_reach_kernel(
                prm, px, py, pz, nx, ny, nz, q, m, lm, starts[i], starts[i + 1], reach, cos_turn, sel
            )
        else:
            count = 0
            for k in range(starts[i], starts[i + 1]):
                sel[count] = lm[k]
                count += 1
        # Position steps at the current axis.
        best_rate, bx, by, bz = -1.0, 0.0, 0.0, 0.0
        for c in range(K):
            vx, vy, vz = cand_v[c, 0], cand_v[c, 1], cand_v[c, 2]
            cx, cy, cz = px + vx * dt, py + vy * dt, pz + vz * dt
            thr = r0 + 0.5 * dt * (vx * gp[i, 0] + vy * gp[i, 1] + vz * gp[i, 2]) - tol
            r = 0.0
            for k in range(count):
                j = sel[k]
                r += pair_value(kind, prm, cx, cy, cz, nx, ny, nz, q[j, 0], q[j, 1], q[j, 2], m[j, 0], m[j, 1], m[j, 2])
            if r >= thr:
                bx, by, bz = vx, vy, vz
                break
            if r > best_rate:
                best_rate, bx, by, bz = r, vx, vy, vz
        v_out[i, 0], v_out[i, 1], v_out[i, 2] = bx, by, bz
        # Axis steps at the current position.
        best_rate, bx, by, bz = -1.0, 0.0, 0.0, 0.0
        for c in range(K):
            wx, wy, wz = cand_w[c, 0], cand_w[c, 1], cand_w[c, 2]
            ox, oy, oz = cand_o[c, 0], cand_o[c, 1], cand_o[c, 2]
            thr = r0 + 0.5 * dt * (wx * gn[i, 0] + wy * gn[i, 1] + wz * gn[i, 2]) - tol
            r = 0.0
            for k in range(count):
                j = sel[k]
                r += pair_value(kind, prm, px, py, pz, ox, oy, oz, q[j, 0], q[j, 1], q[j, 2], m[j, 0], m[j, 1], m[j, 2])
            if r >= thr:
                bx, by, bz = wx, wy, wz
                break
            if r > best_rate:
                best_rate, bx, by, bz = r, wx, wy, wz
        ndot_out[i, 0], ndot_out[i, 1], ndot_out[i, 2] = bx, by, bz
    return out


# ------------------------------------------------------------------------------ views


@compiled
def front_kernel(px, py, pz, q, m, cand, reach, out):
    """``out[:count]`` (returned count): the landmarks of ``cand`` whose tangent plane the
    point ``p`` is in front of, or less than ``reach`` behind: ``(p - q) . m > -reach``
    (team ``_refresh_views``' numpy expression is the reference)."""
    count = 0
    for k in range(cand.shape[0]):
        j = cand[k]
        if (px - q[j, 0]) * m[j, 0] + (py - q[j, 1]) * m[j, 1] + (pz - q[j, 2]) * m[j, 2] > -reach:
            out[count] = j
            count += 1
    return count


# ------------------------------------------------------------------------------ controls


@compiled
def band_tangent3(nx, ny, nz, wx, wy, wz, lo, hi):
    """kinematics ``_band_tangent`` of one turn rate ``w`` at the axis ``n``."""
    ux, uy, uz = -nz * nx, -nz * ny, 1.0 - nz * nz
    un = math.sqrt(ux * ux + uy * uy + uz * uz)
    if un > 1e-9:
        inv = 1.0 / max(un, 1e-12)
        ux, uy, uz = ux * inv, uy * inv, uz * inv
    else:
        ux, uy, uz = 0.0, 0.0, 0.0
    c = wx * ux + wy * uy + wz * uz
    if (nz >= hi - 1e-6 and c > 0) or (nz <= lo + 1e-6 and c < 0):
        return wx - c * ux, wy - c * uy, wz - c * uz
    return wx, wy, wz


@compiled
def gradient_controls_kernel(n, gp, gn, gain_p, gain_n, v_max, omega_max, has_band, lo, hi, v, ndot):
    """``v, ndot (N, 3)``: the gradient-mode commands of every agent (motion ``_controls``
    with every agent in gradient mode, its numpy reference): ``v = sat(gain_p gp, v_max)``,
    ``ndot = sat(gain_n (I - n n^T) gn, omega_max)`` without its outward pitch part on the
    band's edge (kinematics ``_band_tangent``)."""
    for i in range(n.shape[0]):
        v[i, 0], v[i, 1], v[i, 2] = saturate3(gain_p * gp[i, 0], gain_p * gp[i, 1], gain_p * gp[i, 2], v_max)
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        dot = nx * gn[i, 0] + ny * gn[i, 1] + nz * gn[i, 2]
        wx, wy, wz = saturate3(
            gain_n * (gn[i, 0] - dot * nx), gain_n * (gn[i, 1] - dot * ny), gain_n * (gn[i, 2] - dot * nz), omega_max
        )
        if has_band:
            wx, wy, wz = band_tangent3(nx, ny, nz, wx, wy, wz, lo, hi)
        ndot[i, 0], ndot[i, 1], ndot[i, 2] = wx, wy, wz
    return v, ndot


@compiled
def limit_controls_kernel(
    n,
    gp,
    gn,
    grad,
    held,
    p,
    goal_p,
    goal_n,
    pose_gain,
    gain_p,
    gain_n,
    v_max,
    omega_max,
    has_band,
    lo,
    hi,
    v,
    ndot,
    heading,
):
    """The end of motion ``_controls`` when some agents are not in gradient mode (its
    numpy reference): the gradient-mode rows (``grad (N,)`` bool) of ``v, ndot (N, 3)`` as
    in :func:`gradient_controls_kernel`; the pose controller of the agents ``held (N,)``
    (pose mode without a route, not rotating, not homing: ``v = pose_gain (goal_p - p)``,
    ``ndot = (I - n n^T) goal_n``, flying to ``heading = goal_p``); the others' (set by the
    transit and homing controllers) saturated at ``v_max`` and ``omega_max``; then every
    turn rate without its outward pitch part on the band's edge."""
    for i in range(n.shape[0]):
        nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
        if grad[i]:
            v[i, 0], v[i, 1], v[i, 2] = saturate3(gain_p * gp[i, 0], gain_p * gp[i, 1], gain_p * gp[i, 2], v_max)
            dot = nx * gn[i, 0] + ny * gn[i, 1] + nz * gn[i, 2]
            wx, wy, wz = saturate3(
                gain_n * (gn[i, 0] - dot * nx),
                gain_n * (gn[i, 1] - dot * ny),
                gain_n * (gn[i, 2] - dot * nz),
                omega_max,
            )
        else:
            if held[i]:
                gx, gy, gz = goal_p[i, 0], goal_p[i, 1], goal_p[i, 2]
                v[i, 0], v[i, 1], v[i, 2] = (
                    pose_gain * (gx - p[i, 0]),
                    pose_gain * (gy - p[i, 1]),
                    pose_gain * (gz - p[i, 2]),
                )
                heading[i, 0], heading[i, 1], heading[i, 2] = gx, gy, gz
                ux, uy, uz = goal_n[i, 0], goal_n[i, 1], goal_n[i, 2]
                dot = nx * ux + ny * uy + nz * uz
                ndot[i, 0], ndot[i, 1], ndot[i, 2] = ux - dot * nx, uy - dot * ny, uz - dot * nz
            v[i, 0], v[i, 1], v[i, 2] = saturate3(v[i, 0], v[i, 1], v[i, 2], v_max)
            wx, wy, wz = saturate3(ndot[i, 0], ndot[i, 1], ndot[i, 2], omega_max)
        if has_band:
            wx, wy, wz = band_tangent3(nx, ny, nz, wx, wy, wz, lo, hi)
        ndot[i, 0], ndot[i, 1], ndot[i, 2] = wx, wy, wz
    return v, ndot


# ------------------------------------------------------------------------------ coverage


@compiled
def coverage_kernel(a, lm, per, dt, e_hat, contrib, gamma, scratch, crossed):
    """The coverage update of one step over the pairs ``a, lm (P,)`` with perception
    ``per (P,)`` (team ``step``'s numpy expressions, its reference): each agent's estimate
    ``e_hat (N, M)`` falls by ``per dt`` (not below 0), its contribution ``contrib (N, M)``
    grows by it, and the truth ``gamma (M,)`` (empty: not tracked) by the sum over agents
    in pair order (``scratch (M,)`` a work array). ``crossed (N,)`` (zeroed by the caller)
    counts the landmarks each agent now believes finished; returns their total."""
    total = 0
    track = gamma.shape[0] > 0
    for k in range(a.shape[0]):
        i, j = a[k], lm[k]
        w = per[k] * dt
        old = e_hat[i, j]
        new = max(old - w, 0.0)
        e_hat[i, j] = new
        if old > 0 and new <= 0:
            crossed[i] += 1
            total += 1
        contrib[i, j] += w
        if track:
            scratch[j] = 0.0
    if track:
        for k in range(a.shape[0]):
            scratch[lm[k]] += per[k] * dt
        for k in range(a.shape[0]):
            j = lm[k]
            gamma[j] += scratch[j]  # the landmark's sum once; its later pairs add 0.0
            scratch[j] = 0.0
    return total


# ------------------------------------------------------------------------------ progress watch


@compiled
def watch_kernel(heading, p, mode, watch_goal, watch_best, watch_since, t, near, timeout, stalled):
    """The progress watch of goal-directed agents (motion ``_watch_progress``, its numpy
    reference) without its re-planning: per agent flying to ``heading[i]`` (NaN: none) and
    farther than ``near`` from it, the watch restarts (``watch_goal, watch_best,
    watch_since`` updated in place) when the point changed or the agent got 0.25 m closer
    than its best; ``stalled (N,)`` (False on entry) marks those watched for ``timeout`` s
    or more. Returns their count."""
    count = 0
    for i in range(p.shape[0]):
        active = math.isfinite(heading[i, 0]) and mode[i] != DONE
        d = math.inf
        if active:
            dx, dy, dz = heading[i, 0] - p[i, 0], heading[i, 1] - p[i, 1], heading[i, 2] - p[i, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            active = d > near
        same = heading[i, 0] == watch_goal[i, 0] and heading[i, 1] == watch_goal[i, 1]
        same = same and heading[i, 2] == watch_goal[i, 2]
        if not active or not same or d < watch_best[i] - 0.25:
            watch_goal[i, 0], watch_goal[i, 1], watch_goal[i, 2] = heading[i, 0], heading[i, 1], heading[i, 2]
            watch_best[i] = d
            watch_since[i] = t
        if active and t - watch_since[i] >= timeout - 1e-9:
            stalled[i] = True
            count += 1
    return count


@compiled
def refresh_kernel(p, cand_ref, mode, homing, margin, t, vis_t, period, need, stale):
    """Which agents the view bookkeeping refreshes (team ``_refresh_views``' numpy
    expressions, its reference): ``need[:n_need]`` the active agents (not done, not homing)
    that moved more than ``margin`` since their candidate lists were built at ``cand_ref``;
    ``stale[:n_stale]`` the active ones whose line-of-sight cache (built at ``vis_t``) is
    ``period`` old, those of ``need`` included (their cache is reset). Returns ``(n_need,
    n_stale)``."""
    n_need, n_stale = 0, 0
    for i in range(p.shape[0]):
        if mode[i] == DONE or homing[i]:
            continue
        dx, dy, dz = p[i, 0] - cand_ref[i, 0], p[i, 1] - cand_ref[i, 1], p[i, 2] - cand_ref[i, 2]
        moved = math.sqrt(dx * dx + dy * dy + dz * dz) > margin
        if moved:
            need[n_need] = i
            n_need += 1
        if moved or t - vis_t[i] >= period - 1e-9:
            stale[n_stale] = i
            n_stale += 1
    return n_need, n_stale
