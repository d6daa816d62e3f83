"""DJI WPML ``.kmz`` waypoint missions (DJI Pilot 2, FlightHub 2, Cloud API), one per sortie.

A KMZ is a zip holding ``wpmz/template.kml`` (the editable template) and
``wpmz/waylines.wpml`` (what the aircraft executes), both KML documents with the
``wpml`` namespace (WPML 1.0.2):

- ``wpml:missionConfig``: ``flyToWaylineMode`` safely, ``finishAction`` noAction (the last
  waypoints are the validated return above home; the pilot or the dock lands), RC-lost
  action go home, ``takeOffSecurityHeight`` (= ``MissionConfig.takeoff_altitude``, within
  DJI's [1.2, 1500] m), ``globalTransitionalSpeed``, ``droneInfo`` / ``payloadInfo`` from
  ``MissionConfig.dji_drone`` / ``dji_payload`` (:data:`DRONES`, :data:`PAYLOADS`: the
  ``type``/``sub_type`` enumeration of DJI's Cloud API product-support page; default the
  Mavic 3 Enterprise, ``77``/``0`` with its camera ``66``);
- one ``Placemark`` per airborne waypoint (take-off point above home ... return above home):
  ``Point/coordinates`` "lon,lat", ``wpml:index``, height relative to the take-off point
  (``executeHeight`` / ``height``, ``heightMode`` relativeToStartPoint), ``waypointSpeed``,
  ``waypointHeadingParam`` (mode smoothTransition, ``waypointHeadingAngle`` in [-180, 180],
  0 = north, clockwise), ``waypointTurnParam`` (``toPointAndStopWithDiscontinuityCurvature``:
  straight to the point and stop there, where the mission stops or waits;
  ``toPointAndPassWithContinuityCurvature`` with ``useStraightLine`` 1: straight legs, the point
  passed without stopping -- photo waypoints too, at the blur speed the leg arriving there is
  commanded at), and an ``actionGroup`` triggered on arrival with ``gimbalRotate`` (absolute pitch)
  when the pitch changes, ``hover`` when the mission holds, and ``takePhoto`` at photo
  waypoints. In ``template.kml`` every placemark also carries what DJI Pilot 2's own files
  do: ``isRisky``, ``useGlobalHeight`` / ``useGlobalSpeed`` / ``useGlobalHeadingParam`` /
  ``useGlobalTurnParam`` (all 0: the per-point values rule) and ``gimbalPitchAngle`` (the
  Folder's ``gimbalPitchMode`` is ``usePointSetting``), so that the template opens in Pilot 2
  with the planned speed, heading, turn and pitch at every point.

Limits: WPML waypoint indices are ``[0, 65535]``; waypoint speeds at most 15 m/s
(``autoFlightSpeed`` range of the Cloud API), heights relative to the take-off point in
[-200, 1500] m.
"""

from __future__ import annotations

from xml.sax.saxutils import escape

import numpy as np

from planner.export.formats import zip_bytes
from planner.mission import FormatLimits, Mission, ResolvedMissionConfig, compass_heading_deg
from planner.scenario import ScenarioError

EXTENSION = "kmz"
PER_SORTIE = True
WPML_NS = "http://www.dji.com/wpmz/1.0.2"
KML_NS = "http://www.opengis.net/kml/2.2"
ENTRIES = ("wpmz/template.kml", "wpmz/waylines.wpml")
DRONES: dict[str, tuple[int, int, tuple[str, ...]]] = {
    # name: (droneEnumValue, droneSubEnumValue, payloads it carries; the first is the default)
    "M300": (60, 0, ("H20", "H20T", "H20N", "H30", "H30T", "P1", "L1")),
    "M350": (89, 0, ("H20", "H20T", "H20N", "H30", "H30T", "P1", "L1")),
    "M30": (67, 0, ("M30_CAMERA",)),
    "M30T": (67, 1, ("M30T_CAMERA",)),
    "M3E": (77, 0, ("M3E_CAMERA",)),
    "M3T": (77, 1, ("M3T_CAMERA",)),
    "M3M": (77, 2, ("M3M_CAMERA",)),
    "M3D": (91, 0, ("M3D_CAMERA",)),
    "M3TD": (91, 1, ("M3TD_CAMERA",)),
    "M4E": (99, 0, ("M4E_CAMERA",)),
    "M4T": (99, 1, ("M4T_CAMERA",)),
    "M4D": (100, 0, ("M4D_CAMERA",)),
    "M4TD": (100, 1, ("M4TD_CAMERA",)),
}
"""Aircraft of DJI's WPML (``wpml:droneInfo``): Cloud API product support, aircraft ``type`` /
``sub_type``; the integrated-camera aircraft carry only their own camera."""
PAYLOADS: dict[str, int] = {
    "H20": 42,
    "H20T": 43,
    "H20N": 61,
    "H30": 82,
    "H30T": 83,
    "P1": 50,
    "L1": 90742,
    "M30_CAMERA": 52,
    "M30T_CAMERA": 53,
    "M3E_CAMERA": 66,
    "M3T_CAMERA": 67,
    "M3M_CAMERA": 68,
    "M3D_CAMERA": 80,
    "M3TD_CAMERA": 81,
    "M4E_CAMERA": 88,
    "M4T_CAMERA": 89,
    "M4D_CAMERA": 98,
    "M4TD_CAMERA": 99,
}
"""Payloads (``wpml:payloadEnumValue``): Cloud API product support, camera ``type``."""


