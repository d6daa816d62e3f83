"""Update rate of the live viewer at 20,000 landmarks, and what it costs the planner.

Run: ``.venv/bin/python -m bench.viewer [--landmarks 20000] [--seconds 10] [--skip-planner] [--ceiling] [--browser-nice N]``

Two measurements, each with a real headless Chromium (Debian's ``/usr/bin/chromium``)
connected to the viewer, counting inside the page what reaches it and what it draws
(:data:`tests.browser.chromium.PAGE_COUNTERS_JS`):

1. **Viewer capacity.** A stub API (``tests/browser/stub_api.py``) streams synthetic
   progress events -- UAV poses plus the coverage of every landmark -- at ``--event-hz``;
   ``--browsers`` (default 2) Chromium tabs are open, each its own viewer session, all
   following the same plan over HTTP/SSE like they follow the real API (``render_hz`` 15).
   Printed per tab: events/s folded into its plan state, message batches/s and MB/s
   received, landmark-colour updates/s reaching the page (batches big enough to carry
   20,000 RGB triples), frames/s drawn and of those the frames drawn after a colour update
   (what the engineer sees change), WebGL program links/s; and the viewer process's CPU
   time. ``--browser-args`` adds Chromium flags (software WebGL composites each frame with
   SwiftShader too; ``--disable-gpu-compositing`` moves that to Chromium's CPU compositor).
   ``--ceiling`` first runs the same tabs on a bare viser page with nothing but the
   landmarks (colours replaced ``render_hz`` times a second): what this machine's software
   WebGL can draw at all. ``--browser-nice 10`` starts the browsers at nice +10, so that
   they yield the CPU to the viewer as browsers on the engineers' own machines do (here all
   share 2 cores: the browsers' software WebGL takes what the viewer does not).
2. **Planner slow-down.** The real app (uvicorn subprocess, one worker) runs the same
   inspection plan on ``bridge_pier`` with ``--landmarks`` landmarks for a fixed simulated
   time, once with nobody watching and once followed by a viewer with a browser tab
   attached; the planner's own wall time (``result.json`` ``wall_time_s``) is compared.
   The API runs with its default event throttles (``--api-intervals EVENT,COVERAGE`` in
   seconds overrides them); printed as well: landmark-colour updates/s reaching the
   browser through the real API, and the job database's growth per plan (event-log bytes,
   landmark snapshot bytes, file size). ``--follow-only`` runs just the watched-with-a-tab
   plan.

The machine is shared: the load average is printed with every figure; timings on a busy
2-core box are inflated and noisy.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from tests.browser.chromium import BROWSER_NICE, CHROMIUM_ARGS, unboosted_chromium

ROOT = Path(__file__).resolve().parents[1]
TAB_VIEWPORT = (800, 500)
"""Size of each bench tab (px)."""
_WARMUP_MAX_S = 240.0
"""Longest wait for the tabs to reach their steady frame rate, s."""


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


class BrowserTab:
    """A Chromium tab on ``url``, driven by a child process (``--tab`` mode of this script)
    that reads counters kept inside the page (:data:`tests.browser.chromium.PAGE_COUNTERS_JS`):
    animation frames, WebGL program links, message batches from viser's websocket worker and
    those carrying at least ``colour_bytes`` of arrays, and frames drawn after such a batch
    arrived. Counting in the page costs the page a few additions per message; Playwright's
    ``framereceived`` (the earlier method) copied every websocket frame, base64-encoded, from
    the browser to the driver and on to Python, on the cores being measured."""

    FIELDS = ("messages", "bytes", "big", "frames", "shown", "links")

    def __init__(self, url: str, colour_bytes: int, browser_args: tuple[str, ...] = (), nice: int = BROWSER_NICE):
        import json
        import subprocess
        import tempfile

        self._json = json
        fd, self.path = tempfile.mkstemp(suffix=".json", prefix="bench-tab-")
        os.close(fd)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.viewer", "--tab", url, str(colour_bytes), self.path, str(nice), *browser_args]
        )
        deadline = time.monotonic() + 60
        while self.counts()["messages"] == 0 and time.monotonic() < deadline:
            time.sleep(0.2)  # connected once the first messages arrived

    def counts(self) -> dict:
        """Counters so far (:attr:`FIELDS`)."""
        try:
            c = self._json.loads(Path(self.path).read_text() or "{}")
        except ValueError:
            return getattr(self, "_last", dict.fromkeys(self.FIELDS, 0))
        self._last = {k: c.get(k, 0) for k in self.FIELDS}
        return self._last

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except Exception:  # noqa: BLE001 - a child that hangs is killed
            self.proc.kill()
        Path(self.path).unlink(missing_ok=True)


def run_tab(url: str, colour_bytes: int, out: str, nice: int, browser_args: list[str]) -> None:
    """Child process: open ``url`` in Chromium and keep writing the page's counters to ``out``."""
    import json
    import signal

    from playwright.sync_api import sync_playwright

    from tests.browser.chromium import page_counters_script

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with sync_playwright() as pw:
        # Without the thread boost root Chromium gives itself (tests/browser/chromium.py):
        # at nice -8 its display threads starved the measured viewer process.
        browser = pw.chromium.launch(executable_path=unboosted_chromium(nice), args=CHROMIUM_ARGS + browser_args)
        # A small tab: software WebGL's cost grows with the pixels drawn.
        page = browser.new_page(viewport={"width": TAB_VIEWPORT[0], "height": TAB_VIEWPORT[1]})
        page.add_init_script(page_counters_script(colour_bytes))
        page.goto(url)
        while not stop:
            page.wait_for_timeout(250)
            try:
                counts = page.evaluate("window.__viewerCounters")
            except Exception:  # noqa: BLE001 - the page is navigating or closing
                continue
            tmp = out + ".tmp"
            Path(tmp).write_text(json.dumps(counts))
            os.replace(tmp, out)
        browser.close()


