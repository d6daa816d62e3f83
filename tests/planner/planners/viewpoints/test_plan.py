"""The viewpoints planner end to end on a small occluding structure, checked with
independent oracles: a re-implemented camera with trimesh ray casting for coverage, trimesh
distances for clearance, the trajectories themselves for battery and separation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from planner.metrics import path_dynamics
from planner.planners.viewpoints import plan
from planner.scenario import ScenarioError

from .conftest import make_problem, two_blocks


def _bump(x):
    return np.where(np.abs(x) < 1, (1 - x**2) ** 2, 0.0)


def _independent_perception(mesh, p, n, q, m, *, standoff=4.0, half_fov=math.radians(26.0), max_inc=math.radians(60.0)):
    """Camera perception of every landmark from pose (p, n), written from the model's
    definition (DESIGN 4.3), occlusion by trimesh's own ray caster."""
    w = q - p
    rho = np.linalg.norm(w, axis=1)
    u = w / rho[:, None]
    lo, hi = 0.5 * standoff, 2.0 * standoff
    x_d = np.where(rho < standoff, (rho - standoff) / (standoff - lo), (rho - standoff) / (hi - standoff))
    x_a = (1 - u @ n) / (1 - math.cos(half_fov))
    x_i = (1 - np.einsum("ij,ij->i", -u, m)) / (1 - math.cos(max_inc))
    per = _bump(x_d) * _bump(x_a) * _bump(x_i)
    idx = np.flatnonzero(per > 0)
    if len(idx):
        origins = np.repeat(p[None], len(idx), axis=0)
        locs, ray_id, _ = mesh.ray.intersects_location(origins, u[idx], multiple_hits=False)
        hit = np.full(len(idx), np.inf)
        if len(ray_id):
            np.minimum.at(hit, ray_id, np.linalg.norm(locs - origins[ray_id], axis=1))
        blocked = hit < rho[idx] - 0.05
        per[idx[blocked]] = 0.0
    return per


def test_every_reachable_landmark_reaches_c_star_by_an_independent_check(blocks_plan):
    problem, result = blocks_plan
    mesh = trimesh.Trimesh(problem.structure.vertices, problem.structure.faces)
    vp = result.extra["viewpoints"]
    poses_p, poses_n = np.asarray(vp["poses"]["p"]), np.asarray(vp["poses"]["n"])
    hover = np.asarray(vp["poses"]["hover_s"])
    visited = sorted(v for order in vp["agent_order"] for v in order)
    assert visited == list(range(len(poses_p)))  # every chosen viewpoint flown, once
    cov = np.zeros(len(problem.q))
    for p, n, h in zip(poses_p, poses_n, hover):
        cov += h * _independent_perception(mesh, p, n, problem.q, problem.m)
    unreachable = np.asarray(result.extra["unreachable_landmarks"], dtype=int)
    reachable = np.setdiff1d(np.arange(len(problem.q)), unreachable)
    assert len(reachable) >= 0.9 * len(problem.q)
    # Hovering alone (transit views not counted) brings every reachable landmark to C*.
    assert cov[reachable].min() >= 1.0 * (1 - 1e-6)
    assert result.completed
    assert result.coverage_fraction >= len(reachable) / len(problem.q)


def test_routes_keep_clearance_floor_gimbal_separation_and_start_end_home(blocks_plan):
    problem, result = blocks_plan
    mesh = trimesh.Trimesh(problem.structure.vertices, problem.structure.faces)
    vehicle = problem.scenario.vehicle
    for i, tr in enumerate(result.trajectories):
        # Densify the legs between samples (straight, as flown) to 0.1 m.
        seg = np.linalg.norm(np.diff(tr.p, axis=0), axis=1)
        k = np.maximum(1, np.ceil(seg / 0.1)).astype(int)
        pts = np.concatenate(
            [
                tr.p[j] + np.linspace(0, 1, kk, endpoint=False)[:, None] * (tr.p[j + 1] - tr.p[j])
                for j, kk in enumerate(k)
            ]
            + [tr.p[-1:]]
        )
        dist = np.abs(trimesh.proximity.signed_distance(mesh, pts))
        assert dist.min() >= vehicle.min_clearance - 1e-6
        assert not mesh.contains(pts).any()
        # Above the floor (base + 2 m) except on the vertical take-off / landing above home.
        off_home = np.linalg.norm(pts[:, :2] - problem.starts[i, :2], axis=1) > 1e-6
        assert pts[off_home, 2].min() >= problem.structure.bounds[0][2] + 2.0 - 1e-6
        np.testing.assert_allclose(tr.p[0], problem.starts[i])
        np.testing.assert_allclose(tr.p[-1], problem.starts[i])
        pitch = np.degrees(np.arcsin(np.clip(tr.n[tr.contributing, 2], -1, 1)))
        assert pitch.min() >= vehicle.gimbal_pitch_min_deg and pitch.max() <= vehicle.gimbal_pitch_max_deg
        speed = seg / np.maximum(np.diff(tr.t), 1e-12)
        assert speed.max() <= vehicle.v_max * (1 + 1e-6)
        # Within a_max, roadmap corners included (finite differences of the samples).
        _, accel, _ = path_dynamics(tr.t, tr.p)
        assert accel <= vehicle.a_max * (1 + 1e-6)
    grid = np.arange(0.0, result.extra["mission_time_s"], 0.05)
    pos = np.stack(
        [np.column_stack([np.interp(grid, tr.t, tr.p[:, k]) for k in range(3)]) for tr in result.trajectories]
    )
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            assert np.linalg.norm(pos[i] - pos[j], axis=1).min() >= vehicle.min_separation - 0.05


