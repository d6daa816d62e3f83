"""LAZ (compressed LAS) reader: laspy with the lazrs backend, after the shared LAS header checks
(:func:`planner.geometry.exchange.las.parse_header`: signature, version, format, record length and
the declared count against the caps), so decompression never allocates more than the caps allow."""

from __future__ import annotations

from pathlib import Path

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, one_line
from planner.geometry.exchange.las import parse_header, read_with_laspy


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    header = parse_header(data, limits=limits)
    if not header.compressed:
        from planner.geometry.exchange import las

        raw = las.read(data, limits=limits, path=path)
        raw.warnings.append("the .laz file is not compressed; read as LAS")
        return raw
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
