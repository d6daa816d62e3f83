"""The optional compiled kernels (planner._jit): switch, fallback, and that numba computes
what the same scalar code computes when interpreted."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from planner.planners import coverage
from planner.planners.coverage import objective, run
from planner._jit import jit_enabled
from planner.perception import footprint6

REPO = Path(__file__).resolve().parents[2]
needs_numba = pytest.mark.skipif(not jit_enabled(), reason="numba not installed")


@pytest.mark.parametrize("value", ["0", "off", "False", " no "])
def test_planner_jit_switch_turns_the_kernels_off(value, monkeypatch):
    monkeypatch.setenv("PLANNER_JIT", value)
    assert not jit_enabled()
    q = np.random.default_rng(0).normal(size=(5, 3))
    assert not footprint6.Footprint6().owner_sums(q, q).compiled


def test_a_numba_that_does_not_import_falls_back_to_numpy(tmp_path):
    """A broken numba (here one that raises on import) gives a warning and the numpy path,
    not a failed plan."""
    fake = tmp_path / "numba"
    fake.mkdir()
    (fake / "__init__.py").write_text("raise ImportError('built for another numpy')\n")
    script = textwrap.dedent("""
        import warnings
        import numpy as np
        from planner._jit import jit_enabled
        from planner.perception.footprint6 import Footprint6
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert not jit_enabled()
        assert any("does not import" in str(w.message) for w in caught), caught
        q = np.eye(3)
        sums = Footprint6().owner_sums(q, q)
        assert not sums.compiled
        print(sums(np.zeros((2, 3)), np.eye(3)[:2], np.array([0, 1, 1]))[:, 7].tolist())
    """)
    # PLANNER_AOT=0: the ahead-of-time kernels would need no numba at all
    env = {"PYTHONPATH": f"{tmp_path}:{REPO}", "PATH": "/usr/bin:/bin", "PLANNER_AOT": "0"}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[1.0, 2.0]"


def _random_poses(rng, n_agents):
    p = rng.normal(size=(n_agents, 3))
    n = rng.normal(size=(n_agents, 3))
    return p, n / np.linalg.norm(n, axis=1, keepdims=True)


@needs_numba
@pytest.mark.parametrize("gamma", [0.0, 1.0])
def test_owner_sums_kernel_compiled_equals_interpreted(gamma):
    rng = np.random.default_rng(1)
    p, n = _random_poses(rng, 3)
    q, m = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    owner = rng.integers(0, 3, 30)
    order = np.argsort(owner, kind="stable")
    starts = np.searchsorted(owner[order], np.arange(4))
    kernel = footprint6._owner_sums_kernel
    for tangent in (False, True):
        args = (p, n, q, m, order, starts, 1.1, 2.1, 1.9, gamma, tangent)
        np.testing.assert_allclose(
            kernel(*args, np.empty((3, 8))), kernel.function(*args, np.empty((3, 8))), rtol=1e-13, atol=1e-13
        )


@needs_numba
def test_agent_kernels_compiled_equal_interpreted():
    rng = np.random.default_rng(2)
    n_agents = 5
    grad = rng.normal(size=(n_agents, 2, 3)) * np.array([0.01, 1.0, 50.0, 0.0, 3.0])[:, None, None]
    perceived = np.array([0, 1, 7, 3, 2])
    limits = np.tile([1.0, 0.5], (n_agents, 1))
    room = np.array([np.inf, 0.1, np.inf, 0.01, 2.0])
    args = (grad, perceived, np.array([1.0, 2.0]), True, limits, room, 12.5)
    out_c = (np.empty((n_agents, 2, 3)), np.empty((n_agents, 2)))
    out_i = (np.empty((n_agents, 2, 3)), np.empty((n_agents, 2)))
    run._controls_kernel(*args, *out_c)
    run._controls_kernel.function(*args, *out_i)
    for a, b in zip(out_c, out_i):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=0)
    assert np.all(out_c[1][:, 0] <= np.minimum(1.0, room * 12.5) + 1e-15) and np.all(out_c[1][:, 1] <= 0.5 + 1e-15)

    p, n = _random_poses(rng, n_agents)
    vn, rates = out_c
    ndot = vn[:, 1] - np.einsum("ij,ij->i", vn[:, 1], n)[:, None] * n
    rates = rates.copy()
    rates[:, 1] = np.linalg.norm(ndot, axis=1)
    rates[0, 1], ndot[0] = 0.0, 0.0  # an agent whose camera does not turn
    res_c = (np.empty_like(p), np.empty_like(n))
    res_i = (np.empty_like(p), np.empty_like(n))
    run._advance_kernel(p, n, vn[:, 0], ndot, rates, 0.02, *res_c)
    run._advance_kernel.function(p, n, vn[:, 0], ndot, rates, 0.02, *res_i)
    for a, b in zip(res_c, res_i):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(res_c[1], axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(res_c[1][0], n[0], rtol=0, atol=1e-15)  # renormalised only

    d_c, d_i = np.empty((n_agents, n_agents)), np.empty((n_agents, n_agents))
    assert objective._pair_distances_kernel(p, d_c) == objective._pair_distances_kernel.function(p, d_i)
    np.testing.assert_allclose(d_c, d_i, rtol=1e-15)
    np.testing.assert_allclose(d_c, objective._pair_distances(p)[0], rtol=1e-15)

    at_c = rng.normal(size=p.shape)
    at_i = at_c.copy()
    lb = rng.uniform(0, 2, n_agents)
    new_c, new_i = np.empty(n_agents), np.empty(n_agents)
    objective._lower_bound_kernel(p, at_c, lb, new_c)
    objective._lower_bound_kernel.function(p, at_i, lb, new_i)
    np.testing.assert_allclose(new_c, new_i, rtol=1e-15)
    np.testing.assert_array_equal(at_c, p)


@needs_numba
@pytest.mark.parametrize("smooth", [True, False])
def test_landmark_barrier_kernel_compiled_equals_interpreted(smooth):
    rng = np.random.default_rng(4)
    p, q = rng.uniform(-1, 1, size=(3, 3)), rng.uniform(-1, 1, size=(40, 3))
    agent, body = np.repeat(np.arange(3), 40), np.tile(np.arange(40), 3)
    results = []
    for kernel in (objective._landmark_barrier_kernel, objective._landmark_barrier_kernel.function):
        reach, lb = np.full(3, 0.9), np.array([0.1, 0.5, -0.2])
        out = (np.zeros(3), np.zeros((3, 3)), np.full(3, np.inf))
        flags = kernel(p, q, agent, body, reach, lb, 0.6, smooth, 0.3, *out)
        results.append((flags, reach, lb, out))
    (flags_c, reach_c, lb_c, out_c), (flags_i, reach_i, lb_i, out_i) = results
    assert flags_c == flags_i and flags_c[1]  # some landmark within rho
    d = np.linalg.norm(p[:, None] - q[None], axis=2)
    assert flags_c[0] == pytest.approx(d.min(), rel=1e-15)
    np.testing.assert_allclose(reach_c, np.minimum(0.9, d.min(axis=1)), rtol=1e-15)
    np.testing.assert_allclose(lb_c, np.maximum([0.1, 0.5, -0.2], reach_c), rtol=1e-15)
    for a, b in zip(out_c, out_i):
        np.testing.assert_allclose(a, b, rtol=1e-14)


@needs_numba
def test_gradient_test_kernel_equals_numpy():
    rng = np.random.default_rng(5)
    tol = np.array([1e-3, 2e-3])
    outcomes = set()
    for trial in range(200):
        grad = rng.normal(size=(3, 2, 3)) * 10.0 ** rng.uniform(-6, -1)
        perceived = rng.integers(0, 4, 3)
        asc = coverage.Ascent(
            gamma_i=np.zeros(3), coverage_i=np.zeros(3), gamma=0.0, grad=grad, counts=perceived, perceived=perceived
        )
        expected = run._gradients_within(asc, tol)
        outcomes.add(expected)
        assert run._gradients_within(asc, tol, kernel=run._gradients_within_kernel.get()) == expected
        assert run._gradients_within_kernel.function(grad, perceived, *tol) == expected
    assert outcomes == {True, False}


@needs_numba
def test_inspection_separation_kernel_compiled_equals_numpy():
    """The compiled cyclic projection of the inspection planner's separation filter equals
    its numpy reference (to 1e-12 m/s: summation order), and its result keeps every pair's
    closing speed within its share of kappa (dist - sep_safe) up to the projection's
    stopping tolerance."""
    from planner.planners.inspection.kernels import SEPARATION_TOL, separation_kernel, separation_numpy

    rng = np.random.default_rng(7)
    sep_safe, kappa, v_max = 0.7, 2.0, 1.0
    for n_agents, n_points in ((1, 3), (4, 4), (16, 19)):
        p = rng.uniform(0, 2.0, (n_agents, 3))
        pts = np.vstack([p, rng.uniform(0, 2.0, (n_points - n_agents, 3))])
        v = rng.normal(size=(n_agents, 3))
        share = np.where(rng.random((n_agents, n_points)) < 0.5, 0.5, 1.0)
        args = (p, pts, v, share, sep_safe, kappa, v_max)
        out_c = separation_kernel(*args, np.empty_like(v))
        np.testing.assert_allclose(out_c, separation_numpy(*args), rtol=0, atol=1e-12)
        np.testing.assert_allclose(out_c, separation_kernel.function(*args, np.empty_like(v)), rtol=0, atol=1e-12)
        assert np.all(np.linalg.norm(out_c, axis=1) <= v_max * (1 + 1e-12))
        diff = p[:, None, :] - pts[None, :, :]
        dist = np.linalg.norm(diff, axis=2)
        closing = -np.einsum("ijk,ik->ij", diff / np.maximum(dist, 1e-12)[:, :, None], out_c)
        allowed = share * kappa * np.maximum(dist - sep_safe, 0.0)
        in_reach = (dist > 0) & (dist - sep_safe < v_max / (kappa * share))
        if n_points <= 4:  # few neighbours: converged (a crowd may need more than its passes)
            assert np.all((closing - allowed)[in_reach] <= 10 * SEPARATION_TOL + 1e-12)


def _pair_models():
    from planner.perception.camera import Camera, CameraConfig
    from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig

    return [
        Camera(CameraConfig(standoff_m=3.0, standoff_tolerance_m=0.4, occlusion=False)),
        Ellipsoid(EllipsoidConfig(r=1.0, R=2.5)),
    ]


def _pairs_in_view(rng, n_agents=6, n_landmarks=80):
    """Poses looking at a patch of landmarks from 1-6 m: most pairs in every support,
    some on each side of its limits."""
    q = rng.uniform(-2, 2, (n_landmarks, 3)) * [1.0, 1.0, 0.2]
    m = np.column_stack([rng.normal(0, 0.3, (n_landmarks, 2)), np.ones(n_landmarks)])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    p = np.column_stack([rng.uniform(-2, 2, (n_agents, 2)), rng.uniform(1.0, 6.0, n_agents)])
    n = np.column_stack([rng.normal(0, 0.4, (n_agents, 2)), -np.ones(n_agents)])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p, n, q, m


@needs_numba
@pytest.mark.parametrize("which", [0, 1], ids=["camera", "ellipsoid"])
def test_inspection_pair_kernels_compiled_equal_the_models(which):
    """The compiled pair kernels of the inspection planner compute what the perception
    models' numpy ``evaluate`` and ``value`` compute (to 1e-12: the models expand |q - p|^2
    as dot products about a local origin)."""
    from planner.planners.inspection.kernels import pair_evaluate_kernel, pair_model_params, pair_value

    model = _pair_models()[which]
    kind, prm = pair_model_params(model)
    rng = np.random.default_rng(8)
    p, n, q, m = _pairs_in_view(rng)
    per_ref, dp_ref, dn_ref = model.evaluate(p, n, q, m)
    a, lm = np.repeat(np.arange(len(p)), len(q)), np.tile(np.arange(len(q)), len(p))
    P = len(a)
    for kernel in (pair_evaluate_kernel, pair_evaluate_kernel.function):
        sums = (np.zeros(len(p)), np.zeros((len(p), 3)), np.zeros((len(p), 3)))
        per, dp, dn = kernel(kind, prm, p, n, q, m, a, lm, np.empty(P), np.empty((P, 3)), np.empty((P, 3)), sums)
        np.testing.assert_array_equal(sums[0], np.bincount(a, per, minlength=len(p)))
        for total, grad in zip(sums[1:], (dp, dn)):
            np.testing.assert_array_equal(total, np.stack([np.bincount(a, grad[:, c]) for c in range(3)], axis=1))
        np.testing.assert_allclose(per, per_ref.ravel(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(dp, dp_ref.reshape(-1, 3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(dn, dn_ref.reshape(-1, 3), rtol=0, atol=1e-12)
    assert 0.1 * P < np.count_nonzero(per) < P  # in and out of the support both tested
    assert pair_value(kind, prm, *p[0], *n[0], *q[3], *m[3]) == pytest.approx(per_ref[0, 3], abs=1e-12)


@needs_numba
def test_inspection_turn_kernel_compiled_equals_numpy():
    """The compiled axis step (rotation, pitch-band clip, turn limit) equals its numpy
    reference (kinematics._rotate, _clip_pitch, motion._limit_turn) to 1e-12, with and
    without a band and a limit, on axes at the band's edges, vertical and turning fast."""
    from planner.planners.inspection.kernels import turn_kernel
    from planner.planners.inspection.kinematics import _clip_pitch, _rotate
    from planner.planners.inspection.motion import _limit_turn

    rng = np.random.default_rng(9)
    n = rng.normal(size=(400, 3))
    n[:20] = [0.0, 0.0, -1.0]  # straight down: the clip needs the heading
    n[20:40, 2] = np.abs(n[20:40, 2]) * 5  # steep up, out of the band
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ndot = rng.normal(size=(400, 3)) * rng.choice([0.0, 0.3, 3.0], (400, 1))
    ndot -= np.einsum("ij,ij->i", ndot, n)[:, None] * n
    dt, limit = 0.2, 0.2
    band = (np.sin(np.radians(-89.0)), np.sin(np.radians(29.0)))
    n_in = _clip_pitch(n, band)
    for kernel in (turn_kernel, turn_kernel.function):
        out = kernel(n_in, ndot, dt, True, *band, True, limit, np.empty_like(n))
        expected = _limit_turn(n_in, _clip_pitch(_rotate(n_in, ndot, dt), band, heading=n_in), limit)
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
        out = kernel(n, ndot, dt, True, *band, False, -1.0, np.empty_like(n))
        np.testing.assert_allclose(out, _clip_pitch(_rotate(n, ndot, dt), band), rtol=0, atol=1e-12)
        out = kernel(n, ndot, dt, False, -1.0, 1.0, True, limit, np.empty_like(n))
        np.testing.assert_allclose(out, _rotate(n, ndot, dt), rtol=0, atol=1e-12)
    out = turn_kernel(n_in, ndot, dt, True, *band, True, limit, np.empty_like(n))
    assert np.all(np.einsum("ij,ij->i", out, n_in) >= np.cos(limit) - 1e-9)  # within omega_max dt
    assert np.all((out[:, 2] >= band[0] - 1e-12) & (out[:, 2] <= band[1] + 1e-12))  # in the band


