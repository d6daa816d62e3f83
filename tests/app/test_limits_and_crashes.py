"""Resource limits per parse and per plan, and crashes (issue 8): a job or an upload that
exceeds its memory, CPU-time or wall-clock budget fails with that reason; a SIGKILLed
worker fails only its job and is replaced; the server binds to loopback by default."""

from __future__ import annotations

import asyncio
import os
import signal
import sqlite3
import sys
import time

import pytest
import trimesh

from app.parse_worker import parse_structure
from app.settings import Settings
from tests.app.conftest import (
    long_scenario,
    read_sse,
    small_scenario,
    submit_long_and_small,
    upload,
    wait_progress,
    wait_state,
)


@pytest.fixture(scope="module")
def big_ply(tmp_path_factory):
    """A 327 680-face sphere (6 MB binary PLY): fine to parse with room, too big for 16 MB."""
    path = tmp_path_factory.mktemp("big") / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=7).export(path)
    return path


def test_plan_memory_and_cpu_limits_fail_the_job_with_the_reason(live_server, sinusoid_stl, big_ply):
    server = live_server(job_memory_mb="48", job_cpu_s="3", parse_memory_mb="16")
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        small = c.post("/api/plans", json=small_scenario(sid)).json()["id"]
        hog = c.post("/api/plans", json=small_scenario(sid, landmarks=150_000)).json()["id"]
        spin = c.post("/api/plans", json=long_scenario(sid)).json()["id"]
        after = c.post("/api/plans", json=small_scenario(sid)).json()["id"]
        assert wait_state(c, small, ("succeeded", "failed"))["state"] == "succeeded"
        job = wait_state(c, hog, ("succeeded", "failed"))
        assert job["state"] == "failed" and job["error"].startswith("exceeded the memory limit of 48 MB"), job
        job = wait_state(c, spin, ("succeeded", "failed"), timeout=60)
        assert job["state"] == "failed" and job["error"] == "exceeded the CPU-time limit of 3 s", job
        # The budgets are per job: the same worker plans the next job normally.
        assert wait_state(c, after, ("succeeded", "failed"))["state"] == "succeeded"
        assert sorted(p.name for p in (server.data_dir / "results").iterdir()) == sorted([small, after])

        # A parse that exceeds its memory budget fails only that upload (422) ...
        r = upload(c, big_ply)
        assert r.status_code == 422 and "MB allowed for parsing" in r.json()["detail"], r.text
        # ... and the server keeps serving.
        assert c.get("/api/health").json()["status"] == "ok"
        assert upload(c, sinusoid_stl).status_code == 201


def test_plan_wall_clock_limit(live_server, sinusoid_stl):
    server = live_server(job_timeout_s="2", cancel_grace_s="2")
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        plan = c.post("/api/plans", json=long_scenario(sid)).json()["id"]
        with c.stream("GET", f"/api/plans/{plan}/events", timeout=60) as resp:
            events = list(read_sse(resp))
        end = events[-1]
        assert end[1] == "end" and end[2]["state"] == "failed"
        assert end[2]["error"] == "exceeded the time limit of 2 s"
        assert not (server.data_dir / "results" / plan).exists()


def _worker_pid(data_dir, plan_id) -> int:
    with sqlite3.connect(f"file:{data_dir / 'jobs.sqlite3'}?mode=ro", uri=True) as db:
        return db.execute("SELECT worker_pid FROM jobs WHERE id = ?", (plan_id,)).fetchone()[0]


def test_sigkill_of_a_worker_fails_only_its_job(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        _, victim, queued = submit_long_and_small(c, sinusoid_stl)
        wait_progress(c, victim)
        pid = _worker_pid(server.data_dir, victim)
        os.kill(pid, signal.SIGKILL)
        job = wait_state(c, victim, ("failed", "succeeded", "cancelled"), timeout=30)
        assert job["state"] == "failed" and job["error"] == "the planning worker process died (signal 9)", job
        # A fresh worker takes the queued job; the API never stopped serving.
        assert wait_state(c, queued, "succeeded")["summary"]["n_landmarks"] == 20
        assert _worker_pid(server.data_dir, queued) != pid
        health = c.get("/api/health").json()
        assert health["status"] == "ok" and health["workers"] == 1
        with c.stream("GET", f"/api/plans/{victim}/events") as resp:
            kinds = [k for _, k, _ in read_sse(resp)]
        assert kinds.count("end") == 1 and kinds[-1] == "end"
        assert sorted(p.name for p in (server.data_dir / "results").iterdir()) == [queued]  # nothing half-written


def test_parser_crash_timeout_and_cpu_are_reported_not_raised(tmp_path, big_ply):
    """The child-process parser: a segfaulting parser, a slow one, one over its CPU budget."""
    crash = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    out = asyncio.run(parse_structure(big_ply, timeout_s=30, memory_mb=512, cpu_s=10, command=crash))
    assert not out.ok and "crashed on this file (SIGSEGV)" in out.error
    t0 = time.monotonic()
    out = asyncio.run(parse_structure(big_ply, timeout_s=0.3, memory_mb=2048, cpu_s=60))
    assert not out.ok and out.error.startswith("parsing the structure took longer than 0.3 s")
    assert time.monotonic() - t0 < 10
    spin = [sys.executable, "-c", "import resource; resource.setrlimit(resource.RLIMIT_CPU, (1, 2))\nwhile True: pass"]
    out = asyncio.run(parse_structure(big_ply, timeout_s=30, memory_mb=512, cpu_s=1, command=spin))
    assert not out.ok and "exceeded its limits" in out.error


def test_loopback_is_the_default_bind_address(monkeypatch):
    monkeypatch.delenv("INSPECTION_PLANNER_HOST", raising=False)
    assert Settings().host == "127.0.0.1"
    from app.cli import build_parser

    args = build_parser().parse_args(["serve"])
    assert args.host is None  # serve() then takes Settings().host
