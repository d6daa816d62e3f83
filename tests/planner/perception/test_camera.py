"""The real-camera perception model: gradients, P1-P3, limits, GSD, occlusion, errors."""

import math

import numpy as np
import pytest
import trimesh

import planner.perception.camera as camera_module
from planner.geometry.surface import SurfaceQuery
from planner.perception import make_perception
from planner.perception.camera import Camera, CameraConfig
from planner.scenario import ScenarioError
from tests.planner.perception.gradcheck import check_gradients

UP = np.array([[0.0, 0.0, 1.0]])
DOWN = -UP
ORIGIN = np.zeros((1, 3))


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def camera(**params):
    params.setdefault("occlusion", False)
    return make_perception({"model": "camera", **params})


def scattered_poses(rng, model, k=300, n_agents=10, spread=3.0):
    """Landmarks in a cube and agents near the optimal poses of some of them."""
    q = rng.uniform(-spread, spread, (k, 3))
    m = unit(rng.normal(size=(k, 3)))
    idx = rng.integers(0, k, n_agents)
    p_star, n_star = model.optimal_pose(q[idx], m[idx])
    p = p_star + rng.normal(scale=0.3 * model.standoff, size=p_star.shape)
    n = unit(n_star + rng.normal(scale=0.4, size=n_star.shape))
    return p, n, q, m


@pytest.mark.parametrize("tolerance", [0.0, 0.6])
@pytest.mark.parametrize("sparse_fraction", [0.0, 2.0])  # force dense / sparse assembly
def test_gradients_match_finite_differences(monkeypatch, tolerance, sparse_fraction):
    monkeypatch.setattr(camera_module, "_SPARSE_FRACTION", sparse_fraction)
    model = camera(standoff_m=4.0, standoff_tolerance_m=tolerance)
    rng = np.random.default_rng(11)
    p, n, q, m = scattered_poses(rng, model)
    # The model is C^1 everywhere (no occlusion here): no pair needs excluding.
    check_gradients(model, p, n, q, m, min_checked=60, atol=2e-6, rtol=1e-4)


def test_gradients_with_a_visibility_mask():
    model = camera(standoff_m=4.0)
    rng = np.random.default_rng(12)
    p, n, q, m = scattered_poses(rng, model)
    visible = rng.random((len(p), len(q))) > 0.3
    per_all = model.value(p, n, q, m)
    per, gp, gn = model.evaluate(p, n, q, m, visible=visible)
    np.testing.assert_array_equal(per, np.where(visible, per_all, 0.0))
    assert np.all(gp[~visible] == 0) and np.all(gn[~visible] == 0)
    check_gradients(model, p, n, q, m, min_checked=40, atol=2e-6, visible=visible)


def test_values_in_unit_interval_and_value_matches_evaluate():
    model = camera(standoff_m=3.0, standoff_tolerance_m=0.3)
    rng = np.random.default_rng(13)
    p, n, q, m = scattered_poses(rng, model, k=500, n_agents=20)
    per = model.value(p, n, q, m)
    assert per.min() >= 0.0 and per.max() <= 1.0
    assert np.count_nonzero(per) > 100
    np.testing.assert_allclose(model.evaluate(p, n, q, m)[0], per, rtol=0, atol=1e-15)


