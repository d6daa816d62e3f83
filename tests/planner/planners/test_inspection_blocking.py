"""Chapter 7 controllers next to a UAV that does not move out of the way (a finished one
hovering, or a stationary one reported by a distributed deployment): the goal-directed
modes (pose, transit, homing) must still make progress, and the limits still hold."""

from __future__ import annotations

import numpy as np

from planner.planners.inspection import DONE, InspectionConfig, InspectionTeam, min_pairwise_distance
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.scenario import VehicleLimits

LIMITS = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.0, min_separation=0.5)
MODEL = Ellipsoid(EllipsoidConfig(r=1.0, R=2.0))


def _config(**kw):
    base = dict(C_star=3.0, dt=0.1, varsigma_prime=1.0, return_home=True, t_max=200.0)
    base.update(kw)
    return InspectionConfig(**base)


def _run(team, seconds, others=None):
    """Step until every agent of ``team`` is done (landed) or ``seconds`` passed; returns
    the ``(T, N + K, 3)`` positions of the team and the stationary ``others``."""
    track = [np.vstack([team.p, others]) if others is not None else team.p.copy()]
    while team.t < seconds - 1e-9 and not team.all_landed:
        team.step(others)
        track.append(np.vstack([team.p, others]) if others is not None else team.p.copy())
    return np.asarray(track)


def _line_problem():
    """One landmark at x = 8 facing the start at the origin: the way out to its target
    pose and the way home are the same straight line."""
    q = np.array([[8.0, 0.0, 0.0]])
    m = np.array([[-1.0, 0.0, 0.0]])
    return q, m, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]])


def test_line_problem_completes_without_the_blocker():
    q, m, start, d = _line_problem()
    team = InspectionTeam(q, m, MODEL, _config(), LIMITS, starts=start, dirs=d)
    _run(team, 60.0)
    assert team.all_landed and team.finished().all()


def test_a_stationary_uav_on_the_straight_way_out_and_home_is_flown_around():
    """Distributed case: a one-agent team, the other UAV reported (``others``) standing
    still on the line from home to the target pose. The separation barrier grows without
    bound, so flying straight at it used to stop the agent dead where the push equals
    v_max (the pose timeout then re-picked the only landmark, and homing froze)."""
    q, m, start, d = _line_problem()
    others = np.array([[4.0, 0.0, 0.0]])
    team = InspectionTeam(q, m, MODEL, _config(), LIMITS, starts=start, dirs=d)
    track = _run(team, 120.0, others)
    assert team.finished().all(), f"landmark not covered by t={team.t:.1f}, agent at {team.p[0]}"
    assert team.all_landed, f"not home by t={team.t:.1f}: at {team.p[0]}, mode {team.mode[0]}"
    assert team.landed_t[0] < 60.0
    assert min_pairwise_distance(track) >= LIMITS.min_separation
    steps = np.linalg.norm(np.diff(track[:, 0], axis=0), axis=1)
    assert steps.max() <= LIMITS.v_max * team.config.dt * (1 + 1e-9)


def test_a_finished_agent_hovering_by_the_only_target_pose_does_not_deadlock_the_pose_mode():
    """In-process case: agent 1 is done (return_home false, so it holds where it is) and
    hovers next to the target pose of the last landmark (closer to it than the safety
    separation): agent 0 must still finish that landmark, from another viewpoint."""
    q, m, _, _ = _line_problem()
    cfg = _config(return_home=False)
    p_star, _ = MODEL.optimal_pose(q, m)
    blocker = np.asarray(p_star)[0] + np.array([-0.5, 0.0, 0.0])  # on the approach line
    starts = np.array([[0.0, 0.0, 0.0], blocker])
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    team = InspectionTeam(q, m, MODEL, cfg, LIMITS, starts=starts, dirs=dirs)
    team.mode[1] = DONE  # agent 1 has finished and holds its position
    team.landed_t[1] = 0.0
    hover = team.p[1].copy()
    track = _run(team, 120.0)
    assert team.finished().all(), f"landmark left at {team.gamma} by t={team.t:.1f}, agent 0 at {team.p[0]}"
    assert team.all_landed and team.t < 60.0
    assert np.allclose(team.p[1], hover)  # the finished one was not shoved around
    assert min_pairwise_distance(track) >= LIMITS.min_separation


def test_homing_past_a_stationary_uav_does_not_freeze():
    """The reported freeze: a lone agent flying home with a stationary UAV on its way."""
    q, m, _, _ = _line_problem()
    p_star, _ = MODEL.optimal_pose(q, m)
    start = np.asarray(p_star).reshape(1, 3)  # starts on its target: done at once
    others = np.array([[3.0, 0.0, 0.0]])
    team = InspectionTeam(
        q, m, MODEL, _config(), LIMITS, starts=start, dirs=np.array([[1.0, 0, 0]]), homes=np.zeros((1, 3))
    )
    track = _run(team, 60.0, others)
    assert np.isfinite(team.done_t[0]) and team.done_t[0] < 10.0
    assert team.all_landed, f"not home by t={team.t:.1f}: at {team.p[0]}"
    assert min_pairwise_distance(track) >= LIMITS.min_separation


