"""Chapter 7 inspection planner: the thesis properties of the hybrid controllers, the
cloud invariants and the vehicle limits, on small synthetic problems (fixed seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.cloud.repository import InMemoryRepository
from planner.planners.inspection import (
    DONE,
    GRADIENT,
    TRANSIT,
    InspectionConfig,
    InspectionTeam,
    min_pairwise_distance,
    simulate,
)
from planner.metrics import trajectory_clearance
from planner.perception.camera import Camera, CameraConfig
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.scenario import ScenarioError, VehicleLimits, config_from_dict
from tests.planner.planners.inspection_fixtures import box_structure, sinusoid_sheet, sphere_structure

NO_LIMITS = VehicleLimits(v_max=2.0, omega_max=2.0, min_clearance=0.0, min_separation=0.0)


def _sheet_problem(n_agents=3, seed=0, nx=10, ny=4):
    """Landmarks on a small sinusoid sheet and random starts above it."""
    surface, q, m = sinusoid_sheet(length=6.0, width=3.0, nx=nx, ny=ny)
    rng = np.random.default_rng(seed)
    starts = np.column_stack(
        [rng.uniform(-1, 7, n_agents), rng.uniform(-1, 4, n_agents), rng.uniform(2.0, 3.5, n_agents)]
    )
    dirs = rng.normal(size=(n_agents, 3))
    dirs[:, 2] = -np.abs(dirs[:, 2]) - 0.5
    return surface, q, m, starts, dirs


def _run_steps(team: InspectionTeam, n_steps: int, check=None):
    """Step ``team`` up to ``n_steps`` times (until all done), calling ``check(team, before)``
    after every step with a snapshot of the state before it."""
    events = []
    for _ in range(n_steps):
        before = {
            "p": team.p.copy(),
            "n": team.n.copy(),
            "mode": team.mode.copy(),
            "e_hat": team.e_hat.copy(),
            "gamma": team.gamma.copy(),
            "t": team.t,
            "n_unfinished": team.n_unfinished.copy(),
        }
        new = team.step()
        events.extend(new)
        if check is not None:
            check(team, before, new)
        if team.all_landed:
            break
    return events


# ------------------------------------------------------------------------------ cloud invariants


def test_true_error_never_increases_and_estimates_bound_it_from_above():
    surface, q, m, starts, dirs = _sheet_problem(n_agents=3, seed=1)
    cfg = InspectionConfig(C_star=3.0, dt=0.1, varsigma_prime=0.2, return_home=False)
    team = InspectionTeam(q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=2.5)), cfg, NO_LIMITS, starts=starts, dirs=dirs)
    worst = {"increase": 0.0, "agent_gap": 0.0, "cloud_gap": 0.0}

    def check(team, before, new):
        true_before = np.maximum(cfg.C_star - before["gamma"], 0)
        true_now = np.maximum(cfg.C_star - team.gamma, 0)
        worst["increase"] = max(worst["increase"], float((true_now - true_before).max()))
        # Seed 7.17b, landmark by landmark: every estimate is at least the true error.
        worst["agent_gap"] = min(worst["agent_gap"], float((team.e_hat - true_now[None, :]).min()))
        worst["cloud_gap"] = min(worst["cloud_gap"], float((team.repository.estimates() - true_now).min()))

    events = _run_steps(team, 3000, check)
    assert team.all_landed and team.finished().all()
    assert len(events) > 3 * team.N  # the cloud was really used
    assert worst["increase"] <= 0.0
    assert worst["agent_gap"] >= -1e-9
    assert worst["cloud_gap"] >= -1e-9


def test_access_trigger_and_update_rule():
    """Accesses happen exactly when C_i >= varsigma'(M_i + 1) or the local estimate hits 0,
    and they apply e_cloud <- max(0, e_cloud - c_i), e_i <- e_cloud."""
    surface, q, m, starts, dirs = _sheet_problem(n_agents=2, seed=2)
    cfg = InspectionConfig(C_star=2.0, dt=0.1, varsigma_prime=0.3, return_home=False)
    repo = InMemoryRepository(2.0, n_landmarks=len(q))
    team = InspectionTeam(
        q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=2.5)), cfg, NO_LIMITS, starts=starts, dirs=dirs, repository=repo
    )
    n_checked = 0
    for _ in range(400):
        cloud_before = repo.estimates()
        active = team.mode != DONE
        new = team.step()
        accessed = {e.agent for e in new}
        for i in range(team.N):
            if not active[i]:
                continue
            if i not in accessed:
                # No access: the trigger must be false at the end of the step.
                assert team.C[i] < cfg.varsigma_prime * (team.n_unfinished[i] + 1)
                assert team.n_unfinished[i] > 0
        if len(new) == 1:
            i = new[0].agent
            n_checked += 1
            assert new[0].reason in ("threshold", "done")
            assert np.all(team.contrib[i] == 0) and team.C[i] == 0
            np.testing.assert_allclose(team.e_hat[i], repo.estimates())
            assert np.all(repo.estimates() <= cloud_before + 1e-12)
        if team.all_landed:
            break
    assert n_checked >= 3


@pytest.mark.parametrize("trigger_sum", ["all", "unfinished"])
def test_trigger_sum_counts_what_its_option_names(trigger_sum):
    """(7.20a) as printed sums the perception of all M landmarks; the "unfinished" variant
    only those the agent believes unfinished. One step from a state where the agent
    believes half the landmarks in view finished, against an independent evaluation."""
    surface, q, m, _, _ = _sheet_problem(n_agents=1, seed=3)
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.5))
    p_star, n_star = model.optimal_pose(q, m)
    middle = int(np.argmin(np.linalg.norm(q - q.mean(axis=0), axis=1)))
    starts, dirs = p_star[middle : middle + 1], n_star[middle : middle + 1]  # looking at the sheet's middle
    cfg = InspectionConfig(C_star=2.0, dt=0.1, varsigma_prime=50.0, return_home=False, trigger_sum=trigger_sum)
    team = InspectionTeam(q, m, model, cfg, NO_LIMITS, starts=starts, dirs=dirs)
    per = model.value(team.p, team.n, q, m)[0]
    seen = np.flatnonzero(per > 0)
    assert len(seen) >= 4
    believed_done = seen[::2]
    team.e_hat[0, believed_done] = 0.0
    team.n_unfinished[0] = int(np.count_nonzero(team.e_hat[0] > 0))
    team.step()
    open_ = np.ones(len(q), dtype=bool)
    open_[believed_done] = False
    expected = per.sum() if trigger_sum == "all" else per[open_].sum()
    assert team.C[0] == pytest.approx(cfg.dt * expected, rel=1e-12)
    assert team.rate[0] == pytest.approx(per[open_].sum(), rel=1e-12)  # the controls use the open ones
    np.testing.assert_allclose(team.contrib[0, believed_done], cfg.dt * per[believed_done] * (trigger_sum == "all"))


def test_consecutive_accesses_are_separated_by_a_positive_interval():
    """Between two threshold accesses agent i gathers C_i >= varsigma'(M_i + 1) at a rate
    of at most M_i (per <= 1), so the interval is at least varsigma' / M (seed 7.20)."""
    surface, q, m, starts, dirs = _sheet_problem(n_agents=3, seed=3)
    cfg = InspectionConfig(C_star=3.0, dt=0.05, varsigma_prime=0.1, return_home=False)
    run = simulate(q, m, starts, dirs, Ellipsoid(EllipsoidConfig(r=1.0, R=2.5)), cfg, NO_LIMITS)
    assert run.completed
    bound = cfg.varsigma_prime / len(q)
    intervals = []
    for i in range(3):
        ev = [e for e in run.events if e.agent == i]
        for a, b in zip(ev, ev[1:]):
            intervals.append(b.t - a.t)
            assert b.t - a.t >= cfg.dt - 1e-9
            if b.reason == "threshold":
                assert b.t - a.t >= bound
    assert len(intervals) >= 6
    print(f"minimum inter-access interval {min(intervals):.3f} s (bound varsigma'/M = {bound:.4f} s)")


