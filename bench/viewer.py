"""Update rate of the live viewer at 20,000 landmarks, and what it costs the planner.

Run: ``.venv/bin/python bench/viewer.py [--landmarks 20000] [--seconds 10] [--skip-planner]``

Two measurements, each with a real headless Chromium (Debian's ``/usr/bin/chromium``)
connected to the viewer, counting the websocket messages that reach it:

1. **Viewer capacity.** A stub API (``tests/browser/stub_api.py``) streams synthetic
   progress events -- UAV poses plus the coverage of every landmark -- at ``--event-hz``;
   the viewer (``render_hz`` 15) follows it over HTTP/SSE like it follows the real API.
   Printed: events/s folded into the plan state, render ticks/s that sent something,
   websocket messages/s and MB/s received by the browser, and landmark-colour updates/s
   reaching the browser (messages big enough to carry 20,000 RGB triples).
2. **Planner slow-down.** The real app (uvicorn subprocess, one worker) runs the same
   inspection plan on ``bridge_pier`` with ``--landmarks`` landmarks for a fixed simulated
   time, once with nobody watching and once followed by a viewer with a browser tab
   attached; the planner's own wall time (``result.json`` ``wall_time_s``) is compared.
   The API's event throttles are lowered (50 ms, coverage 100 ms) so that ten or more
   updates per second can reach the viewer at all.

The machine is shared: the load average is printed with every figure; timings on a busy
2-core box are inflated and noisy.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist"]


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


class BrowserTab:
    """A Chromium tab on ``url`` that counts the websocket messages it receives."""

    def __init__(self, url: str, colour_bytes: int):
        from playwright.sync_api import sync_playwright

        self.colour_bytes = colour_bytes
        self.lock = threading.Lock()
        self.messages = 0
        self.bytes = 0
        self.big = 0
        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        self.page = self.browser.new_page(viewport={"width": 1200, "height": 800})
        self.page.on("websocket", self._on_socket)
        self.page.goto(url)

    def _on_socket(self, ws) -> None:
        ws.on("framereceived", self._on_frame)

    def _on_frame(self, payload) -> None:
        size = len(payload)
        with self.lock:
            self.messages += 1
            self.bytes += size
            self.big += size >= self.colour_bytes

    def counts(self) -> tuple[int, int, int]:
        with self.lock:
            return self.messages, self.bytes, self.big

    def pump(self, seconds: float) -> None:
        """Let the page run (Playwright delivers events while it waits)."""
        self.page.wait_for_timeout(seconds * 1000)

    def close(self) -> None:
        self.browser.close()
        self._pw.stop()


def bench_viewer_capacity(n_landmarks: int, seconds: float, event_hz: float, render_hz: float) -> None:
    from app.viewer import InspectionViewer
    from tests.browser.stub_api import ServerThread, create_stub_app, stub_problem_provider

    steps = int(seconds * event_hz) + 20
    stub = ServerThread(create_stub_app(event_dt=1.0 / event_hz, steps=steps))
    viewer = InspectionViewer(stub.url, port=0, problem_provider=stub_problem_provider,
                              render_hz=render_hz).start()
    tab = None
    try:
        deadline = time.monotonic() + 60
        while viewer._structure_id() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        viewer._n_agents.value = 4
        viewer._n_landmarks.value = n_landmarks
        tab = BrowserTab(viewer.url, colour_bytes=3 * n_landmarks)
        tab.pump(3.0)  # initial scene
        viewer._run_from_gui()
        while viewer.state.events_seen < 5 and time.monotonic() < deadline:
            tab.pump(0.1)
        ev0, fr0, (m0, b0, c0), t0 = viewer.state.events_seen, viewer.frames_rendered, tab.counts(), time.monotonic()
        tab.pump(seconds)
        ev1, fr1, (m1, b1, c1), t1 = viewer.state.events_seen, viewer.frames_rendered, tab.counts(), time.monotonic()
        dt = t1 - t0
        print(f"[capacity] {n_landmarks} landmarks, 4 UAVs, stub events at {event_hz:g} Hz, render_hz {render_hz:g} "
              f"({load()})")
        print(f"  events folded into the plan state : {(ev1 - ev0) / dt:6.1f} /s")
        print(f"  render ticks that sent updates    : {(fr1 - fr0) / dt:6.1f} /s")
        print(f"  websocket messages at the browser : {(m1 - m0) / dt:6.1f} /s, {(b1 - b0) / dt / 1e6:.2f} MB/s")
        print(f"  landmark-colour updates at browser: {(c1 - c0) / dt:6.1f} /s "
              f"(messages >= {3 * n_landmarks // 1000} kB)")
    finally:
        if tab is not None:
            tab.close()
        viewer.stop()
        stub.stop()


def _planner_run(n_landmarks: int, t_max: float, data_dir: Path, *, watch: bool, browser: bool = True) -> dict:
    import httpx

    from app.viewer import InspectionViewer
    from tests.support.live_server import LiveServer, wait_state

    data_dir.mkdir(parents=True, exist_ok=True)
    server = LiveServer(data_dir, event_interval_s="0.05", coverage_interval_s="0.1").start(timeout=120)
    viewer = tab = None
    try:
        scenario = {"planner": "inspection", "structure": {"id": "bridge_pier"}, "agents": {"count": 4},
                    "landmarks": {"count": n_landmarks, "seed": 1},
                    "perception": {"model": "ellipsoid", "r": 2.0, "R": 4.0},
                    "inspection": {"t_max": t_max, "progress_interval": 0.1, "landmark_coverage_every": 1}}
        if watch:
            viewer = InspectionViewer(server.url, port=0, structure_dirs=[data_dir / "structures"]).start()
            if browser:
                tab = BrowserTab(viewer.url, colour_bytes=3 * n_landmarks)
                tab.pump(2.0)
        with server.client() as client:
            plan_id = client.post("/api/plans", json=scenario).json()["id"]
            if viewer is not None:
                viewer.follow(plan_id, scenario=scenario)
                t0, cpu0 = time.monotonic(), time.process_time()
                m0 = tab.counts() if tab else (0, 0, 0)
                while client.get(f"/api/plans/{plan_id}").json()["state"] not in ("succeeded", "failed", "cancelled"):
                    tab.pump(0.5) if tab else time.sleep(0.5)
                dt, cpu = time.monotonic() - t0, time.process_time() - cpu0
                m1 = tab.counts() if tab else (0, 0, 0)
            job = wait_state(client, plan_id, ("succeeded", "failed", "cancelled"), timeout=1800)
            result = client.get(f"/api/plans/{plan_id}/result").json() if job["state"] == "succeeded" else {}
        out = {"state": job["state"], "wall_time_s": result.get("wall_time_s"), "load": load()}
        if viewer is not None:
            out.update(events=viewer.state.events_seen, ticks=viewer.frames_rendered, viewer_cpu=cpu / dt,
                       messages_per_s=(m1[0] - m0[0]) / dt, colour_updates_per_s=(m1[2] - m0[2]) / dt, followed_s=dt)
        return out
    except httpx.HTTPError as exc:
        return {"state": f"error {exc}", "load": load()}
    finally:
        if tab is not None:
            tab.close()
        if viewer is not None:
            viewer.stop()
        server.stop()


def bench_planner_slowdown(n_landmarks: int, t_max: float, work: Path, repeats: int = 1) -> None:
    """Modes alternate within each repeat so that a change of the machine's load hits all."""
    print(f"[planner] inspection on bridge_pier, {n_landmarks} landmarks, 4 UAVs, t_max {t_max:g} s simulated")
    for k in range(repeats):
        _planner_modes(n_landmarks, t_max, work / f"run{k}")


