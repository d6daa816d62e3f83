"""The chapter 7 inspection planner with and without the viewpoint plan's warm start.

Run: ``.venv/bin/python -m bench.warmstart [--full] [--structures a,b,...]``

Prints, per structure (the cases of :mod:`bench.viewpoints`, 40 % of their landmarks unless
``--full``), every plan scored by :func:`planner.compare.compare_planners` with the same
camera and occlusion: the ``viewpoints`` plan, the ``inspection`` planner as the thesis has it
(``inspection.warm_start`` false) and warm-started (true: each UAV takes the viewpoint plan's
order as its pose goals, the cloud scheme kept); coverage, makespan (slowest UAV home), the
warm start's makespan over the viewpoint plan's (issue 17's target: <= 1.3), path length,
compute time (CPU and wall, with the load average: the machine may be shared) and the safety
limits the scorer checks on every sample (clearance, separation, altitude, speed,
acceleration: "ok", else the rules violated; turn rate and gimbal band are asserted by the
warm-start tests).
"""

from __future__ import annotations

import argparse
import copy
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from bench.viewpoints import cases, load  # noqa: E402
from planner.compare import compare_planners  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402

DEFAULT_STRUCTURES = ("panel_field", "statue", "thesis_sinusoid_camera", "open_tower")


def run(name: str, doc: dict) -> None:
    c_star = float(doc.get("inspection", {}).get("C_star", 2.0))
    rows = {}
    for label, planners, warm in (
        ("viewpoints + inspection (thesis)", ("viewpoints", "inspection"), False),
        ("inspection (warm start)", ("inspection",), True),
    ):
        variant = copy.deepcopy(doc)
        variant.setdefault("inspection", {})["warm_start"] = warm
        t_cpu, t_wall = time.process_time(), time.perf_counter()
        comparison = compare_planners(load_scenario(variant), planners=planners, C_star=c_star)
        cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
        for row in comparison["planners"]:
            key = "inspection (warm start)" if warm else row["planner"]
            rows[key] = row
        print(f"  {label}: {wall:.0f} s wall, {cpu:.0f} s CPU; {load()}", flush=True)
    print(f"\n## {name}: {comparison['n_landmarks']} landmarks, {comparison['n_agents']} UAVs, C* = {c_star:g}")
    print("| planner | coverage | makespan (s) | / viewpoints | path (m) | compute (s) | safety |")
    print("|---|---|---|---|---|---|---|")
    reference = rows["viewpoints"]["mission_time_s"]
    for key in ("viewpoints", "inspection", "inspection (warm start)"):
        r = rows[key]
        print(
            f"| {key} | {100 * r['coverage_fraction']:.1f} % | {r['mission_time_s']:.0f} | "
            f"{r['mission_time_s'] / reference:.2f} | {r['total_path_length_m']:.0f} | {r['compute_time_s']:.1f} | "
            f"{_safety(r)} |",
            flush=True,
        )


def _safety(row: dict) -> str:
    """ "ok", or the safety rules the scorer found violated on the samples."""
    rules = sorted({v["rule"] for v in row.get("violations") or []})
    return "ok" if not rules else ", ".join(rules)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="all the landmarks of bench.viewpoints' cases")
    parser.add_argument("--structures", default=",".join(DEFAULT_STRUCTURES), help="comma-separated structures")
    args = parser.parse_args(argv)
    print(load())
    with tempfile.TemporaryDirectory() as tmp:
        all_cases = cases(Path(tmp), quick=not args.full)
        for name in [s for s in args.structures.split(",") if s]:
            run(name, all_cases[name])


if __name__ == "__main__":
    main()
