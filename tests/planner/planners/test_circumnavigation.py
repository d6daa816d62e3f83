"""Seed ch. 5: cloud-supported circumnavigation in balanced formation."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.planners.circumnavigation import (
    CircumnavigationConfig,
    gap_target,
    random_circle_starts,
    ring_gaps,
    ring_winding,
    simulate,
)
from planner.scenario import ScenarioError, load_scenario, read_result, write_result

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = ROOT / "assets" / "scenarios" / "thesis_ch5_circumnavigation.json"
ROS_STARTS = np.array([[1.0, 0.0], [2.0, 3.0], [-2.0, -2.0], [-1.0, -2.0], [2.0, 2.0]])
N = 5


def _monte_carlo_run(rule, seed):
    cfg = CircumnavigationConfig(D_star=1.0, kappa=1.0, alpha=0.5, rule=rule, t_max=25.0)
    return cfg, simulate(random_circle_starts(N, seed=seed), config=cfg, stop_at_convergence=True, sample_dt=0.05)


@pytest.fixture(scope="module")
def pair_runs():
    """Rule A and Rule B from the same two random initial conditions (seed §5.5)."""
    return {(rule, s): _monte_carlo_run(rule, s) for rule in "AB" for s in (0, 1)}


@pytest.fixture(scope="module")
def ros_run():
    cfg = CircumnavigationConfig(D_star=1.5, kappa=0.2, alpha=0.4, rule="B", t_max=400.0)
    return cfg, simulate(ROS_STARTS, config=cfg, sample_dt=0.1)


def test_gaps_and_winding():
    y = random_circle_starts(N, radius=2.0, centre=(1.0, -1.0), seed=3)
    gaps = ring_gaps(y, np.array([1.0, -1.0]))
    assert gaps.sum() == pytest.approx(2 * math.pi)
    assert ring_winding(gaps) == 1 and gap_target(gaps) == pytest.approx(2 * math.pi / N)
    ros = ring_gaps(ROS_STARTS, np.zeros(2))
    assert ring_winding(ros) == 2  # the seed's starts wind twice in index order


def test_rule_a_faster_rule_b_fewer_accesses(pair_runs):
    for s in (0, 1):
        a, b = pair_runs["A", s][1], pair_runs["B", s][1]
        assert a.t_converged is not None and b.t_converged is not None
        assert a.t_converged < b.t_converged
        assert b.accesses_before_convergence < 0.5 * a.accesses_before_convergence
        assert 4.0 < a.t_converged < 10.0 and 10.0 < b.t_converged < 20.0  # seed: 6.3 s, 15 s


def test_spacing_converges_on_the_circle(pair_runs):
    for (rule, s), (cfg, run) in pair_runs.items():
        assert run.spacing_error[0] > 0.1
        assert run.spacing_error[-1] <= cfg.spacing_tolerance * 2 * math.pi / N + 1e-9
        assert run.radius_error.max() < 1e-9  # started on the circle, stays on it
        np.testing.assert_allclose(run.beta[-1], 2 * math.pi / N, atol=0.011 * 2 * math.pi / N)


def test_rule_a_keeps_the_gap_estimate_error_below_threshold(pair_runs):
    cfg, run = pair_runs["A", 0]  # Lemma 5.3: |e_i(t)| <= varsigma(t)
    log = run.access_log
    for i in range(N):
        times = np.array([e["t"] for e in log if e["agent"] == i])
        est = np.array([e["beta_hat"] for e in log if e["agent"] == i])
        k = np.searchsorted(times, run.t, side="right") - 1
        e = est[k] - run.beta[:, i]
        sinf = cfg.varsigma_inf or 0.0
        vs = sinf + (cfg.varsigma0 - sinf) * np.exp(-cfg.lambda_varsigma * run.t)
        assert np.all(np.abs(e) <= vs + 1e-9)


def test_rule_b_sweeps_its_estimated_gap_between_accesses(pair_runs):
    _, run = pair_runs["B", 0]  # eq. 5.29
    for i in range(N):
        acc = [e for e in run.access_log if e["agent"] == i]
        for e0, e1 in zip(acc[:-1], acc[1:]):
            assert (e1["t"] - e0["t"]) * e0["omega"] == pytest.approx(e0["beta_hat"], rel=1e-9)


def test_ros_run_converges_to_circle_and_regular_formation(ros_run):
    cfg, run = ros_run
    assert run.t_converged is not None and run.t_converged < 300
    assert run.radius_error[0] > 0.3 and run.radius_error[-1] < 1e-6 * cfg.D_star
    final = run.beta[-1]
    np.testing.assert_allclose(final, 4 * math.pi / N, atol=0.01 * 2 * math.pi / N)  # pentagram
    angles = np.sort(np.mod(np.arctan2(run.p[:, -1, 1], run.p[:, -1, 0]), 2 * math.pi))
    spacing = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
    np.testing.assert_allclose(spacing, 2 * math.pi / N, atol=0.02)  # vertices: regular pentagon
    rate = [len(a) / run.t_end for a in run.access_times]
    assert all(0.1 < r < 0.5 for r in rate)  # seed: about 0.3 Hz


def test_bearing_measurements_respect_theorem_5_1(ros_run):
    cfg, run = ros_run
    bound = (math.pi / 2) / (cfg.kappa * (cfg.alpha + 2 * math.pi))
    for times in run.measurement_times:
        assert np.diff(times).min() >= bound - 1e-9
    dist = np.linalg.norm(run.p[:, :, :2], axis=2)  # target at the origin
    assert dist.min() >= min(1.0, cfg.D_star) - 1e-9  # never closer than min(d0, D*)


def test_access_step_puts_accesses_on_a_grid():
    """The seed-emulation option: the trigger is checked every access_step seconds only, so
    accesses sit on the grid and one UAV accesses at most once per step."""
    starts = random_circle_starts(5, seed=3)
    cfg = CircumnavigationConfig(
        D_star=1.0, kappa=1.0, alpha=0.5, rule="A", t_max=9.0, varsigma0=10.0, lambda_varsigma=0.68, access_step=0.025
    )
    run = simulate(starts, config=cfg, sample_dt=0.5)
    for times in run.access_times:
        np.testing.assert_allclose(times / 0.025, np.round(times / 0.025), atol=1e-6)
        assert np.all(np.diff(times) >= 0.025 - 1e-9)
    late = sum(np.count_nonzero(a > 8.0) for a in run.access_times)
    assert late == pytest.approx(5 / 0.025, rel=0.05)  # saturated: N / step accesses per second
    with pytest.raises(Exception, match="access_step"):
        CircumnavigationConfig(access_step=2.0)


def test_start_on_target_is_rejected():
    with pytest.raises(ScenarioError, match="starts\\[1\\]"):
        simulate(np.array([[1.0, 0.0], [0.0, 0.0]]), config=CircumnavigationConfig(D_star=1.0))


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    from planner.plan import run_plan

    data = json.loads(SCENARIO.read_text())
    data["landmarks"]["count"] = 60
    data["circumnavigation"]["kappa"] = 1.0  # faster than the ROS gains, same starts
    data["circumnavigation"]["alpha"] = 0.5
    scenario = load_scenario(data, base_dir=str(SCENARIO.parent))
    result = run_plan(scenario)
    out = tmp_path_factory.mktemp("circ")
    write_result(result, out)
    return scenario, result, out


def test_plan_writes_result_and_round_trips(planned):
    scenario, result, out = planned
    summary, trajectories = read_result(out)
    # The formation converged (the planner's objective); `completed` is the camera coverage's
    # (every landmark at C*), which an orbit at one altitude does not give here.
    assert summary["planner"] == "circumnavigation" and summary["completed_by_planner"] is True
    assert summary["completed"] is False and summary["coverage_fraction"] < 1.0
    assert summary["t_complete"] == pytest.approx(result.t_complete)
    assert len(trajectories) == 5 and len(summary["agents"]) == 5
    for agent, tr, orig in zip(summary["agents"], trajectories, result.trajectories):
        np.testing.assert_allclose(tr.p, orig.p)
        np.testing.assert_array_equal(tr.mode, orig.mode)
        assert agent["cloud_accesses"] > 0
        assert agent["min_clearance_m"] >= scenario.vehicle.min_clearance
        speed = np.linalg.norm(np.diff(tr.p, axis=0), axis=1) / np.diff(tr.t)
        assert speed.max() <= scenario.vehicle.v_max * (1 + 1e-9)
        np.testing.assert_allclose(np.linalg.norm(tr.n, axis=1), 1.0)
    info = summary["circumnavigation"]
    assert info["final_radius_error_m"] < 1e-6 and info["final_spacing_error_rad"] < 0.02 * 2 * math.pi / 5
    assert set(summary["history"]) >= {"t", "radius_error", "spacing_error", "beta"}
    assert 0.0 <= summary["coverage_fraction"] <= 1.0


def test_cli_plan_and_bad_input(tmp_path, capsys):
    from planner.cli import main

    data = json.loads(SCENARIO.read_text())
    data["structure"]["path"] = str(SCENARIO.parent / data["structure"]["path"])
    data["circumnavigation"]["D_star"] = 0.3  # inside the clearance of the cylinder
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["plan", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "circumnavigation.D_star" in err[0]
    data["circumnavigation"]["rule"] = "C"
    bad.write_text(json.dumps(data))
    assert main(["plan", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) != 0
    assert "circumnavigation.rule" in capsys.readouterr().err


def test_speed_limit_lowers_kappa_and_stagger_keeps_uavs_apart(planned):
    scenario, result, _ = planned
    info = result.extra["circumnavigation"]
    assert info["kappa_requested"] == 1.0 and info["kappa"] < 1.0  # D* kappa (alpha + 2 pi) > v_max
    assert info["kappa"] * (0.5 + 2 * math.pi) == pytest.approx(info["omega_max_rad_s"])
    assert any("kappa lowered" in w for w in result.extra["warnings"])
    assert result.min_separation_m >= scenario.vehicle.min_separation  # 0.35 m stagger > 0.3 m


def test_trajectories_export_like_the_others(planned):
    import zipfile

    from planner.export import export_plan_dir

    _, _, out = planned
    paths = export_plan_dir(out, fmt="plan", home=(59.35, 18.07, 10.0), out=out / "export")
    assert len(paths) == 1 and paths[0].is_file()
    with zipfile.ZipFile(paths[0]) as zf:
        plans = [json.loads(zf.read(n)) for n in zf.namelist() if n.endswith(".plan")]
    assert len(plans) == 5
    assert all(p["fileType"] == "Plan" and len(p["mission"]["items"]) > 10 for p in plans)


def test_orbits_stay_above_the_floor():
    from planner.plan import build_problem, run_plan
    from planner.planners.circumnavigation.mission import default_geometry

    data = json.loads(SCENARIO.read_text())
    data["vehicle"]["min_agl"] = 3.0
    data["circumnavigation"].pop("altitude", None)
    data["circumnavigation"]["altitudes"] = [1.0, 2.5]
    scenario = load_scenario(data, base_dir=str(SCENARIO.parent))
    floor = scenario.safe_floor(build_problem(scenario).structure)
    with pytest.raises(ScenarioError, match=r"circumnavigation\.altitudes.*below the floor"):
        run_plan(scenario)
    # Default layers start at the floor (a low structure would put the first below it).
    points = np.array([[0.0, 0.0, floor - 3.0], [1.0, 1.0, floor - 2.0]])
    _, _, levels = default_geometry(points, CircumnavigationConfig(), min_clearance=0.5, floor=floor)
    assert min(levels) >= floor
