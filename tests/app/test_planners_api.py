"""Every planner of planner.plan's registry is submittable through the API, a comparison
runs as a job, and exports of a finished plan download and parse (real app under uvicorn)."""

from __future__ import annotations

import io
import json
import zipfile

from planner.plan import PLANNERS
from tests.app.conftest import read_sse, small_scenario, upload, wait_state

# Short horizons so that each planner ends in seconds on a small problem.
SECTIONS = {
    "inspection": {"inspection": {"C_star": 3.0, "t_max": 60.0, "progress_interval": 2.0}},
    "coverage": {"coverage": {"t_final": 8.0}},
    "circumnavigation": {"circumnavigation": {"t_max": 30.0, "laps": 0.5}},
    "orbit": {},
    "viewpoints": {},
}


def planner_scenario(planner: str, structure_id: str) -> dict:
    body = small_scenario(structure_id, landmarks=15)
    body.pop("inspection")
    return {**body, "planner": planner, **SECTIONS[planner]}


def test_every_registered_planner_plans_through_the_api(live_server, sinusoid_stl):
    assert set(SECTIONS) == set(PLANNERS)  # a new planner needs a case here
    server = live_server()
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        ids = {}
        for name in PLANNERS:
            r = c.post("/api/plans", json=planner_scenario(name, sid))
            assert r.status_code == 202, (name, r.text)
            ids[name] = r.json()["id"]
        for name, plan_id in ids.items():
            with c.stream("GET", f"/api/plans/{plan_id}/events", timeout=180) as resp:
                events = list(read_sse(resp))
            end = events[-1]
            assert end[1] == "end" and end[2]["state"] == "succeeded", (name, end, server.log())
            result = c.get(f"/api/plans/{plan_id}/result").json()
            assert result["planner"] == name and result["n_landmarks"] == 15 and len(result["agents"]) == 2
            assert 0.0 <= result["coverage_fraction"] <= 1.0
            assert c.get(f"/api/plans/{plan_id}").json()["summary"]["coverage_fraction"] == result["coverage_fraction"]

        # Exports of the orbit plan (the ground-station baseline, built to be flyable).
        orbit = ids["orbit"]
        r = c.get(f"/api/plans/{orbit}/export/json")
        assert r.status_code == 200, r.text
        local = _files(r)
        assert len(local) == 2 and all(name.endswith(".json") for name in local)
        r = c.get(f"/api/plans/{orbit}/export/plan", params={"home": "59.35,18.07,20"})
        assert r.status_code == 200, r.text
        for name, content in _files(r).items():
            plan = json.loads(content)
            assert plan["fileType"] == "Plan" and plan["mission"]["items"], name
        r = c.get(f"/api/plans/{orbit}/export/plan", params={"home": "59.35,18.07,20"})
        assert r.status_code == 200  # served from the cache, same bytes
        assert _files(r) == _files(c.get(f"/api/plans/{orbit}/export/plan", params={"home": "59.35,18.07,20"}))


def _files(response) -> dict[str, bytes]:
    """The files of an export answer: one file, or the members of a zip."""
    if (
        response.headers["content-type"].startswith("application/zip")
        or response.content[:2] == b"PK"
        and not response.headers["content-type"].startswith("application/vnd.google-earth.kmz")
    ):
        with zipfile.ZipFile(io.BytesIO(response.content)) as zf:
            return {n: zf.read(n) for n in zf.namelist()}
    name = response.headers["content-disposition"].split("filename=")[-1].strip('"')
    return {name: response.content}


def test_compare_runs_as_a_job(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        scenario = planner_scenario("orbit", sid)
        scenario["inspection"] = SECTIONS["inspection"]["inspection"]
        r = c.post("/api/compares", json={"scenario": scenario, "planners": ["orbit", "inspection"], "C_star": 3.0})
        assert r.status_code == 202, r.text
        cid = r.json()["id"]
        assert r.json()["links"]["self"] == f"/api/compares/{cid}"
        job = wait_state(c, cid, ("succeeded", "failed"), timeout=180)
        assert job["state"] == "succeeded", (job, server.log())
        rows = {row["planner"]: row for row in job["summary"]["planners"]}
        assert set(rows) == {"orbit", "inspection"}
        report = c.get(f"/api/compares/{cid}/result").json()
        assert report["C_star"] == 3.0 and report["n_landmarks"] == 15
        assert [r["planner"] for r in report["planners"]] == [r["planner"] for r in job["summary"]["planners"]]
        md = c.get(f"/api/compares/{cid}/files/report.md")
        assert md.status_code == 200 and "orbit" in md.text and "inspection" in md.text
        # A comparison is not a plan and vice versa.
        assert c.get(f"/api/plans/{cid}/result").status_code == 409
        assert c.get(f"/api/plans/{cid}/export/json").status_code == 409
        # Bad comparisons are refused up front, naming the field.
        r = c.post("/api/compares", json={"scenario": scenario, "planners": ["teleport"]})
        assert r.status_code == 422 and r.json()["detail"].startswith("planners")
        bad = {**scenario, "coverage": {"t_final": -1}}
        r = c.post("/api/compares", json={"scenario": bad, "planners": ["orbit", "coverage"]})
        assert r.status_code == 422 and r.json()["detail"].startswith("coverage"), r.text
