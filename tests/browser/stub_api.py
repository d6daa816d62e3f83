"""A tiny stand-in for the REST API (same routes and SSE payload as app/, synthetic
planner) so the viewer can be tested without the real job runner.

The synthetic plan: N UAVs orbit a cylinder (radius 2 m, height 6 m, 600 landmarks); a
landmark's coverage grows while a UAV is within 3 m of it; every 10 events each UAV
"accesses the cloud". Events go out every ``event_dt`` wall seconds.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
import uuid

import numpy as np

from app.wire import COVERAGE_KEY, encode_coverage

STRUCTURE_ID = "stub_cylinder"


def cylinder_problem(n_landmarks: int = 600, n_agents: int = 3):
    """(vertices, faces, q, m, starts) of the stub cylinder, deterministic."""
    import trimesh

    mesh = trimesh.creation.cylinder(radius=2.0, height=6.0, sections=48)
    mesh.apply_translation([100.0, -50.0, 3.0])  # away from the origin on purpose
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, n_landmarks)
    z = rng.uniform(0.2, 5.8, n_landmarks)
    m = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    q = np.array([100.0, -50.0, 0.0]) + np.stack([2 * m[:, 0], 2 * m[:, 1], z], axis=1)
    a0 = 2 * np.pi * np.arange(n_agents) / n_agents
    starts = np.array([100.0, -50.0, 1.0]) + np.stack([6 * np.cos(a0), 6 * np.sin(a0), np.zeros(n_agents)], 1)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), q, m, starts


def synthetic_events(n_agents: int, n_landmarks: int, steps: int = 60):
    """The progress payloads of one synthetic plan (coverage reaches 1 at the end)."""
    _, _, q, m, starts = cylinder_problem(n_landmarks, n_agents)
    cov = np.zeros(n_landmarks)
    centre = np.array([100.0, -50.0])
    for k in range(steps):
        t = 1.0 * (k + 1)
        ang = 2 * np.pi * np.arange(n_agents) / n_agents + 2 * np.pi * k / steps
        z = 0.5 + 5.0 * k / (steps - 1)
        p = np.stack([centre[0] + 3.5 * np.cos(ang), centre[1] + 3.5 * np.sin(ang), np.full(n_agents, z)], 1)
        n = np.stack([-np.cos(ang), -np.sin(ang), np.zeros(n_agents)], 1)
        d = np.linalg.norm(q[None] - p[:, None], axis=2).min(axis=0)
        cov = np.minimum(1.0, cov + np.where(d < 3.0, 0.5, 0.0))
        if k == steps - 1:
            cov[:] = 1.0
        ev = {
            "t": t,
            "coverage_fraction": float(np.mean(cov >= 1.0)),
            "E_true": float(np.sum(1 - cov)),
            "E_cloud": float(np.sum(1 - cov)) + 5.0 * (k < steps - 1),
            "agents": [
                {"id": i, "mode": "gradient" if k < steps - 1 else "done", "p": p[i].tolist(), "n": n[i].tolist()}
                for i in range(n_agents)
            ],
            "cloud_accesses": (
                [{"t": t, "agent": i, "reason": "trigger"} for i in range(n_agents)] if k % 10 == 5 else []
            ),
            # The compact snapshot the real API's event stream carries (app.jobs.progress).
            COVERAGE_KEY: encode_coverage(cov),
        }
        yield ev


def _landmark_count(scenario: dict) -> int:
    return int((scenario.get("landmarks") or {}).get("count") or 600)


def create_stub_app(
    *, event_dt: float = 0.05, steps: int = 60, drop_every: int | None = None, preview_s_per_landmark: float = 0.0
):
    """``drop_every``: close each event stream after that many events (tests resumption
    with Last-Event-ID). ``preview_s_per_landmark``: a preview's delay grows with its
    landmark count, as the real API's does (tests previews finishing out of order)."""
    from fastapi import FastAPI, Header, HTTPException
    from fastapi.responses import Response, StreamingResponse

    app = FastAPI()
    jobs: dict[str, dict] = {}
    lock = threading.Lock()

    def run(job_id: str) -> None:
        job = jobs[job_id]
        sc = job["scenario"]
        n = int((sc.get("agents") or {}).get("count") or 3)
        M = _landmark_count(sc)
        job["state"] = "running"
        for ev in synthetic_events(n, M, steps):
            if job["cancel"]:
                break
            with lock:
                job["events"].append(ev)
            time.sleep(event_dt)
        job["state"] = "cancelled" if job["cancel"] else "succeeded"
        last = job["events"][-1]
        job["result"] = {
            "planner": sc["planner"],
            "completed": not job["cancel"],
            "t_complete": last["t"],
            "n_landmarks": M,
            "coverage_fraction": last["coverage_fraction"],
            "agents": [{"id": i, "cloud_accesses": 6, "path_length_m": 42.0} for i in range(n)],
        }

    @app.get("/api/health")
    def health():
        return {"status": "ok"}

    @app.get("/api/schema")
    def schema():
        from app.routers.schema import get_schema

        return get_schema().model_dump()

    def landmark_set(sc: dict) -> dict:
        from app.wire import LandmarkSet

        n = int((sc.get("agents") or {}).get("count") or 3)
        M = _landmark_count(sc)
        _, _, q, m, starts = cylinder_problem(M, n)
        return LandmarkSet.from_arrays(q, m, starts).model_dump()

    @app.post("/api/scenarios/preview")
    def preview(body: dict):
        M = _landmark_count(body)
        time.sleep(preview_s_per_landmark * M)
        return landmark_set(body)

    @app.get("/api/structures/{sid}/geometry")
    def geometry(sid: str, scale: float = 1.0):
        from app.wire import StructureGeometry, encode_f32, encode_i32, structure_warnings

        if sid != STRUCTURE_ID:
            raise HTTPException(404, f"structure {sid!r} not found")
        v, f, _, _, _ = cylinder_problem()
        v = v * scale
        bounds = [v.min(axis=0).tolist(), v.max(axis=0).tolist()]
        return StructureGeometry(
            kind="mesh",
            bounds=bounds,
            vertices_f32=encode_f32(v),
            faces_i32=encode_i32(f),
            warnings=structure_warnings(bounds),
        ).model_dump()

    @app.get("/api/structures")
    def structures():
        return [{"id": STRUCTURE_ID, "name": STRUCTURE_ID, "builtin": True}]

    @app.post("/api/structures", status_code=201)
    def upload():
        raise HTTPException(415, "stub: uploads not supported")

    @app.post("/api/plans", status_code=202)
    def create(body: dict):
        job_id = uuid.uuid4().hex
        jobs[job_id] = {"id": job_id, "scenario": body, "state": "queued", "events": [], "cancel": False}
        threading.Thread(target=run, args=(job_id,), daemon=True).start()
        return {"id": job_id}

    @app.get("/api/plans")
    def plans():
        return [
            {"id": j["id"], "state": j["state"], "planner": j["scenario"].get("planner")}
            for j in reversed(list(jobs.values()))
        ]

    def get_job(job_id):
        if job_id not in jobs:
            raise HTTPException(404, f"unknown plan {job_id}")
        return jobs[job_id]

    @app.get("/api/plans/{job_id}")
    def plan(job_id: str):
        j = get_job(job_id)
        return {"id": j["id"], "state": j["state"], "scenario": j["scenario"]}

    @app.get("/api/plans/{job_id}/scenario")
    def scenario(job_id: str):
        return get_job(job_id)["scenario"]

    @app.get("/api/plans/{job_id}/landmarks")
    def landmarks(job_id: str):
        return landmark_set(get_job(job_id)["scenario"])

    @app.get("/api/plans/{job_id}/result")
    def result(job_id: str):
        j = get_job(job_id)
        if j.get("result") is None:
            raise HTTPException(409, "not finished")
        return j["result"]

    @app.post("/api/plans/{job_id}/cancel")
    def cancel(job_id: str):
        get_job(job_id)["cancel"] = True
        return {"id": job_id, "state": "cancelling"}

    @app.get("/api/plans/{job_id}/export/{fmt}")
    def export(job_id: str, fmt: str, home: str | None = None):
        j = get_job(job_id)
        if fmt != "json":
            return Response(
                f"{fmt} of {job_id}".encode(),
                media_type="application/octet-stream",
                headers={"content-disposition": f'attachment; filename="plan.{fmt}"'},
            )
        evs = j["events"]
        n = len(evs[0]["agents"])
        doc = {
            "uavs": [
                {
                    "id": i,
                    "waypoints": [
                        {
                            "x": e["agents"][i]["p"][0],
                            "y": e["agents"][i]["p"][1],
                            "z": e["agents"][i]["p"][2],
                            "action": "photo" if k % 5 == 0 else "",
                        }
                        for k, e in enumerate(evs)
                    ],
                }
                for i in range(n)
            ]
        }
        return Response(json.dumps(doc), media_type="application/json")

    @app.get("/api/plans/{job_id}/events")
    async def events(job_id: str, last_event_id: str | None = Header(None)):
        j = get_job(job_id)

        async def gen():
            k = 0 if last_event_id is None else int(last_event_id) + 1
            sent = 0
            yield ": hello\n\n"
            while True:
                with lock:
                    batch = j["events"][k:]
                for ev in batch:
                    yield f"id: {k}\nevent: progress\ndata: {json.dumps(ev)}\n\n"
                    k += 1
                    sent += 1
                    if drop_every and sent >= drop_every:
                        return
                if j["state"] in ("succeeded", "cancelled", "failed") and k >= len(j["events"]):
                    yield f"id: {k}\nevent: end\ndata: {json.dumps({'state': j['state']})}\n\n"
                    return
                await asyncio.sleep(0.02)

        return StreamingResponse(gen(), media_type="text/event-stream")

    return app


class ServerThread:
    """uvicorn on a free loopback port in a thread (``.url``; ``stop()``)."""

    def __init__(self, app):
        import socket

        import uvicorn

        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        sock.close()
        self.url = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.02)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
