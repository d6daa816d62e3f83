"""REST API figures on loopback with the default settings (one planning worker).

    .venv/bin/python -m bench.api [--submissions 100] [--polls 300] [--plans 20]

Starts the real app under uvicorn in a temporary data folder and prints:
- p50/p95 latency of plan submission (``POST /api/plans``, queued, not yet planned);
- p50/p95 latency of status polling (``GET /api/plans/{id}``);
- plans per minute of the default worker for small plans (the suite's small inspection
  scenario and the orbit baseline), measured from the first submission to the last end.
Figures depend on the machine's load (printed): the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


from tests.support.live_server import LiveServer, sinusoid_mesh_bytes, small_scenario, upload  # noqa: E402

FINAL = {"succeeded", "failed", "cancelled"}


def _percentiles(samples: list[float]) -> str:
    ms = np.asarray(samples) * 1e3
    return f"p50 {np.percentile(ms, 50):7.1f} ms   p95 {np.percentile(ms, 95):7.1f} ms   (n = {len(ms)})"


def _wait_all(c, ids: list[str], timeout: float = 900.0) -> dict[str, str]:
    deadline = time.monotonic() + timeout
    while True:
        items = c.get("/api/plans", params={"limit": 500}).json()["items"]
        states = {j["id"]: j["state"] for j in items if j["id"] in set(ids)}
        if all(states.get(i) in FINAL for i in ids) or time.monotonic() > deadline:
            return states
        time.sleep(0.2)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--submissions", type=int, default=100)
    p.add_argument("--polls", type=int, default=300)
    p.add_argument("--plans", type=int, default=20)
    args = p.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="bench-api-")) / "data"
    server = LiveServer(data).start()
    try:
        with server.client() as c:
            sid = upload(c, name="sinusoid.stl", data=sinusoid_mesh_bytes()).json()["id"]
            body = small_scenario(sid)
            c.post("/api/plans", json=body)  # warm-up
            submit, ids = [], []
            for _ in range(args.submissions):
                t0 = time.perf_counter()
                r = c.post("/api/plans", json=body)
                submit.append(time.perf_counter() - t0)
                assert r.status_code == 202, r.text
                ids.append(r.json()["id"])
            poll = []
            for k in range(args.polls):
                t0 = time.perf_counter()
                r = c.get(f"/api/plans/{ids[k % len(ids)]}")
                poll.append(time.perf_counter() - t0)
                assert r.status_code == 200
            for i in ids:  # clear the queue before measuring throughput
                c.post(f"/api/plans/{i}/cancel")
            _wait_all(c, ids)
            rates = {}
            orbit = {**small_scenario(sid), "planner": "orbit"}
            orbit.pop("inspection")
            for label, scenario in (("inspection, 20 landmarks, 2 UAVs", body), ("orbit, 20 landmarks, 2 UAVs", orbit)):
                t0 = time.perf_counter()
                batch = [c.post("/api/plans", json=scenario).json()["id"] for _ in range(args.plans)]
                states = _wait_all(c, batch)
                elapsed = time.perf_counter() - t0
                ok = sum(1 for s in states.values() if s == "succeeded")
                rates[label] = (ok, elapsed)
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
        print(f"bench/api.py: one planning worker, loopback (load average {load}; the machine may be shared)")
        print(f"submission  POST /api/plans      {_percentiles(submit)}")
        print(f"polling     GET /api/plans/{{id}}  {_percentiles(poll)}")
        for label, (ok, elapsed) in rates.items():
            print(
                f"throughput  {label}: {ok}/{args.plans} succeeded in {elapsed:.1f} s = "
                f"{60.0 * ok / elapsed:.1f} plans/min"
            )
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
