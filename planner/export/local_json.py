"""Waypoints in the plan's local ENU frame as JSON, one document per UAV (all sorties).

No geo-referencing (``--home`` is not needed). Layout::

    {"format": "inspection-planner-mission", "version": 1, "uav": 0, "frame": "ENU",
     "units": {"length": "m", "time": "s", "angle": "deg"},
     "home": [x, y, z], "ground_z": z0, "a_max": a, "sorties": S,
     "flight_time_s": .., "path_length_m": ..,
     "waypoints": [{"index", "sortie", "kind", "x", "y", "z", "altitude", "nx", "ny", "nz",
                    "heading_deg", "pitch_deg", "t", "hold", "speed", "v_junction", "photo"}, ...]}

``kind`` is one of :data:`planner.mission.WAYPOINT_KINDS`; ``heading_deg`` the compass
heading (clockwise from north), ``pitch_deg`` the gimbal pitch (negative looking down),
``altitude`` the height above home; ``t`` arrival time (s from the first take-off), ``hold``
the wait after arrival, ``speed`` the cruise speed of the leg ending here. Numbers are
written with Python's shortest round-trip representation, so :func:`read` gives back the
mission bit for bit.
"""

from __future__ import annotations

import json
import math

import numpy as np

from planner.mission import (
    WAYPOINT_KINDS,
    FormatLimits,
    Mission,
    MissionConfig,
    ResolvedMissionConfig,
    compass_heading_deg,
)

EXTENSION = "json"
PER_SORTIE = False
FORMAT = "inspection-planner-mission"
COLUMNS = (
    "index",
    "sortie",
    "kind",
    "x",
    "y",
    "z",
    "altitude",
    "nx",
    "ny",
    "nz",
    "heading_deg",
    "pitch_deg",
    "t",
    "hold",
    "speed",
    "v_junction",
    "photo",
)
"""Per-waypoint fields (also the CSV columns, in this order)."""
LIMITS = FormatLimits(name="local JSON")


def limits(firmware: str) -> FormatLimits:
    return LIMITS


def item_count(sortie: Mission, *, firmware: str, config: ResolvedMissionConfig) -> int:
    return len(sortie)


def records(m: Mission) -> list[dict]:
    """One dict per waypoint with the :data:`COLUMNS` (Python floats, ints, bools, str)."""
    heading = compass_heading_deg(m.heading)
    pitch = np.degrees(m.pitch)
    alt = m.altitude
    return [
        {
            "index": k,
            "sortie": int(m.sortie[k]),
            "kind": WAYPOINT_KINDS[int(m.kind[k])],
            "x": float(m.p[k, 0]),
            "y": float(m.p[k, 1]),
            "z": float(m.p[k, 2]),
            "altitude": float(alt[k]),
            "nx": float(m.n[k, 0]),
            "ny": float(m.n[k, 1]),
            "nz": float(m.n[k, 2]),
            "heading_deg": float(heading[k]),
            "pitch_deg": float(pitch[k]),
            "t": float(m.t[k]),
            "hold": float(m.hold[k]),
            "speed": float(m.speed[k]),
            "v_junction": float(m.v_junction[k]),
            "photo": bool(m.photo[k]),
        }
        for k in range(len(m))
    ]


def from_records(
    rows: list[dict], *, uav: int, home, ground_z: float, a_max: float, j_max: float = math.inf
) -> Mission:
    """Inverse of :func:`records` (the derived columns are ignored)."""
    col = lambda name, dtype=np.float64: np.array([r[name] for r in rows], dtype=dtype)  # noqa: E731
    try:
        kind = np.array([WAYPOINT_KINDS.index(r["kind"]) for r in rows], dtype=int)
        return Mission(
            uav=int(uav),
            p=np.column_stack([col("x"), col("y"), col("z")]).reshape(-1, 3),
            n=np.column_stack([col("nx"), col("ny"), col("nz")]).reshape(-1, 3),
            kind=kind,
            sortie=col("sortie", int),
            photo=col("photo", bool),
            t=col("t"),
            hold=col("hold"),
            speed=col("speed"),
            v_junction=col("v_junction"),
            home=np.asarray(home, dtype=np.float64),
            ground_z=float(ground_z),
            a_max=float(a_max),
            j_max=float(j_max),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"not a mission waypoint table: {exc}") from None


def render(m: Mission, geo=None, *, firmware: str = "px4", config: MissionConfig | None = None) -> bytes:
    doc = {
        "format": FORMAT,
        "version": 1,
        "uav": int(m.uav),
        "frame": "ENU",
        "units": {"length": "m", "time": "s", "angle": "deg"},
        "home": [float(v) for v in m.home],
        "ground_z": float(m.ground_z),
        "a_max": float(m.a_max),
        **({"j_max": float(m.j_max)} if math.isfinite(m.j_max) else {}),
        "sorties": m.n_sorties,
        "flight_time_s": m.flight_time,
        "path_length_m": m.path_length,
        "waypoints": records(m),
    }
    return (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode("utf-8")


def read(content: bytes) -> Mission:
    """The :class:`Mission` of a document written by :func:`render`."""
    doc = json.loads(content)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"not an {FORMAT} document")
    return from_records(
        doc["waypoints"],
        uav=doc["uav"],
        home=doc["home"],
        ground_z=doc["ground_z"],
        a_max=doc["a_max"],
        j_max=doc.get("j_max", math.inf),
    )