@needs_numba
@pytest.mark.parametrize("which", [0, 1], ids=["camera", "ellipsoid"])
@pytest.mark.parametrize("limits", ["jerk", "a_max", "none"])
def test_inspection_line_search_kernel_equals_the_numpy_method(which, limits, monkeypatch):
    """The compiled step control of the gradient flow (kernels.line_search_kernel) chooses
    the steps the numpy method (MotionMixin._ascent_line_search) chooses, to 1e-12, from
    the same team state: both acceleration limits and none, pitch band, some agents whose
    full step passes Armijo's test and some whose does not."""
    from planner.planners.inspection import InspectionConfig, InspectionTeam
    from planner.scenario import VehicleLimits

    rng = np.random.default_rng(10)
    p, n, q, m = _pairs_in_view(rng, n_agents=8, n_landmarks=120)
    cfg = InspectionConfig(
        C_star=5.0, dt=0.2, limit_acceleration=limits != "none", jerk_max=0.0 if limits == "a_max" else None
    )
    veh = VehicleLimits(
        v_max=2.0, omega_max=1.0, a_max=1.5, min_clearance=0.0, min_separation=0.0, gimbal_pitch_max_deg=30.0
    )
    monkeypatch.setenv("PLANNER_JIT", "1")
    team = InspectionTeam(q, m, _pair_models()[which], cfg, veh, starts=p, dirs=n)
    assert team._pair_kernels is not None
    team.velocity = rng.normal(0, 0.5, (8, 3))
    team.acceleration = rng.normal(0, 0.5, (8, 3))
    team._refresh_views()
    a, lm, per, dp, dn = team._evaluate()
    rate = np.bincount(a, per, minlength=8)
    gp = np.stack([np.bincount(a, dp[:, k], minlength=8) for k in range(3)], axis=1)
    gn = np.stack([np.bincount(a, dn[:, k], minlength=8) for k in range(3)], axis=1)
    assert np.count_nonzero(rate) >= 4
    results = []
    for scale in (0.3, 3.0, 30.0):  # steps from short (pass at once) to far past the maximum
        v = scale * gp + rng.normal(0, 0.1, (8, 3))
        ndot = scale * gn - np.einsum("ij,ij->i", scale * gn, team.n)[:, None] * team.n
        compiled_ = team._ascent_line_search(a, lm, rate, gp, gn, v, ndot)
        kernels, team._pair_kernels = team._pair_kernels, None
        numpy_ = team._ascent_line_search(a, lm, rate, gp, gn, v, ndot)
        team._pair_kernels = kernels
        for x, y in zip(compiled_, numpy_):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
        results.append(np.linalg.norm(compiled_[0] - v, axis=1))
    assert any((r > 1e-9).any() for r in results)  # some steps were shortened


