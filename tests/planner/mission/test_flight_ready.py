"""Flight-ready missions on structures the demo never saw (issue 16), scored by checks written
here, not by the exporter's validator:

- every format x firmware exports with default settings from an inspection plan on an
  open-based tower whose base sits below z = 0, a field of thin disjoint panels, a bridge
  with a deck underside and a statue-like irregular mesh (the 20k turbine and the
  point-cloud versions are in ``bench/missions.py``);
  every ``.waypoints`` loads with pymavlink, every ``.plan`` item packs as a pymavlink
  MISSION_ITEM_INT, and both upload through MAVSDK to a fake autopilot (MissionRawServer);
  KMZ files pass a WPML check against the published element list and aircraft enumeration;
  Litchi files have at most 99 rows;
- on the exported missions: height above the *declared* ground >= min_agl (and the pads on
  that ground, separated), clearance >= min_clearance along every leg (trimesh's own
  closest-point query), separation >= min_separation over time (a motion model written
  here), every leg flyable within a_max from its entry to its exit speed, no faster than
  ruckig's time-optimal profile within a_max and j_max, and every corner's lateral
  acceleration within a_max;
- a plan whose samples are below the floor is refused with the UAV and sample named;
- the planners' own samples respect a_max on the tower, the panels and a statue (the
  controller's shell, floor and separation filters slow an approach at most at a_max, and a
  step the projection would still jerk is flown within a_max when that pose is safe).
"""

from __future__ import annotations

import io
import json
import math
import time
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
import trimesh

from planner.export import export_plan_dir, file_names
from planner.export.pipeline import load_plan_dir
from planner.mission import HOME, LAND, TAKEOFF, MissionError
from planner.plan import run_plan
from planner.scenario import load_scenario, write_result
from tests.support import hard_structures as hs
from tests.support.jerk import ruckig_leg_bound

HOME_GEO = (47.3769, 8.5417, 408.0)
TARGETS = (
    ("plan", "px4"),
    ("plan", "ardupilot"),
    ("waypoints", "px4"),
    ("waypoints", "ardupilot"),
    ("kmz", "px4"),
    ("litchi", "px4"),
    ("json", "px4"),
)
VEHICLE = {"v_max": 2.0, "omega_max": 0.8, "a_max": 2.0, "min_clearance": 2.0, "min_separation": 3.0}
STRUCTURES = {
    # 24 m tower shell open at the base, base 1.5 m below z = 0 (the declared ground is the base).
    "open_tower": lambda: hs.open_tower(height=24.0, base_half=4.0, top_half=1.5, rings=8),
    # Four thin single-sided panels, 1.2 m above the ground.
    "panel_field": lambda: hs.panel_field(rows=2, cols=2),
    # A deck on two piers: its underside 6 m above the ground, between and around the piers.
    "bridge": lambda: hs.bridge(length=24.0, width=6.0, deck_z=6.0, deck_thickness=1.0, pier_size=1.5),
    # An irregular closed mesh with overhangs and concave spots, 12 m tall.
    "statue": lambda: hs.statue(height=12.0),
}


def _scenario(mesh_path, **vehicle) -> dict:
    return {
        "planner": "inspection",
        "structure": {"path": str(mesh_path)},
        "agents": {"count": 3},
        "landmarks": {"count": 120, "seed": 0},
        "vehicle": {**VEHICLE, **vehicle},
        "perception": {
            "model": "camera",
            "hfov_deg": 70.0,
            "vfov_deg": 52.0,
            "standoff_m": 6.0,
            "min_distance_m": 2.0,
            "max_distance_m": 12.0,
            "max_incidence_deg": 70.0,
            "occlusion": True,
        },
        "inspection": {"C_star": 1.0, "dt": 0.2, "t_max": 600.0, "return_home": True},
    }


