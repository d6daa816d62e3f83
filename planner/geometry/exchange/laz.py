"""LAZ (compressed LAS) reader: laspy with the lazrs backend, after the shared LAS header checks
(:func:`planner.geometry.exchange.las.parse_header`: signature, version, format, record length and
the declared count against the caps), so decompression never allocates more than the caps allow."""

from __future__ import annotations

from pathlib import Path

from planner.geometry.exchange.common import RawGeometry, StructureLimits
from planner.geometry.exchange.las import parse_header, read_compressed
from planner.geometry.exchange.las import read as read_las


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    header = parse_header(data, limits=limits)
    if not header.compressed:
        raw = read_las(data, limits=limits, path=path)
        raw.warnings.append("the .laz file is not compressed; read as LAS")
        return raw
    return read_compressed(data, header)
