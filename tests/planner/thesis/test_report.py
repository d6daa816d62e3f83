"""Thesis report (issue 22): one quick run of every chapter, each number held within a
stated tolerance, and the documented explanations checked against the runs' own data.

Tolerances:
* exact quantities (eigenvalues, norms): 1 % (the seed prints 2-3 digits);
* Monte Carlo means of §5.5 (the seed averages 100 random initial conditions, the quick
  run 3): the seed's value must lie within 10 % of the project's mean or inside its 99 %
  confidence interval (Student t with n - 1 degrees of freedom times the standard error);
* deterministic runs of the seed's scenarios (§7.6): 10 % (issue 22);
* Table 3.1, exact events: the per-node inter-event pattern is very sensitive (a 1e-9 s
  change of one update instant changes a 10 s mean by ~10 %), so stationary 5 s window
  means are held within 20 %; the unpinned nodes' gap is held as documented (below 0.85 x
  the seed);
* Table 3.1, seed-like solver (the traced cause; [0, 30] s, 3 initial conditions): pinned
  nodes within 10 % (issue 22); nodes 3-5 are interchangeable, so they are held pooled
  within 10 % and each within 17 % (10 % plus the 7 % by which the seed's own nodes 3-5
  differ: one initial-condition draw per node).
"""

import json
import math

import numpy as np
import pytest

from planner.thesis import run_report
from planner.thesis.rows import row

# The module fixture runs all five chapters once (~70-90 s of CPU); on a machine shared by
# many jobs that can exceed the suite's default 600 s per-test limit in wall time.
pytestmark = pytest.mark.timeout(1800)

QUICK_FIGURES = {
    "ch3": [
        "fig3_2_pinning_states.png",
        "fig3_3_no_control.png",
        "fig3_4_updates.png",
        "fig3_t31_variants.png",
        "fig3_t31_tolerance_sweep.png",
    ],
    "ch4": ["fig4_3_practical.png", "fig4_4_asymptotic.png"],
    "ch5": [
        "fig5_2_rule_A_gaps.png",
        "fig5_3_rule_B_gaps.png",
        "fig5_4_ros_trajectories.png",
        "fig5_5_ros_gaps.png",
        "fig5_6_ros_accesses.png",
    ],
    "ch6": [
        "fig6_3_planar_partition.png",
        "fig6_4_planar_partition.png",
        "fig6_5_planar_partition.png",
        "fig6_8_lab_partition.png",
        "fig6_9_lab_partition.png",
    ],
    "ch7": [
        "fig7_5_cloud_error.png",
        "fig7_6_cloud_accesses.png",
        "fig7_7_trajectories.png",
        "fig7_8_modes.png",
        "fig7_9_snapshots.png",
    ],
}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("thesis")
    rows = run_report(out, quick=True, log=None)
    summaries = {ch: json.loads((out / ch / "summary.json").read_text()) for ch in QUICK_FIGURES}
    return out, rows, summaries


def _row(rows, chapter, quantity):
    hits = [r for r in rows if r["chapter"] == chapter and r["quantity"] == quantity]
    assert len(hits) == 1, quantity
    return hits[0]


def test_files_rows_and_figures(report):
    out, rows, _ = report
    saved = json.loads((out / "thesis_report.json").read_text())
    assert saved == json.loads(json.dumps(rows))
    keys = {"chapter", "quantity", "thesis", "project", "rel_diff", "explanation"}
    for r in saved:
        assert keys <= set(r)
        if r["kind"] == "value" and r["thesis"] not in (None, 0) and r["project"] is not None:
            assert r["rel_diff"] == pytest.approx((r["project"] - r["thesis"]) / abs(r["thesis"]))
        if r["kind"] == "value" and r["within_10pct"] is False:
            assert len(r["explanation"]) > 20  # every miss carries its explanation
    md = (out / "report.md").read_text()
    assert md.count("\n| ") == len(rows) + 1  # header + one line per row
    for ch, names in QUICK_FIGURES.items():
        for name in names:
            path = out / ch / name
            assert path.stat().st_size > 10_000, path  # a drawn PNG, not an empty canvas
            assert f"{ch}/{name}" in md
    chapters = {r["chapter"] for r in rows}
    assert chapters == {"3", "4", "5", "6", "7"}


