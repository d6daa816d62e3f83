"""Safe transits (straight, up-over-down on per-UAV layers, or around on the roadmap), the
declared ground and separated take-off pads."""

from __future__ import annotations

import math

import numpy as np

from planner.mission.config import MissionError, ResolvedMissionConfig
from planner.geometry.roadmap import Roadmap, RoadmapError


_LEVELS_AT_ONCE = 4
"""Transit altitudes checked in one vectorised call before looking higher."""


def declared_ground(cfg: ResolvedMissionConfig, surface, summary: dict | None) -> float:
    """The ground (local z, m) of the take-off pads and of every height check: the mission's
    ``ground_z`` override, else the plan's declared ground (``summary["ground_z"]``, then
    ``scenario.structure.ground_z``), else the structure's lowest point, else z = 0 (no
    structure). Never moved to suit the samples (see :func:`check_floor`)."""
    if cfg.ground_z is not None:
        return float(cfg.ground_z)
    summary = summary or {}
    if summary.get("ground_z") is not None:
        return float(summary["ground_z"])
    declared = ((summary.get("scenario") or {}).get("structure") or {}).get("ground_z")
    if declared is not None:
        return float(declared)
    if surface is not None:
        pts = (
            getattr(surface, "vertices", None)
            if getattr(surface, "kind", "") == "mesh"
            else getattr(surface, "points", None)
        )
        if pts is not None and len(pts):
            return float(np.min(pts[:, 2]))
    return 0.0


def check_floor(samples: list[np.ndarray], ground_z: float, min_agl: float, tolerance: float = 0.0) -> None:
    """Raise :class:`MissionError` (rule ``altitude``) naming the first UAV and sample of
    ``samples`` (per UAV ``(T, 3)`` positions that will be flown) below ``ground_z + min_agl``:
    a planning error, reported rather than hidden by moving the ground (``tolerance`` m of
    slack, :attr:`MissionConfig.altitude_tolerance`)."""
    floor = ground_z + min_agl - tolerance
    for uav, p in enumerate(samples):
        low = np.flatnonzero(np.asarray(p)[:, 2] < floor - 1e-6)
        if len(low):
            k = int(low[0])
            raise MissionError(
                uav,
                None,
                "altitude",
                f"planning error: sample {k} is {p[k, 2] - ground_z:.2f} m above the declared ground "
                f"(z = {ground_z:g} m), below min_agl = {min_agl:g} m ({len(low)} samples); re-plan "
                f"with the floor (vehicle.min_agl), or declare the real ground (structure.ground_z / "
                f"mission.ground_z)",
            )


def _clear(surface, a: np.ndarray, b: np.ndarray, cfg: ResolvedMissionConfig) -> np.ndarray:
    """``(S,) bool``: leg ``a[k] -> b[k]`` keeps ``min_clearance`` (the conservative sampled
    bound, so the true distance keeps it too), or as much of it as its own end points have
    where one of them is a planner sample closer than that (never less than the validator's
    ``clearance_tolerance`` below it): a transit the exporter adds keeps the limit exactly."""
    if surface is None:
        return np.ones(len(a), dtype=bool)
    need = np.full(len(a), float(cfg.min_clearance))
    if cfg.clearance_tolerance > 0:
        ends = surface.distance(np.concatenate([a, b])).reshape(2, -1).min(axis=0)
        need = np.clip(ends, cfg.min_clearance - cfg.clearance_tolerance, cfg.min_clearance)
    return surface.segment_min_distance(a, b, step=cfg.clearance_step) >= need


