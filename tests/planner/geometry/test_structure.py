"""Structure loading: every format round-trips, broken files give one clear StructureError,
unit scale / up axis / recentring, and the report."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from planner.geometry.structure import Structure, StructureError, StructureLimits, load_structure

ROOT = Path(__file__).resolve().parents[3]


def _sphere() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    m.apply_translation([1.0, -2.0, 3.0])
    return m


def _same_mesh(s: Structure, ref: trimesh.Trimesh, tol: float = 1e-5) -> None:
    assert s.kind == "mesh"
    assert len(s.faces) == len(ref.faces)
    assert s.area == pytest.approx(ref.area, rel=1e-5)
    np.testing.assert_allclose(s.bounds, ref.bounds, atol=tol)
    # Same triangles: compare the sorted face centroids.
    got = np.sort(s.vertices[s.faces].mean(axis=1).round(4), axis=0)
    want = np.sort(ref.triangles.mean(axis=1).round(4), axis=0)
    np.testing.assert_allclose(got, want, atol=10 * tol)
    # Winding survives: outward-pointing normals of the sphere stay outward.
    c = s.vertices[s.faces].mean(axis=1)
    nrm = np.cross(
        s.vertices[s.faces[:, 1]] - s.vertices[s.faces[:, 0]], s.vertices[s.faces[:, 2]] - s.vertices[s.faces[:, 0]]
    )
    assert (np.einsum("ij,ij->i", nrm, c - ref.center_mass) > 0).all()


# ------------------------------------------------------------------------------ round trips


@pytest.mark.parametrize(
    "ext,kwargs",
    [
        ("stl", {}),
        ("stl_ascii", {}),
        ("obj", {}),
        ("ply", {"encoding": "binary"}),
        ("ply", {"encoding": "ascii"}),
        ("off", {}),
        ("glb", {}),
    ],
)
def test_mesh_round_trip(tmp_path, ext, kwargs):
    ref = _sphere()
    suffix = "stl" if ext == "stl_ascii" else ext
    path = tmp_path / f"sphere.{suffix}"
    data = ref.export(file_type=ext, **kwargs)
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    s = load_structure(path)
    _same_mesh(s, ref)
    assert s.is_watertight
    assert s.name == "sphere"


def test_gltf_embedded_loads_and_sidecar_buffer_is_refused(tmp_path):
    ref = _sphere()
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(ref), embed_buffers=True)
    (tmp_path / "embedded.gltf").write_bytes(files["model.gltf"])
    _same_mesh(load_structure(tmp_path / "embedded.gltf"), ref)
    # Even a buffer file next to the .gltf is an external reference: never read.
    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(ref), embed_buffers=False)
    for name, blob in files.items():
        (tmp_path / name).write_bytes(blob)
    with pytest.raises(StructureError, match="external resource 'gltf_buffer_.*never followed"):
        load_structure(tmp_path / "model.gltf")


def test_obj_with_tabs_quads_and_negative_indices(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text(
        "# a unit square as one quad\n  v\t0 0 0\nv 1 0 0\nv 1 1 0 1.0\nv 0 1 0\nvn 0 0 1\nf\t-4//1 -3//1 -2//1 -1//1\n"
    )
    s = load_structure(path)
    assert len(s.faces) == 2 and s.area == pytest.approx(1.0)
    assert any("1 polygons triangulated" in w for w in s.warnings)


def test_gltf_node_transform_is_applied(tmp_path):
    ref = _sphere()
    scene = trimesh.Scene()
    moved = np.eye(4)
    moved[:3, 3] = [10.0, 0.0, 0.0]
    scene.add_geometry(ref, transform=moved)
    (tmp_path / "moved.glb").write_bytes(scene.export(file_type="glb"))
    s = load_structure(tmp_path / "moved.glb")
    np.testing.assert_allclose(s.bounds, ref.bounds + [10.0, 0.0, 0.0], atol=1e-5)


def _cloud(n: int = 500, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * [3.0, 2.0, 1.0] + [5.0, -1.0, 2.0]


@pytest.mark.parametrize(
    "ext,opts",
    [
        ("ply", {}),
        ("ply", {"write_ascii": True}),
        ("pcd", {}),
        ("pcd", {"write_ascii": True}),
        ("pcd", {"compressed": True}),
        ("xyz", {}),
        ("pts", {}),
    ],
)
def test_point_cloud_round_trip(tmp_path, ext, opts):
    pts = _cloud()
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts)
    path = tmp_path / f"cloud.{ext}"
    assert o3d.io.write_point_cloud(str(path), pc, **opts)
    s = load_structure(path)
    assert s.kind == "points"
    assert len(s.points) == len(pts)
    tol = 1e-5 if ext in ("ply",) and not opts else 1e-4  # float32 / 10-digit text
    np.testing.assert_allclose(s.points, pts, atol=tol * np.abs(pts).max())
    assert any("no normals" in w for w in s.warnings)


def _las(
    points: np.ndarray,
    *,
    minor: int = 2,
    fmt: int = 1,
    scale: float = 0.001,
    offset=(1000.0, 2000.0, 0.0),
    truncate: int = 0,
) -> bytes:
    """A minimal uncompressed LAS file (public header, no VLRs) as the specification lays it out."""
    rec_len = {1: 28, 6: 30}[fmt]
    header_size = 375 if minor >= 4 else 227
    head = bytearray(header_size)
    head[0:4] = b"LASF"
    head[24], head[25] = 1, minor
    struct.pack_into("<HI", head, 94, header_size, header_size)
    struct.pack_into("<BHI", head, 104, fmt, rec_len, 0 if minor >= 4 else len(points))
    struct.pack_into("<3d", head, 131, scale, scale, scale)
    struct.pack_into("<3d", head, 155, *offset)
    if minor >= 4:
        struct.pack_into("<Q", head, 247, len(points))
    ijk = np.round((points - np.asarray(offset)) / scale).astype("<i4")
    rec = np.zeros((len(points), rec_len), dtype=np.uint8)
    rec[:, :12] = ijk.view(np.uint8).reshape(len(points), 12)
    body = rec.tobytes()
    return bytes(head) + (body[:-truncate] if truncate else body)


def _laz_bits(las: bytes, count: int | None = None) -> bytes:
    """The LAS file with the LAZ compression bit set (its body is then not valid LAZ data)."""
    out = bytearray(las)
    out[104] |= 0x80
    if count is not None:
        struct.pack_into("<I", out, 107, count)
    return bytes(out)


@pytest.mark.parametrize("minor,fmt", [(2, 1), (4, 6)])
def test_las_point_cloud(tmp_path, minor, fmt):
    pts = _cloud(200) + [1000.0, 2000.0, 0.0]
    path = tmp_path / "scan.las"
    path.write_bytes(_las(pts, minor=minor, fmt=fmt))
    s = load_structure(path, recentre=True)
    assert s.kind == "points" and len(s.points) == 200
    want = pts - [0.5 * (pts[:, 0].min() + pts[:, 0].max()), 0.5 * (pts[:, 1].min() + pts[:, 1].max()), pts[:, 2].min()]
    np.testing.assert_allclose(s.points, want, atol=1.01e-3)  # millimetre quantisation (point and shift)


def test_point_cloud_normals_are_read(tmp_path):
    pts = _cloud(300)
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts)
    pc.normals = o3d.utility.Vector3dVector(nrm)
    for ext in ("ply", "pcd"):
        path = tmp_path / f"n.{ext}"
        o3d.io.write_point_cloud(str(path), pc)
        s = load_structure(path)
        np.testing.assert_allclose(s.normals, nrm, atol=1e-5)
    np.savetxt(tmp_path / "n.xyz", np.hstack([pts, nrm]))
    np.testing.assert_allclose(load_structure(tmp_path / "n.xyz").normals, nrm, atol=1e-6)


def test_mesh_ply_without_faces_becomes_point_cloud(tmp_path):
    pts = _cloud(50)
    path = tmp_path / "verts.off"
    path.write_text("OFF\n50 0 0\n" + "\n".join(" ".join(map(str, p)) for p in pts) + "\n")
    s = load_structure(path)
    assert s.kind == "points" and len(s.points) == 50
    assert any("no faces" in w for w in s.warnings)


# ------------------------------------------------------------------------------ options


def test_unit_scale_up_axis_and_recentre(tmp_path):
    box = trimesh.creation.box(extents=[2000.0, 4000.0, 6000.0])  # millimetres
    box.apply_translation([10_000.0, 20_000.0, 30_000.0])
    path = tmp_path / "box_mm.stl"
    path.write_bytes(box.export(file_type="stl"))
    s = load_structure(path, scale=0.001)
    np.testing.assert_allclose(s.extent, [2.0, 4.0, 6.0], atol=1e-6)
    np.testing.assert_allclose(s.bounds[0], [9.0, 18.0, 27.0], atol=1e-6)
    # y-up file: its y (4 m) becomes z, its z becomes -y; a right-handed rotation.
    y = load_structure(path, scale=0.001, up_axis="y")
    np.testing.assert_allclose(y.extent, [2.0, 6.0, 4.0], atol=1e-6)
    np.testing.assert_allclose(y.bounds[0], [9.0, -33.0, 18.0], atol=1e-6)
    assert y.area == pytest.approx(s.area)
    v = y.vertices[y.faces]
    signed_volume = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    assert signed_volume == pytest.approx(48.0, rel=1e-6)  # winding stays outward
    # Recentring: footprint centre at x = y = 0, lowest point at z = 0.
    r = load_structure(path, scale=0.001, up_axis="y", recentre=True)
    np.testing.assert_allclose(r.bounds, [[-1.0, -3.0, 0.0], [1.0, 3.0, 4.0]], atol=1e-6)


def test_bad_options(tmp_path):
    path = tmp_path / "s.stl"
    path.write_bytes(_sphere().export(file_type="stl"))
    with pytest.raises(StructureError, match="scale must be a positive"):
        load_structure(path, scale=-1)
    with pytest.raises(StructureError, match="scale must be a positive"):
        load_structure(path, scale=float("nan"))
    with pytest.raises(StructureError, match="up_axis"):
        load_structure(path, up_axis="x")
    with pytest.raises(StructureError, match="file not found"):
        load_structure(tmp_path / "missing.stl")
    with pytest.raises(StructureError, match="not a regular file"):
        load_structure(tmp_path)
    # The file type can be forced when the extension is wrong.
    other = tmp_path / "s.bin"
    other.write_bytes(path.read_bytes())
    assert load_structure(other, file_type="stl").kind == "mesh"


# ------------------------------------------------------------------------------ report


def test_report_and_warnings(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 2, 2]], dtype=float)
    # Three real triangles and one degenerate (repeated vertex).
    path = tmp_path / "open.off"
    path.write_text(
        "OFF\n5 4 0\n" + "\n".join(" ".join(map(str, p)) for p in v) + "\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 1 4\n"
    )
    s = load_structure(path)
    rep = s.report()
    assert rep["kind"] == "mesh" and rep["faces"] == 3 and rep["vertices"] == 5
    assert rep["surface_area_m2"] == pytest.approx(1.5)
    assert rep["watertight"] is False
    assert rep["bounds_min"] == [0, 0, 0] and rep["bounds_max"] == [1, 1, 1]  # unused vertex ignored
    assert any("1 degenerate" in w for w in rep["warnings"])
    json.dumps(rep)  # serialisable as is

    closed = tmp_path / "closed.stl"
    closed.write_bytes(_sphere().export(file_type="stl"))
    rep = load_structure(closed).report()
    assert rep["watertight"] is True and rep["warnings"] == []


# ------------------------------------------------------------------------------ broken files

_BAD_FILES_SCRIPT = textwrap.dedent("""
    import json, sys, types

    class _Poison(types.ModuleType):
        def __getattr__(self, name):
            raise RuntimeError("open3d was called on a bad file (" + name + ")")

    sys.modules["open3d"] = _Poison("open3d")  # any use of open3d fails loudly
    from planner.geometry.structure import StructureError, StructureLimits, load_structure

    out = {}
    for path in sys.argv[1:]:
        try:
            load_structure(path, limits=StructureLimits(max_vertices=1_000_000, max_faces=1_000_000,
                                                        max_points=1_000_000))
            out[path] = ["loaded", ""]
        except StructureError as exc:
            out[path] = ["StructureError", str(exc)]
        except BaseException as exc:  # noqa: BLE001 - report anything else as a failure
            out[path] = [type(exc).__name__, str(exc)]
    print(json.dumps(out))
