"""Arrival times under speed, acceleration, jerk, yaw-rate and camera-turn limits (jerk-limited
legs, :mod:`planner.mission.profile`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from planner._jit import compiled
from planner.mission.angles import _angle_between, _unit, _wrap, camera_heading
from planner.mission.config import _EPS_LEG
from planner.mission.profile import cruise_for_time, fastest_cruise, junction_passes, leg_time


def time_parametrise(
    p: np.ndarray,
    n: np.ndarray,
    *,
    speed_step: float = 0.0,
    leg_cap: np.ndarray | None = None,
    speed_min: float = 0.0,
    **limits: Any,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_time_parametrise` (arguments and returns there) with, for ``speed_step > 0``,
    legs in runs of cruises within ``speed_step`` of each other flown at the run's slowest
    (:func:`held_speeds`; legs slower than ``speed_min`` keep theirs): consecutive legs then share a speed, which an autopilot is given
    once (one MAVLink ``DO_CHANGE_SPEED``). Only ever slower: the held speed is a cap on the leg
    and the sortie is timed again with it (lower junction speeds can lower a short leg's peak
    again, which the next round holds: a few rounds)."""
    args: dict[str, Any] = dict(limits, speed_min=speed_min)
    out = _time_parametrise(p, n, leg_cap=leg_cap, **args)
    if speed_step <= 0 or len(out[2]) < 3:
        return out
    cap = np.full(len(out[2]), np.inf) if leg_cap is None else np.asarray(leg_cap, dtype=np.float64).copy()
    for _ in range(6):
        speed = out[2]
        held = held_speeds(speed, speed_step, floor=speed_min)
        off = speed - held > 1e-6
        if not off.any():
            break
        cap[off] = np.minimum(cap[off], held[off])
        out = _time_parametrise(p, n, leg_cap=cap, **args)
    return out


def held_speeds(speed: np.ndarray, step: float, floor: float = 0.0) -> np.ndarray:
    """``(W,)`` commanded leg speeds for planned cruises ``speed: (W,)`` (``[0]`` unused): greedy
    runs of consecutive legs whose cruises span at most ``step`` (the fewest such runs: a run is
    only closed by a leg that cannot join it), each leg of a run commanded at the run's slowest
    cruise. Never above the planned cruise, at most ``step`` below it. Legs slower than
    ``floor`` (rotations on the spot, crawls at the slowest commandable speed) keep their own
    and do not close a run: a run is never slowed to their speed."""
    out = np.asarray(speed, dtype=np.float64).copy()
    if _held_speeds_kernel.enabled:
        _held_speeds_kernel.get()(out, float(step), float(floor))
        return out
    legs = [k for k in range(1, len(out)) if out[k] >= floor]
    if not legs:
        return out
    run, lo, hi = [legs[0]], out[legs[0]], out[legs[0]]
    for k in legs[1:]:
        v = out[k]
        if max(hi, v) - min(lo, v) <= step:
            run.append(k)
            lo, hi = min(lo, v), max(hi, v)
            continue
        out[run] = lo
        run, lo, hi = [k], v, v
    out[run] = lo
    return out


@compiled
def _held_speeds_kernel(out, step, floor):  # pragma: no cover - compiled
    """:func:`held_speeds` in place on ``out``, compiled: a run is the legs (at least
    ``floor``) from ``first`` to the current one; closing it sets those legs to its slowest."""
    first, lo, hi = -1, 0.0, 0.0
    for k in range(1, len(out)):
        v = out[k]
        if v < floor:
            continue
        if first >= 0 and max(hi, v) - min(lo, v) <= step:
            lo, hi = min(lo, v), max(hi, v)
            continue
        if first >= 0:
            _close_run(out, first, k, lo, floor)
        first, lo, hi = k, v, v
    if first >= 0:
        _close_run(out, first, len(out), lo, floor)


@compiled
def _close_run(out, first, end, lo, floor):  # pragma: no cover - compiled
    for i in range(first, end):
        if out[i] >= floor:
            out[i] = lo


