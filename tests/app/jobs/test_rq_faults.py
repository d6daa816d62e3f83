"""RQ task engine faults, with a real redis-server, real ``rq worker`` processes
(app.jobs.rq_engine.PlanWorker) and the API under uvicorn: a whole worker SIGKILLed mid-job,
a Redis restart without persistence, and the API saying why a job is still queued."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from tests.app.conftest import ROOT, small_scenario, upload, wait_state
from tests.support.live_server import submit_long_and_small
from tests.support.redis_faults import restartable_redis


@pytest.fixture
def plan_workers(tmp_path):
    """``start(url, queue, name) -> Popen``: a PlanWorker in its own process group (so the
    whole worker, work horse included, can be killed at once); all stopped at the end."""
    procs = []

    def start(url: str, queue: str, name: str) -> subprocess.Popen:
        exe = Path(sys.executable).parent / "rq"
        cmd = [str(exe), "worker", "--worker-class", "app.jobs.rq_engine.PlanWorker", "--worker-ttl", "30"]
        cmd += ["--url", url, "--name", name, queue]
        log = open(tmp_path / f"{name}.log", "wb")
        proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        procs.append(proc)
        return proc

    yield start
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


def _descendants(pid: int) -> list[int]:
    """Every process under ``pid`` (rq's work horse makes its own session: killpg misses it)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parents[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += kids
        todo += kids
    return out


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, what
        time.sleep(0.2)


def test_a_sigkilled_worker_fails_its_job_with_a_reason_within_60_s(live_server, plan_workers, redis_url, sinusoid_stl):
    queue = f"plans-{uuid.uuid4().hex[:6]}"
    worker = plan_workers(redis_url, queue, f"{queue}-w0")
    server = live_server(task_engine="rq", redis_url=redis_url, rq_queue=queue, workers="1")
    with server.client() as c:
        _wait(lambda: c.get("/api/health").json()["workers"] == 1, 60, "the worker never registered")
        _, pid, nxt = submit_long_and_small(c, sinusoid_stl)
        wait_state(c, pid, "running", timeout=60)
        time.sleep(1.0)  # inside the planner
        tree = [worker.pid, *_descendants(worker.pid)]
        assert len(tree) >= 2, "no work horse found"
        for p in tree:  # the whole worker at once: rq's parent, its work horse, the planner
            os.kill(p, signal.SIGKILL)
        killed = time.monotonic()
        job = wait_state(c, pid, {"failed", "succeeded", "cancelled"}, timeout=90)
        took = time.monotonic() - killed
        assert job["state"] == "failed", job
        assert "stopped answering" in job["error"] and f"{queue}-w0" in job["error"], job["error"]
        assert took <= 60, took
        # The next job waits for a worker, and the API says why.
        status = c.get(f"/api/plans/{nxt}").json()
        assert status["state"] == "queued"
        _wait(
            lambda: "no RQ worker registered" in (c.get(f"/api/plans/{nxt}").json()["queued_reason"] or ""),
            120,
            "the dead worker stayed registered",
        )
        plan_workers(redis_url, queue, f"{queue}-w1")
        assert wait_state(c, nxt, {"succeeded", "failed"}, timeout=120)["state"] == "succeeded"
    print(f"killed worker's job failed after {took:.1f} s: {job['error']}")


def test_after_a_redis_restart_without_persistence_queued_jobs_run(live_server, plan_workers, sinusoid_stl):
    with restartable_redis(persistence=False) as redis_server:
        queue = f"plans-{uuid.uuid4().hex[:6]}"
        plan_workers(redis_server.url, queue, f"{queue}-w0")
        server = live_server(task_engine="rq", redis_url=redis_server.url, rq_queue=queue, workers="1")
        with server.client() as c:
            sid = upload(c, sinusoid_stl).json()["id"]
            first = c.post("/api/plans", json=small_scenario(sid)).json()["id"]
            assert wait_state(c, first, {"succeeded", "failed"}, timeout=120)["state"] == "succeeded"
            # Redis restarts with nothing: the registration, RQ's queues, every key are gone.
            redis_server.stop()
            time.sleep(1.0)
            redis_server.start()
            second = c.post("/api/plans", json=small_scenario(sid)).json()["id"]
            # The worker registers itself again and the job queued meanwhile runs.
            job = wait_state(c, second, {"succeeded", "failed"}, timeout=120)
            assert job["state"] == "succeeded", job
            assert c.get("/api/health").json()["workers"] == 1
