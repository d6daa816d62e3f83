"""ASTM E57 reader (pye57 / libE57Format): every scan of the file, in world coordinates (each scan's
pose applied), with the scan's sensor position (the pose translation) recorded for each of its points,
so normals can be oriented towards the scanner. Points flagged invalid are dropped.

Counts are checked against the caps from the scan headers before any buffer is allocated; the
finite-value and bounding-box rules are those of every reader (:mod:`planner.geometry.exchange.common`).
libE57Format needs a file name, so the bytes are read from ``path``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, check_count, one_line


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    if not data.startswith(b"ASTM-E57"):
        raise StructureError("not an E57 file (missing the 'ASTM-E57' signature)")
    try:
        import pye57
    except ImportError:
        raise StructureError("reading E57 needs pye57 (pip install pye57)") from None
    try:
        e57 = pye57.E57(str(path))
    except Exception as exc:  # libE57Format raises E57Exception (not a Python subclass we can name)
        raise StructureError(f"the E57 structure cannot be read ({one_line(exc)})") from None
    try:
        n_scans = e57.scan_count
        if n_scans == 0:
            raise StructureError("the E57 file contains no scans")
        headers = [e57.get_header(i) for i in range(n_scans)]
        check_count(sum(int(h.point_count) for h in headers), limits.max_points, "points (declared in the scans)")
        points, sensors, warnings = [], [], []
        for i, h in enumerate(headers):
            if int(h.point_count) == 0:
                continue
            scan = e57.read_scan(i, ignore_missing_fields=True, transform=True)
            if "cartesianX" not in scan:
                raise StructureError(f"scan {i} has no Cartesian or spherical coordinates")
            xyz = np.column_stack([scan["cartesianX"], scan["cartesianY"], scan["cartesianZ"]]).astype(np.float64)
            points.append(xyz)
            where = np.asarray(h.translation, dtype=np.float64) if h.has_pose() else None
            sensors.append(np.broadcast_to(where if where is not None else np.full(3, np.nan), xyz.shape))
            if where is None:
                warnings.append(f"scan {i} has no pose; its scanner position is unknown")
    except StructureError:
        raise
    except Exception as exc:
        raise StructureError(f"the E57 point data cannot be read ({one_line(exc)})") from None
    finally:
        e57.close()
    if not points:
        raise StructureError("the E57 scans contain no points")
    sensor = np.concatenate(sensors)
    return RawGeometry(
        points=np.concatenate(points), sensors=None if np.isnan(sensor).all() else sensor, warnings=warnings
    )
