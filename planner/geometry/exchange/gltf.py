"""glTF 2.0 / GLB reader: embedded buffers only (external URIs are never followed); no Draco / meshopt."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

from planner.geometry.exchange.common import RawGeometry, StructureError, StructureLimits, check_count, check_finite


_GLTF_COMPONENT = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_GLTF_ALLOWED_REQUIRED = ("KHR_mesh_quantization", "KHR_materials_", "KHR_texture_transform")


def read_glb(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    if data[:4] != b"glTF":
        if data.lstrip()[:1] == b"{":
            return read_gltf(data, limits=limits, path=path)
        raise StructureError("not a GLB file (missing the 'glTF' magic)")
    if len(data) < 20:
        raise StructureError("GLB file is too short for its header")
    _, version, length = struct.unpack("<4sII", data[:12])
    if version != 2:
        raise StructureError(f"GLB version {version} is not supported (only glTF 2.0)")
    if length != len(data):
        raise StructureError(f"GLB header declares {length} bytes but the file has {len(data)}; truncated")
    pos = 12
    doc = None
    binary = None
    while pos + 8 <= len(data):
        clen, ctype = struct.unpack("<II", data[pos : pos + 8])
        if pos + 8 + clen > len(data):
            raise StructureError(f"GLB chunk at byte {pos} declares {clen} bytes, past the end of the file")
        chunk = data[pos + 8 : pos + 8 + clen]
        if ctype == 0x4E4F534A and doc is None:
            doc = json.loads(chunk.decode("utf-8"))
        elif ctype == 0x004E4942 and binary is None:
            binary = chunk
        pos += 8 + clen
    if doc is None:
        raise StructureError("GLB file has no JSON chunk")
    return _gltf_geometry(doc, binary, path=path, limits=limits)


def read_gltf(data: bytes, *, limits: StructureLimits, path: Path) -> RawGeometry:
    if data[:4] == b"glTF":
        return read_glb(data, limits=limits, path=path)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StructureError(f"not a glTF file (invalid JSON: {exc})") from None
    return _gltf_geometry(doc, None, path=path, limits=limits)


def _gltf_buffer(buf: dict, index: int, binary: bytes | None, path: Path) -> bytes:
    uri = buf.get("uri")
    if uri is None:
        if index != 0 or binary is None:
            raise StructureError(f"buffer {index} has no data (no uri and no GLB binary chunk)")
        data = binary
    elif uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        if ";base64" not in head:
            raise StructureError(f"buffer {index}: only base64 data URIs are supported")
        data = base64.b64decode(payload, validate=False)
    else:
        # External references are never followed (no network, no file system look-ups).
        raise StructureError(
            f"buffer {index} refers to an external resource {uri[:80]!r}; external "
            "references are never followed: export a .glb or a glTF with embedded buffers"
        )
    need = int(buf.get("byteLength", len(data)))
    if need > len(data):
        raise StructureError(f"buffer {index} declares {need} bytes but holds {len(data)}; truncated")
    return data


def _gltf_accessor(doc: dict, index: int, buffers: list, cache: dict) -> np.ndarray:
    if index in cache:
        return cache[index]
    acc = doc["accessors"][index]
    if "sparse" in acc:
        raise StructureError(f"accessor {index} is sparse, which is not supported")
    width = _GLTF_WIDTH[acc["type"]]
    ctype = _GLTF_COMPONENT.get(acc["componentType"])
    if ctype is None:
        raise StructureError(f"accessor {index} has unknown componentType {acc['componentType']}")
    count = int(acc["count"])
    if count < 0:
        raise StructureError(f"accessor {index} has a negative count")
    if "bufferView" not in acc:
        out = np.zeros((count, width))
        cache[index] = out
        return out
    view = doc["bufferViews"][acc["bufferView"]]
    buf = buffers[view["buffer"]]
    v_off = int(view.get("byteOffset", 0))
    v_len = int(view["byteLength"])
    if v_off < 0 or v_off + v_len > len(buf):
        raise StructureError(
            f"bufferView {acc['bufferView']} spans bytes {v_off}-{v_off + v_len} but buffer "
            f"{view['buffer']} has {len(buf)} bytes"
        )
    item = np.dtype("<" + ctype).itemsize
    elem = item * width
    stride = int(view.get("byteStride", elem) or elem)
    a_off = int(acc.get("byteOffset", 0))
    need = a_off + (stride * (count - 1) + elem if count else 0)
    if a_off < 0 or need > v_len:
        raise StructureError(f"accessor {index} needs {need} bytes but its bufferView has {v_len}")
    raw = np.frombuffer(buf, dtype=np.uint8, count=v_len, offset=v_off)[a_off : a_off + need]
    if stride == elem:
        arr = np.frombuffer(raw.tobytes(), dtype="<" + ctype).reshape(count, width)
    else:
        arr = np.lib.stride_tricks.as_strided(
            np.frombuffer(raw.tobytes() + b"\0" * elem, dtype=np.uint8), shape=(count, elem), strides=(stride, 1)
        )
        arr = np.frombuffer(arr.copy().tobytes(), dtype="<" + ctype).reshape(count, width)
    arr = arr.astype(np.float64) if ctype == "f4" or acc.get("normalized") else arr.astype(np.int64)
    if acc.get("normalized") and ctype != "f4":
        info = np.iinfo(np.dtype(ctype))
        arr = np.maximum(arr / info.max, -1.0)
    cache[index] = arr
    return arr


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
    t = np.asarray(node.get("translation", [0, 0, 0]), dtype=np.float64)
    x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), dtype=np.float64)
    s = np.asarray(node.get("scale", [1, 1, 1]), dtype=np.float64)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def _gltf_geometry(doc: dict, binary: bytes | None, *, path: Path, limits: StructureLimits) -> RawGeometry:
    if not isinstance(doc, dict):
        raise StructureError("glTF JSON is not an object")
    version = str(doc.get("asset", {}).get("version", ""))
    if not version.startswith("2"):
        raise StructureError(f"glTF version {version or '(missing)'} is not supported (only 2.0)")
    required = doc.get("extensionsRequired", []) or []
    for ext in required:
        if "draco" in ext.lower() or "meshopt" in ext.lower():
            kind = "Draco" if "draco" in ext.lower() else "meshopt"
            raise StructureError(
                f"the file requires {kind} mesh compression ({ext}), which is not "
                "supported; export it without mesh compression"
            )
        if not ext.startswith(_GLTF_ALLOWED_REQUIRED):
            raise StructureError(f"the file requires the unsupported glTF extension {ext}")
    buffers = [_gltf_buffer(b, i, binary, path) for i, b in enumerate(doc.get("buffers", []))]
    meshes = doc.get("meshes", [])
    nodes = doc.get("nodes", [])
    instances: list[tuple[int, np.ndarray]] = []
    scenes = doc.get("scenes")
    if scenes:
        roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
        stack = [(int(r), np.eye(4), 0) for r in roots]
        visits = 0
        while stack:
            ni, parent, depth = stack.pop()
            visits += 1
            if depth > 64 or visits > 100_000:
                raise StructureError("glTF node hierarchy is cyclic or too deep")
            node = nodes[ni]
            world = parent @ _node_matrix(node)
            if "mesh" in node:
                instances.append((int(node["mesh"]), world))
            stack.extend((int(c), world, depth + 1) for c in node.get("children", []))
    else:
        instances = [(i, np.eye(4)) for i in range(len(meshes))]
    cache: dict = {}
    all_v, all_f = [], []
    offset = 0
    skipped = 0
    for mi, world in instances:
        for prim in meshes[mi].get("primitives", []):
            mode = int(prim.get("mode", 4))
            if "extensions" in prim and any("draco" in k.lower() for k in prim["extensions"]):
                raise StructureError("a primitive uses Draco compression, which is not supported")
            if mode not in (4, 5, 6):
                skipped += 1
                continue
            pos = _gltf_accessor(doc, int(prim["attributes"]["POSITION"]), buffers, cache)[:, :3]
            if "indices" in prim:
                idx = _gltf_accessor(doc, int(prim["indices"]), buffers, cache).ravel().astype(np.int64)
            else:
                idx = np.arange(len(pos), dtype=np.int64)
            if mode == 4:
                tri = idx[: len(idx) // 3 * 3].reshape(-1, 3)
            elif mode == 5:  # strip: alternate winding
                k = np.arange(max(len(idx) - 2, 0))
                tri = np.stack([idx[k], idx[k + 1 + (k % 2)], idx[k + 2 - (k % 2)]], axis=1)
            else:  # fan
                k = np.arange(1, max(len(idx) - 1, 1))
                tri = (
                    np.stack([np.full(len(k), idx[0]), idx[k], idx[k + 1]], axis=1)
                    if len(idx) >= 3
                    else np.zeros((0, 3), np.int64)
                )
            bad = (tri < 0) | (tri >= len(pos))
            if bad.any():
                i = int(np.argmax(bad.any(axis=1)))
                raise StructureError(
                    f"mesh {mi}: face {i} refers to vertex {int(tri[i][bad[i]][0])} but the "
                    f"primitive has {len(pos)} vertices"
                )
            check_finite(pos, "vertex")
            pw = pos @ world[:3, :3].T + world[:3, 3]
            if np.linalg.det(world[:3, :3]) < 0:
                tri = tri[:, ::-1]
            all_v.append(pw)
            all_f.append(tri + offset)
            offset += len(pw)
            check_count(offset, limits.max_vertices, "vertices")
    if not all_v:
        raise StructureError("the glTF file contains no triangle meshes")
    warnings = [f"{skipped} non-triangle primitives (points/lines) ignored"] if skipped else []
    return RawGeometry(vertices=np.concatenate(all_v), faces=np.concatenate(all_f), warnings=warnings)
