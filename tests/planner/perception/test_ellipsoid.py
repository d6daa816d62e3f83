"""The thesis chapter 7 perception model: formula, gradients, properties P1-P3."""

import numpy as np
import pytest

from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from tests.planner.perception.gradcheck import check_gradients, smooth_mask

R_FOCAL, R_BALL = 1.0, 2.0


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.fixture
def model():
    return Ellipsoid(EllipsoidConfig(r=R_FOCAL, R=R_BALL))


def random_landmarks(rng, k, spread=3.0):
    return rng.uniform(-spread, spread, (k, 3)), unit(rng.normal(size=(k, 3)))


def poses_near(rng, model, q, m, n_agents, jitter=0.8):
    """Agent poses scattered around the optimal poses of random landmarks, so that most
    (agent, landmark) pairs nearby have a non-zero perception."""
    idx = rng.integers(0, len(q), n_agents)
    p_star, n_star = model.optimal_pose(q[idx], m[idx])
    p = p_star + rng.normal(scale=jitter, size=p_star.shape)
    n = unit(n_star + rng.normal(scale=0.5, size=n_star.shape))
    return p, n


def reference_per(p, n, q, m, r, R):
    """Seed eqs 7.21-7.22 (with the corrected incidence sign), one pair at a time."""
    d = q - p - r * n
    s = d @ n
    if s > 0:
        f = max(0.0, 1 - d @ d / R**2)
    else:
        f = max(0.0, 1 - s**2 / r**2 - (d @ d - s**2) / R**2)
    return f * max(0.0, -(n @ m))


def test_matches_the_thesis_formula_pair_by_pair(model):
    rng = np.random.default_rng(1)
    q, m = random_landmarks(rng, 40, spread=1.5)
    p, n = poses_near(rng, model, q, m, 7)
    per = model.value(p, n, q, m)
    ref = np.array(
        [[reference_per(p[i], n[i], q[k], m[k], R_FOCAL, R_BALL) for k in range(len(q))] for i in range(len(p))]
    )
    assert np.count_nonzero(ref) > 20
    np.testing.assert_allclose(per, ref, atol=1e-12)
    np.testing.assert_allclose(model.evaluate(p, n, q, m)[0], ref, atol=1e-12)


def test_gradients_match_finite_differences(model):
    rng = np.random.default_rng(2)
    q, m = random_landmarks(rng, 60, spread=1.5)
    p, n = poses_near(rng, model, q, m, 8)
    mask = smooth_mask(model, p, n, q, m)
    # Kinks (f = 0 or n.m = 0 within h) are rare on random poses.
    assert mask.mean() > 0.95
    check_gradients(model, p, n, q, m, mask=mask, min_checked=40)


def test_gradients_far_from_the_origin(model):
    # Georeferenced-size coordinates: the dot-product expansion must not lose precision.
    rng = np.random.default_rng(3)
    q, m = random_landmarks(rng, 30)
    p, n = poses_near(rng, model, q, m, 5)
    shift = np.array([4.0e5, -6.0e6, 120.0])
    base = model.evaluate(p, n, q, m)
    moved = model.evaluate(p + shift, n, q + shift, m)
    for a, b in zip(base, moved):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_values_in_unit_interval(model):
    rng = np.random.default_rng(4)
    q, m = random_landmarks(rng, 200)
    p, n = poses_near(rng, model, q, m, 20, jitter=1.5)
    per = model.value(p, n, q, m)
    assert per.min() >= 0.0 and per.max() <= 1.0
    assert np.count_nonzero(per) > 100


def test_p1_c1_across_the_focal_plane(model):
    # Move the agent along its axis so that s = d.n crosses 0 (ball branch <-> near
    # half-ellipsoid branch): value and both gradients must be continuous.
    q = np.array([[0.0, 0.4, 0.0]])
    m = np.array([[-1.0, 0.0, 0.0]])
    n = np.array([[1.0, 0.0, 0.0]])
    p0 = np.array([[-R_FOCAL, 0.0, 0.0]])  # s = (q - p).n - r = 0 here
    assert ((q - p0 - R_FOCAL * n) @ n.T).item() == 0.0
    out = {}
    for eps in (1e-4, -1e-4):
        out[eps] = model.evaluate(p0 - eps * n, n, q, m)  # eps > 0: s > 0 side
    for a, b in zip(out[1e-4], out[-1e-4]):
        assert np.all(np.abs(a - b) < 1e-3)
    assert out[1e-4][0].item() > 0.3
    # Each side's gradient is the derivative of its own branch there.
    for eps in (1e-4, -1e-4):
        check_gradients(model, p0 - eps * n, n, q, m, h=1e-6)


