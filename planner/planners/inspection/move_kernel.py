"""The whole motion step of the chapter 7 team in one compiled call (:mod:`planner._jit`).

:func:`move_kernel` is :meth:`planner.planners.inspection.motion.MotionMixin._move` (its
numpy reference, kept as the ``PLANNER_JIT=0`` path and tested equal in
``tests/planner/planners/test_inspection_reference.py``): barriers and detours, the speed
and acceleration limits, the separation filter, the slide along the safety shell, the
position and axis steps, the safety projection, the displacement and acceleration keepers,
in the same order and with the same arithmetic, for every agent in one call. It needs the
structure's closest points in compiled code, so it runs for teams without a structure or
with a mesh whose closest points come from a :class:`planner.geometry.small_mesh.SmallMesh`
(the thesis scenarios; the turbine, whose rays go to open3d). For other surfaces (point
clouds, a mesh without numba's hierarchy) the team calls the phase kernels it is made of (:func:`command_kernel`, :func:`slide_step_kernel`,
:func:`project_floor_kernel`, :func:`project_fix_kernel`, :func:`keepers_idle_kernel`)
with the structure's closest points queried in between (:class:`~planner.planners.inspection.compiled_move.CompiledMove`; the
velocity filter only: the radial barrier there keeps the numpy method).

Why (cProfile of the thesis §7.6 scenario, 319 steps): the numpy ``_move`` was more than
half of a step's ~0.55 ms, ~150 numpy calls on (4, 3) arrays a step; on the turbine (5,000
landmarks x 6 UAVs) 14.7 s of a 30.7 s profiled run.
"""

from __future__ import annotations

import math

import numpy as np

from planner._jit import compiled
from planner.geometry.small_mesh import _STACK, closest_point_kernel
from planner.planners.inspection.config import DONE, GRADIENT
from planner.planners.inspection.kernels import fly_command, saturate3, separation_kernel, turn_axis

__all__ = ["move_kernel", "MOVE_PARAMS", "ACCELERATION_EXCESS"]

ACCELERATION_EXCESS = np.array([1.0, 1.01, 1.025, 1.05, 1.1, 1.25, 1.5])
"""Multiples of a_max the acceleration keeper tries (motion ``_ACCELERATION_EXCESS``)."""

MOVE_PARAMS = (
    "dt",
    "v_max",
    "a_max",
    "acc_mode",
    "tau",
    "jerk_dt",
    "d_safe",
    "sep_safe",
    "barrier_width",
    "barrier_gain",
    "radial",
    "velocity_filter",
    "kappa",
    "has_floor",
    "floor",
    "has_surface",
    "has_band",
    "band_lo",
    "band_hi",
    "turn_limit",
)
"""The entries of :func:`move_kernel`'s ``prm`` array, in order (flags as 0.0 / 1.0)."""


@compiled
def barrier_speed_kernel(excess, width, gain, v_max):
    """kinematics ``_barrier_speed`` of one excess."""
    if width <= 0:
        return 0.0
    e = max(excess, 1e-3 * width)
    if excess < width:
        return gain * v_max * ((width / e) ** 3 - 1.0)
    return 0.0


@compiled
def surface_point_kernel(px, py, pz, mesh, stack):
    """``(distance, cx, cy, cz, normal x, y, z)`` of the structure's closest point to ``p``
    (:meth:`planner.geometry.surface.SurfaceQuery.closest` with a small mesh: the query in
    the mesh's frame, ``mesh = (a, b, c, lo, hi, left, right, start, count, perm, normals,
    origin)``)."""
    a, b, c, lo, hi, left, right, start, count, perm, normals, origin = mesh
    d, f, x, y, z = closest_point_kernel(
        px - origin[0], py - origin[1], pz - origin[2], a, b, c, lo, hi, left, right, start, count, perm, stack
    )
    return d, x + origin[0], y + origin[1], z + origin[2], normals[f, 0], normals[f, 1], normals[f, 2]


@compiled
def away_kernel(px, py, pz, cx, cy, cz, nx, ny, nz):
    """Unit vector from the closest point ``c`` to ``p``; the face normal ``n`` where they
    coincide (the direction the safety push moves a point along)."""
    ux, uy, uz = px - cx, py - cy, pz - cz
    nu = math.sqrt(ux * ux + uy * uy + uz * uz)
    if nu > 1e-9:
        m = max(nu, 1e-12)
        return ux / m, uy / m, uz / m
    return nx, ny, nz


