"""The API's relay of a distributed inspection: an agent ran against a real redis-server,
the ``observe --publish`` CLI republished its progress, the API streams it as SSE."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from planner.distributed.agent import AgentOptions, load_problem, mission_scenario, open_mission, run_agent
from planner.scenario import load_scenario
from app.viewer.stream import parse_sse
from tests.app.conftest import ROOT
from tests.planner.distributed.agent_fixtures import write_scenario


def test_missions_need_redis(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, viewer=False), start_workers=False)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        r = c.get("/api/missions/demo")
        assert r.status_code == 409 and "REDIS_URL" in r.json()["detail"]


def _observed_mission(tmp_path, redis_url):
    """One agent flies the mission against the real Redis repository, then ``observe
    --publish`` republishes its progress. Returns (mission id, agent report, problem)."""
    path = write_scenario(tmp_path, n_agents=1)
    problem, config, model, floor = load_problem(path)
    mission = f"m-{uuid.uuid4().hex[:8]}"
    repo = open_mission(
        redis_url,
        mission,
        problem.q,
        problem.m,
        config.C_star,
        n_agents=1,
        dt=config.dt,
        scenario=mission_scenario(problem),
    )
    report = run_agent(problem, config, model, repo, 0, AgentOptions(speedup=math.inf), floor=floor)
    assert report.state == "done"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "planner.cli",
            "observe",
            str(path),
            "--repository",
            redis_url,
            "--mission",
            mission,
            "--publish",
            "--timeout",
            "60",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 0, proc.stderr
    assert "completed" in proc.stdout and "invariant held" in proc.stdout
    return mission, report, problem


def test_observed_mission_is_streamed_like_a_plan(tmp_path, redis_url, live_server):
    mission, report, problem = _observed_mission(tmp_path, redis_url)

    server = live_server(redis_url=redis_url)
    with server.client() as c:
        assert c.get("/api/missions/nope").status_code == 404
        status = c.get(f"/api/missions/{mission}").json()
        assert status["completed"] and status["agents"]["0"]["state"] == "done"
        assert status["cloud_accesses"] == len(report.accesses)
        # The scenario is there for a viewer to rebuild the scene (absolute structure path).
        again = load_scenario(status["scenario"])
        assert Path(again.structure.path).is_file() and again.landmarks == problem.scenario.landmarks
        with c.stream("GET", f"/api/missions/{mission}/events") as resp:
            assert resp.headers["content-type"].startswith("text/event-stream")
            events = [(e.id, e.event, e.data) for e in parse_sse(resp.iter_lines())]
        kinds = [k for _, k, _ in events]
        assert kinds[-1] == "end" and kinds.count("end") == 1 and "progress" in kinds
        assert events[-1][2]["state"] == "succeeded" and events[-1][2]["summary"]["invariant_holds"]
        progress = [d for _, k, d in events if k == "progress"]
        assert {"t", "coverage_fraction", "E_true", "E_cloud", "agents", "cloud_accesses"} <= set(progress[0])
        assert progress[-1]["coverage_fraction"] == 1.0
        assert sum(len(p["cloud_accesses"]) for p in progress) == len(report.accesses)
        # Resuming after the first event replays the rest only.
        with c.stream("GET", f"/api/missions/{mission}/events", headers={"Last-Event-ID": events[0][0]}) as resp:
            rest = [(e.id, e.event, e.data) for e in parse_sse(resp.iter_lines())]
        assert [e[0] for e in rest] == [e[0] for e in events[1:]]
        assert c.get(f"/api/missions/{mission}/events", headers={"Last-Event-ID": "x"}).status_code == 400


def test_viewer_shows_a_distributed_mission_like_a_plan(tmp_path, redis_url, live_server):
    import numpy as np

    from app.viewer.app import InspectionViewer

    mission, report, problem = _observed_mission(tmp_path, redis_url)
    server = live_server(redis_url=redis_url)
    from tests.app.viewer.fake_browser import FakeBrowser

    viewer = InspectionViewer(server.url, port=0, render_hz=30).start()
    browser = FakeBrowser(viewer.port)
    try:
        deadline = time.monotonic() + 60
        while not any(s.ready for s in viewer.session_list()) and time.monotonic() < deadline:
            time.sleep(0.05)
        session = viewer.session_list()[0]
        session.mission_txt.value = mission
        session.follow_mission_from_gui()
        while not (session.state.plan_id == mission and session.state.finished) and time.monotonic() < deadline:
            time.sleep(0.05)
        st = session.state
        assert st.plan_id == mission and st.status == "succeeded"
        assert st.n_agents == 1 and len(st.q) == len(problem.q)
        session.tick(time.monotonic(), 0.0)
        colours = session.view.sent["colors"]
        green = np.all(colours == [30, 170, 70], axis=1)  # the viewer's "done" colour
        assert green.mean() > 0.99  # every landmark done, as the observer reconstructed it
    finally:
        browser.close()
        viewer.stop()
