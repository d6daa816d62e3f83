"""Building a planning problem: structure, landmarks and agent placement."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from planner.plan import build_problem
from planner.scenario import ScenarioError, load_scenario


def _scenario(tmp_path, mesh, **fields):
    mesh.export(tmp_path / "s.stl")
    doc = {"planner": "orbit", "structure": {"path": "s.stl"}, "landmarks": {"count": 50, "seed": 0}, **fields}
    (tmp_path / "s.json").write_text(json.dumps(doc))
    return load_scenario(tmp_path / "s.json")


def _box():
    box = trimesh.creation.box(extents=(4, 4, 6))
    box.apply_translation([0, 0, 3])
    return box


def test_default_ring_keeps_clearance_and_separation(tmp_path):
    sc = _scenario(tmp_path, _box(), agents={"count": 6}, vehicle={"min_clearance": 3.0, "min_separation": 4.0})
    problem = build_problem(sc)
    assert problem.starts.shape == (6, 3)
    assert problem.surface.distance(problem.starts).min() >= 3.0
    gaps = np.linalg.norm(problem.starts[:, None] - problem.starts[None], axis=2) + np.eye(6) * 1e9
    assert gaps.min() >= 4.0
    # Cameras look at the structure, horizontally.
    to_centre = -problem.starts[:, :2] / np.linalg.norm(problem.starts[:, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ij,ij->i", problem.start_directions[:, :2], to_centre), 1.0)


@pytest.mark.parametrize(
    "start, message",
    [
        ([0, 0, 3], "agents.starts[1]: start is inside the structure"),
        ([2.5, 0, 3], "agents.starts[1]: start is 0.50 m from the structure, closer than vehicle.min_clearance"),
    ],
)
def test_bad_starts_are_rejected_naming_the_entry(tmp_path, start, message):
    sc = _scenario(tmp_path, _box(), agents={"starts": [[10, 0, 1], start]}, vehicle={"min_clearance": 1.0})
    with pytest.raises(ScenarioError) as err:
        build_problem(sc)
    assert str(err.value).startswith(message)


def test_starts_just_above_an_open_plate_are_accepted(tmp_path):
    # The thesis' planar scenario: a floor plate with no inside; starts a millimetre above
    # it (or below it) used to be called "inside" by the ray-parity test.
    plate = trimesh.Trimesh(vertices=[[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], faces=[[0, 1, 2], [0, 2, 3]])
    sc = _scenario(
        tmp_path,
        plate,
        agents={"starts": [[1, 1, 0.5], [-1, 2, -0.5]]},
        vehicle={"min_clearance": 0.1, "min_separation": 0.1},
    )
    problem = build_problem(sc)
    np.testing.assert_allclose(problem.starts, [[1, 1, 0.5], [-1, 2, -0.5]])


def test_ground_contact_faces_are_dropped_by_default(tmp_path):
    box = _box()  # bottom face at z = 0 rests on the ground
    default = build_problem(_scenario(tmp_path, box, landmarks={"count": 400, "seed": 0}))
    kept = build_problem(_scenario(tmp_path, box, landmarks={"count": 400, "seed": 0, "ground_contact_margin": None}))
    assert not (default.m[:, 2] < -0.9).any()
    assert (kept.m[:, 2] < -0.9).sum() >= 5
    with pytest.raises(ScenarioError, match="landmarks.ground_contact_margin: must be >= 0"):
        _scenario(tmp_path, box, landmarks={"ground_contact_margin": -1})


def test_the_thesis_plans_load_neither_open3d_nor_scipy():
    """A small mesh and a few hundred landmarks need neither (each ~0.4-1 s of CPU to import;
    numba itself loads scipy.linalg for its BLAS check when its compiler target starts):
    the thesis scenario's whole plan runs without them (planner.geometry.small_mesh,
    planner.geometry.neighbours)."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    code = (
        "import sys\n"
        "from planner.plan import run_plan\n"
        "from planner.scenario import load_scenario\n"
        "r = run_plan(load_scenario('assets/scenarios/thesis_ch7_sinusoid.json'))\n"
        "assert r.completed\n"
        "heavy = ('open3d', 'scipy.spatial', 'scipy.sparse', 'trimesh', 'matplotlib')\n"
        "print(sorted(m for m in sys.modules if m.startswith(heavy)))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(root)}  # this tree's planner, not an installed one
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
