"""Asynchronous (one OS process per UAV, Redis repository) vs in-process chapter 7 run.

Run: ``.venv/bin/python -m bench.distributed [SCENARIO.json] [--speedups 10 15 20 30]
[--delays 0 0.5 1 1.5] [--redis redis://HOST:PORT/N]``

Default scenario: assets/scenarios/thesis_ch7_sinusoid.json (seed sec. 7.6). Without
``--redis`` a private redis-server is started on a free loopback port. Prints, for both
runs, the cloud accesses per agent and the completion time:

- in-process: simulated time at which the repository's estimate reached 0;
- asynchronous: each agent's *local* (simulated) time when it learned completion, the
  wall-clock seconds from mission creation (and from the first agent's first step) to the
  access that zeroed the repository, and the latter times the slowest speed-up (a
  real-time equivalent when the speed-ups are equal and there are no start delays).

Wall times are inflated when the machine is shared: the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from planner.distributed.agent import load_problem, open_mission  # noqa: E402
from planner.distributed.observer import MissionObserver  # noqa: E402
from planner.plan import run_plan  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402


def _in_process(path: Path) -> dict:
    result = run_plan(load_scenario(path))
    return {
        "completed": result.completed,
        "t_complete": result.t_complete,
        "accesses": [a["cloud_accesses"] for a in result.agents],
        "wall_time_s": result.wall_time_s,
    }


def _distributed(url: str, path: Path, speedups, delays, folder: Path) -> dict:
    problem, config, model, _ = load_problem(path)
    n = len(problem.starts)
    mission = f"bench-{uuid.uuid4().hex[:8]}"
    repo = open_mission(url, mission, problem.q, problem.m, config.C_star, n_agents=n, dt=config.dt)
    obs = MissionObserver(repo, problem.q, problem.m, model, config.C_star, n_agents=n)
    procs = []
    for i in range(n):
        cmd = [
            sys.executable,
            "-m",
            "planner.cli",
            "agent",
            str(path),
            "--repository",
            url,
            "--mission",
            mission,
            "--agent",
            str(i),
            "--speedup",
            repr(float(speedups[i % len(speedups)])),
            "--start-delay",
            repr(float(delays[i % len(delays)])),
            "--report",
            str(folder / f"a{i}.json"),
        ]
        procs.append(subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    summary = obs.follow(timeout=1800)
    for p in procs:
        p.wait()
    reports = [json.loads((folder / f"a{i}.json").read_text()) for i in range(n)]
    repo.delete()
    return {"summary": summary, "reports": reports}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "assets/scenarios/thesis_ch7_sinusoid.json"))
    ap.add_argument("--speedups", type=float, nargs="+", default=[10.0, 15.0, 20.0, 30.0])
    ap.add_argument("--delays", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5])
    ap.add_argument("--redis", default=None, help="use this server instead of a private one")
    args = ap.parse_args()
    path = Path(args.scenario).resolve()
    print(f"scenario {path.name}; load average {os.getloadavg()}")
    local = _in_process(path)
    print(
        f"in-process : completed={local['completed']} t_complete={local['t_complete']:.1f} s (simulated), "
        f"accesses per agent {local['accesses']}, wall {local['wall_time_s']:.2f} s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        if args.redis:
            run = _distributed(args.redis, path, args.speedups, args.delays, Path(tmp))
        else:
            from tests.support.redis_server import redis_server

            with redis_server() as url:
                run = _distributed(url, path, args.speedups, args.delays, Path(tmp))
    s, reports = run["summary"], run["reports"]
    t_done = [r["t_done"] for r in reports]
    print(
        f"distributed: completed={s['completed']} invariant_holds={s['invariant_holds']} "
        f"({s['invariant_checks']} checks, min slack {s['invariant_min_slack']:.3g}), "
        f"accesses per agent {[r['cloud_accesses'] for r in reports]}"
    )
    print(f"             speed-ups {args.speedups}, start delays {args.delays} s")
    print(
        f"             local completion times {[None if t is None else round(t, 1) for t in t_done]} s "
        f"(each agent's own clock)"
    )
    busy = s["t_complete"] - s["t_first_pose"]
    print(
        f"             cloud zero {s['t_complete']:.2f} s wall after mission creation, {busy:.2f} s after the "
        f"first agent's first step (x min speed-up {min(args.speedups)} = {busy * min(args.speedups):.1f} s)"
    )
    print(
        f"             true coverage {100 * s['coverage_fraction']:.1f} %, final cloud estimate "
        f"{s['E_cloud_final']}; load average {os.getloadavg()}"
    )


if __name__ == "__main__":
    main()
