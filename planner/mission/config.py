"""Mission configuration, error type, waypoint kinds and per-format limits."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, cast
from dataclasses import dataclass

from planner.errors import InputError
from planner.schema import Coordinate, param, section
from planner.scenario import ScenarioError, check, config_from_dict
from planner.scenario import VehicleLimits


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
    ``leg_length``, ``speed``, ``gimbal``, ``heading``, ``battery``, ``waypoint_count``, ``blur``).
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

    position_tolerance: float = param(default=0.5, unit="m", gt=0, le=100)
    """Largest distance (m) of a dropped sample from the straight leg that replaces it."""
    direction_tolerance: float = param(default=math.radians(5.0), unit="rad", gt=0, le=3.2)
    """Largest angle (rad) between a dropped sample's camera axis and the axis interpolated
    along the leg."""
    direction_smoothing: float = param(default=0.5, ge=0, le=1)
    """Width (s) of the moving average applied to the simulated camera axes before thinning
    (0: none). Saturated controllers can chatter at the turn-rate limit from one step to the
    next; a gimbal should not follow that, and unfiltered it costs a waypoint per step."""
    v_max: float | None = param(default=None, unit="m/s", gt=0, le=30)
    """Maximum speed (m/s); default: the scenario's ``vehicle.v_max``."""
    a_max: float | None = param(default=None, unit="m/s^2", gt=0, le=20)
    """Maximum acceleration (m/s^2); default: ``vehicle.a_max``."""
    j_max: float | None = param(default=None, unit="m/s^3", ge=0.1, le=200)
    """Maximum jerk (m/s^3) of each leg's speed profile; default: ``vehicle.j_max``."""
    omega_max: float | None = param(default=None, unit="rad/s", gt=0, le=10)
    """Maximum turn rate of the camera axis (rad/s); default: ``vehicle.omega_max``."""
    yaw_rate_max: float = param(default=math.radians(30.0), unit="rad/s", gt=0, le=10)
    """Maximum yaw rate of the vehicle heading (rad/s)."""
    min_clearance: float | None = param(default=None, unit="m", ge=0, le=200)
    """Minimum distance (m) of every leg from the structure; default: ``vehicle.min_clearance``."""
    clearance_tolerance: float = param(default=0.05, unit="m", ge=0, le=10)
    """Slack (m) accepted below ``min_clearance``: the segment check is a conservative lower
    bound that can undershoot the true distance by up to half of ``clearance_step``."""
    clearance_step: float = param(default=0.1, unit="m", ge=0.01, le=10)
    """Sampling step (m) of the clearance check along each leg."""
    min_separation: float | None = param(default=None, unit="m", ge=0, le=200)
    """Minimum distance (m) between two UAVs while at least one is airborne; default:
    ``vehicle.min_separation``."""
    separation_tolerance: float = param(default=0.05, unit="m", ge=0, le=10)
    """Slack (m) accepted below ``min_separation``, as ``clearance_tolerance`` for the
    clearance: the motion model and the time grid are approximations at this level."""
    separation_dt: float = param(default=0.1, unit="s", ge=0.01, le=10)
    """Time step (s) of the common grid on which UAV separations are checked."""
    ground_z: float | None = param(default=None, unit="m", ge=-1e4, le=1e4)
    """Local height (m) of the ground at the take-off points. Default: the plan's declared
    ground (``ground_z`` in result.json, from ``structure.ground_z`` or the structure's lowest
    point). Never shifted: a sample closer than ``altitude_min`` to it is a planning error."""
    takeoff_altitude: float = param(default=5.0, unit="m", ge=0, le=500)
    """Height above home (m) of the vertical take-off and of the final approach."""
    transit_altitude: float | None = param(default=None, unit="m", ge=0, le=1e4)
    """Height above home (m) of the transit legs. None: fly straight when that keeps the
    clearance, else climb to the lowest altitude (in ``transit_altitude_step`` steps) at
    which up-over-down keeps it. When set, transits always go via this altitude."""
    transit_altitude_step: float = param(default=5.0, unit="m", gt=0, le=500)
    """Step (m) of the transit altitude search."""
    transit_layer_spacing: float | None = param(default=None, unit="m", gt=0, le=500)
    """Vertical spacing (m) of the UAVs' transit layers: UAV ``i`` starts its transit altitude
    search ``i`` layers up, so that simultaneous transits over the structure do not meet.
    Default: ``1.5 * min_separation`` (at least 1 m)."""
    altitude_min: float | None = param(default=None, unit="m", ge=0, le=500)
    """Lowest height above the ground (m) of every airborne waypoint and transit; default: the
    scenario's ``vehicle.min_agl``."""
    altitude_tolerance: float = param(default=0.02, unit="m", ge=0, le=0.5)
    """Slack (m) accepted below ``altitude_min``: a planner's safety projection (clearance after
    the floor) can leave a sample a few millimetres under its floor."""
    altitude_max: float = param(default=120.0, unit="m", gt=0, le=1e4)
    """Highest height above home (m) of every waypoint (120 m is the usual legal ceiling)."""
    geofence: list[tuple[Coordinate, Coordinate]] | None = param(default=None, unit="m")
    """Optional inclusion polygon in the local frame, ``[[x, y], ...]`` (m, >= 3 vertices);
    every leg must stay inside."""
    geofence_ceiling: float | None = param(default=None, unit="m", gt=0, le=1e4)
    """Optional ceiling (m above home) of the geofence."""
    max_leg_length: float = param(default=500.0, unit="m", ge=1, le=1e7)
    """Longest leg (m); longer legs are subdivided when building and rejected when
    validating."""
    speed_min: float = param(default=0.05, unit="m/s", gt=0, le=30)
    """Slowest commanded leg speed (m/s) of a moving leg (rotations on the spot excepted)."""
    speed_max: float | None = param(default=None, unit="m/s", gt=0, le=30)
    """Fastest commanded leg speed (m/s); default: ``v_max``."""
    max_sortie_time: float = param(default=1200.0, unit="s", ge=1, le=1e7)
    """Battery limit: longest flight time (s) of one sortie, take-off to touchdown. Keep your
    reserve out of this number."""
    fit_format_limits: bool = True
    """When exporting, cut sorties so that each also fits the format's mission-item cap
    (PX4 500, ArduPilot 700, Litchi 99, DJI WPML 65536) instead of rejecting the mission."""
    synchronise: bool = True
    """Fly the fleet on the plan's clock: sorties of all UAVs end at the same simulated time
    and start together, and within a sortie UAVs ahead of the schedule hover until the
    slowest catches up (up to ``sync_window`` where their plans keep apart). The re-timed
    missions then keep the separations the planner ensured in simulation; without it each
    UAV runs at its own pace."""
    sync_window: float = param(default=5.0, unit="s", ge=0, le=86_400)
    """With ``synchronise``: how far (s of the plan's clock) a UAV may run ahead of the
    others while its plan keeps away from theirs. Where two UAVs' plans come within twice
    ``min_separation`` (+ 2 m) of each other within this window, they keep the plan's order
    exactly; 0 keeps the whole fleet on the plan's clock. The UAVs then do not all hover
    while one stops for its photos elsewhere; an export whose fleet the de-confliction cannot
    separate this way is synchronised exactly."""
    sortie_turnaround: float = param(default=300.0, unit="s", ge=0, le=86_400)
    """Time (s) on the ground between two sorties of one UAV (battery swap)."""
    photo_spacing: float = param(default=1.0, unit="m", gt=0, le=1000)
    """Smallest distance (m) along the path between two photos, unless the camera turned by
    ``photo_angle``."""
    photo_angle: float = param(default=math.radians(10.0), unit="rad", gt=0, le=3.2)
    """Camera turn (rad) after which a new photo is taken even if ``photo_spacing`` is not
    reached."""
    photo_min_interval: float = param(default=1.0, unit="s", ge=0, le=3600)
    """Smallest time (s) between two photos (camera cycle time): the legs between two photos
    are flown at most at their distance over it (no wait, which would be a stop); the UAV
    waits only where ``speed_min`` is still too fast."""
    stop_for_photos: bool = False
    """Come to a stop at every photo waypoint (no motion blur at all). By default a photo
    waypoint is passed without stopping, at most at the speed whose motion blur stays within
    ``max_blur_px`` (:mod:`planner.mission.blur`); formats that cannot take a photo in passing
    (Litchi) stop there whatever this says."""
    exposure_time: float = param(default=0.001, unit="s", gt=0, le=1)
    """Exposure (shutter) time of one photo (s): with the camera's pixel angle and the distance
    to the structure it sets the motion blur of a photo taken in passing (1/1000 s: daylight
    inspection)."""
    max_blur_px: float = param(default=1.0, unit="px", gt=0, le=100)
    """Largest motion blur (pixels) accepted in a photo taken in passing: image motion during
    ``exposure_time`` from the flown speed (at the nearest structure point) and the camera's
    turn rate. Sets the highest speed at each photo waypoint."""
    pixel_angle: float | None = param(default=None, unit="rad/px", gt=0, le=0.1)
    """Angle (rad) one pixel spans at the image centre, ``2 tan(hfov / 2) / image_width`` (the
    GSD at distance ``d`` is ``d`` times it); default: from the scenario's ``perception``
    camera (``hfov_deg``, ``image_width_px``; the camera defaults when its model is not
    ``camera``)."""
    gimbal_pitch_tolerance: float = param(default=math.radians(3.0), unit="rad", ge=0, le=0.2)
    """Largest difference (rad) between a photo's commanded gimbal pitch and its planned one: the
    gimbal is held at one pitch (the middle of the photos' planned pitches) until a photo's
    planned pitch leaves that band, so a MAVLink mission needs a gimbal item only where the
    pitch really changes (0: every planned pitch commanded). Exports to formats that write every
    waypoint's pitch anyway (KMZ, Litchi, CSV/JSON) leave it at 0 unless it is given."""
    heading_tolerance: float = param(default=math.radians(3.0), unit="rad", ge=0, le=0.2)
    """Largest difference (rad) between a photo's commanded heading (the vehicle's yaw: the
    gimbal moves in pitch only) and its planned one, held as ``gimbal_pitch_tolerance`` holds
    the pitch: an ArduPilot mission needs a ``CONDITION_YAW`` only where the heading really
    changes (0: every planned heading commanded). With both tolerances a photo's camera axis is
    within about their root sum square of the planned one. Used for ArduPilot exports only
    (elsewhere the heading costs no item) unless it is given."""
    speed_step: float = param(default=0.25, unit="m/s", ge=0, le=10)
    """Largest slowdown (m/s) of a leg flown at the speed of its neighbours rather than at its own
    (runs of consecutive legs whose speeds span at most this are flown at the run's slowest,
    :func:`planner.mission.timing.held_speeds`): a MAVLink mission then needs a speed change
    only where the speed really changes; legs are only ever slowed, so none is faster than
    planned and no photo passes above its blur speed (0: every leg at its own speed). Used for
    the MAVLink exports only (elsewhere a speed costs no item) unless it is given."""
    acceptance_radius: float = param(default=0.5, unit="m", gt=0, le=100)
    """Waypoint acceptance radius (m) written to MAVLink missions."""
    gimbal_pitch_min: float | None = param(default=None, unit="rad", ge=-1.5708, le=1.5708)
    """Lowest gimbal pitch (rad); default: the scenario's ``vehicle.gimbal_pitch_min_deg``
    (-90 deg unless set)."""
    gimbal_pitch_max: float | None = param(default=None, unit="rad", ge=-1.5708, le=1.5708)
    """Highest gimbal pitch (rad); default: ``vehicle.gimbal_pitch_max_deg`` (30 deg unless set)."""
    dji_drone: str = "M3E"
    """DJI aircraft written into WPML ``droneInfo`` (one of ``planner.export.dji_wpml.DRONES``:
    M300, M350, M30, M30T, M3E, M3T, M3M, M3D, M3TD, M4E, M4T, M4D, M4TD)."""
    dji_payload: str | None = None
    """DJI payload written into WPML ``payloadInfo`` (``planner.export.dji_wpml.PAYLOADS``, one the
    aircraft carries); default: the aircraft's own camera (M300/M350: the H20)."""

    def validate(self) -> None:
        for name in (
            "position_tolerance",
            "direction_tolerance",
            "yaw_rate_max",
            "clearance_step",
            "separation_dt",
            "takeoff_altitude",
            "transit_altitude_step",
            "max_leg_length",
            "max_sortie_time",
            "photo_spacing",
            "photo_angle",
            "acceptance_radius",
            "exposure_time",
            "max_blur_px",
        ):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        for name in (
            "v_max",
            "a_max",
            "j_max",
            "omega_max",
            "speed_max",
            "transit_altitude",
            "transit_layer_spacing",
            "pixel_angle",
        ):
            value = getattr(self, name)
            check(value is None or value > 0, f"{name}: must be > 0, got {value}")
        for name in (
            "min_clearance",
            "min_separation",
            "clearance_tolerance",
            "separation_tolerance",
            "speed_min",
            "speed_step",
            "gimbal_pitch_tolerance",
            "heading_tolerance",
            "direction_smoothing",
            "sortie_turnaround",
            "photo_min_interval",
        ):
            value = getattr(self, name)
            check(value is None or value >= 0, f"{name}: must be >= 0, got {value}")
        check(
            self.altitude_min is None or self.altitude_min < self.altitude_max,
            f"altitude_min: must be < altitude_max ({self.altitude_max}), got {self.altitude_min}",
        )
        for name in ("gimbal_pitch_min", "gimbal_pitch_max"):
            value = getattr(self, name)
            check(
                value is None or abs(value) <= math.pi / 2 + 1e-12, f"{name}: must be in [-pi/2, pi/2] rad, got {value}"
            )
        if self.gimbal_pitch_min is not None and self.gimbal_pitch_max is not None:
            check(self.gimbal_pitch_min < self.gimbal_pitch_max, "gimbal_pitch_min: must be < gimbal_pitch_max")
        if self.geofence is not None:
            check(len(self.geofence) >= 3, f"geofence: needs at least 3 vertices, got {len(self.geofence)}")

    def resolved(self, vehicle: dict | None = None, perception: dict | None = None) -> "ResolvedMissionConfig":
        """A copy with the ``None`` vehicle limits taken from ``vehicle`` (a scenario's
        ``vehicle`` section) or the :class:`planner.scenario.VehicleLimits` defaults, and the
        pixel angle from ``perception`` (the scenario's section)."""

        limits = config_from_dict(VehicleLimits, dict(vehicle or {}), "vehicle")
        out = dataclasses.replace(self)
        if out.pixel_angle is None:
            out.pixel_angle = camera_pixel_angle(perception)
        for name in ("v_max", "a_max", "j_max", "omega_max", "min_clearance", "min_separation"):
            if getattr(out, name) is None:
                setattr(out, name, float(getattr(limits, name)))
        for name in ("gimbal_pitch_min", "gimbal_pitch_max"):
            if getattr(out, name) is None:
                setattr(out, name, math.radians(float(getattr(limits, name + "_deg"))))
        check(
            float(out.gimbal_pitch_min or 0.0) < float(out.gimbal_pitch_max or 0.0),
            f"mission.gimbal_pitch_min: must be < gimbal_pitch_max ({out.gimbal_pitch_max} rad), "
            f"got {out.gimbal_pitch_min}",
        )
        if out.speed_max is None:
            out.speed_max = out.v_max
        if out.altitude_min is None:
            out.altitude_min = float(limits.min_agl)
        return cast("ResolvedMissionConfig", out)