@needs_numba
def test_inspection_front_kernel_equals_numpy():
    """The compiled front-of-tangent-plane filter of the line-of-sight refresh keeps the
    landmarks the numpy expression keeps, in the same order."""
    from planner.planners.inspection.kernels import front_kernel

    rng = np.random.default_rng(11)
    q, m = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    cand = rng.choice(500, 300, replace=False)
    p = np.array([0.3, -0.2, 0.5])
    expected = cand[np.einsum("ij,ij->i", p - q[cand], m[cand]) > -0.4]
    assert 0 < len(expected) < len(cand)
    for kernel in (front_kernel, front_kernel.function):
        out = np.empty_like(cand)
        np.testing.assert_array_equal(out[: kernel(*p.tolist(), q, m, cand, 0.4, out)], expected)


@needs_numba
def test_inspection_ball_kernel_lists_what_the_point_index_lists():
    """The compiled view-list scan gives the landmarks the KD-tree's ball query gives (its
    multi-point lists are sorted, as the scan's), with and without the unfinished filter."""
    from planner.geometry.neighbours import SMALL_POINTS, PointIndex
    from planner.planners.inspection.view_kernels import ball_kernel

    rng = np.random.default_rng(12)
    q = rng.uniform(-30.0, 30.0, size=(SMALL_POINTS + 3000, 3))  # the KD-tree's size
    e_row = np.where(rng.uniform(size=len(q)) < 0.3, 0.0, 1.0)
    x = rng.uniform(-20.0, 20.0, size=(5, 3))
    out = np.empty(len(q), dtype=np.int64)
    for row, expected in zip(x, PointIndex(q).query_ball_point(x, r=12.0)):
        for open_only in (True, False):
            want = expected[e_row[expected] > 0] if open_only else expected
            assert 0 < len(want) < len(q)
            for kernel in (ball_kernel, ball_kernel.function):
                count = kernel(q, *row.tolist(), 12.0 * 12.0, e_row, open_only, out)
                np.testing.assert_array_equal(out[:count], want)


