"""Mission review: what each UAV will fly, read from the plan's local JSON export
(``GET /api/plans/{id}/export/json``, one document per UAV, every sortie), with the
result's clearance and separation, before anyone uploads it to a drone.

:func:`mission_review` gives per UAV and sortie the waypoint table (time, position, AGL,
speed, heading, gimbal pitch, photo) and the figures (flight time, battery share of the
sortie limit, distance, photos, peak acceleration); :func:`review_html` draws it.
:func:`missions_from_export` gives the paths and photo points the 3D scene draws.
"""

from __future__ import annotations

import html
import io
import json
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "missions_from_export",
    "json_documents",
    "SortieReview",
    "mission_review",
    "review_html",
    "row_at",
    "ROW_BOX_LABEL",
    "ExportCheck",
    "exports_html",
    "refusal_advice",
]


def missions_from_export(doc: Any) -> tuple[list[np.ndarray], np.ndarray | None]:
    """Per-UAV local-frame paths and photo points from the plain JSON export, read
    tolerantly: any list of items with x/y/z (or a 3-list ``position``/``local``) under a
    per-UAV entry is a path; items whose action/type mentions a photo are photo points."""
    paths: list[np.ndarray] = []
    photos: list[np.ndarray] = []

    def xyz(item) -> np.ndarray | None:
        if isinstance(item, dict):
            if all(k in item for k in ("x", "y", "z")):
                return np.array([item["x"], item["y"], item["z"]], dtype=float)
            for key in ("position", "local", "p", "xyz", "enu"):
                v = item.get(key)
                if isinstance(v, (list, tuple)) and len(v) == 3:
                    return np.asarray(v, dtype=float)
        elif isinstance(item, (list, tuple)) and len(item) == 3 and all(isinstance(v, (int, float)) for v in item):
            return np.asarray(item, dtype=float)
        return None

    def is_photo(item) -> bool:
        if not isinstance(item, dict):
            return False
        text = " ".join(str(item.get(k, "")) for k in ("action", "type", "kind", "actions")).lower()
        return "photo" in text or bool(item.get("photo"))

    def walk(node) -> None:
        if isinstance(node, dict):
            for value in node.values():
                walk(value)
        elif isinstance(node, list) and node:
            pts = [xyz(it) for it in node]
            if len(node) >= 2 and all(p is not None for p in pts):
                paths.append(np.stack(pts))
                photos.extend(p for p, it in zip(pts, node) if is_photo(it))
            else:
                for value in node:
                    walk(value)

    walk(doc)
    return paths, (np.stack(photos) if photos else None)


def json_documents(content: bytes) -> list:
    """One JSON document, or every ``.json`` member of a zip (one file per UAV)."""
    if content[:2] == b"PK":
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            return [json.loads(zf.read(n)) for n in sorted(zf.namelist()) if n.lower().endswith(".json")]
    return [json.loads(content)]


@dataclass
class SortieReview:
    """One sortie of one UAV: its waypoint rows and figures."""

    uav: int
    sortie: int
    rows: list[dict]
    """Waypoints: t (s), x, y, z (m, local ENU), agl (m above the declared ground), speed (m/s),
    heading_deg (compass), pitch_deg (gimbal, negative down), photo (bool), kind."""
    flight_time_s: float
    distance_m: float
    photos: int
    peak_accel_mps2: float
    battery_share: float | None
    """Flight time as a share of the sortie limit (``mission.max_sortie_time``), or None."""
    min_clearance_m: float | None = None
    min_separation_m: float | None = None
    warnings: list[str] = field(default_factory=list)


def _peak_acceleration(p: np.ndarray, t: np.ndarray) -> float:
    """Largest |dv/dt| between legs, from the waypoint positions and arrival times (m/s^2)."""
    if len(p) < 3:
        return 0.0
    dt = np.diff(t)
    ok = dt > 1e-6
    v = np.zeros((len(dt), 3))
    v[ok] = np.diff(p, axis=0)[ok] / dt[ok, None]
    tm = 0.5 * (t[1:] + t[:-1])
    dtm = np.diff(tm)
    good = dtm > 1e-6
    if not good.any():
        return 0.0
    return float(np.max(np.linalg.norm(np.diff(v, axis=0)[good], axis=1) / dtm[good]))