if TYPE_CHECKING:

    class ResolvedMissionConfig(MissionConfig):
        """A :class:`MissionConfig` after :meth:`MissionConfig.resolved`: the vehicle limits
        are numbers (for the type checker; at run time it is the same class)."""

        v_max: float
        a_max: float
        j_max: float
        omega_max: float
        min_clearance: float
        min_separation: float
        gimbal_pitch_min: float
        gimbal_pitch_max: float
        speed_max: float
        altitude_min: float
        pixel_angle: float

else:
    ResolvedMissionConfig = MissionConfig


def mission_config_for(scenario: dict | None, overrides: dict | MissionConfig | None = None) -> ResolvedMissionConfig:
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
    return cfg.resolved((scenario or {}).get("vehicle"), (scenario or {}).get("perception"))


def camera_pixel_angle(perception: dict | None) -> float:
    """Angle (rad) of one pixel at the image centre of the scenario's camera (``perception``
    section): ``2 tan(hfov / 2) / image_width``; the camera defaults
    (:class:`planner.perception.camera.CameraConfig`) when the model is another one."""
    # Lazy import: planner.perception pulls in the perception models, which the mission
    # configuration does not otherwise need.
    from planner.perception.camera import CameraConfig

    fields = {f.name for f in dataclasses.fields(CameraConfig)}
    section = dict(perception or {})
    given = {k: v for k, v in section.items() if k in fields} if section.get("model") == "camera" else {}
    camera = config_from_dict(CameraConfig, given, "perception")
    return 2.0 * math.tan(math.radians(camera.hfov_deg) / 2) / camera.image_width_px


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
    max_hold: float | None = None
    """Longest wait (s) the format can express at an airborne waypoint (Litchi: its stay actions)."""
    photo_stop: bool = False
    """The format takes a photo only with the aircraft stopped at the waypoint (Litchi: actions
    run at a waypoint the aircraft stops at): missions for it stop at every photo."""