@pytest.fixture(scope="module", params=sorted(STRUCTURES))
def planned(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(request.param)
    mesh = STRUCTURES[request.param]()
    path = hs.write(mesh, folder, request.param)
    (folder / "scenario.json").write_text(json.dumps(_scenario(path)))
    result = run_plan(load_scenario(folder / "scenario.json"))
    write_result(result, folder / "plan")
    return {
        "name": request.param,
        "dir": folder / "plan",
        "mesh": mesh,
        "result": result,
        "summary": json.loads((folder / "plan" / "result.json").read_text()),
    }


@pytest.fixture(scope="module")
def upload():
    pytest.importorskip("mavsdk")
    from tests.support.mavsdk_autopilot import mission_upload_link

    with mission_upload_link() as link:
        yield link


# ----------------------------------------------------------------------------- independent checks


def _leg_profile(v0, v1, vc, T, a, dt=0.02):
    """Fastest speed profile on a leg of duration ``T`` from ``v0`` to ``v1`` capped at ``vc``
    under ``|a|``: ``(tau, v)``; its integral is the farthest the vehicle can fly."""
    n = max(2, int(math.ceil(T / dt)) + 1)
    tau = np.linspace(0.0, T, n)
    v = np.minimum.reduce([np.full(n, max(vc, v0, v1)), v0 + a * tau, v1 + a * (T - tau)])
    return tau, np.maximum(v, 0.0)


def _positions(m, grid):
    """Position of mission ``m`` at times ``grid`` with the profile of :func:`_leg_profile`
    scaled to each leg's length (hovering during holds, at home outside the mission)."""
    out = np.repeat(m.p[:1], len(grid), axis=0).astype(float)
    out[grid >= m.t[-1]] = m.p[-1]
    for k in range(1, len(m.p)):
        depart, arrive = m.t[k - 1] + m.hold[k - 1], m.t[k]
        hover = (grid >= m.t[k - 1]) & (grid < depart)
        out[hover] = m.p[k - 1]
        inside = (grid >= depart) & (grid < arrive)
        if not inside.any():
            continue
        L = float(np.linalg.norm(m.p[k] - m.p[k - 1]))
        tau, v = _leg_profile(m.v_junction[k - 1], m.v_junction[k], m.speed[k], arrive - depart, m.a_max)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(tau))])
        frac = np.interp(grid[inside] - depart, tau, s / s[-1]) if s[-1] > 1e-12 else np.ones(inside.sum())
        out[inside] = m.p[k - 1] + frac[:, None] * (m.p[k] - m.p[k - 1]) if L > 0 else m.p[k]
    return out