def test_battery_splits_the_routes_into_sorties_that_fit(tmp_path):
    battery = 90.0
    problem = make_problem(
        tmp_path,
        two_blocks(),
        agents=2,
        landmarks=120,
        section={"max_sortie_time_s": battery, "sortie_turnaround_s": 20.0},
    )
    result = plan(problem)
    assert result.completed
    assert max(a["sorties"] for a in result.agents) >= 2
    for i, tr in enumerate(result.trajectories):
        at_home = np.linalg.norm(tr.p - problem.starts[i], axis=1) < 1e-6
        # Airborne stretches between two visits home: each within the battery.
        edges = np.flatnonzero(np.diff(at_home.astype(int)) != 0)
        leave = tr.t[edges[::2]]
        back = tr.t[edges[1::2] + 1]
        assert len(back) == len(leave) == result.agents[i]["sorties"]
        assert np.all(back - leave <= battery + 1e-6)


def test_a_viewpoint_out_of_battery_range_is_a_clear_error(tmp_path):
    problem = make_problem(tmp_path, two_blocks(), agents=1, landmarks=60, section={"max_sortie_time_s": 10.0})
    with pytest.raises(ScenarioError, match="battery"):
        plan(problem)


def test_bad_section_fields_are_named(tmp_path):
    for section, field in (
        ({"overlap": 0}, "overlap"),
        ({"perception_levels": [1.5]}, "perception_levels"),
        ({"dwell_s": 0.5, "C_star": 2.0}, "dwell_s"),
        ({"nope": 1}, "nope"),
    ):
        with pytest.raises(ScenarioError, match=field):
            plan(make_problem(tmp_path, two_blocks(), agents=1, landmarks=30, section=section))


def test_compare_reports_the_bound_and_the_gap_per_planner(tmp_path):
    import json

    from planner.compare import compare_planners, write_report
    from planner.scenario import load_scenario

    problem = make_problem(tmp_path, two_blocks(), agents=2, landmarks=80)
    doc = problem.scenario.to_dict()
    scenario = load_scenario(doc, base_dir=str(tmp_path))
    comparison = compare_planners(scenario, planners=("orbit", "viewpoints"), C_star=1.0)
    rows = {r["planner"]: r for r in comparison["planners"]}
    bound = rows["viewpoints"]["lower_bound_s"]
    assert bound > 0 and rows["orbit"]["lower_bound_s"] == bound
    assert rows["viewpoints"]["coverage_fraction"] > rows["orbit"]["coverage_fraction"]
    assert rows["viewpoints"]["optimality_gap"] == pytest.approx(rows["viewpoints"]["mission_time_s"] / bound - 1)
    assert rows["viewpoints"]["mission_time_s"] >= bound
    # Its own problem's bound (stop and shoot) is tighter, and the only one it has.
    own = rows["viewpoints"]["own_bound_s"]
    assert own == rows["viewpoints"]["lower_bounds"]["stop_and_shoot_bound_s"]
    assert bound <= own <= rows["viewpoints"]["mission_time_s"]
    assert rows["viewpoints"]["own_gap"] == pytest.approx(rows["viewpoints"]["mission_time_s"] / own - 1)
    assert rows["orbit"].get("own_bound_s") is None and rows["orbit"].get("own_gap") is None
    write_report(comparison, tmp_path / "cmp")
    report = (tmp_path / "cmp" / "report.md").read_text()
    assert "makespan lower bound (s)" in report and "gap to the bound" in report
    assert "gap to its own bound" in report
    assert f"+{100 * rows['viewpoints']['own_gap']:.0f} %" in report
    saved = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert all("lower_bound_s" in r and "optimality_gap" in r for r in saved["planners"])


