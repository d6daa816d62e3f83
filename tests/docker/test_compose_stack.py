"""The Docker image and docker-compose.yml, built and run for real.

From a clean clone of this repository: scripts/docker-build.sh builds the image (on
python:3.11-slim-bookworm, or where Docker Hub is out of reach on a Debian base made by
debootstrap and cached as a local image; pip reaches the package index through the
machine's configuration, passed as build secrets), then Debian's docker-compose brings up
Redis, the API, the viewer and two RQ workers. A plan submitted to the containerised API
succeeds and its result survives ``docker-compose restart``; the image holds no host venv,
no browser, no dev extras, and runs as a non-root user.

Skipped, with the reason, only where no Docker engine can start (scripts/docker-engine.sh).
Layers and the base image are cached between runs (fixed tags), so a re-run with unchanged
dependencies takes a couple of minutes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
import uuid
from pathlib import Path

import httpx
import pytest

from tests.support.live_server import small_scenario
from tests.support.redis_server import free_port

ROOT = Path(__file__).resolve().parents[2]
APP_IMAGE = "inspection-planner:test"
REDIS_IMAGE = "inspection-planner-redis:test"

pytestmark = [pytest.mark.docker, pytest.mark.timeout(900)]


def _run(cmd, *, cwd=None, env=None, timeout=600, check=True) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(map(str, cmd))} -> {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
        )
    return proc


@pytest.fixture(scope="module")
def engine():
    """Start a Docker engine (scripts/docker-engine.sh) or skip saying why not."""
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "docker-engine.sh")], capture_output=True, text=True)
    if proc.returncode == 3:
        pytest.skip(f"no Docker engine can run here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stderr
    if not (shutil.which("docker-compose") or _run(["docker", "compose", "version"], check=False).returncode == 0):
        pytest.skip("no docker compose here (Debian's docker-compose package is not installed)")
    return proc.stdout.split()[0]


@pytest.fixture(scope="module")
def clean_clone(tmp_path_factory):
    """The committed tree, as a fresh clone sees it (the working tree if this is no git checkout)."""
    if not (ROOT / ".git").exists():
        return ROOT
    dest = tmp_path_factory.mktemp("clone") / "repo"
    _run(["git", "clone", "-q", "--no-hardlinks", str(ROOT), str(dest)])
    return dest


@pytest.fixture(scope="module")
def images(engine, clean_clone):
    t0 = time.monotonic()
    env = {**os.environ, "REDIS_IMAGE": REDIS_IMAGE}
    proc = _run(["bash", "scripts/docker-build.sh", APP_IMAGE], cwd=clean_clone, env=env, timeout=1500, check=False)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    print(f"images built in {time.monotonic() - t0:.0f} s")
    return APP_IMAGE


def _compose(clone: Path, project: str, env: dict, *args, timeout=300, check=True):
    if shutil.which("docker-compose"):
        cmd = ["docker-compose"]
    else:
        cmd = ["docker", "compose"]
    cmd += ["-p", project, "-f", str(clone / "docker-compose.yml"), *args]
    return _run(cmd, cwd=clone, env=env, timeout=timeout, check=check)


def _wait_healthy(url: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            health = httpx.get(f"{url}/api/health", timeout=3).json()
            if health.get("status") == "ok":
                return health
            last = health
        except (httpx.HTTPError, ValueError) as exc:
            last = exc
        time.sleep(1.0)
    raise AssertionError(f"API at {url} not healthy after {timeout:.0f} s: {last}")


def _wait_plan(client: httpx.Client, plan_id: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/plans/{plan_id}").json()
        if job["state"] in ("succeeded", "failed", "cancelled"):
            return job
        time.sleep(0.5)
    raise AssertionError(f"plan {plan_id} still {job['state']}: {job}")


def test_the_image_holds_runtime_dependencies_only_and_runs_as_non_root(images):
    script = (
        "import importlib.util as u, os, shutil, sys, json;"
        "print(json.dumps({'uid': os.getuid(), 'prefix': sys.prefix,"
        "'dev': [m for m in ('pytest', 'playwright', 'hypothesis', 'schemathesis', 'ruff', 'mypy',"
        " 'pymavlink', 'mavsdk', 'embreex') if u.find_spec(m)],"
        "'runtime': [m for m in ('fastapi', 'uvicorn', 'viser', 'redis', 'rq', 'open3d', 'numba', 'planner', 'app')"
        " if u.find_spec(m) is None],"
        "'binaries': [b for b in ('chromium', 'chromium-browser', 'google-chrome', 'redis-server') if shutil.which(b)],"
        "'venvs': [p for p in ('/opt/inspection-planner/.venv', '/opt/inspection-planner/venv') if os.path.exists(p)]}))"
    )
    out = _run(["docker", "run", "--rm", images, "python", "-c", script], timeout=120).stdout
    facts = json.loads(out.strip().splitlines()[-1])
    assert facts["uid"] != 0
    assert facts["prefix"] == "/opt/venv"
    assert facts["dev"] == [] and facts["runtime"] == [] and facts["binaries"] == [] and facts["venvs"] == []
    # The CLI answers (the image's entry point works), and the health check is declared.
    _run(["docker", "run", "--rm", images, "inspection-planner", "--help"], timeout=120)
    inspect = json.loads(_run(["docker", "image", "inspect", images]).stdout)[0]["Config"]
    assert inspect["Healthcheck"]["Test"] and inspect["User"] not in ("", "root", "0")


def test_compose_runs_a_plan_whose_result_survives_a_restart(images, clean_clone, tmp_path):
    project = f"ipt{uuid.uuid4().hex[:6]}"
    api_port, viewer_port = free_port(), free_port()
    env = {
        **os.environ,
        "APP_IMAGE": images,
        "REDIS_IMAGE": REDIS_IMAGE,
        "API_PORT": str(api_port),
        "VIEWER_PORT": str(viewer_port),
    }
    env.pop("INSPECTION_PLANNER_API_TOKEN", None)
    env.pop("PUBLISH_HOST", None)
    url = f"http://127.0.0.1:{api_port}"
    t0 = time.monotonic()
    try:
        _compose(clean_clone, project, env, "up", "-d", "--no-build", "--scale", "worker=2", timeout=300)
        health = _wait_healthy(url, 240)
        assert health["workers"] == 2
        t_up = time.monotonic() - t0
        # Every service running and (once started) healthy: redis, api, viewer, 2 workers.
        deadline = time.monotonic() + 120
        while True:
            ps = _run(
                [
                    "docker",
                    "ps",
                    "--filter",
                    f"label=com.docker.compose.project={project}",
                    "--format",
                    '{{.Label "com.docker.compose.service"}} {{.Status}}',
                ]
            ).stdout.split("\n")
            rows = [r for r in ps if r.strip()]
            services = sorted(r.split()[0] for r in rows)
            if services == ["api", "redis", "viewer", "worker", "worker"] and all("(healthy)" in r for r in rows):
                break
            assert time.monotonic() < deadline, rows
            time.sleep(2)
        # Ports only on loopback without a token.
        ports = _run(
            ["docker", "ps", "--filter", f"label=com.docker.compose.project={project}", "--format", "{{.Ports}}"]
        ).stdout
        assert f"127.0.0.1:{api_port}->8000" in ports and f"127.0.0.1:{viewer_port}->8080" in ports
        assert "0.0.0.0:" not in ports, ports
        with httpx.Client(base_url=url, timeout=30) as c:
            structures = c.get("/api/structures").json()
            items = structures["items"] if isinstance(structures, dict) else structures
            sid = next(s["id"] for s in items if "sinusoid" in s["id"] or "sinusoid" in str(s.get("name", "")))
            plan = c.post("/api/plans", json=small_scenario(sid, landmarks=12))
            assert plan.status_code == 202, plan.text
            pid = plan.json()["id"]
            job = _wait_plan(c, pid, 240)
            assert job["state"] == "succeeded", job
            result = c.get(f"/api/plans/{pid}/result").json()
            assert result["n_landmarks"] == 12
        # The whole stack restarts; the result is still there (data and Redis volumes).
        _compose(clean_clone, project, env, "restart", timeout=300)
        _wait_healthy(url, 240)
        with httpx.Client(base_url=url, timeout=30) as c:
            assert c.get(f"/api/plans/{pid}").json()["state"] == "succeeded"
            assert c.get(f"/api/plans/{pid}/result").json() == result
            # ...and the workers came back: another plan runs.
            again = c.post("/api/plans", json=small_scenario(sid, landmarks=10)).json()["id"]
            assert _wait_plan(c, again, 240)["state"] == "succeeded"
        print(f"compose: up and healthy in {t_up:.0f} s, whole test {time.monotonic() - t0:.0f} s")
    finally:
        logs = _compose(clean_clone, project, env, "logs", "--no-color", "--tail", "50", check=False, timeout=60)
        (tmp_path / "compose.log").write_text(logs.stdout + logs.stderr)
        _compose(clean_clone, project, env, "down", "-v", "--remove-orphans", check=False, timeout=180)