def _time_parametrise(
    p: np.ndarray,
    n: np.ndarray,
    *,
    v_max: float,
    a_max: float,
    yaw_rate_max: float,
    omega_max: float,
    stop: np.ndarray | None = None,
    hold: np.ndarray | None = None,
    speed_min: float = 0.0,
    corner_radius: float | None = None,
    j_max: float = math.inf,
    v_cap: np.ndarray | None = None,
    leg_cap: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Arrival times, junction speeds and leg cruise speeds for waypoints ``p, n: (W, 3)``.

    Each leg follows a jerk-limited speed profile (speed changes with the acceleration
    ramped at ``j_max`` up to ``a_max`` and back to 0, cruise, brake the same way; the
    trapezoid when ``j_max`` is infinite) between junction speeds; the junction speed at a waypoint is ``v_max`` times the cosine
    of the turn angle (0 for turns of 90 degrees or more, at ``stop`` waypoints and at both
    ends), with ``corner_radius`` (the autopilot's acceptance radius ``R``) also at most
    ``sqrt(a_max R / tan(theta / 2))``: the arc that cuts a turn of ``theta`` within ``R`` has
    radius ``R / tan(theta / 2)``, so the lateral acceleration stays within ``a_max``; then
    lowered by a forward and a backward pass so that ``a_max`` and ``j_max`` suffice. A leg whose
    heading change (at ``yaw_rate_max``) or camera-axis turn (at ``omega_max``) needs more
    time is flown from and to a stop with a lower cruise speed, but never slower than
    ``speed_min`` (autopilots reject or ignore crawling speeds): the rest of the turn then
    happens on arrival, as extra hold time. ``hold: (W,)`` waits after arrival. Returns
    arrival times ``t (W,)`` (``t[0] = 0``), ``v_junction (W,)``, ``speed (W,)`` (cruise of
    the leg ending at each waypoint, ``speed[0] = 0``) and the holds ``(W,)`` including
    those turn waits.

    ``v_cap: (W,)`` caps the speed when passing each waypoint (a photo's blur speed) and
    ``leg_cap: (W,)`` the cruise of the leg ending at each waypoint (``[0]`` unused); a junction
    is never faster than the cruise of either leg it joins, so that an autopilot given only the
    legs' speeds (MAVLink ``DO_CHANGE_SPEED``, DJI ``waypointSpeed``) cannot pass it faster.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    W = len(p)
    hold = np.zeros(W) if hold is None else np.asarray(hold, dtype=np.float64).copy()
    stop = np.zeros(W, dtype=bool) if stop is None else np.asarray(stop, dtype=bool).copy()
    if W == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)
    stop[[0, -1]] = True
    stop |= hold > 0
    d = np.diff(p, axis=0)
    L = np.linalg.norm(d, axis=1)
    moving = L > _EPS_LEG
    yaw = camera_heading(n)
    t_turn = (
        np.maximum(np.abs(_wrap(np.diff(yaw))) / yaw_rate_max, _angle_between(n[:-1], n[1:]) / omega_max)
        if W > 1
        else np.zeros(0)
    )
    leg_v_max = np.full(W - 1, float(v_max))
    if leg_cap is not None:
        leg_v_max = np.minimum(leg_v_max, np.asarray(leg_cap, dtype=np.float64)[1:])
    cap = np.full(W, np.inf) if v_cap is None else np.asarray(v_cap, dtype=np.float64).copy()
    if W > 1:
        cap[:-1] = np.minimum(cap[:-1], leg_v_max)
        cap[1:] = np.minimum(cap[1:], leg_v_max)
    limited = np.zeros(W - 1, dtype=bool)
    for _ in range(4):
        v_j = np.zeros(W)
        if W > 2:
            cos_turn = np.sum(_unit(d[:-1]) * _unit(d[1:]), axis=1)
            v_j[1:-1] = v_max * np.clip(cos_turn, 0.0, 1.0)
            if corner_radius is not None and corner_radius > 0:
                tan_half = np.tan(0.5 * np.arccos(np.clip(cos_turn, -1.0, 1.0)))
                v_j[1:-1] = np.minimum(v_j[1:-1], np.sqrt(a_max * corner_radius / np.maximum(tan_half, 1e-12)))
            v_j[1:-1][~(moving[:-1] & moving[1:])] = 0.0
        v_j = np.minimum(v_j, cap)
        v_j[stop] = 0.0
        v_j[:-1][limited] = 0.0
        v_j[1:][limited] = 0.0
        junction_passes(v_j, L, a_max, j_max)
        v0, v1 = v_j[:-1], v_j[1:]
        vc = fastest_cruise(L, v0, v1, leg_v_max, a_max, j_max)
        t_leg = leg_time(L, v0, v1, vc, a_max, j_max)
        new = (t_leg < t_turn - 1e-9) & ~limited
        if not new.any():
            break
        limited |= new
    # Legs limited by turning: from stop to stop in t_turn, the cruise that takes that long.
    T = np.maximum(t_leg, t_turn)
    slow = T > t_leg + 1e-9
    if slow.any():
        Ts, Ls = T[slow], L[slow]
        vc[slow] = cruise_for_time(Ls, Ts, leg_v_max[slow], a_max, j_max)
        crawl = slow & moving & (vc < speed_min)
        if crawl.any():
            # Fly stop-to-stop at speed_min (legs > _EPS_LEG reach it for any sane a_max)
            # and finish the turn hovering at the arrival waypoint.
            Lc = L[crawl]
            peak = np.minimum(speed_min, fastest_cruise(Lc, 0.0, 0.0, leg_v_max[crawl], a_max, j_max))
            t_fly = leg_time(Lc, 0.0, 0.0, peak, a_max, j_max)
            hold[1:][crawl] += np.maximum(T[crawl] - t_fly, 0.0)
            vc[crawl], T[crawl] = peak, t_fly
    speed = np.concatenate([[0.0], vc])
    depart = np.concatenate([[0.0], T])
    # t[k] = t[k - 1] + hold[k - 1] + depart[k], in that order: one running sum over the
    # interleaved holds and legs (np.cumsum adds sequentially).
    steps = np.empty(2 * (W - 1))
    steps[0::2], steps[1::2] = hold[:-1], depart[1:]
    t = np.zeros(W)
    t[1:] = np.cumsum(steps)[1::2]
    return t, v_j, speed, hold