""")


def _ply_header(n_vertex: int, n_face: int | None, fmt: str = "binary_little_endian") -> bytes:
    h = f"ply\nformat {fmt} 1.0\nelement vertex {n_vertex}\nproperty float x\nproperty float y\nproperty float z\n"
    if n_face is not None:
        h += f"element face {n_face}\nproperty list uchar int vertex_indices\n"
    return (h + "end_header\n").encode()


def _glb(doc: dict, binary: bytes) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _triangle_doc(count: int, uri: str | None = None, required=None) -> dict:
    buf = {"byteLength": 36}
    if uri is not None:
        buf["uri"] = uri
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [buf],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    }
    if required:
        doc["extensionsRequired"] = required
        doc["extensionsUsed"] = required
    return doc


_TRI = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype="<f4").tobytes()

# name -> (file bytes, a phrase the message must contain)
BROKEN = {
    "empty.stl": (b"", "file is empty"),
    "garbage.stl": (bytes(range(256)) * 3, "STL"),
    "garbage.ply": (b"\x89PNG\r\n\x1a\n" + bytes(200), "missing the 'ply' magic"),
    "garbage.obj": (b"\x00\x01\x02binary" * 20, "binary data in an OBJ"),
    "garbage.glb": (b"glTF" + bytes(30), "GLB"),
    "nan.obj": (b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n", "vertex 1 has a non-finite coordinate"),
    "inf.ply": (
        _ply_header(3, 1, "ascii") + b"0 0 0\n1 0 0\n0 inf 0\n3 0 1 2\n",
        "vertex 2 has a non-finite coordinate",
    ),
    "nan_points.xyz": (b"0 0 0\n1 1 1\nnan 2 2\n", "point 2 has a non-finite coordinate"),
    "face_range.off": (
        b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 999999\n",
        "face 0 refers to vertex 999999 but the file has 3 vertices",
    ),
    "face_range.ply": (
        _ply_header(3, 2) + _TRI + struct.pack("<Biii", 3, 0, 1, 2) + struct.pack("<Biii", 3, 0, 2, 7),
        "face 1 refers to vertex 7 but the file has 3 vertices",
    ),
    "face_range.obj": (
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 12\n",
        "face 1 refers to vertex 12 but the file has 3 vertices",
    ),
    "too_long.ply": (_ply_header(3, 1, "ascii") + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 2\n", "4 more values"),
    "truncated.ply": (_ply_header(1000, 10) + _TRI, "declares 1000 vertex elements but the body ends early"),
    "truncated.stl": (b"\0" * 80 + struct.pack("<I", 500) + bytes(50 * 3), "declares 500 triangles"),
    "truncated.off": (b"OFF\n8 12 0\n0 0 0\n1 0 0\n", "declares 8 vertices and 12 faces"),
    "too_long.off": (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n1 1 1\n", "the counts are wrong"),
    "truncated.pcd": (
        b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100\nHEIGHT 1\n"
        b"POINTS 100\nDATA binary\n" + bytes(12 * 10),
        "declares 100 points",
    ),
    "count_mismatch.pts": (b"10\n0 0 0\n1 1 1\n", "declares 10 points but the file has 2 rows"),
    "degenerate.obj": (b"v 0 0 0\nv 1 1 1\nv 2 2 2\nv 3 3 3\nf 1 2 3\nf 2 3 4\n", "all 2 faces are degenerate"),
    "huge.ply": (_ply_header(10**12, 10**12) + _TRI, "more than the limit"),
    "huge.off": (b"OFF\n99999999999 1 0\n0 0 0\n", "more than the limit"),
    "huge.pcd": (
        b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 4000000000\nHEIGHT 1\nPOINTS 4000000000\n"
        b"DATA binary\n" + bytes(12),
        "more than the limit",
    ),
    "truncated.las": (_las(np.ones((10, 3)) * [1, 2, 3], truncate=5), "declares 10 points"),
    "corrupt.laz": (_laz_bits(_las(np.ones((10, 3)) * [1, 2, 3])), "compressed point data is corrupt"),
    "huge.laz": (_laz_bits(_las(np.ones((10, 3))), count=10**9), "more than the limit"),
    "wrong.e57": (b"not an e57 file at all", "missing the 'ASTM-E57' signature"),
    "corrupt.e57": (b"ASTM-E57" + bytes(2000), "cannot be read"),
    "model.fbx": (b"Kaydara FBX Binary", "unsupported file type .fbx"),
    "far_away.xyz": (b"0 0 0\n1e12 0 0\n", "beyond the"),
    "three_points.xyz": (b"0 0 0\n1 0 0\n0 1 0\n", "only 3 points; a point cloud needs at least 10"),
    "glb_accessor_too_long.glb": (_glb(_triangle_doc(10_000), _TRI), "accessor 0 needs 120000 bytes"),
    "http.gltf": (json.dumps(_triangle_doc(3, "http://example.com/evil.bin")).encode(), "external resource"),
    "file_uri.gltf": (json.dumps(_triangle_doc(3, "file:///etc/passwd")).encode(), "external resource"),
    "parent.gltf": (json.dumps(_triangle_doc(3, "../secret.bin")).encode(), "external resource"),
    "draco.glb": (_glb(_triangle_doc(3, required=["KHR_draco_mesh_compression"]), _TRI), "Draco"),
    "meshopt.glb": (_glb(_triangle_doc(3, required=["EXT_meshopt_compression"]), _TRI), "meshopt"),
}


def test_broken_files_give_clear_errors_without_touching_open3d(tmp_path):
    """Run in a child process with open3d poisoned: every bad file must raise StructureError
    naming the file and the problem, before any geometry library sees it."""
    paths = []
    for name, (data, _) in BROKEN.items():
        (tmp_path / name).write_bytes(data)
        paths.append(str(tmp_path / name))
    proc = subprocess.run(
        [sys.executable, "-c", _BAD_FILES_SCRIPT, *paths], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert proc.returncode == 0, proc.stderr  # no crash, no segfault
    results = json.loads(proc.stdout)
    assert len(BROKEN) >= 8
    for name, (_, phrase) in BROKEN.items():
        kind, message = results[str(tmp_path / name)]
        assert kind == "StructureError", (name, kind, message)
        assert message.startswith(name + ": "), (name, message)
        assert phrase in message, (name, message)
        assert "\n" not in message


def test_limits_are_enforced(tmp_path):
    path = tmp_path / "s.stl"
    path.write_bytes(_sphere().export(file_type="stl"))
    with pytest.raises(StructureError, match="more than the limit of 100"):
        load_structure(path, limits=StructureLimits(max_faces=100))
    with pytest.raises(StructureError, match="larger than the"):
        load_structure(path, limits=StructureLimits(max_bytes=100))
    with pytest.raises(StructureError, match="wrong unit scale"):
        load_structure(path, scale=1e5)  # 4 m sphere in "hm" -> 400 km across
    with pytest.raises(StructureError, match="only .* m across"):
        load_structure(path, scale=1e-5)


def test_binary_ply_with_trailing_bytes_warns(tmp_path):
    path = tmp_path / "tail.ply"
    path.write_bytes(_sphere().export(file_type="ply") + b"\0" * 40)
    s = load_structure(path)
    assert len(s.faces) == len(_sphere().faces)
    assert any("40 bytes after the elements" in w for w in s.warnings)


def test_pcd_nan_returns_are_dropped(tmp_path):
    rows = "\n".join(["nan nan nan"] + [f"{i} {i % 3} {i % 5}" for i in range(12)])
    path = tmp_path / "scan.pcd"
    path.write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 13\nHEIGHT 1\n"
        f"POINTS 13\nDATA ascii\n{rows}\n"
    )
    s = load_structure(path)
    assert len(s.points) == 12
    assert any("1 NaN points" in w for w in s.warnings)


def test_mutated_files_load_or_fail_cleanly(tmp_path):
    """Random byte flips, truncations and insertions of valid files of every format (fixed
    seed): each one loads or raises StructureError; nothing else, and open3d is never used."""
    rng = np.random.default_rng(0)
    ref = trimesh.creation.icosphere(subdivisions=1)
    seeds = {
        "stl": ref.export(file_type="stl"),
        "ascii.stl": ref.export(file_type="stl_ascii").encode(),
        "obj": ref.export(file_type="obj").encode(),
        "ply": ref.export(file_type="ply"),
        "ascii.ply": ref.export(file_type="ply", encoding="ascii"),
        "off": ref.export(file_type="off").encode(),
        "glb": ref.export(file_type="glb"),
        "gltf": trimesh.exchange.gltf.export_gltf(trimesh.Scene(ref), embed_buffers=True)["model.gltf"],
    }
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(rng.random((100, 3)))
    for ext, opts in (("pcd", {}), ("ascii.pcd", {"write_ascii": True}), ("xyz", {}), ("pts", {})):
        o3d.io.write_point_cloud(str(tmp_path / f"seed.{ext}"), pc, **opts)
        seeds[ext] = (tmp_path / f"seed.{ext}").read_bytes()
    paths = []
    for ext, data in seeds.items():
        for trial in range(30):
            b = bytearray(data)
            if trial % 3 == 0:
                for p in rng.integers(0, len(b), size=rng.integers(1, 10)):
                    b[p] = rng.integers(0, 256)
            elif trial % 3 == 1:
                b = b[: rng.integers(0, len(b))]
            else:
                p = rng.integers(0, len(b))
                b = b[:p] + rng.integers(0, 256, size=rng.integers(1, 50)).astype(np.uint8).tobytes() + b[p:]
            path = tmp_path / f"m{trial}.{ext}"
            path.write_bytes(bytes(b))
            paths.append(str(path))
    proc = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", _BAD_FILES_SCRIPT, *paths],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert len(results) == len(paths) == 360
    other = {p: r for p, r in results.items() if r[0] not in ("loaded", "StructureError")}
    assert not other
    assert sum(r[0] == "StructureError" for r in results.values()) > 100  # the mutations do break files
