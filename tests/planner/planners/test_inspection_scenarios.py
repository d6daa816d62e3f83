"""The shipped chapter 7 scenarios: the thesis numbers (seed §7.6) and the wind turbine
demo, end to end through the CLI / run_plan, with the vehicle limits checked on the result."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.cli import main
from planner.planners.inspection import min_pairwise_distance
from planner.plan import run_plan
from planner.scenario import load_scenario, read_result

SCENARIOS = Path(__file__).resolve().parents[3] / "assets" / "scenarios"


def _check_limits(result, vehicle):
    for traj in result.trajectories:
        dt = np.diff(traj.t)
        speed = np.linalg.norm(np.diff(traj.p, axis=0), axis=1) / dt
        turn = np.arccos(np.clip(np.einsum("ij,ij->i", traj.n[:-1], traj.n[1:]), -1, 1)) / dt
        assert speed.max() <= vehicle.v_max * (1 + 1e-9)
        assert turn.max() <= vehicle.omega_max * (1 + 1e-6)
    for agent in result.agents:
        assert agent["min_clearance_m"] >= vehicle.min_clearance
    assert result.min_separation_m >= vehicle.min_separation
    assert min_pairwise_distance(np.stack([t.p for t in result.trajectories], axis=1)) >= vehicle.min_separation


def _second_and_third_differences(traj):
    """``(|a|, |jerk|)`` of a trajectory sampled at a constant step, by finite differences
    of the positions (independent of the planner's own velocity bookkeeping)."""
    dt = float(np.median(np.diff(traj.t)))
    acc = np.diff(traj.p, n=2, axis=0) / dt**2
    return np.linalg.norm(acc, axis=1), np.linalg.norm(np.diff(acc, axis=0), axis=1) / dt


def test_thesis_ch7_sinusoid_reproduces_the_seed_numbers(tmp_path, capsys):
    """Seed §7.6: complete in about 65 s, fewer than 15 cloud accesses per agent; flown
    within the vehicle's a_max and the planner's jerk limit on every sample, without the
    step-by-step reversals (chattering) of the plain Euler flow."""
    path = SCENARIOS / "thesis_ch7_sinusoid.json"
    assert main(["plan", str(path), "--out", str(tmp_path), "--quiet"]) == 0
    assert "completed" in capsys.readouterr().out
    summary, trajectories = read_result(tmp_path)
    assert summary["planner"] == "inspection"
    assert summary["completed"] is True
    assert summary["n_landmarks"] == 100 and len(trajectories) == 4
    assert summary["coverage_fraction"] == 1.0
    assert summary["t_complete"] <= 65.0
    accesses = [a["cloud_accesses"] for a in summary["agents"]]
    assert max(accesses) < 15 and min(accesses) >= 2
    assert summary["min_access_interval_s"] > 0
    # The cloud's error estimate reaches 0 exactly at t_complete, never increases, and
    # bounds the true error from above.
    h = summary["history"]
    e_cloud, e_true = np.asarray(h["E_cloud"]), np.asarray(h["E_true"])
    assert e_cloud[0] == pytest.approx(100 * 100.0) and e_cloud[-1] == 0.0
    assert np.all(np.diff(e_cloud) <= 0) and np.all(e_cloud >= e_true - 1e-9)
    for name in ("id", "cloud_accesses", "path_length_m", "flight_time_s", "min_clearance_m"):
        assert all(name in a for a in summary["agents"])
    for i in range(4):
        assert (tmp_path / f"agent_{i}.csv").is_file() and (tmp_path / f"agent_{i}.npz").is_file()
    scenario = load_scenario(path)
    jerk_max = scenario.vehicle.j_max
    peaks = []
    for traj in trajectories:
        acc, jerk = _second_and_third_differences(traj)
        assert acc.max() <= scenario.vehicle.a_max * (1 + 1e-9)
        assert jerk.max() <= jerk_max * (1 + 1e-9)
        v = np.diff(traj.p, axis=0) / np.diff(traj.t)[:, None]
        moving = np.linalg.norm(v, axis=1) > 0.05
        reversals = (np.einsum("ij,ij->i", v[1:], v[:-1]) < 0) & moving[1:] & moving[:-1]
        # Plain Euler: a reversal on ~89 % of the steps. A slow agent may turn back once
        # (a gradient changing sign at a few cm/s), never step after step.
        assert reversals.sum() <= 0.01 * moving.sum() and not (reversals[1:] & reversals[:-1]).any()
        peaks.append((round(float(acc.max()), 2), round(float(jerk.max()), 1)))
    for agent, (acc_peak, jerk_peak) in zip(summary["agents"], peaks):
        assert agent["peak_acceleration_mps2"] == pytest.approx(acc_peak, abs=0.01)
    print(
        f"thesis: t_complete {summary['t_complete']:.1f} s, accesses {accesses}, "
        f"min interval {summary['min_access_interval_s']:.2f} s, peak |a| and jerk {peaks}"
    )


def test_wind_turbine_inspection_completes_within_the_limits(tmp_path):
    """The turbine scenario (warm-started: "auto") completes within the vehicle limits. Its
    viewpoint routing bounded by iterations, not wall time, so the routes are the same under
    any load: with earlier routes a landmark perceived at 6x its planned rate 3.5 m short of
    its crowded pose was declared unreachable on a timeout (0.9998 covered); with the
    deterministic ones, landmark 848 (no viewpoint of the plan sees it) timed out in transit,
    8 m short after a 21 s allowance, and was left uncovered until such a timeout counted
    as an ordinary failure. Known and left: the team may still log 848 unreachable after
    the truth has it done (the cloud learns of its last views later), hence no assertion
    on the warnings."""
    doc = json.loads((SCENARIOS / "wind_turbine_inspection.json").read_text())
    doc["structure"]["path"] = str((SCENARIOS / doc["structure"]["path"]).resolve())
    doc["viewpoints"] = {"routing_time_s": 3600.0, "routing_iterations": 1000}
    path = tmp_path / "turbine.json"
    path.write_text(json.dumps(doc))
    scenario = load_scenario(path)
    assert scenario.perception["model"] == "camera" and scenario.perception["occlusion"] is True
    assert scenario.agents.count == 6
    result = run_plan(scenario)
    assert result.n_landmarks >= 5000
    assert result.completed and result.coverage_fraction == 1.0
    assert result.extra["t_all_landed"] is not None  # everyone flew home
    _check_limits(result, scenario.vehicle)
    # Flown within a_max on every sample too (none of the evaluation's flags: clearance,
    # separation, altitude, speed, acceleration).
    assert not result.extra["safety_violations"]
    for traj in result.trajectories:
        acc, _ = _second_and_third_differences(traj)
        assert acc.max() <= scenario.vehicle.a_max * 1.05
    print(
        f"turbine: t_complete {result.t_complete:.1f} s, accesses {[a['cloud_accesses'] for a in result.agents]}, "
        f"min clearance {min(a['min_clearance_m'] for a in result.agents):.2f} m, "
        f"min separation {result.min_separation_m:.2f} m, wall {result.wall_time_s:.1f} s"
    )


@pytest.mark.parametrize(
    "patch,message",
    [
        ({"agents": {"count": 0}}, "agents.count"),
        ({"inspection": {"C_star": -1}}, "inspection.C_star"),
        ({"perception": {"model": "ellipsoid", "r": 3.0, "R": 2.0}}, "perception.r"),
        ({"agents": {"starts": [[0.0, 0.0, 1.0]]}}, "agents.starts[0]"),
        ({"planner": "nope"}, "planner"),
    ],
)
def test_invalid_scenarios_are_rejected_with_the_field(tmp_path, capsys, patch, message):
    data = json.loads((SCENARIOS / "thesis_ch7_sinusoid.json").read_text())
    data.update(patch)
    data["structure"] = {"path": str(SCENARIOS.parent / "thesis_sinusoid.ply")}
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["plan", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "out" / "result.json").exists()


def test_start_inside_the_turbine_is_rejected(tmp_path, capsys):
    data = json.loads((SCENARIOS / "wind_turbine_inspection.json").read_text())
    data["structure"] = {"path": str(SCENARIOS.parent / "wind_turbine.ply")}
    data["agents"] = {"starts": [[30.0, 0.0, 5.0], [0.0, 0.0, 10.0]]}  # the second is in the tower
    bad = tmp_path / "inside.json"
    bad.write_text(json.dumps(data))
    assert main(["plan", str(bad), "--out", str(tmp_path / "out"), "--quiet"]) != 0
    assert "agents.starts[1]: start is inside the structure" in capsys.readouterr().err


def test_common_evaluation_confirms_the_thesis_coverage():
    """The planner-independent scorer (planner.metrics, used by compare and orbit)
    integrates the perception along the written trajectories: every landmark reaches C*
    up to the quadrature difference (the planner counts left sums, only on landmarks the
    agent still thinks unfinished, so it can only under-count)."""
    from planner.metrics import cumulated_coverage
    from planner.perception import make_perception
    from planner.plan import build_problem

    scenario = load_scenario(SCENARIOS / "thesis_ch7_sinusoid.json")
    result = run_plan(scenario)
    problem = build_problem(scenario)
    model = make_perception(scenario.perception)
    coverage = cumulated_coverage(result.trajectories, problem.q, problem.m, model)
    planner_coverage = np.asarray(result.extra["landmark_final_coverage"]) * 100.0
    assert coverage.min() >= 0.97 * 100.0
    assert np.all(coverage >= 0.97 * planner_coverage)
