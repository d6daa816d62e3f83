"""Trajectory post-processing: thinning, time parametrisation, angles, photos, complete
missions with battery sorties, and every safety rule of the validator."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner.scenario import MODE_NAMES, AgentTrajectory, ScenarioError
from planner.mission import (
    HOME,
    INSPECT,
    LAND,
    RETURN,
    TAKEOFF,
    FormatLimits,
    Mission,
    MissionConfig,
    MissionError,
    build_missions,
    camera_heading,
    compass_heading_deg,
    gimbal_pitch,
    mission_config_for,
    select_photos,
    smooth_directions,
    thin_samples,
    time_parametrise,
    validate_missions,
)
from tests.planner.export.synthetic import BOX_HALF, box_surface, circling_trajectory

VEHICLE = {
    "v_max": 3.0,
    "omega_max": 0.8,
    "a_max": 2.0,
    "min_clearance": 2.0,
    "min_separation": 2.0,
    "min_agl": 1.0,
}  # the synthetic paths fly down to 1.2 m above the ground
SUMMARY = {"scenario": {"vehicle": VEHICLE}}


@pytest.fixture(scope="module")
def surface():
    return box_surface()


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _build(trajs, surface, **overrides):
    cfg = mission_config_for(SUMMARY["scenario"], overrides)
    return build_missions(SUMMARY, trajs, surface, cfg), cfg


# ------------------------------------------------------------------------------ thinning


def test_thinning_keeps_every_dropped_sample_within_both_tolerances():
    rng = np.random.default_rng(3)
    s = np.linspace(0, 30, 600)
    p = np.column_stack([s, 3 * np.sin(s / 4), 0.5 * np.cos(s / 3)]) + rng.normal(0, 0.02, (len(s), 3))
    n = _unit(np.column_stack([np.cos(s / 5), np.sin(s / 5), -0.3 + 0.1 * np.sin(s)]))
    tol_p, tol_a = 0.5, math.radians(5)
    idx = thin_samples(p, n, position_tolerance=tol_p, direction_tolerance=tol_a)
    assert idx[0] == 0 and idx[-1] == len(p) - 1 and np.all(np.diff(idx) > 0)
    assert len(idx) < len(p) / 4  # it does thin
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    for a, b in zip(idx[:-1], idx[1:]):
        for k in range(a + 1, b):
            ab = p[b] - p[a]
            u = np.clip(np.dot(p[k] - p[a], ab) / np.dot(ab, ab), 0, 1)
            assert np.linalg.norm(p[k] - (p[a] + u * ab)) <= tol_p + 1e-9
            w = (arc[k] - arc[a]) / (arc[b] - arc[a])
            interp = _unit((1 - w) * n[a] + w * n[b])
            assert math.acos(np.clip(np.dot(interp, n[k]), -1, 1)) <= tol_a + 1e-9


def test_thinning_keeps_forced_samples_and_a_straight_line_collapses():
    p = np.column_stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)])
    n = np.tile([0.0, 1.0, 0.0], (101, 1))
    assert thin_samples(p, n, position_tolerance=0.1, direction_tolerance=0.01).tolist() == [0, 100]
    assert thin_samples(p, n, position_tolerance=0.1, direction_tolerance=0.01, keep=np.array([37])).tolist() == [
        0,
        37,
        100,
    ]


def test_thinning_splits_legs_that_would_cut_the_clearance(surface):
    # A quarter circle of radius 2.5 m around a vertical box edge: the chord between its
    # ends passes 1.77 m from the edge, so the clearance must force intermediate waypoints.
    ang = np.linspace(0, np.pi / 2, 50)
    corner = np.array([BOX_HALF, BOX_HALF, 3.0])
    p = corner + 2.5 * np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    n = np.tile([0.0, 0.0, -1.0], (50, 1))
    loose = thin_samples(p, n, position_tolerance=10.0, direction_tolerance=1.0)
    assert loose.tolist() == [0, 49]
    idx = thin_samples(
        p, n, position_tolerance=10.0, direction_tolerance=1.0, surface=surface, min_clearance=2.0, clearance_step=0.05
    )
    assert len(idx) > 2
    d = surface.segment_min_distance(p[idx[:-1]], p[idx[1:]], step=0.05)
    assert d.min() >= 2.0 - 1e-9


def test_smoothing_removes_turn_rate_chatter_but_keeps_a_steady_turn():
    t = np.arange(0, 20, 0.1)
    yaw = 0.3 * t  # a steady turn ...
    wobble = np.radians(3.0) * (-1.0) ** np.arange(len(t))  # ... with +-3 deg step-to-step chatter
    n = np.column_stack([np.cos(yaw + wobble), np.sin(yaw + wobble), np.zeros_like(t)])
    sm = smooth_directions(t, n, 0.5)
    got = np.unwrap(np.arctan2(sm[:, 1], sm[:, 0]))
    inner = slice(5, -5)
    assert np.abs(got[inner] - yaw[inner]).max() < np.radians(0.7)
    assert np.allclose(np.linalg.norm(sm, axis=1), 1.0)
    np.testing.assert_allclose(smooth_directions(t, n, 0.0), n, atol=1e-12)
    # With the chatter the thinning keeps about every other sample; smoothed, a few per turn.
    p = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    raw = thin_samples(p, n, position_tolerance=0.5, direction_tolerance=np.radians(5))
    smooth = thin_samples(p, sm, position_tolerance=0.5, direction_tolerance=np.radians(5))
    assert len(raw) > 0.4 * len(t) and len(smooth) < 0.1 * len(t)


# ------------------------------------------------------------------------------ timing


def test_time_of_a_straight_leg_is_the_trapezoid():
    p = np.array([[0, 0, 0], [10, 0, 0]], dtype=float)
    n = np.tile([1.0, 0, 0], (2, 1))
    t, vj, speed, hold = time_parametrise(p, n, v_max=3, a_max=2, yaw_rate_max=1, omega_max=1)
    # 1.5 s up to 3 m/s (2.25 m), 5.5 m at 3 m/s, 1.5 s down.
    assert t[-1] == pytest.approx(1.5 + 5.5 / 3 + 1.5)
    assert speed[1] == pytest.approx(3) and vj.tolist() == [0, 0]
    # Too short to reach v_max: triangle profile, peak sqrt(a L).
    t, _, speed, _ = time_parametrise(p * 0.1, n, v_max=3, a_max=2, yaw_rate_max=1, omega_max=1)
    assert speed[1] == pytest.approx(math.sqrt(2 * 1.0)) and t[-1] == pytest.approx(2 * math.sqrt(1.0 / 2))


def test_time_respects_yaw_rate_and_camera_turn_rate():
    p = np.array([[0, 0, 0], [1, 0, 0]], dtype=float)
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0]])  # half a turn over a 1 m leg
    t, _, speed, hold = time_parametrise(p, n, v_max=3, a_max=2, yaw_rate_max=math.radians(30), omega_max=10)
    assert t[-1] == pytest.approx(6.0)  # 180 deg at 30 deg/s
    assert speed[1] < 3
    t, _, _, _ = time_parametrise(p, n, v_max=3, a_max=2, yaw_rate_max=10, omega_max=0.5)
    assert t[-1] == pytest.approx(math.pi / 0.5)
    assert hold.tolist() == [0, 0]


def test_turn_limited_legs_never_crawl_below_speed_min():
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]])  # half a turn at 1 deg/s on a 1 m leg
    rate = math.radians(1)
    t, _, speed, _ = time_parametrise(p, n, v_max=3, a_max=2, yaw_rate_max=rate, omega_max=10)
    assert speed[1] < 0.01  # what the turn alone would ask for
    t2, _, speed2, hold2 = time_parametrise(p, n, v_max=3, a_max=2, yaw_rate_max=rate, omega_max=10, speed_min=0.3)
    assert speed2[1] == pytest.approx(0.3) and speed2[2] == pytest.approx(speed[2])
    t_fly = 1 / 0.3 + 0.3 / 2
    assert hold2[1] == pytest.approx(180 - t_fly) and hold2[0] == hold2[2] == 0
    assert t2[1] == pytest.approx(t_fly) and t2[2] == pytest.approx(t[2])  # same total: the turn takes 180 s


def test_motion_model_never_exceeds_v_max(surface):
    (m,), cfg = _build([circling_trajectory()], surface)
    grid = np.arange(0, m.t[-1], 0.01)
    pos, airborne, _ = m.state_at(grid)
    v = np.linalg.norm(np.diff(pos, axis=0), axis=1) / 0.01
    assert v.max() <= cfg.v_max * 1.02
    assert airborne[len(grid) // 2] and not m.state_at(np.array([-1.0, m.t[-1] + 1]))[1].any()


# ------------------------------------------------------------------------------ angles, photos


def test_heading_pitch_and_compass_conventions():
    n = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])
    assert np.degrees(camera_heading(n)).tolist() == pytest.approx([0, 90, 90, 180])  # vertical: carried over
    assert compass_heading_deg(camera_heading(n)).tolist() == pytest.approx([90, 0, 0, 270])  # east, north, ..
    assert np.degrees(gimbal_pitch(n)).tolist() == pytest.approx([0, 0, -90, 0])


def test_photos_only_where_contributing_and_spaced():
    p = np.column_stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)])
    n = np.tile([0.0, 1.0, 0.0], (101, 1))
    contributing = np.zeros(101, dtype=bool)
    contributing[20:80] = True
    idx = select_photos(p, n, contributing, spacing=1.0, angle=math.radians(10))
    assert contributing[idx].all() and idx[0] == 20
    assert np.all(np.diff(p[idx, 0]) >= 1.0 - 1e-9) and len(idx) == 6


# ------------------------------------------------------------------------------ complete missions


def test_complete_mission_structure(surface):
    (m,), cfg = _build([circling_trajectory()], surface)
    assert m.kind[0] == HOME and m.kind[1] == TAKEOFF and m.kind[-1] == LAND and m.kind[-2] == RETURN
    assert np.allclose(m.p[0], m.home) and np.allclose(m.p[-1], m.home)
    assert m.p[1][2] - m.ground_z == pytest.approx(cfg.takeoff_altitude)
    assert np.allclose(m.p[1][:2], m.home[:2])
    assert (m.kind[m.photo] == INSPECT).all() and m.photo.sum() > 20
    assert np.all(np.diff(m.t) >= 0) and m.n_sorties == 1
    assert m.path_length == pytest.approx(np.linalg.norm(np.diff(m.p, axis=0), axis=1).sum())
    validate_missions([m], surface, cfg)


def test_transit_climbs_over_the_structure(surface):
    # Half a circle: the work ends on the far side of the box, and the straight way home
    # at 3-5 m would cross the 6 m box; the return must go up, over and down.
    (m,), cfg = _build([circling_trajectory(turns=0.5)], surface)
    validate_missions([m], surface, cfg)
    back = m.kind == RETURN
    assert back.sum() >= 3
    assert m.p[back, 2].max() - m.ground_z >= 6.0 + cfg.min_clearance - cfg.clearance_tolerance
    a, b = m.p[np.flatnonzero(m.kind == INSPECT)[-1]], m.p[-2]
    assert surface.segments_cross(a[None], b[None])[0]  # the direct leg was not an option


def _pillar_under_roof():
    """A 4 m x 4 m x 6 m pillar under a 20 m x 20 m roof slab (z 6-7)."""
    import trimesh

    from planner.geometry.surface import SurfaceQuery

    pillar = trimesh.creation.box(extents=(4, 4, 6))
    pillar.apply_translation((0, 0, 3))
    slab = trimesh.creation.box(extents=(20, 20, 1))
    slab.apply_translation((0, 0, 6.5))
    mesh = trimesh.util.concatenate([pillar, slab])
    return SurfaceQuery.from_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))


def test_transit_goes_around_when_an_overhang_blocks_every_climb():
    # A pillar under a 20 m x 20 m roof slab (z 6-7): the way home from the far side can
    # neither go straight (pillar) nor up-over-down (roof); it must go around the pillar.
    surface = _pillar_under_roof()
    (m,), cfg = _build([circling_trajectory(turns=0.5, z=3.0)], surface, takeoff_altitude=3.0)
    validate_missions([m], surface, cfg)
    back = m.p[m.kind == RETURN]
    assert len(back) >= 2 and back[:, 2].max() < 6.0 - cfg.min_clearance + 1e-6  # stayed under the roof
    assert np.abs(back[:, 1]).max() > BOX_HALF + cfg.min_clearance - 0.1  # went round the pillar


def test_transit_around_starts_from_a_point_below_the_roadmap_floor():
    # As above, but the work ends 1.2 m above the ground, below the roadmap's floor
    # (min_clearance / 2 = 1.5 m): the way home first rises vertically to just above the
    # floor, then goes round (no connection to the roadmap otherwise).
    surface = _pillar_under_roof()
    summary = {"scenario": {"vehicle": {**VEHICLE, "min_clearance": 3.0}}}
    cfg = mission_config_for(summary["scenario"], {"takeoff_altitude": 2.5})
    (m,) = build_missions(summary, [circling_trajectory(turns=0.5, z=1.2)], surface, cfg)
    validate_missions([m], surface, cfg)
    last = m.p[np.flatnonzero(m.kind == INSPECT)[-1]]
    back = m.p[m.kind == RETURN]
    assert last[2] == pytest.approx(1.2) and m.ground_z == 0.0
    assert back[0, :2] == pytest.approx(last[:2]) and back[0, 2] == pytest.approx(1.5 + 0.5)
    assert np.abs(back[:, 1]).max() > BOX_HALF + cfg.min_clearance - 0.1  # went round the pillar


def test_battery_limit_splits_into_sorties_that_each_fit(surface):
    traj = circling_trajectory(turns=2.0)
    (whole,), _ = _build([traj], surface)
    limit = 0.45 * whole.flight_time
    (m,), cfg = _build([traj], surface, max_sortie_time=limit, sortie_turnaround=120.0)
    assert m.n_sorties >= 3
    assert np.all(m.sortie_times() <= limit + 1e-6)
    for s in range(m.n_sorties):
        kinds = m.kind[m.sortie_slice(s)]
        assert kinds[0] == HOME and kinds[1] == TAKEOFF and kinds[-1] == LAND
        if s:  # the ground wait between sorties
            prev_end = m.t[m.sortie_slice(s - 1).stop - 1]
            assert m.t[m.sortie_slice(s).start] == pytest.approx(prev_end + 120.0)
    assert m.photo.sum() == whole.photo.sum()  # no photo lost or taken twice
    validate_missions([m], surface, cfg)
    with pytest.raises(MissionError) as err:
        _build([traj], surface, max_sortie_time=5.0)
    assert err.value.rule == "battery" and err.value.uav == 0


def _wobbly(phase, z):
    """A circling UAV whose camera also nods +-20 deg every second: many more waypoints
    and slower legs in the mission than in the simulation."""
    tr = circling_trajectory(phase=phase, z=z)
    nod = np.radians(20) * np.sin(2 * np.pi * tr.t)
    n = tr.n * np.cos(nod)[:, None]
    n[:, 2] = np.sin(nod)
    return AgentTrajectory(t=tr.t, p=tr.p, n=n, mode=tr.mode, contributing=tr.contributing)


def _keeps_plan_order(missions, lag: float = 0.0) -> bool:
    """Nobody reaches a point of the plan's schedule (simulated time s) before every other UAV
    has reached every point of its own that comes at s - lag or earlier in the plan."""
    for a, b in ((0, 1), (1, 0)):
        ma, mb = missions[a], missions[b]
        ia, ib = (np.flatnonzero(np.isfinite(m.extra["sim_time"])) for m in (ma, mb))
        sa, sb = ma.extra["sim_time"][ia], mb.extra["sim_time"][ib]
        before = np.searchsorted(sb, sa - lag - 1e-9, side="right") - 1
        ok = before >= 0
        if not np.all(ma.t[ia][ok] >= mb.t[ib][before[ok]] - 1e-9):
            return False
    return True


def test_fleet_is_synchronised_on_the_plan_clock(surface):
    trajs = [circling_trajectory(phase=0.0, z=3.0), _wobbly(np.pi, 5.0)]
    free, _ = _build(trajs, surface, synchronise=False)
    assert free[1].duration > free[0].duration + 5  # the nodding UAV is much slower on its own
    synced, cfg = _build(trajs, surface, sync_window=0.0)
    validate_missions(synced, surface, cfg)
    assert _keeps_plan_order(synced)
    assert abs(synced[0].duration - synced[1].duration) < 3
    assert synced[0].duration > free[0].duration + 5  # the fast one waited


def test_sync_window_lets_uavs_apart_run_ahead_and_keeps_uavs_near_in_order(surface):
    # On opposite sides of the box (12 m apart, beyond 2 min_separation + 2 m): the fast UAV
    # may run ahead by up to the window, no further, and so finishes sooner.
    apart = [circling_trajectory(phase=0.0, z=3.0), _wobbly(np.pi, 5.0)]
    exact, _ = _build(apart, surface, sync_window=0.0)
    windowed, cfg = _build(apart, surface, sync_window=5.0)
    validate_missions(windowed, surface, cfg)
    assert _keeps_plan_order(windowed, lag=5.0)
    assert not _keeps_plan_order(windowed)  # it did run ahead
    assert windowed[0].duration < exact[0].duration - 3
    # 4 m apart on the same circle (within 2 min_separation + 2 m): the plan's order exactly.
    near = [circling_trajectory(phase=0.0, z=3.0), _wobbly(2 * math.asin(1 / 3), 3.0)]
    windowed, cfg = _build(near, surface, sync_window=5.0)
    validate_missions(windowed, surface, cfg)
    assert _keeps_plan_order(windowed)


def test_fleet_sorties_start_together(surface):
    trajs = [circling_trajectory(phase=0.0, z=3.0, turns=1.5), _wobbly(np.pi, 5.0)]
    missions, cfg = _build(trajs, surface, max_sortie_time=60.0, sortie_turnaround=100.0)
    validate_missions(missions, surface, cfg)
    assert min(m.n_sorties for m in missions) >= 2
    for s in range(min(m.n_sorties for m in missions)):
        starts = [m.t[m.sortie_slice(s).start] for m in missions]
        assert max(starts) - min(starts) < 1e-9
        assert all(t <= 60.0 + 1e-6 for m in missions for t in m.sortie_times())
        if s:  # every UAV resumes from where the plan had it at the same (cut) time
            resume = [m.extra["sim_time"][m.sortie_slice(s)] for m in missions]
            firsts = [r[np.isfinite(r)][0] for r in resume]
            assert max(firsts) - min(firsts) < 1e-9


def test_sortie_hand_overs_are_deconflicted(surface, monkeypatch):
    # Two UAVs a quarter turn apart on one circle; the battery cuts the work in two, so the
    # second sortie of UAV 0 resumes right above the home of UAV 1 and UAV 1 lands where
    # UAV 0 just was: the ways out and in meet (2.5 m at 3 m separation) although the plan
    # keeps 14 m. Re-timing the flown sortie (_deconflict) alone must clear it.
    import planner.mission.fleet as trajectory

    vehicle = {**VEHICLE, "min_separation": 3.0}
    summary = {"scenario": {"vehicle": vehicle}}
    trajs = [
        circling_trajectory(radius=10, phase=0.0, turns=0.5),
        circling_trajectory(radius=10, phase=np.pi / 2, turns=0.5),
    ]
    cfg = mission_config_for(summary["scenario"], {"max_sortie_time": 50.0})
    keep = lambda routes, pieces, cfg, ground_z, **kw: pieces  # noqa: E731
    monkeypatch.setattr(trajectory, "_stagger_takeoffs", keep)
    monkeypatch.setattr(trajectory, "_stagger_returns", keep)
    deconflict, take_turns = trajectory._deconflict, trajectory._take_turns
    monkeypatch.setattr(trajectory, "_deconflict", keep)
    monkeypatch.setattr(trajectory, "_take_turns", lambda routes, pieces, cfg, ground_z: pieces)
    with pytest.raises(MissionError) as info:
        validate_missions(build_missions(summary, trajs, surface, cfg), surface, cfg)
    assert info.value.rule == "separation"
    # The last resort alone (no re-timing): the UAVs take turns on the ground, and the
    # exporter accepts the fleet it built.
    monkeypatch.setattr(trajectory, "_take_turns", take_turns)
    turns = build_missions(summary, trajs, surface, cfg)
    validate_missions(turns, surface, cfg)
    starts = [
        [m.t[m.sortie_slice(s).start] + m.hold[m.sortie_slice(s).start] for m in turns]
        for s in range(min(m.n_sorties for m in turns))
    ]
    assert any(abs(a - b) > 1.0 for a, b in starts)  # someone waited on the ground at a hand-over
    monkeypatch.setattr(trajectory, "_deconflict", deconflict)
    missions = build_missions(summary, trajs, surface, cfg)
    assert [m.n_sorties for m in missions] == [2, 2]
    validate_missions(missions, surface, cfg)
    for s in range(2):  # still one fleet sortie: all take off together and fit the battery
        starts = [m.t[m.sortie_slice(s).start] for m in missions]
        assert max(starts) - min(starts) < 1e-9
    assert max(t for m in missions for t in m.sortie_times()) <= 50.0 + 1e-6


def test_thinning_is_tighter_where_uavs_are_close():
    # UAV 0 flies a wavy line; UAV 1 flies parallel, 3.2 m away for the first half and
    # 20 m away after: the thinning may move UAV 0 by only (3.2 - 3) / 2 - 0.1 = 0.05 m
    # near UAV 1 (floor 0.05 m), by the full 0.5 m where it is alone.
    from planner.mission.sorties import _separation_tolerance

    t = np.arange(0.0, 40.0, 0.2)
    x = 0.5 * t
    p0 = np.column_stack([x, 0.3 * np.sin(t), np.full_like(t, 5.0)])
    gap = np.where(t < 20, 3.2, 20.0)
    p1 = np.column_stack([x, gap, np.full_like(t, 5.0)])
    n = np.tile([0.0, 1.0, 0.0], (len(t), 1))
    trajs = [
        AgentTrajectory(t=t, p=p0, n=n, mode=np.zeros(len(t), dtype=int)),
        AgentTrajectory(t=t, p=p1, n=n, mode=np.zeros(len(t), dtype=int)),
    ]
    cfg = mission_config_for({"vehicle": {**VEHICLE, "min_separation": 3.0}})
    tol = _separation_tolerance(trajs, 0, t, p0, cfg)
    near, far = t < 19, t > 21
    assert np.all(tol[near] <= 0.2) and np.all(tol[near] >= 0.05) and np.allclose(tol[far], 0.5)
    idx = thin_samples(p0, n, position_tolerance=tol, direction_tolerance=math.radians(5))
    kept = np.zeros(len(t), dtype=bool)
    kept[idx] = True
    assert kept[near].sum() > 3 * kept[far].sum()  # many more waypoints where UAV 1 is near
    for a, b in zip(idx[:-1], idx[1:]):  # every dropped sample within its own tolerance
        for k in range(a + 1, b):
            ab = p0[b] - p0[a]
            u = np.clip(np.dot(p0[k] - p0[a], ab) / np.dot(ab, ab), 0, 1)
            assert np.linalg.norm(p0[k] - (p0[a] + u * ab)) <= tol[k] + 1e-9


# ------------------------------------------------------------------------------ safety rules


def _expect(rule, uav, missions, surface, cfg, limits=None, item_count=None, waypoint=None):
    with pytest.raises(MissionError) as err:
        validate_missions(missions, surface, cfg, limits=limits, item_count=item_count)
    e = err.value
    assert e.rule == rule and e.uav == uav and e.waypoint is not None
    assert f"UAV {uav}" in str(e) and f"waypoint {e.waypoint}" in str(e) and rule in str(e)
    if waypoint is not None:
        assert e.waypoint == waypoint
    return e


@pytest.fixture(scope="module")
def pair(surface):
    trajs = [circling_trajectory(phase=0.0, z=3.0), circling_trajectory(phase=np.pi, z=5.0)]
    missions, cfg = _build(trajs, surface, takeoff_altitude=3.0)
    validate_missions(missions, surface, cfg)
    return missions, cfg


def test_rule_clearance_is_checked_along_segments_not_only_at_waypoints(surface, pair):
    missions, cfg = pair
    m = missions[1]
    k = int(np.flatnonzero(m.kind == INSPECT)[5])
    bad = dataclasses.replace(m, p=m.p.copy())
    # Both ends of the new leg are > 4 m from the box, the leg passes 1.5 m from its face.
    bad.p[k - 1] = [-6.0, BOX_HALF + 1.5, 4.0]
    bad.p[k] = [6.0, BOX_HALF + 1.5, 4.0]
    assert surface.distance(bad.p[[k - 1, k]]).min() > 2.0
    _expect("clearance", 1, [missions[0], bad], surface, cfg, waypoint=k)


def test_rule_separation_over_time(surface):
    trajs = [circling_trajectory(phase=0.0), circling_trajectory(phase=0.15)]  # ~0.9 m apart, same height
    missions, cfg = _build(trajs, surface)
    e = _expect("separation", 0, missions, surface, cfg)
    assert "UAV 1" in e.detail
    # Same paths, one UAV much higher: passes.
    ok, cfg = _build(
        [circling_trajectory(phase=0.0), circling_trajectory(phase=0.15, z=8.0)], surface, takeoff_altitude=3.0
    )
    # Their starts are 0.9 m apart too: the second take-off point moves away
    # (separated_homes), so the climb-outs stay apart and the missions pass.
    assert np.linalg.norm(ok[0].p[0, :2] - ok[1].p[0, :2]) >= 1.5 * cfg.min_separation - 1e-9
    validate_missions(ok, surface, cfg)
    apart = [circling_trajectory(phase=0.0), circling_trajectory(phase=np.pi / 2, z=8.0)]
    ok, cfg = _build(apart, surface, takeoff_altitude=3.0)
    validate_missions(ok, surface, cfg)


def test_rule_altitude_band(surface, pair):
    missions, cfg = pair
    _expect(
        "altitude",
        1,
        missions,
        surface,
        dataclasses.replace(cfg, altitude_max=4.0),
        waypoint=int(np.flatnonzero(missions[1].kind == INSPECT)[0]),
    )
    _expect("altitude", 0, missions, surface, dataclasses.replace(cfg, altitude_min=3.5))


def test_rule_geofence_polygon_and_ceiling(surface, pair):
    missions, cfg = pair
    fence = [(-10.0, -10.0), (10.0, -10.0), (10.0, 5.0), (-10.0, 5.0)]  # cuts the circles' north side
    e = _expect("geofence", 0, missions, surface, dataclasses.replace(cfg, geofence=fence))
    assert missions[0].p[e.waypoint, 1] > 5.0 or missions[0].p[e.waypoint - 1, 1] > 5.0
    _expect("geofence", 1, missions, surface, dataclasses.replace(cfg, geofence_ceiling=4.0))
    validate_missions(
        missions,
        surface,
        dataclasses.replace(cfg, geofence=[(-20, -20), (20, -20), (20, 20), (-20, 20)], geofence_ceiling=10.0),
    )


def test_rule_leg_length(surface, pair):
    missions, cfg = pair
    legs = missions[0].leg_length
    _expect(
        "leg_length",
        0,
        missions,
        surface,
        dataclasses.replace(cfg, max_leg_length=legs.max() - 0.01),
        waypoint=int(np.argmax(legs > legs.max() - 0.01)),
    )
    _expect("leg_length", 0, missions, surface, cfg, limits=FormatLimits(name="tiny", max_leg_length=1.0))


def test_rule_speed_range(surface, pair):
    missions, cfg = pair
    _expect("speed", 0, missions, surface, dataclasses.replace(cfg, speed_max=1.0))
    _expect("speed", 0, missions, surface, dataclasses.replace(cfg, speed_min=2.5))
    _expect("speed", 0, missions, surface, cfg, limits=FormatLimits(name="slow", max_speed=0.5))


def test_rule_gimbal_range_and_battery(surface, pair):
    missions, cfg = pair
    _expect("gimbal", 0, missions, surface, dataclasses.replace(cfg, gimbal_pitch_max=-0.2))
    e = _expect("battery", 0, missions, surface, dataclasses.replace(cfg, max_sortie_time=10.0))
    assert missions[0].kind[e.waypoint] == LAND


def test_rule_waypoint_count_per_format(surface, pair):
    missions, cfg = pair
    count = lambda s: len(s.flown_waypoints())  # noqa: E731
    n = count(missions[0].sortie_mission(0))
    _expect(
        "waypoint_count", 0, missions, surface, cfg, limits=FormatLimits(name="cap", max_items=n - 1), item_count=count
    )
    validate_missions(missions, surface, cfg, limits=FormatLimits(name="cap", max_items=n + 100), item_count=count)


def test_rule_dji_wpml_limit_on_a_huge_mission():
    from planner.export import dji_wpml

    W = 65536 + 3  # home + 65537 airborne + land
    x = np.linspace(0, 60000, W)
    p = np.column_stack([x, np.zeros(W), np.full(W, 10.0)])
    p[0, 2] = p[-1, 2] = 0.0
    p[-1, 0] = 0.0
    kind = np.full(W, INSPECT)
    kind[0], kind[1], kind[-1] = HOME, TAKEOFF, LAND
    m = Mission(
        uav=3,
        p=p,
        n=np.tile([0.0, 1.0, 0.0], (W, 1)),
        kind=kind,
        sortie=np.zeros(W, dtype=int),
        photo=np.zeros(W, dtype=bool),
        t=np.arange(W, dtype=float),
        hold=np.zeros(W),
        speed=np.r_[0.0, np.ones(W - 1)],
        v_junction=np.zeros(W),
        home=p[0].copy(),
        ground_z=0.0,
        a_max=2.0,
    )
    cfg = MissionConfig(
        v_max=3,
        a_max=2,
        omega_max=1,
        min_clearance=0,
        min_separation=0,
        speed_max=3,
        max_leg_length=1e7,
        max_sortie_time=1e7,
    )
    e = _expect(
        "waypoint_count",
        3,
        [m],
        None,
        cfg,
        limits=dji_wpml.LIMITS,
        item_count=lambda s: dji_wpml.item_count(s, firmware="px4", config=cfg),
    )
    assert "65536" in e.detail


def test_bad_input_is_a_mission_error():
    empty = AgentTrajectory(t=np.zeros(0), p=np.zeros((0, 3)), n=np.zeros((0, 3)), mode=np.zeros(0, dtype=int))
    with pytest.raises(MissionError, match="UAV 0.*empty trajectory"):
        build_missions(SUMMARY, [empty], None, MissionConfig())
    with pytest.raises(MissionError, match="no trajectories"):
        build_missions(SUMMARY, [], None, MissionConfig())
    from planner.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="position_tolerance"):
        mission_config_for(SUMMARY["scenario"], {"position_tolerance": -1})
    with pytest.raises(ScenarioError, match="nonsense"):
        mission_config_for(SUMMARY["scenario"], {"nonsense": 1})


def test_idle_tail_is_not_flown():
    traj = circling_trajectory(turns=0.5)
    tail = 50
    traj = AgentTrajectory(
        t=np.r_[traj.t, traj.t[-1] + 0.2 * np.arange(1, tail + 1)],
        p=np.r_[traj.p, np.repeat(traj.p[-1:], tail, 0)],
        n=np.r_[traj.n, np.repeat(traj.n[-1:], tail, 0)],
        mode=np.r_[traj.mode, np.full(tail, MODE_NAMES.index("done"))],
        contributing=np.r_[traj.contributing, np.zeros(tail, dtype=bool)],
    )
    (m,), _ = _build([traj], None)
    assert m.kind[-1] == LAND and int(np.sum(m.kind == INSPECT)) < 40


def test_gimbal_range_is_read_from_the_vehicle(surface):
    # Default vehicle: -90..30 deg; a vehicle with an upward-tilting gimbal widens it.
    cfg = mission_config_for({"vehicle": VEHICLE})
    assert (math.degrees(cfg.gimbal_pitch_min), math.degrees(cfg.gimbal_pitch_max)) == pytest.approx((-90, 30))
    up = mission_config_for({"vehicle": {**VEHICLE, "gimbal_pitch_min_deg": -60, "gimbal_pitch_max_deg": 45}})
    assert (math.degrees(up.gimbal_pitch_min), math.degrees(up.gimbal_pitch_max)) == pytest.approx((-60, 45))
    # An explicit mission override wins over the vehicle.
    assert mission_config_for({"vehicle": VEHICLE}, {"gimbal_pitch_max": 0.1}).gimbal_pitch_max == 0.1
    # A UAV looking 40 deg up at the box: refused with the default gimbal, accepted with 45 deg.
    tr = circling_trajectory(radius=6.0, z=1.5, turns=0.3)
    tr.n = _unit(
        np.column_stack([tr.n[:, :2] * math.cos(math.radians(40)), np.full(len(tr.t), math.sin(math.radians(40)))])
    )
    missions = build_missions(SUMMARY, [tr], surface, cfg)
    _expect("gimbal", 0, missions, surface, cfg)
    looking_up = build_missions(SUMMARY, [tr], surface, up)
    validate_missions(looking_up, surface, up)
    # ... but not by a format whose gimbal command stops at +30 deg (Litchi): refused, not clamped.
    from planner.export import litchi

    e = _expect("gimbal", 0, looking_up, surface, up, limits=litchi.LIMITS)
    assert "Litchi" in e.detail
    for bad in ({"gimbal_pitch_max_deg": 95}, {"gimbal_pitch_min_deg": 40}):
        with pytest.raises(ScenarioError, match="gimbal_pitch_m"):
            mission_config_for({"vehicle": {**VEHICLE, **bad}})


def test_stacked_starts_get_separate_take_off_points():
    import trimesh

    from planner.geometry.surface import SurfaceQuery
    from planner.mission import separated_homes

    # Three UAVs starting above each other share one ground point; a fourth is already apart.
    homes = np.array([[2.0, 0, 0], [2.0, 0, 0], [2.0, 0, 0], [8.0, 0, 0]])
    out = separated_homes(homes, separation=0.4)
    gaps = np.linalg.norm(out[:, None, :2] - out[None, :, :2], axis=2) + np.eye(4) * 1e9
    assert gaps.min() >= 0.6 - 1e-9
    np.testing.assert_array_equal(out[[0, 3]], homes[[0, 3]])  # only the clashing ones move
    assert np.all(out[:, 2] == 0.0)
    # Next to a structure: moved homes keep the clearance.
    box = trimesh.creation.box(extents=(2, 2, 2))
    surface = SurfaceQuery.from_mesh(box.vertices, box.faces)
    near = np.array([[1.6, 0, 0], [1.6, 0, 0]])
    moved = separated_homes(near, separation=0.4, surface=surface, clearance=0.5)
    assert np.linalg.norm(moved[1, :2] - moved[0, :2]) >= 0.6 - 1e-9
    assert surface.distance(moved).min() >= 0.5 - 1e-9
    # Nothing to do without a separation rule.
    np.testing.assert_array_equal(separated_homes(homes, separation=0.0), homes)


def test_take_off_pads_keep_away_from_the_other_uavs_paths():
    from planner.mission import separated_homes

    # UAV 1's pad is apart from UAV 0's, but UAV 0 inspects low, 1 m from it: a UAV waiting
    # there for its turn would be flown over. It moves; UAV 0's pad (nobody flies near) stays.
    homes = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    low_pass = np.array([[10.0, 1.0, 0.5], [11.0, 1.0, 0.5]])
    far = np.array([[30.0, 0, 5.0]])
    out = separated_homes(homes, separation=4.0, avoid=[far, low_pass])  # what the others fly through
    np.testing.assert_array_equal(out[0], homes[0])
    assert np.linalg.norm(low_pass - out[1], axis=1).min() >= 5.0 - 1e-9
    assert np.linalg.norm(out[1, :2] - out[0, :2]) >= 6.0 - 1e-9
    assert out[1, 2] == 0.0
    # Without paths to avoid it stays where it was.
    np.testing.assert_array_equal(separated_homes(homes, separation=4.0), homes)


def test_axes_inserted_between_two_keep_within_their_gimbal_pitch():
    from planner.mission.angles import _blend_axes, gimbal_pitch

    # Two axes tilted 30 deg up, a right angle apart in azimuth: their normalised average
    # points 39 deg up, past a 30 deg gimbal; the inserted axes stay at 30 deg and unit.
    up = math.radians(30.0)
    a = np.array([math.cos(up), 0.0, math.sin(up)])
    b = np.array([0.0, math.cos(up), math.sin(up)])
    f = np.linspace(0.0, 1.0, 9)[:, None]
    naive = gimbal_pitch(_unit(a + f * (b - a)))
    assert naive.max() > up + math.radians(5)
    blended = _blend_axes(a, b, f)
    np.testing.assert_allclose(np.linalg.norm(blended, axis=1), 1.0)
    np.testing.assert_allclose(gimbal_pitch(blended), up, atol=1e-12)
    # Headings still turn from a's to b's.
    yaw = np.degrees(np.arctan2(blended[:, 1], blended[:, 0]))
    assert yaw[0] == pytest.approx(0.0) and yaw[-1] == pytest.approx(90.0) and np.all(np.diff(yaw) > 0)
    # Axes whose blend stays between their pitches are the plain normalised blend.
    c = np.array([1.0, 0.0, -1.0]) / math.sqrt(2)
    np.testing.assert_allclose(_blend_axes(a, c, f), _unit(a + f * (c - a)))


def test_photo_speed_caps_bound_junction_and_arriving_leg():
    from planner.mission.blur import blur_pixels, blur_speed_limit

    # The blur speed and the blur it gives agree: at that speed the blur is the limit.
    v = blur_speed_limit(6.0, pixel_angle=3.5e-4, exposure_time=1e-3, max_blur_px=1.0, turn_rate=0.1)
    assert v == pytest.approx(6.0 * (3.5e-4 / 1e-3 - 0.1))
    assert blur_pixels(v, 6.0, pixel_angle=3.5e-4, exposure_time=1e-3, turn_rate=0.1) == pytest.approx(1.0)
    assert blur_speed_limit(6.0, pixel_angle=3.5e-4, exposure_time=1e-3, max_blur_px=1.0, turn_rate=1.0) == 0.0
    # A straight line of waypoints 3 m apart: the capped one is passed at most at its cap, and the
    # leg arriving there is commanded no faster; the others keep full speed.
    p = np.column_stack([np.arange(10) * 3.0, np.zeros(10), np.zeros(10)])
    n = np.tile([0.0, 1.0, 0.0], (10, 1))
    v_cap = np.full(10, np.inf)
    v_cap[5] = 0.7
    leg_cap = np.full(10, np.inf)
    leg_cap[5] = 0.7
    kw = dict(v_max=3.0, a_max=2.0, yaw_rate_max=1.0, omega_max=1.0, j_max=8.0)
    t, v_j, speed, _ = time_parametrise(p, n, v_cap=v_cap, leg_cap=leg_cap, **kw)
    t0, v_j0, _, _ = time_parametrise(p, n, **kw)
    assert 0 < v_j[5] <= 0.7 + 1e-12 and speed[5] <= 0.7 + 1e-12 and v_j[4] <= 0.7 + 1e-12
    assert v_j0[5] > 2.0 and t[-1] > t0[-1]
    assert speed[8] == pytest.approx(3.0)