def test_a_homing_agent_held_on_its_route_replans_it():
    """Route index stuck at 0: the first leg of the route home is cut off by the safety
    shell (here: a leg straight into a sphere, the slide leaves nothing of it). Within
    ``stall_timeout`` the agent re-plans from where it is and gets home."""
    from tests.planner.planners.inspection_fixtures import sphere_structure

    mesh, surface, q, m = sphere_structure(radius=2.0, count=20, seed=3)
    limits = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.5, min_separation=0.0)
    centre = np.asarray(mesh.bounding_box.centroid)
    home = centre + np.array([-5.0, 0.0, 0.0])
    start = centre + np.array([4.0, 0.0, 0.0])
    cfg = _config(stall_timeout=3.0)
    team = InspectionTeam(
        q[:1],
        m[:1],
        MODEL,
        cfg,
        limits,
        starts=start[None],
        dirs=np.array([[-1.0, 0, 0]]),
        surface=surface,
        homes=home[None],
        floor=None,
    )
    team.e_hat[:] = 0.0  # it knows the inspection is complete ...
    team.n_unfinished[:] = 0
    team._finish(0)
    team.routes[0] = np.stack([centre, home])  # ... and was given a route through the sphere
    team.route_k[0] = 0
    track = _run(team, 40.0)
    assert team.all_landed, f"not home by t={team.t:.1f}: at {team.p[0]}"
    assert team.replans[0] >= 1
    assert min(surface.distance(track[:, 0])) >= limits.min_clearance


def _caged_scenario(tmp_path, starts, **inspection):
    """A closed cage (a box with an inverted inner box: a sealed cavity) and, 15 m away, a
    small box with the landmarks. A UAV in the cavity has safe target poses outside but no
    way out."""
    import json

    import trimesh

    from planner.scenario import load_scenario

    outer = trimesh.creation.box(extents=(6, 6, 6))
    outer.apply_translation([0, 0, 3])
    inner = trimesh.creation.box(extents=(4, 4, 4))
    inner.apply_translation([0, 0, 3])
    inner.invert()
    target = trimesh.creation.box(extents=(2, 2, 2))
    target.apply_translation([15, 0, 1])
    trimesh.util.concatenate([outer, inner, target]).export(tmp_path / "cage.stl")
    doc = {
        "planner": "inspection",
        "structure": {"path": "cage.stl"},
        "agents": {"starts": starts},
        "landmarks": {"count": 6, "seed": 0, "region_min": [13.9, -1.1, 0.3], "region_max": [16.1, 1.1, 2.1]},
        "vehicle": {"v_max": 2.0, "min_clearance": 0.5, "min_separation": 0.5},
        "perception": {"model": "camera", "standoff_m": 2.0, "occlusion": True},
        "inspection": {"C_star": 1.0, "t_max": 120, "pose_timeout": 4.0, **inspection},
    }
    (tmp_path / "cage.json").write_text(json.dumps(doc))
    return load_scenario(tmp_path / "cage.json")


def test_target_poses_never_reached_end_the_mission_instead_of_circling(tmp_path):
    from planner.plan import run_plan

    caged = run_plan(_caged_scenario(tmp_path, [[0, 0, 3]], max_pose_attempts=2))
    assert not caged.completed and caged.coverage_fraction == 0.0
    assert caged.agents[0]["gave_up"] and caged.extra["t_all_landed"] < 80.0
    assert caged.extra["unreachable_landmarks"] == list(range(caged.n_landmarks))
    assert any("not reached in 2 attempts" in w for w in caged.extra["warnings"])
    # Without the attempt limit the caged UAV keeps trying until t_max.
    endless = run_plan(_caged_scenario(tmp_path, [[0, 0, 3]], max_pose_attempts=1000))  # 1000 x 4 s > t_max
    assert not endless.agents[0]["gave_up"] and endless.extra["t_all_landed"] is None
    # A free UAV covers them: the caged one's failures do not make them "unreachable".
    team = run_plan(_caged_scenario(tmp_path, [[0, 0, 3], [15, 6, 1]], max_pose_attempts=2))
    assert team.completed and team.coverage_fraction == 1.0
    assert team.extra["unreachable_landmarks"] == []


def test_a_warm_start_whose_viewpoint_plan_cannot_route_flies_the_thesis_rule(tmp_path):
    """The caged UAV's viewpoint plan has no path from its home: the warm start is skipped
    with a warning and the plan ends as the thesis rule's does (not an error)."""
    from planner.plan import run_plan

    caged = run_plan(_caged_scenario(tmp_path, [[0, 0, 3]], max_pose_attempts=2, warm_start="on"))
    assert caged.extra["warnings"][0].startswith("t=0.0: warm start skipped, the viewpoint plan failed: ")
    assert not caged.completed and caged.agents[0]["gave_up"]
