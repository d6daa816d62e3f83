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

An export times each sortie tens of times (synchronisation, de-confliction, item caps), so
the junction passes and :func:`fastest_cruise`'s bisection were most of its CPU (the
turbine's PX4 export: 30 of 53 s under cProfile). Both have compiled scalar kernels
(:mod:`planner._jit`); the numpy code stays the reference under ``PLANNER_JIT=0``
(``tests/planner/mission/test_jerk_profile.py`` checks they agree).
"""

from __future__ import annotations

import math

import numpy as np

from planner._jit import compiled, kernel_operands

__all__ = [
    "phase_time",
    "phase_distance",
    "phase_position",
    "reachable_speed_scalar",
    "leg_time",
    "fastest_cruise",
    "cruise_for_time",
    "leg_position",
    "leg_time_scalar",
    "junction_passes",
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


def _phase_time_scalar(dv: float, a: float, j: float) -> float:
    dv = abs(dv)
    if dv <= 1e-12:
        return 0.0
    if not math.isfinite(j):
        return dv / a
    a_p = min(a, math.sqrt(dv * j))
    return dv / a_p + a_p / j


def leg_time_scalar(L: float, v0: float, v1: float, vc: float, a: float, j: float) -> float:
    """:func:`leg_time` of one leg, in floats (the fleet's synchronisation stretches legs one at
    a time)."""
    if L <= 1e-12:
        return 0.0
    vc = max(vc, v0, v1)
    t1, t3 = _phase_time_scalar(vc - v0, a, j), _phase_time_scalar(vc - v1, a, j)
    d = 0.5 * (v0 + vc) * t1 + 0.5 * (vc + v1) * t3
    return t1 + t3 + max(L - d, 0.0) / max(vc, 1e-12)


_phase_time_kernel = compiled(_phase_time_scalar)
_reachable_speed_kernel = compiled(reachable_speed_scalar)


@compiled
def _changes_distance_kernel(v0, vc, v1, a, j):  # pragma: no cover - compiled
    """Distance of the speed changes ``v0 -> vc -> v1`` (:func:`phase_distance`, in floats)."""
    return 0.5 * (v0 + vc) * _phase_time_kernel(vc - v0, a, j) + 0.5 * (vc + v1) * _phase_time_kernel(v1 - vc, a, j)


@compiled
def _fastest_cruise_kernel(L, v0, v1, v_max, a, j, out):  # pragma: no cover - compiled
    """:func:`_fastest_cruise_numpy` leg by leg, the same arithmetic in floats, into ``out``."""
    for k in range(len(L)):
        lo = max(v0[k], v1[k])
        hi = max(v_max[k], lo)
        if _changes_distance_kernel(v0[k], hi, v1[k], a, j) <= L[k]:
            out[k] = hi
            continue
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if _changes_distance_kernel(v0[k], mid, v1[k], a, j) <= L[k]:
                lo = mid
            else:
                hi = mid
        out[k] = lo


@compiled
def _junction_passes_kernel(v_j, L, a, j):  # pragma: no cover - compiled
    """:func:`junction_passes` in place, compiled."""
    for k in range(1, len(v_j)):
        v_j[k] = min(v_j[k], _reachable_speed_kernel(v_j[k - 1], L[k - 1], a, j))
    for k in range(len(v_j) - 2, -1, -1):
        v_j[k] = min(v_j[k], _reachable_speed_kernel(v_j[k + 1], L[k], a, j))


def junction_passes(v_j: np.ndarray, L: np.ndarray, a: float, j: float) -> None:
    """Lower the junction speeds ``v_j: (W,)`` in place so that each is reachable from its
    neighbours over the legs ``L: (W - 1,)`` within ``a`` and ``j``: a forward pass
    (accelerating) then a backward one (braking)."""
    if _junction_passes_kernel.enabled:
        _junction_passes_kernel.get()(v_j, np.ascontiguousarray(L, dtype=np.float64), float(a), float(j))
        return
    for k in range(1, len(v_j)):
        v_j[k] = min(v_j[k], reachable_speed_scalar(v_j[k - 1], L[k - 1], a, j))
    for k in range(len(v_j) - 2, -1, -1):
        v_j[k] = min(v_j[k], reachable_speed_scalar(v_j[k + 1], L[k], a, j))


def fastest_cruise(L, v0, v1, v_max, a: float, j: float) -> np.ndarray:
    """Highest cruise ``<= v_max`` (a number or one per leg; at least ``max(v0, v1)``) whose two
    speed changes fit in ``L``; ``v1`` must be reachable from ``v0`` within ``L`` (the junction
    passes ensure it). A bisection on each leg (compiled when numba is available)."""
    L, v0, v1, v_max = kernel_operands(L, v0, v1, v_max)
    if not _fastest_cruise_kernel.enabled:
        return _fastest_cruise_numpy(L, v0, v1, v_max, a, j)
    out = np.empty(L.shape)
    _fastest_cruise_kernel.get()(
        L.reshape(-1),
        v0.reshape(-1),
        v1.reshape(-1),
        v_max.reshape(-1),
        float(a),
        float(j),
        out.reshape(-1),
    )
    return out


def _fastest_cruise_numpy(L, v0, v1, v_max, a: float, j: float) -> np.ndarray:
    """:func:`fastest_cruise` in numpy (the reference of the compiled kernel)."""
    lo = np.maximum(v0, v1)
    hi = np.maximum(v_max, lo)
    fits = phase_distance(v0, hi, a, j) + phase_distance(hi, v1, a, j) <= L
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        ok = phase_distance(v0, mid, a, j) + phase_distance(mid, v1, a, j) <= L
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return np.where(fits, np.maximum(v_max, np.maximum(v0, v1)), lo)


def _reachable_from_rest(D: np.ndarray, a: float, j: float) -> np.ndarray:
    """Highest speed (m/s) reached from rest within ``D`` m: the vectorised
    :func:`reachable_speed_scalar` at ``v0 = 0``."""
    if not math.isfinite(j):
        return np.sqrt(2 * a * D)
    # Full acceleration reached when D >= a^3 / j^2: (dv/2)(dv/a + a/j) = D.
    qb = a / (2 * j)
    full = a * (-qb + np.sqrt(qb * qb + 2 * D / a))
    # Below a_max: dv = j s^2 with j s^3 = D.
    return np.where(D >= a**3 / j**2, full, j * np.cbrt(D / j) ** 2)


def _cruise_for_time_scalar(L: float, T: float, v_max: float, a: float, j: float) -> float:
    """:func:`cruise_for_time` for one leg, in floats (numpy's per-call cost is most of it)."""
    if L <= 1e-12:
        return 0.0
    hi = min(v_max, reachable_speed_scalar(0.0, 0.5 * L, a, j))
    if not math.isfinite(T):
        return 0.0
    ramp = a / j if math.isfinite(j) else 0.0

    def duration(vc: float) -> float:  # stop-to-stop, reaching vc
        a_p = min(a, math.sqrt(vc * j)) if math.isfinite(j) else a
        return vc / a_p + (a_p / j if math.isfinite(j) else 0.0) + L / vc

    if hi <= 0.0 or T <= duration(hi):
        return hi
    t_a = T - ramp
    vc = 0.5 * a * (t_a - math.sqrt(max(t_a * t_a - 4 * L / a, 0.0)))
    if vc < a * ramp:  # below full acceleration: bisect s = sqrt(vc) as the array version does
        lo_s, hi_s = 0.0, math.sqrt(min(a * ramp, hi))
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo_s + hi_s)
            if 2 * mid / math.sqrt(j) + L / max(mid * mid, 1e-300) > T:
                lo_s = mid
            else:
                hi_s = mid
        vc = hi_s * hi_s
    return min(max(vc, 0.0), hi)