@compiled
def clear_kernel(x, y, z, prm, mesh, stack):
    """motion ``_clear_of_structure`` of one point: above the floor and clear of the surface."""
    if prm[13] > 0.0 and not z >= prm[14] - 1e-12:
        return False
    if prm[15] > 0.0:
        d, _, _, _, _, _, _ = surface_point_kernel(x, y, z, mesh, stack)
        return d >= prm[6]
    return True


@compiled
def safe_point_kernel(x, y, z, prm, mesh, stack):
    """switching ``_safe_points`` of one point: pushed out to the sample safety distance
    and above the floor."""
    has_floor, floor, d_safe = prm[13] > 0.0, prm[14], prm[6]
    if has_floor:
        z = max(z, floor)
    if not prm[15] > 0.0:
        return x, y, z
    origin = mesh[11]
    for _ in range(4):
        d, cx, cy, cz, nx, ny, nz = surface_point_kernel(x, y, z, mesh, stack)
        if not d < d_safe:
            break
        ux, uy, uz = away_kernel(x, y, z, cx, cy, cz, nx, ny, nz)
        if has_floor and cz + uz * d_safe < floor:
            sx, sy = ux, uy
            if math.sqrt(sx * sx + sy * sy) < 1e-6:
                sx, sy = x - origin[0], y - origin[1]
            if math.sqrt(sx * sx + sy * sy) < 1e-9:
                sx, sy = 1.0, 0.0
            m = max(math.sqrt(sx * sx + sy * sy), 1e-12)
            ux, uy, uz = sx / m, sy / m, 0.0
        s = d_safe * (1 + 1e-6)
        x, y, z = cx + ux * s, cy + uy * s, cz + uz * s
        if has_floor:
            z = max(z, floor)
    return x, y, z


@compiled
def detour_kernel(i, p, pts, speed, dist, heading, vx, vy, vz, sep_safe):
    """motion ``_detour`` of agent ``i``: the sideways barrier term around the UAVs ``pts``
    standing between it and the point ``heading[i]`` it flies to (``speed, dist: (K,)`` its
    radial barrier speeds and distances to them, ``v`` its command)."""
    ox, oy, oz = 0.0, 0.0, 0.0
    px, py, pz = p[i, 0], p[i, 1], p[i, 2]
    tx, ty, tz = heading[i, 0] - px, heading[i, 1] - py, heading[i, 2] - pz
    tt = max(tx * tx + ty * ty + tz * tz, 1e-12)
    v_norm = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
    first_vertical = True
    ax, ay, az = 0.0, 0.0, 0.0  # the axis orthogonal to the first vertical head-on UAV
    for k in range(pts.shape[0]):
        if not speed[k] > 0.0:
            continue
        m = max(dist[k], 1e-12)
        ux, uy, uz = (px - pts[k, 0]) / m, (py - pts[k, 1]) / m, (pz - pts[k, 2]) / m
        fx, fy, fz = pts[k, 0] - px, pts[k, 1] - py, pts[k, 2] - pz  # towards them
        along = min(max((fx * tx + fy * ty + fz * tz) / tt, 0.0), 1.0)
        wx, wy, wz = fx - along * tx, fy - along * ty, fz - along * tz
        way = math.sqrt(wx * wx + wy * wy + wz * wz)
        uv = ux * vx + uy * vy + uz * vz
        if not (uv < 0 and (-(ux * tx + uy * ty + uz * tz) > dist[k] or way < sep_safe)):
            continue
        sx, sy, sz = vx - uv * ux, vy - uv * uy, vz - uv * uz
        if math.sqrt(sx * sx + sy * sy + sz * sz) < 0.05 * v_norm:
            sx, sy, sz = uy, -ux, 0.0  # the agent's left, about +z: u x (0, 0, 1)
            if math.sqrt(sx * sx + sy * sy) < 1e-6:
                if first_vertical:
                    first_vertical = False
                    if abs(ux) < 0.9:
                        ax, ay, az = 0.0, uz, -uy  # u x (1, 0, 0)
                    else:
                        ax, ay, az = -uz, 0.0, ux  # u x (0, 1, 0)
                    an = math.sqrt(ax * ax + ay * ay + az * az)
                    ax, ay, az = ax / an, ay / an, az / an
                sx, sy, sz = ax, ay, az
        sn = max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-12)
        ox += speed[k] * (sx / sn)
        oy += speed[k] * (sy / sn)
        oz += speed[k] * (sz / sn)
    return ox, oy, oz