def aircraft(config: ResolvedMissionConfig) -> tuple[int, int, int]:
    """``(droneEnumValue, droneSubEnumValue, payloadEnumValue)`` of ``config.dji_drone`` /
    ``dji_payload`` (ScenarioError naming the known values when unknown or not carried)."""

    name = getattr(config, "dji_drone", "M3E")
    if name not in DRONES:
        raise ScenarioError(f"mission.dji_drone: unknown aircraft {name!r} (known: {', '.join(DRONES)})")
    drone, sub, carried = DRONES[name]
    payload = getattr(config, "dji_payload", None) or carried[0]
    if payload not in carried:
        raise ScenarioError(
            f"mission.dji_payload: the {name} does not carry {payload!r} (it carries: {', '.join(carried)})"
        )
    return drone, sub, PAYLOADS[payload]


def check_config(config: ResolvedMissionConfig) -> None:
    """Refuse an unknown aircraft/payload before any mission is built."""
    aircraft(config)


LIMITS = FormatLimits(name="DJI WPML", max_items=65536, max_speed=15.0, altitude_range=(-200.0, 1500.0))


def limits(firmware: str) -> FormatLimits:
    return LIMITS


def item_count(sortie: Mission, *, firmware: str, config: ResolvedMissionConfig) -> int:
    return len(sortie.flown_waypoints())


def _f(x: float, decimals: int = 3) -> str:
    """Fixed-point text without trailing zeros ("2.5", "0", "-12.25")."""
    out = f"{float(x):.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if out in ("", "-0") else out


def _heading180(deg: np.ndarray) -> np.ndarray:
    """Compass degrees [0, 360) -> DJI's [-180, 180)."""
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def _mission_config(config: ResolvedMissionConfig, speed: float) -> str:
    drone, sub, payload = aircraft(config)
    return f"""
    <wpml:missionConfig>
      <wpml:flyToWaylineMode>safely</wpml:flyToWaylineMode>
      <wpml:finishAction>noAction</wpml:finishAction>
      <wpml:exitOnRCLost>executeLostAction</wpml:exitOnRCLost>
      <wpml:executeRCLostAction>goBack</wpml:executeRCLostAction>
      <wpml:takeOffSecurityHeight>{_f(min(max(config.takeoff_altitude, 1.2), 1500.0))}</wpml:takeOffSecurityHeight>
      <wpml:globalTransitionalSpeed>{_f(speed)}</wpml:globalTransitionalSpeed>
      <wpml:droneInfo>
        <wpml:droneEnumValue>{drone}</wpml:droneEnumValue>
        <wpml:droneSubEnumValue>{sub}</wpml:droneSubEnumValue>
      </wpml:droneInfo>
      <wpml:payloadInfo>
        <wpml:payloadEnumValue>{payload}</wpml:payloadEnumValue>
        <wpml:payloadPositionIndex>0</wpml:payloadPositionIndex>
      </wpml:payloadInfo>
    </wpml:missionConfig>"""