def test_p1_fades_to_zero_with_zero_slope_at_every_limit():
    model = camera(
        standoff_m=5.0, min_distance_m=2.0, max_distance_m=9.0, hfov_deg=60, vfov_deg=40, max_incidence_deg=50
    )
    q, m = ORIGIN, UP

    def at(p, n):
        per, gp, gn = model.evaluate(np.atleast_2d(p), np.atleast_2d(n), q, m)
        return per.item(), np.abs(gp).max(), np.abs(gn).max()

    eps = 1e-5
    # Depth: on the normal, looking straight down, just inside min and max distance.
    for z in (2.0 + eps, 9.0 - eps):
        per, gp, gn = at([0, 0, z], [0, 0, -1])
        assert 0 < per < 1e-9 and gp < 1e-3 and gn < 1e-3
    # Off-axis: tilt the axis to just inside the smaller half-FOV (20 degrees).
    for angle, inside in ((20 - 1e-5, True), (20 + 1e-5, False)):
        a = math.radians(angle)
        per, gp, gn = at([0, 0, 5], [math.sin(a), 0, -math.cos(a)])
        assert (0 < per < 1e-9) if inside else per == 0
        assert gp < 1e-3 and gn < 1e-3
    # Incidence: move along a circle of radius 5 around q, looking at it.
    for angle, inside in ((50 - 1e-5, True), (50 + 1e-5, False)):
        a = math.radians(angle)
        p = 5 * np.array([math.sin(a), 0, math.cos(a)])
        per, gp, gn = at(p, -p / 5)
        assert (0 < per < 1e-9) if inside else per == 0
        assert gp < 1e-3 and gn < 1e-3


def test_p2_zero_beyond_sensing_radius():
    model = camera(standoff_m=4.0, max_distance_m=7.0)
    assert model.sensing_radius == 7.0
    rng = np.random.default_rng(14)
    q = rng.uniform(-10, 10, (400, 3))
    m = unit(rng.normal(size=(400, 3)))
    p = rng.uniform(-10, 10, (30, 3))
    # Every agent looks at some landmark so that many near pairs are seen.
    n = unit(q[rng.integers(0, 400, 30)] - p)
    per, gp, gn = model.evaluate(p, n, q, m)
    far = np.linalg.norm(p[:, None] - q[None], axis=-1) >= model.sensing_radius
    assert far.sum() > 1000
    assert np.all(per[far] == 0) and np.all(gp[far] == 0) and np.all(gn[far] == 0)
    # Tight: frontal, on the axis, just inside max distance.
    assert model.value(np.array([[0, 0, 7.0 - 1e-3]]), DOWN, ORIGIN, UP).item() > 0


def test_p3_optimal_pose_gives_exactly_one_with_zero_gradients():
    model = camera(target_gsd_mm=1.5)
    rng = np.random.default_rng(15)
    q = rng.uniform(-50, 50, (40, 3))
    m = unit(rng.normal(size=(40, 3)))
    p_star, n_star = model.optimal_pose(q, m)
    np.testing.assert_allclose(p_star, q + model.standoff * m)
    np.testing.assert_allclose(n_star, -m)
    per, gp, gn = model.evaluate(p_star, n_star, q, m)
    diag = np.arange(len(q))
    assert np.all(per[diag, diag] == 1.0)
    np.testing.assert_allclose(gp[diag, diag], 0.0, atol=1e-10)
    np.testing.assert_allclose(gn[diag, diag], 0.0, atol=1e-10)
    # A strict local maximum (no standoff tolerance band here).
    for _ in range(10):
        dp = rng.normal(scale=0.05, size=p_star.shape)
        dn = unit(n_star + rng.normal(scale=0.02, size=n_star.shape))
        assert np.all(model.value(p_star + dp, dn, q, m)[diag, diag] < 1.0)


def test_depth_profile_peaks_at_standoff_and_vanishes_at_the_limits():
    model = camera(standoff_m=5.0, min_distance_m=2.0, max_distance_m=11.0, standoff_tolerance_m=1.0)
    z = np.linspace(1.0, 12.0, 221)
    p = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    per = model.value(p, np.repeat(DOWN, len(z), axis=0), ORIGIN, UP)[:, 0]
    assert np.all(per[(z <= 2.0) | (z >= 11.0)] == 0)
    assert np.all(per[(z >= 4.0) & (z <= 6.0)] == 1.0)  # the tolerance band
    rising, falling = (z > 2.0) & (z < 4.0), (z > 6.0) & (z < 11.0)
    assert np.all(np.diff(per[rising]) > 0) and np.all(np.diff(per[falling]) < 0)


