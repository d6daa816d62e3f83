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
from planner.scenario import read_result
from tests.planner.export.synthetic import circling_trajectory, write_plan_dir

HOME_LLA = (59.3293, 18.0686, 25.0)
NO_SMOOTHING = {"direction_smoothing": 0.0}  # the planned axis is then the plan's sample itself
OLD = {**NO_SMOOTHING, "gimbal_pitch_tolerance": 0.0, "speed_step": 0.0}


def _wiggling_pitch_trajectory():
    """Two turns round the box, the camera on its axis, its pitch drifting from -5 to -35 deg
    with a +-2 deg wiggle: many small pitch changes, a few large ones."""
    tr = circling_trajectory(turns=2.0, climb=1.0)
    s = np.linspace(0.0, 1.0, len(tr.t))
    pitch = np.radians(-5.0 - 30.0 * s + 2.0 * np.sin(40 * np.pi * s))
    horizontal = tr.n[:, :2] / np.linalg.norm(tr.n[:, :2], axis=1, keepdims=True)
    tr.n = np.column_stack([horizontal * np.cos(pitch)[:, None], np.sin(pitch)])
    return tr


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    return write_plan_dir(tmp_path_factory.mktemp("wiggle"), [_wiggling_pitch_trajectory()])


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
    """Per NAV_WAYPOINT of the file: (commanded speed, commanded pitch deg, photo taken there),
    following the items in order as an autopilot does."""
    gimbal = mav.DO_GIMBAL_MANAGER_PITCHYAW if firmware == "px4" else mav.DO_MOUNT_CONTROL
    speed = pitch = None
    out = []
    for m in msgs[1:]:
        if m.command == mav.DO_CHANGE_SPEED:
            speed = m.param2
        elif m.command == gimbal:
            pitch = m.param1
        elif m.command == mav.NAV_WAYPOINT:
            out.append([speed, pitch, False])
        elif m.command == mav.IMAGE_START_CAPTURE:
            out[-1][2] = True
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
        )
        # The sortie split counts exactly what the writer emits (pymavlink also reads home).
        for name, sortie in sorties.items():
            stored = len(_read(tmp_path, label + "count" + name, files[name])) - (firmware == "px4")
            assert mav.item_count(sortie, firmware=firmware, config=config) == stored
    (old_total, old_gimbal, old_speed, old_photos), (new_total, new_gimbal, new_speed, new_photos) = (
        counts["old"],
        counts["new"],
    )
    assert new_photos == old_photos > 40
    assert old_gimbal > 40 and new_gimbal <= old_gimbal / 4  # a 6 deg band holds many photos
    assert new_speed < old_speed
    assert new_total < old_total - old_gimbal / 2


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_every_photo_is_taken_within_the_pitch_tolerance_of_the_planned_axis(plan_dir, tmp_path, firmware):
    missions, config, files, sorties = _files(plan_dir, firmware, NO_SMOOTHING)
    _, (traj,) = read_result(plan_dir)
    planned_deg = np.degrees(np.arcsin(np.clip(traj.n[:, 2], -1, 1)))
    tol = math.degrees(config.gimbal_pitch_tolerance)
    assert tol == pytest.approx(3.0)
    off = []
    for name, content in files.items():
        flown = _flown(_read(tmp_path, name, content), firmware)
        sortie = sorties[name]
        wp = np.flatnonzero(~np.isin(sortie.kind, (HOME,)))[1:-1]  # the NAV_WAYPOINTs
        assert len(flown) == len(wp)
        source = sortie.extra["source_sample"][wp]
        for (_, pitch, photo), src in zip(flown, source):
            if photo:
                assert src >= 0 and pitch is not None
                off.append(abs(pitch - planned_deg[src]))
    assert len(off) == int(sum(m.photo.sum() for m in missions))
    assert max(off) <= tol + 1e-4
    assert max(off) > 0.5  # the gimbal really is held (not every pitch commanded)


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_no_leg_is_commanded_faster_than_planned(plan_dir, tmp_path, firmware):
    missions, config, files, sorties = _files(plan_dir, firmware, NO_SMOOTHING)
    _, unrounded, _, _ = load_plan_dir(plan_dir, fmt="waypoints", firmware=firmware, mission=OLD)
    assert len(unrounded) == len(missions) == 1 and unrounded[0].n_sorties == missions[0].n_sorties
    levels = 0
    for s, (name, content) in enumerate(files.items()):
        flown = _flown(_read(tmp_path, name, content), firmware)
        sortie = sorties[name]
        wp = np.flatnonzero(sortie.kind != HOME)[1:-1]
        commanded = np.array([v for v, _, _ in flown])
        # No faster than the mission's own timing (what separation and blur were checked on) ...
        assert np.all(commanded <= np.maximum(sortie.speed[wp], 0.1) + 1e-6)
        assert np.all(commanded <= config.v_max + 1e-9)
        # ... nor than the same legs timed without rounding (same waypoints: one UAV, same sorties).
        other = unrounded[0].sortie_mission(s)
        assert len(other) == len(sortie)
        assert np.all(commanded <= np.maximum(other.speed[wp], 0.1) + 1e-6)
        levels += int(np.sum(np.abs(commanded / 0.25 - np.round(commanded / 0.25)) < 1e-6))
        assert sortie.photo.any()
    assert levels > 0.8 * sum(int(np.sum(m.kind != HOME)) - 2 for m in missions)
