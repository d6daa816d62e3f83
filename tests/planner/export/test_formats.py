"""Every export format against independent readers: pymavlink's MAVWPLoader, MAVSDK's
mission importers (offline fake autopilot), a strict QGroundControl rule checker, the KMZ
structure, Litchi's header, and exact local CSV/JSON round trips. Coordinates are checked
against the local waypoints (converted here with pymap3d directly) to 1e-7 degrees and
altitudes to 1 cm."""

from __future__ import annotations

import io
import json
import math
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pymap3d
import pytest

from planner.export import GeoReference, file_names, load_plan_dir, render_missions
from planner.export import _mavlink as mav
from planner.export import dji_wpml, litchi, local_csv, local_json
from planner.mission import HOME, INSPECT
from tests.planner.export.qgc_rules import check_plan
from tests.planner.export.synthetic import two_uav_plan

HOME_LLA = (59.3293, 18.0686, 25.0)
DEG_TOL = 1e-7
ALT_TOL = 0.01
WPML = "{http://www.dji.com/wpmz/1.0.2}"
KML = "{http://www.opengis.net/kml/2.2}"


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    d = two_uav_plan(tmp_path_factory.mktemp("plan"))
    summary, missions, config, surface = load_plan_dir(d, mission={"max_sortie_time": 40.0, "sortie_turnaround": 60.0})
    return {"dir": d, "missions": missions, "config": config, "surface": surface, "geo": GeoReference(*HOME_LLA)}


def _render(plan, fmt, firmware="px4"):
    return render_missions(
        plan["missions"], fmt, geo=plan["geo"], config=plan["config"], surface=plan["surface"], firmware=firmware
    )


def _expected(sortie):
    """Independent geodetic coordinates of a sortie's waypoints: lat, lon, height above home."""
    lat, lon, h = pymap3d.enu2geodetic(sortie.p[:, 0], sortie.p[:, 1], sortie.p[:, 2], *HOME_LLA)
    _, _, h0 = pymap3d.enu2geodetic(*sortie.home, *HOME_LLA)
    return np.asarray(lat), np.asarray(lon), np.asarray(h) - h0, float(h0)


def _sorties(plan, fmt):
    return dict(file_names(plan["missions"], fmt))


def test_fixture_has_several_uavs_and_sorties(plan):
    assert len(plan["missions"]) == 2 and all(m.n_sorties >= 2 for m in plan["missions"])
    # Inspection waypoints are the planner's samples themselves (thinning keeps samples).
    from planner.scenario import read_result

    _, trajs = read_result(plan["dir"])
    for m, tr in zip(plan["missions"], trajs):
        src = m.extra["source_sample"]
        sel = (m.kind == INSPECT) & (src >= 0)
        np.testing.assert_array_equal(m.p[sel], tr.p[src[sel]])


def test_geo_reference_round_trip_and_validation():
    geo = GeoReference(*HOME_LLA)
    p = np.array([[0.0, 0, 0], [120.5, -33.25, 17.0], [-800.0, 950.0, 3.0]])
    lat, lon, h = geo.geodetic(p)
    assert lat[0] == pytest.approx(HOME_LLA[0], abs=1e-12) and h[0] == pytest.approx(HOME_LLA[2])
    np.testing.assert_allclose(geo.local(lat, lon, h), p, atol=1e-6)
    assert lat[2] > lat[0] and lon[1] > lon[0]  # north is +y, east is +x
    from planner.scenario import ScenarioError

    for bad in [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (float("nan"), 0.0, 0.0)]:
        with pytest.raises(ScenarioError, match="home"):
            GeoReference(*bad)


# ------------------------------------------------------------------------------ MAVLink