def test_field_of_view_is_the_inscribed_cone():
    # hfov 80 / vfov 40: a landmark 30 degrees off axis is inside the wide side of the
    # image but outside the inscribed cone (20 degrees), so it does not count.
    model = camera(standoff_m=5.0, hfov_deg=80, vfov_deg=40)
    assert model.half_fov == pytest.approx(math.radians(20))
    for angle, seen in ((10, True), (19, True), (30, False)):
        a = math.radians(angle)
        n = np.array([[math.sin(a), 0, -math.cos(a)]])
        assert (model.value(np.array([[0, 0, 5.0]]), n, ORIGIN, UP).item() > 0) == seen


def test_incidence_limit_and_back_faces():
    model = camera(standoff_m=5.0, max_incidence_deg=45)
    for angle, seen in ((0, True), (40, True), (50, False), (120, False), (180, False)):
        a = math.radians(angle)
        p = 5 * np.array([[math.sin(a), 0, math.cos(a)]])
        assert (model.value(p, -p / 5, ORIGIN, UP).item() > 0) == seen, angle


def test_standoff_from_ground_sampling_distance():
    model = camera(hfov_deg=90, vfov_deg=60, image_width_px=4000, target_gsd_mm=2.0)
    # footprint width 2 D tan(45 deg) = 2 D covers 4000 px at 2 mm: D = 4 m.
    assert model.standoff == pytest.approx(4.0)
    assert model.gsd_mm(model.standoff) == pytest.approx(2.0)
    assert (model.min_distance, model.max_distance) == pytest.approx((2.0, 8.0))
    assert camera().standoff == camera_module.DEFAULT_STANDOFF_M


@pytest.mark.parametrize(
    "params, message",
    [
        ({"standoff_m": 5, "target_gsd_mm": 2}, r"^perception\.target_gsd_mm: give either"),
        ({"standoff_m": -1}, r"^perception\.standoff_m: must be > 0"),
        ({"target_gsd_mm": 0}, r"^perception\.target_gsd_mm: must be > 0"),
        ({"standoff_m": 5, "min_distance_m": 5}, r"^perception\.min_distance_m: must be < standoff"),
        ({"standoff_m": 5, "min_distance_m": 0}, r"^perception\.min_distance_m: must be > 0"),
        ({"standoff_m": 5, "max_distance_m": 4}, r"^perception\.max_distance_m: must be > standoff"),
        ({"standoff_m": 5, "standoff_tolerance_m": 3}, r"^perception\.min_distance_m: must be < standoff"),
        ({"hfov_deg": 0}, r"^perception\.hfov_deg: must be > 0"),
        ({"vfov_deg": 180}, r"^perception\.vfov_deg: must be < 180"),
        ({"max_incidence_deg": 90}, r"^perception\.max_incidence_deg: must be < 90"),
        ({"image_width_px": 0}, r"^perception\.image_width_px: must be >= 16"),
        ({"image_width_px": 12.5}, r"^perception\.image_width_px: must be an integer"),
        ({"occlusion": "yes"}, r"^perception\.occlusion: must be true or false"),
        ({"occlusion_refresh_s": 0}, r"^perception\.occlusion_refresh_s: must be >= 0.01"),
        ({"focal_mm": 24}, r"^perception\.focal_mm: unknown field"),
    ],
)
def test_bad_parameters_name_the_field(params, message):
    with pytest.raises(ScenarioError, match=message):
        camera(**params)


def test_occlusion_needs_a_surface():
    with pytest.raises(ScenarioError, match=r"^perception\.occlusion: needs the structure surface"):
        make_perception({"model": "camera"})


@pytest.fixture(scope="module")
def box_surface():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))  # centred at the origin
    return SurfaceQuery.from_mesh(box.vertices, box.faces)