class StubApiProcess:
    """The stub API (tests/browser/stub_api.py) under uvicorn in a child process."""

    def __init__(self, event_dt: float, steps: int):
        import subprocess

        import httpx

        from tests.support.live_server import free_port

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.viewer", "--stub", str(self.port), str(event_dt), str(steps)]
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/api/health", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise RuntimeError("stub API did not start")

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(30)


def run_stub(port: int, event_dt: float, steps: int) -> None:
    import uvicorn

    from tests.browser.stub_api import create_stub_app

    uvicorn.run(create_stub_app(event_dt=event_dt, steps=steps), host="127.0.0.1", port=port, log_level="warning")


def bench_update_cost(n_landmarks: int, repeats: int = 30) -> None:
    """CPU cost of one live update in the viewer process for one browser session: decode the
    SSE payload, fold it into the plan state, and one render tick that re-colours every
    landmark and moves the UAVs (sent to a minimal websocket client, no rendering)."""
    import json

    from app.viewer.app import InspectionViewer
    from app.viewer.scene import SceneProblem
    from app.viewer.state import PlanState
    from tests.app.viewer.fake_browser import FakeBrowser
    from tests.browser.stub_api import cylinder_problem, synthetic_events

    v, f, q, m, starts = cylinder_problem(n_landmarks, 4)
    texts = [json.dumps(ev) for _, ev in zip(range(repeats), synthetic_events(4, n_landmarks, repeats))]
    viewer = InspectionViewer("http://127.0.0.1:9", port=0, render_hz=1e-3).start()
    browser = FakeBrowser(viewer.port)
    try:
        deadline = time.monotonic() + 30
        while not viewer.sessions and time.monotonic() < deadline:
            time.sleep(0.05)
        view = next(iter(viewer.sessions.values())).view
        view.show_problem(SceneProblem("mesh", v, f, None, q, m, starts), reset_camera=True)
        st = PlanState(plan_id="bench", origin=view.origin.copy(), trail_step=0.1)
        st.set_landmarks(q)
        view.render(st, None)
        cost = {"decode": 0.0, "apply": 0.0, "render": 0.0}
        for text in texts:
            t0 = time.process_time()
            ev = json.loads(text)
            t1 = time.process_time()
            st.apply(ev)
            t2 = time.process_time()
            view.render(st, None)
            t3 = time.process_time()
            cost["decode"] += t1 - t0
            cost["apply"] += t2 - t1
            cost["render"] += t3 - t2
    finally:
        browser.close()
        viewer.stop()
    per = {k: 1e3 * c / len(texts) for k, c in cost.items()}
    total = sum(per.values())
    print(
        f"[cost] one live update at {n_landmarks} landmarks, one session ({load()}): decode {per['decode']:.1f} ms, "
        f"fold {per['apply']:.1f} ms, render+send {per['render']:.1f} ms = {total:.1f} ms CPU "
        f"-> 15 updates/s take {15 * total / 10:.0f} % of one core"
    )


