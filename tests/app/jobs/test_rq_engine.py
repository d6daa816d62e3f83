"""Plan jobs through the API on the RQ task engine: two real ``rq worker`` processes, a real
redis-server, the API under uvicorn."""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import redis

from app.jobs.pool import WorkerPool
from app.jobs.store import JobStore
from app.main import _worker_pool
from app.settings import Settings
from app.jobs.rq_engine import RqDispatcher, runs_of
from tests.app.conftest import ROOT, read_sse, small_scenario, upload, wait_state
from tests.support.live_server import submit_long_and_small


@pytest.fixture
def rq_workers(redis_url, tmp_path):
    """Start ``rq worker`` processes on a fresh queue: ``rq_workers(n) -> queue name``."""
    procs = []
    queue = f"plans-{uuid.uuid4().hex[:6]}"

    def start(n: int) -> str:
        start.procs = procs
        exe = Path(sys.executable).parent / "rq"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        for i in range(n):
            log = open(tmp_path / f"rq-{i}.log", "wb")
            procs.append(
                subprocess.Popen(
                    [str(exe), "worker", "--url", redis_url, "--name", f"{queue}-w{i}", queue],
                    cwd=ROOT,
                    env=env,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )
        return queue

    yield start
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()


def test_default_engine_is_embedded_and_rq_needs_a_url(tmp_path):
    store = JobStore(tmp_path / "jobs.sqlite3")
    assert Settings().task_engine == "embedded"
    assert isinstance(_worker_pool(Settings(data_dir=tmp_path), store), WorkerPool)
    with pytest.raises(ValueError, match="redis_url"):
        RqDispatcher(Settings(data_dir=tmp_path, task_engine="rq"), store)


def test_plan_jobs_run_on_two_rq_workers_exactly_once(live_server, rq_workers, redis_url, sinusoid_stl):
    queue = rq_workers(2)
    server = live_server(task_engine="rq", redis_url=redis_url, rq_queue=queue, workers="2")
    r = redis.Redis.from_url(redis_url)
    with server.client() as c:
        assert c.get("/api/health").json()["workers"] == 2
        sid = upload(c, sinusoid_stl).json()["id"]
        ids = [c.post("/api/plans", json=small_scenario(sid, landmarks=12 + i)).json()["id"] for i in range(4)]
        jobs = [wait_state(c, pid, {"succeeded", "failed", "cancelled"}, timeout=180) for pid in ids]
        assert [j["state"] for j in jobs] == ["succeeded"] * 4, [j.get("error") for j in jobs]
        workers_used = set()
        for i, pid in enumerate(ids):
            runs, workers = runs_of(r, pid)
            assert runs == 1 and len(workers) == 1
            workers_used.update(workers)
            result = c.get(f"/api/plans/{pid}/result")  # each job's own result, once
            assert result.status_code == 200 and result.json()["n_landmarks"] == 12 + i
        assert workers_used == {f"{queue}-w0", f"{queue}-w1"}
        # The event log went through Redis: progress events, then one end event.
        with c.stream("GET", f"/api/plans/{ids[0]}/events") as resp:
            events = list(read_sse(resp))
        kinds = [e[1] for e in events]
        assert "progress" in kinds and kinds[-1] == "end" and kinds.count("end") == 1
        assert events[-1][2]["state"] == "succeeded"
        # The whole result folder came back from the worker: its trajectory files are served.
        files = c.get(f"/api/plans/{ids[0]}/result").json()["trajectory_files"]
        assert files
        for entry in files:
            for name in (entry["csv"], entry["npz"]):
                got = c.get(f"/api/plans/{ids[0]}/files/{name}")
                assert got.status_code == 200 and len(got.content) > 0


def test_cancel_reaches_the_rq_worker(live_server, rq_workers, redis_url, sinusoid_stl):
    queue = rq_workers(1)
    server = live_server(task_engine="rq", redis_url=redis_url, rq_queue=queue, workers="1")
    r = redis.Redis.from_url(redis_url)
    with server.client() as c:
        _, pid, queued = submit_long_and_small(c, sinusoid_stl)
        wait_state(c, pid, "running", timeout=60)
        assert c.post(f"/api/plans/{pid}/cancel").status_code < 300
        job = wait_state(c, pid, {"cancelled", "failed", "succeeded"}, timeout=60)
        assert job["state"] == "cancelled"
        # The worker is free again and runs the next job.
        assert wait_state(c, queued, {"succeeded", "failed"}, timeout=120)["state"] == "succeeded"
        assert runs_of(r, pid)[0] == 1 and runs_of(r, queued)[0] == 1


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_job_whose_work_horse_dies_fails_once_and_the_worker_goes_on(
    live_server, rq_workers, redis_url, sinusoid_stl
):
    import signal
    import time

    queue = rq_workers(1)
    worker = rq_workers.procs[0]
    server = live_server(task_engine="rq", redis_url=redis_url, rq_queue=queue, workers="1")
    r = redis.Redis.from_url(redis_url)
    with server.client() as c:
        _, pid, nxt = submit_long_and_small(c, sinusoid_stl)
        wait_state(c, pid, "running", timeout=60)
        deadline = time.monotonic() + 30
        while runs_of(r, pid)[0] == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        horses = _children(worker.pid)
        assert horses, "no work horse found"
        for h in horses:
            os.kill(h, signal.SIGKILL)
        job = wait_state(c, pid, {"failed", "succeeded", "cancelled"}, timeout=60)
        assert job["state"] == "failed" and "worker failed" in job["error"]
        assert runs_of(r, pid)[0] == 1  # not retried behind the user's back
        assert wait_state(c, nxt, {"succeeded", "failed"}, timeout=120)["state"] == "succeeded"


def test_docker_compose_file_is_consistent():
    """docker-compose.yml (no docker compose here: parsed with PyYAML, merge keys resolved):
    the services exist, build the Dockerfile, their commands parse with the real CLI, and
    every INSPECTION_PLANNER_* variable is a Settings field with a valid value."""
    import yaml

    from app.cli import build_parser

    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert {"api", "viewer", "worker", "redis"} <= set(services)
    assert services["worker"]["deploy"]["replicas"] >= 2
    parser = build_parser()
    for name, svc in services.items():
        if name == "redis":
            continue
        assert svc["build"]["dockerfile"] == "Dockerfile" and (ROOT / svc["build"]["dockerfile"]).is_file()
        assert "data:/data" in svc["volumes"]
        env = {
            k[len("INSPECTION_PLANNER_") :].lower(): v
            for k, v in svc["environment"].items()
            if k.startswith("INSPECTION_PLANNER_")
        }
        Settings(**env)  # raises on an unknown or invalid value (extra fields are ignored, so:)
        assert set(env) <= set(Settings.model_fields), set(env) - set(Settings.model_fields)
        cmd = svc["command"]
        if cmd[0].endswith("/inspection-planner"):
            args = parser.parse_args(cmd[1:])
            if args.command in ("agent", "observe"):
                assert (ROOT / args.scenario).is_file()
                assert args.repository.startswith("redis://redis:6379/")
        elif cmd[0].endswith("/rq"):
            assert cmd[1] == "worker" and cmd[-1] == svc["environment"]["INSPECTION_PLANNER_RQ_QUEUE"]
            assert cmd[cmd.index("--url") + 1] == svc["environment"]["INSPECTION_PLANNER_REDIS_URL"]
        else:
            compile(cmd[-1], "viewer", "exec")
    api_env = services["api"]["environment"]
    assert int(api_env["INSPECTION_PLANNER_WORKERS"]) == services["worker"]["deploy"]["replicas"]
    assert api_env["INSPECTION_PLANNER_TASK_ENGINE"] == "rq"
    # Operations: every service has a health check and waits on a healthy dependency; Redis
    # keeps an append-only file on a volume; ports are published on loopback by default.
    for name, svc in services.items():
        assert svc["healthcheck"]["test"], name
        for dep, cond in (svc.get("depends_on") or {}).items():
            assert cond["condition"] == "service_healthy", (name, dep)
    redis_cmd = services["redis"]["command"]
    assert redis_cmd[redis_cmd.index("--appendonly") + 1] == "yes"
    assert any(v.endswith(":/data") for v in services["redis"]["volumes"])
    for name in ("api", "viewer"):
        for port in services[name]["ports"]:
            assert port.startswith("${PUBLISH_HOST:-127.0.0.1}:"), (name, port)
    worker_cmd = services["worker"]["command"]
    assert worker_cmd[worker_cmd.index("--worker-class") + 1] == "app.jobs.rq_engine.PlanWorker"