@needs_numba
def test_inspection_sight_kernels_see_what_the_surface_sees():
    """The rays the compiled line-of-sight refresh builds, cast by open3d, give the answers of
    ``SurfaceQuery.visible`` on the wind turbine (open3d's scene), pair for pair."""
    from planner.geometry.structure import load_structure
    from planner.planners.inspection.view_kernels import sight_rays_kernel, sight_visible_kernel

    surface = load_structure(REPO / "assets" / "wind_turbine.ply").surface_query()
    assert surface.casts_with_open3d
    rng = np.random.default_rng(13)
    q = surface.vertices[rng.choice(len(surface.vertices), 2000)]
    p = q[:4] + rng.normal(scale=15.0, size=(4, 3))
    agents = np.array([0, 2, 3])
    cands = [rng.choice(len(q), 600, replace=False) for _ in agents]
    cands[1][0] = 2  # agent 2 stands on landmark 2 (a zero-length ray: visible)
    p[2] = q[2]
    sizes = np.array([len(c) for c in cands])
    flat = np.concatenate(cands)
    expected = surface.visible(p[np.repeat(agents, sizes)], q[flat], target_margin=0.05)
    assert 0.05 < expected.mean() < 0.95
    for rays_kernel, visible_kernel in (
        (sight_rays_kernel, sight_visible_kernel),
        (sight_rays_kernel.function, sight_visible_kernel.function),
    ):
        rays, length, ok = np.empty((len(flat), 6), dtype=np.float32), np.empty(len(flat)), np.empty(len(flat), bool)
        count = rays_kernel(p, agents, sizes, q, flat, np.asarray(surface.origin, dtype=np.float64), rays, length, ok)
        assert count == ok.sum() < len(flat)  # the zero-length ray is cast by none
        vis = np.empty(len(flat), dtype=bool)
        visible_kernel(surface.hit_distances(rays[:count]), length, ok, 0.05, vis)
        np.testing.assert_array_equal(vis, expected)
    # A surface that blocks rays its own way (a scan's reconstruction) keeps its visible().
    from planner.geometry.pointcloud.reconstruct import CloudSurfaceQuery

    assert not object.__new__(CloudSurfaceQuery).casts_with_open3d  # decided by the class alone