def mission_review(
    docs: list,
    result: dict | None = None,
    *,
    max_sortie_time: float | None = None,
    clearance_warn_m: float | None = None,
) -> list[SortieReview]:
    """Per UAV and sortie reviews from the local JSON export documents (``docs``: one per
    UAV, the layout of :mod:`planner.export.local_json`) and the plan's ``result`` (per-UAV
    ``min_clearance_m``, ``min_separation_m``). ``clearance_warn_m``: warn below it."""
    agents = {int(a.get("id", i)): a for i, a in enumerate((result or {}).get("agents") or [])}
    separation = (result or {}).get("min_separation_m")
    out: list[SortieReview] = []
    for doc in docs:
        if not isinstance(doc, dict) or not isinstance(doc.get("waypoints"), list):
            continue
        uav = int(doc.get("uav", len(out)))
        ground = float(doc.get("ground_z") or 0.0)
        wps = doc["waypoints"]
        for s in sorted({int(w.get("sortie", 0)) for w in wps}):
            ws = [w for w in wps if int(w.get("sortie", 0)) == s]
            p = np.array([[w["x"], w["y"], w["z"]] for w in ws], dtype=np.float64).reshape(-1, 3)
            t = np.array([w.get("t", 0.0) for w in ws], dtype=np.float64)
            hold = np.array([w.get("hold", 0.0) for w in ws], dtype=np.float64)
            rows = [
                {
                    "t": float(w.get("t", 0.0)),
                    "x": float(w["x"]),
                    "y": float(w["y"]),
                    "z": float(w["z"]),
                    "agl": float(w["z"]) - ground,
                    "speed": float(w.get("speed", 0.0)),
                    "heading_deg": float(w.get("heading_deg", 0.0)),
                    "pitch_deg": float(w.get("pitch_deg", 0.0)),
                    "photo": bool(w.get("photo")),
                    "kind": str(w.get("kind", "")),
                }
                for w in ws
            ]
            flight = float(t[-1] + hold[-1] - t[0]) if len(t) else 0.0
            review = SortieReview(
                uav=uav,
                sortie=s,
                rows=rows,
                flight_time_s=flight,
                distance_m=float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0,
                photos=sum(r["photo"] for r in rows),
                peak_accel_mps2=_peak_acceleration(p, t),
                battery_share=None if not max_sortie_time else flight / max_sortie_time,
                min_clearance_m=agents.get(uav, {}).get("min_clearance_m"),
                min_separation_m=separation,
            )
            if review.battery_share is not None and review.battery_share > 0.9:
                review.warnings.append(
                    f"sortie uses {100 * review.battery_share:.0f} % of the battery limit: "
                    "lower mission.max_sortie_time margin or add UAVs"
                )
            if (
                clearance_warn_m is not None
                and review.min_clearance_m is not None
                and review.min_clearance_m < clearance_warn_m
            ):
                review.warnings.append(
                    f"min clearance {review.min_clearance_m:.2f} m is below "
                    f"vehicle.min_clearance = {clearance_warn_m:g} m: increase the standoff"
                )
            if rows and min(r["agl"] for r in rows) < 0:
                review.warnings.append("a waypoint is below the declared ground: check structure height / recentre")
            out.append(review)
    return out


ROW_BOX_LABEL = "Fly to row #"
"""Label of the Missions tab's number box that a click on a table row fills (the row's #)."""

MAX_ROWS = 60
"""Waypoint rows shown per sortie (the JSON export has all)."""

# A click on a row types its # into the ROW_BOX_LABEL number box, the way a user would (the
# native value setter and an input event reach React's onChange, and viser sends the value
# to the server): viser's HTML element has no events of its own. Clicking the row already in
# the box sends -1 first, then the row again, so the camera flies back to it.
_ROW_CLICK = (
    "var r=event.target.closest('tr[data-g]');if(!r)return;"
    "var l=Array.from(document.querySelectorAll('label')).find(function(e){return e.textContent==='"
    + ROW_BOX_LABEL
    + "'});if(!l)return;var i=document.getElementById(l.htmlFor),"
    "s=Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,'value').set;"
    "function put(v){s.call(i,String(v));i.dispatchEvent(new Event('input',{bubbles:true}))}"
    "if(i.value===r.dataset.g){put(-1);setTimeout(function(){put(r.dataset.g)},150)}else put(r.dataset.g)"
)
_TABLE_STYLE = (
    '<table onclick="'
    + html.escape(_ROW_CLICK, quote=False)
    + "\" style='width:100%;font-size:0.72em;border-collapse:collapse;table-layout:fixed;cursor:pointer'>"
)


def row_at(reviews: list[SortieReview], g: int, *, max_rows: int = MAX_ROWS) -> tuple[SortieReview, int] | None:
    """The sortie and waypoint index of row ``#g`` of :func:`review_html` (rows are numbered
    from 0 across sorties, ``max_rows`` per sortie), or None."""
    if g < 0:
        return None
    for review in reviews:
        shown = min(len(review.rows), max_rows)
        if g < shown:
            return review, g
        g -= shown
    return None