def _roadmap_transit(
    a, b, *, surface, cfg: ResolvedMissionConfig, ground_z: float, uav: int, waypoint: int, cache: dict | None
) -> np.ndarray:
    """Intermediate points of a clear path around the structure (:class:`planner.geometry.roadmap.Roadmap`,
    built once per :func:`build_missions` call and kept in ``cache``)."""

    cache = {} if cache is None else cache
    floor = ground_z + max(cfg.altitude_min, cfg.min_clearance / 2)
    # An end below the roadmap's floor (a low inspection point, where a sortie was cut) is
    # connected by a vertical leg to just above the floor, if that leg is clear.
    lifted = [np.array([v[0], v[1], floor + 0.5]) if v[2] < floor + 0.5 else v for v in (a, b)]
    lifted = [w if w is v or _clear(surface, v[None], w[None], cfg)[0] else v for v, w in zip((a, b), lifted)]
    try:
        if "roadmap" not in cache:
            cache["roadmap"] = Roadmap.build(surface, clearance=cfg.min_clearance, floor=floor)
        path = cache["roadmap"].path(*lifted)
    except RoadmapError as exc:
        raise MissionError(
            uav,
            waypoint,
            "clearance",
            f"no transit between {np.round(a, 2).tolist()} and {np.round(b, 2).tolist()} keeps "
            f"{cfg.min_clearance} m from the structure ({exc})",
        ) from None
    return np.concatenate(
        [
            [lifted[0]] if lifted[0] is not a else np.zeros((0, 3)),
            path[1:-1],
            [lifted[1]] if lifted[1] is not b else np.zeros((0, 3)),
        ]
    )


def _transit(
    a: np.ndarray,
    b: np.ndarray,
    *,
    surface,
    cfg: ResolvedMissionConfig,
    ground_z: float,
    uav: int,
    waypoint: int,
    cache: dict | None = None,
    straight: bool = True,
) -> np.ndarray:
    """Intermediate points ``(M, 3)`` of a safe transit from ``a`` to ``b``: none when the
    straight leg keeps the clearance, else up-over-down at the lowest safe altitude, else a
    path around the structure on the free-space roadmap. ``straight=False`` skips the
    straight leg (a climb first keeps clear of UAVs waiting nearby). With a ``cache`` (one
    :func:`build_missions` call: one configuration), a transit is searched once: the fleet's
    de-confliction plans the same ways in and out again in every round."""
    key = None
    if cache is not None:
        key = ("transit", a.tobytes(), b.tobytes(), straight, uav, ground_z)
        if key in cache:
            return cache[key].copy()
    pts = _find_transit(
        a, b, surface=surface, cfg=cfg, ground_z=ground_z, uav=uav, waypoint=waypoint, cache=cache, straight=straight
    )
    if cache is not None:
        cache[key] = pts.copy()
    return pts


def _find_transit(
    a: np.ndarray,
    b: np.ndarray,
    *,
    surface,
    cfg: ResolvedMissionConfig,
    ground_z: float,
    uav: int,
    waypoint: int,
    cache: dict | None,
    straight: bool,
) -> np.ndarray:
    if straight and cfg.transit_altitude is None and _clear(surface, a[None], b[None], cfg)[0]:
        return np.zeros((0, 3))
    if surface is not None and surface.distance(np.array([a, b])).min() < cfg.min_clearance - cfg.clearance_tolerance:
        # An end point is itself too close (a planner sample): no transit can fix that; the
        # validator reports the offending leg.
        return np.zeros((0, 3))
    if cfg.transit_altitude is not None:
        levels = np.array([ground_z + cfg.transit_altitude])
    else:
        layer = (
            cfg.transit_layer_spacing
            if cfg.transit_layer_spacing is not None
            else max(1.5 * (cfg.min_separation or 0.0), 1.0)
        )
        hi = ground_z + cfg.altitude_max
        base = max(a[2], b[2], ground_z + cfg.takeoff_altitude)
        lo = min(base + uav * layer, hi)
        levels = np.arange(lo, hi + 1e-9, cfg.transit_altitude_step)
        if len(levels) == 0 or levels[-1] < hi - 1e-9:
            levels = np.append(levels, hi)
        # Below the UAV's own layer as a last resort (before going around): an overhang can
        # cover every layered altitude and still leave a way under it.
        levels = np.concatenate([levels, np.arange(base, lo - 1e-9, cfg.transit_altitude_step)])
    up = np.column_stack([np.full(len(levels), a[0]), np.full(len(levels), a[1]), levels])
    over = np.column_stack([np.full(len(levels), b[0]), np.full(len(levels), b[1]), levels])
    # The first clear level, a few levels at a time (the lowest usually is: each level's
    # vertical legs are long and checked every clearance_step).
    first = None
    for lo_k in range(0, len(levels), _LEVELS_AT_ONCE):
        k = slice(lo_k, lo_k + _LEVELS_AT_ONCE)
        n_k = len(levels[k])
        starts = np.concatenate([np.repeat(a[None], n_k, 0), up[k], over[k]])
        ends = np.concatenate([up[k], over[k], np.repeat(b[None], n_k, 0)])
        ok = _clear(surface, starts, ends, cfg).reshape(3, n_k).all(axis=0)
        if ok.any():
            first = lo_k + int(np.argmax(ok))
            break
    if first is None:
        # Overhangs (blades, decks) block every vertical climb: go around on the roadmap.
        return _roadmap_transit(
            a, b, surface=surface, cfg=cfg, ground_z=ground_z, uav=uav, waypoint=waypoint, cache=cache
        )
    pts = np.array([up[first], over[first]])
    # Drop the vertical parts that are degenerate (already at that altitude).
    keep = np.array([abs(up[first][2] - a[2]) > 1e-6, np.linalg.norm(over[first] - b) > 1e-6])
    return pts[keep]