@needs_numba
@pytest.mark.parametrize("truth", [True, False])
def test_inspection_coverage_kernel_equals_numpy(truth):
    """The compiled coverage update of a step gives the estimates, contributions and truth
    of team ``step``'s numpy expressions bit for bit (the truth summed over agents in pair
    order) and counts the landmarks each agent now believes finished."""
    from planner.planners.inspection.kernels import coverage_kernel

    rng = np.random.default_rng(4)
    N, M, dt = 5, 60, 0.2
    lists = [np.sort(rng.choice(M, rng.integers(5, 40), replace=False)) for _ in range(N)]
    a = np.repeat(np.arange(N), [len(x) for x in lists])
    lm = np.concatenate(lists)
    per = np.where(rng.random(len(a)) < 0.2, 0.0, rng.random(len(a)))
    e_hat = np.where(rng.random((N, M)) < 0.3, rng.random((N, M)) * 0.15, rng.random((N, M)))
    e_hat[rng.random((N, M)) < 0.1] = 0.0
    contrib, gamma = rng.random((N, M)), rng.random(M) * 3
    # numpy: team.step
    w = per * dt
    old = e_hat[a, lm]
    new = np.maximum(old - w, 0.0)
    crossed = (old > 0) & (new <= 0)
    e_ref, c_ref, g_ref = e_hat.copy(), contrib.copy(), gamma + np.bincount(lm, w, minlength=M)
    e_ref[a, lm] = new
    c_ref[a, lm] += w
    assert 0 < crossed.sum() < len(a)
    for kernel in (coverage_kernel, coverage_kernel.function):
        e, c, g, counts = e_hat.copy(), contrib.copy(), gamma.copy() if truth else np.zeros(0), np.zeros(N, np.int64)
        total = kernel(a, lm, per, dt, e, c, g, np.zeros(M), counts)
        np.testing.assert_array_equal(e, e_ref)
        np.testing.assert_array_equal(c, c_ref)
        if truth:
            np.testing.assert_array_equal(g, g_ref)
        np.testing.assert_array_equal(counts, np.bincount(a[crossed], minlength=N))
        assert total == crossed.sum()


