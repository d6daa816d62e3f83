"""Mission export: one module per format, one file per UAV (or per sortie), a zip when several.

Formats (``FORMATS``; each module has ``EXTENSION``, ``PER_SORTIE``, ``limits(firmware)``,
``item_count(sortie, firmware=, config=)`` and ``render(mission, geo, firmware=, config=) -> bytes``):

=========== ============================ ==================================================
format      module                       file
=========== ============================ ==================================================
plan        :mod:`.qgc_plan`             QGroundControl ``.plan`` (JSON), one per sortie
waypoints   :mod:`.mavlink_wpl`          MAVLink ``QGC WPL 110`` text, one per sortie
kmz         :mod:`.dji_wpml`             DJI WPML ``.kmz`` (template.kml + waylines.wpml), one per sortie
litchi      :mod:`.litchi`               Litchi mission hub CSV, one per sortie
csv         :mod:`.local_csv`            waypoints in the local ENU frame, one per UAV (all sorties)
json        :mod:`.local_json`           the same as JSON, one per UAV
=========== ============================ ==================================================

Geo-referencing. ``--home LAT,LON,ALT`` is the WGS84 position of the local frame's origin
(the structure's ``(0, 0, 0)``). Local ENU points are converted with ``pymap3d.enu2geodetic``
(exact ellipsoidal ENU, no flat-earth approximation). ALT may be an ellipsoidal or an AMSL
altitude: the geoid is flat to far better than a centimetre over a site, so every relative
altitude below is the same either way and absolute altitudes simply keep the datum of ALT.
The take-off point ("home") of a UAV is its start position projected to the ground
(``MissionConfig.ground_z``), so its absolute altitude is ``ALT + ground_z`` (+ the curvature
drop, sub-millimetre near the origin).

Altitude semantics per format:

- ``plan``: item altitudes are relative to the UAV's home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``,
  ``AltitudeMode`` 1); ``plannedHomePosition`` holds the home's absolute altitude in the datum
  of ALT. The geofence ceiling is not part of the format (set ``GF_MAX_VER_DIST`` on PX4,
  ``FENCE_ALT_MAX`` on ArduPilot).
- ``waypoints``: row 0 is home with an absolute altitude (frame 0, datum of ALT); every
  other row is relative to home (frame 3).
- ``kmz``: ``heightMode`` / ``executeHeightMode`` ``relativeToStartPoint``: heights relative to
  the take-off point. DJI aircraft take off from where they are, so put each UAV on its home.
- ``litchi``: ``altitudemode`` 0, altitude relative to the take-off point.
- ``csv`` / ``json``: the local ENU frame of the plan in metres (``z`` as planned, no
  geo-referencing; ``--home`` not needed) plus ``altitude`` above home.

Every export is validated first (:func:`planner.mission.trajectory.validate_missions`, with the
format's limits) and written to a temporary name, then renamed: a rejected mission leaves no
file behind.
"""

from __future__ import annotations

import importlib
import io
import math
import os
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.scenario import ScenarioError

__all__ = ["FORMATS", "LOCAL_FORMATS", "GeoReference", "format_module", "render_missions", "write_export",
           "export_missions", "export_plan_dir", "load_plan_dir", "mission_figures", "file_names", "zip_bytes"]

FORMATS: dict[str, str] = {
    "plan": "planner.export.qgc_plan",
    "waypoints": "planner.export.mavlink_wpl",
    "kmz": "planner.export.dji_wpml",
    "litchi": "planner.export.litchi",
    "csv": "planner.export.local_csv",
    "json": "planner.export.local_json",
}
"""Format name -> module."""
LOCAL_FORMATS = ("csv", "json")
"""Formats in the local frame (no home needed)."""