def _sessions(viewer, count: int, timeout: float = 240.0) -> list:
    """The first ``count`` sessions once their panels are built (browsers are slow to start)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready = [s for s in viewer.session_list() if s.ready and s.structure_id() is not None]
        if len(ready) >= count:
            return ready[:count]
        time.sleep(0.2)
    raise RuntimeError(f"only {len(viewer.session_list())} of {count} viewer sessions became ready")


def bench_viewer_capacity(
    n_landmarks: int,
    seconds: float,
    event_hz: float,
    render_hz: float,
    browsers: int = 2,
    browser_args: tuple[str, ...] = (),
    nice: int = BROWSER_NICE,
) -> None:
    from app.viewer.app import InspectionViewer

    steps = int((seconds + _WARMUP_MAX_S) * event_hz) + 400  # the plan outlasts the warm-up
    stub = StubApiProcess(1.0 / event_hz, steps)
    viewer = InspectionViewer(stub.url, port=0, render_hz=render_hz).start()
    tabs = []
    try:
        tabs = [
            BrowserTab(viewer.url, colour_bytes=3 * n_landmarks, browser_args=browser_args, nice=nice)
            for _ in range(browsers)
        ]
        sessions = _sessions(viewer, browsers)
        first = sessions[0]
        first.n_agents.value = 4
        first.n_landmarks.value = n_landmarks
        first.run_from_gui()
        deadline = time.monotonic() + 120
        while not first.state.plan_id and time.monotonic() < deadline:
            time.sleep(0.1)
        for other in sessions[1:]:
            other.follow(first.state.plan_id)
        while min(s.state.events_seen for s in sessions) < 5 and time.monotonic() < deadline:
            time.sleep(0.1)
        warm_s = _warm_up(tabs)
        ev0 = [s.state.events_seen for s in sessions]
        sent0 = [s.view.colour_updates for s in sessions]
        tab_cpu0 = sum(subtree_cpu(t.proc.pid) for t in tabs)
        c0, t0, cpu0 = [t.counts() for t in tabs], time.monotonic(), time.process_time()
        time.sleep(seconds)
        ev1 = [s.state.events_seen for s in sessions]
        sent1 = [s.view.colour_updates for s in sessions]
        c1, t1, cpu1 = [t.counts() for t in tabs], time.monotonic(), time.process_time()
        tab_cpu1 = sum(subtree_cpu(t.proc.pid) for t in tabs)
        dt = t1 - t0
        print(
            f"[capacity] {n_landmarks} landmarks, 4 UAVs, stub events at {event_hz:g} Hz, render_hz {render_hz:g}, "
            f"{_browsers_text(browsers, browser_args, nice)}, measured after a {warm_s:.0f} s warm-up ({load()})"
        )
        print(
            f"  viewer process CPU                : {cpu1 - cpu0:.1f} s in {dt:.1f} s = {(cpu1 - cpu0) / dt:.2f} core"
            f" (browsers' processes: {tab_cpu1 - tab_cpu0:.1f} s)"
        )
        for k in range(browsers):
            print(
                f"  browser {k}: events folded {(ev1[k] - ev0[k]) / dt:5.1f} /s, landmark-colour updates sent "
                f"{(sent1[k] - sent0[k]) / dt:5.1f} /s, " + _tab_rates(c0[k], c1[k], dt, n_landmarks)
            )
    finally:
        for tab in tabs:
            tab.close()
        viewer.stop()
        stub.stop()


def _warm_up(tabs: list[BrowserTab]) -> float:
    """Wait until every tab has drawn 20 more frames (at most ``_WARMUP_MAX_S``); the wait, s.
    Software WebGL compiles every shader program (and builds any environment maps) in the
    first tens of seconds after the scene's objects appear: the steady state is measured."""
    start = [t.counts()["frames"] for t in tabs]
    t0 = time.monotonic()
    while time.monotonic() - t0 < _WARMUP_MAX_S:
        if all(t.counts()["frames"] - f0 >= 20 for t, f0 in zip(tabs, start)):
            break
        time.sleep(0.5)
    return time.monotonic() - t0