def _check_missions(missions, mesh, summary, cfg, clearance_slack=0.0):
    """The independent checks; ``clearance_slack`` m below min_clearance is accepted (a scan's
    noise when ``mesh`` is the truth behind it, not the surface the planner measured)."""
    ground = summary["ground_z"]
    vehicle = summary["scenario"]["vehicle"]
    min_agl = vehicle.get("min_agl", 2.0)
    a_max = vehicle["a_max"]
    j_max = vehicle["j_max"]
    query = trimesh.proximity.ProximityQuery(mesh)
    homes = np.array([m.home for m in missions])
    # Pads on the declared ground, separated.
    np.testing.assert_allclose(homes[:, 2], ground, atol=1e-9)
    gaps = np.linalg.norm(homes[:, None, :2] - homes[None, :, :2], axis=2) + np.eye(len(homes)) * 1e9
    assert gaps.min() >= vehicle["min_separation"] - 1e-6
    for m in missions:
        airborne = ~np.isin(m.kind, (HOME, LAND))
        assert (m.p[airborne, 2] - ground).min() >= min_agl - 0.02, f"UAV {m.uav} below min_agl"
        # Clearance along every flown leg (vertical take-off/landing legs excepted: they stand on the pad).
        legs = [k for k in range(1, len(m.p)) if m.kind[k] not in (HOME, TAKEOFF, LAND)]
        pts = []
        for k in legs:
            L = np.linalg.norm(m.p[k] - m.p[k - 1])
            f = np.linspace(0.0, 1.0, max(2, int(math.ceil(L / 0.1)) + 1))[:, None]
            pts.append(m.p[k - 1] + f * (m.p[k] - m.p[k - 1]))
        _, dist, _ = query.on_surface(np.concatenate(pts))
        assert dist.min() >= vehicle["min_clearance"] - clearance_slack, (
            f"UAV {m.uav}: {dist.min():.3f} m from the structure"
        )
        # Every leg reachable under a_max in its time; every corner within a_max laterally.
        for k in range(1, len(m.p)):
            T = m.t[k] - (m.t[k - 1] + m.hold[k - 1])
            L = np.linalg.norm(m.p[k] - m.p[k - 1])
            if L < 1e-6:
                continue
            assert abs(m.v_junction[k] - m.v_junction[k - 1]) <= a_max * T * 1.02 + 1e-6
            tau, v = _leg_profile(m.v_junction[k - 1], m.v_junction[k], m.speed[k], T, a_max)
            assert np.trapezoid(v, tau) >= L * 0.98 - 0.02, f"UAV {m.uav} leg {k}: {L:.2f} m in {T:.2f} s"
            # Within j_max too: no faster than ruckig's time-optimal jerk-limited profile.
            bound = ruckig_leg_bound(L, m.v_junction[k - 1], m.v_junction[k], m.speed[k], a_max, j_max)
            assert T >= bound * (1 - 1e-3) - 1e-3, f"UAV {m.uav} leg {k}: {T:.3f} s < {bound:.3f} s at j_max"
            assert m.speed[k] <= vehicle["v_max"] + 1e-9
        d = np.diff(m.p, axis=0)
        for k in range(1, len(m.p) - 1):
            n1, n2 = np.linalg.norm(d[k - 1]), np.linalg.norm(d[k])
            if m.v_junction[k] <= 0 or n1 < 1e-9 or n2 < 1e-9:
                continue
            theta = math.acos(float(np.clip(np.dot(d[k - 1], d[k]) / (n1 * n2), -1, 1)))
            lateral = m.v_junction[k] ** 2 * math.tan(theta / 2) / cfg.acceptance_radius
            assert lateral <= a_max * 1.02, f"UAV {m.uav} waypoint {k}: {lateral:.2f} m/s^2 in the corner"
        _check_photo_blur(m, query, summary, cfg)
    # Separation over time, on a clock of our own, while at least one of the two is airborne.
    end = max(m.t[-1] for m in missions)
    grid = np.arange(0.0, end, 0.1)
    pos = [_positions(m, grid) for m in missions]
    for i in range(len(missions)):
        for j in range(i + 1, len(missions)):
            up = (pos[i][:, 2] > ground + 0.05) | (pos[j][:, 2] > ground + 0.05)
            sep = np.linalg.norm(pos[i] - pos[j], axis=1)[up]
            assert sep.min() >= vehicle["min_separation"], f"UAVs {i}, {j}: {sep.min():.3f} m"


def _pixel_angle(summary) -> float:
    """Angle of one pixel of the scenario's camera, from its field of view and image width."""
    camera = summary["scenario"]["perception"]
    return 2 * math.tan(math.radians(camera.get("hfov_deg", 70.0)) / 2) / camera.get("image_width_px", 4000)


def _check_photo_blur(m, query, summary, cfg):
    """Every photo passed in flight: its blur from the speed flown at the photo (finite
    differences of this file's own motion model), the distance to the true mesh and the camera
    turn of the legs next to it (axis angle or heading change over the leg's flying time) stays
    within max_blur_px; with stop_for_photos, every photo is taken standing."""
    shots = np.flatnonzero(m.photo)
    if cfg.stop_for_photos:
        assert np.all(m.v_junction[shots] == 0), f"UAV {m.uav}: a photo passed in flight"
        return
    pixel = _pixel_angle(summary)
    dist = query.on_surface(m.p[shots])[1] if len(shots) else np.zeros(0)
    for k, d in zip(shots, dist):
        h = 0.01
        around = _positions(m, np.array([m.t[k] - h, m.t[k] + h]))
        speed = float(np.linalg.norm(around[1] - around[0]) / (2 * h))
        rate = 0.0
        for a, b in ((k - 1, k), (k, k + 1)):
            if a < 0 or b >= len(m.p):
                continue
            fly = m.t[b] - m.t[a] - m.hold[a]
            axis = math.acos(float(np.clip(np.dot(m.n[a], m.n[b]), -1, 1)))
            yaw = abs(
                (math.atan2(m.n[b, 1], m.n[b, 0]) - math.atan2(m.n[a, 1], m.n[a, 0]) + math.pi) % (2 * math.pi)
                - math.pi
            )
            rate = max(rate, max(axis, yaw) / max(fly, 1e-9))
        rate = 0.0 if m.v_junction[k] == 0 else rate  # a photo taken standing, the turn done
        blur = cfg.exposure_time * (speed / d + rate) / pixel
        assert blur <= cfg.max_blur_px * 1.03 + 1e-3, (
            f"UAV {m.uav} photo at waypoint {k}: {speed:.2f} m/s at {d:.2f} m blurs {blur:.2f} px"
        )