@needs_numba
def test_inspection_watch_kernel_equals_the_numpy_method(monkeypatch):
    """The compiled progress watch restarts the same watches and finds the same stalled
    agents as the numpy ``_watch_progress`` (each then re-plans in both)."""
    from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
    from planner.planners.inspection import DONE, POSE, InspectionConfig, InspectionTeam
    from planner.scenario import VehicleLimits

    def watched_team(jit: str):
        monkeypatch.setenv("PLANNER_JIT", jit)
        rng = np.random.default_rng(8)
        q = rng.uniform(-5, 5, (30, 3))
        m = rng.normal(size=(30, 3))
        m /= np.linalg.norm(m, axis=1, keepdims=True)
        cfg = InspectionConfig(C_star=3.0, dt=0.1, varsigma_prime=1.0, stall_timeout=2.0)
        veh = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.0, min_separation=0.5)
        N = 8
        model = Ellipsoid(EllipsoidConfig(r=1.0, R=2.0))
        team = InspectionTeam(q, m, model, cfg, veh, starts=rng.uniform(-6, 6, (N, 3)), dirs=np.ones((N, 3)))
        team.mode[:] = POSE
        team.mode[1] = DONE
        team.target[:] = np.arange(N)
        team.t = 10.0
        team._heading = team.p + rng.normal(size=(N, 3)) * 3
        team._heading[2] = np.nan  # flies to no point
        team._heading[3] = team.p[3] + 0.1  # at its goal
        team._watch_goal = team._heading.copy()
        team._watch_goal[4] += 1.0  # another point than last step
        team._watch_best = np.linalg.norm(team._heading - team.p, axis=1) + np.array([0, 0, 0, 0, 0, 1.0, 0.1, 0])
        team._watch_since = np.array([9.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 8.0 + 1e-6])  # 7: watched just under 2 s
        team._watch_progress()
        return team

    team, reference = watched_team("1"), watched_team("0")
    assert team._watch_kernel is not None and reference._watch_kernel is None
    for name in ("_watch_goal", "_watch_best", "_watch_since", "replans"):
        np.testing.assert_array_equal(getattr(team, name), getattr(reference, name))
    assert team.replans.tolist() == [0, 0, 0, 0, 0, 0, 1, 0]  # 5 got 1 m closer than its best: restarted


@needs_numba
def test_inspection_refresh_kernel_equals_numpy():
    """The compiled choice of the agents whose view lists a step refreshes is the numpy
    expressions' of team ``_refresh_views`` (moved agents, then stale line-of-sight caches
    with the moved ones' reset), in agent order."""
    from planner.planners.inspection import DONE
    from planner.planners.inspection.kernels import refresh_kernel

    rng = np.random.default_rng(6)
    N = 40
    p = rng.normal(size=(N, 3))
    cand_ref = p + rng.normal(size=(N, 3)) * 0.6
    cand_ref[:3] = np.inf  # never built
    mode = np.where(rng.random(N) < 0.2, DONE, 0).astype(np.int64)
    homing = rng.random(N) < 0.2
    vis_t = rng.uniform(8.0, 10.0, N)
    t, margin, period = 10.0, 0.5, 1.0
    active = (mode != DONE) & ~homing
    moved = np.sqrt(np.einsum("ij,ij->i", p - cand_ref, p - cand_ref)) > margin
    need = np.flatnonzero(active & moved)
    reset = vis_t.copy()
    reset[need] = -np.inf
    stale = np.flatnonzero(active & (t - reset >= period - 1e-9))
    assert 0 < len(need) < len(stale) < N
    for kernel in (refresh_kernel, refresh_kernel.function):
        out_need, out_stale = np.empty(N, np.int64), np.empty(N, np.int64)
        n_need, n_stale = kernel(p, cand_ref, mode, homing, margin, t, vis_t, period, out_need, out_stale)
        np.testing.assert_array_equal(out_need[:n_need], need)
        np.testing.assert_array_equal(out_stale[:n_stale], stale)