def _tab_rates(c0: dict, c1: dict, dt: float, n_landmarks: int) -> str:
    """What one tab's page counted between two readings, per second."""
    rate = {f: (c1[f] - c0[f]) / dt for f in BrowserTab.FIELDS}
    return (
        f"message batches {rate['messages']:5.1f} /s ({rate['bytes'] / 1e6:.2f} MB/s of arrays), "
        f"landmark-colour updates received {rate['big']:5.1f} /s (batches >= {3 * n_landmarks // 1000} kB), "
        f"frames drawn {rate['frames']:5.1f} /s, of which after a colour update {rate['shown']:5.1f} /s, "
        f"WebGL program links {rate['links']:.2f} /s"
    )


def _browsers_text(browsers: int, browser_args: tuple[str, ...], nice: int) -> str:
    extra = f" with {' '.join(browser_args)}" if browser_args else ""
    return f"{browsers} browsers open{extra} at nice {nice:+d}"


def bench_ceiling(
    n_landmarks: int,
    seconds: float,
    render_hz: float,
    browsers: int = 2,
    browser_args: tuple[str, ...] = (),
    nice: int = BROWSER_NICE,
) -> None:
    """The machine's ceiling for any viser viewer: a bare viser page with nothing but
    ``n_landmarks`` coloured points (the viewer's lighting, point style and program keeper),
    whose colours a thread replaces ``render_hz`` times a second; the same tabs and page
    counters as the capacity run. What this page draws bounds what the inspection viewer,
    which draws a structure, UAVs, labels and a control panel as well, can draw here."""
    import threading

    import viser

    from app.viewer.scene import LANDMARK_POINTS, plain_lighting

    server = viser.ViserServer(port=0, verbose=False)
    plain_lighting(server.scene)
    style = LANDMARK_POINTS
    rng = np.random.default_rng(0)
    points = (rng.normal(size=(n_landmarks, 3)) * 5).astype(np.float32)
    keeper = np.zeros((2, 3), np.float32)
    server.scene.add_point_cloud("/keeper", keeper, np.zeros((2, 3), np.uint8), point_size=1e-4, **style)
    cloud = server.scene.add_point_cloud(
        "/landmarks", points, np.zeros((n_landmarks, 3), np.uint8), point_size=0.05, **style
    )
    stop = threading.Event()
    sent = [0]

    def recolour() -> None:
        while not stop.wait(1.0 / render_hz):
            cloud.colors = rng.integers(0, 255, size=(n_landmarks, 3), dtype=np.uint8)
            sent[0] += 1

    threading.Thread(target=recolour, daemon=True).start()
    url = f"http://127.0.0.1:{server.get_port()}"
    tabs = []
    try:
        tabs = [
            BrowserTab(url, colour_bytes=3 * n_landmarks, browser_args=browser_args, nice=nice) for _ in range(browsers)
        ]
        warm_s = _warm_up(tabs)
        c0, t0, s0 = [t.counts() for t in tabs], time.monotonic(), sent[0]
        time.sleep(seconds)
        c1, dt = [t.counts() for t in tabs], time.monotonic() - t0
        print(
            f"[ceiling] bare viser page, {n_landmarks} coloured points and nothing else, colours replaced "
            f"{(sent[0] - s0) / dt:.1f} /s, {_browsers_text(browsers, browser_args, nice)}, measured after a "
            f"{warm_s:.0f} s warm-up ({load()})"
        )
        for k in range(browsers):
            print(f"  browser {k}: " + _tab_rates(c0[k], c1[k], dt, n_landmarks))
    finally:
        stop.set()
        for tab in tabs:
            tab.close()
        server.stop()


