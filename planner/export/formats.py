"""The format registry, the geo-reference of the local frame and reproducible zips (see
:mod:`planner.export` for the formats and their altitude semantics)."""

from __future__ import annotations

import importlib
import io
import math
import zipfile
from dataclasses import dataclass

import numpy as np

from planner.scenario import ScenarioError

__all__ = ["FORMATS", "LOCAL_FORMATS", "GeoReference", "format_module", "zip_bytes"]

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

        e, n, u = pymap3d.geodetic2enu(
            np.asarray(lat, dtype=np.float64),
            np.asarray(lon, dtype=np.float64),
            np.asarray(h, dtype=np.float64),
            self.lat,
            self.lon,
            self.alt,
        )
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