@compiled
def command_kernel(p, v, others, mode, heading, d_lb, velocity, acceleration, near_d, near_c, prm, out_v):
    """``out_v (N, 3)``: the commands ``v (N, 3)`` with the barriers and detours, the speed
    and acceleration limits, the separation filter and the floor's part of the slide
    (motion ``_barriers``, ``_saturate``, ``_limit_acceleration``, ``_separation_filter``,
    ``_slide``). With the radial barrier (``safety_filter="barrier"``) ``near_d (N,), near_c
    (N, 3)`` hold the closest surface point of ``p`` of the gradient-mode agents within the
    barrier's band (``d_lb < d_safe + barrier_width``; other rows not read). Arguments as
    :func:`move_kernel`'s."""
    N, K = p.shape[0], others.shape[0]
    dt, v_max, a_max, acc_mode, tau, jerk_dt = prm[0], prm[1], prm[2], int(prm[3]), prm[4], prm[5]
    d_safe, sep_safe, width, gain = prm[6], prm[7], prm[8], prm[9]
    radial, velocity_filter, kappa = prm[10] > 0.0, prm[11] > 0.0, prm[12]
    has_floor, floor, has_surface = prm[13] > 0.0, prm[14], prm[15] > 0.0
    T = N + K
    pts = np.empty((T, 3))
    for i in range(N):
        pts[i, 0], pts[i, 1], pts[i, 2] = p[i, 0], p[i, 1], p[i, 2]
    for k in range(K):
        pts[N + k, 0], pts[N + k, 1], pts[N + k, 2] = others[k, 0], others[k, 1], others[k, 2]

    # Barriers (motion _barriers), the speed limit, landed agents, the acceleration limit.
    detours = radial
    for i in range(N):
        if math.isfinite(heading[i, 0]):
            detours = True
    v1 = np.empty((N, 3))
    dist = np.empty(T)
    speed = np.empty(T)
    for i in range(N):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        sx, sy, sz = 0.0, 0.0, 0.0
        if radial and has_surface and width > 0 and d_lb[i] < d_safe + width and mode[i] == GRADIENT:
            d, cx, cy, cz = near_d[i], near_c[i, 0], near_c[i, 1], near_c[i, 2]
            d_lb[i] = d
            s = barrier_speed_kernel(d - d_safe, width, gain, v_max)
            m = max(d, 1e-12)
            sx, sy, sz = s * ((px - cx) / m), s * ((py - cy) / m), s * ((pz - cz) / m)
        rx, ry, rz = 0.0, 0.0, 0.0
        ex, ey, ez = 0.0, 0.0, 0.0
        if sep_safe > 0 and width > 0 and detours:
            any_speed = False
            for k in range(T):
                dx, dy, dz = px - pts[k, 0], py - pts[k, 1], pz - pts[k, 2]
                dist[k] = math.inf if k == i else math.sqrt(dx * dx + dy * dy + dz * dz)
                speed[k] = barrier_speed_kernel(dist[k] - sep_safe, width, gain, v_max) if k != i else 0.0
                if not math.isfinite(dist[k]):
                    speed[k] = 0.0
                if speed[k] > 0:
                    any_speed = True
                if radial and k != i:
                    w = speed[k] / max(dist[k], 1e-12)
                    rx += w * dx
                    ry += w * dy
                    rz += w * dz
            if math.isfinite(heading[i, 0]) and any_speed:
                ex, ey, ez = detour_kernel(i, p, pts, speed, dist, heading, v[i, 0], v[i, 1], v[i, 2], sep_safe)
        bx, by, bz = ((0.0 + sx) + rx) + ex, ((0.0 + sy) + ry) + ey, ((0.0 + sz) + rz) + ez
        vx, vy, vz = saturate3(v[i, 0] + bx, v[i, 1] + by, v[i, 2] + bz, v_max)
        if mode[i] == DONE:
            vx, vy, vz = 0.0, 0.0, 0.0
        if acc_mode > 0:
            vx, vy, vz = fly_command(
                vx, vy, vz,
                velocity[i, 0], velocity[i, 1], velocity[i, 2],
                acceleration[i, 0], acceleration[i, 1], acceleration[i, 2],
                acc_mode, dt, tau, a_max, jerk_dt, v_max,
            )  # fmt: skip
        v1[i, 0], v1[i, 1], v1[i, 2] = vx, vy, vz

    # The separation filter (motion _separation_filter).
    if velocity_filter and sep_safe > 0 and T >= 2:
        share = np.ones((N, T))
        for i in range(N):
            for j in range(N):
                share[i, j] = 1.0 if mode[j] == DONE else 0.5
        separation_kernel(p, pts, v1, share, sep_safe, 0.5 * kappa, v_max, out_v)
    else:
        out_v[:, :] = v1
    # The floor's part of the slide (motion _slide): the descent slows with the height left.
    if has_floor:
        for i in range(N):
            out_v[i, 2] = max(out_v[i, 2], -(kappa * max(p[i, 2] - floor, 0.0)))
    return out_v