def _db_usage(data_dir: Path, plan_id: str) -> dict:
    """Bytes the plan left in the job database: its event log, its landmark snapshot, files."""
    import sqlite3

    db_path = data_dir / "jobs.sqlite3"
    db = sqlite3.connect(db_path)
    try:
        events, log_bytes = db.execute(
            "SELECT COUNT(*), COALESCE(SUM(LENGTH(data)), 0) FROM events WHERE job_id = ?", (plan_id,)
        ).fetchone()
        try:
            snap = db.execute(
                "SELECT COALESCE(LENGTH(coverage), 0) + COALESCE(LENGTH(owner), 0) FROM "
                "landmark_snapshots WHERE job_id = ?",
                (plan_id,),
            ).fetchone()
        except sqlite3.OperationalError:  # a database from before landmark snapshots
            snap = None
    finally:
        db.close()
    wal = data_dir / "jobs.sqlite3-wal"
    return {
        "db_events": events,
        "db_log_bytes": log_bytes,
        "db_snapshot_bytes": snap[0] if snap else 0,
        "db_file_bytes": db_path.stat().st_size,
        "db_wal_bytes": wal.stat().st_size if wal.exists() else 0,
    }


def _planner_run(
    n_landmarks: int,
    t_max: float,
    data_dir: Path,
    *,
    watch: bool,
    browser: bool = True,
    api_intervals: tuple[str, str] | None = None,
) -> dict:
    import httpx

    from app.viewer.app import InspectionViewer
    from tests.support.live_server import LiveServer, wait_state

    data_dir.mkdir(parents=True, exist_ok=True)
    intervals = {} if api_intervals is None else dict(zip(("event_interval_s", "coverage_interval_s"), api_intervals))
    server = LiveServer(data_dir, **intervals).start(timeout=120)
    viewer = tab = fake = None
    try:
        scenario = {
            "planner": "inspection",
            "structure": {"id": "bridge_pier"},
            "agents": {"count": 4},
            "landmarks": {"count": n_landmarks, "seed": 1},
            "perception": {"model": "ellipsoid", "r": 2.0, "R": 4.0},
            "inspection": {"t_max": t_max, "progress_interval": 0.1, "landmark_coverage_every": 1},
        }
        if watch:
            from tests.app.viewer.fake_browser import FakeBrowser

            viewer = InspectionViewer(server.url, port=0).start()
            # A browser tab, or a websocket client that receives but draws nothing.
            tab = BrowserTab(viewer.url, colour_bytes=3 * n_landmarks) if browser else None
            fake = None if browser else FakeBrowser(viewer.port)
            session = _sessions(viewer, 1)[0]
        with server.client() as client:
            cpu_before = process_tree_cpu(server.proc.pid)
            plan_id = client.post("/api/plans", json=scenario).json()["id"]
            if viewer is not None:
                session.follow(plan_id, scenario=scenario)
                t0, cpu0 = time.monotonic(), time.process_time()
                zero = dict.fromkeys(BrowserTab.FIELDS, 0)
                m0 = tab.counts() if tab else zero
                while client.get(f"/api/plans/{plan_id}").json()["state"] not in ("succeeded", "failed", "cancelled"):
                    time.sleep(0.5)
                dt, cpu = time.monotonic() - t0, time.process_time() - cpu0
                m1 = tab.counts() if tab else zero
            job = wait_state(client, plan_id, ("succeeded", "failed", "cancelled"), timeout=1800)
            result = client.get(f"/api/plans/{plan_id}/result").json() if job["state"] == "succeeded" else {}
        cpu_after = process_tree_cpu(server.proc.pid)
        out = {
            "state": job["state"],
            "wall_time_s": result.get("wall_time_s"),
            "load": load(),
            "api_cpu": cpu_after[0] - cpu_before[0],
            "worker_cpu": cpu_after[1] - cpu_before[1],
            **_db_usage(data_dir, plan_id),
        }
        if viewer is not None:
            out.update(
                events=session.state.events_seen,
                ticks=viewer.frames_rendered,
                viewer_cpu=cpu / dt,
                messages_per_s=(m1["messages"] - m0["messages"]) / dt,
                colour_updates_per_s=(m1["big"] - m0["big"]) / dt,
                colour_frames_per_s=(m1["shown"] - m0["shown"]) / dt,
                followed_s=dt,
            )
        return out
    except httpx.HTTPError as exc:
        return {"state": f"error {exc}", "load": load()}
    finally:
        if tab is not None:
            tab.close()
        if viewer is not None:
            if fake is not None:
                fake.close()
            viewer.stop()
        server.stop()


