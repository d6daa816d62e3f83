"""Demo assets: they load cleanly, have the documented size, are reproduced byte for byte
by the committed generator, and are found by id (never outside their folders)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from planner.assets import ASSETS_DIR, DEMO_STRUCTURES, find_structure, list_demo_structures
from planner.landmarks import sample_landmarks
from planner.geometry.structure import load_structure
from tests.planner.test_landmarks import inside_any_part


def _generator():
    spec = importlib.util.spec_from_file_location("make_assets", ASSETS_DIR / "make_assets.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generator_reproduces_the_committed_files(tmp_path):
    gen = _generator()
    assert gen.main(["--out", str(tmp_path)]) == 0
    assert sorted(gen.ASSETS) == sorted(name for name, _ in DEMO_STRUCTURES.values())
    for name in gen.ASSETS:
        assert (tmp_path / name).read_bytes() == (ASSETS_DIR / name).read_bytes(), name


@pytest.mark.parametrize("structure_id", sorted(DEMO_STRUCTURES))
def test_every_demo_loads_cleanly_and_takes_landmarks(structure_id):
    s = load_structure(find_structure(structure_id))
    assert s.kind == "mesh" and s.warnings == []
    lm = sample_landmarks(s, count=200, seed=0)
    assert len(lm) == 200
    assert np.all(np.abs(np.linalg.norm(lm.m, axis=1) - 1) < 1e-9)


def test_thesis_cylinders_have_the_thesis_dimensions():
    exp = load_structure(find_structure("thesis_cylinder_experiment"))
    np.testing.assert_allclose(exp.bounds, [[-0.165, -0.165, 0.1], [0.165, 0.165, 1.1]], atol=1e-6)
    radius = np.linalg.norm(exp.vertices[:, :2], axis=1)
    rim = radius > 1e-6
    np.testing.assert_allclose(radius[rim], 0.165, atol=1e-6)
    assert exp.is_watertight
    sim = load_structure(find_structure("thesis_cylinder"))
    np.testing.assert_allclose(sim.bounds, [[-0.5, -0.5, 0.0], [0.5, 0.5, 1.0]], atol=1e-6)
    assert sim.is_watertight


def test_thesis_sinusoid_and_room():
    s = load_structure(find_structure("thesis_sinusoid"))
    v = s.vertices
    np.testing.assert_allclose(v[:, 2], 1.0 + np.sin(2 * np.pi * v[:, 0] / 5.0), atol=1e-6)
    np.testing.assert_allclose(s.extent, [10.0, 4.0, 2.0], atol=1e-3)
    room = load_structure(find_structure("thesis_room"))
    np.testing.assert_allclose(room.bounds, [[-3, -3, 0], [3, 3, 0]])
    assert room.area == pytest.approx(36.0)


def test_wind_turbine_is_about_100_m_with_closed_parts():
    s = load_structure(find_structure("wind_turbine"))
    assert 95.0 <= s.bounds[1, 2] <= 105.0 and s.bounds[0, 2] == pytest.approx(0.0)
    parts = s.trimesh().split(only_watertight=False)
    assert len(parts) == 6  # tower, nacelle, spinner, three blades
    assert all(p.is_watertight and p.volume > 0 for p in parts)
    assert s.is_watertight


def test_industrial_structures():
    pier = load_structure(find_structure("bridge_pier"))
    assert pier.bounds[1, 2] == pytest.approx(16.15, abs=1e-4)
    np.testing.assert_allclose(pier.extent[:2], [24.0, 12.0], atol=1e-4)
    tower = load_structure(find_structure("lattice_tower"))
    assert 33.0 <= tower.bounds[1, 2] <= 35.0
    assert len(tower.trimesh().split(only_watertight=False)) > 100  # many members


@pytest.mark.parametrize("structure_id", ["wind_turbine", "bridge_pier", "lattice_tower", "thesis_cylinder_experiment"])
def test_composite_parts_are_sound(structure_id):
    """Every part is closed and wound outwards, and a step of 5 mm along any landmark's
    normal leaves every part (no faces inside a part, e.g. a self-intersecting section)."""
    s = load_structure(find_structure(structure_id))
    parts = s.trimesh().split(only_watertight=False)
    assert all(p.is_watertight and p.volume > 0 for p in parts)
    if structure_id in ("bridge_pier", "lattice_tower"):
        assert all(p.is_convex for p in parts)  # boxes, frusta, hulls and the oblong column
    lm = sample_landmarks(s, count=500, seed=0)
    assert not inside_any_part(parts, lm.q + 0.005 * lm.m).any()


def test_bridge_pier_column_is_oblong():
    s = load_structure(find_structure("bridge_pier"))
    column = [p for p in s.trimesh().split(only_watertight=False) if p.bounds[0, 2] == pytest.approx(1.2)]
    assert len(column) == 1
    np.testing.assert_allclose(column[0].bounds, [[-1, -3, 1.2], [1, 3, 11]], atol=1e-5)
    # 2 m x 4 m rectangle plus two half discs of radius 1 m, 9.8 m high (24-segment arcs).
    assert column[0].volume == pytest.approx((2 * 4 + np.pi) * 9.8, rel=2e-3)


def test_find_structure_by_id(tmp_path):
    assert find_structure("wind_turbine") == ASSETS_DIR / "wind_turbine.ply"
    assert all(d["available"] for d in list_demo_structures())
    (tmp_path / "upload1.STL").write_bytes(b"x")
    (tmp_path / "upload2").mkdir()
    (tmp_path / "upload2" / "scan.pcd").write_bytes(b"x")
    (tmp_path / "notes.txt.bak").write_bytes(b"x")
    assert find_structure("upload1", extra_dirs=[tmp_path]) == tmp_path / "upload1.STL"
    assert find_structure("upload2", extra_dirs=[tmp_path]) == tmp_path / "upload2" / "scan.pcd"
    assert find_structure("nothing", extra_dirs=[tmp_path]) is None
    assert find_structure("notes.txt.bak", extra_dirs=[tmp_path]) is None  # not a structure type
    for evil in ("../wind_turbine", "a/b", "/etc/passwd", "..", "", None, 5, "x" * 200):
        assert find_structure(evil, extra_dirs=[tmp_path]) is None