# ------------------------------------------------------------------------------ controllers


@pytest.mark.parametrize("dynamics", ["first_order", "vehicle"])
@pytest.mark.parametrize("model_name", ["ellipsoid", "camera"])
def test_perception_rate_is_nondecreasing_in_gradient_mode(model_name, dynamics):
    """Seed 7.10: along the gradient flow the rate over a fixed set of landmarks the agent
    thinks unfinished does not decrease. Checked step by step against an independent
    evaluation over the same set. With the first-order flow (velocities set directly, as in
    the seed) the step control keeps it on every step; with the vehicle's acceleration and
    jerk limits the agent's momentum can carry it past a maximum it cannot stop at, so only
    most steps keep it (measured: all with the ellipsoid, 82 % with the camera)."""
    surface, q, m, starts, dirs = _sheet_problem(n_agents=2, seed=4)
    model = (
        Ellipsoid(EllipsoidConfig(r=1.0, R=2.5))
        if model_name == "ellipsoid"
        else Camera(
            CameraConfig(
                standoff_m=1.5, min_distance_m=0.5, max_distance_m=3.5, hfov_deg=90, vfov_deg=90, occlusion=False
            )
        )
    )
    cfg = InspectionConfig(
        C_star=5.0,
        dt=0.02,
        varsigma_prime=0.5,
        epsilon=0.05,
        epsilon_prime=0.5,
        return_home=False,
        limit_acceleration=dynamics == "vehicle",
    )
    team = InspectionTeam(q, m, model, cfg, NO_LIMITS, starts=starts, dirs=dirs)
    stats = {"steps": 0, "worst": 0.0, "increase": 0.0, "drops": 0}

    def check(team, before, new):
        for i in range(team.N):
            if before["mode"][i] != GRADIENT or team.step_mode[i] != GRADIENT:
                continue
            S = before["e_hat"][i] > 0
            r0 = model.value(before["p"][i], before["n"][i], q[S], m[S]).sum()
            r1 = model.value(team.p[i], team.n[i], q[S], m[S]).sum()
            if r0 <= 0:
                continue
            stats["steps"] += 1
            stats["worst"] = min(stats["worst"], r1 - r0)
            stats["increase"] += max(r1 - r0, 0)
            stats["drops"] += r1 < r0 - 1e-9

    _run_steps(team, 600, check)
    assert stats["steps"] > 200
    assert stats["increase"] > 0.1  # the ascent really climbs
    if dynamics == "first_order":
        assert stats["worst"] >= -1e-9
    else:
        assert stats["drops"] <= 0.25 * stats["steps"]


