"""``inspection-planner export``: every format from the CLI, a zip when several files, one
line and a non-zero exit on bad input, and for every safety rule a rejected mission that
names the UAV, the waypoint and the rule and leaves no file behind."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from planner.cli import main
from planner.export import GeoReference, export_missions, load_plan_dir
from planner.mission import FormatLimits, MissionError
from tests.planner.export.synthetic import circling_trajectory, two_uav_plan, write_plan_dir

HOME = "47.3977,8.5456,488"


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    return two_uav_plan(tmp_path_factory.mktemp("cli") / "plan")


def _run(capsys, *argv):
    code = main(["export", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _files(folder):
    return sorted(p.name for p in folder.rglob("*") if p.is_file())


@pytest.mark.parametrize(
    "fmt,ext",
    [("plan", "plan"), ("waypoints", "waypoints"), ("kmz", "kmz"), ("litchi", "csv"), ("csv", "csv"), ("json", "json")],
)
def test_every_format_from_the_cli_is_a_zip_of_one_file_per_uav(plan_dir, tmp_path, capsys, fmt, ext):
    out = tmp_path / "out"
    args = [plan_dir, "--format", fmt, "--out", out] + (["--home", HOME] if fmt not in ("csv", "json") else [])
    code, stdout, stderr = _run(capsys, *args)
    assert code == 0, stderr
    assert _files(out) == [f"missions_{fmt}.zip"] and stdout.strip() == str(out / f"missions_{fmt}.zip")
    with zipfile.ZipFile(out / f"missions_{fmt}.zip") as zf:
        assert zf.namelist() == [f"uav_0.{ext}", f"uav_1.{ext}"] and zf.testzip() is None
    assert "UAV 0:" in stderr and "UAV 1:" in stderr and "sortie" in stderr


def test_one_uav_gives_one_plain_file_and_ardupilot_target(tmp_path, capsys):
    d = write_plan_dir(tmp_path / "one", [circling_trajectory()])
    code, stdout, stderr = _run(capsys, d, "--format", "plan", "--home", HOME, "--firmware", "ardupilot")
    assert code == 0, stderr
    target = d / "export" / "uav_0.plan"
    assert stdout.strip() == str(target) and _files(d / "export") == ["uav_0.plan"]
    doc = json.loads(target.read_text())
    assert doc["mission"]["firmwareType"] == 3
    assert 115 in [it["command"] for it in doc["mission"]["items"]]
    # An explicit file name works too; several sorties then need a .zip name.
    code, _, err = _run(capsys, d, "--format", "waypoints", "--home", HOME, "--out", tmp_path / "m.waypoints")
    assert code == 0 and (tmp_path / "m.waypoints").read_text().startswith("QGC WPL 110")
    (tmp_path / "split.json").write_text(json.dumps({"max_sortie_time": 40}))
    code, _, err = _run(
        capsys,
        d,
        "--format",
        "waypoints",
        "--home",
        HOME,
        "--out",
        tmp_path / "s.waypoints",
        "--mission",
        tmp_path / "split.json",
    )
    assert code == 2 and "zip" in err and not (tmp_path / "s.waypoints").exists()


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--format", "plan"], "home: required"),
        (["--format", "plan", "--home", "1,2"], "LAT,LON,ALT"),
        (["--format", "plan", "--home", "95,2,3"], "latitude"),
        (["--format", "plan", "--home", HOME, "--firmware", "inav"], "invalid choice"),
        (["--format", "gpx", "--home", HOME], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_non_zero(plan_dir, tmp_path, capsys, argv, message):
    code, out, err = _run(capsys, plan_dir, "--out", tmp_path / "o", *argv)
    assert code != 0 and message in err and not (tmp_path / "o").exists()
    assert "Traceback" not in err


def test_bad_plan_folder_and_mission_file(tmp_path, capsys):
    code, _, err = _run(capsys, tmp_path / "nope", "--format", "csv")
    assert code == 2 and "no result.json" in err and len(err.strip().splitlines()) == 1
    d = write_plan_dir(tmp_path / "p", [circling_trajectory()])
    (tmp_path / "bad.json").write_text("{not json")
    code, _, err = _run(capsys, d, "--format", "csv", "--mission", tmp_path / "bad.json")
    assert code == 2 and "not valid JSON" in err
    (tmp_path / "typo.json").write_text(json.dumps({"max_sortie_tme": 40}))
    code, _, err = _run(capsys, d, "--format", "csv", "--mission", tmp_path / "typo.json")
    assert code == 2 and "max_sortie_tme" in err
    (d / "box.stl").unlink()
    code, _, err = _run(capsys, d, "--format", "csv")
    assert code == 2 and "clearance cannot be checked" in err
    assert not (d / "export").exists()


# ------------------------------------------------------------------------------ rules: nothing written


RULES = [
    # (rule, trajectories, MissionConfig overrides, format, UAV named)
    ("clearance", None, {"min_clearance": 4.5}, "plan", 0),
    ("separation", [circling_trajectory(phase=0.0), circling_trajectory(phase=0.15)], {}, "waypoints", 0),
    ("altitude", None, {"altitude_max": 4.0, "takeoff_altitude": 3.0}, "kmz", 1),
    ("geofence", None, {"geofence": [[-10, -10], [10, -10], [10, 5], [-10, 5]]}, "litchi", 0),
    ("geofence", None, {"geofence_ceiling": 4.0, "takeoff_altitude": 3.0}, "plan", 1),
    ("speed", None, {"speed_max": 1.0}, "json", 0),
    ("gimbal", None, {"gimbal_pitch_max": -0.2}, "csv", 0),
    ("battery", None, {"max_sortie_time": 5.0}, "plan", 0),
    ("waypoint_count", [circling_trajectory(turns=4.0)], {"fit_format_limits": False}, "litchi", 0),
]


@pytest.mark.parametrize("rule,trajs,overrides,fmt,uav", RULES, ids=[f"{r[0]}-{r[3]}" for r in RULES])
def test_violations_name_uav_waypoint_rule_and_write_nothing(
    plan_dir, tmp_path, capsys, rule, trajs, overrides, fmt, uav
):
    d = plan_dir if trajs is None else write_plan_dir(tmp_path / "plan", trajs)
    (tmp_path / "mission.json").write_text(json.dumps(overrides))
    out = tmp_path / "out"
    out.mkdir()
    (out / "previous.plan").write_text("keep me")  # an earlier export must survive
    code, stdout, err = _run(
        capsys, d, "--format", fmt, "--home", HOME, "--out", out, "--mission", tmp_path / "mission.json"
    )
    assert code == 2 and stdout == ""
    line = err.strip()
    assert len(line.splitlines()) == 1 and line.startswith(f"error: UAV {uav}, waypoint ")
    assert f": {rule}: " in line
    assert _files(out) == ["previous.plan"] and (out / "previous.plan").read_text() == "keep me"


@pytest.mark.parametrize(
    "rule,limits,overrides",
    [
        ("leg_length", FormatLimits(name="short legs", max_leg_length=1.0), {}),
        ("leg_length", None, {"max_leg_length": 1.0}),
        ("waypoint_count", FormatLimits(name="PX4", max_items=20), {}),
    ],
)
def test_format_limits_are_enforced_before_writing(plan_dir, tmp_path, monkeypatch, rule, limits, overrides):
    import dataclasses

    from planner.export import _mavlink

    _, missions, config, surface = load_plan_dir(plan_dir)
    if limits is not None:
        monkeypatch.setitem(_mavlink.FIRMWARE_LIMITS, "px4", limits)
    with pytest.raises(MissionError) as err:
        export_missions(
            missions,
            "plan",
            tmp_path / "out",
            geo=GeoReference(47.0, 8.0, 400.0),
            config=dataclasses.replace(config, **overrides),
            surface=surface,
        )
    assert err.value.rule == rule and err.value.uav == 0 and err.value.waypoint is not None
    assert not (tmp_path / "out").exists()


def test_px4_and_ardupilot_caps_count_every_item(plan_dir):
    from planner.export import _mavlink

    _, missions, config, _ = load_plan_dir(plan_dir)
    s = missions[0].sortie_mission(0)
    n_px4 = _mavlink.item_count(s, firmware="px4", config=config)
    n_ap = _mavlink.item_count(s, firmware="ardupilot", config=config)
    assert n_px4 > len(s.flown_waypoints()) + s.photo.sum()  # speed / gimbal items count too
    assert n_ap > n_px4  # CONDITION_YAW per heading change, plus home
    assert _mavlink.FIRMWARE_LIMITS["px4"].max_items == 500 and _mavlink.FIRMWARE_LIMITS["ardupilot"].max_items == 700
    assert np.isfinite(missions[0].flight_time)