@dataclass(frozen=True)
class GeoReference:
    """WGS84 position of the local ENU origin: ``lat``, ``lon`` (degrees), ``alt`` (m)."""

    lat: float
    lon: float
    alt: float

    def __post_init__(self):
        vals = (self.lat, self.lon, self.alt)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            raise ScenarioError(f"home: must be three finite numbers, got {vals}")
        if not (-90 <= self.lat <= 90 and -180 <= self.lon <= 180):
            raise ScenarioError(f"home: latitude must be in [-90, 90] and longitude in [-180, 180], got {vals}")
        if abs(self.lat) > 89.9:
            raise ScenarioError(f"home: latitude {self.lat} is too close to a pole for headings to mean anything")

    def geodetic(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``p: (N, 3)`` local ENU (m) -> ``lat (N,)``, ``lon (N,)`` degrees and height ``(N,)`` m
        (same datum as :attr:`alt`)."""
        import pymap3d

        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        lat, lon, h = pymap3d.enu2geodetic(p[:, 0], p[:, 1], p[:, 2], self.lat, self.lon, self.alt)
        return np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h)

    def local(self, lat, lon, h) -> np.ndarray:
        """Inverse of :meth:`geodetic`: ``(N, 3)`` local ENU metres."""
        import pymap3d

        e, n, u = pymap3d.geodetic2enu(np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64),
                                       np.asarray(h, dtype=np.float64), self.lat, self.lon, self.alt)
        return np.column_stack([np.atleast_1d(e), np.atleast_1d(n), np.atleast_1d(u)])

    def relative(self, mission_or_sortie) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``lat, lon, rel_alt`` of a mission's waypoints (``rel_alt`` = height above the UAV's
        home, as the autopilot measures it) and the home ``(lat, lon, h)`` as a ``(3,)`` array."""
        lat, lon, h = self.geodetic(mission_or_sortie.p)
        hl, hn, hh = self.geodetic(mission_or_sortie.home[None])
        return lat, lon, h - hh[0], np.array([hl[0], hn[0], hh[0]])


def format_module(fmt: str):
    """The exporter module of format ``fmt`` (ScenarioError naming the known ones)."""
    if fmt not in FORMATS:
        raise ScenarioError(f"format: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    return importlib.import_module(FORMATS[fmt])


def file_names(missions, fmt: str) -> list[tuple[str, object]]:
    """``[(file name, mission or sortie)]`` in the order they are written."""
    module = format_module(fmt)
    out = []
    for m in missions:
        if module.PER_SORTIE:
            for s in range(m.n_sorties):
                suffix = f"_sortie_{s}" if m.n_sorties > 1 else ""
                out.append((f"uav_{m.uav}{suffix}.{module.EXTENSION}", m.sortie_mission(s)))
        else:
            out.append((f"uav_{m.uav}.{module.EXTENSION}", m))
    return out


def render_missions(missions, fmt: str, *, geo: GeoReference | None, config, surface, firmware: str = "px4"
                    ) -> dict[str, bytes]:
    """Validate ``missions`` (all safety rules plus the format's limits) and render them.

    Returns ``{file name: content}``; raises :class:`planner.mission.trajectory.MissionError` on the
    first violation (nothing rendered) and ScenarioError on a bad format/firmware/home.
    """
    from planner.mission.trajectory import validate_missions

    module = format_module(fmt)
    if geo is None and fmt not in LOCAL_FORMATS:
        raise ScenarioError(f"home: required for format {fmt} (LAT,LON,ALT of the local origin)")
    limits = module.limits(firmware)
    validate_missions(missions, surface, config, limits=limits,
                      item_count=lambda s: module.item_count(s, firmware=firmware, config=config))
    return {name: module.render(m, geo, firmware=firmware, config=config) for name, m in file_names(missions, fmt)}


def zip_bytes(files: dict[str, bytes]) -> bytes:
    """A deflated zip of ``{name: content}`` with fixed timestamps (identical input, identical bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, content in files.items():
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))  # reproducible archives
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, content)
    return buf.getvalue()


def write_export(files: dict[str, bytes], out: str | os.PathLike, *, zip_name: str) -> Path:
    """Write one file: the only entry of ``files``, or a zip of all of them.

    ``out`` is a folder (existing, or a path without suffix: the file goes inside with its own
    name, ``zip_name`` for a zip) or a file path (a ``.zip`` when there are several files).
    Written to a temporary name in the same folder and renamed, so a reader never sees a
    partial file.
    """
    out = Path(out)
    if not files:
        raise ScenarioError("export: nothing to write")
    single = len(files) == 1
    if out.is_dir() or not out.suffix:
        out.mkdir(parents=True, exist_ok=True)
        target = out / (next(iter(files)) if single else zip_name)
    else:
        if not single and out.suffix.lower() != ".zip":
            raise ScenarioError(f"out: {len(files)} mission files go into a zip; name it *.zip, got {out.name}")
        out.parent.mkdir(parents=True, exist_ok=True)
        target = out
    content = next(iter(files.values())) if single else zip_bytes(files)
    tmp = target.with_name(f".{target.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(content)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


def load_plan_dir(plan_dir: str | os.PathLike, *, mission: dict | None = None, fmt: str | None = None,
                  firmware: str = "px4", structure_path: str | os.PathLike | None = None):
    """Read a plan folder and build its missions.

    Returns ``(summary, missions, config, surface)``: the result.json dict, the
    :class:`planner.mission.trajectory.Mission` list, the resolved
    :class:`planner.mission.trajectory.MissionConfig` (scenario vehicle limits + ``mission``
    overrides) and the structure's :class:`planner.geometry.surface.SurfaceQuery` (from the
    ``structure_path`` given by the caller -- the API's store for a structure id -- else the
    ``structure_file`` a CLI plan records in result.json). With ``fmt`` (and
    ``MissionConfig.fit_format_limits``), sorties are also cut to fit the format's item cap.
    """
    from planner.scenario import read_result
    from planner.geometry.structure import load_structure
    from planner.mission.trajectory import build_missions, mission_config_for

    plan_dir = Path(plan_dir)
    if not (plan_dir / "result.json").is_file():
        raise ScenarioError(f"{plan_dir}: no result.json here (expected a folder written by `plan`)")
    try:
        summary, trajectories = read_result(plan_dir)
    except (OSError, ValueError, KeyError) as exc:
        raise ScenarioError(f"{plan_dir}: cannot read the plan ({exc})") from None
    structure_file = structure_path or summary.get("structure_file")
    if not structure_file:
        raise ScenarioError(f"{plan_dir}/result.json: no structure_file; clearance cannot be checked")
    path = Path(structure_file)
    if not path.is_absolute():
        path = plan_dir / path
    if not path.is_file():
        raise ScenarioError(f"structure_file: {structure_file} not found; clearance cannot be checked")
    ref = (summary.get("scenario") or {}).get("structure") or {}
    structure = load_structure(path, scale=float(ref.get("scale", 1.0)), up_axis=ref.get("up_axis", "z"),
                               recentre=bool(ref.get("recentre", False)))
    surface = structure.surface_query()
    config = mission_config_for(summary.get("scenario"), mission)
    cap = {}
    if fmt is not None and config.fit_format_limits:
        module = format_module(fmt)
        limits = module.limits(firmware)
        if limits.max_items is not None:
            cap = {"max_items": limits.max_items,
                   "item_count": lambda s: module.item_count(s, firmware=firmware, config=config)}
    missions = build_missions(summary, trajectories, surface, config, **cap)
    return summary, missions, config, surface


def mission_figures(missions) -> list[dict]:
    """Per UAV: waypoints, photos, sorties, flight time (s), duration (s), path length (m) and
    the take-off time of each sortie on the fleet clock (start the UAVs' missions then: the
    synchronisation assumes it; the MAVLink/DJI/Litchi files cannot express a ground wait)."""
    return [{"uav": m.uav, "waypoints": len(m), "photos": int(m.photo.sum()), "sorties": m.n_sorties,
             "flight_time_s": round(m.flight_time, 1), "duration_s": round(m.duration, 1),
             "path_length_m": round(m.path_length, 1),
             "takeoff_times_s": [round(float(m.t[m.sortie_slice(s).start] + m.hold[m.sortie_slice(s).start]), 1)
                                 for s in range(m.n_sorties)]} for m in missions]


def export_plan_dir(plan_dir: str | os.PathLike, *, fmt: str, home: tuple[float, float, float] | None,
                    out: str | os.PathLike | None = None, firmware: str = "px4", mission: dict | None = None,
                    figures: list | None = None, structure_path: str | os.PathLike | None = None) -> list[Path]:
    """Build, validate and write the missions of a plan folder; returns the written file.

    ``home`` = (lat, lon, alt) of the local origin (ignored by csv/json). ``out``: file or
    folder (default ``plan_dir/export``). ``mission``: :class:`MissionConfig` overrides
    (JSON object). ``structure_path``: the structure file when result.json references it by id
    (see :func:`load_plan_dir`). When ``figures`` is a list, :func:`mission_figures` are appended to it.
    Nothing is written when a rule is violated.
    """
    format_module(fmt)
    from planner.export import _mavlink

    _mavlink.check_firmware(firmware)
    geo = None
    if home is not None and fmt not in LOCAL_FORMATS:
        geo = GeoReference(*(float(v) for v in home))
    elif fmt not in LOCAL_FORMATS:
        raise ScenarioError(f"home: required for format {fmt} (LAT,LON,ALT of the local origin)")
    summary, missions, config, surface = load_plan_dir(plan_dir, mission=mission, fmt=fmt, firmware=firmware,
                                                       structure_path=structure_path)
    out = Path(plan_dir) / "export" if out is None else Path(out)
    target = export_missions(missions, fmt, out, geo=geo, config=config, surface=surface, firmware=firmware)
    if figures is not None:
        figures.extend(mission_figures(missions))
    return [target]


def export_missions(missions, fmt: str, out: str | os.PathLike, *, geo: GeoReference | None, config, surface,
                    firmware: str = "px4") -> Path:
    """:func:`render_missions` then :func:`write_export`: validated, then one atomic write
    (``uav_<i>[_sortie_<s>].<ext>`` or ``missions_<ext>.zip``); nothing written on error."""
    files = render_missions(missions, fmt, geo=geo, config=config, surface=surface, firmware=firmware)
    return write_export(files, out, zip_name=f"missions_{fmt}.zip")
