"""The ``inspection-planner`` console script: ``info`` and ``landmarks`` (run as a real
subprocess), bad input -> non-zero exit with exactly one line on stderr, and what a thesis
``plan`` process imports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree

from planner import _jit
from planner.assets import find_structure
from planner.landmarks import load_landmarks

REPO = Path(__file__).resolve().parents[2]
EXE = Path(sys.executable).with_name("inspection-planner")


def run(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(EXE), *map(str, args)], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_console_script_is_installed():
    assert EXE.is_file()


def test_info_json_and_text(tmp_path):
    path = tmp_path / "box_mm.stl"
    box = trimesh.creation.box(extents=[2000.0, 3000.0, 4000.0])
    path.write_bytes(box.export(file_type="stl"))
    proc = run("info", path, "--scale", "0.001", "--recentre", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["kind"] == "mesh" and report["faces"] == 12 and report["watertight"] is True
    assert report["size_m"] == [2.0, 3.0, 4.0]
    assert report["bounds_min"] == [-1.0, -1.5, 0.0]
    assert report["surface_area_m2"] == pytest.approx(52.0)
    text = run("info", "wind_turbine")  # a demo id works too
    assert text.returncode == 0, text.stderr
    assert "watertight: True" in text.stdout and "faces: 11916" in text.stdout


def test_landmarks_count_to_ply(tmp_path):
    out = tmp_path / "lm.ply"
    proc = run("landmarks", find_structure("thesis_cylinder"), "--count", 150, "--seed", 3, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"150 landmarks -> {out}"
    lm = load_landmarks(out)
    assert len(lm) == 150
    np.testing.assert_allclose(np.linalg.norm(lm.m, axis=1), 1.0, atol=1e-6)
    # Same seed, same file.
    again = tmp_path / "again.ply"
    assert (
        run("landmarks", find_structure("thesis_cylinder"), "--count", 150, "--seed", 3, "--out", again).returncode == 0
    )
    assert again.read_bytes() == out.read_bytes()


def test_landmarks_spacing_to_npz_with_filters(tmp_path):
    out = tmp_path / "lm.npz"
    proc = run("landmarks", "thesis_cylinder_experiment", "--spacing", 0.05, "--height-band", 0.5, 1.1, "--out", out)
    assert proc.returncode == 0, proc.stderr
    lm = load_landmarks(out)
    assert len(lm) > 50 and lm.spacing == pytest.approx(0.05)
    d, _ = cKDTree(lm.q).query(lm.q, k=2)
    assert d[:, 1].min() >= 0.7 * 0.05
    assert lm.q[:, 2].min() >= 0.5 - 1e-6 and lm.q[:, 2].max() <= 1.1 + 1e-6
    boxed = tmp_path / "boxed.npz"
    proc = run(
        "landmarks",
        "thesis_cylinder",
        "--count",
        40,
        "--region",
        0,
        -1,
        0,
        1,
        1,
        1,
        "--drop-downward-below",
        0.1,
        "--out",
        boxed,
    )
    assert proc.returncode == 0, proc.stderr
    lm = load_landmarks(boxed)
    assert len(lm) == 40 and (lm.q[:, 0] >= 0).all()
    assert not ((lm.m[:, 2] < -0.7) & (lm.q[:, 2] < 0.1)).any()


def _one_line_error(proc, phrase: str) -> None:
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert phrase in lines[0], lines[0]
    assert "Traceback" not in proc.stderr


def test_bad_input_gives_one_line(tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 999999\n")
    _one_line_error(run("info", bad), "face 0 refers to vertex 999999 but the file has 3 vertices")
    _one_line_error(run("landmarks", bad, "--count", 10, "--out", tmp_path / "x.ply"), "refers to vertex")
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    _one_line_error(run("info", empty), "file is empty")
    _one_line_error(run("info", tmp_path / "missing.stl"), "file not found")
    # A corrupt compressed PCD goes through open3d (after the size checks): its warnings stay quiet.
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.random.default_rng(0).random((500, 3)))
    pcd = tmp_path / "scan.pcd"
    o3d.io.write_point_cloud(str(pcd), pc, compressed=True)
    data = bytearray(pcd.read_bytes())
    body = data.find(b"binary_compressed\n") + len(b"binary_compressed\n") + 8
    data[body : body + 40] = bytes(range(200, 240))
    pcd.write_bytes(bytes(data))
    _one_line_error(run("info", pcd), "scan.pcd: the compressed PCD body is corrupt")
    _one_line_error(run("info", "no_such_demo"), "file not found")
    cyl = find_structure("thesis_cylinder")
    _one_line_error(run("landmarks", cyl, "--count", 10, "--out", tmp_path / "x.csv"), ".ply or .npz")
    _one_line_error(run("landmarks", cyl, "--count", 0, "--out", tmp_path / "x.ply"), "--count")
    _one_line_error(run("landmarks", cyl, "--spacing", 1e-5, "--out", tmp_path / "x.ply"), "candidate samples")
    _one_line_error(
        run("landmarks", cyl, "--count", 5, "--height-band", 5, 6, "--out", tmp_path / "x.ply"),
        "no part of the surface",
    )
    _one_line_error(run("info", cyl, "--scale", -1), "scale must be a positive")
    _one_line_error(run("landmarks", cyl, "--out", tmp_path / "x.ply"), "one of the arguments --count --spacing")
    assert not (tmp_path / "x.ply").exists()


def test_closed_pipe_stops_quietly():
    # ``inspection-planner info ... | true``: the reader is gone before anything is written.
    proc = subprocess.run(
        f"'{EXE}' info wind_turbine | true; echo ${{PIPESTATUS[0]}}",
        shell=True,
        capture_output=True,
        text=True,
        timeout=120,
        executable="/bin/bash",
    )
    assert proc.stdout.strip() == "141"
    assert proc.stderr == ""


@pytest.mark.parametrize("scenario", ["thesis_ch7_sinusoid", "thesis_ch6_planar"])
def test_a_thesis_plan_process_imports_only_what_it_uses(scenario, tmp_path):
    """``inspection-planner plan`` of a thesis scenario pays only for its own work: none of
    the heavy optional stacks (mesh and point-cloud libraries, plotting, the web app, scipy,
    numba's compiler where the kernels were built ahead of time) and not numpy.ma."""
    script = (
        "import sys, json; from app.cli import main; code = main(sys.argv[1:]); "
        "print(json.dumps(sorted(sys.modules))); sys.exit(code)"
    )
    path = REPO / "assets" / "scenarios" / f"{scenario}.json"
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", script, "plan", str(path), "--out", str(tmp_path / "plan")],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    loaded = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert "planner.plan" in loaded and "numpy" in loaded  # the list is the process's
    heavy = {"open3d", "trimesh", "matplotlib", "fastapi", "scipy", "numpy.ma", "redis", "pyvrp", "highspy"}
    if _jit.aot_kernels() is not None:
        heavy.add("numba")
    assert not heavy & {name.split(".")[0] if name != "numpy.ma" else name for name in loaded}
