"""Jerk-limited speed profiles along a straight leg (a "double S" per speed change).

A change of speed by ``dv`` under an acceleration limit ``a`` and a jerk limit ``j`` ramps
the acceleration up at ``j``, holds it at ``a_p = min(a, sqrt(dv j))`` and ramps it down at
``j``: it lasts ``dv / a_p + a_p / j`` and, being symmetric, covers the mean of the two
speeds times that duration. Every phase starts and ends at zero acceleration, so legs
chain with a continuous along-track acceleration and a jerk within ``j`` everywhere. With
``j = inf`` every formula reduces to the trapezoid (constant ``a``).

A leg from ``v0`` to ``v1`` with cruise ``vc`` is: speed change ``v0 -> vc``, cruise,
speed change ``vc -> v1``. Arrays broadcast; the scalar :func:`reachable_speed_scalar`
serves the sequential junction-speed passes of :func:`planner.mission.timing.time_parametrise`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "phase_time",
    "phase_distance",
    "phase_position",
    "reachable_speed_scalar",
    "leg_time",
    "fastest_cruise",
    "cruise_for_time",
    "leg_position",
]

_BISECTIONS = 48


def _peak_acceleration(dv: np.ndarray, a: float, j: float) -> np.ndarray:
    return np.minimum(a, np.sqrt(np.abs(dv) * j)) if math.isfinite(j) else np.full(np.shape(dv), float(a))


def phase_time(dv, a: float, j: float) -> np.ndarray:
    """Duration (s) of a speed change by ``|dv|`` (m/s) within ``a`` (m/s^2) and ``j`` (m/s^3)."""
    dv = np.abs(np.asarray(dv, dtype=np.float64))
    a_p = _peak_acceleration(dv, a, j)
    ramp = a_p / j if math.isfinite(j) else 0.0
    return np.where(dv > 1e-12, dv / np.maximum(a_p, 1e-300) + ramp, 0.0)


def phase_distance(v_from, v_to, a: float, j: float) -> np.ndarray:
    """Distance (m) covered while the speed changes from ``v_from`` to ``v_to``."""
    v_from, v_to = np.asarray(v_from, dtype=np.float64), np.asarray(v_to, dtype=np.float64)
    return 0.5 * (v_from + v_to) * phase_time(v_to - v_from, a, j)


def phase_position(tau, v_from, v_to, a: float, j: float) -> np.ndarray:
    """Distance (m) covered ``tau`` s into the speed change ``v_from -> v_to`` (clipped to it)."""
    tau = np.asarray(tau, dtype=np.float64)
    v_from, v_to = np.broadcast_arrays(np.asarray(v_from, dtype=np.float64), np.asarray(v_to, dtype=np.float64))
    dv = v_to - v_from
    sign = np.where(dv >= 0, 1.0, -1.0)
    a_p = _peak_acceleration(dv, a, j)
    t_j = a_p / j if math.isfinite(j) else np.zeros_like(a_p)
    t_a = np.where(np.abs(dv) > 1e-12, np.maximum(np.abs(dv) / np.maximum(a_p, 1e-300) - t_j, 0.0), 0.0)
    jj = j if math.isfinite(j) else 0.0
    tau = np.clip(tau, 0.0, 2 * t_j + t_a)
    # Ramp up (jerk sign * j), constant acceleration sign * a_p, ramp down.
    r1 = np.minimum(tau, t_j)
    s = v_from * r1 + sign * jj * r1**3 / 6
    v1 = v_from + sign * 0.5 * jj * t_j**2
    s1 = v_from * t_j + sign * jj * t_j**3 / 6
    r2 = np.clip(tau - t_j, 0.0, t_a)
    s = np.where(tau > t_j, s1 + v1 * r2 + sign * 0.5 * a_p * r2**2, s)
    v2 = v1 + sign * a_p * t_a
    s2 = s1 + v1 * t_a + sign * 0.5 * a_p * t_a**2
    r3 = np.clip(tau - t_j - t_a, 0.0, t_j)
    s = np.where(tau > t_j + t_a, s2 + v2 * r3 + sign * (0.5 * a_p * r3**2 - jj * r3**3 / 6), s)
    return s


def reachable_speed_scalar(v0: float, L: float, a: float, j: float) -> float:
    """Highest speed reachable from ``v0`` within ``L`` m (by symmetry also the highest speed
    from which ``v0`` is reachable by braking within ``L``)."""
    if L <= 0:
        return v0
    if not math.isfinite(j):
        return math.sqrt(v0 * v0 + 2 * a * L)
    dv_full = a * a / j  # smallest change that reaches a_max
    if (v0 + 0.5 * dv_full) * (2 * a / j) <= L:
        # (v0 + dv/2)(dv/a + a/j) = L: a quadratic in dv.
        qa, qb, qc = 1 / (2 * a), v0 / a + a / (2 * j), v0 * a / j - L
        return v0 + (-qb + math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
    # Below a_max: dv = j s^2 with j s^3 + 2 v0 s = L; Newton from above (convex, increasing).
    s = (L / j) ** (1 / 3)
    if v0 > 0:
        s = min(s, L / (2 * v0))
    for _ in range(40):
        f = j * s**3 + 2 * v0 * s - L
        step = f / (3 * j * s * s + 2 * v0)
        s -= step
        if abs(step) < 1e-12 * max(s, 1e-9):
            break
    return v0 + j * s * s


def leg_time(L, v0, v1, vc, a: float, j: float) -> np.ndarray:
    """Duration (s) of legs of length ``L`` from ``v0`` to ``v1`` cruising at ``vc``."""
    L = np.asarray(L, dtype=np.float64)
    vc = np.maximum(vc, np.maximum(v0, v1))
    d = phase_distance(v0, vc, a, j) + phase_distance(vc, v1, a, j)
    cruise = np.maximum(L - d, 0.0) / np.maximum(vc, 1e-12)
    return np.where(L > 1e-12, phase_time(vc - v0, a, j) + phase_time(vc - v1, a, j) + cruise, 0.0)


def fastest_cruise(L, v0, v1, v_max: float, a: float, j: float) -> np.ndarray:
    """Highest cruise ``<= v_max`` (at least ``max(v0, v1)``) whose two speed changes fit in
    ``L``; ``v1`` must be reachable from ``v0`` within ``L`` (the junction passes ensure it)."""
    L, v0, v1 = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (L, v0, v1)))
    lo = np.maximum(v0, v1)
    hi = np.maximum(np.full(lo.shape, float(v_max)), lo)
    fits = phase_distance(v0, hi, a, j) + phase_distance(hi, v1, a, j) <= L
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        ok = phase_distance(v0, mid, a, j) + phase_distance(mid, v1, a, j) <= L
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return np.where(fits, np.maximum(float(v_max), np.maximum(v0, v1)), lo)


def cruise_for_time(L, T, v_max: float, a: float, j: float) -> np.ndarray:
    """Cruise speed of stop-to-stop legs of length ``L`` flown in ``T`` s (``T`` at least
    the fastest time): the leg time falls as the cruise rises, bisected."""
    L, T = np.broadcast_arrays(np.asarray(L, dtype=np.float64), np.asarray(T, dtype=np.float64))
    zero = np.zeros(L.shape)
    lo, hi = zero.copy(), fastest_cruise(L, zero, zero, v_max, a, j)
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        slow = leg_time(L, zero, zero, np.maximum(mid, 1e-12), a, j) > T
        lo, hi = np.where(slow, mid, lo), np.where(slow, hi, mid)
    return hi


def leg_position(tau, T, L, v0, v1, vc, a: float, j: float) -> np.ndarray:
    """Distance (m) travelled ``tau`` s into legs of length ``L`` flown in ``T`` s from
    ``v0`` to ``v1`` cruising at ``vc`` (rescaled so that every leg ends exactly at ``L``)."""
    vc = np.maximum(vc, np.maximum(v0, v1))
    t1, t3 = phase_time(vc - v0, a, j), phase_time(vc - v1, a, j)
    t2 = np.maximum(T - t1 - t3, 0.0)
    s = (
        phase_position(np.minimum(tau, t1), v0, vc, a, j)
        + vc * np.clip(tau - t1, 0.0, t2)
        + phase_position(np.clip(tau - t1 - t2, 0.0, t3), vc, v1, a, j)
    )
    total = phase_distance(v0, vc, a, j) + vc * t2 + phase_distance(vc, v1, a, j)
    return np.where(total > 1e-12, s * L / np.maximum(total, 1e-12), np.where(tau >= T, L, 0.0))