def cruise_for_time(L, T, v_max, a: float, j: float) -> np.ndarray:
    """Cruise speed (m/s) of stop-to-stop legs of length ``L`` (m) flown in ``T`` s (``T`` at
    least the fastest time; the fastest cruise otherwise).

    In closed form (the export's de-confliction slows thousands of legs one at a time): a
    stop-to-stop leg cruising at ``vc`` lasts ``T(vc) = t_p(vc) + L / vc`` with ``t_p`` the
    duration of one speed change, falling in ``vc`` up to the fastest cruise. At full
    acceleration (``vc >= a^2 / j``) that is a quadratic in ``vc``; below it ``t_p = 2
    sqrt(vc / j)``, bisected (only for legs slower than ``a^2 / j``, 0.5 m/s by default).
    """
    if np.ndim(L) == 0 and np.ndim(T) == 0 and np.ndim(v_max) == 0:  # one leg at a time from the de-confliction
        return np.asarray(_cruise_for_time_scalar(float(L), float(T), float(v_max), a, j))
    L, T, v_max = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (L, T, v_max)))
    hi = np.minimum(v_max, _reachable_from_rest(0.5 * np.maximum(L, 0.0), a, j))
    ramp = a / j if math.isfinite(j) else 0.0
    v_full = a * ramp  # the slowest cruise reaching a_max
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        t_a = T - ramp
        root = 0.5 * a * (t_a - np.sqrt(np.maximum(t_a * t_a - 4 * L / a, 0.0)))
        vc = np.where(np.isfinite(T), root, 0.0)
        below = vc < v_full
        if np.any(below):
            # 2 s^3 / sqrt(j) - T s^2 + L = 0 for s = sqrt(vc); T(s) falls up to the fastest
            # cruise (beyond it the leg would not reach vc and the formula no longer holds).
            lo_s, hi_s = np.zeros(L.shape), np.sqrt(np.minimum(v_full, hi))
            for _ in range(_BISECTIONS):
                mid = 0.5 * (lo_s + hi_s)
                slow = 2 * mid / math.sqrt(j) + L / np.maximum(mid * mid, 1e-300) > T
                lo_s, hi_s = np.where(slow, mid, lo_s), np.where(slow, hi_s, mid)
            vc = np.where(below, hi_s * hi_s, vc)
        vc = np.where(T > leg_time(L, 0.0, 0.0, np.maximum(hi, 1e-12), a, j), np.clip(vc, 0.0, hi), hi)
    return np.where(L > 1e-12, vc, 0.0)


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