def _check_photo_speeds(items, sortie, mesh, summary, cfg):
    """In a MAVLink mission as pymavlink reads it: every photo waypoint passed in flight is
    approached at a DO_CHANGE_SPEED speed whose blur (at the true mesh distance) is within
    max_blur_px, and is a NAV_WAYPOINT without hold; returns how many photos are passed."""
    from planner.mission import TAKEOFF

    nav = [k for k in range(len(sortie)) if sortie.kind[k] not in (HOME, TAKEOFF, LAND)]
    query = trimesh.proximity.ProximityQuery(mesh)
    pixel = _pixel_angle(summary)
    speed, seen, passed = None, -1, 0
    for i, it in enumerate(items):
        if it.command == 178:
            speed = it.param2
        elif it.command == 16:
            seen += 1
            k = nav[seen]
            photo = i + 1 < len(items) and items[i + 1].command == 2000
            assert photo == bool(sortie.photo[k])
            if photo and sortie.v_junction[k] > 0:
                passed += 1
                assert it.param1 == 0  # no hold: passed
                d = float(query.on_surface(sortie.p[k][None])[1][0])
                assert cfg.exposure_time * speed / d / pixel <= cfg.max_blur_px * 1.001, (
                    f"photo at waypoint {k} approached at {speed} m/s, {d:.2f} m from the structure"
                )
    assert seen == len(nav) - 1
    return passed


WPML = "{http://www.dji.com/wpmz/1.0.2}"
# DJI Cloud API product support: aircraft type/sub_type and the camera each integrated aircraft carries.
DJI_AIRCRAFT = {
    (77, 0): {66},
    (77, 1): {67},
    (77, 2): {68},
    (67, 0): {52},
    (67, 1): {53},
    (91, 0): {80},
    (91, 1): {81},
    (99, 0): {88},
    (99, 1): {89},
    (100, 0): {98},
    (100, 1): {99},
    (60, 0): {42, 43, 61, 82, 83, 50, 90742},
    (89, 0): {42, 43, 61, 82, 83, 50, 90742},
}
TEMPLATE_POINT = (
    "index",
    "height",
    "ellipsoidHeight",
    "useGlobalHeight",
    "useGlobalSpeed",
    "waypointSpeed",
    "useGlobalHeadingParam",
    "waypointHeadingParam",
    "useGlobalTurnParam",
    "waypointTurnParam",
    "useStraightLine",
    "gimbalPitchAngle",
)
WAYLINE_POINT = ("index", "executeHeight", "waypointSpeed", "waypointHeadingParam", "waypointTurnParam")


def _check_kmz(content: bytes, n_points: int):
    with zipfile.ZipFile(io.BytesIO(content)) as zf:
        assert sorted(zf.namelist()) == ["wpmz/template.kml", "wpmz/waylines.wpml"]
        for entry, required in (("wpmz/template.kml", TEMPLATE_POINT), ("wpmz/waylines.wpml", WAYLINE_POINT)):
            doc = ET.fromstring(zf.read(entry))
            cfg = doc.find(f".//{WPML}missionConfig")
            drone = (
                int(cfg.find(f"{WPML}droneInfo/{WPML}droneEnumValue").text),
                int(cfg.find(f"{WPML}droneInfo/{WPML}droneSubEnumValue").text),
            )
            payload = int(cfg.find(f"{WPML}payloadInfo/{WPML}payloadEnumValue").text)
            assert drone in DJI_AIRCRAFT and payload in DJI_AIRCRAFT[drone]
            assert 1.2 <= float(cfg.find(f"{WPML}takeOffSecurityHeight").text) <= 1500
            points = doc.findall(".//{http://www.opengis.net/kml/2.2}Placemark")
            assert len(points) == n_points
            assert [int(p.find(f"{WPML}index").text) for p in points] == list(range(n_points))
            for p in points:
                for name in required:
                    assert p.find(f"{WPML}{name}") is not None, f"{entry}: Placemark without wpml:{name}"
                assert 0 < float(p.find(f"{WPML}waypointSpeed").text) <= 15
                assert -180 <= float(p.find(f".//{WPML}waypointHeadingAngle").text) <= 180
                if entry.endswith("template.kml"):
                    assert {
                        p.find(f"{WPML}useGlobal{k}").text for k in ("Height", "Speed", "HeadingParam", "TurnParam")
                    } == {"0"}
                    assert -90 <= float(p.find(f"{WPML}gimbalPitchAngle").text) <= 30
            if entry.endswith("template.kml"):
                assert doc.find(f".//{WPML}gimbalPitchMode").text == "usePointSetting"