def process_tree_cpu(pid: int) -> tuple[float, float]:
    """CPU seconds (user + system) of process ``pid`` and of its live children (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")

    def cpu(p: int) -> float:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            return 0.0

    children = _children(pid)
    return cpu(pid), sum(cpu(c) for c in children)


def _children(pid: int) -> list[int]:
    """Pids of the live children of ``pid`` (from every thread's /proc children list)."""
    children: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return children


def subtree_cpu(pid: int) -> float:
    """CPU seconds of process ``pid`` and all its live descendants (a tab's Python, its
    Playwright driver and the Chromium processes under it)."""
    own, _ = process_tree_cpu(pid)
    children = _children(pid)
    return own + sum(subtree_cpu(c) for c in children)


def bench_planner_slowdown(
    n_landmarks: int,
    t_max: float,
    work: Path,
    repeats: int = 1,
    *,
    api_intervals: tuple[str, str] | None = None,
    follow_only: bool = False,
) -> None:
    """Modes alternate within each repeat so that a change of the machine's load hits all."""
    shown = "server defaults" if api_intervals is None else "event %s s, coverage %s s" % api_intervals
    print(
        f"[planner] inspection on bridge_pier, {n_landmarks} landmarks, 4 UAVs, t_max {t_max:g} s simulated, "
        f"API event throttles: {shown}"
    )
    for k in range(repeats):
        _planner_modes(n_landmarks, t_max, work / f"run{k}", api_intervals=api_intervals, follow_only=follow_only)


def _print_db(run: dict) -> None:
    if "db_events" in run:
        print(
            f"    job database: {run['db_events']} events, event log {run['db_log_bytes'] / 1e3:.0f} kB, "
            f"landmark snapshot {run['db_snapshot_bytes'] / 1e3:.0f} kB, "
            f"jobs.sqlite3 {run['db_file_bytes'] / 1e6:.2f} MB (+ WAL {run['db_wal_bytes'] / 1e6:.2f} MB, "
            "bounded by SQLite's checkpoints)"
        )


def _planner_modes(n_landmarks: int, t_max: float, work: Path, *, api_intervals=None, follow_only=False) -> None:
    alone = {}
    if not follow_only:
        alone = _planner_run(n_landmarks, t_max, work / "alone", watch=False, api_intervals=api_intervals)
        print(
            f"  nobody watching  : planner wall time {alone['wall_time_s']} s, worker CPU "
            f"{alone.get('worker_cpu', 0):.1f} s, API process CPU {alone.get('api_cpu', 0):.1f} s "
            f"({alone['state']}; {alone['load']})"
        )
        _print_db(alone)
    modes = (
        (("viewer + browser ", True),) if follow_only else (("viewer, ws client", False), ("viewer + browser ", True))
    )
    for label, browser in modes:
        watched = _planner_run(
            n_landmarks, t_max, work / f"watched-{browser}", watch=True, browser=browser, api_intervals=api_intervals
        )
        print(
            f"  {label}: planner wall time {watched['wall_time_s']} s, worker CPU {watched.get('worker_cpu', 0):.1f} s, "
            f"API process CPU {watched.get('api_cpu', 0):.1f} s ({watched['state']}; {watched['load']})"
        )
        _print_db(watched)
        if "messages_per_s" in watched:
            print(
                f"    while following: viewer CPU {watched['viewer_cpu']:.2f} core, "
                f"{watched['events']} events, {watched['ticks']} render ticks in {watched['followed_s']:.1f} s"
                + (
                    f", {watched['messages_per_s']:.1f} message batches/s and "
                    f"{watched['colour_updates_per_s']:.1f} landmark-colour updates/s at the page, "
                    f"{watched['colour_frames_per_s']:.1f} frames/s drawn after one"
                    if browser
                    else ""
                )
            )
        if alone.get("wall_time_s") and watched.get("wall_time_s"):
            print(
                f"    slow-down: {100 * (watched['wall_time_s'] / alone['wall_time_s'] - 1):+.1f} % "
                "(noise on a shared machine is of the same order; repeat to judge)"
            )


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--tab"]:
        return run_tab(argv[1], int(argv[2]), argv[3], int(argv[4]), argv[5:])
    if argv[:1] == ["--stub"]:
        return run_stub(int(argv[1]), float(argv[2]), int(argv[3]))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--landmarks", type=int, default=20_000)
    ap.add_argument("--seconds", type=float, default=10.0, help="measurement window of the capacity run")
    ap.add_argument("--event-hz", type=float, default=20.0, help="synthetic event rate of the stub API")
    ap.add_argument("--render-hz", type=float, default=15.0)
    ap.add_argument("--browsers", type=int, default=2, help="Chromium tabs open in the capacity run")
    ap.add_argument("--t-max", type=float, default=90.0, help="simulated seconds of the planner run")
    ap.add_argument("--repeats", type=int, default=1, help="repeats of the planner comparison")
    ap.add_argument(
        "--browser-args",
        default="",
        help="extra Chromium flags for the capacity run's tabs, e.g. --disable-gpu-compositing",
    )
    ap.add_argument(
        "--browser-nice",
        type=int,
        default=BROWSER_NICE,
        help="niceness of the capacity run's browsers (e.g. 10: browsers that yield the CPU to the viewer, "
        "as on the engineers' own machines)",
    )
    ap.add_argument(
        "--ceiling",
        action="store_true",
        help="also measure a bare viser page with only the landmarks (what this machine can draw at all)",
    )
    ap.add_argument("--skip-capacity", action="store_true")
    ap.add_argument("--skip-planner", action="store_true")
    ap.add_argument(
        "--api-intervals",
        default=None,
        metavar="EVENT,COVERAGE",
        help="override the API's event_interval_s,coverage_interval_s (default: the server's defaults)",
    )
    ap.add_argument("--follow-only", action="store_true", help="real API: only the plan watched with a browser tab")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench-viewer"))
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.WARNING)
    print(f"bench/viewer.py ({load()}, {os.cpu_count()} CPUs)")
    if not args.skip_capacity:
        bench_update_cost(args.landmarks)
        browser_args = tuple(args.browser_args.split())
        if args.ceiling:
            bench_ceiling(args.landmarks, args.seconds, args.render_hz, args.browsers, browser_args, args.browser_nice)
        bench_viewer_capacity(
            args.landmarks,
            args.seconds,
            args.event_hz,
            args.render_hz,
            args.browsers,
            browser_args,
            args.browser_nice,
        )
    if not args.skip_planner:
        import shutil

        shutil.rmtree(args.work, ignore_errors=True)
        intervals = tuple(args.api_intervals.split(",")) if args.api_intervals else None
        if intervals is not None and len(intervals) != 2:
            ap.error("--api-intervals: two numbers, EVENT,COVERAGE")
        bench_planner_slowdown(
            args.landmarks, args.t_max, args.work, args.repeats, api_intervals=intervals, follow_only=args.follow_only
        )


if __name__ == "__main__":
    main()