def test_plan_exports_through_the_mission_pipeline(tmp_path):
    """CLI plan then export: the mission checks (clearance, separation, gimbal, battery,
    format caps) accept the viewpoint plan."""
    import json

    from planner.cli import main

    two_blocks().export(tmp_path / "blocks.ply")
    doc = {
        "planner": "viewpoints",
        "structure": {"path": "blocks.ply"},
        "agents": {"count": 2},
        "landmarks": {"count": 60, "seed": 0},
        "vehicle": {"v_max": 3.0, "a_max": 2.0, "min_clearance": 1.5, "min_separation": 2.0},
        "perception": {"model": "camera", "standoff_m": 4.0, "occlusion": True},
        "inspection": {"C_star": 1.0},
        "viewpoints": {"routing_time_s": 120.0, "routing_iterations": 300},
    }
    (tmp_path / "sc.json").write_text(json.dumps(doc))
    assert main(["plan", str(tmp_path / "sc.json"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    for fmt in ("json", "litchi"):
        assert (
            main(
                [
                    "export",
                    str(tmp_path / "out"),
                    "--format",
                    fmt,
                    "--home",
                    "59.3,18.0,20",
                    "--out",
                    str(tmp_path / f"exp_{fmt}"),
                ]
            )
            == 0
        )


def test_flipping_routes_shortens_a_crowded_fleet_and_keeps_separation(tmp_path):
    """Four UAVs on the thesis sinusoid (2 m standoff, 1 m separation): flown as solved they
    keep meeting and wait; flying some routes the other way round ends the mission sooner,
    visits the same viewpoints and still keeps the separation (checked on the trajectories)."""
    from tests.support.live_server import ROOT

    mesh = trimesh.load(ROOT / "assets" / "thesis_sinusoid.ply", process=False)
    kwargs = dict(
        agents=4,
        landmarks=100,
        vehicle={"min_clearance": 0.5, "min_separation": 1.0},
        perception={"standoff_m": 2.0},
        c_star=1.0,
    )
    results = {}
    for trials in (0, 24):
        problem = make_problem(
            tmp_path / str(trials),
            mesh,
            # The refinement is kept by the mission it flies, orientation included: off, so
            # both runs orient the same routes.
            section={"orientation_trials": trials, "routing_iterations": 300, "refine_stops": False},
            **kwargs,
        )
        results[trials] = plan(problem)
    solved, flipped = results[0], results[24]
    orient = flipped.extra["viewpoints"]["route_orientation"]
    assert solved.extra["viewpoints"]["route_orientation"]["runs"] == 1
    assert orient["before_s"] == pytest.approx(solved.extra["mission_time_s"])
    assert flipped.extra["mission_time_s"] == pytest.approx(orient["after_s"])
    assert flipped.extra["mission_time_s"] <= solved.extra["mission_time_s"] + 1e-9
    assert orient["flipped"], "the crowded fleet should gain from a flipped route"
    assert flipped.extra["mission_time_s"] < solved.extra["mission_time_s"] - 1.0
    for r in (solved, flipped):
        assert r.coverage_fraction == pytest.approx(1.0)
    grid = np.arange(0.0, flipped.extra["mission_time_s"], 0.05)
    pos = np.stack(
        [np.column_stack([np.interp(grid, tr.t, tr.p[:, k]) for k in range(3)]) for tr in flipped.trajectories]
    )
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            assert np.linalg.norm(pos[i] - pos[j], axis=1).min() >= 1.0 - 0.05


def test_the_ilp_ends_over_every_option_and_its_cover_is_the_cheapest(blocks_plan):
    # The small first ILP (the LP's core options) only seeds the one over every option.
    _, result = blocks_plan
    cover = result.extra["viewpoints"]["cover"]
    assert cover["ilp_scope"] == "all" and cover["ilp_optimal"]
    assert cover["selected_cost_s"] == pytest.approx(cover["ilp_cost_s"])
    assert (
        cover["lp_bound_s"] - 1e-6
        <= cover["selected_cost_s"]
        <= min(cover["greedy_cost_s"], cover["lp_rounding_cost_s"])
    )
