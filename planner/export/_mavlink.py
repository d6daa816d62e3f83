"""MAVLink mission items of one sortie, shared by the ``.plan`` and ``.waypoints`` writers.

Item order for waypoint ``k`` (commands placed before a NAV item run when the previous
NAV item is reached, i.e. during the leg, so the camera is ready on arrival):

1. ``DO_CHANGE_SPEED`` (178) when the leg's cruise speed changes;
2. ArduPilot only: ``CONDITION_YAW`` (115) to the camera heading when it changes (ArduCopter
   ignores the yaw of NAV_WAYPOINT; set ``WP_YAW_BEHAVIOR = 0`` so that it keeps the commanded
   yaw);
3. gimbal pitch when it changes: ``DO_GIMBAL_MANAGER_PITCHYAW`` (1000) for PX4 (gimbal
   protocol v2, ``MNT_MODE_IN`` set accordingly), ``DO_MOUNT_CONTROL`` (205, MAVLink
   targeting) for ArduPilot;
4. ``NAV_WAYPOINT`` (16): param 1 hold (s; 0: the vehicle passes the waypoint without
   stopping, a multicopter stops only for a hold or a sharp turn), param 2 acceptance radius
   (m; PX4: the waypoint counts as reached inside this sphere, and the commands after it run
   then; ArduCopter uses ``WPNAV_RADIUS`` instead), param 3 pass radius 0 (through the point;
   fixed-wing only), param 4 yaw (PX4; ArduCopter ignores it, hence ``CONDITION_YAW``);
5. ``IMAGE_START_CAPTURE`` (2000, one image) at photo waypoints. A photo the mission passes in
   flight is taken when the waypoint is reached (up to the acceptance radius before it) while
   the vehicle flies the arriving leg at its ``DO_CHANGE_SPEED`` speed, which the timing keeps
   within the photo's blur speed (:mod:`planner.mission.blur`): wherever on that leg the camera
   fires, the speed is within the bound (a trigger latency of ``tau`` s adds at most
   ``a_max tau`` once the next leg's speed change has run).

Speeds, headings and pitches change rarely by construction: the mission holds the gimbal
pitch and the heading within ``gimbal_pitch_tolerance`` / ``heading_tolerance`` of the photos'
planned ones and flies runs of legs within ``speed_step`` of each other at the run's slowest
(:func:`planner.mission.angles.held_pitch`, :func:`planner.mission.timing.held_speeds`), so the
items here follow the mission's axes and speeds exactly and are emitted only where those move
(:func:`item_count`, which the sortie split uses, counts these very items).

``DO_CHANGE_SPEED`` param 1 speed type 1 (ground speed), param 2 the speed (m/s), param 3
throttle -1 (no change): the cruise of the legs that follow, until the next change.

The sortie starts with ``NAV_TAKEOFF`` (22) straight above home and ends with ``NAV_LAND``
(21) at home after the validated return legs (not RTL: RTL would fly a path of the
autopilot's choosing that nobody checked against the structure).

Positions use ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` (3): altitude relative to the home (arming)
position, computed as the difference of the WGS84 heights of the point and of home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.mission import HOME, LAND, TAKEOFF, FormatLimits, Mission, ResolvedMissionConfig, compass_heading_deg
from planner.scenario import ScenarioError

MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3

NAV_WAYPOINT = 16
NAV_LAND = 21
NAV_TAKEOFF = 22
CONDITION_YAW = 115
DO_CHANGE_SPEED = 178
DO_MOUNT_CONTROL = 205
IMAGE_START_CAPTURE = 2000
DO_GIMBAL_MANAGER_PITCHYAW = 1000
NAV_COMMANDS = (NAV_WAYPOINT, NAV_LAND, NAV_TAKEOFF)
"""Commands with a position (params 5-7: latitude, longitude, altitude)."""

MAV_AUTOPILOT = {"px4": 12, "ardupilot": 3}
"""MAV_AUTOPILOT codes: PX4 = 12, ArduPilotMega = 3."""
MAV_TYPE_QUADROTOR = 2
MAV_MOUNT_MODE_MAVLINK_TARGETING = 2

FIRMWARE_LIMITS = {
    # PX4 navigation.h: NUM_MISSIONS_SUPPORTED = 500 on flight controllers since PX4 PR
    # #18827 (Dec 2021; 2000 before, 50 on memory-constrained boards).
    "px4": FormatLimits(name="PX4", max_items=500),
    # ArduPilot keeps missions in the board's parameter storage: about 700 commands on a
    # Pixhawk-class FRAM (ArduPilot issue #2391 "on pixhawk if I have more than 700
    # waypoints I might drop some"); boards with BRD_SD_MISSION can hold more. The home
    # position is stored as item 0 and counts.
    "ardupilot": FormatLimits(name="ArduPilot", max_items=700),
}


@dataclass
class Item:
    """One MAVLink mission item (``params``: the seven MISSION_ITEM params, x/y/z last)."""

    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]


def check_firmware(firmware: str) -> str:
    if firmware not in MAV_AUTOPILOT:
        raise ScenarioError(f"firmware: must be one of {sorted(MAV_AUTOPILOT)}, got {firmware!r}")
    return firmware


def mission_items(
    sortie: Mission,
    lat: np.ndarray,
    lon: np.ndarray,
    rel_alt: np.ndarray,
    *,
    firmware: str,
    config: ResolvedMissionConfig,
) -> list[Item]:
    """Items of one sortie. ``lat, lon: (W,)`` degrees and ``rel_alt: (W,)`` m above home
    of the sortie's waypoints."""
    check_firmware(firmware)
    px4 = firmware == "px4"
    heading = compass_heading_deg(sortie.heading)
    pitch = np.degrees(sortie.pitch)
    yaw_rate = math.degrees(config.yaw_rate_max)
    items: list[Item] = []
    speed_now = None
    yaw_now = None
    pitch_now = None
    nan = float("nan")
    for k in range(len(sortie)):
        kind = int(sortie.kind[k])
        if kind == HOME:
            continue
        if kind == TAKEOFF:
            items.append(
                Item(
                    NAV_TAKEOFF,
                    MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    (0.0, 0.0, 0.0, nan if px4 else 0.0, lat[k], lon[k], rel_alt[k]),
                )
            )
            continue
        if kind == LAND:
            items.append(
                Item(NAV_LAND, MAV_FRAME_GLOBAL_RELATIVE_ALT, (0.0, 0.0, 0.0, nan if px4 else 0.0, lat[k], lon[k], 0.0))
            )
            continue
        speed = float(max(sortie.speed[k], 0.1))
        # A slower leg is always commanded (a photo's blur speed is an upper bound); a faster one
        # only from 0.05 m/s up (flying a little slower than planned is safe, and saves items).
        if speed_now is None or speed < speed_now - 1e-3 or speed > speed_now + 0.05:
            items.append(Item(DO_CHANGE_SPEED, MAV_FRAME_MISSION, (1.0, speed, -1.0, 0.0, 0.0, 0.0, 0.0)))
            speed_now = speed
        if not px4 and (yaw_now is None or abs(((heading[k] - yaw_now) + 180) % 360 - 180) > 0.1):
            items.append(Item(CONDITION_YAW, MAV_FRAME_MISSION, (float(heading[k]), yaw_rate, 0.0, 0.0, 0.0, 0.0, 0.0)))
            yaw_now = heading[k]
        if pitch_now is None or abs(pitch[k] - pitch_now) > 0.1:
            if px4:
                items.append(
                    Item(DO_GIMBAL_MANAGER_PITCHYAW, MAV_FRAME_MISSION, (float(pitch[k]), 0.0, nan, nan, 0.0, 0.0, 0.0))
                )
            else:
                items.append(
                    Item(
                        DO_MOUNT_CONTROL,
                        MAV_FRAME_MISSION,
                        (float(pitch[k]), 0.0, 0.0, 0.0, 0.0, 0.0, float(MAV_MOUNT_MODE_MAVLINK_TARGETING)),
                    )
                )
            pitch_now = pitch[k]
        items.append(
            Item(
                NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                (
                    float(sortie.hold[k]),
                    config.acceptance_radius,
                    0.0,
                    float(heading[k]) if px4 else 0.0,
                    lat[k],
                    lon[k],
                    rel_alt[k],
                ),
            )
        )
        if sortie.photo[k]:
            items.append(Item(IMAGE_START_CAPTURE, MAV_FRAME_MISSION, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)))
    return items


HELD = ("gimbal_pitch_tolerance", "speed_step", "heading_tolerance")
"""Mission settings that hold a value within a tolerance to save items (see the module doc)."""


def held_settings(firmware: str) -> tuple[str, ...]:
    """Which of :data:`HELD` save items for ``firmware``: the pitch and the speed for both, the
    heading for ArduPilot only (PX4 carries the yaw in the waypoint itself, no item to save)."""
    return HELD if check_firmware(firmware) == "ardupilot" else HELD[:2]


def limits(firmware: str) -> FormatLimits:
    """The firmware's mission limits (:data:`FIRMWARE_LIMITS`)."""
    return FIRMWARE_LIMITS[check_firmware(firmware)]


def item_count(sortie: Mission, *, firmware: str, config: ResolvedMissionConfig) -> int:
    """Number of items the autopilot stores for ``sortie`` (ArduPilot also stores home)."""
    zeros = np.zeros(len(sortie))
    n = len(mission_items(sortie, zeros, zeros, zeros, firmware=firmware, config=config))
    return n + (1 if firmware == "ardupilot" else 0)
