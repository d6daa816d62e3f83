"""Text point clouds (XYZ / PTS / TXT): ``x y z [nx ny nz]`` rows, an optional count line."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, check_count


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    if b"\x00" in data[:4096]:
        raise StructureError("binary data in a text point-cloud file")
    text = data.decode("utf-8", errors="replace")
    lines = [ln.replace(",", " ").split() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln[0].startswith(("#", "//"))]
    declared = None
    if lines and len(lines[0]) == 1:
        try:
            declared = int(lines[0][0])
        except ValueError:
            raise StructureError(f"first line {lines[0][0]!r} is neither a point count nor a point") from None
        lines = lines[1:]
        if declared != len(lines):
            raise StructureError(f"the header declares {declared} points but the file has {len(lines)} rows")
    if not lines:
        raise StructureError("the file contains no points")
    check_count(len(lines), limits.max_points, "points")
    width = min(len(ln) for ln in lines)
    if width < 3:
        k = next(i for i, ln in enumerate(lines) if len(ln) < 3)
        raise StructureError(f"row {k} has fewer than 3 numbers")
    use = 6 if (width >= 6 and path.suffix.lower() == ".xyz" or width == 6) else 3
    try:
        arr = np.array([ln[:use] for ln in lines], dtype=np.float64)
    except ValueError as exc:
        raise StructureError(f"a coordinate is not a number ({exc})") from None
    normals = arr[:, 3:6] if use == 6 else None
    return RawGeometry(points=arr[:, :3], normals=normals)
