"""Structure file readers, one module per format (like ``trimesh.exchange``).

Each reader is ``read(data: bytes, *, limits, path) -> RawGeometry`` and checks what the file
declares against what it contains before any trimesh/open3d geometry call; the shared rules (size
caps, counts, face indices, finite values, bounding box) live in
:mod:`planner.geometry.exchange.common` and are applied again by
:func:`planner.geometry.structure.load_structure` to what every reader returns.
"""

from __future__ import annotations

import struct

from planner.geometry.exchange import e57, gltf, las, laz, obj, off, pcd, ply, stl, xyz

READERS = {
    "stl": stl.read,
    "obj": obj.read,
    "ply": ply.read,
    "off": off.read,
    "glb": gltf.read_glb,
    "gltf": gltf.read_gltf,
    "pcd": pcd.read,
    "xyz": xyz.read,
    "pts": xyz.read,
    "txt": xyz.read,
    "las": las.read,
    "laz": laz.read,
    "e57": e57.read,
}
"""File type (lower-case extension) -> reader."""

RAISES_AS_INVALID = (ValueError, IndexError, KeyError, TypeError, struct.error, UnicodeDecodeError, OverflowError)
"""Exceptions a reader may raise on a malformed body; reported as "not a valid <TYPE> file"."""
