"""The inspection planner keeps every camera axis within the vehicle's gimbal pitch range
(``VehicleLimits.gimbal_pitch_min_deg .. gimbal_pitch_max_deg``): on every sample, in the
target poses and in the pose controller's goals."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planner.planners.inspection import InspectionConfig, InspectionTeam, _band_tangent, _clip_pitch, simulate
from planner.perception.camera import Camera, CameraConfig
from planner.scenario import VehicleLimits
from tests.planner.planners.inspection_fixtures import mesh_landmarks
from tests.planner.planners.test_inspection import _assert_safe


def _overhang():
    """A 6 x 6 x 1 m slab whose underside is 4.5 m above the ground; landmarks on the
    underside only (normals straight down): the ideal view looks straight up."""
    mesh = trimesh.creation.box(extents=(6.0, 6.0, 1.0))
    mesh.apply_translation((0, 0, 5.0))
    surface, q, m = mesh_landmarks(mesh, 120, seed=1)
    down = m[:, 2] < -0.9
    q, m = q[down], m[down]
    near = np.linalg.norm(q[:, :2], axis=1) < 1.5  # a few landmarks well under the slab
    return surface, q[near][:6], m[near][:6]


def _pitch_deg(n):
    return np.degrees(np.arcsin(np.clip(n[..., 2], -1.0, 1.0)))


def _run(surface, q, m, pitch_max):
    model = Camera(
        CameraConfig(standoff_m=3.0, min_distance_m=1.5, max_distance_m=6.0, max_incidence_deg=70), surface=surface
    )
    veh = VehicleLimits(
        v_max=2.0,
        omega_max=1.0,
        min_clearance=1.0,
        min_separation=0.0,
        gimbal_pitch_min_deg=-90.0,
        gimbal_pitch_max_deg=pitch_max,
    )
    cfg = InspectionConfig(C_star=0.5, dt=0.1, varsigma_prime=0.05, epsilon=0.2, epsilon_prime=0.8, t_max=200.0)
    # Starts beside the slab, looking down (outside the band's upper edge either way).
    run = simulate(q, m, [[-6.0, 0.0, 2.0]], [[1.0, 0.0, -1.0]], model, cfg, veh, surface, floor=0.0)
    return run, veh


def test_overhang_pitch_stays_within_the_gimbal_range():
    surface, q, m = _overhang()
    assert len(q) >= 3
    run30, veh30 = _run(surface, q, m, 30.0)
    assert run30.completed and run30.team.finished().all()
    assert _pitch_deg(run30.n).max() <= 30.0 + 1e-9
    # Target poses and goals are in the band too (the pose controller can reach them).
    assert _pitch_deg(run30.team.n_star[run30.team.star_value > 0]).max() <= 30.0 + 1e-9
    _assert_safe(run30, surface, veh30, floor=0.0)

    run90, veh90 = _run(surface, q, m, 90.0)
    assert run90.completed and run90.team.finished().all()
    assert _pitch_deg(run90.n).max() > 45.0  # with a top gimbal it looks further up
    _assert_safe(run90, surface, veh90, floor=0.0)


def test_no_pose_within_the_band_means_no_safe_pose():
    """With the gimbal unable to look up at all (max -10 deg), a landmark facing down from
    the underside of the slab has no pose: star value 0 and a warning."""
    surface, q, m = _overhang()
    model = Camera(
        CameraConfig(standoff_m=3.0, min_distance_m=1.5, max_distance_m=6.0, max_incidence_deg=70), surface=surface
    )
    veh = VehicleLimits(min_clearance=1.0, min_separation=0.0, gimbal_pitch_max_deg=-10.0)
    team = InspectionTeam(
        q,
        m,
        model,
        InspectionConfig(C_star=1.0, dt=0.1),
        veh,
        starts=[[-6.0, 0, 2.0]],
        dirs=[[1.0, 0, 0]],
        surface=surface,
        floor=0.0,
    )
    assert _pitch_deg(team.n).max() <= -10.0 + 1e-9  # the start axis is clipped into the band
    team.refine_targets()
    assert np.all(team.star_value == 0)
    assert any("no safe pose" in w for w in team.warnings)


def test_clip_pitch_is_the_nearest_axis_in_the_band():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    band = (np.sin(np.radians(-60.0)), np.sin(np.radians(30.0)))
    c = _clip_pitch(n, band)
    np.testing.assert_allclose(np.linalg.norm(c, axis=1), 1.0, atol=1e-12)
    assert c[:, 2].min() >= band[0] - 1e-12 and c[:, 2].max() <= band[1] + 1e-12
    inside = (n[:, 2] >= band[0]) & (n[:, 2] <= band[1])
    np.testing.assert_array_equal(c[inside], n[inside])
    # Same heading, and no axis in the band is closer (dense check on the edge circles).
    np.testing.assert_allclose(np.arctan2(c[~inside, 1], c[~inside, 0]), np.arctan2(n[~inside, 1], n[~inside, 0]))
    az = np.linspace(-np.pi, np.pi, 721)
    for z in band:
        ring = np.column_stack([np.sqrt(1 - z * z) * np.cos(az), np.sqrt(1 - z * z) * np.sin(az), np.full_like(az, z)])
        best = (n[~inside] @ ring.T).max(axis=1)
        assert np.all(np.einsum("ij,ij->i", n[~inside], c[~inside]) >= best - 1e-9)
    # Vertical axes take the given heading.
    up = _clip_pitch(np.array([[0.0, 0.0, 1.0]]), band, heading=np.array([[0.0, 2.0, 0.5]]))
    np.testing.assert_allclose(up, [[0.0, np.cos(np.radians(30.0)), 0.5]])


@pytest.mark.parametrize("edge", [0, 1])
def test_band_tangent_removes_only_the_outward_pitch_rate(edge):
    band = (np.sin(np.radians(-60.0)), np.sin(np.radians(30.0)))
    z = band[edge]
    rng = np.random.default_rng(edge)
    az = rng.uniform(-np.pi, np.pi, 50)
    n = np.column_stack([np.sqrt(1 - z * z) * np.cos(az), np.sqrt(1 - z * z) * np.sin(az), np.full(50, z)])
    g = rng.normal(size=(50, 3))
    g -= np.einsum("ij,ij->i", g, n)[:, None] * n
    out = _band_tangent(n, g, band)
    # An ascent direction stays one (g . P g >= 0), the result is tangent, and it never
    # points out of the band at the edge.
    assert np.all(np.einsum("ij,ij->i", g, out) >= -1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", out, n), 0.0, atol=1e-12)
    up = np.array([0, 0, 1.0]) - n[:, 2:3] * n
    dz = np.einsum("ij,ij->i", out, up)
    assert np.all(dz <= 1e-12) if edge == 1 else np.all(dz >= -1e-12)
    inward = np.einsum("ij,ij->i", g, up) * (1 if edge == 0 else -1) > 0
    np.testing.assert_array_equal(out[inward], g[inward])  # inward turns are left alone
    # A whole-sphere band changes nothing.
    assert _band_tangent(n, g, None) is g