def separated_homes(
    homes: np.ndarray,
    *,
    separation: float,
    surface=None,
    clearance: float = 0.0,
    avoid: list[np.ndarray] | None = None,
) -> np.ndarray:
    """Take-off points at least ``1.5 * separation`` apart on the ground.

    ``homes: (N, 3)`` the UAVs' start positions projected to the ground: UAVs that start
    stacked above each other (the thesis' cylinder scenario) would share one. A home too
    close to an earlier one moves sideways by the missing distance, in the first of 16
    directions (away from the fleet's centre first) that keeps it clear of the other homes
    and ``clearance`` from the structure. With ``avoid`` (per UAV, ``(M, 3)`` points the other
    UAVs fly through), a home is also kept ``1.25 * separation`` from those: a UAV waiting on
    its pad for its turn, or landed, must not have another inspect the structure's foot
    right over it. Returns a new ``(N, 3)`` array."""
    homes = np.array(homes, dtype=np.float64)
    need = 1.5 * separation
    if need <= 0 or len(homes) < 2:
        return homes
    centre = homes[:, :2].mean(axis=0)

    def under_others(cand: np.ndarray, i: int) -> bool:
        if avoid is None or len(avoid[i]) == 0:
            return False
        return bool(np.linalg.norm(avoid[i] - cand, axis=1).min() < 1.25 * separation)

    def free(cand: np.ndarray, i: int) -> bool:
        if i and np.linalg.norm(homes[:i, :2] - cand[:2], axis=1).min() < need:
            return False
        if under_others(cand, i):
            return False
        return surface is None or clearance <= 0 or float(surface.distance(cand[None])[0]) >= clearance

    for i in range(len(homes)):
        apart = i == 0 or np.linalg.norm(homes[:i, :2] - homes[i, :2], axis=1).min() >= need
        if apart and not under_others(homes[i], i):
            continue
        away = homes[i, :2] - centre
        base = math.atan2(away[1], away[0]) if np.linalg.norm(away) > 1e-9 else 2 * math.pi * i / len(homes)
        # Distances need, 2 need, ...; angles 0, +-22.5, +-45, ... deg from "away".
        offsets = (
            step * need * np.array([math.cos(a), math.sin(a), 0.0])
            for step in range(1, 5)
            for a in (base + ((k + 1) // 2) * (math.pi / 8) * (1 if k % 2 else -1) for k in range(16))
        )
        homes[i] = next((homes[i] + d for d in offsets if free(homes[i] + d, i)), homes[i])
    return homes
