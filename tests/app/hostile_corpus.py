"""Hostile and broken structure files (issue 8), built in memory: ``CORPUS`` maps a case
name to ``(upload file name, bytes, expected HTTP status)``. The same files feed the API
tests (upload) and the CLI tests (``inspection-planner info``)."""

from __future__ import annotations

import json
import struct

import numpy as np


def _ascii_ply(vertices, faces, *, declared_vertices=None, points_only=False) -> bytes:
    nv = len(vertices) if declared_vertices is None else declared_vertices
    head = [
        "ply",
        "format ascii 1.0",
        f"element vertex {nv}",
        "property float x",
        "property float y",
        "property float z",
    ]
    if not points_only:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    rows = [" ".join(repr(float(v)) for v in p) for p in vertices]
    if not points_only:
        rows += [f"{len(f)} " + " ".join(str(int(i)) for i in f) for f in faces]
    return ("\n".join(head + rows) + "\n").encode()


def _obj(vertices, faces) -> bytes:
    rows = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices] + [
        "f " + " ".join(str(i) for i in f) for f in faces
    ]
    return ("\n".join(rows) + "\n").encode()


def _binary_stl(triangles: np.ndarray, *, declared: int | None = None) -> bytes:
    n = len(triangles) if declared is None else declared
    out = bytearray(b"\0" * 80 + struct.pack("<I", n))
    for tri in triangles:
        out += struct.pack("<12fH", 0, 0, 0, *np.asarray(tri, dtype=np.float32).ravel(), 0)
    return bytes(out)


def _tetra(scale: float = 1.0):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float) * scale
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def _gltf_json(buffer_uri: str | None, *, required_ext: str | None = None, byte_length: int = 36) -> dict:
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": byte_length, **({"uri": buffer_uri} if buffer_uri else {})}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": byte_length}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    }
    if required_ext:
        doc["extensionsUsed"] = [required_ext]
        doc["extensionsRequired"] = [required_ext]
    return doc


def _glb(doc: dict, binary: bytes) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(binary), b"BIN\0") + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def build_corpus() -> dict[str, tuple[str, bytes, int]]:
    v, f = _tetra()
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32).tobytes()
    # An accessor of 1000 vertices over a 36-byte buffer: reads past the end of the file.
    long_accessor = _gltf_json(None, byte_length=36)
    long_accessor["accessors"][0]["count"] = 1000
    corpus = {
        "zip archive": ("structure.zip", b"PK\x03\x04" + b"\0" * 100, 415),
        "bz2 archive": ("structure.bz2", b"BZh91AY&SY" + b"\0" * 100, 415),
        "tar.gz archive": ("structure.tar.gz", b"\x1f\x8b\x08\0" + b"\0" * 100, 415),
        "executable": ("setup.exe", b"MZ\x90\0" + b"\0" * 100, 415),
        "no extension (../../etc/passwd)": ("../../etc/passwd", b"root:x:0:0:root:/root:/bin/bash\n", 415),
        "PNG bytes named .ply": ("image.ply", b"\x89PNG\r\n\x1a\n" + b"\0" * 200, 422),
        "empty file": ("empty.stl", b"", 422),
        "PLY declaring 10^12 vertices": (
            "huge.ply",
            b"ply\nformat binary_little_endian 1.0\nelement vertex "
            b"1000000000000\nproperty float x\nproperty float y\nproperty float z\n"
            b"end_header\n" + b"\0" * 120,
            422,
        ),
        "ASCII PLY with fewer rows than declared": ("short.ply", _ascii_ply(v, f, declared_vertices=50), 422),
        "binary STL declaring 2^32-1 faces": (
            "huge.stl",
            _binary_stl(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]]), declared=2**32 - 1),
            422,
        ),
        "OBJ face index out of range": ("bad_index.obj", _obj(v, [[1, 2, 3], [1, 2, 99]]), 422),
        "PLY face index out of range": ("bad_index.ply", _ascii_ply(v, np.vstack([f, [[0, 1, 40]]])), 422),
        "NaN vertex": (
            "nan.obj",
            _obj(np.vstack([v, [[np.nan, 0, 0]]]), [[1, 3, 2], [1, 2, 4], [1, 4, 3], [2, 3, 4], [1, 2, 5]]),
            422,
        ),
        "Inf vertex": ("inf.ply", _ascii_ply(np.vstack([v[:3], [[np.inf, 0, 1]]]), f), 422),
        "all faces degenerate": (
            "flat.stl",
            _binary_stl(np.array([[[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 0, 0], [0, 0, 0], [0, 0, 0]]])),
            422,
        ),
        "point cloud of 3 points": ("three.xyz", b"0 0 0\n1 0 0\n0 1 0\n", 422),
        "GLB accessor longer than the file": ("long.glb", _glb(long_accessor, tri + b"\0" * 0), 422),
        "glTF with file:// URI": ("ext.gltf", json.dumps(_gltf_json("file:///etc/passwd")).encode(), 422),
        "glTF with http:// URI": ("web.gltf", json.dumps(_gltf_json("http://169.254.169.254/latest")).encode(), 422),
        "glTF requiring Draco": (
            "draco.glb",
            _glb(_gltf_json(None, required_ext="KHR_draco_mesh_compression"), tri),
            422,
        ),
        "glTF requiring meshopt": (
            "meshopt.glb",
            _glb(_gltf_json(None, required_ext="EXT_meshopt_compression"), tri),
            422,
        ),
        "absurd bounding box (1e9 m)": (
            "absurd.obj",
            _obj(_tetra(1e9)[0], [[1, 3, 2], [1, 2, 4], [1, 4, 3], [2, 3, 4]]),
            422,
        ),
    }
    return corpus


CORPUS = build_corpus()
