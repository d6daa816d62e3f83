"""A strict checker of QGroundControl ``.plan`` files, encoding what QGC's plan loader
(``MissionController::load``, ``SimpleMissionItem::load``, ``GeoFenceController`` /
``RallyPointController``) requires, plus the rules this project promises on top.

:func:`check_plan` takes the raw text (so that a bare ``NaN`` is caught: Python's json
would read it, QGC's Qt JSON parser would not) and raises ``AssertionError`` naming the
first violation.
"""

from __future__ import annotations

import json
import math

NAV_COMMANDS = {16, 21, 22}
"""Commands with a position (param 5-7 = lat, lon, alt)."""
ALTITUDE_KEYS = ("AltitudeMode", "Altitude", "AMSLAltAboveTerrain")
SIMPLE_ITEM_KEYS = {"autoContinue", "command", "doJumpId", "frame", "params", "type"} | set(ALTITUDE_KEYS)


def _reject_constant(name):
    raise AssertionError(f"bare {name} in the JSON (QGC cannot parse it; write null)")


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_plan(text: str | bytes) -> dict:
    """Check a ``.plan`` document; return the parsed dict."""
    if isinstance(text, bytes):
        text = text.decode("utf-8")
    doc = json.loads(text, parse_constant=_reject_constant)
    assert isinstance(doc, dict), "top level must be an object"
    assert doc.get("fileType") == "Plan", f"fileType must be 'Plan', got {doc.get('fileType')!r}"
    assert doc.get("version") == 1, f"version must be 1, got {doc.get('version')!r}"
    assert isinstance(doc.get("groundStation"), str) and doc["groundStation"], "groundStation missing"
    for key in ("mission", "geoFence", "rallyPoints"):
        assert isinstance(doc.get(key), dict), f"{key} must be present (an object)"
    mission = doc["mission"]
    assert mission.get("version") == 2, f"mission.version must be 2, got {mission.get('version')!r}"
    for key in ("firmwareType", "vehicleType"):
        assert isinstance(mission.get(key), int) and not isinstance(mission.get(key), bool), f"mission.{key}: int"
    for key in ("cruiseSpeed", "hoverSpeed"):
        assert _number(mission.get(key)) and mission[key] > 0, f"mission.{key} must be a positive number"
    home = mission.get("plannedHomePosition")
    assert isinstance(home, list) and len(home) == 3 and all(_number(v) for v in home), (
        "mission.plannedHomePosition must be [lat, lon, alt]"
    )
    assert -90 <= home[0] <= 90 and -180 <= home[1] <= 180, "plannedHomePosition out of range"
    items = mission.get("items")
    assert isinstance(items, list) and items, "mission.items must be a non-empty list"
    for i, item in enumerate(items):
        where = f"mission.items[{i}]"
        assert isinstance(item, dict), f"{where}: must be an object"
        assert item.get("type") == "SimpleItem", f"{where}: type must be SimpleItem"
        extra = set(item) - SIMPLE_ITEM_KEYS
        assert not extra, f"{where}: unknown keys {sorted(extra)}"
        for key in ("autoContinue", "command", "frame", "params"):
            assert key in item, f"{where}: missing {key}"
        assert isinstance(item["autoContinue"], bool), f"{where}: autoContinue must be a bool"
        assert isinstance(item["command"], int) and isinstance(item["frame"], int), f"{where}: command/frame int"
        assert item.get("doJumpId") == i + 1, f"{where}: doJumpId must be {i + 1}"
        params = item["params"]
        assert isinstance(params, list) and len(params) == 7, f"{where}: exactly 7 params, got {params!r}"
        assert all(p is None or _number(p) for p in params), f"{where}: params must be numbers or null"
        present = [k in item for k in ALTITUDE_KEYS]
        assert all(present) or not any(present), f"{where}: {ALTITUDE_KEYS} together or not at all"
        if item["command"] in NAV_COMMANDS:
            assert all(present), f"{where}: a NAV item needs {ALTITUDE_KEYS}"
            assert item["AltitudeMode"] in (0, 1, 2, 3), f"{where}: bad AltitudeMode"
            assert _number(item["Altitude"]) and item["Altitude"] == params[6], f"{where}: Altitude != param 7"
            assert item["AMSLAltAboveTerrain"] is None or _number(item["AMSLAltAboveTerrain"])
            assert _number(params[4]) and _number(params[5]), f"{where}: NAV item without lat/lon"
            assert -90 <= params[4] <= 90 and -180 <= params[5] <= 180, f"{where}: lat/lon out of range"
    fence = doc["geoFence"]
    assert fence.get("version") == 2, "geoFence.version must be 2"
    assert isinstance(fence.get("circles"), list) and isinstance(fence.get("polygons"), list), (
        "geoFence needs circles and polygons lists"
    )
    for j, poly in enumerate(fence["polygons"]):
        assert isinstance(poly.get("inclusion"), bool) and poly.get("version") == 1, f"geoFence.polygons[{j}]"
        assert len(poly.get("polygon", [])) >= 3, f"geoFence.polygons[{j}]: at least 3 vertices"
    rally = doc["rallyPoints"]
    assert rally.get("version") == 2 and isinstance(rally.get("points"), list), "rallyPoints: version 2 + points"
    return doc
