"""The comparison report: an overhang that no orbit layer sees is reported missed by the
orbit baseline and covered by the inspection planner, and the report files are complete."""

import json

import numpy as np
import pytest
import trimesh

from planner.compare import compare_planners, write_report
from planner.scenario import load_scenario


@pytest.fixture(scope="module")
def overhang_comparison(tmp_path_factory):
    """A column carrying a wide slab: landmarks only on the slab's underside (normals down)."""
    folder = tmp_path_factory.mktemp("overhang")
    # The column ends inside the slab, so no face of it lies on the underside.
    column = trimesh.creation.box(extents=(3, 3, 8.5))
    column.apply_translation([0, 0, 4.25])
    slab = trimesh.creation.box(extents=(12, 12, 1))
    slab.apply_translation([0, 0, 8.5])
    trimesh.util.concatenate([column, slab]).export(folder / "mushroom.stl")
    doc = {
        "planner": "inspection",
        "structure": {"path": "mushroom.stl"},
        "agents": {"starts": [[12, 0, 2], [-12, 0, 2]]},
        # The underside only (z = 8): the slab's sides and the column stay out of the region.
        "landmarks": {"count": 40, "seed": 1, "region_min": [-6.5, -6.5, 7.995], "region_max": [6.5, 6.5, 8.01]},
        # A top-capable gimbal: with the default +30 deg and 60 deg max incidence the
        # underside could not be seen at all (the planner keeps the gimbal's range).
        "vehicle": {"v_max": 2.0, "min_clearance": 1.0, "min_separation": 1.0, "gimbal_pitch_max_deg": 90.0},
        "perception": {"model": "camera", "standoff_m": 3.0, "max_incidence_deg": 60, "occlusion": True},
        "inspection": {"C_star": 1.0, "t_max": 300},
    }
    (folder / "overhang.json").write_text(json.dumps(doc))
    scenario = load_scenario(folder / "overhang.json")
    comparison = compare_planners(scenario, planners=("orbit", "inspection"))
    return folder, comparison


def test_underside_is_missed_by_the_orbit_and_covered_by_inspection(overhang_comparison):
    _, comparison = overhang_comparison
    q = comparison["_q"]
    assert len(q) >= 20 and np.allclose(q[:, 2], 8.0, atol=0.01)
    missed = comparison["_missed"]
    rows = {r["planner"]: r for r in comparison["planners"]}
    # Every orbit layer looks horizontally: the downward-facing underside is never seen.
    assert missed["orbit"].all()
    assert rows["orbit"]["coverage_fraction"] == 0.0
    # A scan that sees nothing is not "completed" (it used to say so at 0 %).
    assert rows["orbit"]["completed"] is False
    # The inspection planner tilts its camera up under the slab.
    assert rows["inspection"]["coverage_fraction"] >= 0.95
    assert (missed["orbit"] & ~missed["inspection"]).sum() >= 0.95 * len(q)
    # Both keep their clearance from the structure.
    assert rows["inspection"]["min_clearance_m"] >= 1.0 - 0.15
    assert rows["orbit"]["min_clearance_m"] >= 1.0 - 0.15


def test_report_files_and_missed_lists(overhang_comparison, tmp_path):
    _, comparison = overhang_comparison
    written = write_report(comparison, tmp_path / "report")
    names = sorted(p.name for p in written)
    assert names == ["compare.json", "metrics.png", "missed.png", "report.md"]
    doc = json.loads((tmp_path / "report" / "compare.json").read_text())
    assert {r["planner"] for r in doc["planners"]} == {"orbit", "inspection"}
    assert doc["missed_landmarks"]["orbit"] == list(range(doc["n_landmarks"]))
    md = (tmp_path / "report" / "report.md").read_text()
    assert "| orbit |" in md and "| inspection |" in md
    # Every row carries the measured safety verdict; a failure is listed with its rule.
    for row in doc["planners"]:
        assert row["safe"] == (not row["violations"])
        if not row["safe"]:
            assert "**FAIL**" in md and row["violations"][0]["rule"] in md
    for png in ("metrics.png", "missed.png"):
        assert (tmp_path / "report" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