@compiled
def slide_step_kernel(p, n, v, ndot, d_lb, near_d, near_c, ahead_c, prm, out_p, out_n):
    """``out_p, out_n (N, 3)``: the commands ``v (N, 3)`` of :func:`command_kernel` slid along
    the safety shell (motion ``_slide``) and flown for a step, the axes ``n`` turned by
    ``ndot`` (motion ``_turn``). For the agents near the shell (``d_lb < d_safe + v_max /
    kappa``) ``near_d (N,), near_c (N, 3)`` hold the closest surface point and distance of
    ``p`` and ``ahead_c (N, 3)`` that of ``p + v / kappa`` (their other rows are not read)."""
    N = p.shape[0]
    dt, v_max = prm[0], prm[1]
    d_safe = prm[6]
    kappa = prm[12]
    has_surface = prm[15] > 0.0
    has_band, lo, hi, turn_limit = prm[16] > 0.0, prm[17], prm[18], prm[19]
    for i in range(N):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
        if has_surface and d_lb[i] < d_safe + v_max / kappa:
            ax, ay, az = px + vx / kappa, py + vy / kappa, pz + vz / kappa
            d, cx, cy, cz = near_d[i], near_c[i, 0], near_c[i, 1], near_c[i, 2]
            qx, qy, qz = ahead_c[i, 0], ahead_c[i, 1], ahead_c[i, 2]
            d_lb[i] = d
            m = max(d, 1e-12)
            ux, uy, uz = (px - cx) / m, (py - cy) / m, (pz - cz) / m
            wx, wy, wz = ax - qx, ay - qy, az - qz
            m = max(math.sqrt(wx * wx + wy * wy + wz * wz), 1e-12)
            wx, wy, wz = wx / m, wy / m, wz / m
            d_ahead = (px - qx) * wx + (py - qy) * wy + (pz - qz) * wz
            for _ in range(2):
                for h in range(2):
                    if h == 0:
                        nx, ny, nz, dd = ux, uy, uz, d
                    else:
                        nx, ny, nz, dd = wx, wy, wz, d_ahead
                    allowed = -kappa * max(dd - d_safe, 0.0)
                    cut = min(vx * nx + vy * ny + vz * nz - allowed, 0.0)
                    vx, vy, vz = vx - cut * nx, vy - cut * ny, vz - cut * nz
        stx, sty, stz = vx * dt, vy * dt, vz * dt
        out_p[i, 0], out_p[i, 1], out_p[i, 2] = px + stx, py + sty, pz + stz
        d_lb[i] -= math.sqrt(stx * stx + sty * sty + stz * stz)
        out_n[i, 0], out_n[i, 1], out_n[i, 2] = turn_axis(
            n[i, 0], n[i, 1], n[i, 2], ndot[i, 0], ndot[i, 1], ndot[i, 2], dt, has_band, lo, hi, True, turn_limit
        )

    return out_p


@compiled
def project_floor_kernel(p, d_lb, prm, check):
    """The first part of one pass of the safety projection (motion ``_project``): positions
    ``p (N, 3)`` below the floor onto it. Returns ``(changed, count)``: ``check[:count]`` the
    agents whose surface distance bound is below the safety distance (to query)."""
    N = p.shape[0]
    d_safe, has_floor, floor, has_surface = prm[6], prm[13] > 0.0, prm[14], prm[15] > 0.0
    changed = False
    if has_floor:
        for i in range(N):
            if p[i, 2] < floor:
                p[i, 2] = floor
                changed = True
    count = 0
    if has_surface:
        for i in range(N):
            if d_lb[i] < d_safe:
                check[count] = i
                count += 1
    return changed, count


