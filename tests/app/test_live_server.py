"""The real app under uvicorn on a loopback port: uploads, plans, server-sent events,
results, exports, cancellation, and durability across a SIGKILL."""

from __future__ import annotations

import os
import time

from pathlib import Path


from app.wire import SNAPSHOT_KEYS
from tests.app.conftest import (
    long_scenario,
    read_sse,
    small_scenario,
    submit_long_and_small,
    upload,
    wait_progress,
    wait_state,
)


def _demo_files() -> list[tuple[str, Path]]:
    try:
        from planner.assets import DEMO_STRUCTURES, find_structure
    except ImportError:
        return []
    out = []
    for structure_id in DEMO_STRUCTURES:
        path = find_structure(structure_id)
        if path is not None:
            out.append((structure_id, Path(path)))
    return out


def _export_available() -> bool:
    try:
        from planner.export import export_plan_dir  # noqa: F401
    except ImportError:
        return False
    return True


def _niceness_of_children(pid: int) -> dict[int, int]:
    """``{child pid: nice value}`` of the processes whose parent is ``pid`` (from /proc)."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:  # ppid, then nice is the 19th field of the whole line
            out[int(stat.parent.name)] = int(fields[16])
    return out


def test_upload_plan_follow_events_download(live_server, sinusoid_stl):
    server = live_server()
    # The plan workers yield the CPU to the API (health and streams stay responsive).
    api_nice = os.getpriority(os.PRIO_PROCESS, server.proc.pid)
    deadline = time.monotonic() + 60  # a worker lowers its priority once started, before its first job
    while True:
        workers = _niceness_of_children(server.proc.pid)
        lowered = workers and all(nice >= min(api_nice + 10, 19) for nice in workers.values())
        if lowered or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert lowered, workers
    with server.client() as c:
        # Every demo structure uploads and parses; the built-ins are listed too.
        listed = {s["id"]: s for s in c.get("/api/structures").json()["items"]}
        for structure_id, path in _demo_files():
            assert listed[structure_id]["builtin"] is True
            r = upload(c, path)
            assert r.status_code == 201, (structure_id, r.text)
            info = r.json()
            assert info["id"].startswith("s-") and info["filename"] == path.name
            assert info["report"]["kind"] in ("mesh", "points")
            assert "source" not in info["report"]  # no server paths leak
        r = upload(c, sinusoid_stl, name="../../etc/my sinusoid\x00.stl")
        assert r.status_code == 201, r.text
        structure = r.json()
        # Sanitised, metadata only: base name, no separators or control characters.
        assert structure["filename"].startswith("my sinusoid") and structure["filename"].endswith(".stl")
        assert not set("/\\\x00") & set(structure["filename"])
        assert r.headers["location"] == f"/api/structures/{structure['id']}"
        assert c.get(f"/api/structures/{structure['id']}").json()["sha256"] == structure["sha256"]
        assert c.get(f"/api/structures/{structure['id']}/file").content == sinusoid_stl.read_bytes()

        r = c.post("/api/plans", json=small_scenario(structure["id"]))
        assert r.status_code == 202, r.text
        plan_id = r.json()["id"]
        assert r.json()["state"] == "queued"

        with c.stream("GET", f"/api/plans/{plan_id}/events", timeout=120) as resp:
            assert resp.status_code == 200
            assert resp.headers["content-type"].startswith("text/event-stream")
            events = list(read_sse(resp))
        ids = [e[0] for e in events]
        assert ids == list(range(1, len(ids) + 1))
        kinds = [e[1] for e in events]
        assert kinds[0] == "state" and events[0][2]["state"] == "queued"
        assert kinds[-1] == "end" and kinds.count("end") == 1
        assert "progress" in kinds
        progress = [e[2] for e in events if e[1] == "progress"]
        assert all(
            {"t", "coverage_fraction", "E_true", "E_cloud", "agents", "cloud_accesses"} <= set(p) for p in progress
        )
        assert all(len(p["agents"]) == 2 and {"id", "mode", "p", "n"} <= set(p["agents"][0]) for p in progress)
        ts = [p["t"] for p in progress]
        assert ts == sorted(ts)
        end = events[-1][2]
        assert end["state"] == "succeeded", end

        # Resuming after event k replays exactly the rest (the per-landmark snapshot is a state:
        # it comes with the newest event of the first batch, see test_progress_snapshots).
        k = len(events) // 2
        with c.stream("GET", f"/api/plans/{plan_id}/events", headers={"Last-Event-ID": str(k)}) as resp:
            resumed = list(read_sse(resp))

        def without_snapshot(evs):
            return [(i, kind, {x: v for x, v in d.items() if x not in SNAPSHOT_KEYS}) for i, kind, d in evs]

        assert without_snapshot(resumed) == without_snapshot(events[k:])
        with c.stream("GET", f"/api/plans/{plan_id}/events", params={"last_event_id": len(events)}) as resp:
            assert list(read_sse(resp)) == []

        status = c.get(f"/api/plans/{plan_id}").json()
        assert status["state"] == "succeeded" and status["summary"] == end["summary"]
        result = c.get(f"/api/plans/{plan_id}/result")
        assert result.status_code == 200
        result = result.json()
        assert result["n_landmarks"] == 20 and len(result["agents"]) == 2
        assert result["coverage_fraction"] == status["summary"]["coverage_fraction"]
        assert {"t", "E_true", "E_cloud"} <= set(result["history"])
        csv = c.get(f"/api/plans/{plan_id}/files/agent_0.csv")
        assert csv.status_code == 200 and csv.text.startswith("t,x,y,z")
        assert c.get(f"/api/plans/{plan_id}/files/..%2Fjobs.sqlite3").status_code in (404, 422)

        listing = c.get("/api/plans").json()
        assert listing["total"] == 1 and listing["items"][0]["id"] == plan_id

        if _export_available():
            r = c.get(f"/api/plans/{plan_id}/export/json")
            assert r.status_code in (200, 409), r.text
            if r.status_code == 200:
                r2 = c.get(f"/api/plans/{plan_id}/export/plan", params={"home": "59.35,18.07,20"})
                assert r2.status_code in (200, 409), r2.text
                assert r2.headers["content-type"].startswith("application/")
            else:  # a mission that violates a safety rule is refused with the reason
                assert r.json()["detail"].startswith("the plan cannot be exported safely")
        r = c.get(f"/api/plans/{plan_id}/export/plan")
        assert r.status_code == 422 and r.json()["detail"].startswith("home:")
        r = c.get(f"/api/plans/{plan_id}/export/plan", params={"home": "91,0,0"})
        assert r.status_code == 422


def test_invalid_plans_rejected_with_field_named_errors(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        cases = {
            "agents.count": {**small_scenario(sid), "agents": {"count": 0}},
            "planner": {**small_scenario(sid), "planner": "teleport"},
            "structure.id": small_scenario("s-doesnotexist"),
            "structure.path": {**small_scenario(sid), "structure": {"id": sid, "path": "/etc/passwd"}},
            "inspection.C_star": {**small_scenario(sid), "inspection": {"C_star": -1}},
            "perception": {**small_scenario(sid), "perception": {"model": "ellipsoid", "r": 3.0, "R": 2.0}},
            "landmarks.count": {**small_scenario(sid), "landmarks": {"count": 10**7}},
        }
        for field, body in cases.items():
            r = c.post("/api/plans", json=body)
            assert r.status_code == 422, (field, r.text)
            assert isinstance(r.json()["detail"], str)
            assert r.json()["detail"].startswith(field.split(".")[0]), (field, r.json())
        assert c.get("/api/plans").json()["total"] == 0


def test_cancel_running_and_queued(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        _, running, queued = submit_long_and_small(c, sinusoid_stl)
        wait_state(c, running, "running")
        r = c.post(f"/api/plans/{queued}/cancel")
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
        r = c.post(f"/api/plans/{running}/cancel")
        assert r.status_code == 200 and r.json()["cancel_requested"] is True
        with c.stream("GET", f"/api/plans/{running}/events", timeout=60) as resp:
            events = list(read_sse(resp))
        assert events[-1][1] == "end" and events[-1][2]["state"] == "cancelled"
        assert c.post(f"/api/plans/{running}/cancel").status_code == 409
        r = c.get(f"/api/plans/{running}/result")
        assert r.status_code == 409 and "cancelled" in r.json()["detail"]
        assert not (server.data_dir / "results" / running).exists()
        assert c.post("/api/plans/nope/cancel").status_code == 404


def test_sigkill_mid_plan_then_restart_keeps_every_job_consistent(live_server, sinusoid_stl, tmp_path):
    data = tmp_path / "data"
    server = live_server(data)
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        done = c.post("/api/plans", json=small_scenario(sid)).json()["id"]
        wait_state(c, done, "succeeded")
        done_result = c.get(f"/api/plans/{done}/result").content
        interrupted = c.post("/api/plans", json=long_scenario(sid)).json()["id"]
        waiting = c.post("/api/plans", json=small_scenario(sid, landmarks=15)).json()["id"]
        # Kill while the long plan is really running (it has reported progress).
        wait_progress(c, interrupted)
        before = {j["id"]: j for j in c.get("/api/plans").json()["items"]}
    server.kill()
    assert before[interrupted]["state"] == "running" and before[waiting]["state"] == "queued"

    server2 = live_server(data)
    with server2.client() as c:
        after = {j["id"]: j for j in c.get("/api/plans").json()["items"]}
        assert set(after) == {done, interrupted, waiting}  # nothing lost
        assert after[done]["state"] == "succeeded"
        assert c.get(f"/api/plans/{done}/result").content == done_result
        assert after[interrupted]["state"] == "failed"
        assert after[interrupted]["error"].startswith("interrupted")
        # The interrupted job's stream ends with exactly one end event.
        with c.stream("GET", f"/api/plans/{interrupted}/events") as resp:
            events = list(read_sse(resp))
        assert [e[1] for e in events].count("end") == 1 and events[-1][2]["state"] == "failed"
        assert [e[0] for e in events] == list(range(1, len(events) + 1))
        # The queued job survives the crash and runs after the restart.
        assert wait_state(c, waiting, "succeeded")["summary"]["n_landmarks"] == 15
        assert c.get(f"/api/plans/{interrupted}/result").status_code == 409
        # Exactly one result per succeeded job, no leftovers.
        results = sorted(p.name for p in (data / "results").iterdir())
        assert results == sorted([done, waiting])
        assert c.get(f"/api/structures/{sid}").status_code == 200


def test_api_token_required_when_configured(live_server):
    server = live_server(api_token="s3cret")
    with server.client() as c:
        assert c.get("/api/health").status_code == 200
        r = c.get("/api/plans")
        assert r.status_code == 401 and r.json()["detail"] == "missing or invalid API token"
        assert r.headers["www-authenticate"] == "Bearer"
        assert c.get("/api/plans", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/plans", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert c.get("/").status_code == 200  # landing page is public
        assert c.get("/config.json").json()["token_required"] is True


def test_same_bytes_uploaded_twice_are_two_structures_with_one_report(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        first = upload(c, sinusoid_stl, name="a.stl").json()
        second = upload(c, sinusoid_stl, name="b.stl").json()
        assert first["id"] != second["id"] and first["sha256"] == second["sha256"]
        assert second["filename"] == "b.stl" and second["report"]["name"] == "b.stl"
        strip = lambda r: {k: v for k, v in r.items() if k != "name"}  # noqa: E731
        assert strip(second["report"]) == strip(first["report"])
        # Deleting one keeps the other and its file.
        assert c.delete(f"/api/structures/{first['id']}").status_code == 204
        assert c.get(f"/api/structures/{second['id']}/file").content == sinusoid_stl.read_bytes()
