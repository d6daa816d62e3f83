"""Waypoints in the plan's local ENU frame as CSV, one file per UAV (all sorties).

Columns: :data:`planner.export.local_json.COLUMNS` (same meaning and units as the JSON
export), one row per waypoint, home rows included (``kind`` home / land, on the ground).
Floats use Python's shortest round-trip representation and ``photo`` is 0/1, so
:func:`read` restores the waypoint arrays exactly. Home is the first row; pass ``a_max``
to :func:`read` if the motion model (:meth:`Mission.state_at`) is needed (the CSV does not
carry ``j_max``: the model read back is the trapezoid; the JSON export carries it).
"""

from __future__ import annotations

import csv
import io

from planner.export.local_json import COLUMNS, LIMITS, from_records, item_count, limits, records  # noqa: F401
from planner.mission import Mission, MissionConfig

EXTENSION = "csv"
PER_SORTIE = False


def _text(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    return repr(value) if isinstance(value, float) else str(value)


def render(m: Mission, geo=None, *, firmware: str = "px4", config: MissionConfig | None = None) -> bytes:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in records(m):
        writer.writerow([_text(row[c]) for c in COLUMNS])
    return out.getvalue().encode("ascii")


def read(content: bytes, *, uav: int = 0, a_max: float = 2.0) -> Mission:
    """The :class:`Mission` of a file written by :func:`render`."""
    reader = csv.DictReader(io.StringIO(content.decode("ascii")))
    if tuple(reader.fieldnames or ()) != COLUMNS:
        raise ValueError(f"not a mission CSV: header {reader.fieldnames}")
    rows: list[dict[str, object]] = []
    home: list[float] = []
    for r in reader:
        numbers = {k: float(v) for k, v in r.items() if k not in ("index", "sortie", "kind", "photo")}
        home = home or [numbers["x"], numbers["y"], numbers["z"]]  # the first waypoint's position
        rows.append({**numbers, "sortie": int(r["sortie"]), "kind": r["kind"], "photo": r["photo"] == "1"})
    if not rows:
        raise ValueError("mission CSV without waypoints")
    return from_records(rows, uav=uav, home=home, ground_z=home[2], a_max=a_max)
