"""A real server for tests and benchmarks: the web app under uvicorn in a subprocess on a
loopback port (:class:`LiveServer`), a small structure, a small fast scenario, and a
server-sent-events reader."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

__all__ = [
    "ROOT",
    "LiveServer",
    "free_port",
    "sinusoid_mesh_bytes",
    "small_scenario",
    "long_scenario",
    "read_sse",
    "wait_state",
    "wait_progress",
    "upload",
    "submit_long_and_small",
]

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    """``python -m uvicorn app.main:create_app --factory`` in a subprocess on 127.0.0.1.

    Settings come from the environment (``INSPECTION_PLANNER_*``); :meth:`kill` sends SIGKILL
    (the crash the durability tests simulate), :meth:`stop` SIGTERM (graceful).
    """

    def __init__(self, data_dir: Path, **settings):
        self.data_dir = Path(data_dir)
        self.settings = {"viewer": "false", "workers": "1", "poll_interval_s": "0.05", **settings}
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log_path = self.data_dir.parent / f"server-{self.port}.log"

    def start(self, *, timeout: float = 60.0) -> "LiveServer":
        env = dict(os.environ)
        env["INSPECTION_PLANNER_DATA_DIR"] = str(self.data_dir)
        env["INSPECTION_PLANNER_PORT"] = str(self.port)  # a viewer started inside finds its API here
        for key, value in self.settings.items():
            env[f"INSPECTION_PLANNER_{key.upper()}"] = str(value)
        env["PYTHONPATH"] = str(ROOT)
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "app.main:create_app",
                "--factory",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--log-level",
                "warning",
            ],
            cwd=ROOT,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout
        workers = int(self.settings["workers"])
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                health = httpx.get(f"{self.url}/api/health", timeout=2).json()
                if health.get("workers") == workers:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"server did not become ready:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:] if self.log_path.exists() else ""

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=kw.pop("timeout", 30.0), **kw)

    def kill(self) -> None:
        """SIGKILL the server process only (its workers die with it: PR_SET_PDEATHSIG)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if getattr(self, "_log", None):
            self._log.close()


def sinusoid_mesh_bytes(*, length=10.0, width=4.0, amplitude=1.0, wavelength=5.0, res=40, thickness=0.3) -> bytes:
    """ASCII STL of a thin extruded-sinusoid slab (the thesis ch7 surface, small)."""
    import trimesh

    k = 2 * np.pi / wavelength
    x = np.linspace(0, length, res)
    top = np.stack([np.repeat(x, 2), np.tile([0.0, width], res), np.repeat(amplitude * np.sin(k * x), 2)], 1)
    bottom = top - [0, 0, thickness]
    n = len(top)
    i = 2 * np.arange(res - 1)
    a, b, c, d = i, i + 1, i + 2, i + 3
    faces = np.concatenate(
        [np.stack([a, c, b], 1), np.stack([b, c, d], 1), np.stack([a, b, c], 1) + n, np.stack([b, d, c], 1) + n]
    )
    mesh = trimesh.Trimesh(np.vstack([top, bottom]), faces, process=False)
    return trimesh.exchange.stl.export_stl_ascii(mesh).encode()


def small_scenario(
    structure_id: str,
    *,
    landmarks: int = 20,
    agents: int = 2,
    t_max: float = 60.0,
    C_star: float = 3.0,
    planner: str = "inspection",
) -> dict:
    """A plan that takes a second or two of wall time (an inspection, or ``planner`` with its
    default parameters: a plan carries only its own planner's section)."""
    scenario = {
        "planner": planner,
        "structure": {"id": structure_id},
        "agents": {"count": agents},
        "landmarks": {"count": landmarks, "seed": 1},
        "vehicle": {"min_clearance": 0.5, "min_separation": 0.5},
        "perception": {"model": "ellipsoid", "r": 1.0, "R": 2.0},
    }
    if planner == "inspection":
        scenario["inspection"] = {"C_star": C_star, "t_max": t_max, "progress_interval": 2.0}
    return scenario


def long_scenario(structure_id: str) -> dict:
    """An inspection plan that cannot finish (huge C*) and runs for tens of seconds."""
    return small_scenario(structure_id, landmarks=40, t_max=86_400.0, C_star=1e6)


def read_sse(response: httpx.Response):
    """Parse a text/event-stream response into ``(id, event, data)`` tuples as they arrive."""
    event = {"id": None, "event": "message", "data": []}
    for line in response.iter_lines():
        if line == "":
            if event["data"]:
                yield (
                    int(event["id"]) if event["id"] is not None else None,
                    event["event"],
                    json.loads("\n".join(event["data"])),
                )
            event = {"id": None, "event": "message", "data": []}
        elif line.startswith(":"):
            continue
        else:
            field, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if field == "data":
                event["data"].append(value)
            elif field in ("id", "event"):
                event[field] = value


def wait_state(client: httpx.Client, plan_id: str, states, *, timeout: float = 120.0) -> dict:
    states = {states} if isinstance(states, str) else set(states)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/plans/{plan_id}").json()
        if job["state"] in states:
            return job
        time.sleep(0.1)
    raise AssertionError(f"plan {plan_id} did not reach {states}: {job}")


def wait_progress(client: httpx.Client, plan_id: str, *, timeout: float = 60.0) -> None:
    """Follow the plan's events until its first progress event (it is really planning)."""
    with client.stream("GET", f"/api/plans/{plan_id}/events", timeout=timeout) as resp:
        for _, kind, _ in read_sse(resp):
            if kind == "progress":
                return
    raise AssertionError(f"plan {plan_id} ended without a progress event")


def upload(
    client: httpx.Client, path: Path | None = None, *, name: str | None = None, data: bytes | None = None
) -> httpx.Response:
    content = data if data is not None else Path(path).read_bytes()
    return client.post("/api/structures", files={"file": (name or Path(path).name, content)})


def submit_long_and_small(client: httpx.Client, structure: Path) -> tuple[str, str, str]:
    """Upload ``structure``, then queue a long plan and a small one behind it:
    ``(structure id, long plan id, small plan id)``."""
    sid = upload(client, structure).json()["id"]
    long_id = client.post("/api/plans", json=long_scenario(sid)).json()["id"]
    small_id = client.post("/api/plans", json=small_scenario(sid)).json()["id"]
    return sid, long_id, small_id