def _planner_modes(n_landmarks: int, t_max: float, work: Path) -> None:
    alone = _planner_run(n_landmarks, t_max, work / "alone", watch=False)
    print(f"  nobody watching  : planner wall time {alone['wall_time_s']} s ({alone['state']}; {alone['load']})")
    for label, browser in (("viewer, no tab   ", False), ("viewer + browser ", True)):
        watched = _planner_run(n_landmarks, t_max, work / f"watched-{browser}", watch=True, browser=browser)
        print(f"  {label}: planner wall time {watched['wall_time_s']} s ({watched['state']}; {watched['load']})")
        if "messages_per_s" in watched:
            print(f"    while following: viewer CPU {watched['viewer_cpu']:.2f} core, "
                  f"{watched['events']} events, {watched['ticks']} render ticks in {watched['followed_s']:.1f} s"
                  + (f", {watched['messages_per_s']:.1f} websocket messages/s and "
                     f"{watched['colour_updates_per_s']:.1f} landmark-colour updates/s at the browser" if browser else ""))
        if alone.get("wall_time_s") and watched.get("wall_time_s"):
            print(f"    slow-down: {100 * (watched['wall_time_s'] / alone['wall_time_s'] - 1):+.1f} % "
                  "(noise on a shared machine is of the same order; repeat to judge)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--landmarks", type=int, default=20_000)
    ap.add_argument("--seconds", type=float, default=10.0, help="measurement window of the capacity run")
    ap.add_argument("--event-hz", type=float, default=20.0, help="synthetic event rate of the stub API")
    ap.add_argument("--render-hz", type=float, default=15.0)
    ap.add_argument("--t-max", type=float, default=30.0, help="simulated seconds of the planner run")
    ap.add_argument("--repeats", type=int, default=1, help="repeats of the planner comparison")
    ap.add_argument("--skip-capacity", action="store_true")
    ap.add_argument("--skip-planner", action="store_true")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench-viewer"))
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.WARNING)
    print(f"bench/viewer.py ({load()}, {os.cpu_count()} CPUs)")
    if not args.skip_capacity:
        bench_viewer_capacity(args.landmarks, args.seconds, args.event_hz, args.render_hz)
    if not args.skip_planner:
        import shutil

        shutil.rmtree(args.work, ignore_errors=True)
        bench_planner_slowdown(args.landmarks, args.t_max, args.work, args.repeats)


if __name__ == "__main__":
    main()