def _read(target):
    if target.suffix == ".zip":
        with zipfile.ZipFile(target) as zf:
            return {n: zf.read(n) for n in zf.namelist()}
    return {target.name: target.read_bytes()}


# ----------------------------------------------------------------------------- tests


def test_every_format_exports_and_passes_independent_checks(planned, tmp_path, upload):
    export_every_format_and_check(planned, tmp_path, upload)


def export_every_format_and_check(planned, tmp_path, upload):
    """Export ``planned`` (the fixture's dict) in every format x firmware, run the independent
    checks on the missions (against ``planned["mesh"]``) and load/upload every file."""
    from pymavlink import mavwp
    from pymavlink.dialects.v20 import common as mavlink

    raw, received = upload
    packer = mavlink.MAVLink(io.BytesIO(), srcSystem=255)
    passed_photos = 0
    for fmt, fw in TARGETS:
        out = tmp_path / f"{fmt}_{fw}"
        (target,) = export_plan_dir(planned["dir"], fmt=fmt, home=HOME_GEO, out=out, firmware=fw)
        _, missions, cfg, _ = load_plan_dir(planned["dir"], fmt=fmt, firmware=fw)
        _check_missions(missions, planned["mesh"], planned["summary"], cfg, planned.get("clearance_slack", 0.0))
        files = _read(target)
        sorties = dict(file_names(missions, fmt))
        assert set(files) == set(sorties)
        for name, content in files.items():
            path = tmp_path / name
            path.write_bytes(content)
            if fmt == "waypoints":
                loader = mavwp.MAVWPLoader()
                assert loader.load(str(path)) == len(content.decode().strip().splitlines()) - 1
                items = [loader.wp(i) for i in range(1, loader.count())]  # item 0: home
                passed_photos += _check_photo_speeds(items, sorties[name], planned["mesh"], planned["summary"], cfg)
                data = raw.import_mission_planner_mission(str(path))
            elif fmt == "plan":
                doc = json.loads(content)
                for seq, it in enumerate(doc["mission"]["items"]):
                    p = [0.0 if v is None else float(v) for v in it["params"]]
                    packer.mission_item_int_encode(
                        1,
                        1,
                        seq,
                        it["frame"],
                        it["command"],
                        0,
                        int(it["autoContinue"]),
                        *p[:4],
                        int(round(p[4] * 1e7)),
                        int(round(p[5] * 1e7)),
                        p[6],
                    ).pack(packer)
                data = raw.import_qgroundcontrol_mission(str(path))
            elif fmt == "kmz":
                _check_kmz(content, len(sorties[name].flown_waypoints()))
                continue
            elif fmt == "litchi":
                rows = content.decode().strip().splitlines()
                assert 1 < len(rows) <= 100  # header + at most 99 waypoints
                continue
            else:
                continue
            before = len(received)
            raw.upload_mission(data.mission_items)
            deadline = time.monotonic() + 10
            while len(received) == before and time.monotonic() < deadline:
                time.sleep(0.02)
            assert len(received) > before and len(received[-1]) == len(data.mission_items)
    assert passed_photos > 0  # photos are taken in flight by default


