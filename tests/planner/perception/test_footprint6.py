"""The chapter 6 footprint (eq. 6.10): properties, gradients, bad parameters."""

from __future__ import annotations

import numpy as np
import pytest

from planner.perception.footprint6 import Footprint6, Footprint6Config
from planner.perception import make_perception
from planner.scenario import ScenarioError, config_from_dict
from tests.planner.perception.gradcheck import check_gradients


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_setup(rng, n_agents=3, n_landmarks=7):
    p = rng.normal(size=(n_agents, 3)) * 2
    n = _unit(rng.normal(size=(n_agents, 3)))
    q = rng.normal(size=(n_landmarks, 3)) * 2
    m = _unit(rng.normal(size=(n_landmarks, 3)))
    return p, n, q, m


@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
def test_gradients_match_finite_differences(gamma):
    rng = np.random.default_rng(3)
    model = Footprint6(Footprint6Config(D=1.3, alpha=2.1, beta=1.9, gamma=gamma))
    p, n, q, m = _random_setup(rng)
    f, df_dp, df_dn = model.evaluate(p, n, q, m)
    assert f.shape == (3, 7) and df_dp.shape == (3, 7, 3) and df_dn.shape == (3, 7, 3)
    # f is smooth everywhere (C^1 at the focal point), so every pair is checked.
    err_p, err_n = check_gradients(model, p, n, q, m, rtol=1e-5, atol=1e-5, min_checked=21)
    assert err_p < 1e-4 and err_n < 1e-4
    np.testing.assert_allclose(model.value(p, n, q, m), f)


def test_gradient_is_continuous_and_zero_at_the_focal_point():
    model = Footprint6(Footprint6Config(D=1.0, gamma=0.0))
    q = np.array([[1.0, 2.0, 0.5]])
    m = np.array([[0.0, 0.0, 1.0]])
    n = np.array([[1.0, 0.0, 0.0]])
    p = q - model.D * n  # landmark exactly at the focal point
    f, df_dp, df_dn = model.evaluate(p, n, q, m)
    assert f[0, 0] == 0.0
    assert np.all(np.isfinite(df_dp)) and np.all(np.isfinite(df_dn))
    np.testing.assert_allclose(df_dp, 0.0, atol=1e-15)
    # Near the focal point the gradient is small (C^1: it tends to the value at the point).
    eps = 1e-7
    _, g_near, _ = model.evaluate(p + eps * np.array([[0.3, -0.4, 0.5]]), n, q, m)
    assert np.linalg.norm(g_near) < 1e-5


def test_nonpositive_and_zero_only_at_the_optimal_pose():
    rng = np.random.default_rng(0)
    model = Footprint6(Footprint6Config(D=1.0, alpha=2.1, beta=1.9, gamma=1.0))
    p, n, q, m = _random_setup(rng, 50, 40)
    assert np.all(model.value(p, n, q, m) <= 0)
    p_star, n_star = model.optimal_pose(q, m)
    np.testing.assert_allclose(n_star, -m)
    np.testing.assert_allclose(p_star, q + m)
    f_star = model.value(p_star, n_star, q, m)
    np.testing.assert_allclose(np.diag(f_star), 0.0, atol=1e-12)
    # Perturbing the optimal pose in position or orientation makes it strictly worse.
    dp = p_star + 0.05 * rng.normal(size=p_star.shape)
    dn = _unit(n_star + 0.05 * rng.normal(size=n_star.shape))
    assert np.all(np.diag(model.value(dp, n_star, q, m)) < 0)
    assert np.all(np.diag(model.value(p_star, dn, q, m)) < 0)


def test_anisotropy_front_is_better_than_behind():
    # Same distance to the focal point: a landmark in front of the camera scores better
    # (alpha - beta) than one behind it (alpha + beta).
    model = Footprint6(Footprint6Config(D=1.0, alpha=2.1, beta=1.9, gamma=0.0))
    p = np.zeros((1, 3))
    n = np.array([[1.0, 0, 0]])
    q = np.array([[2.0, 0, 0], [0.0, 0, 0]])  # 1 m beyond vs 1 m short of the focal point
    m = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    f = model.value(p, n, q, m)[0]
    np.testing.assert_allclose(f, [-(2.1 - 1.9), -(2.1 + 1.9)])


def test_gamma_zero_ignores_landmark_orientation():
    rng = np.random.default_rng(1)
    model = Footprint6(Footprint6Config(gamma=0.0))
    p, n, q, m = _random_setup(rng)
    np.testing.assert_allclose(model.value(p, n, q, m), model.value(p, n, q, -m))


def test_radially_unbounded_from_below():
    model = Footprint6(Footprint6Config())
    q = np.zeros((1, 3))
    m = np.array([[0, 0, 1.0]])
    n = np.array([[1.0, 0, 0]])
    vals = [model.value(np.array([[r, r, r]]), n, q, m)[0, 0] for r in (1, 10, 100)]
    assert vals[0] > vals[1] > vals[2] and vals[2] < -1e4


def test_factory_builds_it():
    model = make_perception({"model": "footprint6", "D": 1.3, "gamma": 0.5})
    assert isinstance(model, Footprint6) and model.D == 1.3 and model.gamma == 0.5
    with pytest.raises(ScenarioError, match=r"perception\.alpha"):
        make_perception({"model": "footprint6", "alpha": 1.0})


