"""QGroundControl ``.plan`` (JSON) missions, one sortie per file.

Layout, as QGroundControl's plan loader expects it::

    {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
     "mission": {"version": 2, "firmwareType": 12 | 3, "vehicleType": 2,
                 "cruiseSpeed": .., "hoverSpeed": .., "plannedHomePosition": [lat, lon, alt],
                 "items": [SimpleItem, ...]},
     "geoFence": {"version": 2, "circles": [], "polygons": [...]},
     "rallyPoints": {"version": 2, "points": []}}

Each SimpleItem has ``autoContinue``, ``command``, ``doJumpId`` (1, 2, ...), ``frame`` and
exactly seven ``params``; NaN ("no change") is written as JSON ``null``. NAV items carry
``AltitudeMode`` (1 = relative to home), ``Altitude`` and ``AMSLAltAboveTerrain`` (null)
together. Items are described in :mod:`planner.export._mavlink`.

Altitude semantics: item altitudes are relative to home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``);
``plannedHomePosition`` carries the home's absolute altitude, which is the ``--home``
altitude of the local origin shifted by the home's local height (the same datum as the
``--home`` value: AMSL if that was AMSL, ellipsoidal if it was ellipsoidal). The optional
geofence polygon becomes an inclusion polygon; its ceiling is not part of the .plan format
(set ``GF_MAX_VER_DIST`` / ``FENCE_ALT_MAX`` on the vehicle).
"""

from __future__ import annotations

import json
import math

import numpy as np

from planner.export import _mavlink
from planner.export._mavlink import held_settings, item_count, limits  # noqa: F401 (format interface)
from planner.mission import Mission, ResolvedMissionConfig

EXTENSION = "plan"
PER_SORTIE = True


def _null_nan(x: float):
    x = float(x)
    return None if math.isnan(x) else x


def render(sortie: Mission, geo, *, firmware: str, config: ResolvedMissionConfig) -> bytes:
    """The ``.plan`` file of one sortie; ``geo`` is a :class:`planner.export.GeoReference`."""
    lat, lon, rel, home = geo.relative(sortie)
    items = _mavlink.mission_items(sortie, lat, lon, rel, firmware=firmware, config=config)
    out_items = []
    for seq, item in enumerate(items, start=1):
        entry = {
            "autoContinue": True,
            "command": int(item.command),
            "doJumpId": seq,
            "frame": int(item.frame),
            "params": [_null_nan(v) for v in item.params],
            "type": "SimpleItem",
        }
        if item.frame == _mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            entry["AltitudeMode"] = 1
            entry["Altitude"] = float(item.params[6])
            entry["AMSLAltAboveTerrain"] = None
        out_items.append(entry)
    speed = float(np.max(sortie.speed)) if len(sortie.speed) else 1.0
    polygons = []
    if config.geofence is not None:
        fence = np.asarray(config.geofence, dtype=np.float64)
        flat, flon, _ = geo.geodetic(np.column_stack([fence, np.zeros(len(fence))]))
        polygons.append(
            {"inclusion": True, "polygon": [[float(a), float(b)] for a, b in zip(flat, flon)], "version": 1}
        )
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": _mavlink.MAV_AUTOPILOT[firmware],
            "vehicleType": _mavlink.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": speed,
            "hoverSpeed": speed,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [float(home[0]), float(home[1]), float(home[2])],
            "items": out_items,
        },
        "geoFence": {"circles": [], "polygons": polygons, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }
    return (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode("utf-8")
