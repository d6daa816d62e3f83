"""One UAV's inspection route and its sorties: route building (photos, thinning, subdivision),
one sortie's waypoints and timing, the longest sortie that fits the battery and the item cap.

One module because the sortie split and a sortie's timing work in a loop: each candidate cut is
timed (photo blur caps, held pitch, heading and speed) and its items counted before the next
cut is tried; apart, the two halves would pass each other their whole intermediate state."""

from __future__ import annotations

import math
from dataclasses import dataclass

from typing import Any

import numpy as np

from planner.mission.angles import (
    _blend_axes,
    _unit,
    axes_from_angles,
    camera_heading,
    gimbal_pitch,
    held_heading,
    held_pitch,
)
from planner.mission.blur import blur_pixels, blur_speed_limit, turn_rates
from planner.mission.config import HOME, INSPECT, LAND, MissionError, RETURN, ResolvedMissionConfig, TAKEOFF, TRANSIT
from planner.mission.model import Mission
from planner.mission.thinning import select_photos, smooth_directions, thin_samples
from planner.mission.profile import leg_time_scalar, reachable_speed_scalar
from planner.mission.timing import time_parametrise
from planner.mission.transit import _transit, separated_homes
from planner.scenario import MODE_NAMES, AgentTrajectory


def _inspection_samples(traj: AgentTrajectory, smoothing: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples worth flying: trailing done/hold samples (waiting after the work) dropped,
    camera axes smoothed over ``smoothing`` seconds (:func:`smooth_directions`)."""
    p = np.asarray(traj.p, dtype=np.float64)
    n = smooth_directions(traj.t, traj.n, smoothing)
    mode = np.asarray(traj.mode, dtype=int)
    idle = np.isin(mode, [MODE_NAMES.index("done"), MODE_NAMES.index("hold")])
    last = int(np.flatnonzero(~idle)[-1]) + 1 if (~idle).any() else 1
    last = min(len(p), last + 1)  # include the sample where the work ended
    if traj.contributing is not None:
        contributing = np.asarray(traj.contributing, dtype=bool)
    else:
        contributing = np.isin(mode, [MODE_NAMES.index("gradient"), MODE_NAMES.index("pose")])
    return p[:last], n[:last], contributing[:last]


def _separation_tolerance(
    trajectories: list[AgentTrajectory], uav: int, t: np.ndarray, p: np.ndarray, cfg: ResolvedMissionConfig
) -> np.ndarray:
    """``(T,)`` position tolerance of the thinning of UAV ``uav``'s samples ``p: (T, 3)`` at
    simulated times ``t: (T,)``: ``position_tolerance``, lowered where another UAV is near
    at the same simulated time so that two thinned paths cannot together eat more than the
    plan's margin over ``min_separation`` (half of it each, less 0.1 m for the timing),
    but not below 0.05 m."""
    tol = np.full(len(p), cfg.position_tolerance)
    if not cfg.min_separation:
        return tol
    nearest = np.full(len(p), np.inf)
    for j, other in enumerate(trajectories):
        if j == uav or len(other.t) == 0:
            continue
        q = np.column_stack([np.interp(t, other.t, np.asarray(other.p)[:, c]) for c in range(3)])
        nearest = np.minimum(nearest, np.linalg.norm(p - q, axis=1))
    return np.clip((nearest - cfg.min_separation) / 2 - 0.1, 0.05, cfg.position_tolerance)


def _subdivide(p: np.ndarray, n: np.ndarray, flags: dict[str, np.ndarray], max_len: float):
    """Insert points so that no leg is longer than ``max_len`` (flags of inserted points False)."""
    L = np.linalg.norm(np.diff(p, axis=0), axis=1)
    pieces = np.maximum(1, np.ceil(L / max_len - 1e-9).astype(int))
    if (pieces == 1).all():
        return p, n, flags
    rows, nrows, out_flags = [p[:1]], [n[:1]], {k: [v[:1]] for k, v in flags.items()}
    for k in range(len(L)):
        f = (np.arange(1, pieces[k] + 1) / pieces[k])[:, None]
        rows.append(p[k] + f * (p[k + 1] - p[k]))
        nrows.append(_blend_axes(n[k], n[k + 1], f))
        for name, v in flags.items():
            extra = np.zeros(pieces[k], dtype=v.dtype)
            extra[-1] = v[k + 1]
            out_flags[name].append(extra)
    return np.concatenate(rows), np.concatenate(nrows), {k: np.concatenate(v) for k, v in out_flags.items()}


def _sortie_points(
    entry: int,
    exit_: int,
    insp_p,
    insp_n,
    insp_photo,
    *,
    home,
    surface,
    cfg,
    ground_z,
    uav,
    offset: int = 0,
    cache: dict | None = None,
    straight_go: bool = True,
    straight_return: bool = True,
):
    """Waypoints of one sortie flying inspection waypoints ``entry..exit_`` (inclusive);
    ``offset`` is the mission index of the sortie's first waypoint (for error messages)."""
    top = np.array([home[0], home[1], ground_z + cfg.takeoff_altitude])
    ground = np.array([home[0], home[1], ground_z])
    inp = insp_p[entry : exit_ + 1]
    inn = insp_n[entry : exit_ + 1]
    go = _transit(
        top,
        inp[0],
        surface=surface,
        cfg=cfg,
        ground_z=ground_z,
        uav=uav,
        waypoint=offset + 2,
        cache=cache,
        straight=straight_go,
    )
    back = _transit(
        inp[-1],
        top,
        surface=surface,
        cfg=cfg,
        ground_z=ground_z,
        uav=uav,
        waypoint=offset + 2 + len(go) + len(inp),
        cache=cache,
        straight=straight_return,
    )
    first_n = inn[0].copy()
    last_n = inn[-1].copy()
    horizontal = lambda v: (
        _unit(np.array([v[0], v[1], 0.0])) if math.hypot(v[0], v[1]) > 1e-3 else np.array([1.0, 0, 0])
    )
    rows = lambda v, k: np.repeat(np.asarray(v, dtype=np.float64)[None], k, axis=0)
    p = np.concatenate([[ground, top], go, inp, back, [top, ground]])
    n = np.concatenate(
        [
            rows(horizontal(first_n), 2),
            rows(first_n, len(go)),
            inn,
            rows(last_n, len(back)),
            rows(horizontal(last_n), 2),
        ]
    )
    kind = np.concatenate(
        [[HOME, TAKEOFF], [TRANSIT] * len(go), [INSPECT] * len(inp), [RETURN] * (len(back) + 1), [LAND]]
    ).astype(int)
    photo = np.concatenate(
        [[False, False], [False] * len(go), insp_photo[entry : exit_ + 1], [False] * (len(back) + 2)]
    ).astype(bool)
    return p, n, kind, photo


def _stop_to_stop_time(L: float, cfg: ResolvedMissionConfig) -> float:
    """Fastest time (s) of a leg of ``L`` m from a stop to a stop."""
    top = min(cfg.v_max, reachable_speed_scalar(0.0, 0.5 * L, cfg.a_max, cfg.j_max))
    return leg_time_scalar(L, 0.0, 0.0, top, cfg.a_max, cfg.j_max)


def _photo_caps(p, photo, distance, cfg: ResolvedMissionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Speed caps of one sortie's photos before any turn: ``(v_cap (W,), leg_cap (W,))``. A photo
    is passed at most at its blur speed (:func:`planner.mission.blur.blur_speed_limit`, turn
    rate 0; a photo without a known distance to the structure stops), and the legs between two
    photos are flown at most at their distance over ``photo_min_interval``, so that the camera
    is ready for the next one without a wait (which would be a stop)."""
    W = len(p)
    v_cap, leg_cap = np.full(W, np.inf), np.full(W, np.inf)
    shots = np.flatnonzero(photo)
    if not len(shots):
        return v_cap, leg_cap
    d = np.full(W, np.nan) if distance is None else np.asarray(distance, dtype=np.float64)
    known = np.isfinite(d[shots])
    v_cap[shots] = 0.0
    v_cap[shots[known]] = blur_speed_limit(
        d[shots[known]],
        pixel_angle=cfg.pixel_angle,
        exposure_time=cfg.exposure_time,
        max_blur_px=cfg.max_blur_px,
    )
    # The leg arriving at a photo is commanded at most at the photo's speed: the autopilot flies
    # a leg at its commanded speed and cannot be told to pass a point slower than that. Where
    # that crawl takes longer than flying the leg stop to stop at full speed (a low blur speed
    # close to the structure), the photo is taken standing instead.
    L = np.zeros(W)
    L[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1)
    for k in shots[v_cap[shots] > 0]:
        if _stop_to_stop_time(L[k], cfg) < L[k] / max(v_cap[k], cfg.speed_min):
            v_cap[k] = 0.0
    passing = shots[v_cap[shots] > 0]
    leg_cap[passing] = np.maximum(v_cap[passing], cfg.speed_min)
    if cfg.photo_min_interval > 0 and len(shots) > 1:
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        gap_speed = np.maximum((arc[shots[1:]] - arc[shots[:-1]]) / cfg.photo_min_interval, cfg.speed_min)
        for a, b, v in zip(shots[:-1], shots[1:], gap_speed):
            leg_cap[a + 1 : b + 1] = np.minimum(leg_cap[a + 1 : b + 1], v)
    return v_cap, leg_cap


def _parametrise_sortie(
    p,
    n,
    kind,
    photo,
    cfg: ResolvedMissionConfig,
    base_hold: np.ndarray | None = None,
    stop_inspection: bool = False,
    distance: np.ndarray | None = None,
    extra_stop: np.ndarray | None = None,
):
    """Times of one sortie; ``base_hold`` are waits imposed from outside (synchronisation),
    ``stop_inspection`` stops at every inspection waypoint, ``extra_stop: (W,) bool`` at those
    the synchronisation needs a wait before. ``distance: (W,)`` is the distance (m) from each
    photo waypoint to the nearest structure point: photos are passed at most at the speed that
    keeps their motion blur within ``max_blur_px`` (turn rates included, refined on the timing),
    or stopped at with ``stop_for_photos``."""
    base = np.zeros(len(p)) if base_hold is None else np.asarray(base_hold, dtype=np.float64)
    hold = base.copy()
    stop = np.isin(kind, (HOME, TAKEOFF, LAND)) | (photo & cfg.stop_for_photos) | (base > 0)
    inspect = np.flatnonzero(kind == INSPECT)
    if len(inspect):
        # The last inspection waypoint ends the work: the return starts there from a stop (a
        # staggered return waits there; the fleet adds that wait without re-timing).
        stop[inspect[-1]] = True
    if stop_inspection:
        stop |= kind == INSPECT
    if extra_stop is not None:
        stop |= np.asarray(extra_stop, dtype=bool)
    v_cap, leg_cap = _photo_caps(p, photo, distance, cfg)

    def timed(stop: np.ndarray, hold: np.ndarray, v_cap: np.ndarray):
        return time_parametrise(
            p,
            n,
            v_max=cfg.v_max,
            a_max=cfg.a_max,
            yaw_rate_max=cfg.yaw_rate_max,
            omega_max=cfg.omega_max,
            stop=stop,
            hold=hold,
            speed_min=cfg.speed_min,
            corner_radius=cfg.acceptance_radius,
            j_max=cfg.j_max,
            v_cap=v_cap,
            leg_cap=leg_cap,
            speed_step=cfg.speed_step,
        )

    t, v_j, speed, hold = timed(stop, hold, v_cap)
    shots = np.flatnonzero(photo & (v_j > 0))
    d = None if distance is None else np.asarray(distance, dtype=np.float64)
    for attempt in range(4):
        # The camera turns while passing a photo: lower its speed until the blur of the turn
        # and the translation together fits (slower legs turn slower: a few rounds converge).
        if not len(shots) or d is None:
            break
        rate = turn_rates(n, t, hold)[shots]
        blur = blur_pixels(
            v_j[shots], d[shots], pixel_angle=cfg.pixel_angle, exposure_time=cfg.exposure_time, turn_rate=rate
        )
        over = blur > cfg.max_blur_px * (1 - 1e-6)
        if not over.any():
            break
        lower = blur_speed_limit(
            d[shots[over]],
            pixel_angle=cfg.pixel_angle,
            exposure_time=cfg.exposure_time,
            max_blur_px=cfg.max_blur_px * (1 - 1e-3),
            turn_rate=rate[over],
        )
        # Where the turn leaves less than a quarter of the translation's speed (or less than
        # speed_min), stop for the photo rather than crawl the whole leg into it.
        still = blur_speed_limit(
            d[shots[over]], pixel_angle=cfg.pixel_angle, exposure_time=cfg.exposure_time, max_blur_px=cfg.max_blur_px
        )
        L = np.linalg.norm(p[shots[over]] - p[shots[over] - 1], axis=1)
        standing = np.array([_stop_to_stop_time(x, cfg) for x in L])
        crawl = (lower < np.maximum(0.25 * still, cfg.speed_min)) | (L / np.maximum(lower, 1e-9) > standing)
        crawl |= attempt == 3
        lower = np.where(crawl, 0.0, 0.95 * lower)
        v_cap, leg_cap = v_cap.copy(), leg_cap.copy()
        v_cap[shots[over]] = np.minimum(v_cap[shots[over]], lower)
        moving = shots[over][~crawl]
        leg_cap[moving] = np.minimum(leg_cap[moving], np.maximum(v_cap[moving], cfg.speed_min))
        t, v_j, speed, hold = timed(stop, base.copy(), v_cap)
        shots = np.flatnonzero(photo & (v_j > 0))
    if cfg.photo_min_interval > 0 and photo.sum() > 1:
        # Wait after a photo when the next one would still come before the camera is ready
        # (legs too slow to be capped: speed_min); the wait is a stop.
        shots = np.flatnonzero(photo)
        gaps = t[shots[1:]] - t[shots[:-1]]
        extra = np.zeros(len(p))
        extra[shots[:-1]] = np.maximum(cfg.photo_min_interval - gaps, 0.0)
        if (extra > 1e-9).any():
            extra[extra <= 1e-9] = 0.0
            hold = base + extra
            stop |= hold > 0
            t, v_j, speed, hold = timed(stop, hold, v_cap)
    return t, v_j, speed, hold


def _routes(
    trajectories: list[AgentTrajectory], cfg: ResolvedMissionConfig, surface, ground_z: float, near_uavs: bool = False
) -> list["_Route"]:
    """Inspection waypoints of every UAV: photo samples, thinning (with ``near_uavs`` the
    position tolerance lowered where another UAV is near, :func:`_separation_tolerance`),
    long legs subdivided, simulated time of each waypoint."""
    routes = []
    for uav, traj in enumerate(trajectories):
        sp, sn, contributing = _inspection_samples(traj, cfg.direction_smoothing)
        photos = select_photos(sp, sn, contributing, spacing=cfg.photo_spacing, angle=cfg.photo_angle)
        tol: float | np.ndarray = cfg.position_tolerance
        if near_uavs:
            tol = _separation_tolerance(trajectories, uav, np.asarray(traj.t, dtype=np.float64)[: len(sp)], sp, cfg)
        idx = thin_samples(
            sp,
            sn,
            position_tolerance=tol,
            direction_tolerance=cfg.direction_tolerance,
            keep=photos,
            surface=surface,
            min_clearance=cfg.min_clearance,
            clearance_step=cfg.clearance_step,
            clearance_floor=cfg.min_clearance - cfg.clearance_tolerance,
        )
        is_photo = np.isin(idx, photos)
        ip, in_, flags = _subdivide(sp[idx], sn[idx], {"photo": is_photo, "source": idx + 1}, cfg.max_leg_length)
        source = flags["source"] - 1  # -1 for inserted points
        # The gimbal and the heading are held within gimbal_pitch_tolerance / heading_tolerance of
        # the photos' planned ones: from here on the commanded axes are the mission's (timing,
        # blur, validation, every writer).
        planned_pitch, planned_heading = gimbal_pitch(in_), camera_heading(in_)
        if cfg.gimbal_pitch_tolerance > 0 or cfg.heading_tolerance > 0:
            in_ = axes_from_angles(
                held_heading(planned_heading, flags["photo"], cfg.heading_tolerance),
                held_pitch(planned_pitch, flags["photo"], cfg.gimbal_pitch_tolerance),
            )
        known = np.flatnonzero(source >= 0)
        sim = np.interp(np.arange(len(source)), known, np.asarray(traj.t, dtype=np.float64)[source[known]])
        home = np.array([sp[0, 0], sp[0, 1], ground_z])
        # Distance to the nearest structure point of each photo: what sets its blur speed.
        distance = np.full(len(ip), np.nan)
        if surface is not None and flags["photo"].any():
            distance[flags["photo"]] = surface.distance(ip[flags["photo"]])
        routes.append(
            _Route(
                uav=uav,
                p=ip,
                n=in_,
                photo=flags["photo"],
                source=source,
                sim=sim,
                home=home,
                distance=distance,
                planned_pitch=planned_pitch,
                planned_heading=planned_heading,
            )
        )
    homes = separated_homes(
        np.array([r.home for r in routes]),
        separation=cfg.min_separation or 0.0,
        surface=surface,
        clearance=cfg.min_clearance,
        avoid=[np.concatenate([o.p for o in routes if o is not r]) for r in routes] if len(routes) > 1 else None,
    )
    for r, h in zip(routes, homes):
        r.home = h
    return routes


@dataclass
class _Route:
    """One UAV's inspection waypoints before they are cut into sorties: ``p, n: (K, 3)``,
    ``photo: (K,) bool``, ``source: (K,)`` sample index (-1 inserted), ``sim: (K,)``
    simulated time of each waypoint, ``home: (3,)``, ``distance: (K,)``."""

    uav: int
    p: np.ndarray
    n: np.ndarray
    photo: np.ndarray
    source: np.ndarray
    sim: np.ndarray
    home: np.ndarray
    distance: np.ndarray
    """``(K,)`` distance (m) from each photo waypoint to the nearest structure point (NaN
    elsewhere, or without a structure)."""
    planned_pitch: np.ndarray | None = None
    """``(K,)`` gimbal pitch (rad) the plan's camera axis had at each waypoint before the gimbal
    was held (:func:`planner.mission.angles.held_pitch`); None: ``n`` is the plan's."""
    planned_heading: np.ndarray | None = None
    """``(K,)`` ENU heading (rad) of the plan's camera axis (:func:`held_heading`)."""

    def __len__(self) -> int:
        return len(self.p)


@dataclass
class _Piece:
    """One sortie of one UAV on its own clock (take-off at t = 0); ``sim`` is NaN except at
    inspection waypoints."""

    entry: int
    exit: int
    p: np.ndarray
    n: np.ndarray
    kind: np.ndarray
    photo: np.ndarray
    t: np.ndarray
    v_j: np.ndarray
    speed: np.ndarray
    hold: np.ndarray
    source: np.ndarray
    sim: np.ndarray
    distance: np.ndarray | None = None
    """``(W,)`` distance (m) from each photo waypoint to the structure (NaN elsewhere)."""
    planned_pitch: np.ndarray | None = None
    """``(W,)`` planned gimbal pitch (rad) of the inspection waypoints (NaN elsewhere)."""
    planned_heading: np.ndarray | None = None
    """``(W,)`` planned ENU heading (rad) of the inspection waypoints (NaN elsewhere)."""
    sync_stop: np.ndarray | None = None
    """``(W,) bool``: waypoints the synchronisation needs a wait before (a stop there)."""
    count: int = 0
    sync_hold: np.ndarray | None = None
    base_hold: np.ndarray | None = None
    """Waits imposed before synchronisation (a delayed take-off)."""
    straight_go: bool = True
    """The way to the first inspection waypoint may be a straight leg (False: up-over-down,
    see :func:`_transit`)."""
    straight_return: bool = True
    """The way home may be a straight leg (False: it climbs first)."""
    entry_lead: float = 0.0
    """How long (s) before the others this UAV reaches its first inspection waypoint when a
    synchronised sortie starts them together (it waits there): keeps ways in apart."""


def _piece(
    r: _Route,
    entry: int,
    exit_: int,
    sortie: int,
    offset: int,
    *,
    surface,
    cfg,
    ground_z,
    cache,
    max_items=None,
    item_count=None,
    straight_go: bool = True,
    straight_return: bool = True,
) -> _Piece:
    photo = r.photo.copy()
    if sortie > 0:
        photo[entry] = False  # taken at the end of the previous sortie
    p, n, kind, ph = _sortie_points(
        entry,
        exit_,
        r.p,
        r.n,
        photo,
        home=r.home,
        surface=surface,
        cfg=cfg,
        ground_z=ground_z,
        uav=r.uav,
        offset=offset,
        cache=cache,
        straight_go=straight_go,
        straight_return=straight_return,
    )
    before, after = int(np.sum(kind < INSPECT)), int(np.sum(kind > INSPECT))
    pad = lambda v, fill: np.concatenate([np.full(before, fill), v, np.full(after, fill)])  # noqa: E731
    distance = pad(r.distance[entry : exit_ + 1], np.nan)
    t, v_j, speed, hold = _parametrise_sortie(p, n, kind, ph, cfg, distance=distance)
    out = _Piece(
        entry=entry,
        exit=exit_,
        p=p,
        n=n,
        kind=kind,
        photo=ph,
        t=t,
        v_j=v_j,
        speed=speed,
        hold=hold,
        source=pad(r.source[entry : exit_ + 1], -1).astype(int),
        sim=pad(r.sim[entry : exit_ + 1], np.nan),
        distance=distance,
        planned_pitch=None if r.planned_pitch is None else pad(r.planned_pitch[entry : exit_ + 1], np.nan),
        planned_heading=None if r.planned_heading is None else pad(r.planned_heading[entry : exit_ + 1], np.nan),
        straight_go=straight_go,
        straight_return=straight_return,
    )
    if max_items is not None and item_count is not None:
        out.count = int(item_count(_piece_mission(r, out, ground_z, cfg)))
    return out


def _piece_mission(r: _Route, pc: _Piece, ground_z: float, cfg) -> "Mission":
    return Mission(
        uav=r.uav,
        p=pc.p,
        n=pc.n,
        kind=pc.kind,
        sortie=np.zeros(len(pc.p), dtype=int),
        photo=pc.photo,
        t=pc.t,
        hold=pc.hold,
        speed=pc.speed,
        v_junction=pc.v_j,
        home=r.home,
        ground_z=ground_z,
        a_max=cfg.a_max,
        j_max=cfg.j_max,
    )


def _fit(
    r: _Route,
    entry: int,
    sortie: int,
    offset: int,
    *,
    surface,
    cfg,
    ground_z,
    cache,
    max_items=None,
    item_count=None,
    last: int | None = None,
) -> _Piece:
    """The longest sortie from inspection waypoint ``entry`` (up to ``last``) that fits the
    battery and the item cap."""
    K = len(r)
    limit = cfg.max_sortie_time
    top = np.array([r.home[0], r.home[1], ground_z + cfg.takeoff_altitude])
    # Cheap first guess: the chain's own time plus straight lines home at v_max and a stop.
    chain_t, _, _, _ = time_parametrise(
        r.p[entry:],
        r.n[entry:],
        v_max=cfg.v_max,
        a_max=cfg.a_max,
        yaw_rate_max=cfg.yaw_rate_max,
        omega_max=cfg.omega_max,
        stop=r.photo[entry:] & cfg.stop_for_photos,
        speed_min=cfg.speed_min,
        corner_radius=cfg.acceptance_radius,
        j_max=cfg.j_max,
    )
    est = (np.linalg.norm(r.p[entry:] - top, axis=1) + cfg.takeoff_altitude) / cfg.v_max + 2 * cfg.v_max / cfg.a_max
    budget = limit - est[0] - est - chain_t
    over = np.flatnonzero(budget < 0)
    exit_ = entry + (int(over[0]) - 1 if len(over) else len(budget) - 1)
    exit_ = min(max(exit_, entry + 1 if K > 1 else entry), K - 1 if last is None else last)
    ctx = dict(surface=surface, cfg=cfg, ground_z=ground_z, cache=cache, max_items=max_items, item_count=item_count)
    while True:
        pc = _piece(r, entry, exit_, sortie, offset, **ctx)
        fits = max_items is None or pc.count <= max_items
        if (pc.t[-1] <= limit and fits) or exit_ <= entry + 1:
            break
        if not fits:  # items grow about linearly with the inspection waypoints
            exit_ = max(entry + 1, min(exit_ - 1, entry + int((exit_ - entry) * max_items / pc.count * 0.97)))
        else:
            exit_ = max(entry + 1, exit_ - max(1, (exit_ - entry) // 8))
    if max_items is not None and pc.count > max_items:
        raise MissionError(
            r.uav,
            offset,
            "waypoint_count",
            f"even a sortie to the next inspection waypoint needs {pc.count} items, more than "
            f"the format's limit of {max_items}",
        )
    if pc.t[-1] > limit:
        raise MissionError(
            r.uav,
            offset,
            "battery",
            f"a sortie to inspection waypoint {exit_} and back needs {pc.t[-1]:.0f} s, more than "
            f"max_sortie_time = {limit:.0f} s",
        )
    return pc


def _own_sorties(r: _Route, **ctx) -> list[tuple[float, _Piece]]:
    """Sorties of one UAV on its own: ``[(start time, piece)]``, turnaround between them."""
    cfg = ctx["cfg"]
    out: list[tuple[float, Any]] = []
    entry, clock = 0, 0.0
    while True:
        pc = _fit(r, entry, len(out), sum(len(x.p) for _, x in out), **ctx)
        out.append((clock, pc))
        clock += pc.t[-1] + cfg.sortie_turnaround
        if pc.exit >= len(r) - 1:
            return out
        entry = pc.exit


def _assemble(r: _Route, sorties: list[tuple[float, _Piece]], cfg) -> "Mission":
    """One UAV's mission from its sorties ``[(start time, piece)]`` on the mission clock."""
    cat = lambda name: np.concatenate([getattr(pc, name) for _, pc in sorties])  # noqa: E731
    return Mission(
        uav=r.uav,
        p=cat("p"),
        n=cat("n"),
        kind=cat("kind"),
        sortie=np.concatenate([np.full(len(pc.p), k) for k, (_, pc) in enumerate(sorties)]),
        photo=cat("photo"),
        t=np.concatenate([pc.t + start for start, pc in sorties]),
        hold=cat("hold"),
        speed=cat("speed"),
        v_junction=cat("v_j"),
        home=r.home,
        ground_z=r.home[2],
        a_max=cfg.a_max,
        extra={
            "source_sample": cat("source"),
            "sim_time": cat("sim"),
            **{
                name: cat(name)
                for name in ("planned_pitch", "planned_heading")
                if all(getattr(pc, name) is not None for _, pc in sorties)
            },
        },
        j_max=cfg.j_max,
    )
