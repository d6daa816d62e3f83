"""Flight-ready missions on hard structures (issue 16): plan, export in every format, report.

Run: ``python -m bench.missions [--quick] [--structures a,b,...] [--no-point-clouds | --point-clouds-only]
[--turbine-landmarks N] [--plans DIR] [--mission JSON]``

``--mission JSON`` overrides mission settings for every export (e.g.
``'{"gimbal_pitch_tolerance": 0, "speed_step": 0}'``: every planned pitch and speed commanded).

``--plans DIR`` keeps each structure's files and plan in ``DIR`` and reuses a plan found there
(its planning CPU is then not measured): export timings can be repeated without planning again.

For each structure of ``tests/support/hard_structures.py`` (an open-based tower below z = 0,
a statue, a field of thin panels, a bridge with a deck underside, the ~99 m turbine at 20k
landmarks) and, unless ``--no-point-clouds``, point-cloud versions of the four hard
structures (a simulated terrestrial LiDAR survey of :func:`tests.support.scans.lidar_scan`:
6 stations, range noise, shadows, 1 % outliers, the ground plane at the structure's base,
written as a PLY point cloud with each point's station), the inspection planner plans with
4 UAVs and default mission settings; then every format x firmware is built and validated (the
exporter's own rules) and its missions are summarised (:mod:`planner.export.summary`).

Prints per structure: camera coverage (same model for all), whether the plan completed, the
simulated mission time of the plan and the flown makespan of the exported missions (the first
format's, then every format's: the item caps cut MAVLink and Litchi missions into more
sorties), sorties per format, photos passed in flight (not stopped at) per format, mission items per
format (all sorties / the largest sortie), peak acceleration and jerk of the planner's samples (finite differences) and of
the time-parametrised missions, min AGL / clearance / separation of the missions, and the
planner's safety flags. CPU time (``time.process_time``) and the load average are printed
with every row: the machine is shared, wall times under load mean little.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from planner.export import GeoReference, format_module, render_missions  # noqa: E402
from planner.export.pipeline import load_plan_dir  # noqa: E402
from planner.export.summary import EXPORT_TARGETS, _target_name, mission_summary  # noqa: E402
from planner.mission import MissionError  # noqa: E402
from planner.plan import run_plan  # noqa: E402
from planner.scenario import ScenarioError, load_scenario, write_result  # noqa: E402
from tests.support import hard_structures as hs  # noqa: E402
from tests.support.scans import lidar_scan, write_ply  # noqa: E402

STRUCTURES = {
    "open_tower": (hs.open_tower, 1500),
    "statue": (hs.statue, 1200),
    "panel_field": (hs.panel_field, 600),
    "bridge": (hs.bridge, 1500),
    "turbine": (hs.turbine, 20000),
}
"""name: (mesh builder, landmarks)."""
POINT_CLOUDS = ("open_tower", "statue", "panel_field", "bridge")
HOME = (47.3769, 8.5417, 408.0)


def scenario(path: Path, landmarks: int, *, clearance: float, standoff: float) -> dict:
    return {
        "planner": "inspection",
        "structure": {"path": str(path)},
        "agents": {"count": 4},
        "landmarks": {"count": landmarks, "seed": 0},
        "vehicle": {"v_max": 3.0, "omega_max": 0.8, "a_max": 2.0, "min_clearance": clearance, "min_separation": 4.0},
        "perception": {
            "model": "camera",
            "hfov_deg": 70.0,
            "vfov_deg": 52.0,
            "standoff_m": standoff,
            "min_distance_m": clearance,
            "max_distance_m": 2.0 * standoff,
            "max_incidence_deg": 70.0,
            "occlusion": True,
        },
        "inspection": {"C_star": 2.0, "dt": 0.2, "t_max": 2400.0, "return_home": True},
    }


def write_structure(name: str, folder: Path, point_cloud: bool) -> Path:
    mesh = STRUCTURES[name][0]()
    if not point_cloud:
        return hs.write(mesh, folder, name)
    scan = lidar_scan(mesh, stations=6, points=150_000, seed=0, ground_z=float(mesh.bounds[0][2]))
    path = folder / f"{name}_scan.ply"
    write_ply(scan, path)
    return path


def bench_structure(name: str, folder: Path, *, point_cloud: bool, landmarks: int, mission: dict | None = None) -> dict:
    size = float(np.max(np.ptp(STRUCTURES[name][0]().bounds, axis=0)))  # of the structure, not the scan's site
    clearance, standoff = (5.0, 10.0) if size > 50 else (2.0, 6.0)
    cpu0 = time.process_time()
    if (folder / "plan" / "result.json").is_file() and (folder / "plan" / "landmarks.txt").read_text() == str(
        landmarks
    ):
        summary = json.loads((folder / "plan" / "result.json").read_text())
        result = SimpleNamespace(
            coverage_fraction=summary["coverage_fraction"],
            completed=summary["completed"],
            t_complete=summary["t_complete"],
            agents=summary["agents"],
            extra={"safety_violations": summary.get("safety_violations", [])},
        )
        plan_cpu = float("nan")  # reused
    else:
        path = write_structure(name, folder, point_cloud)
        (folder / "scenario.json").write_text(
            json.dumps(scenario(path, landmarks, clearance=clearance, standoff=standoff))
        )
        result = run_plan(load_scenario(folder / "scenario.json"))
        write_result(result, folder / "plan")
        (folder / "plan" / "landmarks.txt").write_text(str(landmarks))
        plan_cpu = time.process_time() - cpu0
    row = {
        "structure": name + (" (point cloud)" if point_cloud else ""),
        "landmarks": landmarks,
        "coverage": result.coverage_fraction,
        "completed": result.completed,
        "t_plan_s": result.t_complete,
        "plan_cpu_s": plan_cpu,
        "planner_peak_accel": max(a["peak_accel_mps2"] for a in result.agents),
        "planner_peak_jerk": max(a["peak_jerk_mps3"] for a in result.agents),
        "planner_flags": sorted({v["rule"] for v in result.extra.get("safety_violations", [])}),
        "sorties": {},
        "errors": {},
    }
    cpu0 = time.process_time()
    for fmt, fw in EXPORT_TARGETS:
        key = _target_name(fmt, fw)
        try:
            _, missions, cfg, surface = load_plan_dir(folder / "plan", fmt=fmt, firmware=fw, mission=mission)
            geo = None if fmt in ("csv", "json") else GeoReference(*HOME)
            render_missions(missions, fmt, geo=geo, config=cfg, surface=surface, firmware=fw)
        except (MissionError, ScenarioError) as exc:
            row["errors"][key] = str(exc)
            continue
        summary = mission_summary(missions, cfg, surface, built_for=key)
        sorties = [r for u in summary["uavs"] for r in u["sorties"]]
        row["sorties"][key] = sum(m.n_sorties for m in missions)
        row.setdefault("mission_makespan_s", max(m.duration for m in missions))
        row.setdefault("makespans", {})[key] = max(m.duration for m in missions)
        photos = np.concatenate([m.photo for m in missions])
        passed = np.concatenate([m.photo & (m.v_junction > 1e-9) for m in missions])
        row.setdefault("photos_passed", {})[key] = (int(passed.sum()), int(photos.sum()))
        row["mission_peak_accel"] = max(row.get("mission_peak_accel", 0.0), max(r["peak_accel_mps2"] for r in sorties))
        row["mission_peak_jerk"] = max(row.get("mission_peak_jerk", 0.0), max(r["peak_jerk_mps3"] for r in sorties))
        row["min_agl"] = min(r["min_agl_m"] for r in sorties)
        row["min_clearance"] = min(r["min_clearance_m"] for r in sorties if r["min_clearance_m"] is not None)
        seps = [r["min_separation_m"] for r in sorties if r["min_separation_m"] is not None]
        row["min_separation"] = min(seps) if seps else None
        counts = [
            format_module(fmt).item_count(m.sortie_mission(s), firmware=fw, config=cfg)
            for m in missions
            for s in range(m.n_sorties)
        ]
        assert max(counts) <= (format_module(fmt).limits(fw).max_items or 1e9)
        row.setdefault("items", {})[key] = (sum(counts), max(counts))
    row["export_cpu_s"] = time.process_time() - cpu0
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small landmark counts, no turbine, no point clouds")
    ap.add_argument("--structures", default=",".join(STRUCTURES), help="comma-separated subset")
    ap.add_argument("--no-point-clouds", action="store_true")
    ap.add_argument("--point-clouds-only", action="store_true", help="only the scans of the structures named")
    ap.add_argument("--turbine-landmarks", type=int, default=STRUCTURES["turbine"][1])
    ap.add_argument("--plans", type=Path, default=None, help="keep (and reuse) the structures' plans here")
    ap.add_argument("--mission", type=json.loads, default=None, help="mission settings (JSON object) for every export")
    args = ap.parse_args(argv)
    names = [n for n in args.structures.split(",") if n]
    jobs = []
    for name in names:
        if name not in STRUCTURES:
            ap.error(f"unknown structure {name!r} (known: {', '.join(STRUCTURES)})")
        if args.quick and name == "turbine":
            continue
        count = args.turbine_landmarks if name == "turbine" else STRUCTURES[name][1]
        if not args.point_clouds_only:
            jobs.append((name, False, count // 4 if args.quick else count))
    if not (args.quick or args.no_point_clouds):
        jobs += [(name, True, STRUCTURES[name][1]) for name in names if name in POINT_CLOUDS]
    with tempfile.TemporaryDirectory() as tmp:
        for name, cloud, count in jobs:
            folder = (args.plans or Path(tmp)) / (name + ("_cloud" if cloud else ""))
            folder.mkdir(parents=True, exist_ok=True)
            try:
                row = bench_structure(name, folder, point_cloud=cloud, landmarks=count, mission=args.mission)
            except (ScenarioError, ValueError) as exc:  # InputError is a ValueError: a refused scan, reported
                print(f"{name}{' (point cloud)' if cloud else ''}: not planned: {exc}", flush=True)
                continue
            load = os.getloadavg()[0]
            sorties = ", ".join(f"{k} {v}" for k, v in row["sorties"].items())
            print(
                f"{row['structure']}: {row['landmarks']} landmarks, coverage {100 * row['coverage']:.1f} %, "
                f"completed {row['completed']}, plan t = {row['t_plan_s']} s, missions makespan "
                f"{row.get('mission_makespan_s', float('nan')):.0f} s",
                flush=True,
            )
            print(f"  sorties per format: {sorties}")
            spans = ", ".join(f"{k} {v:.0f}" for k, v in row.get("makespans", {}).items())
            print(f"  makespan per format (s): {spans}")
            passed = ", ".join(f"{k} {a}/{b}" for k, (a, b) in row.get("photos_passed", {}).items())
            print(f"  photos passed in flight / photos: {passed}")
            items = ", ".join(f"{k} {a}/{b}" for k, (a, b) in row.get("items", {}).items())
            print(f"  items all sorties / largest sortie: {items}")
            for key, err in row["errors"].items():
                print(f"  {key}: refused: {err}")
            print(
                f"  planner samples: peak a {row['planner_peak_accel']:.1f} m/s^2, jerk "
                f"{row['planner_peak_jerk']:.0f} m/s^3, flags {row['planner_flags'] or 'none'}"
            )
            if "mission_peak_accel" in row:
                print(
                    f"  missions: peak a {row['mission_peak_accel']:.2f} m/s^2, jerk {row['mission_peak_jerk']:.0f} "
                    f"m/s^3 (speed profile at 0.1 s), min AGL {row['min_agl']:.2f} m, clearance "
                    f"{row['min_clearance']:.2f} m, separation {row['min_separation']} m"
                )
            print(
                f"  CPU: plan {row['plan_cpu_s']:.1f} s, build+validate all formats {row['export_cpu_s']:.1f} s; "
                f"load average {load:.2f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
