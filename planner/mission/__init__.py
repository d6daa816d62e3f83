"""From dense simulated samples to flyable, validated missions.

A planner produces dense samples per UAV (:class:`planner.scenario.AgentTrajectory`: time,
position, unit camera axis, mode, whether the camera contributes coverage). An autopilot
needs a short list of waypoints with heading, gimbal pitch, speed and photo triggers,
wrapped in a complete flight: take-off from home, a safe transit, the inspection, a safe
return and a landing, split into sorties that each fit in one battery. This module does
that and refuses to hand out anything unsafe. Modules, by responsibility:

- :mod:`.config` -- :class:`MissionConfig`, :class:`FormatLimits`, :class:`MissionError`, waypoint kinds;
- :mod:`.model` -- :class:`Mission` (waypoints, times, the flown motion);
- :mod:`.angles` -- heading / gimbal pitch conventions;
- :mod:`.thinning`, :mod:`.timing`, :mod:`.transit`, :mod:`.sorties`, :mod:`.fleet`, :mod:`.build`,
  :mod:`.validation`, :mod:`.summary` -- the steps below.

Steps:

- :func:`thin_samples` -- keep the fewest samples such that the straight legs between them
  stay within a position tolerance of every dropped sample and the linearly interpolated
  camera axis within a direction tolerance (Douglas-Peucker on the combined error,
  processed level by level so that each level is one vectorised pass), never shortening
  the clearance to the structure;
- :func:`smooth_directions` -- a short moving average of the camera axes first, so that
  turn-rate chatter of the simulated controllers does not become one waypoint per step;
- :func:`time_parametrise` -- arrival times under the speed, acceleration, jerk and yaw-rate
  limits (jerk-limited speed profile per leg, :mod:`planner.mission.profile`; junction
  speeds limited by the turn angle, never slower than ``speed_min``: a long turn finishes
  hovering at the waypoint);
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

from planner.mission.angles import camera_heading, compass_heading_deg, gimbal_pitch
from planner.mission.build import build_missions
from planner.mission.config import (
    HOME,
    INSPECT,
    LAND,
    RETURN,
    TAKEOFF,
    TRANSIT,
    WAYPOINT_KINDS,
    FormatLimits,
    MissionConfig,
    MissionError,
    ResolvedMissionConfig,
    mission_config_for,
)
from planner.mission.model import Mission
from planner.mission.thinning import select_photos, smooth_directions, thin_samples
from planner.mission.timing import time_parametrise
from planner.mission.transit import separated_homes
from planner.mission.validation import validate_missions

__all__ = [
    "MissionError",
    "MissionConfig",
    "ResolvedMissionConfig",
    "FormatLimits",
    "Mission",
    "WAYPOINT_KINDS",
    "HOME",
    "TAKEOFF",
    "TRANSIT",
    "INSPECT",
    "RETURN",
    "LAND",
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
    "separated_homes",
]
