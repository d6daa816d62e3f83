"""Figures of the global viewpoint planner against the other planners.

Run: ``.venv/bin/python -m bench.viewpoints [--quick] [--with-inspection] [--skip-scale]
[--structures a,b,...] [--per-option-hovers]``

Prints, per structure and planner (every plan scored by :func:`planner.compare.compare_planners`
with the same camera model, occlusion included): coverage (landmarks at C*), makespan (the
slowest UAV home), the any-planner makespan lower bound and the gap to it, the viewpoint
planner's own stop-and-shoot bound, total path length, photos and compute time; then the
scale case, 20,000 landmarks x 6 UAVs on the wind turbine (target <= 30 s of compute).

Structures: the demo wind turbine, the bridge pier, the hard test shapes of
``tests/support/hard_structures.py`` (open tower, statue, panel field, lattice tower, plant) and the thesis
sinusoid seen with a real camera, each with 4-6 UAVs. ``--with-inspection`` adds the
chapter 7 planner (minutes per structure).

The machine is shared: every line prints the CPU time of the run next to its wall time, and
``os.getloadavg()`` is printed per structure; wall times under load are inflated, the plans
and bounds are not (every solver stage ends on a deterministic limit).

``--per-option-hovers`` flies every chosen option's own hover (``viewpoints.summed_views``
off, as before views were added up); the stop-and-shoot bound is then that problem's.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from planner.compare import compare_planners  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "assets" / "scenarios"

CAMERA = {
    "model": "camera",
    "hfov_deg": 70.0,
    "vfov_deg": 52.0,
    "image_width_px": 4000,
    "max_incidence_deg": 65.0,
    "occlusion": True,
}


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def _hard(name: str, folder: Path) -> str:
    from tests.support import hard_structures

    return str(hard_structures.write(hard_structures.BUILDERS[name](), folder, name))


def cases(folder: Path, quick: bool, summed_views: bool = True) -> dict[str, dict]:
    """Scenario documents per structure (same team, vehicle and camera conventions)."""
    scale = 0.4 if quick else 1.0
    vehicle = {
        "v_max": 3.0,
        "omega_max": 0.8,
        "a_max": 2.0,
        "min_clearance": 3.0,
        "min_separation": 3.0,
        "gimbal_pitch_min_deg": -90.0,
        "gimbal_pitch_max_deg": 30.0,
    }
    turbine = json.loads((SCENARIOS / "wind_turbine_inspection.json").read_text())
    turbine["structure"] = {"path": str(ROOT / "assets" / "wind_turbine.ply")}
    turbine["landmarks"]["count"] = int(5200 * scale)
    bridge = json.loads((SCENARIOS / "bridge_pier_compare.json").read_text())
    bridge["structure"] = {"path": str(ROOT / "assets" / "bridge_pier.ply")}
    bridge["landmarks"]["count"] = int(1500 * scale)
    out = {"wind_turbine": turbine, "bridge_pier": bridge}
    for name, n, lm, standoff in (
        ("open_tower", 6, 3000, 8.0),
        ("statue", 4, 1500, 5.0),
        ("panel_field", 4, 1200, 5.0),
    ):
        out[name] = {
            "structure": {"path": _hard(name, folder)},
            "agents": {"count": n},
            "landmarks": {"count": int(lm * scale), "seed": 0},
            "vehicle": dict(vehicle),
            "perception": {**CAMERA, "standoff_m": standoff},
            "inspection": {"C_star": 1.0, "t_max": 1800.0},
        }
    # Two the planners were not tuned on: a truss the UAVs cannot enter, and a plant of
    # thin pipes, a recess and an overhang (tests/support/hard_structures.py).
    for name, n, lm, standoff, clearance in (("lattice_tower", 4, 3000, 8.0, 3.0), ("plant", 5, 3000, 6.0, 2.5)):
        out[name] = {
            "structure": {"path": _hard(name, folder)},
            "agents": {"count": n},
            "landmarks": {"count": int(lm * scale), "seed": 0},
            "vehicle": {**vehicle, "min_clearance": clearance},
            "perception": {**CAMERA, "standoff_m": standoff},
            "inspection": {"C_star": 1.0, "t_max": 1800.0},
        }
    out["panel_field"]["vehicle"]["min_clearance"] = 1.5
    out["panel_field"]["vehicle"]["min_separation"] = 2.0
    out["statue"]["vehicle"]["min_clearance"] = 2.0
    out["statue"]["vehicle"]["min_separation"] = 2.0
    sinus = json.loads((SCENARIOS / "thesis_ch7_sinusoid.json").read_text())
    sinus["structure"] = {"path": str(ROOT / "assets" / "thesis_sinusoid.ply")}
    sinus["perception"] = {**CAMERA, "standoff_m": 2.0}
    sinus["inspection"] = {"C_star": 1.0, "t_max": 900.0}
    sinus["vehicle"] = {**sinus.get("vehicle", {}), "min_clearance": 0.5, "min_separation": 1.0}
    out["thesis_sinusoid_camera"] = sinus
    for doc in out.values():
        doc["planner"] = "viewpoints"
        if not summed_views:
            doc.setdefault("viewpoints", {})["summed_views"] = False
    return out


def run_case(name: str, doc: dict, planners: tuple[str, ...]) -> list[dict]:
    scenario = load_scenario(doc)
    c_star = float(doc.get("inspection", {}).get("C_star", 2.0))
    t_cpu = time.process_time()
    t_wall = time.perf_counter()
    comparison = compare_planners(scenario, planners=planners, C_star=c_star)
    cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
    rows = comparison["planners"]
    print(
        f"\n## {name}: {comparison['n_landmarks']} landmarks, {comparison['n_agents']} UAVs, C* = {c_star:g} "
        f"({load()}; whole comparison {wall:.0f} s wall, {cpu:.0f} s CPU)"
    )
    if comparison["skipped"]:
        print("skipped:", comparison["skipped"])
    print(
        "| planner | coverage | makespan (s) | lower bound (s) | gap | stop-and-shoot bound (s) | "
        "makespan / stop-and-shoot | path (m) | photos | compute (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        gap = r.get("optimality_gap")
        stop = (r.get("lower_bounds") or {}).get("stop_and_shoot_bound_s")
        ratio = f"{r['mission_time_s'] / stop:.2f}x" if stop else "—"
        print(
            f"| {r['planner']} | {100 * r['coverage_fraction']:.1f} % | {r['mission_time_s']:.0f} | "
            f"{r['lower_bound_s']:.0f} | {'—' if gap is None else f'+{100 * gap:.0f} %'} | "
            f"{'—' if stop is None else f'{stop:.0f}'} | "
            f"{ratio} | "
            f"{r['total_path_length_m']:.0f} | "
            f"{r['photos']} | {r['compute_time_s']:.1f} |"
        )
    return rows


def scale_case(summed_views: bool = True) -> None:
    """20k landmarks x 6 UAVs on the turbine: compute time of the viewpoint planner."""
    from planner.plan import run_plan

    doc = json.loads((SCENARIOS / "wind_turbine_inspection.json").read_text())
    doc["structure"] = {"path": str(ROOT / "assets" / "wind_turbine.ply")}
    doc["planner"] = "viewpoints"
    doc["landmarks"]["count"] = 20_000
    if not summed_views:
        doc.setdefault("viewpoints", {})["summed_views"] = False
    scenario = load_scenario(doc)
    t_cpu, t_wall = time.process_time(), time.perf_counter()
    result = run_plan(scenario)
    cpu, wall = time.process_time() - t_cpu, time.perf_counter() - t_wall
    vp = result.extra["viewpoints"]
    print(f"\n## scale: wind turbine, {result.n_landmarks} landmarks x {len(result.agents)} UAVs ({load()})")
    print(
        f"compute {wall:.1f} s wall, {cpu:.1f} s CPU (target <= 30 s); stages {json.dumps({k: round(v, 2) for k, v in vp['timing'].items()})}"
    )
    print(
        f"coverage {100 * result.coverage_fraction:.1f} %, completed {result.completed}, "
        f"{vp['n_candidates']} candidates, {vp['n_selected']} viewpoints, makespan "
        f"{result.extra['mission_time_s']:.0f} s, lower bound {result.extra['lower_bound_s']:.0f} s, "
        f"stop-and-shoot bound {result.extra['lower_bounds']['stop_and_shoot_bound_s']:.0f} s, "
        f"unreachable {len(result.extra['unreachable_landmarks'])}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer landmarks (40 %)")
    parser.add_argument("--with-inspection", action="store_true", help="also run the chapter 7 planner")
    parser.add_argument("--skip-scale", action="store_true", help="skip the 20k x 6 compute case")
    parser.add_argument("--structures", default="", help="comma-separated subset of the structures")
    parser.add_argument(
        "--per-option-hovers", action="store_true", help="each option hovers its own time (summed_views off)"
    )
    args = parser.parse_args(argv)
    planners = ("orbit", "viewpoints") + (("inspection",) if args.with_inspection else ())
    with tempfile.TemporaryDirectory() as tmp:
        all_cases = cases(Path(tmp), args.quick, summed_views=not args.per_option_hovers)
        chosen = [s for s in args.structures.split(",") if s] or list(all_cases)
        for name in chosen:
            run_case(name, all_cases[name], planners)
    if not args.skip_scale:
        scale_case(summed_views=not args.per_option_hovers)


if __name__ == "__main__":
    main()
