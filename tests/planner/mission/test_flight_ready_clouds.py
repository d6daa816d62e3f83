"""Flight-ready missions from point clouds (issue 16): a simulated LiDAR survey
(:func:`tests.support.scans.lidar_scan`: 6 stations, range noise, shadows, outliers, the ground
plane at the base) of the statue, the panel field and the bridge of ``test_flight_ready``, read
as a PLY point cloud, planned with the inspection planner and exported in every format x
firmware with default settings; the same independent checks as for the meshes, with the
clearance measured to the true mesh behind the scan (trimesh), not to the planner's
reconstruction of it (5 cm of slack for the scan's noise). (The open tower's scan and the full-size structures are in
``bench/missions.py``.)"""

from __future__ import annotations

import json

import pytest

from planner.plan import run_plan
from planner.scenario import load_scenario, write_result
from tests.planner.mission.test_flight_ready import STRUCTURES, _scenario, export_every_format_and_check
from tests.support.scans import lidar_scan, write_ply

CLOUDS = ("statue", "panel_field", "bridge")


@pytest.fixture(scope="module", params=CLOUDS)
def planned_cloud(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(request.param + "_scan")
    mesh = STRUCTURES[request.param]()
    scan = lidar_scan(mesh, stations=6, points=60_000, seed=0, ground_z=float(mesh.bounds[0][2]))
    path = folder / f"{request.param}_scan.ply"
    write_ply(scan, path)
    (folder / "scenario.json").write_text(json.dumps(_scenario(path)))
    result = run_plan(load_scenario(folder / "scenario.json"))
    write_result(result, folder / "plan")
    return {
        "name": request.param,
        "dir": folder / "plan",
        "mesh": mesh,
        "result": result,
        "summary": json.loads((folder / "plan" / "result.json").read_text()),
        # The planner measured the scan (1-3 cm range noise, a reconstruction through it), the
        # check measures the true mesh behind it.
        "clearance_slack": 0.05,
    }


@pytest.fixture(scope="module")
def upload():
    pytest.importorskip("mavsdk")
    from tests.support.mavsdk_autopilot import mission_upload_link

    with mission_upload_link() as link:
        yield link


def test_every_format_exports_from_a_scan_and_passes_independent_checks(planned_cloud, tmp_path, upload):
    assert planned_cloud["summary"]["coverage_fraction"] > 0.5  # a plan that inspects, not an empty one
    export_every_format_and_check(planned_cloud, tmp_path, upload)