@needs_numba
def test_inspection_gradient_controls_kernel_equals_numpy(monkeypatch):
    """The compiled gradient-mode commands (saturated ascent, tangent turn rate, no pitch out
    of the band at its edge) equal the numpy path of MotionMixin._controls to 1e-12, with
    axes on both edges of the band and commands above both limits."""
    from planner.planners.inspection import InspectionConfig, InspectionTeam
    from planner.scenario import VehicleLimits

    rng = np.random.default_rng(12)
    p, n, q, m = _pairs_in_view(rng, n_agents=12, n_landmarks=20)
    lo_deg, hi_deg = -60.0, 30.0
    n[:4] = [[np.cos(np.radians(a)), 0.0, np.sin(np.radians(a))] for a in (-59.0, -59.0, 29.0, 29.0)]  # band edges
    veh = VehicleLimits(
        v_max=1.0,
        omega_max=0.5,
        min_clearance=0.0,
        min_separation=0.0,
        gimbal_pitch_min_deg=lo_deg,
        gimbal_pitch_max_deg=hi_deg,
    )
    monkeypatch.setenv("PLANNER_JIT", "1")
    team = InspectionTeam(q, m, _pair_models()[1], InspectionConfig(gain_p=2.0, gain_n=3.0), veh, starts=p, dirs=n)
    assert team._controls_kernel is not None
    gp, gn = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    gn[:4] = [[0, 0, -1.0], [0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0]]  # out of and into the band at its edges
    compiled_ = team._controls(gp, gn)
    kernel, team._controls_kernel = team._controls_kernel, None
    mixed = team._controls(gp, gn)  # the mixed-mode kernel (limit_controls_kernel) on gradient rows
    limits, team._limit_controls_kernel = team._limit_controls_kernel, None
    assert limits is not None
    numpy_ = team._controls(gp, gn)
    team._controls_kernel, team._limit_controls_kernel = kernel, limits
    for x, y, z in zip(compiled_, numpy_, mixed):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
        np.testing.assert_allclose(z, y, rtol=0, atol=1e-12)
    assert np.linalg.norm(numpy_[0], axis=1).max() == pytest.approx(1.0)  # saturated at v_max
    # Out of the band at its edge: no turn left (the gradient was all pitch); into it: kept.
    assert np.linalg.norm(compiled_[1][[0, 2]], axis=1).max() < 1e-12
    assert compiled_[1][1, 2] > 0.1 and compiled_[1][3, 2] < -0.1


# ------------------------------------------------------------------ ahead-of-time kernels


def test_ahead_of_time_signature_tests_agree_with_the_per_argument_checks():
    """The generated whole-signature test of an export (planner._jit._signature_test)
    accepts exactly the argument lists every per-argument check (``_checker``) accepts."""
    from planner._jit import _checker, _signature_test

    specs = [
        ["array", "float64", 2, "C", False],
        ["array", "int64", 1, "A", True],
        ["float"],
        ["int"],
        ["bool"],
        ["tuple", [["array", "float64", 1, "C", False], ["float"]]],
    ]
    frozen = np.zeros(3, dtype=np.int64)
    frozen.flags.writeable = False
    good = [np.zeros((2, 3)), frozen, 1.5, 3, True, (np.zeros(2), 2.0)]
    variants = [
        [np.zeros((2, 3), dtype=np.float32)],  # dtype
        [np.zeros((3, 2)).T],  # layout
        [np.zeros(3)],  # dimensions
        [None, np.zeros(3, dtype=np.int64)],  # writable where read-only is exported
        [None, None, 1],  # int for float
        [None, None, None, True],  # bool for int
        [None, None, None, np.int64(4)],
        [None, None, None, None, np.bool_(False)],
        [None, None, None, None, None, (np.zeros(2), 2.0, 1.0)],  # tuple length
        [None, None, None, None, None, [np.zeros(2), 2.0]],  # list for tuple
        [None, None, None, None, None, (np.zeros(4)[::2], 2.0)],  # strided item
    ]
    test = _signature_test(specs)
    checks = [_checker(spec) for spec in specs]
    assert test(*good) and all(c(a) for c, a in zip(checks, good))
    for seen in (False, True):  # True: after a match, as _AheadOfTime records it
        if seen:
            test.seen[:] = good
        for variant in variants:
            args = [v if v is not None else g for v, g in zip(variant + [None] * len(good), good)]
            assert test(*args) == all(c(a) for c, a in zip(checks, args)), variant
    assert sum(not test(*[v if v is not None else g for v, g in zip(x + [None] * 6, good)]) for x in variants) >= 9


def _aot_or_skip():
    from planner._jit import aot_kernels

    aot = aot_kernels()
    if aot is None:
        pytest.skip("no ahead-of-time kernels built (python -m scripts.build_kernels)")
    return aot


@pytest.mark.skipif(not jit_enabled() or shutil.which("cc") is None, reason="numba or a C compiler missing")
def test_setup_built_the_ahead_of_time_kernels_for_these_sources():
    """``make setup`` builds them (scripts/build_kernels.py); a kernel edited since, or a
    failed build, shows here rather than as a silently slower start-up."""
    from planner import _jit

    _jit._load_aot.cache_clear()
    aot = _jit.aot_kernels()
    assert aot is not None, "run `python -m scripts.build_kernels` (make setup does)"
    from planner.mission import timing
    from planner.planners.inspection import kernels

    # the kernels of the plan and export paths are in it
    assert {timing._held_speeds_kernel.key, kernels.line_search_kernel.key} <= set(aot[1])