def test_interface_attributes():
    model = Footprint6(Footprint6Config())
    assert model.name == "footprint6" and model.occludes is False
    assert model.sensing_radius == np.inf
    assert Footprint6(D=2.0).D == 2.0


@pytest.mark.parametrize(
    "params, field",
    [
        ({"D": 0.0}, "perception.D"),
        ({"alpha": 1.0, "beta": 1.9}, "perception.alpha"),
        ({"beta": -1.0}, "perception.beta"),
        ({"gamma": -0.1}, "perception.gamma"),
        ({"delta": 1.0}, "perception.delta"),
    ],
)
def test_bad_parameters_name_the_field(params, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        config_from_dict(Footprint6Config, params, "perception")


def test_bad_shapes_raise_value_error():
    model = Footprint6(Footprint6Config())
    with pytest.raises(ValueError, match="q"):
        model.value(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), np.zeros((3, 2)), np.zeros((3, 3)))


@pytest.mark.parametrize("gamma", [0.0, 1.0])
def test_pairwise_evaluation_matches_the_dense_diagonal(gamma):
    rng = np.random.default_rng(5)
    model = Footprint6(Footprint6Config(gamma=gamma))
    p, n, q, m = _random_setup(rng, 6, 6)
    f, gp, gn = model.evaluate(p, n, q, m)
    fp, gpp, gnp = model.evaluate_pairs(p, n, q, m)
    k = np.arange(6)
    np.testing.assert_allclose(fp, f[k, k])
    np.testing.assert_allclose(gpp, gp[k, k])
    np.testing.assert_allclose(gnp, gn[k, k])
    np.testing.assert_allclose(model.value_pairs(p, n, q, m), f[k, k])
    # The coordinates-first layout ((3, P) in and out) gives the same numbers.
    ft, gpt, gnt = model.evaluate_pairs(p.T.copy(), n.T.copy(), q.T.copy(), m.T.copy(), coords_first=True)
    assert gpt.shape == (3, 6) and gnt.shape == (3, 6)
    np.testing.assert_allclose(ft, fp, rtol=1e-14)
    np.testing.assert_allclose(gpt.T, gpp, rtol=1e-14)
    np.testing.assert_allclose(gnt.T, gnp, rtol=1e-14)
    np.testing.assert_allclose(model.value_pairs(p.T, n.T, q.T, m.T, coords_first=True), fp, rtol=1e-14)


@pytest.mark.parametrize("jit", ["0", "1"])
@pytest.mark.parametrize("gamma", [0.0, 1.0])
def test_owner_sums_equal_the_per_owner_sums_of_pairs(gamma, jit, monkeypatch):
    """Both paths of OwnerSums (numpy blocks, compiled kernel) give the per-owner sums of
    the aligned-pair evaluation, including a landmark exactly at its owner's optimum."""
    monkeypatch.setenv("PLANNER_JIT", jit)
    rng = np.random.default_rng(11)
    model = Footprint6(Footprint6Config(D=1.25, gamma=gamma))
    p, n, q, m = _random_setup(rng, 3, 40)
    owner = rng.integers(0, 3, size=40)
    owner[owner == 2] = 0  # agent 2 owns nothing: zero sums
    p[0], n[0] = [0.5, -0.25, 2.0], [0.0, 1.0, 0.0]  # binary-exact, so the optimum below is exact
    q[5] = p[owner[5]] + model.D * n[owner[5]]  # a landmark exactly at its owner's focal point
    if gamma > 0:  # ... and one at its owner's optimum (f == 0)
        m[7] = -n[owner[7]]
        q[7] = p[owner[7]] - model.D * m[7]
    sums = model.owner_sums(q, m)
    assert sums.compiled == (jit == "1")
    for _ in range(2):  # the work buffers are reused
        out = sums(p, n, owner)
        f, gp, gn = model.evaluate_pairs(p[owner], n[owner], q, m)
        assert out.shape == (3, 8)
        expected = np.column_stack(
            [np.bincount(owner, col, minlength=3) for col in [f, *gp.T, *gn.T, (f != 0).astype(float)]]
        )
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
        if _ == 0:  # the landmark at the optimum is not perceived
            exact = 7 if gamma > 0 else 5
            assert out[owner[exact], 7] == np.count_nonzero(owner == owner[exact]) - 1
        assert np.all(out[2] == 0)
        tangent = sums(p, n, owner, tangent=True)  # (I - n n^T) df/dn, the rest unchanged
        projected = out[:, 4:7] - np.einsum("ij,ij->i", out[:, 4:7], n)[:, None] * n
        np.testing.assert_allclose(tangent[:, 4:7], projected, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(np.delete(tangent, [4, 5, 6], axis=1), np.delete(out, [4, 5, 6], axis=1))
        p = p + 0.1


def test_owner_sums_refuse_a_partition_that_names_missing_agents():
    rng = np.random.default_rng(2)
    p, n, q, m = _random_setup(rng, 2, 10)
    sums = Footprint6().owner_sums(q, m)
    for owner in (np.full(10, 2), np.full(10, -1), np.zeros(9, dtype=int)):
        with pytest.raises(ValueError, match="owner"):
            sums(p, n, owner)