def _actions(k: int, index: int, pitch_deg: float | None, hold_s: float, photo: bool) -> str:
    actions = []
    if pitch_deg is not None:
        actions.append(
            (
                "gimbalRotate",
                f"""
            <wpml:gimbalHeadingYawBase>aircraft</wpml:gimbalHeadingYawBase>
            <wpml:gimbalRotateMode>absoluteAngle</wpml:gimbalRotateMode>
            <wpml:gimbalPitchRotateEnable>1</wpml:gimbalPitchRotateEnable>
            <wpml:gimbalPitchRotateAngle>{_f(pitch_deg, 2)}</wpml:gimbalPitchRotateAngle>
            <wpml:gimbalRollRotateEnable>0</wpml:gimbalRollRotateEnable>
            <wpml:gimbalRollRotateAngle>0</wpml:gimbalRollRotateAngle>
            <wpml:gimbalYawRotateEnable>0</wpml:gimbalYawRotateEnable>
            <wpml:gimbalYawRotateAngle>0</wpml:gimbalYawRotateAngle>
            <wpml:gimbalRotateTimeEnable>0</wpml:gimbalRotateTimeEnable>
            <wpml:gimbalRotateTime>0</wpml:gimbalRotateTime>
            <wpml:payloadPositionIndex>0</wpml:payloadPositionIndex>""",
            )
        )
    if hold_s > 0:
        actions.append(
            (
                "hover",
                f"""
            <wpml:hoverTime>{_f(hold_s, 1)}</wpml:hoverTime>""",
            )
        )
    if photo:
        actions.append(
            (
                "takePhoto",
                """
            <wpml:payloadPositionIndex>0</wpml:payloadPositionIndex>
            <wpml:useGlobalPayloadLensIndex>1</wpml:useGlobalPayloadLensIndex>""",
            )
        )
    if not actions:
        return ""
    body = "".join(
        f"""
          <wpml:action>
            <wpml:actionId>{a}</wpml:actionId>
            <wpml:actionActuatorFunc>{func}</wpml:actionActuatorFunc>
            <wpml:actionActuatorFuncParam>{params}
            </wpml:actionActuatorFuncParam>
          </wpml:action>"""
        for a, (func, params) in enumerate(actions)
    )
    return f"""
        <wpml:actionGroup>
          <wpml:actionGroupId>{k}</wpml:actionGroupId>
          <wpml:actionGroupStartIndex>{index}</wpml:actionGroupStartIndex>
          <wpml:actionGroupEndIndex>{index}</wpml:actionGroupEndIndex>
          <wpml:actionGroupMode>sequence</wpml:actionGroupMode>
          <wpml:actionTrigger>
            <wpml:actionTriggerType>reachPoint</wpml:actionTriggerType>
          </wpml:actionTrigger>{body}
        </wpml:actionGroup>"""


def _placemarks(sortie: Mission, lat, lon, rel, *, template: bool, config: ResolvedMissionConfig) -> str:
    idx = sortie.flown_waypoints()
    heading = _heading180(compass_heading_deg(sortie.heading))
    pitch = np.degrees(sortie.pitch)
    out = []
    pitch_now = None
    groups = 0
    for index, k in enumerate(idx):
        # Speed of the leg that leaves this waypoint (DJI's waypointSpeed governs the next leg).
        nxt = idx[index + 1] if index + 1 < len(idx) else k
        speed = float(np.clip(sortie.speed[nxt] if nxt != k else sortie.speed[k], 0.1, LIMITS.max_speed))
        # Stop where the mission stops or waits (hover needs a stop); a photo passed in flight is
        # taken on reaching the point (reachPoint trigger) at the arriving leg's waypointSpeed,
        # which the timing keeps within the photo's blur speed.
        stop = bool(sortie.hold[k] > 0 or sortie.v_junction[k] <= 1e-6)
        turn = "toPointAndStopWithDiscontinuityCurvature" if stop else "toPointAndPassWithContinuityCurvature"
        new_pitch = None if pitch_now is not None and abs(pitch[k] - pitch_now) <= 0.1 else float(pitch[k])
        if new_pitch is not None:
            pitch_now = new_pitch
        actions = _actions(groups, index, new_pitch, float(sortie.hold[k]), bool(sortie.photo[k]))
        groups += bool(actions)
        height = (
            f"<wpml:height>{_f(rel[k])}</wpml:height>\n        <wpml:ellipsoidHeight>{_f(rel[k])}"
            f"</wpml:ellipsoidHeight>\n        <wpml:useGlobalHeight>0</wpml:useGlobalHeight>"
            if template
            else f"<wpml:executeHeight>{_f(rel[k])}</wpml:executeHeight>"
        )
        # Template-only per-point switches (DJI Pilot 2 writes them): the point's own values rule.
        own = lambda name: f"\n        <wpml:useGlobal{name}>0</wpml:useGlobal{name}>" if template else ""  # noqa: E731
        risky = "\n        <wpml:isRisky>0</wpml:isRisky>" if template else ""
        gimbal = f"\n        <wpml:gimbalPitchAngle>{_f(pitch[k], 2)}</wpml:gimbalPitchAngle>" if template else ""
        out.append(f"""
      <Placemark>
        <Point>
          <coordinates>{lon[k]:.10f},{lat[k]:.10f}</coordinates>
        </Point>
        <wpml:index>{index}</wpml:index>{risky}
        {height}{own("Speed")}
        <wpml:waypointSpeed>{_f(speed)}</wpml:waypointSpeed>{own("HeadingParam")}
        <wpml:waypointHeadingParam>
          <wpml:waypointHeadingMode>smoothTransition</wpml:waypointHeadingMode>
          <wpml:waypointHeadingAngle>{_f(heading[k], 2)}</wpml:waypointHeadingAngle>
          <wpml:waypointPoiPoint>0.000000,0.000000,0.000000</wpml:waypointPoiPoint>
          <wpml:waypointHeadingPathMode>followBadArc</wpml:waypointHeadingPathMode>
        </wpml:waypointHeadingParam>{own("TurnParam")}
        <wpml:waypointTurnParam>
          <wpml:waypointTurnMode>{turn}</wpml:waypointTurnMode>
          <wpml:waypointTurnDampingDist>0</wpml:waypointTurnDampingDist>
        </wpml:waypointTurnParam>
        <wpml:useStraightLine>1</wpml:useStraightLine>{gimbal}{actions}
      </Placemark>""")
    return "".join(out)


