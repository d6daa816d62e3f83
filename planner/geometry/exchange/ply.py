"""PLY reader (ASCII and binary, meshes and point clouds): element counts are checked against the body.

Vertex properties ``nx ny nz`` are read as point normals, and ``sensor_x sensor_y sensor_z`` (or
``scanner_x ...``, ``viewpoint_x ...``) as the position of the scanner that measured each point.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from planner.geometry.exchange.common import (
    RawGeometry,
    StructureError,
    StructureLimits,
    check_count,
    normals_and_sensors,
)


PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    if not data.startswith(b"ply"):
        raise StructureError("not a PLY file (missing the 'ply' magic line)")
    end = data.find(b"end_header")
    if end < 0:
        raise StructureError("PLY header has no 'end_header' line")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[dict] = []
    for line in header[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else None
        elif tok[0] == "element":
            if len(tok) != 3:
                raise StructureError(f"bad PLY element line {line!r}")
            count = int(tok[2])
            if count < 0:
                raise StructureError(f"PLY element {tok[1]} has a negative count {count}")
            elements.append({"name": tok[1], "count": count, "props": []})
        elif tok[0] == "property":
            if not elements:
                raise StructureError("PLY property before any element")
            if tok[1] == "list":
                if len(tok) != 5 or tok[2] not in PLY_TYPES or tok[3] not in PLY_TYPES:
                    raise StructureError(f"bad PLY list property {line!r}")
                elements[-1]["props"].append((tok[4], PLY_TYPES[tok[2]], PLY_TYPES[tok[3]]))
            else:
                if len(tok) != 3 or tok[1] not in PLY_TYPES:
                    raise StructureError(f"bad PLY property {line!r}")
                elements[-1]["props"].append((tok[2], PLY_TYPES[tok[1]], None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise StructureError(f"unknown PLY format {fmt!r}")
    by_name = {e["name"]: e for e in elements}
    if "vertex" not in by_name:
        raise StructureError("PLY file has no 'vertex' element")
    vert = by_name["vertex"]
    face = by_name.get("face")
    check_count(vert["count"], max(limits.max_vertices, limits.max_points), "vertices (declared in the header)")
    if face is not None:
        check_count(face["count"], limits.max_faces, "faces (declared in the header)")
    body = data[body_start:]
    warnings = []
    if fmt == "ascii":
        values = _ply_ascii(body, elements)
    else:
        values, used = binary_columns(body, elements, "<" if fmt == "binary_little_endian" else ">")
        if len(body) - used > 2:  # more than a trailing line break
            warnings.append(f"{len(body) - used} bytes after the elements the header declares were ignored")
    vv = values["vertex"]
    for c in ("x", "y", "z"):
        if c not in vv:
            raise StructureError(f"PLY vertex element has no '{c}' property")
    xyz = np.stack([vv["x"], vv["y"], vv["z"]], axis=1).astype(np.float64)
    normals, sensors = normals_and_sensors(vv)
    if face is not None and face["count"] > 0:
        fv = values["face"]
        key = "vertex_indices" if "vertex_indices" in fv else ("vertex_index" if "vertex_index" in fv else None)
        if key is None:
            raise StructureError("PLY face element has no 'vertex_indices' list")
        f, n_poly = _triangulate_lists(fv[key])
        warnings += [f"{n_poly} polygons triangulated"] if n_poly else []
        return RawGeometry(vertices=xyz, faces=f, warnings=warnings)
    return RawGeometry(points=xyz, normals=normals, sensors=sensors, warnings=warnings)


def _triangulate_lists(lists) -> tuple[np.ndarray, int]:
    """Face lists (a (F, k) array or a list of 1-D arrays) -> ``(F', 3)`` triangle fans."""
    if isinstance(lists, np.ndarray) and lists.ndim == 2:
        k = lists.shape[1]
        if k < 3:
            raise StructureError(f"faces have only {k} vertices")
        fan = np.concatenate([lists[:, [0, j, j + 1]] for j in range(1, k - 1)], axis=0) if k > 3 else lists
        return fan.astype(np.int64), (len(lists) if k > 3 else 0)
    out: list[list[int]] = []
    n_poly = 0
    for i, row in enumerate(lists):
        if len(row) < 3:
            raise StructureError(f"face {i} has only {len(row)} vertices")
        if len(row) > 3:
            n_poly += 1
        out.extend([row[0], row[j], row[j + 1]] for j in range(1, len(row) - 1))
    return np.array(out, dtype=np.int64).reshape(-1, 3), n_poly


def _truncated(element: dict, got: int | None = None) -> StructureError:
    what = f" (only {got} could be read)" if got is not None else ""
    return StructureError(
        f"the header declares {element['count']} {element['name']} elements but the "
        f"body ends early{what}; the file is truncated"
    )


def _ply_ascii(body: bytes, elements: list[dict]) -> dict:
    tokens = body.split()
    pos = 0
    out = {}
    for e in elements:
        props = e["props"]
        n = e["count"]
        scalar_only = all(p[2] is None for p in props)
        if scalar_only:
            need = n * len(props)
            if pos + need > len(tokens):
                raise _truncated(e, (len(tokens) - pos) // max(len(props), 1))
            arr = np.array(tokens[pos : pos + need], dtype=np.float64).reshape(n, len(props))
            pos += need
            out[e["name"]] = {p[0]: arr[:, i] for i, p in enumerate(props)}
            continue
        cols: dict[str, list] = {p[0]: [] for p in props}
        for row in range(n):
            for name, _, item in props:
                if pos >= len(tokens):
                    raise _truncated(e, row)
                if item is None:
                    cols[name].append(float(tokens[pos]))
                    pos += 1
                else:
                    k = int(tokens[pos])
                    if k < 0 or pos + 1 + k > len(tokens):
                        raise _truncated(e, row)
                    cols[name].append([int(t) for t in tokens[pos + 1 : pos + 1 + k]])
                    pos += 1 + k
        out[e["name"]] = {
            name: (np.array(v) if props[i][2] is None else _maybe_rect(v)) for i, (name, v) in enumerate(cols.items())
        }
    if pos < len(tokens):
        counts = ", ".join(f"{e['count']} {e['name']}" for e in elements)
        raise StructureError(
            f"the header declares {counts} elements but the body holds "
            f"{len(tokens) - pos} more values; the counts are wrong"
        )
    return out


def _maybe_rect(lists: list) -> Any:
    if lists and all(len(x) == len(lists[0]) for x in lists):
        return np.array(lists, dtype=np.int64).reshape(len(lists), len(lists[0]))
    return lists


def binary_columns(body: bytes, elements: list[dict], endian: str) -> tuple[dict, int]:
    """Element columns of a binary PLY body and how many bytes they took."""
    pos = 0
    out = {}
    for e in elements:
        props = e["props"]
        n = e["count"]
        if all(p[2] is None for p in props):
            dt = np.dtype([(p[0], endian + p[1]) for p in props])
            if pos + n * dt.itemsize > len(body):
                raise _truncated(e, (len(body) - pos) // max(dt.itemsize, 1))
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            pos += n * dt.itemsize
            out[e["name"]] = {p[0]: arr[p[0]] for p in props}
            continue
        if n == 0:
            out[e["name"]] = {p[0]: np.zeros((0, 3), dtype=np.int64) for p in props}
            continue
        # Fast path: every list has the same length as the first row's.
        lens: list[int | None] = []
        probe = pos
        for name, t, item in props:
            if item is None:
                probe += np.dtype(t).itemsize
                lens.append(None)
            else:
                if probe + np.dtype(t).itemsize > len(body):
                    raise _truncated(e, 0)
                k = int(np.frombuffer(body, dtype=endian + t, count=1, offset=probe)[0])
                lens.append(k)
                probe += np.dtype(t).itemsize + k * np.dtype(item).itemsize
        fields: list[tuple] = []
        for (name, t, item), length in zip(props, lens):
            if item is None:
                fields.append((name, endian + t))
            else:
                fields.append((name + "__n", endian + t))
                fields.append((name, endian + item, (length,)))
        dt = np.dtype(fields)
        if pos + n * dt.itemsize <= len(body):
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            uniform = all(np.all(arr[name + "__n"] == k) for (name, _, item), k in zip(props, lens) if item)
        else:
            uniform = False
        if uniform:
            pos += n * dt.itemsize
            out[e["name"]] = {p[0]: arr[p[0]] for p in props}
            continue
        cols: dict[str, list] = {p[0]: [] for p in props}
        for row in range(n):
            for name, t, item in props:
                size = np.dtype(t).itemsize
                if pos + size > len(body):
                    raise _truncated(e, row)
                val = np.frombuffer(body, dtype=endian + t, count=1, offset=pos)[0]
                pos += size
                if item is None:
                    cols[name].append(val)
                else:
                    k = int(val)
                    isz = np.dtype(item).itemsize
                    if k < 0 or pos + k * isz > len(body):
                        raise _truncated(e, row)
                    cols[name].append(np.frombuffer(body, dtype=endian + item, count=k, offset=pos).astype(np.int64))
                    pos += k * isz
        out[e["name"]] = {name: (np.array(v) if props[i][2] is None else v) for i, (name, v) in enumerate(cols.items())}
    return out, pos