def review_html(reviews: list[SortieReview], *, max_rows: int = MAX_ROWS) -> str:
    """The Missions tab: a summary line and the waypoint table of each sortie (the first
    ``max_rows`` rows of each; the JSON export has all). Rows are numbered (#) across sorties;
    clicking one flies the camera there (:func:`row_at`)."""
    if not reviews:
        return "<i>No missions yet: run a plan, or the JSON export was refused (see the list below).</i>"
    parts = []
    g0 = 0
    for r in reviews:
        head = (
            f"<div style='margin-top:6px'><b>UAV {r.uav} &middot; sortie {r.sortie + 1}</b>: "
            f"{r.flight_time_s:.0f} s flight"
            + (f" ({100 * r.battery_share:.0f} % battery)" if r.battery_share is not None else "")
            + f", {r.distance_m:.0f} m, {r.photos} photos, peak accel {r.peak_accel_mps2:.2f} m/s&sup2;"
            + (f", min clearance {r.min_clearance_m:.2f} m" if r.min_clearance_m is not None else "")
            + (f", min separation {r.min_separation_m:.2f} m" if r.min_separation_m is not None else "")
            + "</div>"
        )
        warn = "".join(f"<div style='color:#b00;font-size:0.8em'>&#9888; {html.escape(w)}</div>" for w in r.warnings)
        rows = "".join(
            f"<tr data-g='{g0 + k}' data-uav='{r.uav}' data-sortie='{r.sortie}' data-k='{k}'>"
            f"<td style='color:#888'>{g0 + k}</td><td>{w['t']:.1f}</td>"
            f"<td>{w['x']:.1f}, {w['y']:.1f}, {w['z']:.1f}</td><td>{w['agl']:.1f}</td><td>{w['speed']:.1f}</td>"
            f"<td>{w['heading_deg']:.0f}</td><td>{w['pitch_deg']:.0f}</td><td>{'&#9679;' if w['photo'] else ''}</td></tr>"
            for k, w in enumerate(r.rows[:max_rows])
        )
        g0 += min(len(r.rows), max_rows)
        more = (
            f"<div style='font-size:0.7em;color:#666'>... {len(r.rows) - max_rows} more waypoints "
            "in the JSON export</div>"
            if len(r.rows) > max_rows
            else ""
        )
        parts.append(
            head + warn + _TABLE_STYLE + "<tr><th style='width:2.2em'>#</th><th>t s</th><th style='width:28%'>"
            "x, y, z m</th><th>AGL m</th><th>v m/s</th><th>hdg &deg;</th><th>pitch &deg;</th><th>photo</th></tr>"
            + rows
            + "</table>"
            + more
        )
    return "".join(parts)


@dataclass
class ExportCheck:
    """Whether one export format is available for a plan, and why not."""

    fmt: str
    ok: bool
    detail: str = ""


_ADVICE = (
    ("altitude", "change mission export settings altitude_max / altitude_min, or the standoff"),
    ("clearance", "increase vehicle min clearance or the camera standoff, and plan again"),
    ("separation", "increase vehicle min separation or use fewer UAVs, and plan again"),
    ("battery", "raise mission max_sortie_time (a bigger battery) or add UAVs"),
    ("item", "enable mission fit_format_limits, or choose a format without the item cap"),
    ("gimbal", "widen the vehicle gimbal pitch range, or change the standoff"),
    ("speed", "change mission speed_min / speed_max or the vehicle max speed"),
    ("home", "set home on the map (Export tab: Open the map)"),
)


def refusal_advice(detail: str) -> str:
    """What to change for an export refusal (from the rule the API names), or ""."""
    text = detail.lower()
    return next((advice for key, advice in _ADVICE if key in text), "")


def exports_html(checks: list[ExportCheck]) -> str:
    """The persistent list of export formats: available ones, and each refusal with its reason
    (the API's message says what to change)."""
    if not checks:
        return "<i>Exports are checked when a plan has succeeded.</i>"
    items = []
    for c in checks:
        if c.ok:
            items.append(f"<li style='color:#176'>&#10003; <b>.{c.fmt}</b> can be exported</li>")
        else:
            advice = refusal_advice(c.detail)
            items.append(
                f"<li style='color:#b00'>&#10007; <b>.{c.fmt}</b> refused: {html.escape(c.detail)}"
                + (f"<br><i>To export: {html.escape(advice)}.</i>" if advice else "")
                + "</li>"
            )
    return "<ul style='font-size:0.8em;padding-left:1.2em;margin:0'>" + "".join(items) + "</ul>"