@compiled
def project_fix_kernel(p, others, mode, check, count, check_d, check_c, check_normal, d_lb, prm, moved):
    """The rest of one pass of the safety projection (motion ``_project``, ``_separate``):
    the agents ``check[:count]``, whose closest surface points and face normals are
    ``check_d[k], check_c[k], check_normal[k]``, pushed out to the safety distance, then
    pairs closer than the safety separation moved apart (``moved (N, 3)`` a work array).
    Returns whether a position changed."""
    N, K = p.shape[0], others.shape[0]
    T = N + K
    d_safe, sep_safe = prm[6], prm[7]
    changed = False
    for k in range(count):
        i = check[k]
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        d, cx, cy, cz = check_d[k], check_c[k, 0], check_c[k, 1], check_c[k, 2]
        nx, ny, nz = check_normal[k, 0], check_normal[k, 1], check_normal[k, 2]
        d_lb[i] = d
        if d < d_safe:
            ux, uy, uz = away_kernel(px, py, pz, cx, cy, cz, nx, ny, nz)
            s = d_safe * (1 + 1e-6)
            p[i, 0], p[i, 1], p[i, 2] = cx + ux * s, cy + uy * s, cz + uz * s
            d_lb[i] = -math.inf
            changed = True
    if sep_safe > 0 and T > 1:
        overlap = False
        for i in range(N):
            mx, my, mz = 0.0, 0.0, 0.0
            for j in range(T):
                if j == i:
                    continue
                if j < N:
                    qx, qy, qz = p[j, 0], p[j, 1], p[j, 2]
                else:
                    qx, qy, qz = others[j - N, 0], others[j - N, 1], others[j - N, 2]
                dx, dy, dz = p[i, 0] - qx, p[i, 1] - qy, p[i, 2] - qz
                dd = math.sqrt(dx * dx + dy * dy + dz * dz)
                if not dd < sep_safe:
                    continue
                overlap = True
                if j >= N:
                    sh = 1.0
                elif mode[i] == DONE and mode[j] == DONE:
                    sh = 0.5
                elif mode[j] == DONE:
                    sh = 1.0
                elif mode[i] == DONE:
                    sh = 0.0
                else:
                    sh = 0.5
                w = (sep_safe * (1 + 1e-6) - dd) * sh
                if dd < 1e-9:
                    mx += w
                else:
                    m = max(dd, 1e-9)
                    mx += w * (dx / m)
                    my += w * (dy / m)
                    mz += w * (dz / m)
            moved[i, 0], moved[i, 1], moved[i, 2] = mx, my, mz
        if overlap:
            for i in range(N):
                p[i, 0] += moved[i, 0]
                p[i, 1] += moved[i, 1]
                p[i, 2] += moved[i, 2]
                d_lb[i] -= math.sqrt(moved[i, 0] ** 2 + moved[i, 1] ** 2 + moved[i, 2] ** 2)
            changed = True
    return changed