def test_ahead_of_time_exports_compute_what_the_dispatcher_computes():
    from planner.mission import profile, timing
    from planner.planners.coverage import objective

    _aot_or_skip()
    rng = np.random.default_rng(5)
    points = rng.normal(size=(40, 3))
    kernel = objective._pair_distances_kernel  # (points (N, 3), out (N, N)) -> min distance
    aot = kernel.get()
    assert aot._exports, "the build exported this kernel"
    d_aot, d_jit = np.empty((40, 40)), np.empty((40, 40))
    assert aot(points, d_aot) == kernel.dispatcher()(points, d_jit) > 0
    assert np.array_equal(d_aot, d_jit)
    L, v0, v1 = rng.uniform(0.1, 20, 200), rng.uniform(0, 3, 200), rng.uniform(0, 3, 200)
    vmax = np.full(200, 3.0)
    out_aot, out_jit = np.zeros(200), np.zeros(200)
    profile._fastest_cruise_kernel.get()._exports[0][0](L, v0, v1, vmax, 2.0, 8.0, out_aot)
    profile._fastest_cruise_kernel.dispatcher()(L, v0, v1, vmax, 2.0, 8.0, out_jit)
    assert np.array_equal(out_aot, out_jit) and out_aot.any()
    speeds = rng.uniform(0, 3, 300)
    held_aot, held_jit = speeds.copy(), speeds.copy()
    timing._held_speeds_kernel.get()._exports[0][0](held_aot, 0.5, 0.2)
    timing._held_speeds_kernel.dispatcher()(held_jit, 0.5, 0.2)
    assert np.array_equal(held_aot, held_jit) and not np.array_equal(held_aot, speeds)


def test_arguments_no_export_matches_go_to_the_dispatcher_and_writes_land():
    """An export's signature says C-contiguous, writable float64: a strided view, a read-only
    array or integers must not be converted (a copy would lose the kernel's writes) but run
    by numba's dispatcher."""
    from planner.mission import timing

    _aot_or_skip()
    kernel = timing._held_speeds_kernel.get()
    speeds = np.random.default_rng(2).uniform(0, 3, 301)
    expected = speeds[::2].copy()
    kernel(expected, 0.5, 0.2)
    buffer = speeds.copy()
    view = buffer[::2]
    assert not view.flags.c_contiguous
    kernel(view, 0.5, 0.2)  # goes to the dispatcher
    assert np.array_equal(view, expected)
    assert np.array_equal(buffer[1::2], speeds[1::2])
    assert timing._held_speeds_kernel._dispatcher is not None
    frozen = speeds.copy()
    frozen.flags.writeable = False
    test = kernel._exports[0][2]  # the export's signature test: (speeds, float, float)
    assert not test(frozen, 0.5, 0.2) and not test(speeds.astype(np.float32), 0.5, 0.2) and test(speeds, 0.5, 0.2)
    assert not test(speeds, 1, 0.2) and test(speeds, 1.0, 0.2) and test(speeds, np.float64(1.0), 0.2)


def test_a_stale_manifest_is_ignored(tmp_path, monkeypatch):
    import json

    from planner import _jit

    aot = _aot_or_skip()
    manifest = json.loads(_jit.AOT_MANIFEST.read_text())
    manifest["sources"] = "0" * 64  # as after an edit of a kernel module
    stale = tmp_path / "manifest.json"
    stale.write_text(json.dumps(manifest))
    monkeypatch.setattr(_jit, "AOT_MANIFEST", stale)
    _jit._load_aot.cache_clear()
    try:
        assert _jit.aot_kernels() is None
    finally:
        monkeypatch.undo()
        _jit._load_aot.cache_clear()
    assert _jit.aot_kernels() is not None and aot[1]
    monkeypatch.setenv("PLANNER_AOT", "0")
    assert _jit.aot_kernels() is None


def test_a_thesis_plan_process_loads_no_numba_and_plans_what_numba_plans(tmp_path):
    """With the ahead-of-time kernels a one-shot plan of the thesis scenario never imports
    numba, and its trajectories are those of the numba dispatchers (PLANNER_AOT=0)."""
    _aot_or_skip()
    script = textwrap.dedent("""
        import sys, json
        import numpy as np
        from planner.plan import run_plan
        from planner.scenario import load_scenario
        r = run_plan(load_scenario(sys.argv[1]))
        p = np.concatenate([t.p for t in r.trajectories])
        print(json.dumps({"numba": "numba" in sys.modules, "p": p.tolist(), "t": r.t_complete}))
    """)
    scenario = str(REPO / "assets" / "scenarios" / "thesis_ch7_sinusoid.json")
    runs = {}
    for aot in ("1", "0"):
        env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin", "PLANNER_AOT": aot, "OMP_NUM_THREADS": "1"}
        out = subprocess.run(
            [sys.executable, "-c", script, scenario], capture_output=True, text=True, env=env, timeout=300
        )
        assert out.returncode == 0, out.stderr
        runs[aot] = json.loads(out.stdout.strip().splitlines()[-1])
    assert runs["1"]["numba"] is False and runs["0"]["numba"] is True
    assert runs["1"]["t"] == runs["0"]["t"]
    assert np.allclose(runs["1"]["p"], runs["0"]["p"], rtol=0, atol=1e-9)