def test_team_gradient_is_the_gradient_of_the_rate():
    """The velocity command of the gradient mode is the gradient of the agent's rate
    (finite differences of the sum of perceptions over the landmarks it thinks unfinished)."""
    surface, q, m, starts, dirs = _sheet_problem(n_agents=2, seed=5)
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.5))
    cfg = InspectionConfig(C_star=5.0, dt=0.05, gain_p=1.0, gain_n=1.0)
    veh = VehicleLimits(v_max=30.0, omega_max=10.0, min_clearance=0.0, min_separation=0.0)  # gp is not saturated
    team = InspectionTeam(q, m, model, cfg, veh, starts=starts + [0, 0, -1.0], dirs=dirs)
    team._refresh_views()
    a, lm, per, dp, dn = team._evaluate()
    gp = np.stack([np.bincount(a, dp[:, k], minlength=team.N) for k in range(3)], axis=1)
    h = 1e-6
    for i in range(team.N):
        S = team.e_hat[i] > 0
        rate = lambda p: model.value(p, team.n[i], q[S], m[S]).sum()
        fd = np.array([(rate(team.p[i] + h * e) - rate(team.p[i] - h * e)) / (2 * h) for e in np.eye(3)])
        assert np.linalg.norm(fd) > 1e-3
        np.testing.assert_allclose(gp[i], fd, rtol=1e-5, atol=1e-7)


