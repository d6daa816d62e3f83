"""LAS 1.0-1.4 reader. The header is parsed and checked here (signature, version, point format,
record length, declared count against the caps and, for uncompressed files, against the file size)
before any array is built; the coordinates of an uncompressed file are then read directly.

Per-point normals and scanner positions, which LAS has no standard field for, are read from
*extra bytes* dimensions (``normal_x ...`` / ``sensor_x ...``, see
:func:`planner.geometry.exchange.common.normals_and_sensors`) through laspy when the records carry
extra bytes. Compressed files (LAZ) are read by :mod:`planner.geometry.exchange.laz`, which shares
:func:`parse_header`.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import (
    RawGeometry,
    StructureError,
    StructureLimits,
    check_count,
    normals_and_sensors,
    one_line,
)

# Smallest record length of each LAS point data format (X, Y, Z are the first 12 bytes of all).
_LAS_RECORD = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}


@dataclass
class LasHeader:
    """The fields of a LAS header the readers need."""

    point_format: int
    """Point data format id (0..10; the compression bits cleared)."""
    compressed: bool
    """The LAZ bit (0x80 / 0x40) of the point format id is set."""
    record_length: int
    """Bytes per point record."""
    count: int
    """Declared number of points."""
    data_offset: int
    """Byte offset of the first point record."""
    scale: np.ndarray
    """(3,) coordinate scale."""
    offset: np.ndarray
    """(3,) coordinate offset."""


def parse_header(data: bytes, *, limits: StructureLimits) -> LasHeader:
    """Check and decode the public header block of a LAS or LAZ file."""
    if data[:4] != b"LASF":
        raise StructureError("not a LAS file (missing the 'LASF' signature)")
    if len(data) < 227:
        raise StructureError(f"LAS header needs 227 bytes but the file has {len(data)}")
    major, minor = data[24], data[25]
    header_size, offset = struct.unpack_from("<HI", data, 94)
    fmt_id, rec_len, n = struct.unpack_from("<BHI", data, 104)
    if major != 1 or minor > 4:
        raise StructureError(f"LAS version {major}.{minor} is not supported (1.0-1.4)")
    compressed = bool(fmt_id & 0xC0)
    fmt = fmt_id & 0x3F
    if fmt not in _LAS_RECORD:
        raise StructureError(f"unknown LAS point data format {fmt}")
    if rec_len < _LAS_RECORD[fmt]:
        raise StructureError(
            f"LAS point format {fmt} needs records of {_LAS_RECORD[fmt]} bytes, the header says {rec_len}"
        )
    if minor >= 4 and header_size >= 255 and len(data) >= 255:
        n = struct.unpack_from("<Q", data, 247)[0] or n
    if header_size < 227 or offset < header_size or offset > len(data):
        raise StructureError(f"LAS header size {header_size} / point data offset {offset} are inconsistent")
    check_count(n, limits.max_points, "points (declared in the header)")
    if n == 0:
        raise StructureError("the LAS header declares 0 points")
    scale = np.array(struct.unpack_from("<3d", data, 131))
    shift = np.array(struct.unpack_from("<3d", data, 155))
    if not (np.isfinite(scale).all() and np.isfinite(shift).all() and (scale != 0).all()):
        raise StructureError(f"LAS scale {scale.tolist()} / offset {shift.tolist()} are not usable")
    return LasHeader(fmt, compressed, rec_len, int(n), int(offset), scale, shift)


def has_extra_bytes(header: LasHeader) -> bool:
    """The point records are longer than their format needs (extra bytes dimensions)."""
    return header.record_length > _LAS_RECORD[header.point_format]


def read_with_laspy(data: bytes, header: LasHeader) -> RawGeometry:
    """Points (and extra-bytes normals / scanner positions) through laspy; the header has been
    checked, so the count laspy allocates is within the caps."""
    try:
        import laspy
    except ImportError:
        raise StructureError("reading this file needs laspy (pip install 'laspy[lazrs]')") from None
    try:
        las = laspy.read(io.BytesIO(data))
    except laspy.errors.LaspyException as exc:
        raise StructureError(f"the point records cannot be read ({one_line(exc)})") from None
    if len(las.points) != header.count:
        raise StructureError(
            f"the header declares {header.count} points but {len(las.points)} could be read; truncated"
        )
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    extra = {name: np.asarray(las[name]) for name in las.point_format.extra_dimension_names}
    normals, sensors = normals_and_sensors(extra)
    return RawGeometry(points=xyz, normals=normals, sensors=sensors)


def read_compressed(data: bytes, header: LasHeader) -> RawGeometry:
    """A LAZ body (header checked) through laspy's lazrs backend."""
    try:
        import lazrs  # noqa: F401  (laspy's LAZ backend; imported to give a clear error if missing)
    except ImportError:
        raise StructureError("reading LAZ needs the lazrs backend (pip install 'laspy[lazrs]')") from None
    try:
        return read_with_laspy(data, header)
    except StructureError:
        raise
    except Exception as exc:  # lazrs raises its own error types on a corrupt chunk table
        raise StructureError(f"the compressed point data is corrupt ({one_line(exc)})") from None


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    header = parse_header(data, limits=limits)
    if header.compressed:
        return read_compressed(data, header)
    n, rec_len = header.count, header.record_length
    if header.data_offset + n * rec_len > len(data):
        raise StructureError(
            f"the header declares {n} points ({n * rec_len} bytes from byte "
            f"{header.data_offset}) but the file has {len(data)} bytes; truncated"
        )
    if has_extra_bytes(header):
        try:
            return read_with_laspy(data, header)
        except StructureError as exc:
            if "needs laspy" not in str(exc):
                raise
    rec = np.dtype({"names": ["xyz"], "formats": [("<i4", 3)], "offsets": [0], "itemsize": rec_len})
    ijk = np.frombuffer(data, dtype=rec, count=n, offset=header.data_offset)["xyz"]
    return RawGeometry(points=ijk * header.scale + header.offset)
