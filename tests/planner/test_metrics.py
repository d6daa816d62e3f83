"""The planner-independent coverage scorer (planner.metrics)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.metrics import cumulated_coverage, evaluate_plan, min_separation, path_dynamics, sample_weights
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.scenario import AgentTrajectory


def _traj(t, p, n):
    t = np.asarray(t, dtype=float)
    return AgentTrajectory(
        t=t, p=np.asarray(p, dtype=float), n=np.asarray(n, dtype=float), mode=np.zeros(len(t), dtype=np.int64)
    )


def test_sample_weights_are_the_trapezoid_rule():
    w = sample_weights([0.0, 1.0, 3.0, 3.5])
    np.testing.assert_allclose(w, [0.5, 1.5, 1.25, 0.25])
    assert w.sum() == pytest.approx(3.5)
    assert sample_weights([2.0]).tolist() == [0.0]


def test_hovering_at_the_optimal_pose_accumulates_time():
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.0))
    q = np.array([[0.0, 0, 0], [10.0, 0, 0]])  # the second is out of range
    m = np.array([[0.0, 0, 1], [0.0, 0, 1]])
    t = np.linspace(0, 4, 9)
    traj = _traj(t, np.tile([0.0, 0, 1], (9, 1)), np.tile([0.0, 0, -1], (9, 1)))
    c = cumulated_coverage([traj, traj], q, m, model)
    np.testing.assert_allclose(c, [8.0, 0.0])  # per = 1 for 4 s, twice


def test_resampling_integrates_a_pass_more_finely():
    """A fly-over sampled coarsely: resampling to small steps converges to the integral
    of the perception along the straight segments."""
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.0))
    q, m = np.array([[0.0, 0, 0]]), np.array([[0.0, 0, 1]])
    t = np.array([0.0, 2.0, 4.0])
    p = np.array([[-2.0, 0, 1], [0.3, 0, 1], [2.0, 0, 1]])
    n = np.tile([0.0, 0, -1], (3, 1))
    fine_t = np.linspace(0, 4, 4001)
    fine_p = np.concatenate([np.linspace(p[0], p[1], 2001)[:-1], np.linspace(p[1], p[2], 2001)])
    exact = cumulated_coverage([_traj(fine_t, fine_p, np.tile([0.0, 0, -1], (4001, 1)))], q, m, model)[0]
    coarse = cumulated_coverage([_traj(t, p, n)], q, m, model)[0]
    resampled = cumulated_coverage([_traj(t, p, n)], q, m, model, max_step=0.01)[0]
    assert abs(resampled - exact) < 1e-3 * exact
    assert abs(coarse - exact) > 10 * abs(resampled - exact)


def test_path_dynamics_of_a_known_motion():
    # x = t^3 / 6: v = t^2 / 2, a = t, jerk = 1 (finite differences are exact for a cubic's jerk).
    t = np.arange(0.0, 4.0001, 0.1)
    p = np.column_stack([t**3 / 6, np.zeros_like(t), np.zeros_like(t)])
    speed, accel, jerk = path_dynamics(t, p)
    assert speed == pytest.approx(0.5 * 3.95**2, rel=1e-3)
    assert accel == pytest.approx(3.9, abs=0.06)
    assert jerk == pytest.approx(1.0, rel=1e-6)
    # Chattering: 0.2 m back and forth every 0.2 s step flips v between +1 and -1 m/s: 10 m/s^2.
    t = np.arange(0.0, 4.0, 0.2)
    x = 0.2 * (np.arange(len(t)) % 2)
    assert path_dynamics(t, np.column_stack([x, 0 * x, 0 * x]))[1] == pytest.approx(10.0)


def test_min_separation_on_a_common_clock():
    t = np.linspace(0.0, 10.0, 11)
    a = _traj(t, np.column_stack([t, 0 * t, 0 * t]), np.tile([1.0, 0, 0], (11, 1)))
    # Crosses a's path at x = 5, 1 m above, at t = 5 (its samples at half-seconds).
    tb = np.linspace(0.25, 9.75, 20)
    b = _traj(tb, np.column_stack([np.full(20, 5.0), tb - 5.0, np.ones(20)]), np.tile([1.0, 0, 0], (20, 1)))
    assert min_separation([a, b], dt=0.05) == pytest.approx(1.0, abs=0.01)


def test_evaluate_plan_flags_every_violated_limit():
    from types import SimpleNamespace

    from planner.scenario import PlanResult, Scenario, StructureRef, VehicleLimits

    t = np.arange(0.0, 10.0, 0.2)
    n = np.tile([1.0, 0, 0], (len(t), 1))
    low = _traj(t, np.column_stack([t * 0.2, 0 * t, np.full(len(t), 0.5)]), n)  # 0.5 m above ground < 2
    near = _traj(t, np.column_stack([t * 0.2, 0 * t + 1.0, np.full(len(t), 3.0)]), n)  # 2.7 m from `low`
    result = PlanResult(
        planner="coverage",
        completed=True,
        t_complete=10.0,
        n_landmarks=1,
        coverage_fraction=1.0,
        wall_time_s=0.0,
        agents=[{"id": 0}, {"id": 1}],
        min_separation_m=99.0,
        history={},
        trajectories=[low, near],
    )
    scenario = Scenario(
        planner="coverage",
        structure=StructureRef(path="x"),
        vehicle=VehicleLimits(min_separation=3.0, min_clearance=0.0),
    )
    problem = SimpleNamespace(
        scenario=scenario,
        structure=SimpleNamespace(bounds=(np.zeros(3), np.ones(3))),
        surface=None,
        q=np.array([[100.0, 0, 0]]),
        m=np.array([[1.0, 0, 0]]),
    )
    model = Ellipsoid(EllipsoidConfig())
    figures = evaluate_plan(result, problem, model=model, C_star=1.0)
    rules = {v["rule"] for v in figures["violations"]}
    assert rules == {"altitude", "separation"}
    assert figures["coverage_fraction"] == 0.0  # the landmark is far away: no planner claim counts
    assert figures["agents"][0]["min_agl_m"] == pytest.approx(0.5)


def test_hover_runs_merged_give_the_per_sample_sum():
    """Stop-and-shoot paths repeat a pose for a whole hover; the scorer folds each run into
    one evaluation. Checked against the plain per-sample trapezoid sum."""
    model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.5))
    rng = np.random.default_rng(4)
    q = rng.uniform(-2, 2, (60, 3))
    m = rng.normal(size=(60, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    stops = rng.uniform(-2, 2, (5, 3))
    heading = np.array([0.0, 0.0, -1.0])
    p = np.repeat(stops, [7, 1, 12, 3, 9], axis=0)  # hovers of unequal length, one single sample
    t = np.cumsum(rng.uniform(0.1, 0.6, len(p)))
    n = np.tile(heading, (len(p), 1))
    got = cumulated_coverage([_traj(t, p, n)], q, m, model)
    w = sample_weights(t)
    expected = sum(wk * np.clip(model.value(pk[None], heading[None], q, m)[0], 0, None) for pk, wk in zip(p, w))
    assert expected.max() > 0
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_min_clearance_culls_stretches_without_changing_the_minimum(seed):
    """Long random flights round an L-shaped block (hovers, a pass through a wall, flights
    far off): the culled minimum is the one of evaluating every segment, and it brackets the
    distance of densely resampled points computed independently with trimesh."""
    import trimesh

    from planner.geometry.surface import SurfaceQuery
    from planner.metrics import min_clearance

    mesh = trimesh.util.concatenate(
        [trimesh.creation.box(extents=(6.0, 2.0, 4.0)), trimesh.creation.box(extents=(2.0, 6.0, 4.0))]
    )
    mesh.apply_translation((0.0, 0.0, 2.0))
    surface = SurfaceQuery.from_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.3, size=(900, 3))
    steps[rng.random(900) < 0.3] = 0.0  # hovers: repeated samples
    p = np.array([8.0, 8.0, 3.0]) + np.cumsum(steps, axis=0)
    if seed == 2:  # straight through the block's wall and out again
        p = np.vstack([p, np.linspace([8.0, 0.0, 2.0], [-8.0, 0.0, 2.0], 60)])
    moved = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-12
    every = float(surface.segment_min_distance(p[:-1][moved], p[1:][moved], step=0.1).min())
    culled = min_clearance(p, surface, step=0.1)
    assert culled == pytest.approx(every, abs=1e-6)
    s = np.linspace(0.0, 1.0, 41)[:, None, None]
    dense = (p[:-1][None] + s * (p[1:] - p[:-1])[None]).reshape(-1, 3)
    true = float(np.abs(trimesh.proximity.signed_distance(mesh, dense)).min())
    if seed == 2:
        assert culled == 0.0  # the wall is crossed
    else:
        assert true - 0.06 <= culled <= true + 1e-6