def test_split_sorties_fit_every_cap_and_stay_safe(planned, tmp_path):
    # A short battery forces hand-overs in the middle of the work: every sortie still fits
    # each format's item cap and the whole fleet passes the independent checks.
    caps = {("plan", "px4"): 500, ("plan", "ardupilot"): 700, ("litchi", "px4"): 99}
    # Of the UAVs' own flying time: synchronised, a fleet that passes its photos in flight runs
    # ahead of the plan's clock and slows down to it, and a shorter sortie needs less of that.
    # 70 % of the longest flight: the warm-started panel field flies 30-36 s, and a sortie to
    # its farthest stop and back needs 20 s (a fixed 40 s floor no longer split it).
    _, whole, _, _ = load_plan_dir(planned["dir"], fmt="json", mission={"synchronise": False})
    battery = round(max(15.0, 0.7 * max(m.flight_time for m in whole)))
    for (fmt, fw), cap in caps.items():
        _, missions, cfg, _ = load_plan_dir(
            planned["dir"], fmt=fmt, firmware=fw, mission={"max_sortie_time": battery, "sortie_turnaround": 30.0}
        )
        assert max(m.n_sorties for m in missions) >= 2
        from planner.export import format_module

        module = format_module(fmt)
        counts = [
            module.item_count(m.sortie_mission(s), firmware=fw, config=cfg)
            for m in missions
            for s in range(m.n_sorties)
        ]
        assert max(counts) <= cap
        assert max(t for m in missions for t in m.sortie_times()) <= battery + 1e-6
        _check_missions(missions, planned["mesh"], planned["summary"], cfg)


def test_samples_below_the_floor_are_a_planning_error_not_a_ground_shift(planned, tmp_path):
    # Declare the ground 1 m higher than the plan's: the lowest samples are now below
    # min_agl; the export must name the UAV and sample instead of moving the ground.
    low = min(float(np.min(t.p[:, 2])) for t in planned["result"].trajectories)
    ground = low - planned["summary"]["scenario"]["vehicle"].get("min_agl", 2.0) + 1.0
    with pytest.raises(MissionError) as info:
        load_plan_dir(planned["dir"], fmt="plan", mission={"ground_z": ground})
    assert info.value.rule == "altitude" and info.value.uav is not None
    assert "planning error" in str(info.value) and "min_agl" in str(info.value)


def test_result_reports_the_same_figures_for_every_planner(planned):
    summary = planned["summary"]
    floor = summary["floor_z"]
    assert floor == pytest.approx(summary["ground_z"] + 2.0)
    for agent, traj in zip(summary["agents"], planned["result"].trajectories):
        assert {"peak_accel_mps2", "peak_jerk_mps3", "min_agl_m", "min_clearance_m"} <= set(agent)
        assert agent["min_agl_m"] == pytest.approx(float(traj.p[:, 2].min()) - summary["ground_z"])
        assert float(traj.p[:, 2].min()) >= floor - 0.02  # the planner honoured the floor (2 cm projection slack)
    # completed only when every reachable landmark reached C*
    assert not summary["completed"] or summary["coverage_fraction"] == 1.0 or summary.get("unreachable_landmarks")


def _assert_within_a_max(result):
    from planner.metrics import path_dynamics

    for i, traj in enumerate(result.trajectories):
        t, p = np.asarray(traj.t), np.asarray(traj.p)
        _, accel, _ = path_dynamics(t, p)
        # An independent second difference too (path_dynamics is the planner's metric).
        v = np.diff(p, axis=0) / np.diff(t)[:, None]
        second = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.diff(t)[1:]
        assert accel <= VEHICLE["a_max"] * 1.05 and second.max() <= VEHICLE["a_max"] * 1.05, f"UAV {i}"
        assert not any(x["rule"] == "acceleration" for x in result.extra["safety_violations"])


def test_planner_samples_respect_a_max(planned):
    _assert_within_a_max(planned["result"])


def test_photos_stop_where_the_user_asks(planned):
    # Default: photos passed in flight (at their blur speed); stop_for_photos: every photo taken
    # standing.
    _, passing, _, _ = load_plan_dir(planned["dir"], fmt="waypoints", firmware="px4")
    _, stopping, cfg, _ = load_plan_dir(
        planned["dir"], fmt="waypoints", firmware="px4", mission={"stop_for_photos": True}
    )
    assert cfg.stop_for_photos
    assert any((m.photo & (m.v_junction > 0)).any() for m in passing)
    _check_missions(stopping, planned["mesh"], planned["summary"], cfg)
    # (No claim on the makespans: passing photos needs speed-change items, and under a MAVLink
    # item cap that can mean more sorties, each with a turnaround.)