def test_culling_never_drops_a_perceived_landmark():
    """The per-agent KD-tree candidate lists (refreshed with a motion margin) give the same
    rate as a brute-force evaluation over every landmark the agent thinks unfinished."""
    surface, q, m, starts, dirs = _sheet_problem(n_agents=3, seed=6, nx=16, ny=6)
    model = Ellipsoid(EllipsoidConfig(r=0.8, R=1.5))
    cfg = InspectionConfig(C_star=2.0, dt=0.1, cull_margin=0.5, varsigma_prime=0.3, return_home=False)
    team = InspectionTeam(q, m, model, cfg, NO_LIMITS, starts=starts, dirs=dirs)
    worst = 0.0
    for _ in range(300):
        p, n, e_hat = team.p.copy(), team.n.copy(), team.e_hat.copy()
        modes = team.mode.copy()
        team.step()
        for i in range(team.N):
            if modes[i] == DONE:
                continue
            S = e_hat[i] > 0
            brute = model.value(p[i], n[i], q[S], m[S]).sum()
            worst = max(worst, abs(brute - team.rate[i]))
        if team.all_landed:
            break
    assert worst < 1e-9


@pytest.mark.parametrize("kind,seed", [("sheet", 0), ("sheet", 7), ("box", 1), ("sphere", 2)])
def test_completes_in_finite_time_from_random_starts(kind, seed):
    rng = np.random.default_rng(seed)
    if kind == "sheet":
        surface, q, m, starts, dirs = _sheet_problem(n_agents=3, seed=seed)
        model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.5))
        veh = VehicleLimits(v_max=1.5, omega_max=1.0, min_clearance=0.3, min_separation=0.5)
    else:
        mesh, surface, q, m = (
            box_structure(count=60, seed=seed) if kind == "box" else sphere_structure(count=60, seed=seed)
        )
        up = m[:, 2] > -0.7  # what can be seen from above the ground
        q, m = q[up], m[up]
        model = Ellipsoid(EllipsoidConfig(r=1.5, R=2.5))
        veh = VehicleLimits(v_max=1.5, omega_max=1.0, min_clearance=0.5, min_separation=0.5)
        ang = rng.uniform(0, 2 * np.pi, 3)
        starts = np.column_stack([6 * np.cos(ang), 6 * np.sin(ang), rng.uniform(1, 5, 3)])
        dirs = -starts * [1, 1, 0]
    cfg = InspectionConfig(C_star=2.0, dt=0.1, varsigma_prime=0.2, t_max=400.0)
    run = simulate(q, m, starts, dirs, model, cfg, veh, surface, floor=0.0)
    assert run.completed, f"not complete at t={run.team.t}"
    assert run.team.finished().all()
    assert run.t_true_complete <= run.t_complete < cfg.t_max
    assert run.team.all_landed  # and everyone flew home
    np.testing.assert_allclose(run.p[-1], starts, atol=cfg.home_tolerance + veh.v_max * cfg.dt)
    _assert_safe(run, surface, veh, floor=0.0)


