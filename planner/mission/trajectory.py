"""From dense simulated samples to flyable, validated missions.

A planner produces dense samples per UAV (:class:`planner.scenario.AgentTrajectory`: time,
position, unit camera axis, mode, whether the camera contributes coverage). An autopilot
needs a short list of waypoints with heading, gimbal pitch, speed and photo triggers,
wrapped in a complete flight: take-off from home, a safe transit, the inspection, a safe
return and a landing, split into sorties that each fit in one battery. This module does
that and refuses to hand out anything unsafe:

- :func:`thin_samples` -- keep the fewest samples such that the straight legs between them
  stay within a position tolerance of every dropped sample and the linearly interpolated
  camera axis within a direction tolerance (Douglas-Peucker on the combined error,
  processed level by level so that each level is one vectorised pass), never shortening
  the clearance to the structure;
- :func:`smooth_directions` -- a short moving average of the camera axes first, so that
  turn-rate chatter of the simulated controllers does not become one waypoint per step;
- :func:`time_parametrise` -- arrival times under the speed, acceleration and yaw-rate
  limits (trapezoidal speed profile per leg, junction speeds limited by the turn angle,
  never slower than ``speed_min``: a long turn finishes hovering at the waypoint);
- :func:`build_missions` -- complete missions with photo triggers and battery sorties
  (also cut to a format's item cap); transits fly straight when that keeps the clearance,
  else up-over-down (each UAV on its own altitude layer), else around the structure on the
  free-space roadmap (:mod:`planner.geometry.roadmap`); by default the fleet keeps the plan's clock
  (sorties cut at the same simulated time, UAVs ahead of the schedule hover) so that the
  separations of the plan carry over to the re-timed missions;
- :func:`validate_missions` -- the safety rules (clearance along every segment, separation
  between UAVs over time, altitude band, geofence, leg length, speed range, gimbal range,
  sortie time, per-format item caps). A violation raises :class:`MissionError` naming the
  UAV, the waypoint index and the rule.

Conventions (DESIGN.md section 3): local ENU frame in metres, radians inside the code.
``heading`` is the ENU yaw ``atan2(n_y, n_x)`` (counter-clockwise from east); exporters
convert it to the compass heading their format wants (:func:`compass_heading_deg`). The
gimbal pitch is ``asin(n_z)`` (negative looking down). Altitudes are "above home": the
height above ``ground_z``, the local height of the take-off points (flat ground around
the site is assumed).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from planner.schema import Coordinate, param, section
from planner.scenario import MODE_NAMES, AgentTrajectory, ScenarioError, check, config_from_dict
from planner.errors import InputError

__all__ = [
    "MissionError",
    "MissionConfig",
    "FormatLimits",
    "Mission",
    "WAYPOINT_KINDS",
    "thin_samples",
    "smooth_directions",
    "time_parametrise",
    "select_photos",
    "camera_heading",
    "gimbal_pitch",
    "compass_heading_deg",
    "build_missions",
    "validate_missions",
    "mission_config_for",
]

WAYPOINT_KINDS = ("home", "takeoff", "transit", "inspect", "return", "land")
"""Waypoint kind codes of :attr:`Mission.kind` (index into this tuple). ``home`` and
``land`` are the take-off point on the ground; ``takeoff`` is straight above it."""
HOME, TAKEOFF, TRANSIT, INSPECT, RETURN, LAND = range(len(WAYPOINT_KINDS))

_EPS_LEG = 0.05
"""Legs shorter than this (m) are treated as rotations on the spot."""


class MissionError(InputError):
    """A mission breaks a safety or format rule.

    ``uav`` and ``waypoint`` (index into the mission's waypoint arrays) name where, ``rule``
    names which rule (``clearance``, ``separation``, ``altitude``, ``geofence``,
    ``leg_length``, ``speed``, ``gimbal``, ``battery``, ``waypoint_count``).
    """

    def __init__(self, uav: int | None, waypoint: int | None, rule: str, detail: str):
        self.uav, self.waypoint, self.rule, self.detail = uav, waypoint, rule, detail
        where = []
        if uav is not None:
            where.append(f"UAV {uav}")
        if waypoint is not None:
            where.append(f"waypoint {waypoint}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix + ': ' if prefix else ''}{rule}: {detail}")


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


@section
class MissionConfig:
    """How missions are built and which safety limits they must respect.

    Fields left ``None`` are filled from the scenario's ``vehicle`` section by
    :func:`mission_config_for` (speed, acceleration, turn rate, clearance, separation,
    gimbal range).
    Radians and SI units throughout.
    """

    position_tolerance: float = param(0.5, unit="m", gt=0, le=100)
    """Largest distance (m) of a dropped sample from the straight leg that replaces it."""
    direction_tolerance: float = param(math.radians(5.0), unit="rad", gt=0, le=3.2)
    """Largest angle (rad) between a dropped sample's camera axis and the axis interpolated
    along the leg."""
    direction_smoothing: float = param(0.5, ge=0, le=1)
    """Width (s) of the moving average applied to the simulated camera axes before thinning
    (0: none). Saturated controllers can chatter at the turn-rate limit from one step to the
    next; a gimbal should not follow that, and unfiltered it costs a waypoint per step."""
    v_max: float | None = param(None, unit="m/s", gt=0, le=30)
    """Maximum speed (m/s); default: the scenario's ``vehicle.v_max``."""
    a_max: float | None = param(None, unit="m/s^2", gt=0, le=20)
    """Maximum acceleration (m/s^2); default: ``vehicle.a_max``."""
    omega_max: float | None = param(None, unit="rad/s", gt=0, le=10)
    """Maximum turn rate of the camera axis (rad/s); default: ``vehicle.omega_max``."""
    yaw_rate_max: float = param(math.radians(30.0), unit="rad/s", gt=0, le=10)
    """Maximum yaw rate of the vehicle heading (rad/s)."""
    min_clearance: float | None = param(None, unit="m", ge=0, le=200)
    """Minimum distance (m) of every leg from the structure; default: ``vehicle.min_clearance``."""
    clearance_tolerance: float = param(0.05, unit="m", ge=0, le=10)
    """Slack (m) accepted below ``min_clearance``: the segment check is a conservative lower
    bound that can undershoot the true distance by up to half of ``clearance_step``."""
    clearance_step: float = param(0.1, unit="m", ge=0.01, le=10)
    """Sampling step (m) of the clearance check along each leg."""
    min_separation: float | None = param(None, unit="m", ge=0, le=200)
    """Minimum distance (m) between two UAVs while at least one is airborne; default:
    ``vehicle.min_separation``."""
    separation_tolerance: float = param(0.05, unit="m", ge=0, le=10)
    """Slack (m) accepted below ``min_separation``, as ``clearance_tolerance`` for the
    clearance: the motion model and the time grid are approximations at this level."""
    separation_dt: float = param(0.1, unit="s", ge=0.01, le=10)
    """Time step (s) of the common grid on which UAV separations are checked."""
    ground_z: float | None = param(None, unit="m", ge=-1e4, le=1e4)
    """Local height (m) of the ground at the take-off points. Default: the lowest point of
    the structure, lowered if needed so that every trajectory sample is at least
    ``altitude_min`` above it."""
    takeoff_altitude: float = param(5.0, unit="m", ge=0, le=500)
    """Height above home (m) of the vertical take-off and of the final approach."""
    transit_altitude: float | None = param(None, unit="m", ge=0, le=1e4)
    """Height above home (m) of the transit legs. None: fly straight when that keeps the
    clearance, else climb to the lowest altitude (in ``transit_altitude_step`` steps) at
    which up-over-down keeps it. When set, transits always go via this altitude."""
    transit_altitude_step: float = param(5.0, unit="m", gt=0, le=500)
    """Step (m) of the transit altitude search."""
    transit_layer_spacing: float | None = param(None, unit="m", gt=0, le=500)
    """Vertical spacing (m) of the UAVs' transit layers: UAV ``i`` starts its transit altitude
    search ``i`` layers up, so that simultaneous transits over the structure do not meet.
    Default: ``1.5 * min_separation`` (at least 1 m)."""
    altitude_min: float = param(1.0, unit="m", ge=0, le=1e4)
    """Lowest height above home (m) of every airborne waypoint."""
    altitude_max: float = param(120.0, unit="m", gt=0, le=1e4)
    """Highest height above home (m) of every waypoint (120 m is the usual legal ceiling)."""
    geofence: list[tuple[Coordinate, Coordinate]] | None = param(None, unit="m")
    """Optional inclusion polygon in the local frame, ``[[x, y], ...]`` (m, >= 3 vertices);
    every leg must stay inside."""
    geofence_ceiling: float | None = param(None, unit="m", gt=0, le=1e4)
    """Optional ceiling (m above home) of the geofence."""
    max_leg_length: float = param(500.0, unit="m", ge=1, le=1e7)
    """Longest leg (m); longer legs are subdivided when building and rejected when
    validating."""
    speed_min: float = param(0.05, unit="m/s", gt=0, le=30)
    """Slowest commanded leg speed (m/s) of a moving leg (rotations on the spot excepted)."""
    speed_max: float | None = param(None, unit="m/s", gt=0, le=30)
    """Fastest commanded leg speed (m/s); default: ``v_max``."""
    max_sortie_time: float = param(1200.0, unit="s", ge=1, le=1e7)
    """Battery limit: longest flight time (s) of one sortie, take-off to touchdown. Keep your
    reserve out of this number."""
    fit_format_limits: bool = True
    """When exporting, cut sorties so that each also fits the format's mission-item cap
    (PX4 500, ArduPilot 700, Litchi 99, DJI WPML 65536) instead of rejecting the mission."""
    synchronise: bool = True
    """Fly the fleet on the plan's clock: sorties of all UAVs end at the same simulated time
    and start together, and within a sortie UAVs ahead of the schedule hover until the
    slowest catches up. The re-timed missions then keep the separations the planner
    ensured in simulation; without it each UAV runs at its own pace."""
    sortie_turnaround: float = param(300.0, unit="s", ge=0, le=86_400)
    """Time (s) on the ground between two sorties of one UAV (battery swap)."""
    photo_spacing: float = param(1.0, unit="m", gt=0, le=1000)
    """Smallest distance (m) along the path between two photos, unless the camera turned by
    ``photo_angle``."""
    photo_angle: float = param(math.radians(10.0), unit="rad", gt=0, le=3.2)
    """Camera turn (rad) after which a new photo is taken even if ``photo_spacing`` is not
    reached."""
    photo_min_interval: float = param(1.0, unit="s", ge=0, le=3600)
    """Smallest time (s) between two photos (camera cycle time); the UAV waits if needed."""
    stop_for_photos: bool = True
    """Come to a stop at photo waypoints (no motion blur)."""
    acceptance_radius: float = param(0.5, unit="m", gt=0, le=100)
    """Waypoint acceptance radius (m) written to MAVLink missions."""
    gimbal_pitch_min: float | None = param(None, unit="rad", ge=-1.5708, le=1.5708)
    """Lowest gimbal pitch (rad); default: the scenario's ``vehicle.gimbal_pitch_min_deg``
    (-90 deg unless set)."""
    gimbal_pitch_max: float | None = param(None, unit="rad", ge=-1.5708, le=1.5708)
    """Highest gimbal pitch (rad); default: ``vehicle.gimbal_pitch_max_deg`` (30 deg unless set)."""

    def validate(self) -> None:
        for name in ("position_tolerance", "direction_tolerance", "yaw_rate_max", "clearance_step",
                     "separation_dt", "takeoff_altitude", "transit_altitude_step", "max_leg_length",
                     "max_sortie_time", "photo_spacing", "photo_angle", "acceptance_radius"):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("v_max", "a_max", "omega_max", "speed_max", "transit_altitude", "transit_layer_spacing"):
            value = getattr(self, name)
            check(value is None or value > 0, f"{name}: must be > 0, got {value}")
        for name in ("min_clearance", "min_separation", "clearance_tolerance", "separation_tolerance", "speed_min",
                     "direction_smoothing",
                     "sortie_turnaround", "photo_min_interval"):
            value = getattr(self, name)
            check(value is None or value >= 0, f"{name}: must be >= 0, got {value}")
        check(self.altitude_min < self.altitude_max,
              f"altitude_min: must be < altitude_max ({self.altitude_max}), got {self.altitude_min}")
        for name in ("gimbal_pitch_min", "gimbal_pitch_max"):
            value = getattr(self, name)
            check(value is None or abs(value) <= math.pi / 2 + 1e-12,
                  f"{name}: must be in [-pi/2, pi/2] rad, got {value}")
        if self.gimbal_pitch_min is not None and self.gimbal_pitch_max is not None:
            check(self.gimbal_pitch_min < self.gimbal_pitch_max, "gimbal_pitch_min: must be < gimbal_pitch_max")
        if self.geofence is not None:
            check(len(self.geofence) >= 3, f"geofence: needs at least 3 vertices, got {len(self.geofence)}")

    def resolved(self, vehicle: dict | None = None) -> "MissionConfig":
        """A copy with the ``None`` vehicle limits taken from ``vehicle`` (a scenario's
        ``vehicle`` section) or the :class:`planner.scenario.VehicleLimits` defaults."""
        from planner.scenario import VehicleLimits

        limits = config_from_dict(VehicleLimits, dict(vehicle or {}), "vehicle")
        out = dataclasses.replace(self)
        for name in ("v_max", "a_max", "omega_max", "min_clearance", "min_separation"):
            if getattr(out, name) is None:
                setattr(out, name, float(getattr(limits, name)))
        for name in ("gimbal_pitch_min", "gimbal_pitch_max"):
            if getattr(out, name) is None:
                setattr(out, name, math.radians(float(getattr(limits, name + "_deg"))))
        check(out.gimbal_pitch_min < out.gimbal_pitch_max,
              f"mission.gimbal_pitch_min: must be < gimbal_pitch_max ({out.gimbal_pitch_max} rad), "
              f"got {out.gimbal_pitch_min}")
        if out.speed_max is None:
            out.speed_max = out.v_max
        return out


def mission_config_for(scenario: dict | None, overrides: dict | MissionConfig | None = None) -> MissionConfig:
    """Resolved :class:`MissionConfig` for a scenario dict (as stored in result.json), with
    optional overrides (a JSON object, parsed with field-named errors, or a config)."""
    if isinstance(overrides, MissionConfig):
        cfg = overrides
        try:
            cfg.validate()
        except ScenarioError as exc:
            raise ScenarioError(f"mission.{exc}") from None
    else:
        cfg = config_from_dict(MissionConfig, overrides or {}, "mission")
    return cfg.resolved((scenario or {}).get("vehicle"))


@dataclass
class FormatLimits:
    """What one export format (or autopilot) accepts."""

    name: str
    """Format name used in messages."""
    max_items: int | None = None
    """Most mission items per file (see the exporter for what counts as an item)."""
    max_leg_length: float | None = None
    """Longest leg the format accepts (m)."""
    max_speed: float | None = None
    """Fastest speed the format accepts (m/s)."""
    altitude_range: tuple[float, float] | None = None
    """Accepted waypoint altitudes relative to the take-off point (m)."""
    gimbal_pitch_range: tuple[float, float] | None = None
    """Gimbal pitches (rad) the format can command (a file clamped to it would point the
    camera elsewhere than planned, so a mission outside it is refused)."""


# --------------------------------------------------------------------------------------
# Mission
# --------------------------------------------------------------------------------------


@dataclass
class Mission:
    """The time-parametrised mission of one UAV (all its sorties, in flight order).

    Waypoint arrays (``W`` waypoints): ``p: (W, 3)`` positions (local ENU, m), ``n: (W, 3)``
    unit camera axes, ``kind: (W,) int`` (index into :data:`WAYPOINT_KINDS`), ``sortie: (W,)
    int``, ``photo: (W,) bool`` (take one photo on arrival), ``t: (W,)`` arrival times (s
    from the first take-off), ``hold: (W,)`` waiting time after arrival (s), ``speed: (W,)``
    cruise speed of the leg that ends at the waypoint (``speed[0] = 0``), ``v_junction: (W,)``
    speed when passing the waypoint. ``home: (3,)`` is the take-off point on the ground.
    """

    uav: int
    p: np.ndarray
    n: np.ndarray
    kind: np.ndarray
    sortie: np.ndarray
    photo: np.ndarray
    t: np.ndarray
    hold: np.ndarray
    speed: np.ndarray
    v_junction: np.ndarray
    home: np.ndarray
    ground_z: float
    a_max: float
    extra: dict = field(default_factory=dict)
    """Free-form information (source sample indices, ...)."""

    def __len__(self) -> int:
        return len(self.p)

    # ---------------------------------------------------------------- derived arrays

    @property
    def heading(self) -> np.ndarray:
        """``(W,)`` ENU yaw of the camera axis (rad, counter-clockwise from east)."""
        return camera_heading(self.n)

    @property
    def pitch(self) -> np.ndarray:
        """``(W,)`` gimbal pitch (rad, negative looking down)."""
        return gimbal_pitch(self.n)

    @property
    def altitude(self) -> np.ndarray:
        """``(W,)`` height above home (m)."""
        return self.p[:, 2] - self.ground_z

    @property
    def leg_length(self) -> np.ndarray:
        """``(W,)`` length of the leg ending at each waypoint (``[0] = 0``)."""
        out = np.zeros(len(self.p))
        out[1:] = np.linalg.norm(np.diff(self.p, axis=0), axis=1)
        return out

    @property
    def path_length(self) -> float:
        """Flown distance (m)."""
        return float(self.leg_length.sum())

    @property
    def n_sorties(self) -> int:
        return int(self.sortie.max()) + 1 if len(self.sortie) else 0

    def sortie_slice(self, k: int) -> slice:
        """Index range of sortie ``k`` in the waypoint arrays."""
        idx = np.flatnonzero(self.sortie == k)
        return slice(int(idx[0]), int(idx[-1]) + 1)

    def sortie_times(self) -> np.ndarray:
        """``(S,)`` flight time (s) of each sortie, take-off to touchdown."""
        out = []
        for k in range(self.n_sorties):
            sl = self.sortie_slice(k)
            out.append(self.t[sl.stop - 1] - (self.t[sl.start] + self.hold[sl.start]))
        return np.asarray(out)

    @property
    def flight_time(self) -> float:
        """Airborne time (s), all sorties."""
        return float(self.sortie_times().sum())

    @property
    def duration(self) -> float:
        """Time (s) from the first take-off to the last touchdown (turnarounds included)."""
        return float(self.t[-1]) if len(self.t) else 0.0

    def sortie_mission(self, k: int) -> "Mission":
        """Sortie ``k`` alone (indices restart at 0, times keep the mission clock)."""
        return self.subset(self.sortie_slice(k))

    def subset(self, sl: slice) -> "Mission":
        arrays = {f.name: getattr(self, f.name)[sl] for f in dataclasses.fields(self)
                  if isinstance(getattr(self, f.name), np.ndarray) and f.name != "home"}
        return dataclasses.replace(self, **arrays)

    def flown_waypoints(self) -> np.ndarray:
        """Indices of the airborne waypoints (all but the ``home`` / ``land`` ground points):
        what formats that take off and land by themselves (DJI, Litchi) are given."""
        return np.flatnonzero(~np.isin(self.kind, (HOME, LAND)))

    def airborne_leg(self) -> np.ndarray:
        """``(W,) bool``: the leg ending at each waypoint is flown (not a ground wait)."""
        out = np.ones(len(self.p), dtype=bool)
        out[0] = False
        out[1:] &= ~((self.kind[:-1] == LAND) & (self.kind[1:] == HOME))
        return out

    # ---------------------------------------------------------------- motion

    def state_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position ``(G, 3)``, airborne flag ``(G,)`` and index of the current (or next)
        waypoint ``(G,)`` at times ``t: (G,)``, following each leg's trapezoidal profile.

        Leg ``k`` (waypoint ``k-1`` to ``k``) runs from ``t[k-1] + hold[k-1]`` to ``t[k]``;
        before the first and after the last waypoint the UAV is on the ground at home.
        """
        t = np.asarray(t, dtype=np.float64)
        W = len(self.t)
        if W == 1:
            return np.repeat(self.p[:1], len(t), 0), np.zeros(len(t), dtype=bool), np.zeros(len(t), dtype=int)
        depart = self.t + self.hold
        k = np.clip(np.searchsorted(self.t, t, side="right"), 1, W - 1)
        waiting = t < depart[k - 1]
        tau = np.clip(t - depart[k - 1], 0.0, None)
        T = np.maximum(self.t[k] - depart[k - 1], 1e-12)
        L = np.linalg.norm(self.p[k] - self.p[k - 1], axis=1)
        s = _trapezoid_distance(np.minimum(tau, T), T, L, self.v_junction[k - 1], self.v_junction[k],
                                self.speed[k], self.a_max)
        frac = np.where(L > 1e-12, np.clip(s / np.maximum(L, 1e-12), 0.0, 1.0), 1.0)
        frac = np.where(waiting, 0.0, frac)
        pos = self.p[k - 1] + frac[:, None] * (self.p[k] - self.p[k - 1])
        ground_wp = np.isin(self.kind, (HOME, LAND))
        airborne = np.where(waiting, ~ground_wp[k - 1], self.airborne_leg()[k])
        before, after = t < self.t[0], t >= self.t[-1]
        pos[before], pos[after] = self.p[0], self.p[-1]
        airborne &= ~before & ~after
        return pos, airborne, k


def _trapezoid_distance(tau, T, L, v0, v1, vc, a):
    """Distance travelled after ``tau`` s on a leg of length ``L`` flown in ``T`` s with
    entry/exit speeds ``v0``/``v1``, cruise ``vc`` and acceleration ``a`` (all arrays)."""
    vc = np.maximum(vc, np.maximum(v0, v1))
    t1 = np.maximum(vc - v0, 0) / a
    t3 = np.maximum(vc - v1, 0) / a
    t2 = np.maximum(T - t1 - t3, 0)
    s1 = v0 * np.minimum(tau, t1) + 0.5 * a * np.minimum(tau, t1) ** 2
    tb = np.clip(tau - t1, 0, t2)
    s2 = vc * tb
    tc = np.clip(tau - t1 - t2, 0, t3)
    s3 = vc * tc - 0.5 * a * tc ** 2
    s = s1 + s2 + s3
    # Rounding of the closed forms: rescale so that the leg ends exactly at L.
    total = v0 * t1 + 0.5 * a * t1 ** 2 + vc * t2 + vc * t3 - 0.5 * a * t3 ** 2
    return np.where(total > 1e-12, s * L / np.maximum(total, 1e-12), np.where(tau >= T, L, 0.0))


# --------------------------------------------------------------------------------------
# Angles
# --------------------------------------------------------------------------------------


def camera_heading(n: np.ndarray) -> np.ndarray:
    """ENU yaw ``atan2(n_y, n_x)`` of camera axes ``n: (W, 3)`` -> ``(W,)`` rad.

    Where the axis is (nearly) vertical the heading is undefined; it is carried over from
    the previous waypoint (or the next one at the start).
    """
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    horizontal = np.hypot(n[:, 0], n[:, 1])
    yaw = np.arctan2(n[:, 1], n[:, 0])
    ok = horizontal > 1e-3
    if not ok.any():
        return np.zeros(len(n))
    idx = np.where(ok, np.arange(len(n)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(ok))
    idx[idx < 0] = first
    return yaw[idx]


def gimbal_pitch(n: np.ndarray) -> np.ndarray:
    """Gimbal pitch ``asin(n_z)`` of unit axes ``n: (W, 3)`` -> ``(W,)`` rad."""
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    return np.arcsin(np.clip(n[:, 2], -1.0, 1.0))


def compass_heading_deg(yaw_enu: np.ndarray) -> np.ndarray:
    """Compass heading in degrees [0, 360) (clockwise from north) of ENU yaws (rad)."""
    return np.mod(90.0 - np.degrees(np.asarray(yaw_enu, dtype=np.float64)), 360.0)


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(norm, 1e-12)


def _angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1.0, 1.0))


# --------------------------------------------------------------------------------------
# Thinning
# --------------------------------------------------------------------------------------


def thin_samples(p: np.ndarray, n: np.ndarray, *, position_tolerance: float, direction_tolerance: float,
                 keep: np.ndarray | None = None, surface=None, min_clearance: float = 0.0,
                 clearance_step: float = 0.1) -> np.ndarray:
    """Indices of the samples to keep as waypoints.

    ``p, n: (T, 3)`` positions and unit camera axes. Every dropped sample lies within
    ``position_tolerance`` (a number, or ``(T,)`` per sample) of the leg between the kept samples around it, and its camera
    axis within ``direction_tolerance`` of the axis interpolated linearly (by distance
    along the path, or by sample index on the spot) between theirs. Samples in ``keep``
    (indices) are always kept. With a ``surface`` (:class:`planner.geometry.surface.SurfaceQuery`),
    a leg is also split until it keeps ``min_clearance`` (or joins adjacent samples).

    Douglas-Peucker on the combined normalised error, all open legs of one level at once;
    about ``log T`` vectorised passes over the samples. Returns sorted ``(W,) int``.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    n = _unit(np.asarray(n, dtype=np.float64).reshape(-1, 3))
    T = len(p)
    if T <= 2:
        return np.arange(T)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    pos_tol = np.broadcast_to(np.asarray(position_tolerance, dtype=np.float64), (T,))
    kept = np.zeros(T, dtype=bool)
    kept[[0, T - 1]] = True
    if keep is not None and len(keep):
        kept[np.asarray(keep, dtype=int)] = True
    marks = np.flatnonzero(kept)
    i, j = marks[:-1], marks[1:]
    open_ = j - i > 1
    i, j = i[open_], j[open_]
    while len(i):
        counts = j - i - 1
        chord = np.repeat(np.arange(len(i)), counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        k = np.arange(counts.sum()) - np.repeat(starts, counts) + np.repeat(i + 1, counts)
        a, b = p[i][chord], p[j][chord]
        ab = b - a
        ab2 = np.sum(ab * ab, axis=1)
        u_pos = np.clip(np.sum((p[k] - a) * ab, axis=1) / np.maximum(ab2, 1e-24), 0.0, 1.0)
        d_pos = np.linalg.norm(p[k] - (a + u_pos[:, None] * ab), axis=1)
        span = (arc[j] - arc[i])[chord]
        u_dir = np.where(span > 1e-9, (arc[k] - arc[i][chord]) / np.maximum(span, 1e-12),
                         (k - i[chord]) / (j - i)[chord])
        interp = (1 - u_dir)[:, None] * n[i][chord] + u_dir[:, None] * n[j][chord]
        good = np.linalg.norm(interp, axis=1) > 1e-6
        d_dir = np.where(good, _angle_between(n[k], interp), np.pi)
        err = np.maximum(d_pos / pos_tol[k], d_dir / direction_tolerance)
        worst = np.maximum.reduceat(err, starts)
        # First sample of each chord that attains its maximum error.
        at_max = err >= worst[chord]
        first = np.full(len(i), -1)
        hit = np.flatnonzero(at_max)
        first_pos = np.unique(chord[hit], return_index=True)
        first[first_pos[0]] = k[hit[first_pos[1]]]
        split = worst > 1.0
        if surface is not None and min_clearance > 0:
            ok = ~split
            if ok.any():
                clear = surface.segment_min_distance(p[i[ok]], p[j[ok]], step=clearance_step)
                bad = np.zeros(len(i), dtype=bool)
                bad[np.flatnonzero(ok)] = clear < min_clearance
                # Split clearance-limited chords in the middle (their error may be ~0).
                first = np.where(bad & ~split, (i + j) // 2, first)
                split |= bad
        kept[first[split]] = True
        mid = first[split]
        ni = np.concatenate([i[split], mid])
        nj = np.concatenate([mid, j[split]])
        open_ = nj - ni > 1
        i, j = ni[open_], nj[open_]
    return np.flatnonzero(kept)


# --------------------------------------------------------------------------------------
# Photos
# --------------------------------------------------------------------------------------


def select_photos(p: np.ndarray, n: np.ndarray, contributing: np.ndarray, *, spacing: float,
                  angle: float) -> np.ndarray:
    """Indices of photo samples: contributing samples at least ``spacing`` metres along the
    path or ``angle`` radians of camera turn after the previous photo (one linear pass).

    ``p, n: (T, 3)``, ``contributing: (T,) bool``. Returns sorted ``(P,) int``.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    cand = np.flatnonzero(np.asarray(contributing, dtype=bool))
    out = []
    last_s, last_n = -np.inf, None
    cos_limit = math.cos(angle)
    for k in cand:
        if arc[k] - last_s >= spacing or float(np.dot(n[k], last_n)) <= cos_limit:
            out.append(k)
            last_s, last_n = arc[k], n[k]
    return np.asarray(out, dtype=int)


# --------------------------------------------------------------------------------------
# Time parametrisation
# --------------------------------------------------------------------------------------


def time_parametrise(p: np.ndarray, n: np.ndarray, *, v_max: float, a_max: float, yaw_rate_max: float,
                     omega_max: float, stop: np.ndarray | None = None, hold: np.ndarray | None = None,
                     speed_min: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Arrival times, junction speeds and leg cruise speeds for waypoints ``p, n: (W, 3)``.

    Each leg follows a trapezoidal speed profile (accelerate at ``a_max``, cruise, brake)
    between junction speeds; the junction speed at a waypoint is ``v_max`` times the cosine
    of the turn angle (0 for turns of 90 degrees or more, at ``stop`` waypoints and at both
    ends), lowered by a forward and a backward pass so that ``a_max`` suffices. A leg whose
    heading change (at ``yaw_rate_max``) or camera-axis turn (at ``omega_max``) needs more
    time is flown from and to a stop with a lower cruise speed, but never slower than
    ``speed_min`` (autopilots reject or ignore crawling speeds): the rest of the turn then
    happens on arrival, as extra hold time. ``hold: (W,)`` waits after arrival. Returns
    arrival times ``t (W,)`` (``t[0] = 0``), ``v_junction (W,)``, ``speed (W,)`` (cruise of
    the leg ending at each waypoint, ``speed[0] = 0``) and the holds ``(W,)`` including
    those turn waits.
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
    t_turn = np.maximum(np.abs(_wrap(np.diff(yaw))) / yaw_rate_max,
                        _angle_between(n[:-1], n[1:]) / omega_max) if W > 1 else np.zeros(0)
    limited = np.zeros(W - 1, dtype=bool)
    for _ in range(4):
        v_j = np.zeros(W)
        if W > 2:
            cos_turn = np.sum(_unit(d[:-1]) * _unit(d[1:]), axis=1)
            v_j[1:-1] = v_max * np.clip(cos_turn, 0.0, 1.0)
            v_j[1:-1][~(moving[:-1] & moving[1:])] = 0.0
        v_j[stop] = 0.0
        v_j[:-1][limited] = 0.0
        v_j[1:][limited] = 0.0
        for k in range(1, W):  # forward pass
            v_j[k] = min(v_j[k], math.sqrt(v_j[k - 1] ** 2 + 2 * a_max * L[k - 1]))
        for k in range(W - 2, -1, -1):  # backward pass
            v_j[k] = min(v_j[k], math.sqrt(v_j[k + 1] ** 2 + 2 * a_max * L[k]))
        v0, v1 = v_j[:-1], v_j[1:]
        vc = np.minimum(v_max, np.sqrt((2 * a_max * L + v0 ** 2 + v1 ** 2) / 2))
        vc = np.maximum(vc, np.maximum(v0, v1))
        d_acc = (vc ** 2 - v0 ** 2 + vc ** 2 - v1 ** 2) / (2 * a_max)
        t_leg = (vc - v0) / a_max + (vc - v1) / a_max + np.maximum(L - d_acc, 0) / np.maximum(vc, 1e-12)
        t_leg = np.where(L > 1e-12, t_leg, 0.0)
        new = (t_leg < t_turn - 1e-9) & ~limited
        if not new.any():
            break
        limited |= new
    # Legs limited by turning: from stop to stop in t_turn, cruise solving the trapezoid.
    T = np.maximum(t_leg, t_turn)
    slow = T > t_leg + 1e-9
    if slow.any():
        Ts, Ls = T[slow], L[slow]
        disc = np.maximum((a_max * Ts) ** 2 - 4 * a_max * Ls, 0.0)
        vc[slow] = (a_max * Ts - np.sqrt(disc)) / 2
        crawl = slow & moving & (vc < speed_min)
        if crawl.any():
            # Fly stop-to-stop at speed_min (legs > _EPS_LEG reach it for any sane a_max)
            # and finish the turn hovering at the arrival waypoint.
            Lc = L[crawl]
            peak = np.minimum(speed_min, np.sqrt(a_max * Lc))
            t_fly = Lc / np.maximum(peak, 1e-12) + peak / a_max
            hold[1:][crawl] += np.maximum(T[crawl] - t_fly, 0.0)
            vc[crawl], T[crawl] = peak, t_fly
    speed = np.concatenate([[0.0], vc])
    depart = np.concatenate([[0.0], T])
    t = np.zeros(W)
    for k in range(1, W):
        t[k] = t[k - 1] + hold[k - 1] + depart[k]
    return t, v_j, speed, hold


# --------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------


def smooth_directions(t: np.ndarray, n: np.ndarray, window: float) -> np.ndarray:
    """Centred moving average of unit axes ``n: (T, 3)`` sampled at times ``t: (T,)`` over
    ``window`` seconds, renormalised; ``(T, 3)``. Averages that nearly cancel (an axis
    reversing inside the window) keep the raw axis. One pass with cumulative sums."""
    n = _unit(np.asarray(n, dtype=np.float64).reshape(-1, 3))
    t = np.asarray(t, dtype=np.float64)
    if window <= 0 or len(n) < 3:
        return n
    lo = np.searchsorted(t, t - window / 2, side="left")
    hi = np.searchsorted(t, t + window / 2, side="right")
    csum = np.concatenate([np.zeros((1, 3)), np.cumsum(n, axis=0)])
    mean = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    good = np.linalg.norm(mean, axis=1) > 0.5
    return np.where(good[:, None], _unit(mean), n)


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


def _separation_tolerance(trajectories: list[AgentTrajectory], uav: int, t: np.ndarray, p: np.ndarray,
                          cfg: MissionConfig) -> np.ndarray:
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
        nrows.append(_unit(n[k] + f * (n[k + 1] - n[k])))
        for name, v in flags.items():
            extra = np.zeros(pieces[k], dtype=v.dtype)
            extra[-1] = v[k + 1]
            out_flags[name].append(extra)
    return np.concatenate(rows), np.concatenate(nrows), {k: np.concatenate(v) for k, v in out_flags.items()}


def _ground_z(cfg: MissionConfig, surface, trajectories) -> float:
    if cfg.ground_z is not None:
        return float(cfg.ground_z)
    lows = []
    if surface is not None:
        pts = getattr(surface, "vertices", None) if getattr(surface, "kind", "") == "mesh" else getattr(surface, "points", None)
        if pts is not None and len(pts):
            lows.append(float(np.min(pts[:, 2])))
    sample_low = min(float(np.min(np.asarray(tr.p)[:, 2])) for tr in trajectories if len(tr.p))
    lows.append(sample_low - cfg.altitude_min)
    return min(lows)


def _clear(surface, a: np.ndarray, b: np.ndarray, cfg: MissionConfig) -> np.ndarray:
    if surface is None:
        return np.ones(len(a), dtype=bool)
    return surface.segment_min_distance(a, b, step=cfg.clearance_step) >= cfg.min_clearance - cfg.clearance_tolerance


def _roadmap_transit(a, b, *, surface, cfg: MissionConfig, ground_z: float, uav: int, waypoint: int,
                     cache: dict | None) -> np.ndarray:
    """Intermediate points of a clear path around the structure (:class:`planner.geometry.roadmap.Roadmap`,
    built once per :func:`build_missions` call and kept in ``cache``)."""
    from planner.geometry.roadmap import Roadmap, RoadmapError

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
        raise MissionError(uav, waypoint, "clearance",
                           f"no transit between {np.round(a, 2).tolist()} and {np.round(b, 2).tolist()} keeps "
                           f"{cfg.min_clearance} m from the structure ({exc})") from None
    return np.concatenate([[lifted[0]] if lifted[0] is not a else np.zeros((0, 3)), path[1:-1],
                           [lifted[1]] if lifted[1] is not b else np.zeros((0, 3))])


def _transit(a: np.ndarray, b: np.ndarray, *, surface, cfg: MissionConfig, ground_z: float, uav: int,
             waypoint: int, cache: dict | None = None, straight: bool = True) -> np.ndarray:
    """Intermediate points ``(M, 3)`` of a safe transit from ``a`` to ``b``: none when the
    straight leg keeps the clearance, else up-over-down at the lowest safe altitude, else a
    path around the structure on the free-space roadmap. ``straight=False`` skips the
    straight leg (a climb first keeps clear of UAVs waiting nearby)."""
    if straight and cfg.transit_altitude is None and _clear(surface, a[None], b[None], cfg)[0]:
        return np.zeros((0, 3))
    if surface is not None and surface.distance(np.array([a, b])).min() < cfg.min_clearance - cfg.clearance_tolerance:
        # An end point is itself too close (a planner sample): no transit can fix that; the
        # validator reports the offending leg.
        return np.zeros((0, 3))
    if cfg.transit_altitude is not None:
        levels = np.array([ground_z + cfg.transit_altitude])
    else:
        layer = cfg.transit_layer_spacing if cfg.transit_layer_spacing is not None else max(
            1.5 * (cfg.min_separation or 0.0), 1.0)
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
    starts = np.concatenate([np.repeat(a[None], len(levels), 0), up, over])
    ends = np.concatenate([up, over, np.repeat(b[None], len(levels), 0)])
    ok = _clear(surface, starts, ends, cfg).reshape(3, len(levels)).all(axis=0)
    if not ok.any():
        # Overhangs (blades, decks) block every vertical climb: go around on the roadmap.
        return _roadmap_transit(a, b, surface=surface, cfg=cfg, ground_z=ground_z, uav=uav, waypoint=waypoint,
                                cache=cache)
    first = int(np.argmax(ok))
    pts = np.array([up[first], over[first]])
    # Drop the vertical parts that are degenerate (already at that altitude).
    keep = np.array([abs(up[first][2] - a[2]) > 1e-6, np.linalg.norm(over[first] - b) > 1e-6])
    return pts[keep]


def _sortie_points(entry: int, exit_: int, insp_p, insp_n, insp_photo, *, home, surface, cfg, ground_z, uav,
                   offset: int = 0, cache: dict | None = None, straight_go: bool = True,
                   straight_return: bool = True):
    """Waypoints of one sortie flying inspection waypoints ``entry..exit_`` (inclusive);
    ``offset`` is the mission index of the sortie's first waypoint (for error messages)."""
    top = np.array([home[0], home[1], ground_z + cfg.takeoff_altitude])
    ground = np.array([home[0], home[1], ground_z])
    inp = insp_p[entry:exit_ + 1]
    inn = insp_n[entry:exit_ + 1]
    go = _transit(top, inp[0], surface=surface, cfg=cfg, ground_z=ground_z, uav=uav, waypoint=offset + 2,
                  cache=cache, straight=straight_go)
    back = _transit(inp[-1], top, surface=surface, cfg=cfg, ground_z=ground_z, uav=uav,
                    waypoint=offset + 2 + len(go) + len(inp), cache=cache, straight=straight_return)
    first_n = inn[0].copy()
    last_n = inn[-1].copy()
    horizontal = lambda v: _unit(np.array([v[0], v[1], 0.0])) if math.hypot(v[0], v[1]) > 1e-3 else np.array([1.0, 0, 0])
    rows = lambda v, k: np.repeat(np.asarray(v, dtype=np.float64)[None], k, axis=0)
    p = np.concatenate([[ground, top], go, inp, back, [top, ground]])
    n = np.concatenate([rows(horizontal(first_n), 2), rows(first_n, len(go)), inn, rows(last_n, len(back)),
                        rows(horizontal(last_n), 2)])
    kind = np.concatenate([[HOME, TAKEOFF], [TRANSIT] * len(go), [INSPECT] * len(inp), [RETURN] * (len(back) + 1),
                           [LAND]]).astype(int)
    photo = np.concatenate([[False, False], [False] * len(go), insp_photo[entry:exit_ + 1],
                            [False] * (len(back) + 2)]).astype(bool)
    return p, n, kind, photo


def _parametrise_sortie(p, n, kind, photo, cfg: MissionConfig, base_hold: np.ndarray | None = None,
                        stop_inspection: bool = False):
    """Times of one sortie; ``base_hold`` are waits imposed from outside (synchronisation),
    ``stop_inspection`` stops at every inspection waypoint (so that waits added there do not
    change the flying times)."""
    base = np.zeros(len(p)) if base_hold is None else np.asarray(base_hold, dtype=np.float64)
    hold = base.copy()
    stop = np.isin(kind, (HOME, TAKEOFF, LAND)) | (photo & cfg.stop_for_photos) | (base > 0)
    if stop_inspection:
        stop |= kind == INSPECT
    t, v_j, speed, hold = time_parametrise(p, n, v_max=cfg.v_max, a_max=cfg.a_max, yaw_rate_max=cfg.yaw_rate_max,
                                           omega_max=cfg.omega_max, stop=stop, hold=hold, speed_min=cfg.speed_min)
    if cfg.photo_min_interval > 0 and photo.sum() > 1:
        # Wait after a photo when the next one would come before the camera is ready.
        shots = np.flatnonzero(photo)
        gaps = t[shots[1:]] - t[shots[:-1]]
        extra = np.zeros(len(p))
        extra[shots[:-1]] = np.maximum(cfg.photo_min_interval - gaps, 0.0)
        if extra.any():
            hold = base + extra
            stop |= hold > 0
            t, v_j, speed, hold = time_parametrise(p, n, v_max=cfg.v_max, a_max=cfg.a_max,
                                                   yaw_rate_max=cfg.yaw_rate_max, omega_max=cfg.omega_max,
                                                   stop=stop, hold=hold, speed_min=cfg.speed_min)
    return t, v_j, speed, hold


def build_missions(summary: dict, trajectories: list[AgentTrajectory], surface, config: MissionConfig | None = None,
                   *, max_items: int | None = None, item_count=None) -> list["Mission"]:
    """Complete, time-parametrised missions, one per UAV, from a plan's samples.

    ``summary`` is the result.json dict (its ``scenario.vehicle`` fills unset limits of
    ``config``); ``surface`` a :class:`planner.geometry.surface.SurfaceQuery` of the structure (or
    None to skip clearance-aware routing). Per UAV: photo samples (:func:`select_photos`),
    thinning (:func:`thin_samples`, photos kept), long legs subdivided, then sorties
    ``home -> take-off -> transit -> inspection -> return -> land`` cut so that each fits
    ``max_sortie_time`` (the next sortie resumes where the previous one left off), with
    ``sortie_turnaround`` on the ground between them, and, with ``max_items`` and
    ``item_count(sortie Mission) -> int`` (a format's cap and its way of counting), so that
    each sortie fits the format too. Does not validate; see :func:`validate_missions`.
    """
    cfg = mission_config_for(summary.get("scenario"), config)
    if not trajectories:
        raise MissionError(None, None, "input", "the plan has no trajectories")
    for uav, traj in enumerate(trajectories):
        if len(traj.p) == 0:
            raise MissionError(uav, None, "input", "empty trajectory")
        if not (np.isfinite(traj.p).all() and np.isfinite(traj.n).all()):
            raise MissionError(uav, None, "input", "trajectory with non-finite samples")
    ground_z = _ground_z(cfg, surface, trajectories)
    cache: dict = {}  # the roadmap, built only if some transit needs it
    ctx = dict(surface=surface, cfg=cfg, ground_z=ground_z, cache=cache, max_items=max_items, item_count=item_count)
    if not (cfg.synchronise and len(trajectories) > 1):
        return [_assemble(r, _own_sorties(r, **ctx), cfg) for r in _routes(trajectories, cfg, surface, ground_z)]
    missions = _fleet_missions(_routes(trajectories, cfg, surface, ground_z), **ctx)
    if cfg.min_separation and _first_encounter(missions, cfg) is not None:
        # Thinning moved two UAVs closer than the plan had them: thin tighter where they are
        # near each other (costs waypoints and stops, so only when needed) and try again.
        tight = _fleet_missions(_routes(trajectories, cfg, surface, ground_z, near_uavs=True), **ctx)
        if _first_encounter(tight, cfg) is None:
            return tight
    return missions


def _routes(trajectories: list[AgentTrajectory], cfg: MissionConfig, surface, ground_z: float,
            near_uavs: bool = False) -> list["_Route"]:
    """Inspection waypoints of every UAV: photo samples, thinning (with ``near_uavs`` the
    position tolerance lowered where another UAV is near, :func:`_separation_tolerance`),
    long legs subdivided, simulated time of each waypoint."""
    routes = []
    for uav, traj in enumerate(trajectories):
        sp, sn, contributing = _inspection_samples(traj, cfg.direction_smoothing)
        photos = select_photos(sp, sn, contributing, spacing=cfg.photo_spacing, angle=cfg.photo_angle)
        tol = cfg.position_tolerance
        if near_uavs:
            tol = _separation_tolerance(trajectories, uav, np.asarray(traj.t, dtype=np.float64)[:len(sp)], sp, cfg)
        idx = thin_samples(sp, sn, position_tolerance=tol,
                           direction_tolerance=cfg.direction_tolerance, keep=photos, surface=surface,
                           min_clearance=cfg.min_clearance - cfg.clearance_tolerance,
                           clearance_step=cfg.clearance_step)
        is_photo = np.isin(idx, photos)
        ip, in_, flags = _subdivide(sp[idx], sn[idx], {"photo": is_photo, "source": idx + 1}, cfg.max_leg_length)
        source = flags["source"] - 1  # -1 for inserted points
        known = np.flatnonzero(source >= 0)
        sim = np.interp(np.arange(len(source)), known, np.asarray(traj.t, dtype=np.float64)[source[known]])
        home = np.array([sp[0, 0], sp[0, 1], ground_z])
        routes.append(_Route(uav=uav, p=ip, n=in_, photo=flags["photo"], source=source, sim=sim, home=home))
    homes = separated_homes(np.array([r.home for r in routes]), separation=cfg.min_separation or 0.0,
                            surface=surface, clearance=cfg.min_clearance)
    for r, h in zip(routes, homes):
        r.home = h
    return routes


def separated_homes(homes: np.ndarray, *, separation: float, surface=None, clearance: float = 0.0) -> np.ndarray:
    """Take-off points at least ``1.5 * separation`` apart on the ground.

    ``homes: (N, 3)`` the UAVs' start positions projected to the ground: UAVs that start
    stacked above each other (the thesis' cylinder scenario) would share one. A home too
    close to an earlier one moves sideways by the missing distance, in the first of 16
    directions (away from the fleet's centre first) that keeps it clear of the other homes
    and ``clearance`` from the structure. Returns a new ``(N, 3)`` array."""
    homes = np.array(homes, dtype=np.float64)
    need = 1.5 * separation
    if need <= 0 or len(homes) < 2:
        return homes
    centre = homes[:, :2].mean(axis=0)

    def free(cand: np.ndarray, i: int) -> bool:
        if np.linalg.norm(homes[:i, :2] - cand[:2], axis=1).min() < need:
            return False
        return surface is None or clearance <= 0 or float(surface.distance(cand[None])[0]) >= clearance

    for i in range(1, len(homes)):
        if np.linalg.norm(homes[:i, :2] - homes[i, :2], axis=1).min() >= need:
            continue
        away = homes[i, :2] - centre
        base = math.atan2(away[1], away[0]) if np.linalg.norm(away) > 1e-9 else 2 * math.pi * i / len(homes)
        # Distances need, 2 need, ...; angles 0, +-22.5, +-45, ... deg from "away".
        offsets = (step * need * np.array([math.cos(a), math.sin(a), 0.0])
                   for step in range(1, 5)
                   for a in (base + ((k + 1) // 2) * (math.pi / 8) * (1 if k % 2 else -1) for k in range(16)))
        homes[i] = next((homes[i] + d for d in offsets if free(homes[i] + d, i)), homes[i])
    return homes


@dataclass
class _Route:
    """One UAV's inspection waypoints before they are cut into sorties: ``p, n: (K, 3)``,
    ``photo: (K,) bool``, ``source: (K,)`` sample index (-1 inserted), ``sim: (K,)``
    simulated time of each waypoint, ``home: (3,)``."""

    uav: int
    p: np.ndarray
    n: np.ndarray
    photo: np.ndarray
    source: np.ndarray
    sim: np.ndarray
    home: np.ndarray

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


def _piece(r: _Route, entry: int, exit_: int, sortie: int, offset: int, *, surface, cfg, ground_z, cache,
           max_items=None, item_count=None, straight_go: bool = True, straight_return: bool = True) -> _Piece:
    photo = r.photo.copy()
    if sortie > 0:
        photo[entry] = False  # taken at the end of the previous sortie
    p, n, kind, ph = _sortie_points(entry, exit_, r.p, r.n, photo, home=r.home, surface=surface, cfg=cfg,
                                    ground_z=ground_z, uav=r.uav, offset=offset, cache=cache,
                                    straight_go=straight_go, straight_return=straight_return)
    t, v_j, speed, hold = _parametrise_sortie(p, n, kind, ph, cfg)
    before, after = int(np.sum(kind < INSPECT)), int(np.sum(kind > INSPECT))
    pad = lambda v, fill: np.concatenate([np.full(before, fill), v, np.full(after, fill)])  # noqa: E731
    out = _Piece(entry=entry, exit=exit_, p=p, n=n, kind=kind, photo=ph, t=t, v_j=v_j, speed=speed, hold=hold,
                 source=pad(r.source[entry:exit_ + 1], -1).astype(int), sim=pad(r.sim[entry:exit_ + 1], np.nan),
                 straight_go=straight_go, straight_return=straight_return)
    if max_items is not None and item_count is not None:
        out.count = int(item_count(_piece_mission(r, out, ground_z, cfg)))
    return out


def _piece_mission(r: _Route, pc: _Piece, ground_z: float, cfg) -> "Mission":
    return Mission(uav=r.uav, p=pc.p, n=pc.n, kind=pc.kind, sortie=np.zeros(len(pc.p), dtype=int), photo=pc.photo,
                   t=pc.t, hold=pc.hold, speed=pc.speed, v_junction=pc.v_j, home=r.home, ground_z=ground_z,
                   a_max=cfg.a_max)


def _fit(r: _Route, entry: int, sortie: int, offset: int, *, surface, cfg, ground_z, cache, max_items=None,
         item_count=None, last: int | None = None) -> _Piece:
    """The longest sortie from inspection waypoint ``entry`` (up to ``last``) that fits the
    battery and the item cap."""
    K = len(r)
    limit = cfg.max_sortie_time
    top = np.array([r.home[0], r.home[1], ground_z + cfg.takeoff_altitude])
    # Cheap first guess: the chain's own time plus straight lines home at v_max and a stop.
    chain_t, _, _, _ = time_parametrise(r.p[entry:], r.n[entry:], v_max=cfg.v_max, a_max=cfg.a_max,
                                        yaw_rate_max=cfg.yaw_rate_max, omega_max=cfg.omega_max,
                                        stop=r.photo[entry:] & cfg.stop_for_photos, speed_min=cfg.speed_min)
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
        raise MissionError(r.uav, offset, "waypoint_count",
                           f"even a sortie to the next inspection waypoint needs {pc.count} items, more than "
                           f"the format's limit of {max_items}")
    if pc.t[-1] > limit:
        raise MissionError(r.uav, offset, "battery",
                           f"a sortie to inspection waypoint {exit_} and back needs {pc.t[-1]:.0f} s, more than "
                           f"max_sortie_time = {limit:.0f} s")
    return pc


def _own_sorties(r: _Route, **ctx) -> list[tuple[float, _Piece]]:
    """Sorties of one UAV on its own: ``[(start time, piece)]``, turnaround between them."""
    cfg = ctx["cfg"]
    out, entry, clock = [], 0, 0.0
    while True:
        pc = _fit(r, entry, len(out), sum(len(x.p) for _, x in out), **ctx)
        out.append((clock, pc))
        clock += pc.t[-1] + cfg.sortie_turnaround
        if pc.exit >= len(r) - 1:
            return out
        entry = pc.exit


def _fleet_missions(routes: list[_Route], **ctx) -> list["Mission"]:
    """Sorties of the whole fleet on one clock: every UAV cuts its work at the same simulated
    time, all take off together after the turnaround, and within a sortie no UAV runs ahead
    of the plan's schedule (:func:`_synchronise`), so the separations of the plan carry over."""
    cfg = ctx["cfg"]
    entries = {r.uav: 0 for r in routes}
    active = [r for r in routes]
    done: dict[int, list] = {r.uav: [] for r in routes}
    clock, sortie = 0.0, 0
    while active:
        offsets = {r.uav: sum(len(x.p) for _, x in done[r.uav]) for r in active}
        own = {r.uav: _fit(r, entries[r.uav], sortie, offsets[r.uav], **ctx) for r in active}
        cut = min((r.sim[own[r.uav].exit] for r in active if own[r.uav].exit < len(r) - 1), default=np.inf)
        pieces = {}
        for r in active:
            pc = own[r.uav]
            if np.isfinite(cut) and r.sim[pc.exit] > cut:
                # End exactly at the cut (a point inserted on the leg that spans it), so that the
                # next sortie of every UAV resumes from where the plan had it at that time.
                exit_ = max(entries[r.uav] + 1, _split_route_at(r, cut))
                pc = _piece(r, entries[r.uav], exit_, sortie, offsets[r.uav], **ctx)
            pieces[r.uav] = pc
        synced = _synchronise([pieces[r.uav] for r in active], cfg)
        for _ in range(3):  # staggering moves the clock, which can move the conflicts: a few rounds
            before = [pc.hold[0] for pc in synced]
            synced = _synchronise(_stagger_takeoffs(active, synced, cfg, ctx["ground_z"]), cfg)
            if np.allclose(before, [pc.hold[0] for pc in synced]):
                break
        if max(pc.t[-1] - pc.hold[0] for pc in synced) <= cfg.max_sortie_time + 1e-6:
            synced = _stagger_returns(active, synced, cfg, ctx["ground_z"])

            def climb_first(i: int, pc: _Piece, way_in: bool) -> _Piece | None:
                r = active[i]
                out = _piece(r, pc.entry, pc.exit, sortie, offsets[r.uav], straight_go=pc.straight_go and not way_in,
                             straight_return=pc.straight_return and way_in, **ctx)
                return None if ctx["max_items"] is not None and out.count > ctx["max_items"] else out

            def fits(ps: list[_Piece]) -> bool:  # the format's item cap (waits can add items)
                return ctx["max_items"] is None or ctx["item_count"] is None or all(
                    ctx["item_count"](_piece_mission(r, pc, ctx["ground_z"], cfg)) <= ctx["max_items"]
                    for r, pc in zip(active, ps))

            synced = _deconflict(active, synced, cfg, ctx["ground_z"], reroute=climb_first, fits=fits)
            pieces = {r.uav: pc for r, pc in zip(active, synced)}  # else fly unsynchronised (the validator decides)
        for r in active:
            done[r.uav].append((clock, pieces[r.uav]))
        clock += max(pc.t[-1] for pc in pieces.values()) + cfg.sortie_turnaround
        entries = {r.uav: pieces[r.uav].exit for r in active}
        active = [r for r in active if pieces[r.uav].exit < len(r) - 1]
        sortie += 1
    return [_assemble(r, done[r.uav], cfg) for r in routes]


def _split_route_at(r: _Route, cut: float) -> int:
    """Index of the waypoint of ``r`` at simulated time ``cut``, inserted (linearly between
    its neighbours, no photo) when ``cut`` falls inside a leg; modifies ``r``."""
    k = int(np.searchsorted(r.sim, cut, side="right")) - 1
    if k < 0 or k >= len(r) - 1 or r.sim[k] >= cut - 1e-9:
        return max(k, 0)
    f = (cut - r.sim[k]) / (r.sim[k + 1] - r.sim[k])
    r.p = np.insert(r.p, k + 1, r.p[k] + f * (r.p[k + 1] - r.p[k]), axis=0)
    r.n = np.insert(r.n, k + 1, _unit(r.n[k] + f * (r.n[k + 1] - r.n[k])), axis=0)
    r.photo = np.insert(r.photo, k + 1, False)
    r.source = np.insert(r.source, k + 1, -1)
    r.sim = np.insert(r.sim, k + 1, cut)
    return k + 1


def _synchronise(pieces: list[_Piece], cfg) -> list[_Piece]:
    """Copies of one fleet sortie's pieces with waits added so that no UAV reaches a waypoint
    of simulated time ``s`` before every other UAV has reached all its waypoints of time
    ``<= s`` (the slowest sets the pace). One sweep over all inspection waypoints in order of
    simulated time. A late leg is flown more slowly (as the plan flew it), and what
    ``speed_min`` leaves over is a wait on the waypoint before. Every inspection waypoint
    becomes a stop, so that the other legs keep their flying times."""
    out, arrive, legs, holds, extra = [], [], [], [], []
    for pc in pieces:
        t, v_j, speed, hold = _parametrise_sortie(pc.p, pc.n, pc.kind, pc.photo, cfg, base_hold=pc.base_hold,
                                                  stop_inspection=True)
        out.append(dataclasses.replace(pc, t=t, v_j=v_j, speed=speed.copy(), hold=hold))
        legs.append(t[1:] - (t[:-1] + hold[:-1]))
        holds.append(hold)
        extra.append(np.zeros(len(t)))
        arrive.append(t.copy())
    events = sorted((float(pc.sim[k]), i, int(k)) for i, pc in enumerate(out) for k in np.flatnonzero(np.isfinite(pc.sim)))
    last = [0] * len(out)  # index up to which arrive[i] is final
    clock = -np.inf  # latest arrival so far at any waypoint of smaller simulated time
    # Every sortie starts where the plan had the UAVs at one time (the cut): all reach their
    # first inspection waypoint together, the early ones waiting on the ground rather than
    # hovering at their entry in the way of the others coming in.
    firsts = [int(np.flatnonzero(np.isfinite(pc.sim))[0]) for pc in out]
    lead = [pc.entry_lead for pc in out]
    together = len({round(float(pc.sim[k]), 6) for pc, k in zip(out, firsts)}) == 1
    if together:
        clock = max(float(arrive[i][k]) + lead[i] for i, k in enumerate(firsts))
    for _, i, k in events:
        t = arrive[i]
        for j in range(last[i] + 1, k):  # non-inspection waypoints before (take-off, transit)
            t[j] = t[j - 1] + holds[i][j - 1] + extra[i][j - 1] + legs[i][j - 1]
        earliest = t[k - 1] + holds[i][k - 1] + extra[i][k - 1] + legs[i][k - 1]
        due = clock - lead[i] if together and last[i] == 0 else clock
        if earliest < due:
            if last[i] == 0:  # the first inspection waypoint: wait on the ground, not in transit
                extra[i][0] += due - earliest
                for j in range(1, k):
                    t[j] += due - earliest
            else:
                _stretch_leg(out[i], k, due - earliest, legs[i], extra[i], cfg)
        t[k] = max(earliest, due)
        clock = max(clock, t[k])
        last[i] = k
    result = []
    for i, pc in enumerate(out):
        hold = holds[i] + extra[i]
        t = np.zeros(len(pc.t))
        t[1:] = np.cumsum(hold[:-1] + legs[i])
        result.append(dataclasses.replace(pc, t=t, hold=hold, sync_hold=extra[i]))
    return result


def _conflict(a: "Mission", b: "Mission", cfg, t0: float, t1: float) -> bool:
    """Whether ``a`` and ``b`` come closer than the separation limit during ``[t0, t1]``."""
    if t1 <= t0 or not cfg.min_separation:
        return False
    grid = np.arange(t0, t1 + cfg.separation_dt, cfg.separation_dt)
    pa, aa, _ = a.state_at(grid)
    pb, ab, _ = b.state_at(grid)
    close = np.linalg.norm(pa - pb, axis=1) < cfg.min_separation - cfg.separation_tolerance
    return bool(np.any(close & (aa | ab)))


def _ground_wait(pc: _Piece) -> np.ndarray:
    """``(W,)`` the piece's wait on the ground before take-off, as a base hold."""
    out = np.zeros(len(pc.t))
    out[0] = pc.hold[0]
    return out


def _stagger_takeoffs(routes: list[_Route], pieces: list[_Piece], cfg, ground_z: float, step: float = 3.0,
                      max_delay: float = 600.0) -> list[_Piece]:
    """Delay take-offs (on the ground, no battery spent), one UAV after the other, until no
    UAV's way out to its first inspection waypoint crosses another UAV."""
    if len(pieces) < 2 or not cfg.min_separation:
        return pieces
    pieces = [dataclasses.replace(pc, t=pc.t.copy(), hold=pc.hold.copy(), base_hold=_ground_wait(pc)) for pc in pieces]
    missions = [_piece_mission(r, pc, ground_z, cfg) for r, pc in zip(routes, pieces)]
    first = [int(np.flatnonzero(pc.kind == INSPECT)[0]) for pc in pieces]
    for i in sorted(range(len(pieces)), key=lambda i: pieces[i].t[first[i]]):
        pc = pieces[i]
        others = [m for j, m in enumerate(missions) if j != i]
        while pc.base_hold[0] < max_delay and any(
                _conflict(missions[i], m, cfg, pc.hold[0], pc.t[first[i]]) for m in others):
            pc.base_hold[0] += step
            pc.hold[0] += step
            pc.t[1:] += step
            missions[i] = _piece_mission(routes[i], pc, ground_z, cfg)
    return pieces


def _stagger_returns(routes: list[_Route], pieces: list[_Piece], cfg, ground_z: float,
                     step: float = 3.0) -> list[_Piece]:
    """Delay the flights home of a synchronised fleet sortie, one UAV after the other, until
    no return crosses another UAV: the UAV hovers at its last inspection waypoint (a stop)
    ``step`` s at a time, as long as the battery allows. Returns start together after a
    synchronised sortie, and their paths often cross. UAVs go in order of their return;
    one that cannot wait long enough (it hovers in the way of an earlier one) is moved to
    the front and the staggering starts again."""
    if len(pieces) < 2 or not cfg.min_separation:
        return pieces
    last = [int(np.flatnonzero(pc.kind == INSPECT)[-1]) for pc in pieces]
    order = sorted(range(len(pieces)), key=lambda i: pieces[i].t[last[i]])
    for _ in range(len(pieces)):
        out = [_copy_timing(pc) for pc in pieces]
        missions = [_piece_mission(r, pc, ground_z, cfg) for r, pc in zip(routes, out)]
        stuck = None
        for rank, i in enumerate(order):
            pc, k = out[i], last[i]
            start = pc.t[k]
            fixed, later = order[:rank], order[rank + 1:]

            def conflicts() -> bool:
                # The UAVs already scheduled home in full, the others until they leave.
                return (any(_conflict(missions[i], missions[j], cfg, start, pc.t[-1]) for j in fixed) or
                        any(_conflict(missions[i], missions[j], cfg, start, min(pc.t[-1], out[j].t[last[j]]))
                            for j in later))

            while conflicts():
                if pc.t[-1] - pc.hold[0] + step > cfg.max_sortie_time:
                    stuck = i
                    break
                pc.hold[k] += step
                pc.base_hold[k] += step  # kept when the sortie is synchronised again
                pc.t[k + 1:] += step
                missions[i] = _piece_mission(routes[i], pc, ground_z, cfg)
            if stuck is not None:
                break
        if stuck is None or order[0] == stuck:
            return out if stuck is None else pieces  # no order found: the validator decides
        order = [stuck] + [j for j in order if j != stuck]
    return pieces


def _copy_timing(pc: _Piece) -> _Piece:
    """A copy of ``pc`` whose times and holds (and imposed waits) can be changed."""
    base = np.zeros(len(pc.t)) if pc.base_hold is None else pc.base_hold.copy()
    return dataclasses.replace(pc, t=pc.t.copy(), hold=pc.hold.copy(), base_hold=base)


def _deconflict(routes: list[_Route], pieces: list[_Piece], cfg, ground_z: float, max_rounds: int = 40,
                waits: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0), reroute=None,
                fits=None) -> list[_Piece]:
    """Re-time one synchronised fleet sortie until no two UAVs come too close.

    The plan's separation carries over only approximately: waypoint legs are flown on
    trapezoid profiles instead of the simulated motion, thinning moves the path by up to
    ``position_tolerance``, and the ways in and out (which meet at the ceiling when the
    transit layers run out) are not in the plan at all. So the flown sortie is checked
    (:func:`_first_encounter`) and the earliest encounter is resolved by a wait before the
    leg on which it happens (on the way in: an earlier arrival at the entry, see
    :attr:`_Piece.entry_lead`), for one of the two UAVs: the shortest of ``waits`` after which
    that encounter is gone (the first remaining one comes later than that wait alone would
    delay it), the UAV
    with the shorter wait; if no wait resolves it, the choice that pushes it furthest. The
    sortie is synchronised again after each wait, so the other UAVs wait for the delayed
    one at later plan times and the fleet stays on the plan's clock. On the ways in and out,
    when ``reroute(i, piece, way_in) -> piece | None`` is given, a UAV whose way is a
    straight leg may instead go up-over-down (tried before any wait): two UAVs that start
    or end a sortie close to each other can otherwise each pass the other's hover point. No wait may break the
    battery limit, nor (``fits(pieces) -> bool``) the format's item cap. Returns the best pieces found (the validator has the last word)."""
    if len(pieces) < 2 or not cfg.min_separation:
        return pieces

    def encounter(ps):
        return _first_encounter([_piece_mission(r, pc, ground_z, cfg) for r, pc in zip(routes, ps)], cfg)

    def key(e):  # larger is better
        return (math.inf, math.inf) if e is None else (e.t, e.dist)

    pieces = [_copy_timing(pc) for pc in pieces]
    current = encounter(pieces)
    for _ in range(max_rounds):
        if current is None:
            break
        resolved, pushed = None, None  # (wait, trial, encounter)
        for u, k in ((current.i, current.ki), (current.j, current.kj)):
            inspect = np.flatnonzero(pieces[u].kind == INSPECT)
            way_in, way_out = k <= int(inspect[0]), k > int(inspect[-1])
            can_reroute = reroute is not None and ((way_out and pieces[u].straight_return) or
                                                   (way_in and pieces[u].straight_go))
            for wait in ((0.0,) if can_reroute else ()) + tuple(waits):
                if resolved is not None and wait >= resolved[0]:
                    break
                trial = [_copy_timing(pc) for pc in pieces]
                if wait == 0.0:  # climb first on the way home, same waits up to there
                    new = reroute(u, pieces[u], way_in)
                    if new is None:
                        continue
                    if way_in:  # the ground wait and the holds from the first inspection waypoint on
                        shift = int(np.flatnonzero(new.kind == INSPECT)[0]) - int(inspect[0])
                        new.base_hold = np.zeros(len(new.p))
                        new.base_hold[0] = trial[u].base_hold[0]
                        new.base_hold[int(inspect[0]) + shift:] = trial[u].base_hold[int(inspect[0]):]
                    else:
                        last = int(inspect[-1])
                        new.base_hold = np.concatenate([trial[u].base_hold[:last + 1],
                                                        np.zeros(len(new.p) - last - 1)])
                    new.entry_lead = pieces[u].entry_lead
                    trial[u] = new
                elif way_in:  # all arrive together: only coming earlier separates the ways in
                    trial[u].entry_lead += wait
                else:
                    trial[u].base_hold[max(k - 1, 0)] += wait
                trial = _synchronise(trial, cfg)
                if max(pc.t[-1] - pc.hold[0] for pc in trial) > cfg.max_sortie_time + 1e-6:
                    break
                if fits is not None and not fits(trial):
                    continue
                e = encounter(trial)
                if e is None or e.t > current.t + wait + 1.0:  # gone, not just delayed with the UAV
                    resolved = (wait, trial, e)
                    break
                if pushed is None or key(e) > key(pushed[2]):
                    pushed = (wait, trial, e)
        best = resolved or pushed
        if best is None or key(best[2]) <= key(current):
            break
        pieces, current = best[1], best[2]
    return pieces


def _stretch_leg(pc: _Piece, k: int, delay: float, legs: np.ndarray, extra: np.ndarray, cfg) -> None:
    """Make leg ``k`` (waypoint ``k-1`` to ``k``) of ``pc`` arrive ``delay`` s later: lower its
    cruise speed (stop-to-stop trapezoid, not below ``speed_min``), wait for the rest."""
    T = legs[k - 1] + delay
    L = float(np.linalg.norm(pc.p[k] - pc.p[k - 1]))
    a = cfg.a_max
    if L > _EPS_LEG and pc.v_j[k - 1] == 0 and pc.v_j[k] == 0:
        vc = (a * T - math.sqrt(max((a * T) ** 2 - 4 * a * L, 0.0))) / 2
        if vc < cfg.speed_min:
            vc = min(cfg.speed_min, math.sqrt(a * L))
        t_fly = L / vc + vc / a
        if t_fly <= T + 1e-9:
            pc.speed[k] = vc
            legs[k - 1] = t_fly
            extra[k - 1] += T - t_fly
            return
    extra[k - 1] += delay


def _assemble(r: _Route, sorties: list[tuple[float, _Piece]], cfg) -> "Mission":
    """One UAV's mission from its sorties ``[(start time, piece)]`` on the mission clock."""
    cat = lambda name: np.concatenate([getattr(pc, name) for _, pc in sorties])  # noqa: E731
    return Mission(uav=r.uav, p=cat("p"), n=cat("n"), kind=cat("kind"),
                   sortie=np.concatenate([np.full(len(pc.p), k) for k, (_, pc) in enumerate(sorties)]),
                   photo=cat("photo"), t=np.concatenate([pc.t + start for start, pc in sorties]), hold=cat("hold"),
                   speed=cat("speed"), v_junction=cat("v_j"), home=r.home, ground_z=r.home[2], a_max=cfg.a_max,
                   extra={"source_sample": cat("source"), "sim_time": cat("sim")})


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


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


def validate_missions(missions: list[Mission], surface, config: MissionConfig, *,
                      limits: FormatLimits | None = None, item_count=None) -> None:
    """Check every safety rule; raise :class:`MissionError` on the first violation.

    Rules, per UAV and waypoint: ``altitude`` (airborne waypoints within [altitude_min,
    altitude_max] above home), ``geofence`` (legs inside the polygon and under the ceiling),
    ``leg_length``, ``speed`` (commanded speeds of moving legs within [speed_min,
    speed_max]), ``gimbal`` (pitch within the gimbal range), ``battery`` (sortie times),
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
        bad = np.flatnonzero(airborne_wp & ((alt < cfg.altitude_min - 1e-9) | (alt > cfg.altitude_max + 1e-9)))
        if len(bad):
            k = bad[0]
            _fail(m, k, "altitude", f"{alt[k]:.2f} m above home is outside [{cfg.altitude_min}, {cfg.altitude_max}] m")
        if limits is not None and limits.altitude_range is not None:
            lo, hi = limits.altitude_range
            bad = np.flatnonzero(airborne_wp & ((alt < lo) | (alt > hi)))
            if len(bad):
                _fail(m, bad[0], "altitude", f"{alt[bad[0]]:.2f} m above home is outside the {limits.name} "
                                             f"range [{lo}, {hi}] m")
        if cfg.geofence is not None or cfg.geofence_ceiling is not None:
            if cfg.geofence_ceiling is not None:
                bad = np.flatnonzero(alt > cfg.geofence_ceiling + 1e-9)
                if len(bad):
                    _fail(m, bad[0], "geofence", f"{alt[bad[0]]:.2f} m above home is above the ceiling "
                                                 f"{cfg.geofence_ceiling} m")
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
        max_leg = cfg.max_leg_length if limits is None or limits.max_leg_length is None else min(
            cfg.max_leg_length, limits.max_leg_length)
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
        bad = np.flatnonzero(airborne_wp & ((pitch < cfg.gimbal_pitch_min - 1e-9) | (pitch > cfg.gimbal_pitch_max + 1e-9)))
        if len(bad):
            k = bad[0]
            _fail(m, k, "gimbal", f"pitch {math.degrees(pitch[k]):.1f} deg is outside "
                                  f"[{math.degrees(cfg.gimbal_pitch_min):.1f}, {math.degrees(cfg.gimbal_pitch_max):.1f}] deg")
        if limits is not None and limits.gimbal_pitch_range is not None:
            lo, hi = limits.gimbal_pitch_range
            bad = np.flatnonzero(airborne_wp & ((pitch < lo - 1e-9) | (pitch > hi + 1e-9)))
            if len(bad):
                k = bad[0]
                _fail(m, k, "gimbal", f"pitch {math.degrees(pitch[k]):.1f} deg is outside the {limits.name} range "
                                      f"[{math.degrees(lo):.0f}, {math.degrees(hi):.0f}] deg")
        times = m.sortie_times()
        for s, ts in enumerate(times):
            if ts > cfg.max_sortie_time + 1e-6:
                _fail(m, m.sortie_slice(s).stop - 1, "battery",
                      f"sortie {s} lasts {ts:.0f} s, more than max_sortie_time = {cfg.max_sortie_time:.0f} s")
        if limits is not None and limits.max_items is not None and item_count is not None:
            for s in range(m.n_sorties):
                count = int(item_count(m.sortie_mission(s)))
                if count > limits.max_items:
                    sl = m.sortie_slice(s)
                    # The first waypoint that no longer fits (items are roughly proportional).
                    k = sl.start + min(sl.stop - sl.start - 1, int(limits.max_items * (sl.stop - sl.start) / count))
                    _fail(m, k, "waypoint_count", f"sortie {s} needs {count} {limits.name} items, more than the "
                                                  f"limit of {limits.max_items}")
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
                detail = ("the leg to this waypoint passes through the structure" if cross[j] else
                          f"the leg to this waypoint comes within {dist[j]:.2f} m of the structure "
                          f"(min_clearance {cfg.min_clearance} m)")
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


def _first_encounter(missions: list[Mission], cfg: MissionConfig) -> _Encounter | None:
    """The earliest separation violation of ``missions`` on the ``separation_dt`` grid
    (at least one of the two airborne), or None."""
    if len(missions) < 2 or not cfg.min_separation:
        return None
    end = max(m.t[-1] for m in missions)
    grid = np.arange(0.0, end + cfg.separation_dt, cfg.separation_dt)
    states = [m.state_at(grid) for m in missions]
    first = None
    for i in range(len(missions)):
        for j in range(i + 1, len(missions)):
            pi, ai, ki = states[i]
            pj, aj, kj = states[j]
            dist = np.linalg.norm(pi - pj, axis=1)
            bad = np.flatnonzero((dist < cfg.min_separation - cfg.separation_tolerance) & (ai | aj))
            if len(bad) and (first is None or grid[bad[0]] < first.t):
                g = bad[0]
                first = _Encounter(t=float(grid[g]), dist=float(dist[g]), i=i, j=j, ki=int(ki[g]), kj=int(kj[g]),
                                   ai=bool(ai[g]), aj=bool(aj[g]))
    return first


def _check_separation(missions: list[Mission], cfg: MissionConfig) -> None:
    e = _first_encounter(missions, cfg)
    if e is None:
        return
    m, other, k = (missions[e.i], missions[e.j], e.ki) if e.ai else (missions[e.j], missions[e.i], e.kj)
    raise MissionError(m.uav, int(k), "separation",
                       f"{e.dist:.2f} m from UAV {other.uav} at t = {e.t:.1f} s "
                       f"(min_separation {cfg.min_separation} m)")