def render(sortie: Mission, geo, *, firmware: str, config: ResolvedMissionConfig) -> bytes:
    """The ``.kmz`` bytes of one sortie (deterministic: fixed zip timestamps)."""
    lat, lon, rel, _ = geo.relative(sortie)
    idx = sortie.flown_waypoints()
    speed = float(np.clip(np.max(sortie.speed) if len(sortie.speed) else 1.0, 1.0, LIMITS.max_speed))
    head = f'<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="{KML_NS}" xmlns:wpml="{WPML_NS}">\n  <Document>'
    coordinate = """
      <wpml:waylineCoordinateSysParam>
        <wpml:coordinateMode>WGS84</wpml:coordinateMode>
        <wpml:heightMode>relativeToStartPoint</wpml:heightMode>
      </wpml:waylineCoordinateSysParam>"""
    template = f"""{head}
    <wpml:author>{escape("inspection-planner")}</wpml:author>
    <wpml:createTime>0</wpml:createTime>
    <wpml:updateTime>0</wpml:updateTime>{_mission_config(config, speed)}
    <Folder>
      <wpml:templateType>waypoint</wpml:templateType>
      <wpml:templateId>0</wpml:templateId>{coordinate}
      <wpml:autoFlightSpeed>{_f(speed)}</wpml:autoFlightSpeed>
      <wpml:globalHeight>{_f(config.takeoff_altitude)}</wpml:globalHeight>
      <wpml:caliFlightEnable>0</wpml:caliFlightEnable>
      <wpml:gimbalPitchMode>usePointSetting</wpml:gimbalPitchMode>
      <wpml:globalWaypointHeadingParam>
        <wpml:waypointHeadingMode>smoothTransition</wpml:waypointHeadingMode>
        <wpml:waypointHeadingAngle>0</wpml:waypointHeadingAngle>
        <wpml:waypointPoiPoint>0.000000,0.000000,0.000000</wpml:waypointPoiPoint>
        <wpml:waypointHeadingPathMode>followBadArc</wpml:waypointHeadingPathMode>
      </wpml:globalWaypointHeadingParam>
      <wpml:globalWaypointTurnMode>toPointAndStopWithDiscontinuityCurvature</wpml:globalWaypointTurnMode>
      <wpml:globalUseStraightLine>1</wpml:globalUseStraightLine>{_placemarks(sortie, lat, lon, rel, template=True, config=config)}
    </Folder>
  </Document>
</kml>
"""
    first, last = (idx[0], idx[-1]) if len(idx) else (0, 0)
    distance = float(np.sum(sortie.leg_length[first + 1 : last + 1]))
    duration = float(sortie.t[last] - sortie.t[first]) if len(idx) else 0.0
    waylines = f"""{head}{_mission_config(config, speed)}
    <Folder>
      <wpml:templateId>0</wpml:templateId>
      <wpml:executeHeightMode>relativeToStartPoint</wpml:executeHeightMode>
      <wpml:waylineId>0</wpml:waylineId>
      <wpml:distance>{_f(distance, 1)}</wpml:distance>
      <wpml:duration>{_f(duration, 1)}</wpml:duration>
      <wpml:autoFlightSpeed>{_f(speed)}</wpml:autoFlightSpeed>{_placemarks(sortie, lat, lon, rel, template=False, config=config)}
    </Folder>
  </Document>
</kml>
"""
    return zip_bytes(dict(zip(ENTRIES, (template.encode("utf-8"), waylines.encode("utf-8")))))