def _assert_safe(run, surface, veh, floor=None):
    """Clearance on every sample and segment, separation on every segment, speed and turn
    rate limits on every step, no segment through the structure."""
    dt = np.diff(run.t)
    for i in range(run.p.shape[1]):
        p, n = run.p[:, i], run.n[:, i]
        if surface is not None:
            assert trajectory_clearance(surface, p, step=0.05) >= veh.min_clearance - 1e-9
            assert not surface.segments_cross(p[:-1], p[1:]).any()
            assert not surface.inside(p).any()
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
        assert speed.max() <= veh.v_max * (1 + 1e-9)
        turn = np.arccos(np.clip(np.einsum("ij,ij->i", n[:-1], n[1:]), -1, 1)) / dt
        assert turn.max() <= veh.omega_max * (1 + 1e-6)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
        if floor is not None:
            assert p[:, 2].min() >= floor - 1e-9
    if run.p.shape[1] > 1:
        assert min_pairwise_distance(run.p) >= veh.min_separation - 1e-9


def test_pose_mode_routes_around_the_structure():
    """One agent, landmarks only on the far face of a box: the pose mode must go around
    the box (transit on the roadmap), never through it, and finish."""
    mesh, surface, q, m = box_structure(extents=(3.0, 3.0, 4.0), count=200, seed=0)
    far = m[:, 0] > 0.9  # the +x face
    q, m = q[far], m[far]
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=1.8))
    veh = VehicleLimits(v_max=1.5, omega_max=1.0, min_clearance=0.6, min_separation=0.0)
    cfg = InspectionConfig(C_star=1.0, dt=0.1, varsigma_prime=0.2, t_max=300.0)
    start = np.array([[-4.0, 0.0, 2.0]])
    run = simulate(q, m, start, [[1.0, 0, 0]], model, cfg, veh, surface, floor=0.0)
    assert run.completed
    assert (run.mode == TRANSIT).any()
    _assert_safe(run, surface, veh, floor=0.0)


def test_separation_between_agents_crossing_paths():
    """Agents that start on opposite sides and aim at each other's side keep apart."""
    surface, q, m = sinusoid_sheet(length=6.0, width=2.0, nx=12, ny=2)
    starts = np.array([[-1.0, 1.0, 2.5], [7.0, 1.0, 2.5], [3.0, -2.0, 2.5], [3.0, 4.0, 2.5]])
    dirs = np.array([[1.0, 0, -1], [-1.0, 0, -1], [0, 1.0, -1], [0, -1.0, -1]])
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=1.5))
    veh = VehicleLimits(v_max=1.5, omega_max=1.0, min_clearance=0.5, min_separation=1.5)
    cfg = InspectionConfig(C_star=1.5, dt=0.1, varsigma_prime=0.2, t_max=300.0)
    run = simulate(q, m, starts, dirs, model, cfg, veh, surface)
    assert run.completed
    _assert_safe(run, surface, veh)
    print(f"min separation {min_pairwise_distance(run.p):.3f} m (limit {veh.min_separation})")


def test_camera_with_occlusion_inspects_every_side_of_a_box():
    mesh, surface, q, m = box_structure(extents=(3.0, 3.0, 3.0), count=80, seed=3)
    up = m[:, 2] > -0.5  # no landmark on the ground face
    q, m = q[up], m[up]
    model = Camera(
        CameraConfig(standoff_m=3.0, min_distance_m=1.5, max_distance_m=6.0, max_incidence_deg=70), surface=surface
    )
    veh = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=1.0, min_separation=1.0)
    cfg = InspectionConfig(C_star=1.0, dt=0.2, varsigma_prime=0.05, epsilon=0.2, epsilon_prime=0.8, t_max=600.0)
    starts = np.array([[-6.0, 0, 1.5], [6.0, 0, 1.5]])
    run = simulate(q, m, starts, -starts * [1, 1, 0], model, cfg, veh, surface, floor=0.0)
    assert run.completed and run.team.finished().all()
    assert not run.team.warnings
    _assert_safe(run, surface, veh, floor=0.0)


