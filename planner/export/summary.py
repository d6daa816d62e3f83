"""The pre-flight mission summary an engineer reads before flying (issue 16, item 6).

:func:`mission_summary` measures the built missions themselves (not the plan): per UAV and
sortie the take-off time on the fleet clock, flight time, battery use, distance, waypoints,
items per format and firmware, photos, lowest height above the declared ground, smallest
clearance along the legs, smallest separation from the other UAVs on the common clock, peak
speed and acceleration, and every warning; then, per format, whether these missions can be
written as they are and why not where not. :func:`summary_text` renders it for the CLI;
:func:`planner.export.pipeline.plan_summary` is the entry point for the API (a plan folder
in, JSON out).

Acceleration of the flown path: along a leg the jerk-limited profile
(:mod:`planner.mission.profile`) accelerates at most at ``a_max``, ramping the acceleration
at most at ``j_max``; through a waypoint passed at speed ``v`` with a turn of ``theta`` the
autopilot cuts the corner inside its acceptance radius ``R``, on an arc of radius
``R / tan(theta/2)``, so the lateral acceleration is ``v^2 tan(theta/2) / R``
(:func:`corner_acceleration`). The reported ``peak_jerk_mps3`` is the along-track jerk of the
speed profile sampled every ``JERK_DT`` s (the corner's own jerk is the autopilot's).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from planner.mission import HOME, LAND, TAKEOFF, Mission, ResolvedMissionConfig
from planner.mission.angles import _unit
from planner.export.formats import format_module

__all__ = ["mission_summary", "summary_text", "corner_acceleration", "EXPORT_TARGETS"]

EXPORT_TARGETS = (
    ("plan", "px4"),
    ("plan", "ardupilot"),
    ("waypoints", "px4"),
    ("waypoints", "ardupilot"),
    ("kmz", "px4"),
    ("litchi", "px4"),
)
"""(format, firmware) pairs the summary counts items for (kmz and litchi ignore the firmware)."""
JERK_DT = 0.1
"""Sampling step (s) of the speed profile for the reported jerk."""
SEPARATION_DT = 0.1
"""Time step (s) of the common clock on which separations are measured."""


def corner_acceleration(m: Mission, acceptance_radius: float) -> np.ndarray:
    """``(W,)`` lateral acceleration (m/s^2) when passing each waypoint of ``m`` at its
    junction speed on the arc that cuts the corner within ``acceptance_radius`` (0 at stops,
    ends and straight-through waypoints)."""
    out = np.zeros(len(m.p))
    if len(m.p) < 3:
        return out
    d = np.diff(m.p, axis=0)
    cos_turn = np.clip(np.sum(_unit(d[:-1]) * _unit(d[1:]), axis=1), -1.0, 1.0)
    half = 0.5 * np.arccos(cos_turn)
    moving = (np.linalg.norm(d[:-1], axis=1) > 1e-9) & (np.linalg.norm(d[1:], axis=1) > 1e-9)
    v = m.v_junction[1:-1]
    out[1:-1] = np.where(moving & (v > 0), v**2 * np.tan(np.minimum(half, 1.5)) / max(acceptance_radius, 1e-6), 0.0)
    return out


def _speed_profile_peaks(m: Mission, sl: slice) -> tuple[float, float, float]:
    """Peak speed, along-track acceleration and jerk of the legs of ``sl`` (sampled)."""
    t0, t1 = float(m.t[sl.start]), float(m.t[sl.stop - 1])
    if t1 <= t0:
        return 0.0, 0.0, 0.0
    grid = np.arange(t0, t1 + JERK_DT, JERK_DT)
    pos, _, k = m.state_at(grid)
    # Distance along the path (not between samples: a chord across a corner is shorter).
    travelled = np.concatenate([[0.0], np.cumsum(m.leg_length[1:])])
    s = travelled[k - 1] + np.linalg.norm(pos - m.p[k - 1], axis=1)
    v = np.diff(s) / JERK_DT
    a = np.diff(v) / JERK_DT
    j = np.diff(a) / JERK_DT
    # Along-track only: the corner is handled by corner_acceleration.
    return (
        float(v.max()) if len(v) else 0.0,
        float(np.abs(a).max()) if len(a) else 0.0,
        float(np.abs(j).max()) if len(j) else 0.0,
    )


def _sortie_separation(missions: list[Mission], i: int, sl: slice) -> float | None:
    """Smallest distance (m) from UAV ``i`` to any other while ``i`` flies sortie ``sl``."""
    m = missions[i]
    if len(missions) < 2:
        return None
    grid = np.arange(float(m.t[sl.start]), float(m.t[sl.stop - 1]) + SEPARATION_DT, SEPARATION_DT)
    p, airborne, _ = m.state_at(grid)
    best = math.inf
    for j, other in enumerate(missions):
        if j == i:
            continue
        q, _, _ = other.state_at(grid)
        d = np.linalg.norm(p - q, axis=1)[airborne]
        if len(d):
            best = min(best, float(d.min()))
    return None if not math.isfinite(best) else best


def _sortie_clearance(m: Mission, sl: slice, surface, step: float) -> float | None:
    if surface is None:
        return None
    idx = np.arange(sl.start + 1, sl.stop)
    flown = m.airborne_leg()[idx] & ~np.isin(m.kind[idx], (TAKEOFF, LAND, HOME))
    idx = idx[flown & (np.linalg.norm(m.p[idx] - m.p[idx - 1], axis=1) > 1e-9)]
    if len(idx) == 0:
        return None
    return float(surface.segment_min_distance(m.p[idx - 1], m.p[idx], step=step).min())


def _format_counts(sortie: Mission, config: ResolvedMissionConfig) -> dict[str, int]:

    out = {}
    for fmt, fw in EXPORT_TARGETS:
        module = format_module(fmt)
        out[_target_name(fmt, fw)] = int(module.item_count(sortie, firmware=fw, config=config))
    return out


def _target_name(fmt: str, fw: str) -> str:
    return f"{fmt}/{fw}" if fmt in ("plan", "waypoints") else fmt


def mission_summary(
    missions: list[Mission],
    config: ResolvedMissionConfig,
    surface=None,
    *,
    ground_z: float | None = None,
    built_for: str | None = None,
) -> dict:
    """The pre-flight summary of ``missions`` (see the module docstring). ``built_for`` names
    the format whose item cap the sorties were cut to (for the advice on the others)."""

    uavs, warnings = [], []
    for i, m in enumerate(missions):
        sorties = []
        for s in range(m.n_sorties):
            sl = m.sortie_slice(s)
            sortie = m.sortie_mission(s)
            flight = float(m.sortie_times()[s])
            airborne = ~np.isin(sortie.kind, (HOME, LAND))
            corner = corner_acceleration(sortie, config.acceptance_radius)
            v_peak, a_track, jerk = _speed_profile_peaks(m, sl)
            clearance = _sortie_clearance(m, sl, surface, config.clearance_step)
            separation = _sortie_separation(missions, i, sl)
            row: dict[str, Any] = {
                "sortie": s,
                "takeoff_time_s": round(float(m.t[sl.start] + m.hold[sl.start]), 1),
                "flight_time_s": round(flight, 1),
                "battery_fraction": round(flight / config.max_sortie_time, 3),
                "distance_m": round(float(sortie.leg_length[1:].sum()), 1),
                "waypoints": len(sortie),
                "items": _format_counts(sortie, config),
                "photos": int(sortie.photo.sum()),
                "min_agl_m": round(float(sortie.altitude[airborne].min()), 2) if airborne.any() else None,
                "min_clearance_m": None if clearance is None else round(clearance, 2),
                "min_separation_m": None if separation is None else round(separation, 2),
                "peak_speed_mps": round(v_peak, 2),
                "peak_accel_mps2": round(max(a_track, float(corner.max()) if len(corner) else 0.0), 2),
                "peak_jerk_mps3": round(jerk, 1),
            }
            sorties.append(row)
            where = f"UAV {m.uav} sortie {s}"
            if row["battery_fraction"] > 0.9:
                warnings.append(f"{where}: uses {100 * row['battery_fraction']:.0f} % of max_sortie_time")
            if row["peak_accel_mps2"] > config.a_max * 1.05:
                warnings.append(
                    f"{where}: {row['peak_accel_mps2']:.1f} m/s^2 through a corner at the "
                    f"{config.acceptance_radius} m acceptance radius, above a_max = {config.a_max}"
                )
            if config.j_max is not None and row["peak_jerk_mps3"] > config.j_max * 1.05:
                warnings.append(f"{where}: {row['peak_jerk_mps3']:.1f} m/s^3 along a leg, above j_max = {config.j_max}")
            if separation is not None and config.min_separation and separation < 1.1 * config.min_separation:
                warnings.append(
                    f"{where}: passes {separation:.2f} m from another UAV (min_separation "
                    f"{config.min_separation} m, less than 10 % margin)"
                )
            if clearance is not None and clearance < 1.1 * config.min_clearance:
                warnings.append(
                    f"{where}: passes {clearance:.2f} m from the structure (min_clearance "
                    f"{config.min_clearance} m, less than 10 % margin)"
                )
        delays = [r["takeoff_time_s"] for r in sorties]
        uavs.append(
            {
                "uav": m.uav,
                "home": np.round(m.home, 3).tolist(),
                "sorties": sorties,
                "takeoff_times_s": delays,
                "flight_time_s": round(m.flight_time, 1),
                "distance_m": round(m.path_length, 1),
                "photos": int(m.photo.sum()),
            }
        )
    if len(missions) > 1 and any(len(u["takeoff_times_s"]) > 1 or u["takeoff_times_s"][0] > 0 for u in uavs):
        warnings.append(
            "take off every sortie at its take-off time on the fleet clock: the MAVLink, DJI and "
            "Litchi files cannot express a ground wait, and the separations assume it"
        )
    exports = {}
    for fmt, fw in EXPORT_TARGETS:
        module = format_module(fmt)
        lim = module.limits(fw)
        name = _target_name(fmt, fw)
        worst = max((r["items"][name] for u in uavs for r in u["sorties"]), default=0)
        reasons = []
        if lim.max_items is not None and worst > lim.max_items:
            reasons.append(
                f"a sortie needs {worst} items > {lim.max_items}: export with --format {fmt}"
                + (f" --firmware {fw}" if fmt in ("plan", "waypoints") else "")
                + " to cut the sorties to fit"
            )
        if lim.max_speed is not None:
            fast = max((float(m.speed.max()) for m in missions), default=0.0)
            if fast > lim.max_speed + 1e-9:
                reasons.append(f"speed {fast:.1f} m/s > {lim.max_speed} m/s")
        if lim.gimbal_pitch_range is not None:
            lo, hi = lim.gimbal_pitch_range
            pitch = np.concatenate([m.pitch[~np.isin(m.kind, (HOME, LAND))] for m in missions])
            if len(pitch) and (pitch.min() < lo - 1e-9 or pitch.max() > hi + 1e-9):
                reasons.append(
                    f"gimbal pitch {math.degrees(pitch.min()):.0f}..{math.degrees(pitch.max()):.0f} deg "
                    f"outside [{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg"
                )
        exports[name] = {
            "ok": not reasons,
            "max_items_per_sortie": worst,
            "cap": lim.max_items,
            "why_not": "; ".join(reasons) or None,
        }
    return {
        "built_for": built_for,
        "ground_z": ground_z,
        "uavs": uavs,
        "warnings": warnings,
        "exports": exports,
        "limits": {
            "min_agl_m": config.altitude_min,
            "min_clearance_m": config.min_clearance,
            "min_separation_m": config.min_separation,
            "a_max_mps2": config.a_max,
            "v_max_mps": config.v_max,
            "max_sortie_time_s": config.max_sortie_time,
        },
    }


def summary_text(summary: dict) -> str:
    """The summary as lines for a terminal."""
    lines = []
    for u in summary["uavs"]:
        takeoffs = ", ".join(f"{t:.0f}" for t in u["takeoff_times_s"])
        lines.append(
            f"UAV {u['uav']}: {len(u['sorties'])} sortie(s), flight time {u['flight_time_s']:.0f} s, "
            f"path {u['distance_m']:.0f} m, {u['photos']} photos, take-off at t = {takeoffs} s"
        )
        for r in u["sorties"]:
            items = ", ".join(f"{k} {v}" for k, v in r["items"].items())
            lines.append(
                f"  sortie {r['sortie']}: take-off t = {r['takeoff_time_s']:.0f} s, flight "
                f"{r['flight_time_s']:.0f} s ({100 * r['battery_fraction']:.0f} % battery), {r['distance_m']:.0f} m, "
                f"{r['waypoints']} waypoints, {r['photos']} photos; min AGL {r['min_agl_m']} m, clearance "
                f"{r['min_clearance_m']} m, separation {r['min_separation_m']} m; peak {r['peak_speed_mps']} m/s, "
                f"{r['peak_accel_mps2']} m/s^2; items: {items}"
            )
    for name, e in summary["exports"].items():
        lines.append(f"export {name}: " + ("ok" if e["ok"] else f"not as built ({e['why_not']})"))
    lines += [f"warning: {w}" for w in summary["warnings"]]
    return "\n".join(lines)
