"""Safety rules of missions: :func:`validate_missions` and the separation check on a common clock."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from planner.mission.angles import _wrap
from planner.mission.blur import blur_pixels, turn_rates
from planner.mission.config import FormatLimits, HOME, LAND, MissionError, ResolvedMissionConfig, TAKEOFF, _EPS_LEG
from planner.mission.memo import BoundedMemo, array_key
from planner.mission.model import Mission


def _points_in_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``(N,) bool``: points ``xy: (N, 2)`` inside polygon ``poly: (V, 2)`` (even-odd rule)."""
    x, y = xy[:, 0:1], xy[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    straddle = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (np.sum(straddle & (x < x_cross), axis=1) % 2) == 1


def _segments_cross_polygon(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``(S,) bool``: segment ``a[k] -> b[k]`` (2-D) properly crosses an edge of ``poly``."""
    c, d = poly[None, :, :], np.roll(poly, -1, axis=0)[None, :, :]
    a, b = a[:, None, :], b[:, None, :]

    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    o1, o2 = orient(a, b, c), orient(a, b, d)
    o3, o4 = orient(c, d, a), orient(c, d, b)
    return np.any((o1 * o2 < 0) & (o3 * o4 < 0), axis=1)


def _fail(mission: Mission, waypoint: int, rule: str, detail: str):
    raise MissionError(mission.uav, int(waypoint), rule, detail)


def validate_missions(
    missions: list[Mission],
    surface,
    config: ResolvedMissionConfig,
    *,
    limits: FormatLimits | None = None,
    item_count=None,
) -> None:
    """Check every safety rule; raise :class:`MissionError` on the first violation.

    Rules, per UAV and waypoint: ``altitude`` (airborne waypoints within [altitude_min,
    altitude_max] above home), ``geofence`` (legs inside the polygon and under the ceiling),
    ``leg_length``, ``speed`` (commanded speeds of moving legs within [speed_min,
    speed_max]), ``blur`` (a photo passed in flight blurs at most ``max_blur_px``,
    :mod:`planner.mission.blur`), ``gimbal`` (pitch within the gimbal range, and a photo's
    commanded pitch within ``gimbal_pitch_tolerance`` of the planned one), ``heading`` (a
    photo's commanded heading within ``heading_tolerance`` of the planned one), ``battery`` (sortie times),
    ``clearance`` (the minimum distance from ``surface`` along every airborne leg, checked
    conservatively on samples ``clearance_step`` apart; the vertical take-off and landing
    legs only must not cross the surface), ``separation`` (between every pair of UAVs on a
    common time grid, following each leg's speed profile, while at least one of the two
    is airborne), and with ``limits`` the format's caps: ``waypoint_count`` (per sortie,
    ``item_count(Mission.sortie_mission(s)) -> int`` counting the format's items), leg length, speed,
    altitude range.
    """
    cfg = config.resolved()  # limits left unset: the vehicle defaults
    for m in missions:
        alt = m.altitude
        airborne_wp = ~np.isin(m.kind, (HOME, LAND))
        legs = m.leg_length
        flown = m.airborne_leg()
        bad = np.flatnonzero(
            airborne_wp & ((alt < cfg.altitude_min - cfg.altitude_tolerance - 1e-9) | (alt > cfg.altitude_max + 1e-9))
        )
        if len(bad):
            k = bad[0]
            _fail(m, k, "altitude", f"{alt[k]:.2f} m above home is outside [{cfg.altitude_min}, {cfg.altitude_max}] m")
        if limits is not None and limits.altitude_range is not None:
            lo, hi = limits.altitude_range
            bad = np.flatnonzero(airborne_wp & ((alt < lo) | (alt > hi)))
            if len(bad):
                _fail(
                    m,
                    bad[0],
                    "altitude",
                    f"{alt[bad[0]]:.2f} m above home is outside the {limits.name} range [{lo}, {hi}] m",
                )
        if cfg.geofence is not None or cfg.geofence_ceiling is not None:
            if cfg.geofence_ceiling is not None:
                bad = np.flatnonzero(alt > cfg.geofence_ceiling + 1e-9)
                if len(bad):
                    _fail(
                        m,
                        bad[0],
                        "geofence",
                        f"{alt[bad[0]]:.2f} m above home is above the ceiling {cfg.geofence_ceiling} m",
                    )
            if cfg.geofence is not None:
                poly = np.asarray(cfg.geofence, dtype=np.float64)
                outside = ~_points_in_polygon(m.p[:, :2], poly)
                crossing = np.zeros(len(m.p), dtype=bool)
                crossing[1:] = _segments_cross_polygon(m.p[:-1, :2], m.p[1:, :2], poly)
                bad = np.flatnonzero(outside | crossing)
                if len(bad):
                    k = bad[0]
                    what = "is outside" if outside[k] else "leaves"
                    _fail(m, k, "geofence", f"the leg to this waypoint {what} the geofence polygon")
        max_leg = (
            cfg.max_leg_length
            if limits is None or limits.max_leg_length is None
            else min(cfg.max_leg_length, limits.max_leg_length)
        )
        bad = np.flatnonzero(legs > max_leg + 1e-9)
        if len(bad):
            _fail(m, bad[0], "leg_length", f"leg of {legs[bad[0]]:.1f} m is longer than {max_leg} m")
        v_hi = cfg.speed_max if limits is None or limits.max_speed is None else min(cfg.speed_max, limits.max_speed)
        moving = flown & (legs > _EPS_LEG)
        bad = np.flatnonzero(moving & ((m.speed < cfg.speed_min - 1e-9) | (m.speed > v_hi + 1e-9)))
        if len(bad):
            k = bad[0]
            _fail(m, k, "speed", f"commanded speed {m.speed[k]:.3f} m/s is outside [{cfg.speed_min}, {v_hi}] m/s")
        pitch = m.pitch
        bad = np.flatnonzero(
            airborne_wp & ((pitch < cfg.gimbal_pitch_min - 1e-9) | (pitch > cfg.gimbal_pitch_max + 1e-9))
        )
        if len(bad):
            k = bad[0]
            _fail(
                m,
                k,
                "gimbal",
                f"pitch {math.degrees(pitch[k]):.1f} deg is outside "
                f"[{math.degrees(cfg.gimbal_pitch_min):.1f}, {math.degrees(cfg.gimbal_pitch_max):.1f}] deg",
            )
        if limits is not None and limits.gimbal_pitch_range is not None:
            lo, hi = limits.gimbal_pitch_range
            bad = np.flatnonzero(airborne_wp & ((pitch < lo - 1e-9) | (pitch > hi + 1e-9)))
            if len(bad):
                k = bad[0]
                _fail(
                    m,
                    k,
                    "gimbal",
                    f"pitch {math.degrees(pitch[k]):.1f} deg is outside the {limits.name} range "
                    f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg",
                )
        planned = m.extra.get("planned_pitch")
        if planned is not None and len(planned) == len(m):
            # The gimbal is held (mission.gimbal_pitch_tolerance): each photo's commanded pitch
            # (the mission's axis, what every writer emits) within the tolerance of the plan's.
            off = np.abs(pitch - np.asarray(planned, dtype=np.float64))
            bad = np.flatnonzero(m.photo & np.isfinite(off) & (off > cfg.gimbal_pitch_tolerance + 1e-6))
            if len(bad):
                k = bad[0]
                _fail(
                    m,
                    k,
                    "gimbal",
                    f"the photo's commanded pitch {math.degrees(pitch[k]):.2f} deg is "
                    f"{math.degrees(off[k]):.2f} deg from the planned {math.degrees(planned[k]):.2f} deg, more than "
                    f"gimbal_pitch_tolerance = {math.degrees(cfg.gimbal_pitch_tolerance):.2f} deg",
                )
        planned = m.extra.get("planned_heading")
        if planned is not None and len(planned) == len(m):
            # A heading is defined where the axis is not vertical (else it is carried over).
            off = np.abs(_wrap(m.heading - np.asarray(planned, dtype=np.float64)))
            defined = np.hypot(m.n[:, 0], m.n[:, 1]) > 1e-3
            bad = np.flatnonzero(m.photo & defined & np.isfinite(off) & (off > cfg.heading_tolerance + 1e-6))
            if len(bad):
                k = bad[0]
                _fail(
                    m,
                    k,
                    "heading",
                    f"the photo's commanded heading is {math.degrees(off[k]):.2f} deg from the planned one, more "
                    f"than heading_tolerance = {math.degrees(cfg.heading_tolerance):.2f} deg",
                )
        times = m.sortie_times()
        for s, ts in enumerate(times):
            if ts > cfg.max_sortie_time + 1e-6:
                _fail(
                    m,
                    m.sortie_slice(s).stop - 1,
                    "battery",
                    f"sortie {s} lasts {ts:.0f} s, more than max_sortie_time = {cfg.max_sortie_time:.0f} s",
                )
        if limits is not None and limits.max_items is not None and item_count is not None:
            for s in range(m.n_sorties):
                count = int(item_count(m.sortie_mission(s)))
                if count > limits.max_items:
                    sl = m.sortie_slice(s)
                    # The first waypoint that no longer fits (items are roughly proportional).
                    k = sl.start + min(sl.stop - sl.start - 1, int(limits.max_items * (sl.stop - sl.start) / count))
                    _fail(
                        m,
                        k,
                        "waypoint_count",
                        f"sortie {s} needs {count} {limits.name} items, more than the limit of {limits.max_items}",
                    )
        passed = np.flatnonzero(m.photo & (m.v_junction > 1e-9))
        if len(passed) and limits is not None and limits.photo_stop:
            _fail(m, passed[0], "blur", f"{limits.name} takes photos only with the aircraft stopped at the waypoint")
        if len(passed):
            # A photo taken in passing: its motion blur at the flown speed and turn rate, with the
            # nearest structure point (no structure: no distance, so no photo may be passed).
            if surface is None:
                _fail(m, passed[0], "blur", "a photo taken in passing needs the structure to bound its blur")
            blur = blur_pixels(
                m.v_junction[passed],
                surface.distance(m.p[passed]),
                pixel_angle=cfg.pixel_angle,
                exposure_time=cfg.exposure_time,
                turn_rate=turn_rates(m.n, m.t, m.hold)[passed],
            )
            bad = np.flatnonzero(blur > cfg.max_blur_px * (1 + 1e-6))
            if len(bad):
                k = int(passed[bad[0]])
                _fail(
                    m,
                    k,
                    "blur",
                    f"the photo taken at {m.v_junction[k]:.2f} m/s blurs {blur[bad[0]]:.2f} px, more than "
                    f"max_blur_px = {cfg.max_blur_px} (exposure {cfg.exposure_time} s)",
                )
        if surface is not None and len(m.p) > 1:
            a, b = m.p[:-1], m.p[1:]
            vertical = np.isin(m.kind[1:], (TAKEOFF, LAND)) | (m.kind[1:] == HOME)
            cross = surface.segments_cross(a, b) & flown[1:]
            dist = np.full(len(a), np.inf)
            check_legs = np.flatnonzero(flown[1:] & ~vertical)
            if len(check_legs):
                dist[check_legs] = surface.segment_min_distance(a[check_legs], b[check_legs], step=cfg.clearance_step)
            bad = np.flatnonzero(cross | (dist < cfg.min_clearance - cfg.clearance_tolerance))
            if len(bad):  # the first offending leg, whichever way it offends
                j = int(bad[0])
                detail = (
                    "the leg to this waypoint passes through the structure"
                    if cross[j]
                    else f"the leg to this waypoint comes within {dist[j]:.2f} m of the structure "
                    f"(min_clearance {cfg.min_clearance} m)"
                )
                _fail(m, j + 1, "clearance", detail)
    _check_separation(missions, cfg)


@dataclass
class _Encounter:
    """The first time two UAVs come closer than the separation limit: missions ``i`` and
    ``j`` (list positions) at time ``t`` and distance ``dist``, on their legs ending at
    waypoints ``ki`` / ``kj`` (or waiting before them), airborne flags ``ai`` / ``aj``."""

    t: float
    dist: float
    i: int
    j: int
    ki: int
    kj: int
    ai: bool
    aj: bool


_states = BoundedMemo(32)
"""Sampled states of the missions the fleet's de-confliction checks again unchanged."""


def _state_key(m: Mission, grid: np.ndarray) -> tuple:
    return (
        m.a_max,
        m.j_max,
        len(grid),
        float(grid[-1]) if len(grid) else 0.0,
        array_key(m.p, m.t, m.hold, m.speed, m.v_junction, m.kind),
    )


def _first_encounter(missions: list[Mission], cfg: ResolvedMissionConfig) -> _Encounter | None:
    """The earliest separation violation of ``missions`` on the ``separation_dt`` grid
    (at least one of the two airborne), or None."""
    if len(missions) < 2 or not cfg.min_separation:
        return None
    end = max(m.t[-1] for m in missions)
    grid = np.arange(0.0, end + cfg.separation_dt, cfg.separation_dt)
    states = [_states.get(_state_key(m, grid), functools.partial(m.state_at, grid)) for m in missions]
    first = None
    for i in range(len(missions)):
        for j in range(i + 1, len(missions)):
            pi, ai, ki = states[i]
            pj, aj, kj = states[j]
            dist = np.linalg.norm(pi - pj, axis=1)
            bad = np.flatnonzero((dist < cfg.min_separation - cfg.separation_tolerance) & (ai | aj))
            if len(bad) and (first is None or grid[bad[0]] < first.t):
                g = bad[0]
                first = _Encounter(
                    t=float(grid[g]),
                    dist=float(dist[g]),
                    i=i,
                    j=j,
                    ki=int(ki[g]),
                    kj=int(kj[g]),
                    ai=bool(ai[g]),
                    aj=bool(aj[g]),
                )
    return first


def _check_separation(missions: list[Mission], cfg: ResolvedMissionConfig) -> None:
    e = _first_encounter(missions, cfg)
    if e is None:
        return
    m, other, k = (missions[e.i], missions[e.j], e.ki) if e.ai else (missions[e.j], missions[e.i], e.kj)
    raise MissionError(
        m.uav,
        int(k),
        "separation",
        f"{e.dist:.2f} m from UAV {other.uav} at t = {e.t:.1f} s (min_separation {cfg.min_separation} m)",
    )