@compiled
def finish_kernel(p, out_p, others, mode, d_lb, velocity, mesh, prm, out_vel, out_acc):
    """The keepers after the projection, for a structure in ``mesh`` (motion
    ``_limit_displacement``, ``_keep_acceleration``) on the new positions ``out_p (N, 3)``
    from ``p (N, 3)``, then the flown velocities and accelerations ``out_vel, out_acc``."""
    N, K = p.shape[0], others.shape[0]
    dt, v_max, a_max, acc_mode = prm[0], prm[1], prm[2], int(prm[3])
    sep_safe = prm[7]
    T = N + K
    stack = np.empty(_STACK, np.int64)
    # The speed limit after the projection (motion _limit_displacement).
    lim = v_max * dt
    for i in range(N):
        dx, dy, dz = out_p[i, 0] - p[i, 0], out_p[i, 1] - p[i, 1], out_p[i, 2] - p[i, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not length > lim:
            continue
        f = lim / length
        cx, cy, cz = p[i, 0] + dx * f, p[i, 1] + dy * f, p[i, 2] + dz * f
        ok = False
        for it in range(4):
            ok = clear_kernel(cx, cy, cz, prm, mesh, stack)
            if ok or it == 3:
                break
            cx, cy, cz = safe_point_kernel(cx, cy, cz, prm, mesh, stack)
            sx, sy, sz = saturate3(cx - p[i, 0], cy - p[i, 1], cz - p[i, 2], lim * (1 - 1e-3))
            cx, cy, cz = p[i, 0] + sx, p[i, 1] + sy, p[i, 2] + sz
        if ok:
            out_p[i, 0], out_p[i, 1], out_p[i, 2] = cx, cy, cz
        else:
            out_p[i, 0], out_p[i, 1], out_p[i, 2] = p[i, 0], p[i, 1], p[i, 2]
        d_lb[i] = -math.inf

    # The acceleration limit after the safety steps (motion _keep_acceleration).
    if acc_mode > 0:
        limit = a_max * dt
        change = np.empty((N, 3))
        over = np.empty(N, np.bool_)
        cand = np.empty((N, 3))
        for _ in range(2):
            n_over = 0
            for i in range(N):
                for c in range(3):
                    change[i, c] = (out_p[i, c] - p[i, c]) / dt - velocity[i, c]
                norm = math.sqrt(change[i, 0] ** 2 + change[i, 1] ** 2 + change[i, 2] ** 2)
                over[i] = norm > limit * (1 + 1e-6) and mode[i] != DONE
                if over[i]:
                    n_over += 1
            if n_over == 0:
                break
            for e in range(ACCELERATION_EXCESS.shape[0]):
                for i in range(N):
                    if over[i]:
                        sx, sy, sz = saturate3(change[i, 0], change[i, 1], change[i, 2], limit * ACCELERATION_EXCESS[e])
                        cand[i, 0] = p[i, 0] + (velocity[i, 0] + sx) * dt
                        cand[i, 1] = p[i, 1] + (velocity[i, 1] + sy) * dt
                        cand[i, 2] = p[i, 2] + (velocity[i, 2] + sz) * dt
                accept = np.zeros(N, np.bool_)
                for i in range(N):
                    if not over[i]:
                        continue
                    ok = clear_kernel(cand[i, 0], cand[i, 1], cand[i, 2], prm, mesh, stack)
                    if ok and sep_safe > 0:
                        gap = math.inf
                        for j in range(T):
                            if j == i:
                                continue
                            if j >= N:
                                qx, qy, qz = others[j - N, 0], others[j - N, 1], others[j - N, 2]
                            elif over[j]:
                                qx, qy, qz = cand[j, 0], cand[j, 1], cand[j, 2]
                            else:
                                qx, qy, qz = out_p[j, 0], out_p[j, 1], out_p[j, 2]
                            dx, dy, dz = cand[i, 0] - qx, cand[i, 1] - qy, cand[i, 2] - qz
                            gap = min(gap, math.sqrt(dx * dx + dy * dy + dz * dz))
                        ok = gap >= sep_safe
                    accept[i] = ok
                n_over = 0
                for i in range(N):
                    if accept[i]:
                        out_p[i, 0], out_p[i, 1], out_p[i, 2] = cand[i, 0], cand[i, 1], cand[i, 2]
                        d_lb[i] = -math.inf
                        over[i] = False
                    elif over[i]:
                        n_over += 1
                if n_over == 0:
                    break

    for i in range(N):
        for c in range(3):
            out_vel[i, c] = (out_p[i, c] - p[i, c]) / dt
            out_acc[i, c] = (out_vel[i, c] - velocity[i, c]) / dt
    return out_p


@compiled
def keepers_idle_kernel(p, out_p, mode, velocity, prm, out_vel, out_acc):
    """Whether the keepers of :func:`finish_kernel` leave the new positions ``out_p (N, 3)``
    as they are (no step from ``p`` longer than ``v_max dt``, no velocity change above
    ``a_max dt`` with the acceleration limit); then ``out_vel, out_acc`` hold the flown
    velocities and accelerations (a team querying its structure outside the kernels runs
    the numpy keepers only when this is False)."""
    N = p.shape[0]
    dt, v_max, a_max, acc_mode = prm[0], prm[1], prm[2], int(prm[3])
    lim, limit = v_max * dt, a_max * dt
    idle = True
    for i in range(N):
        dx, dy, dz = out_p[i, 0] - p[i, 0], out_p[i, 1] - p[i, 1], out_p[i, 2] - p[i, 2]
        if math.sqrt(dx * dx + dy * dy + dz * dz) > lim:
            idle = False
        for c in range(3):
            out_vel[i, c] = (out_p[i, c] - p[i, c]) / dt
            out_acc[i, c] = (out_vel[i, c] - velocity[i, c]) / dt
        if acc_mode > 0 and mode[i] != DONE:
            cx, cy, cz = out_vel[i, 0] - velocity[i, 0], out_vel[i, 1] - velocity[i, 1], out_vel[i, 2] - velocity[i, 2]
            if math.sqrt(cx * cx + cy * cy + cz * cz) > limit * (1 + 1e-6):
                idle = False
    return idle


@compiled
def move_kernel(
    p, n, v, ndot, others, mode, heading, d_lb, velocity, acceleration, mesh, prm, out_p, out_n, out_vel, out_acc
):
    """One motion step of every agent (motion ``_move`` without the landing test, its numpy
    reference): ``p, n (N, 3)`` the poses, ``v, ndot (N, 3)`` the commands, ``others (K, 3)``
    UAVs outside the team, ``mode (N,)``, ``heading (N, 3)`` the points goal-directed agents
    fly to (NaN: none), ``d_lb (N,)`` the surface distance bounds (updated in place),
    ``velocity, acceleration (N, 3)`` of the last step, ``mesh`` the structure
    (:func:`surface_point_kernel`), ``prm`` the :data:`MOVE_PARAMS`. Writes the new poses,
    velocities and accelerations into ``out_p, out_n, out_vel, out_acc``. The phase kernels
    it calls are the ones a team whose structure is not in ``mesh`` calls with the closest
    points queried in between (``CompiledMove``'s phases)."""
    N = p.shape[0]
    d_safe, v_max, kappa, has_surface = prm[6], prm[1], prm[12], prm[15] > 0.0
    stack = np.empty(_STACK, np.int64)
    near_d, near_c, ahead_c = np.empty(N), np.empty((N, 3)), np.empty((N, 3))
    if prm[10] > 0.0 and has_surface and prm[8] > 0:  # the radial barrier's closest points
        for i in range(N):
            if d_lb[i] < d_safe + prm[8] and mode[i] == GRADIENT:
                d, cx, cy, cz, _, _, _ = surface_point_kernel(p[i, 0], p[i, 1], p[i, 2], mesh, stack)
                near_d[i], near_c[i, 0], near_c[i, 1], near_c[i, 2] = d, cx, cy, cz
    command = command_kernel(
        p, v, others, mode, heading, d_lb, velocity, acceleration, near_d, near_c, prm, np.empty((N, 3))
    )
    if has_surface:
        for i in range(N):
            if d_lb[i] < d_safe + v_max / kappa:
                d, cx, cy, cz, _, _, _ = surface_point_kernel(p[i, 0], p[i, 1], p[i, 2], mesh, stack)
                near_d[i], near_c[i, 0], near_c[i, 1], near_c[i, 2] = d, cx, cy, cz
                ax = p[i, 0] + command[i, 0] / kappa
                ay = p[i, 1] + command[i, 1] / kappa
                az = p[i, 2] + command[i, 2] / kappa
                _, cx, cy, cz, _, _, _ = surface_point_kernel(ax, ay, az, mesh, stack)
                ahead_c[i, 0], ahead_c[i, 1], ahead_c[i, 2] = cx, cy, cz
    slide_step_kernel(p, n, command, ndot, d_lb, near_d, near_c, ahead_c, prm, out_p, out_n)
    check = np.empty(N, np.int64)
    check_d, check_c, check_normal, moved = np.empty(N), np.empty((N, 3)), np.empty((N, 3)), np.empty((N, 3))
    for _ in range(3):
        changed, count = project_floor_kernel(out_p, d_lb, prm, check)
        for k in range(count):
            i = check[k]
            d, cx, cy, cz, nx, ny, nz = surface_point_kernel(out_p[i, 0], out_p[i, 1], out_p[i, 2], mesh, stack)
            check_d[k], check_c[k, 0], check_c[k, 1], check_c[k, 2] = d, cx, cy, cz
            check_normal[k, 0], check_normal[k, 1], check_normal[k, 2] = nx, ny, nz
        fixed = project_fix_kernel(out_p, others, mode, check, count, check_d, check_c, check_normal, d_lb, prm, moved)
        if not (changed or fixed):
            break
    finish_kernel(p, out_p, others, mode, d_lb, velocity, mesh, prm, out_vel, out_acc)
    return out_p
