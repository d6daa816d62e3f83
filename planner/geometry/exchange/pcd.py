"""PCL PCD reader (ascii, binary, binary_compressed); NaN points (missing returns) are dropped."""

from __future__ import annotations

import struct
from typing import Any
from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, check_count


_PCD_TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    head: dict[str, list[str]] = {}
    pos = 0
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise StructureError("PCD header has no DATA line")
        line = data[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        head[tok[0].upper()] = tok[1:]
        if tok[0].upper() == "DATA":
            break
        if pos > 65536:
            raise StructureError("not a PCD file (no DATA line in the first 64 kB)")
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS"):
        if key not in head:
            raise StructureError(f"PCD header misses {key}")
    fields_ = head["FIELDS"]
    sizes = [int(s) for s in head["SIZE"]]
    types = head["TYPE"]
    counts = [int(c) for c in head.get("COUNT", ["1"] * len(fields_))]
    if not (len(fields_) == len(sizes) == len(types) == len(counts)):
        raise StructureError("PCD header FIELDS, SIZE, TYPE and COUNT have different lengths")
    n = int(head["POINTS"][0])
    if "WIDTH" in head and "HEIGHT" in head and int(head["WIDTH"][0]) * int(head["HEIGHT"][0]) != n:
        raise StructureError(
            f"PCD header WIDTH x HEIGHT = {int(head['WIDTH'][0]) * int(head['HEIGHT'][0])} but POINTS = {n}"
        )
    if n < 0:
        raise StructureError(f"negative point count {n}")
    check_count(n, limits.max_points, "points (declared in the header)")
    for c in ("x", "y", "z"):
        if c not in fields_:
            raise StructureError(f"PCD has no '{c}' field")
    mode = head["DATA"][0].lower() if head["DATA"] else ""
    body = data[pos:]
    cols: dict[str, np.ndarray] = {}
    if mode == "ascii":
        width = sum(counts)
        tokens = body.split()
        if len(tokens) < n * width:
            raise StructureError(
                f"the header declares {n} points but the body holds only {len(tokens) // max(width, 1)}; truncated"
            )
        table = np.array(tokens[: n * width], dtype=np.float64).reshape(n, width)
        offs = np.cumsum([0] + counts)
        cols = {name: table[:, offs[i]] for i, name in enumerate(fields_)}
    elif mode == "binary":
        try:
            dt = np.dtype(
                [(name, "<" + _PCD_TYPES[(t.upper(), s)], (c,)) for name, s, t, c in zip(fields_, sizes, types, counts)]
            )
        except KeyError:
            raise StructureError("PCD header has an unsupported TYPE/SIZE combination") from None
        if n * dt.itemsize > len(body):
            raise StructureError(
                f"the header declares {n} points ({n * dt.itemsize} bytes) but the body has "
                f"{len(body)} bytes; truncated"
            )
        arr: Any = np.frombuffer(body, dtype=dt, count=n)  # a structured array: fields by name
        cols = {name: arr[name][:, 0].astype(np.float64) for name in fields_}
    elif mode == "binary_compressed":
        if len(body) < 8:
            raise StructureError("compressed PCD body is missing its size header")
        comp, uncomp = struct.unpack("<II", body[:8])
        point_size = sum(s * c for s, c in zip(sizes, counts))
        if uncomp != n * point_size:
            raise StructureError(
                f"compressed PCD declares {uncomp} uncompressed bytes but {n} points need {n * point_size}"
            )
        if comp > len(body) - 8:
            raise StructureError(f"compressed PCD declares {comp} bytes but the body has {len(body) - 8}; truncated")
        import open3d as o3d  # sizes checked: safe to let open3d decompress

        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pcd = o3d.io.read_point_cloud(Path(path), format="pcd")  # its warnings would break "one line"
        pts = np.asarray(pcd.points, dtype=np.float64)
        if len(pts) == 0 and n > 0:
            raise StructureError("the compressed PCD body is corrupt (decompression failed)")
        if len(pts) != n:
            raise StructureError(f"compressed PCD declares {n} points but {len(pts)} could be read")
        normals = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        return RawGeometry(points=pts, normals=normals)
    else:
        raise StructureError(f"unknown PCD DATA mode {mode!r}")
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
    normals = None
    if all(c in cols for c in ("normal_x", "normal_y", "normal_z")):
        normals = np.stack([cols["normal_x"], cols["normal_y"], cols["normal_z"]], axis=1)
    # PCD marks missing returns with NaN; drop them instead of refusing the scan.
    bad = ~np.isfinite(xyz).all(axis=1)
    warnings = []
    if bad.any() and not bad.all():
        warnings.append(f"{int(bad.sum())} NaN points (missing returns) dropped")
        xyz = xyz[~bad]
        normals = normals[~bad] if normals is not None else None
    return RawGeometry(points=xyz, normals=normals, warnings=warnings)
