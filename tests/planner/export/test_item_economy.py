"""Fewer MAVLink items for the same flight: the gimbal is held within
``gimbal_pitch_tolerance`` and leg speeds are rounded down to ``speed_step`` levels. Checked on
the exported files as pymavlink reads them, against the plan's own camera axes (not the
mission's)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.export import GeoReference, file_names, load_plan_dir, render_missions
from planner.export import _mavlink as mav
from planner.mission import HOME
from planner.mission import compass_heading_deg
from planner.scenario import MODE_NAMES, AgentTrajectory, read_result
from tests.planner.export.synthetic import write_plan_dir

HOME_LLA = (59.3293, 18.0686, 25.0)
NO_SMOOTHING = {"direction_smoothing": 0.0}  # the planned axis is then the plan's sample itself
OLD = {**NO_SMOOTHING, "gimbal_pitch_tolerance": 0.0, "heading_tolerance": 0.0, "speed_step": 0.0}


def _wiggling_trajectory():
    """Passes along one face of the box and back, 6 m off, the camera on the face: its pitch
    drifting from -5 to -35 deg with a +-2 deg wiggle and its heading wiggling +-2 deg (many
    small changes, a few large ones)."""
    t = np.arange(0.0, 2 * 20.0 / 1.5 + 1e-9, 0.2)
    s = t / t[-1]
    x = np.where(s < 0.5, -10.0 + 40.0 * s, 30.0 - 40.0 * s)
    p = np.column_stack([x, np.full_like(x, -6.0), 3.0 + s])
    pitch = np.radians(-5.0 - 30.0 * s + 2.0 * np.sin(40 * np.pi * s))
    yaw = np.radians(90.0 + 2.0 * np.sin(34 * np.pi * s))
    n = np.column_stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    mode = np.full(len(t), MODE_NAMES.index("gradient"))
    mode[-3:] = MODE_NAMES.index("done")
    contributing = mode == MODE_NAMES.index("gradient")
    return AgentTrajectory(t=t, p=p, n=n, mode=mode, contributing=contributing)


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    return write_plan_dir(tmp_path_factory.mktemp("wiggle"), [_wiggling_trajectory()])


def _files(plan_dir, firmware, mission):
    _, missions, config, surface = load_plan_dir(plan_dir, fmt="waypoints", firmware=firmware, mission=mission)
    files = render_missions(
        missions, "waypoints", geo=GeoReference(*HOME_LLA), config=config, surface=surface, firmware=firmware
    )
    return missions, config, files, dict(file_names(missions, "waypoints"))


def _read(tmp_path, name, content):
    from pymavlink import mavwp

    path = tmp_path / name
    path.write_bytes(content)
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.wp(i) for i in range(loader.count())]


def _flown(msgs, firmware):
    """Per NAV_WAYPOINT of the file: [commanded speed, pitch (deg), compass heading (deg), photo
    taken there], following the items in order as an autopilot does (PX4: the waypoint's yaw,
    ArduPilot: the last CONDITION_YAW)."""
    gimbal = mav.DO_GIMBAL_MANAGER_PITCHYAW if firmware == "px4" else mav.DO_MOUNT_CONTROL
    speed = pitch = heading = None
    out = []
    for m in msgs[1:]:
        if m.command == mav.DO_CHANGE_SPEED:
            speed = m.param2
        elif m.command == gimbal:
            pitch = m.param1
        elif m.command == mav.CONDITION_YAW:
            heading = m.param1
        elif m.command == mav.NAV_WAYPOINT:
            out.append([speed, pitch, m.param4 if firmware == "px4" else heading, False])
        elif m.command == mav.IMAGE_START_CAPTURE:
            out[-1][3] = True
    return out


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_fewer_gimbal_and_speed_items_on_many_small_pitch_changes(plan_dir, tmp_path, firmware):
    counts = {}
    for label, mission in (("old", OLD), ("new", NO_SMOOTHING)):
        missions, config, files, sorties = _files(plan_dir, firmware, mission)
        commands = [m.command for name, c in files.items() for m in _read(tmp_path, label + name, c)]
        counts[label] = (
            len(commands),
            commands.count(mav.DO_GIMBAL_MANAGER_PITCHYAW) + commands.count(mav.DO_MOUNT_CONTROL),
            commands.count(mav.DO_CHANGE_SPEED),
            commands.count(mav.IMAGE_START_CAPTURE),
            commands.count(mav.CONDITION_YAW),
        )
        # The sortie split counts exactly what the writer emits (pymavlink also reads home).
        for name, sortie in sorties.items():
            stored = len(_read(tmp_path, label + "count" + name, files[name])) - (firmware == "px4")
            assert mav.item_count(sortie, firmware=firmware, config=config) == stored
    (old_total, old_gimbal, old_speed, old_photos, old_yaw), (new_total, new_gimbal, new_speed, new_photos, new_yaw) = (
        counts["old"],
        counts["new"],
    )
    assert new_photos == old_photos > 30
    assert old_gimbal > 30 and new_gimbal <= old_gimbal / 3  # a 6 deg band holds many photos
    assert new_speed < old_speed
    assert new_total < old_total - old_gimbal / 2
    if firmware == "ardupilot":
        assert old_yaw > 30 and new_yaw <= old_yaw / 4
    else:
        assert old_yaw == new_yaw == 0  # PX4 carries the yaw in the waypoint itself


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_every_photo_is_taken_within_the_tolerances_of_the_planned_axis(plan_dir, tmp_path, firmware):
    missions, config, files, sorties = _files(plan_dir, firmware, NO_SMOOTHING)
    _, (traj,) = read_result(plan_dir)
    planned_pitch = np.degrees(np.arcsin(np.clip(traj.n[:, 2], -1, 1)))
    planned_heading = compass_heading_deg(np.arctan2(traj.n[:, 1], traj.n[:, 0]))
    assert math.degrees(config.gimbal_pitch_tolerance) == pytest.approx(3.0)
    # PX4 carries the yaw in each waypoint (no item to save): its heading is not held.
    heading_tol = 3.0 if firmware == "ardupilot" else 0.0
    assert math.degrees(config.heading_tolerance) == pytest.approx(heading_tol)
    pitch_off, heading_off = [], []
    for name, content in files.items():
        flown = _flown(_read(tmp_path, name, content), firmware)
        sortie = sorties[name]
        wp = np.flatnonzero(sortie.kind != HOME)[1:-1]  # the NAV_WAYPOINTs
        assert len(flown) == len(wp)
        source = sortie.extra["source_sample"][wp]
        for (_, pitch, heading, photo), src in zip(flown, source):
            if photo:
                assert src >= 0 and pitch is not None and heading is not None
                pitch_off.append(abs(pitch - planned_pitch[src]))
                heading_off.append(abs((heading - planned_heading[src] + 180) % 360 - 180))
    assert len(pitch_off) == int(sum(m.photo.sum() for m in missions))
    assert max(pitch_off) <= 3.0 + 1e-4 and max(heading_off) <= heading_tol + 1e-4
    assert max(pitch_off) > 0.5  # really held (not every value commanded)
    assert max(heading_off) > 0.5 or firmware == "px4"


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_no_leg_is_commanded_faster_than_planned(plan_dir, tmp_path, firmware):
    missions, config, files, sorties = _files(plan_dir, firmware, NO_SMOOTHING)
    # The same mission with every leg at its own speed (gimbal and heading held the same way).
    unheld = {**NO_SMOOTHING, "speed_step": 0.0}
    _, unrounded, _, _ = load_plan_dir(plan_dir, fmt="waypoints", firmware=firmware, mission=unheld)
    assert len(unrounded) == len(missions) == 1 and unrounded[0].n_sorties == missions[0].n_sorties
    for s, (name, content) in enumerate(files.items()):
        flown = _flown(_read(tmp_path, name, content), firmware)
        sortie = sorties[name]
        wp = np.flatnonzero(sortie.kind != HOME)[1:-1]
        commanded = np.array([row[0] for row in flown])
        # No faster than the mission's own timing (what separation and blur were checked on) ...
        assert np.all(commanded <= np.maximum(sortie.speed[wp], 0.1) + 1e-6)
        assert np.all(commanded <= config.v_max + 1e-9)
        # ... nor than the same legs each at its own speed (same waypoints: one UAV, same sorties).
        other = unrounded[0].sortie_mission(s)
        assert len(other) == len(sortie)
        assert np.all(commanded <= np.maximum(other.speed[wp], 0.1) + 1e-6)
        # ... and at most speed_step slower than that.
        assert np.all(commanded >= np.maximum(other.speed[wp], 0.1) - config.speed_step - 1e-6)
        assert sortie.photo.any()


def test_held_speeds_runs_never_faster_and_never_below_a_slow_leg_s_floor():
    from planner.mission.timing import held_speeds

    speed = np.array([0.0, 1.2, 1.0, 1.25, 0.02, 1.1, 2.0, 2.1, 0.5])
    held = held_speeds(speed, 0.25, floor=0.05)
    np.testing.assert_allclose(held, [0.0, 1.0, 1.0, 1.0, 0.02, 1.0, 2.0, 2.0, 0.5])
    assert np.all(held <= speed) and np.all(speed - held <= 0.25 + 1e-12)
    np.testing.assert_array_equal(held_speeds(speed, 0.0), speed)


def test_held_heading_bands_wrap_round_north():
    from planner.mission.angles import held_heading

    yaw = np.radians([179.0, -179.0, 178.5, -178.0, 170.0])  # across +-180 deg
    photo = np.ones(5, dtype=bool)
    held = np.degrees(held_heading(yaw, photo, np.radians(3.0)))
    assert np.allclose(np.abs(held[:4]), 180.0, atol=1.0) and len(set(np.round(held[:4], 9))) == 1
    off = (held - np.degrees(yaw) + 180) % 360 - 180
    assert np.all(np.abs(off) <= 3.0 + 1e-9) and held[4] == pytest.approx(170.0)


def test_formats_without_an_item_per_change_fly_the_planned_values(plan_dir):
    """KMZ and the local formats write every waypoint's speed and axis anyway: nothing is held."""
    _, (traj,) = read_result(plan_dir)
    for fmt in ("kmz", "json"):
        _, missions, config, _ = load_plan_dir(plan_dir, fmt=fmt, mission=NO_SMOOTHING)
        assert config.gimbal_pitch_tolerance == config.heading_tolerance == config.speed_step == 0.0
        m = missions[0]
        src = m.extra["source_sample"]
        photo = m.photo & (src >= 0)
        np.testing.assert_allclose(m.n[photo], traj.n[src[photo]], atol=1e-9)
    _, _, explicit, _ = load_plan_dir(plan_dir, fmt="kmz", mission={"speed_step": 0.5})
    assert explicit.speed_step == 0.5  # asked for: kept
