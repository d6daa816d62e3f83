"""Where the viewpoint planner's gap to its stop-and-shoot bound lies, per structure.

Run: ``.venv/bin/python -m bench.viewpoints_gap [--structures a,b,...]`` (the quick cases of
:mod:`bench.viewpoints`).

The makespan (slowest UAV home) is split into what the team does -- hover and flight
(everything else: legs rest to rest, climbs, separation waits), summed over the UAVs -- and
set against the tour-and-cover LP that gives the bound (``W(n*) / n*``: its hover and its
travel, with the LP's fractional count of stops; hover and stops from its last solve). A plan well balanced over its UAVs has a
makespan near the team's sum / N; what is left is then hover (plan vs LP) and travel (plan vs
LP). Prints CPU time and the load average per structure: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.viewpoints import cases, load  # noqa: E402
from planner.plan import run_plan  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--structures", default="", help="comma-separated subset of the structures")
    args = parser.parse_args(argv)
    limits = []
    print(
        "| structure | coverage | makespan (s) | team sum / N (s) | bound (s) | plan hover / LP hover (s) | "
        "plan flight / LP travel (s) | plan stops / LP stops | CPU (s) | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        docs = cases(Path(tmp), True)
        chosen = [s for s in args.structures.split(",") if s] or list(docs)
        for name in chosen:
            t_cpu = time.process_time()
            result = run_plan(load_scenario(docs[name]))
            cpu = time.process_time() - t_cpu
            vp = result.extra["viewpoints"]
            cover = vp["cover"]
            N = len(result.agents)
            team = sum(a["flight_time_s"] for a in result.agents)
            hover = vp["hover_s_total"]
            work = np.asarray(cover.get("tour_bound_work_s") or [np.nan] * N)
            n_star = int(np.nanargmin(work / np.arange(1, N + 1))) + 1 if np.isfinite(work).any() else N
            lp_hover = float(cover.get("tour_bound_hover_s", np.nan))
            print(
                f"| {name} | {100 * result.coverage_fraction:.1f} % | {result.extra['mission_time_s']:.0f} | "
                f"{team / N:.0f} | {result.extra['lower_bounds']['stop_and_shoot_bound_s']:.0f} | "
                f"{hover:.0f} / {lp_hover:.0f} | {team - hover:.0f} / {work[n_star - 1] - lp_hover:.0f} | "
                f"{vp['n_selected']} / {cover.get('tour_bound_stops', float('nan')):.0f} | {cpu:.0f} | {load()} |"
            )
            timing = vp["timing"]
            limits.append(
                f"| {name} | {vp['routing_iterations']} ({vp['routing_time_stopped']} by the clock), "
                f"{timing['routing_s']:.1f} s | {cover.get('lp_stopped_by', '—')}, {cover.get('lp_rounds', 0)} rounds | "
                f"{', '.join(cover.get('ilp_status', [])) or '—'}, {cover.get('ilp_wall_time_s', 0.0):.1f} s | "
                f"{'clock' if cover.get('tour_bound_time_limited') else 'done'}, "
                f"{cover.get('tour_bound_iterations', 0)} iterations, {timing.get('tour_bound_s', 0.0):.1f} s |"
            )
    # What ended each solver stage: only a stage ended by the clock makes the plan or the bound
    # depend on the machine's speed and load.
    print("\n| structure | VRP iterations per solve, routing wall | cover LP | ILP | tour-and-cover LP |")
    print("|---|---|---|---|---|")
    print("\n".join(limits))


if __name__ == "__main__":
    main()