def test_row_helper():
    assert row("x", "q", 2.0, 2.1)["rel_diff"] == pytest.approx(0.05)
    assert row("x", "q", 2.0, 2.3)["within_10pct"] is False
    assert row("x", "q", 15, 10, kind="upper_bound")["within_10pct"] is True
    assert row("x", "q", 15, 16, kind="upper_bound")["within_10pct"] is False
    assert row("x", "q", 0.0, 1e-5, kind="zero")["within_10pct"] is True
    assert row("x", "q", None, 0.3, kind="qualitative")["within_10pct"] is None
    assert row("x", "q", 1.0, math.nan)["project"] is None


def test_exact_numbers(report):
    _, rows, _ = report
    for ch, q in (
        ("3", "lambda(0) (pins 1, 2)"),
        ("3", "lambda after t = 0.75 (pin 2)"),
        ("4", "lambda = -max Re eig(F_e,r)"),
        ("4", "||B_T||"),
        ("5", "lambda = min Re eig(R)"),
    ):
        assert abs(_row(rows, ch, q)["rel_diff"]) <= 0.01, q
    assert abs(_row(rows, "3", "lambda after t = 0.90 (no pin)")["project"]) < 1e-9
    # the exact Lipschitz constant is below the seed's (conservative) 3.54 and the
    # connectivity condition of Theorem 3.1 holds with either
    lf = _row(rows, "3", "Lipschitz constant lambda_f")["project"]
    assert 1.9 < lf < 3.54
    assert 0.75 * 6.14 + 0.15 * 2.88 > 3.54 + 0.3


def test_table_3_1_stationary_windows(report):
    _, rows, s = report
    last = np.asarray(s["ch3"]["window_means"]["per_node_s"][-1])
    seed = np.array([0.061, 0.054, 0.115, 0.123, 0.115])
    assert np.all(np.abs(last[:2] - seed[:2]) <= 0.20 * seed[:2])  # pinned nodes: reproduced
    assert np.all(last[2:] < 0.85 * seed[2:])  # unpinned: the documented gap
    assert np.all(last[2:] > 0.07)
    for i in range(3, 6):
        assert "Traced cause" in _row(rows, "3", f"Table 3.1 node {i} mean inter-event time")["explanation"]


def test_table_3_1_seed_like_solver(report):
    _, rows, s = report
    seed = np.array([0.061, 0.054, 0.115, 0.123, 0.115])
    like = np.array(
        [
            _row(rows, "3", f"Table 3.1 node {i} mean inter-event time, adaptive solver (seed-like)")["project"]
            for i in range(1, 6)
        ]
    )
    assert np.all(np.abs(like[:2] - seed[:2]) <= 0.10 * seed[:2])
    sl = s["ch3"]["inter_event_times_seed_like"]
    assert np.asarray(sl["per_ic_s"]).shape == (3, 5)
    assert abs(sl["unpinned_mean_s"] - seed[2:].mean()) <= 0.10 * seed[2:].mean()
    assert np.all(np.abs(like[2:] - seed[2:]) <= 0.17 * seed[2:])
    # the mechanism: late detection lengthens the unpinned intervals beyond every exact run
    exact_last = np.asarray(s["ch3"]["window_means"]["per_node_s"][-1])[2:]
    assert sl["unpinned_mean_s"] > 1.15 * exact_last.mean()
    assert sl["max_mismatch_ratio"] > 2.0  # detections far past the threshold
    # ... and depends on the tolerance, as documented: rtol 1e-4 detects every ~45 ms on
    # every node, rtol 1e-7 gives longer unpinned intervals than the seed
    sweep = s["ch3"]["tolerance_sweep"]
    means = np.asarray(sweep["means_s"]).mean(axis=1)  # (tolerances, nodes)
    at = {rt: means[k] for k, rt in enumerate(sweep["rtol"])}
    assert np.all((at[1e-4] > 0.04) & (at[1e-4] < 0.05))
    assert at[1e-7][2:].mean() > 0.12
    # lambda(0) = 6.14 pins the coupling to unit weights and L = D - W
    cc = s["ch3"]["coupling_checks_lambda0"]
    assert cc["unit_weights_L"] == pytest.approx(6.14, abs=0.005)
    for other in ("degree_normalised_L_over_4", "C_and_K_swapped", "minus_L"):
        assert abs(cc[other] - 6.14) > 1.0, other