def test_pose_targets_are_safe_and_see_their_landmark():
    mesh, surface, q, m = box_structure(extents=(3.0, 3.0, 3.0), count=80, seed=3)
    model = Camera(CameraConfig(standoff_m=2.0, min_distance_m=1.0, max_distance_m=5.0), surface=surface)
    veh = VehicleLimits(min_clearance=1.5, min_separation=0.0)
    cfg = InspectionConfig(C_star=1.0, dt=0.1)
    team = InspectionTeam(
        q, m, model, cfg, veh, starts=[[-6.0, 0, 1.5]], dirs=[[1.0, 0, 0]], surface=surface, floor=0.0
    )
    assert np.isnan(team.star_value).all()  # refined lazily, when first targeted
    team.refine_targets()
    reachable = m[:, 2] > -0.5  # bottom-face landmarks cannot be seen from z >= 0
    assert np.all(team.star_value[reachable] > 0.5)
    assert np.all(team.star_value[~reachable] == 0)
    assert team.warnings and "no safe pose" in team.warnings[0]
    assert np.all(surface.distance(team.p_star) >= team.d_safe - 1e-9)
    assert team.p_star[:, 2].min() >= 0.0


# ------------------------------------------------------------------------------ API


def test_single_agent_teams_sharing_a_repository_complete_the_mission():
    """The per-agent stepping API (one UAV per process in a deployment): teams of one share
    only the repository and each other's positions."""
    surface, q, m, starts, dirs = _sheet_problem(n_agents=3, seed=8)
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.5))
    cfg = InspectionConfig(C_star=2.0, dt=0.1, varsigma_prime=0.2, return_home=False)
    veh = VehicleLimits(v_max=1.5, omega_max=1.0, min_clearance=0.0, min_separation=0.5)
    repo = InMemoryRepository(cfg.C_star, n_landmarks=len(q))
    teams = [
        InspectionTeam(
            q,
            m,
            model,
            cfg,
            veh,
            starts=starts[i : i + 1],
            dirs=dirs[i : i + 1],
            repository=repo,
            agent_ids=[i],
            track_truth=False,
        )
        for i in range(3)
    ]
    positions = []
    for _ in range(2000):
        for k, team in enumerate(teams):
            others = np.vstack([t.p for j, t in enumerate(teams) if j != k])
            team.step(others)
        positions.append(np.vstack([t.p for t in teams]))
        if all(t.all_landed for t in teams):
            break
    assert all(t.all_landed for t in teams)
    assert not repo.estimates().any()
    assert {a.agent for a in repo.access_log} == {0, 1, 2}
    assert min_pairwise_distance(np.asarray(positions)) >= veh.min_separation - 1e-9


def test_progress_events_and_history():
    surface, q, m, starts, dirs = _sheet_problem(n_agents=2, seed=9)
    cfg = InspectionConfig(C_star=2.0, dt=0.1, varsigma_prime=0.2, progress_interval=2.0, history_interval=1.0)
    events = []
    run = simulate(q, m, starts, dirs, Ellipsoid(EllipsoidConfig(r=1.0, R=2.5)), cfg, NO_LIMITS, progress=events.append)
    assert run.completed and len(events) >= 3
    assert {"t", "coverage_fraction", "E_true", "E_cloud", "agents", "cloud_accesses"} <= set(events[0])
    assert events[-1]["coverage_fraction"] == 1.0 and events[-1]["E_cloud"] == 0.0
    assert sum(len(e["cloud_accesses"]) for e in events) == len(run.events)
    assert {"id", "mode", "p", "n"} <= set(events[0]["agents"][0])
    h = run.history
    assert len(h["t"]) == len(h["E_true"]) == len(h["E_cloud"]) >= 5
    assert np.all(np.diff(h["E_true"]) <= 1e-12) and np.all(np.diff(h["E_cloud"]) <= 1e-12)
    assert np.all(np.asarray(h["E_cloud"]) >= np.asarray(h["E_true"]) - 1e-9)
    assert h["E_true"][0] == pytest.approx(cfg.C_star * len(q))


