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

Every export is validated first (:func:`planner.mission.validate_missions`, with the
format's limits) and written to a temporary name, then renamed: a rejected mission leaves no
file behind.

Modules: one per format (above); :mod:`.pipeline` builds, validates and writes the missions of a
plan folder (:func:`export_plan_dir`); :mod:`planner.mission.summary` is the pre-flight summary.
"""

from __future__ import annotations

import importlib
import io
import math
import zipfile
from dataclasses import dataclass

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


def zip_bytes(files: dict[str, bytes]) -> bytes:
    """A deflated zip of ``{name: content}`` with fixed timestamps (identical input, identical bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, content in files.items():
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))  # reproducible archives
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, content)
    return buf.getvalue()


# The pipeline (build + validate + write) lives in .pipeline; re-exported for the existing callers.
from planner.export.pipeline import (export_missions, export_plan_dir, file_names, load_plan_dir,  # noqa: E402
                                     mission_figures, render_missions, write_export)