def test_landmark_behind_a_box_is_not_seen(box_surface):
    model = make_perception({"model": "camera", "standoff_m": 6.0}, surface=box_surface)
    assert model.occludes
    q = np.array([[0.0, 0.0, -3.0]])  # below the box
    m = UP  # facing up, at the box
    p_clear = np.array([[0.0, 0.0, -3.0 + 6.0]])  # p* = q + 6 m, above the box
    # From z = 3 the line of sight crosses the box: hidden.
    assert model.value(p_clear, DOWN, q, m).item() == 0.0
    per, gp, gn = model.evaluate(p_clear, DOWN, q, m)
    assert per.item() == 0.0 and np.all(gp == 0) and np.all(gn == 0)
    # The same geometry without the box: seen perfectly.
    assert camera(standoff_m=6.0).value(p_clear, DOWN, q, m).item() == 1.0
    # Move the landmark out from under the box (same relative pose): seen again.
    shift = np.array([[5.0, 0.0, 0.0]])
    assert model.value(p_clear + shift, DOWN, q + shift, m).item() == 1.0


def test_landmark_on_the_structure_is_seen_from_its_front_only(box_surface):
    model = make_perception({"model": "camera", "standoff_m": 4.0, "max_incidence_deg": 80}, surface=box_surface)
    q = np.array([[1.0, 0.3, 0.2]])  # on the +x face
    m = np.array([[1.0, 0.0, 0.0]])
    p_star, n_star = model.optimal_pose(q, m)
    assert model.value(p_star, n_star, q, m).item() == 1.0  # its own face does not block
    vis = model.visibility(np.vstack([p_star, [[-4.0, 0.3, 0.2]]]), q)
    np.testing.assert_array_equal(vis, [[True], [False]])


def test_cached_visibility_round_trip(box_surface):
    model = make_perception({"model": "camera", "standoff_m": 4.0}, surface=box_surface)
    rng = np.random.default_rng(16)
    # Landmarks on the box faces, agents around the box looking at it.
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    q, face = trimesh.sample.sample_surface_even(box, 200, seed=1)
    m = box.face_normals[face]
    p = unit(rng.normal(size=(8, 3))) * 5.0
    n = unit(-p + rng.normal(scale=0.2, size=p.shape))
    vis = model.visibility(p, q)
    assert vis.shape == (8, len(q)) and vis.any() and not vis.all()
    per_cast, gp_cast, gn_cast = model.evaluate(p, n, q, m)
    per_cached, gp_cached, gn_cached = model.evaluate(p, n, q, m, visible=vis)
    assert np.count_nonzero(per_cast) > 20
    np.testing.assert_array_equal(per_cast, per_cached)
    np.testing.assert_array_equal(gp_cast, gp_cached)
    np.testing.assert_array_equal(gn_cast, gn_cached)
    np.testing.assert_array_equal(model.value(p, n, q, m), per_cast)
    # max_range: far pairs are not cast and reported hidden.
    near = model.visibility(p, q, max_range=5.0)
    dist = np.linalg.norm(p[:, None] - q[None], axis=-1)
    np.testing.assert_array_equal(near, vis & (dist < 5.0))
    # A model without occlusion sees through everything.
    assert camera().visibility(p, q).all()


def test_degenerate_inputs_are_finite():
    model = camera(standoff_m=2.0)
    out = model.evaluate(ORIGIN, DOWN, ORIGIN, UP)  # p == q
    assert all(np.all(np.isfinite(a)) for a in out) and out[0].item() == 0.0
    per, gp, gn = model.evaluate(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((5, 3)), np.tile(UP, (5, 1)))
    assert per.shape == (0, 5) and gp.shape == (0, 5, 3) and gn.shape == (0, 5, 3)
    per, gp, gn = model.evaluate(ORIGIN, DOWN, np.zeros((0, 3)), np.zeros((0, 3)))
    assert per.shape == (1, 0) and gn.shape == (1, 0, 3)
    with pytest.raises(ValueError, match="p: expected shape"):
        model.value(np.zeros((2, 2)), DOWN, ORIGIN, UP)


def test_config_defaults_and_direct_construction():
    model = Camera(CameraConfig(standoff_m=10.0, occlusion=False))
    assert (model.min_distance, model.standoff, model.max_distance) == (5.0, 10.0, 20.0)
    assert model.name == "camera" and model.occludes is False