def test_should_stop_ends_the_run_early():
    surface, q, m, starts, dirs = _sheet_problem(n_agents=2, seed=9)
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] > 20

    run = simulate(
        q,
        m,
        starts,
        dirs,
        Ellipsoid(EllipsoidConfig(r=1.0, R=2.5)),
        InspectionConfig(dt=0.1),
        NO_LIMITS,
        should_stop=stop,
    )
    assert run.stopped and not run.completed and len(run.t) == 21


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("C_star", -1.0, "inspection.C_star"),
        ("epsilon", 0.0, "inspection.epsilon"),
        ("epsilon_prime", 0.05, "inspection.epsilon_prime"),
        ("varsigma_prime", 0.0, "inspection.varsigma_prime"),
        ("dt", 0.0, "inspection.dt"),
        ("bogus", 1, "inspection.bogus"),
    ],
)
def test_bad_config_names_the_field(field, value, message):
    with pytest.raises(ScenarioError, match=message):
        config_from_dict(
            InspectionConfig, {field: value, **({"epsilon": 0.1} if field == "epsilon_prime" else {})}, "inspection"
        )


def test_bad_team_inputs_raise_value_error():
    surface, q, m, starts, dirs = _sheet_problem(n_agents=2, seed=0)
    model = Ellipsoid()
    with pytest.raises(ValueError, match="dirs"):
        InspectionTeam(q, m, model, InspectionConfig(), NO_LIMITS, starts=starts, dirs=dirs[:1])
    with pytest.raises(ValueError, match="repository"):
        InspectionTeam(
            q,
            m,
            model,
            InspectionConfig(),
            NO_LIMITS,
            starts=starts,
            dirs=dirs,
            repository=InMemoryRepository(1.0, n_landmarks=len(q) + 1),
        )
    with pytest.raises(ValueError, match="at least one"):
        InspectionTeam(q[:0], m[:0], model, InspectionConfig(), NO_LIMITS, starts=starts, dirs=dirs)


def test_unreachable_landmarks_end_the_mission_and_are_reported():
    """Landmarks on the ground face of a box cannot be seen from above the ground: the
    agents finish everything else, sync with the cloud, give up and fly home, long before
    t_max; the run is complete (every reachable landmark reached C*, DESIGN.md 8.1) once the
    cloud lists only those, and they are reported as unreachable."""
    mesh, surface, q, m = box_structure(extents=(3.0, 3.0, 3.0), count=80, seed=3)
    model = Ellipsoid(EllipsoidConfig(r=1.5, R=2.5))
    veh = VehicleLimits(v_max=1.5, omega_max=1.0, min_clearance=0.5, min_separation=0.5)
    cfg = InspectionConfig(C_star=1.0, dt=0.1, varsigma_prime=0.1, t_max=900.0)
    starts = np.array([[-6.0, 0, 1.5], [6.0, 0, 1.5]])
    # The floor 10 cm above the ground face: at exactly its height (floor 0) an agent that
    # settles on the floor smoothly (the floor is a barrier) sees the face edge-on through the
    # box (the ellipsoid has no occlusion) and finishes it.
    run = simulate(q, m, starts, -starts * [1, 1, 0], model, cfg, veh, surface, floor=0.1)
    team = run.team
    assert run.completed and run.t_complete is not None and run.t_complete <= team.t
    assert team.all_landed and team.gave_up.all() and team.t < 300.0
    assert any(e.reason == "unreachable" for e in run.events)
    assert np.isnan(team.done_t).all()
    # Out of reach: no safe pose perceives them (the ellipsoid sees through the box, so a
    # few ground-face landmarks near the edges are still perceived from the side).
    unreachable = team.star_value <= 0
    assert unreachable.any() and np.all(m[unreachable, 2] < -0.5)
    left = ~team.finished()
    assert left.any() and np.all(unreachable[left])  # nothing reachable was left
    _assert_safe(run, surface, veh, floor=0.1)
