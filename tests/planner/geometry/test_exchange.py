"""Scanner formats: LAZ (laspy + lazrs) and E57 (pye57) round trips with scanner positions and
normals, PLY sensor fields, and the unit-plausibility warning (bad files: test_structure.py)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.geometry.structure import StructureError, StructureLimits, load_structure

laspy = pytest.importorskip("laspy")
pytest.importorskip("lazrs")


def _points(n=500, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([0, 0, 0], [10, 6, 20], size=(n, 3))


def _write_las(path, pts, *, sensors=None, normals=None):
    header = laspy.LasHeader(point_format=3, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([1000.0, 2000.0, 0.0])
    extra = []
    if sensors is not None:
        extra += [laspy.ExtraBytesParams(name=f"sensor_{c}", type=np.float64) for c in "xyz"]
    if normals is not None:
        extra += [laspy.ExtraBytesParams(name=f"normal_{c}", type=np.float32) for c in "xyz"]
    if extra:
        header.add_extra_dims(extra)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0] + 1000.0, pts[:, 1] + 2000.0, pts[:, 2]
    for i, c in enumerate("xyz"):
        if sensors is not None:
            las[f"sensor_{c}"] = sensors[:, i]
        if normals is not None:
            las[f"normal_{c}"] = normals[:, i]
    las.write(str(path))
    return path


@pytest.mark.parametrize("ext", ["laz", "las"])
def test_las_and_laz_with_scanner_positions_and_normals(tmp_path, ext):
    pts = _points()
    sensors = np.tile([[-20.0 + 1000.0, 3.0 + 2000.0, 1.6]], (len(pts), 1))
    normals = np.tile([[0.0, 0.0, 2.0]], (len(pts), 1))
    path = _write_las(tmp_path / f"scan.{ext}", pts, sensors=sensors, normals=normals)
    if ext == "laz":
        assert path.read_bytes()[104] & 0x80  # really compressed
    s = load_structure(path, recentre=True)
    assert s.kind == "points" and len(s.points) == len(pts)
    shift = s.points[0] - (pts[0] + [1000.0, 2000.0, 0.0])
    np.testing.assert_allclose(s.points, pts + [1000.0, 2000.0, 0.0] + shift, atol=2e-3)
    np.testing.assert_allclose(s.sensors, sensors + shift, atol=2e-3)  # moved with the points
    np.testing.assert_allclose(s.normals, np.tile([0, 0, 1.0], (len(pts), 1)))


def test_laz_count_is_capped_before_decompression(tmp_path):
    path = _write_las(tmp_path / "big.laz", _points(2000))
    with pytest.raises(StructureError, match="more than the limit of 1000"):
        load_structure(path, limits=StructureLimits(max_points=1000))


def test_e57_scans_with_poses_give_scanner_positions(tmp_path):
    pye57 = pytest.importorskip("pye57")
    path = tmp_path / "site.e57"
    e57 = pye57.E57(str(path), mode="w")
    stations = np.array([[-15.0, 0.0, 1.6], [15.0, 5.0, 1.6]])
    local = [_points(300, seed=1) - [5, 3, 0], _points(200, seed=2) - [5, 3, 0]]
    for where, pts in zip(stations, local):
        e57.write_scan_raw(
            {"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2]},
            translation=where,
            rotation=np.array([1.0, 0.0, 0.0, 0.0]),
        )
    e57.close()
    s = load_structure(path)
    assert len(s.points) == 500
    np.testing.assert_allclose(s.points[:300], local[0] + stations[0], atol=1e-6)
    np.testing.assert_allclose(s.sensors[:300], np.tile(stations[0], (300, 1)))
    np.testing.assert_allclose(s.sensors[300:], np.tile(stations[1], (200, 1)))
    with pytest.raises(StructureError, match="more than the limit"):
        load_structure(path, limits=StructureLimits(max_points=400))


def test_ply_sensor_fields(tmp_path):
    pts = _points(100)
    rec = np.zeros(len(pts), dtype=[(c, "<f4") for c in ("x", "y", "z", "scanner_x", "scanner_y", "scanner_z")])
    for i, c in enumerate("xyz"):
        rec[c] = pts[:, i]
        rec["scanner_" + c] = [5.0, -30.0, 2.0][i]
    head = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 100\n"
        + "".join(f"property float {n}\n" for n in rec.dtype.names)
        + "end_header\n"
    )
    path = tmp_path / "scan.ply"
    path.write_bytes(head.encode() + rec.tobytes())
    s = load_structure(path)
    np.testing.assert_allclose(s.sensors, np.tile([5.0, -30.0, 2.0], (100, 1)))


def test_implausible_size_for_the_unit_warns(tmp_path):
    pts = _points() * 1000.0  # a 20 m structure written in millimetres, read as metres
    path = tmp_path / "mm.xyz"
    np.savetxt(path, pts)
    assert any("unit" in w and "scale=0.001" in w for w in load_structure(path).warnings)
    assert not any("unit" in w for w in load_structure(path, scale=0.001).warnings)