def test_lab_planar_experiment_figures_6_8_and_6_9(report):
    _, _, s = report
    lab = s["ch6"]["lab_planar"]
    assert lab["landmarks"] == 500
    assert lab["snapshot_times"] == pytest.approx([0.0, 18.0, 80.0, 180.0], abs=0.11)
    assert lab["max_flow_drop_relative"] <= 1e-9  # team coverage nondecreasing
    # the README's account of the 180 s state: a near-tessellation, not yet within tolerance
    vr = lab["voronoi_residuals"]
    assert vr["misassigned"] <= 5 and vr["grad_position_per_landmark"] < 1e-2
    assert sorted(lab["landmarks_per_agent"]["0.0"]) == [0, 0, 0, 500]  # all start with one agent
    assert min(lab["landmarks_per_agent"]["180.0"]) > 50  # ... and end shared by all four


def test_formation_access_rate_plateau(report):
    _, _, s = report
    for name in ("practical", "asymptotic"):
        rate = np.asarray(s["ch4"][name]["access_rate_per_agent_hz"])
        assert rate[-1] < 0.6 * rate[0]  # thinner than at the start ...
        assert abs(rate[-1] - rate[-2]) <= 0.15 * rate[-2]  # ... then a plateau
        assert s["ch4"][name]["min_access_interval_s"] > 0.01  # no accumulation
        assert s["ch4"][name]["max_mismatch_ratio"] <= 1.0 + 1e-9
    # the documented cause: the seed's c_F = 1 lowers the plateau (bound conservatism)
    cf1 = np.asarray(s["ch4"]["practical_variants"]["c_F_1"]["access_rate_per_agent_hz"])
    assert cf1[-1] < 0.75 * np.asarray(s["ch4"]["practical"]["access_rate_per_agent_hz"])[-1]


def _within_stats(stat, seed):
    from scipy import stats

    half_width = stats.t.ppf(0.995, stat["n"] - 1) * stat["sem"] if stat["n"] > 1 and stat["sem"] else 0.0
    tol = max(0.10 * seed, half_width)
    return abs(stat["mean"] - seed) <= tol


def test_rule_b_and_rule_a_on_the_seed_grid(report):
    _, _, s = report
    b, ag, a = s["ch5"]["rule_B"], s["ch5"]["rule_A_grid_25ms"], s["ch5"]["rule_A"]
    assert b["t_c"]["n"] == 3 and a["t_c"]["n"] == 3
    assert _within_stats(b["t_c"], 14.98)
    assert _within_stats(b["accesses"], 103)
    assert _within_stats(b["rate_before_hz"], 7.0)
    assert _within_stats(b["rate_after_hz"], 7.0)
    assert _within_stats(a["t_c"], 6.32)
    # the traced cause of Rule A's figures: a 25 ms trigger check saturates at N / step
    assert ag["rate_after_hz"]["mean"] == pytest.approx(200.0, rel=0.02)
    assert abs(ag["rate_after_hz"]["mean"] - 203) <= 0.10 * 203
    assert _within_stats(ag["rate_before_hz"], 50.0)
    assert a["accesses"]["mean"] > 1.4 * ag["accesses"]["mean"]  # exact events: far more accesses
    assert a["rate_before_hz"]["mean"] > 1.3 * 50.0


def test_inspection_section_7_6(report):
    _, rows, s = report
    assert abs(_row(rows, "7", "inspection complete (cloud error reaches 0)")["rel_diff"]) <= 0.10
    assert max(s["ch7"]["accesses"]) < 15
    assert len(s["ch7"]["snapshot_times"]) == 4


def test_planar_coverage_ends_at_a_voronoi_tessellation(report):
    _, rows, s = report
    for r in (r for r in rows if r["chapter"] == "6"):
        assert r["within_10pct"], r["quantity"]
    assert s["ch6"]["planar"]["converged"]
    assert len(s["ch6"]["planar"]["snapshot_times"]) == 15


def test_cli_rejects_unknown_chapters(tmp_path, capsys):
    from planner.cli import main

    assert main(["thesis", "--out", str(tmp_path), "--chapters", "ch9"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ch9" in err[0]