def _check_nav_positions(sortie, nav):
    """``nav``: list of (command, lat, lon, rel_alt) for the NAV items of ``sortie``."""
    lat, lon, rel, _ = _expected(sortie)
    wp = np.flatnonzero(sortie.kind != HOME)
    assert len(nav) == len(wp)
    got = np.array([row[1:] for row in nav], dtype=float)
    np.testing.assert_allclose(got[:, 0], lat[wp], rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(got[:, 1], lon[wp], rtol=0, atol=DEG_TOL)
    np.testing.assert_allclose(got[:, 2], rel[wp], rtol=0, atol=ALT_TOL)
    assert nav[0][0] == mav.NAV_TAKEOFF and nav[-1][0] == mav.NAV_LAND
    assert all(row[0] == mav.NAV_WAYPOINT for row in nav[1:-1])


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_waypoints_load_with_pymavlink(plan, tmp_path, firmware):
    from pymavlink import mavwp

    files = _render(plan, "waypoints", firmware)
    sorties = _sorties(plan, "waypoints")
    assert set(files) == set(sorties) and len(files) >= 4
    for name, content in files.items():
        text = content.decode("ascii")
        lines = text.splitlines()
        assert lines[0] == "QGC WPL 110"
        rows = [line.split("\t") for line in lines[1:]]
        assert all(len(r) == 12 for r in rows) and [int(r[0]) for r in rows] == list(range(len(rows)))
        assert all(len(r[8].split(".")[1]) >= 8 for r in rows)  # >= 8 decimals
        path = tmp_path / name
        path.write_bytes(content)
        loader = mavwp.MAVWPLoader()
        assert loader.load(str(path)) == len(rows)
        msgs = [loader.wp(i) for i in range(loader.count())]
        sortie = sorties[name]
        _, _, _, h0 = _expected(sortie)
        home = msgs[0]
        assert home.frame == mav.MAV_FRAME_GLOBAL and abs(home.z - h0) <= ALT_TOL
        assert abs(home.x - _expected(sortie)[0][0]) <= DEG_TOL
        nav = [(m.command, m.x, m.y, m.z) for m in msgs[1:] if m.command in (16, 21, 22)]
        assert all(m.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT for m in msgs[1:] if m.command in (16, 21, 22))
        _check_nav_positions(sortie, nav)
        commands = [m.command for m in msgs]
        assert commands.count(mav.IMAGE_START_CAPTURE) == int(sortie.photo.sum())
        if firmware == "ardupilot":
            assert mav.CONDITION_YAW in commands and mav.DO_MOUNT_CONTROL in commands
            assert mav.DO_GIMBAL_MANAGER_PITCHYAW not in commands
            assert all(m.param4 == 0 for m in msgs[1:] if m.command == mav.NAV_WAYPOINT)
        else:
            assert mav.CONDITION_YAW not in commands and mav.DO_GIMBAL_MANAGER_PITCHYAW in commands
            from planner.mission import compass_heading_deg

            wp = np.flatnonzero(sortie.kind != HOME)
            yaw = [m.param4 for m in msgs[1:] if m.command == mav.NAV_WAYPOINT]
            np.testing.assert_allclose(yaw, compass_heading_deg(sortie.heading)[wp[1:-1]], atol=1e-5)


@pytest.fixture(scope="module")
def mission_raw():
    pytest.importorskip("mavsdk")
    from tests.support.mavsdk_autopilot import mission_raw_link

    with mission_raw_link() as link:
        yield link


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_plan_and_waypoints_import_with_mavsdk(plan, tmp_path, mission_raw, firmware):
    for fmt in ("plan", "waypoints"):
        files = _render(plan, fmt, firmware)
        sorties = _sorties(plan, fmt)
        for name, content in files.items():
            path = tmp_path / name
            path.write_bytes(content)
            if fmt == "plan":
                data = mission_raw.import_qgroundcontrol_mission(str(path))
                items = data.mission_items
                written = json.loads(content)["mission"]["items"]
                assert len(items) == len(written)
            else:
                data = mission_raw.import_mission_planner_mission(str(path))
                items = data.mission_items[1:]  # item 0 is home
                assert abs(data.mission_items[0].z - _expected(sorties[name])[3]) <= ALT_TOL
            assert [it.seq for it in items] == list(range(len(items))) or items[0].seq == 1
            nav = [(it.command, it.x * 1e-7, it.y * 1e-7, it.z) for it in items if it.command in (16, 21, 22)]
            _check_nav_positions(sorties[name], nav)
            assert sum(it.command == mav.IMAGE_START_CAPTURE for it in items) == int(sorties[name].photo.sum())


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_plan_files_pass_the_strict_qgc_rules(plan, firmware):
    files = _render(plan, "plan", firmware)
    sorties = _sorties(plan, "plan")
    for name, content in files.items():
        doc = check_plan(content)
        sortie = sorties[name]
        assert doc["mission"]["firmwareType"] == mav.MAV_AUTOPILOT[firmware]
        lat, lon, rel, h0 = _expected(sortie)
        home = doc["mission"]["plannedHomePosition"]
        assert abs(home[0] - lat[0]) <= DEG_TOL and abs(home[1] - lon[0]) <= DEG_TOL and abs(home[2] - h0) <= ALT_TOL
        nav = [
            (it["command"], it["params"][4], it["params"][5], it["params"][6])
            for it in doc["mission"]["items"]
            if it["command"] in mav.NAV_COMMANDS
        ]
        _check_nav_positions(sortie, nav)
        assert b"NaN" not in content and (firmware != "px4" or b"null" in content)


def test_plan_carries_the_geofence_polygon(plan):
    import dataclasses

    fence = [(-30.0, -30.0), (30.0, -30.0), (30.0, 30.0), (-30.0, 30.0)]
    cfg = dataclasses.replace(plan["config"], geofence=fence, geofence_ceiling=50.0)
    files = render_missions(plan["missions"], "plan", geo=plan["geo"], config=cfg, surface=plan["surface"])
    for content in files.values():
        doc = check_plan(content)
        (poly,) = doc["geoFence"]["polygons"]
        assert poly["inclusion"] is True
        lat, lon, _ = pymap3d.enu2geodetic(
            np.array([v[0] for v in fence]), np.array([v[1] for v in fence]), np.zeros(4), *HOME_LLA
        )
        np.testing.assert_allclose(np.array(poly["polygon"]), np.column_stack([lat, lon]), atol=DEG_TOL)


def test_strict_qgc_checker_rejects_what_qgc_rejects(plan):
    content = next(iter(_render(plan, "plan").values()))
    good = json.loads(content)
    check_plan(content)

    def broken(edit):
        doc = json.loads(content)
        edit(doc)
        return json.dumps(doc)

    cases = {
        "7 params": lambda d: d["mission"]["items"][0]["params"].pop(),
        "together": lambda d: d["mission"]["items"][0].pop("AMSLAltAboveTerrain"),
        "geoFence": lambda d: d.pop("geoFence"),
        "rallyPoints": lambda d: d.pop("rallyPoints"),
        "fileType": lambda d: d.update(fileType="plan"),
        "mission.version": lambda d: d["mission"].update(version=1),
        "plannedHomePosition": lambda d: d["mission"].update(plannedHomePosition=[1, 2]),
        "doJumpId": lambda d: d["mission"]["items"][1].update(doJumpId=7),
    }
    for what, edit in cases.items():
        with pytest.raises(AssertionError, match=what.split()[-1]):
            check_plan(broken(edit))
    with pytest.raises(AssertionError, match="NaN"):
        check_plan(json.dumps(good).replace("null", "NaN", 1))


# ------------------------------------------------------------------------------ DJI, Litchi


def test_kmz_entries_and_elements(plan):
    files = _render(plan, "kmz")
    sorties = _sorties(plan, "kmz")
    for name, content in files.items():
        sortie = sorties[name]
        flown = sortie.flown_waypoints()
        lat, lon, rel, _ = _expected(sortie)
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            assert sorted(zf.namelist()) == sorted(dji_wpml.ENTRIES)
            docs = {n: ET.fromstring(zf.read(n)) for n in dji_wpml.ENTRIES}
        for entry, root in docs.items():
            assert root.tag == f"{KML}kml"
            doc = root.find(f"{KML}Document")
            cfg = doc.find(f"{WPML}missionConfig")
            for tag in (
                "flyToWaylineMode",
                "finishAction",
                "exitOnRCLost",
                "executeRCLostAction",
                "takeOffSecurityHeight",
                "globalTransitionalSpeed",
            ):
                assert cfg.find(f"{WPML}{tag}") is not None, f"{entry}: missionConfig/{tag}"
            assert cfg.find(f"{WPML}droneInfo/{WPML}droneEnumValue") is not None
            folder = doc.find(f"{KML}Folder")
            assert folder.find(f"{WPML}templateId").text == "0"
            if entry.endswith("waylines.wpml"):
                assert folder.find(f"{WPML}executeHeightMode").text == "relativeToStartPoint"
                assert folder.find(f"{WPML}waylineId").text == "0"
                height_tag = "executeHeight"
            else:
                assert folder.find(f"{WPML}templateType").text == "waypoint"
                mode = folder.find(f"{WPML}waylineCoordinateSysParam/{WPML}heightMode").text
                assert mode == "relativeToStartPoint"
                height_tag = "height"
            marks = folder.findall(f"{KML}Placemark")
            assert len(marks) == len(flown)
            assert [int(pm.find(f"{WPML}index").text) for pm in marks] == list(range(len(marks)))
            coords = np.array(
                [[float(v) for v in pm.find(f"{KML}Point/{KML}coordinates").text.split(",")] for pm in marks]
            )
            np.testing.assert_allclose(coords[:, 0], lon[flown], atol=DEG_TOL)
            np.testing.assert_allclose(coords[:, 1], lat[flown], atol=DEG_TOL)
            heights = [float(pm.find(f"{WPML}{height_tag}").text) for pm in marks]
            np.testing.assert_allclose(heights, rel[flown], atol=ALT_TOL)
            headings = [float(pm.find(f"{WPML}waypointHeadingParam/{WPML}waypointHeadingAngle").text) for pm in marks]
            assert all(-180 <= h <= 180 for h in headings)
            speeds = [float(pm.find(f"{WPML}waypointSpeed").text) for pm in marks]
            assert all(0 < s <= 15 for s in speeds)
            funcs = [a.text for a in folder.iter(f"{WPML}actionActuatorFunc")]
            assert funcs.count("takePhoto") == int(sortie.photo.sum()) and "gimbalRotate" in funcs
            pitches = [float(a.text) for a in folder.iter(f"{WPML}gimbalPitchRotateAngle")]
            assert all(-90 <= p <= 30 for p in pitches)


def test_litchi_csv_header_and_rows(plan):
    # Built for Litchi (it takes photos standing), as the export pipeline builds them.
    _, missions, config, surface = load_plan_dir(
        plan["dir"], fmt="litchi", mission={"max_sortie_time": 40.0, "sortie_turnaround": 60.0}
    )
    plan = {**plan, "missions": missions, "config": config, "surface": surface}
    files = _render(plan, "litchi")
    sorties = _sorties(plan, "litchi")
    for name, content in files.items():
        sortie = sorties[name]
        lines = content.decode("ascii").splitlines()
        header = lines[0].split(",")
        assert header[:8] == [
            "latitude",
            "longitude",
            "altitude(m)",
            "heading(deg)",
            "curvesize(m)",
            "rotationdir",
            "gimbalmode",
            "gimbalpitchangle",
        ]
        assert header[8:10] == ["actiontype1", "actionparam1"] and header[36:38] == ["actiontype15", "actionparam15"]
        assert header[38:] == [
            "altitudemode",
            "speed(m/s)",
            "poi_latitude",
            "poi_longitude",
            "poi_altitude(m)",
            "poi_altitudemode",
            "photo_timeinterval",
            "photo_distinterval",
        ]
        rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
        assert rows.shape[1] == len(header) == 46
        flown = sortie.flown_waypoints()
        lat, lon, rel, _ = _expected(sortie)
        np.testing.assert_allclose(rows[:, 0], lat[flown], atol=DEG_TOL)
        np.testing.assert_allclose(rows[:, 1], lon[flown], atol=DEG_TOL)
        np.testing.assert_allclose(rows[:, 2], rel[flown], atol=ALT_TOL)
        assert np.all((rows[:, 3] >= 0) & (rows[:, 3] < 360)) and np.all(rows[:, 38] == 0)
        actions = rows[:, 8:38:2]
        assert int(np.sum(actions == litchi.ACTION_PHOTO)) == int(sortie.photo.sum())
        # Curve size 0 (Litchi stops there) exactly where the mission stops: every photo, every
        # wait and both ends; a passed waypoint rounds its corner within the acceptance radius.
        stopped = (sortie.v_junction[flown] <= 1e-9) | (sortie.hold[flown] > 0)
        stopped[[0, -1]] = True
        photo_rows = sortie.photo[flown]
        assert photo_rows.any() and stopped[photo_rows].all()
        assert np.all(rows[stopped, 4] == 0)
        assert np.all(rows[~stopped, 4] > 0)
        assert np.all(rows[:, 4] <= config.acceptance_radius + 1e-9)


def test_litchi_rejects_more_than_99_waypoints_naming_uav_and_waypoint(tmp_path):
    from planner.mission import MissionError
    from tests.planner.export.synthetic import circling_trajectory, write_plan_dir

    d = write_plan_dir(tmp_path / "p", [circling_trajectory(turns=4.0)])
    summary, missions, config, surface = load_plan_dir(d)
    assert len(missions[0].flown_waypoints()) > 99
    with pytest.raises(MissionError) as err:
        render_missions(missions, "litchi", geo=GeoReference(*HOME_LLA), config=config, surface=surface)
    assert err.value.rule == "waypoint_count" and err.value.uav == 0 and "99" in str(err.value)
    assert err.value.waypoint is not None and 0 < err.value.waypoint < len(missions[0])


def test_sorties_are_cut_to_fit_the_format_cap_when_asked(tmp_path):
    from tests.planner.export.synthetic import circling_trajectory, write_plan_dir

    d = write_plan_dir(tmp_path / "p", [circling_trajectory(turns=4.0)])
    _, missions, config, surface = load_plan_dir(d, fmt="litchi")
    m = missions[0]
    assert m.n_sorties >= 2
    assert all(len(m.sortie_mission(s).flown_waypoints()) <= 99 for s in range(m.n_sorties))
    files = render_missions(missions, "litchi", geo=GeoReference(*HOME_LLA), config=config, surface=surface)
    assert len(files) == m.n_sorties
    _, single, _, _ = load_plan_dir(d)  # no format: one sortie (fits the battery)
    assert single[0].n_sorties == 1 and single[0].photo.sum() == m.photo.sum()
    _, px4, _, _ = load_plan_dir(d, fmt="plan", firmware="px4")
    assert px4[0].n_sorties == 1  # 500 items are enough here


# ------------------------------------------------------------------------------ local frame


def test_local_csv_and_json_round_trip_exactly(plan):
    for fmt, module in (("csv", local_csv), ("json", local_json)):
        files = render_missions(plan["missions"], fmt, geo=None, config=plan["config"], surface=plan["surface"])
        assert sorted(files) == [f"uav_0.{fmt}", f"uav_1.{fmt}"]
        for m in plan["missions"]:
            content = files[f"uav_{m.uav}.{fmt}"]
            back = module.read(content, uav=m.uav, a_max=m.a_max) if fmt == "csv" else module.read(content)
            for name in ("p", "n", "kind", "sortie", "photo", "t", "hold", "speed", "v_junction", "home"):
                a, b = getattr(m, name), getattr(back, name)
                assert a.dtype.kind == b.dtype.kind and np.array_equal(a, b), f"{fmt}: {name}"
            assert back.uav == m.uav and back.ground_z == m.ground_z and back.a_max == m.a_max
            assert back.flight_time == m.flight_time and back.n_sorties == m.n_sorties


def test_local_json_is_readable_by_the_viewer(plan):
    from planner.export import zip_bytes

    files = render_missions(plan["missions"], "json", geo=None, config=plan["config"], surface=plan["surface"])
    doc = json.loads(files["uav_0.json"])
    assert doc["frame"] == "ENU" and doc["waypoints"][0]["kind"] == "home"
    viewer_missions = pytest.importorskip("app.viewer.missions")
    paths, photos = viewer_missions.missions_from_export(viewer_missions.json_documents(zip_bytes(files)))
    assert len(paths) == 2 and len(photos) == sum(int(m.photo.sum()) for m in plan["missions"])
    np.testing.assert_allclose(paths[0], plan["missions"][0].p)


def test_unknown_format_and_missing_home_are_clear_errors(plan):
    from planner.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="unknown format 'gpx'"):
        render_missions(plan["missions"], "gpx", geo=None, config=plan["config"], surface=None)
    with pytest.raises(ScenarioError, match="home: required for format plan"):
        render_missions(plan["missions"], "plan", geo=None, config=plan["config"], surface=None)
    with pytest.raises(ScenarioError, match="firmware"):
        render_missions(plan["missions"], "plan", geo=plan["geo"], config=plan["config"], surface=None, firmware="inav")
    assert math.isfinite(plan["missions"][0].flight_time)
