"""STL reader (binary and ASCII): the binary triangle count is checked against the file size."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import (
    RawGeometry,
    StructureError,
    StructureLimits,
    check_count,
    check_finite,
    merge_soup,
)


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    n_bin = struct.unpack("<I", data[80:84])[0] if len(data) >= 84 else None
    head = data[:1024].lstrip().lower()
    looks_ascii = head.startswith(b"solid") and (b"facet" in data[:4096].lower() or len(data) < 84)
    if n_bin is not None and len(data) == 84 + 50 * n_bin and not (looks_ascii and n_bin == 0):
        check_count(n_bin, limits.max_faces, "faces (binary STL header)")
        if n_bin == 0:
            raise StructureError("binary STL header declares 0 triangles")
        rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        tri = np.frombuffer(data, dtype=rec, count=n_bin, offset=84)["v"].astype(np.float64)
        check_finite(tri.reshape(-1, 3), "vertex")
        v, f = merge_soup(tri)
        return RawGeometry(vertices=v, faces=f)
    if looks_ascii:
        text = data.decode("ascii", errors="replace")
        n_facets = len(re.findall(r"^\s*facet\b", text, flags=re.MULTILINE | re.IGNORECASE))
        verts = re.findall(r"^\s*vertex\s+(\S+)\s+(\S+)\s+(\S+)", text, flags=re.MULTILINE | re.IGNORECASE)
        if n_facets == 0:
            raise StructureError("ASCII STL without any 'facet' (empty solid)")
        if len(verts) != 3 * n_facets:
            raise StructureError(
                f"ASCII STL has {n_facets} facets but {len(verts)} vertex lines "
                f"(expected {3 * n_facets}); the file is truncated or malformed"
            )
        check_count(n_facets, limits.max_faces, "faces")
        try:
            tri = np.array(verts, dtype=np.float64).reshape(-1, 3, 3)
        except ValueError as exc:
            raise StructureError(f"ASCII STL has a vertex that is not a number ({exc})") from None
        check_finite(tri.reshape(-1, 3), "vertex")
        v, f = merge_soup(tri)
        return RawGeometry(vertices=v, faces=f)
    if n_bin is None:
        raise StructureError(f"too short for an STL file ({len(data)} bytes)")
    raise StructureError(
        f"binary STL header declares {n_bin} triangles ({84 + 50 * n_bin} bytes) "
        f"but the file has {len(data)} bytes; truncated or not an STL file"
    )
