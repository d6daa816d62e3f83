"""Load test on loopback: concurrent clients uploading, submitting, polling and streaming.

    .venv/bin/python -m bench.load [--clients 20] [--duration 60] [--url URL] [--exports]
    .venv/bin/python -m bench.load --clients 50 --duration 60 --exports   # issue 20's load check

Without ``--url`` it starts the real app under uvicorn (default settings: one worker) in a
temporary data folder. Each client loops until the deadline over: upload a small
structure, submit a small orbit plan on it, poll the plan, list plans, and follow the
plan's server-sent events to its end. At the end it waits for every accepted job to
finish and checks consistency: no 5xx, every accepted job listed exactly once, each in a
final state, one result folder per succeeded job and none for the others. It prints
p50/p95/p99 latency per operation, the CPU time used, and the load average (the machine
may be shared). A prober in a process of its own (own connection, normal priority) calls
``/api/health`` every 100 ms throughout, while the clients run at ``--client-nice`` 10 (they
stand for remote users' machines, not for load on the server's cores); with ``--exports``
every fifth client also downloads a mission export of its last succeeded plan with fresh
overrides each time (so that exports are computed, in their sandbox children, while plans
run), and the run fails unless health p99 <= ``--health-p99-ms`` (200).

:func:`run_load` is also the bounded load test of the suite (tests/app/test_load.py).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np


from tests.support.live_server import LiveServer, small_scenario  # noqa: E402

FINAL = {"succeeded", "failed", "cancelled"}


@dataclass
class LoadReport:
    """What a load run measured."""

    latencies: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    """Operation -> wall seconds per request."""
    statuses: dict[str, dict[int, int]] = field(default_factory=lambda: defaultdict(lambda: defaultdict(int)))
    """Operation -> status code -> count."""
    retried: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    """Operation -> idempotent requests sent again after a keep-alive connection closed under them."""
    accepted: list[str] = field(default_factory=list)
    """Ids of the plans the server accepted (202)."""
    errors: list[str] = field(default_factory=list)
    """Consistency violations and transport errors."""
    duration_s: float = 0.0

    @property
    def server_errors(self) -> int:
        return sum(n for codes in self.statuses.values() for code, n in codes.items() if code >= 500)

    def table(self) -> str:
        rows = [f"{'operation':<10} {'n':>6} {'p50 ms':>9} {'p95 ms':>9} {'p99 ms':>9}  statuses"]
        for op in sorted(self.latencies):
            lat = np.asarray(self.latencies[op]) * 1e3
            codes = ", ".join(f"{c}:{n}" for c, n in sorted(self.statuses[op].items()))
            p50, p95, p99 = np.percentile(lat, [50, 95, 99])
            rows.append(f"{op:<10} {len(lat):>6} {p50:>9.1f} {p95:>9.1f} {p99:>9.1f}  {codes}")
        return "\n".join(rows)

    def p99_ms(self, op: str) -> float:
        lat = self.latencies.get(op) or [float("nan")]
        return float(np.percentile(np.asarray(lat) * 1e3, 99))


def _tetra_ply(scale: float) -> bytes:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float) * scale
    faces = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    head = [
        "ply",
        "format ascii 1.0",
        "element vertex 4",
        "property float x",
        "property float y",
        "property float z",
        "element face 4",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    rows = [" ".join(f"{c:g}" for c in p) for p in v] + ["3 " + " ".join(map(str, f)) for f in faces]
    return ("\n".join(head + rows) + "\n").encode()


async def _timed(report: LoadReport, op: str, request, *, idempotent: bool = False):
    """Await ``request()`` and record its latency and status. An idempotent GET that meets a
    connection the server closed as idle (uvicorn's keep-alive timeout) at the moment it was
    reused is sent again once, as browsers and HTTP libraries do; it is counted in
    ``report.retried``, and a second failure is an error."""
    t0 = time.perf_counter()
    for attempt in (1, 2):
        try:
            response = await request()
            break
        except (httpx.ReadError, httpx.RemoteProtocolError) as exc:
            if idempotent and attempt == 1:
                report.retried[op] += 1
                continue
            report.errors.append(f"{op}: {type(exc).__name__}: {exc}")
            return None
        except httpx.HTTPError as exc:
            report.errors.append(f"{op}: {type(exc).__name__}: {exc}")
            return None
    report.latencies[op].append(time.perf_counter() - t0)
    report.statuses[op][response.status_code] += 1
    return response


def _probe_health(url: str, duration_s: float, period_s: float, results) -> None:
    """The health prober, in a process of its own with its own connection: probing from the
    clients' event loop would time that loop's backlog (50 clients parsing their answers),
    not the server's answer. Sends ``[(seconds, status or None), ...]`` down ``results``."""
    samples: list[tuple[float, int | None]] = []
    deadline = time.monotonic() + duration_s
    with httpx.Client(base_url=url, timeout=60.0) as c:
        while time.monotonic() < deadline:
            t0 = time.perf_counter()
            try:
                status: int | None = c.get("/api/health").status_code
            except httpx.HTTPError:
                status = None
            samples.append((time.perf_counter() - t0, status))
            time.sleep(period_s)
    results.send(samples)
    results.close()


def _start_health_prober(url: str, duration_s: float, period_s: float = 0.1):
    # spawn, not fork: the parent runs an event loop and httpx's threads
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    prober = context.Process(target=_probe_health, args=(url, duration_s, period_s, sender), daemon=True)
    prober.start()
    sender.close()
    return prober, receiver


def _collect_health(report: LoadReport, prober, receiver) -> None:
    try:
        samples = receiver.recv() if receiver.poll(120.0) else []
    except EOFError:
        samples = []
    prober.join(10.0)
    if not samples:
        report.errors.append("health prober: no samples")
    for seconds, status in samples:
        if status is None:
            report.errors.append("health: no answer")
            continue
        report.latencies["health"].append(seconds)
        report.statuses["health"][status] += 1


async def _client(
    c: httpx.AsyncClient,
    k: int,
    deadline: float,
    report: LoadReport,
    *,
    max_plans: int | None,
    stream_timeout: float,
    exports: bool = False,
) -> None:
    structure_id, plans = None, []
    # With max_plans (the suite's bounded run) each client finishes its plans even past the
    # deadline, so the amount of work does not depend on how loaded the machine is.
    step = 0
    while time.monotonic() < deadline or (max_plans is not None and len(plans) < max_plans):
        step += 1
        if structure_id is None or (max_plans is None and step % 4 == 0):  # a new upload now and then
            files = {"file": (f"client{k}.ply", _tetra_ply(3.0 + k % 5))}
            r = await _timed(report, "upload", lambda: c.post("/api/structures", files=files))
            if r is None or r.status_code != 201:  # a valid small file: anything else is a defect
                report.errors.append(f"upload: {r.status_code if r is not None else 'no answer'}")
                return
            structure_id = r.json()["id"]
            continue
        if max_plans is None or len(plans) < max_plans:
            body = {**small_scenario(structure_id, landmarks=8), "planner": "orbit"}
            body.pop("inspection")
            r = await _timed(report, "submit", lambda: c.post("/api/plans", json=body))
            if r is not None and r.status_code == 202:
                plans.append(r.json()["id"])
                report.accepted.append(plans[-1])
            elif r is not None and r.status_code == 429:
                await asyncio.sleep(0.5)  # queue full: documented back-pressure
        if plans:
            r = await _timed(report, "poll", lambda: c.get(f"/api/plans/{plans[-1]}"), idempotent=True)
            if exports and k % 5 == 1 and r is not None and r.status_code == 200 and r.json()["state"] == "succeeded":
                mission = json.dumps({"altitude_max": 40 + (k * 7 + step) % 60})  # a new export each time
                await _timed(
                    report,
                    "export",
                    lambda: c.get(f"/api/plans/{plans[-1]}/export/csv", params={"mission": mission}),
                    idempotent=True,
                )
        await _timed(report, "list", lambda: c.get("/api/plans", params={"limit": 20}), idempotent=True)
        if plans and k % 2 == 0:  # half of the clients also stream their last plan
            t0 = time.perf_counter()
            try:
                async with c.stream("GET", f"/api/plans/{plans[-1]}/events", timeout=stream_timeout) as resp:
                    report.statuses["events"][resp.status_code] += 1
                    async for line in resp.aiter_lines():
                        if line.startswith("event: end") or time.monotonic() > deadline:
                            break
                report.latencies["events"].append(time.perf_counter() - t0)
            except httpx.HTTPError as exc:
                report.errors.append(f"events: {type(exc).__name__}: {exc}")
        await asyncio.sleep(0.05)


async def _all_plans(c: httpx.AsyncClient) -> list[dict]:
    """Every plan the server lists, page by page (500 at most per page: a minute of 50
    clients gets more accepted than that)."""
    items: list[dict] = []
    while True:
        page = (await c.get("/api/plans", params={"limit": 500, "offset": len(items)})).json()
        items += page["items"]
        if not page["items"] or len(items) >= page["total"]:
            return items


async def run_load(
    url: str,
    *,
    clients: int = 20,
    duration_s: float = 60.0,
    max_plans: int | None = None,
    data_dir: Path | None = None,
    settle_s: float = 300.0,
    token: str | None = None,
    exports: bool = False,
    client_niceness: int = 0,
) -> LoadReport:
    """Drive ``clients`` concurrent clients against ``url`` for ``duration_s``, then wait up
    to ``settle_s`` for every accepted plan to finish and check consistency (results in
    ``data_dir`` when given). ``max_plans`` bounds the plans per client (tests).
    ``client_niceness`` lowers the CPU priority of this process (the clients, which stand for
    remote users' machines) once the health prober has started at normal priority."""
    report = LoadReport()
    prober, receiver = _start_health_prober(url, duration_s)
    if client_niceness:
        os.nice(client_niceness)
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    # idle connections expire on the client before uvicorn's 5 s keep-alive timeout closes them
    # on the server, so a request is never written to a connection the server is closing
    limits = httpx.Limits(max_connections=clients + 4, max_keepalive_connections=clients + 4, keepalive_expiry=2.0)
    t0 = time.monotonic()
    async with httpx.AsyncClient(base_url=url, timeout=60.0, limits=limits, headers=headers) as c:
        deadline = t0 + duration_s
        await asyncio.gather(
            *(
                _client(c, k, deadline, report, max_plans=max_plans, stream_timeout=duration_s + 30, exports=exports)
                for k in range(clients)
            ),
        )
        report.duration_s = time.monotonic() - t0
        _collect_health(report, prober, receiver)
        settle = time.monotonic() + settle_s
        while True:
            items = await _all_plans(c)
            states = {j["id"]: j["state"] for j in items}
            if all(states.get(i) in FINAL for i in report.accepted) or time.monotonic() > settle:
                break
            await asyncio.sleep(0.5)
        ids = [j["id"] for j in items]
        if len(ids) != len(set(ids)):
            report.errors.append("a job is listed twice")
        missing = set(report.accepted) - set(ids)
        if missing:
            report.errors.append(f"{len(missing)} accepted job(s) not listed: {sorted(missing)[:3]}")
        if len(report.accepted) != len(set(report.accepted)):
            report.errors.append("the server returned one id for two submissions")
        unfinished = [i for i in report.accepted if states.get(i) not in FINAL]
        if unfinished:
            report.errors.append(f"{len(unfinished)} job(s) not finished after {settle_s} s")
        if data_dir is not None:
            results = {p.name for p in (Path(data_dir) / "results").iterdir()}
            succeeded = {i for i, s in states.items() if s == "succeeded"}
            if results != succeeded:
                report.errors.append(f"result folders {len(results)} != succeeded jobs {len(succeeded)}")
        report.final_states = {s: sum(1 for i in report.accepted if states.get(i) == s) for s in FINAL}
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", type=int, default=20)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--url", help="an already running server (default: start one)")
    p.add_argument("--token", default=os.environ.get("INSPECTION_PLANNER_API_TOKEN"))
    p.add_argument("--exports", action="store_true", help="every fifth client also downloads fresh exports")
    p.add_argument("--health-p99-ms", type=float, default=200.0, help="fail above this health p99 (with --exports)")
    p.add_argument(
        "--client-nice",
        type=int,
        default=10,
        help="niceness of the client process once the server and the health prober run (the clients stand "
        "for remote machines; 0 lets them compete with the server for this machine's cores)",
    )
    args = p.parse_args(argv)
    cpu0 = time.process_time()
    server = None
    data_dir = None
    if args.url is None:
        data_dir = Path(tempfile.mkdtemp(prefix="load-")) / "data"
        server = LiveServer(data_dir, poll_interval_s="0.1").start()
        args.url = server.url
    try:
        report = asyncio.run(
            run_load(
                args.url,
                clients=args.clients,
                duration_s=args.duration,
                data_dir=data_dir,
                token=args.token,
                exports=args.exports,
                client_niceness=args.client_nice,
            )
        )
        server_cpu = _cpu_s(server.proc.pid) if server is not None else None
    finally:
        if server is not None:
            server.stop()
    accepted = len(report.accepted)
    print(
        f"load: {args.clients} clients for {report.duration_s:.0f} s against {args.url} "
        f"(load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}; the machine may be shared; "
        f"clients at niceness {args.client_nice}, health probed every 0.1 s from a process of its own)"
    )
    print(report.table())
    if args.client_nice:
        print("(client-side latencies include the niced client process' own backlog; health's do not)")
    print(
        f"plans accepted {accepted}, final states {json.dumps(report.final_states)}; "
        f"5xx responses {report.server_errors}; consistency errors {len(report.errors)}; "
        f"GETs sent again after a keep-alive close {json.dumps(dict(report.retried))}"
    )
    shown = f"; API process (and reaped children) {server_cpu:.1f} s" if server_cpu is not None else ""
    print(f"CPU time: this client {time.process_time() - cpu0:.1f} s{shown}")
    health_p99 = report.p99_ms("health")
    print(f"health p99 {health_p99:.1f} ms (limit {args.health_p99_ms:g} ms with --exports)")
    for err in report.errors[:10]:
        print("  error:", err)
    too_slow = args.exports and not health_p99 <= args.health_p99_ms
    return 1 if report.server_errors or report.errors or too_slow else 0


def _cpu_s(pid: int) -> float:
    """utime + stime + reaped children's, from /proc (the API and its finished sandbox children)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return sum(int(v) for v in fields[11:15]) / os.sysconf("SC_CLK_TCK")


if __name__ == "__main__":
    sys.exit(main())