def test_p2_zero_beyond_sensing_radius(model):
    assert model.sensing_radius == R_FOCAL + R_BALL
    rng = np.random.default_rng(5)
    q, m = random_landmarks(rng, 300, spread=8.0)
    p = rng.uniform(-8, 8, (30, 3))
    n = unit(rng.normal(size=(30, 3)))
    per, gp, gn = model.evaluate(p, n, q, m)
    far = np.linalg.norm(p[:, None] - q[None], axis=-1) > model.sensing_radius
    assert far.sum() > 1000
    assert np.all(per[far] == 0) and np.all(gp[far] == 0) and np.all(gn[far] == 0)
    # The radius is tight: just inside it, straight ahead and frontal, perception is > 0.
    q1, m1 = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    p1 = np.array([[0.0, 0.0, model.sensing_radius - 1e-3]])
    assert model.value(p1, -m1, q1, m1).item() > 0


def test_p3_optimal_pose(model):
    rng = np.random.default_rng(6)
    q, m = random_landmarks(rng, 25)
    p_star, n_star = model.optimal_pose(q, m)
    np.testing.assert_allclose(p_star, q + R_FOCAL * m)
    np.testing.assert_allclose(n_star, -m)
    per, gp, gn = model.evaluate(p_star, n_star, q, m)
    diag = np.arange(len(q))
    np.testing.assert_allclose(per[diag, diag], 1.0, atol=1e-12)
    np.testing.assert_allclose(gp[diag, diag], 0.0, atol=1e-9)
    # The Euclidean n-gradient is normal to the sphere: Skew(n) dper_dn = n x dper_dn = 0.
    np.testing.assert_allclose(np.cross(n_star, gn[diag, diag]), 0.0, atol=1e-9)
    # A strict local maximum: every small pose perturbation lowers the perception.
    for _ in range(20):
        dp = rng.normal(scale=0.05, size=p_star.shape)
        dn = unit(n_star + rng.normal(scale=0.05, size=n_star.shape))
        per_pert = model.value(p_star + dp, dn, q, m)[diag, diag]
        assert np.all(per_pert < 1.0)


def test_incidence_sign_rewards_looking_at_the_surface(model):
    q, m = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    p = np.array([[0.0, 0.0, 1.0]])
    assert model.value(p, np.array([[0.0, 0.0, -1.0]]), q, m).item() == pytest.approx(1.0)
    # Same focal geometry but the surface faces away from the camera: nothing seen.
    assert model.value(-p, np.array([[0.0, 0.0, 1.0]]), q, m).item() == 0.0


def test_degenerate_inputs_are_finite(model):
    q = np.zeros((2, 3))
    m = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    p = np.zeros((1, 3))  # p == q
    n = np.array([[0.0, 0.0, -1.0]])
    for out in model.evaluate(p, n, q, m):
        assert np.all(np.isfinite(out))
    per, gp, gn = model.evaluate(q[0], n[0], q[0], m[0])  # single (3,) rows
    assert per.shape == (1, 1) and gp.shape == (1, 1, 3) and gn.shape == (1, 1, 3)
    per, gp, gn = model.evaluate(np.zeros((0, 3)), np.zeros((0, 3)), q, m)
    assert per.shape == (0, 2) and gp.shape == (0, 2, 3)
    with pytest.raises(ValueError, match="q and m"):
        model.value(p, n, q, m[:1])


def test_visible_mask_zeroes_hidden_pairs(model):
    rng = np.random.default_rng(7)
    q, m = random_landmarks(rng, 20)
    p, n = model.optimal_pose(q[:3], m[:3])
    visible = rng.random((3, 20)) > 0.5
    per, gp, gn = model.evaluate(p, n, q, m)
    per_v, gp_v, gn_v = model.evaluate(p, n, q, m, visible=visible)
    np.testing.assert_array_equal(per_v, np.where(visible, per, 0.0))
    np.testing.assert_array_equal(gp_v, np.where(visible[..., None], gp, 0.0))
    np.testing.assert_array_equal(gn_v, np.where(visible[..., None], gn, 0.0))
    np.testing.assert_array_equal(model.value(p, n, q, m, visible=visible), per_v)
    assert model.occludes is False


@pytest.mark.parametrize("fraction", [0.0, 2.0])
def test_dense_and_sparse_gradient_paths_agree(model, monkeypatch, fraction):
    import planner.perception.ellipsoid as ellipsoid_module

    rng = np.random.default_rng(8)
    q, m = random_landmarks(rng, 50, spread=1.5)
    p, n = poses_near(rng, model, q, m, 6)
    visible = rng.random((6, 50)) > 0.2
    expected = model.evaluate(p, n, q, m, visible=visible)
    monkeypatch.setattr(ellipsoid_module, "_SPARSE_FRACTION", fraction)  # force one path
    got = model.evaluate(p, n, q, m, visible=visible)
    for a, b in zip(got, expected):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    mask = smooth_mask(model, p, n, q, m, visible=visible)
    check_gradients(model, p, n, q, m, mask=mask, min_checked=30, visible=visible)
