"""Seed §6.9-6.10 (Figs 6.3-6.12): event-triggered anisotropic coverage.

The seed's numbers here are the conditions of a generalized Voronoi tessellation
(def. 6.1: zero position and orientation gradients, no landmark owned by an agent that
perceives it worse than another) at the end of the planar run, a nondecreasing team
coverage, and the final positions of the two-UAV experiment. The partition snapshots are
captured from the planner's progress events (``landmark_owner``) at the seed's instants.
The planar lab experiment of §6.10 (Figs 6.8-6.9) prints no number: its scenario
(``thesis_ch6_lab_planar``: 500 tiles on 5 m x 4 m, 4 agents, 180 s) reuses the §6.9
planar settings for what the seed leaves out (it says the experiment's constants "may
differ slightly"), and its residuals go to ``summary.json`` without a report row.
"""

from __future__ import annotations

import json
import time
from typing import Any
from pathlib import Path

import numpy as np

from planner.thesis import figures
from planner.thesis.rows import row, write_json
from planner.plan import build_problem, run_plan
from planner.scenario import load_scenario

CHAPTER = "6"
SCENARIOS = Path(__file__).resolve().parents[2] / "assets" / "scenarios"
PLANAR_SNAPSHOTS = ((0.0, 0.2, 0.5, 1.0, 2.0), (5.0, 10.0, 15.0, 20.0, 25.0), (30.0, 40.0, 50.0, 75.0, 105.0))
CYLINDER_SNAPSHOTS = (0.0, 5.0, 25.0, 50.0, 85.0, 100.0)
LAB_SNAPSHOTS = ((0.0, 18.0), (80.0, 180.0))
"""Instants of the seed's Figs 6.8 (start, 18 s) and 6.9 (80 s, 180 s), planar lab experiment."""
EXPERIMENT_FINAL = np.array([[0.0, 1.3, 0.68], [0.5, -1.7, 0.8]])
"""Final positions of the two agents in the seed's §6.10 experiment, m."""


def run_scenario(name: str, *, t_final: float | None = None, snapshot_times=()) -> tuple:
    """Plan ``assets/scenarios/NAME.json`` (optionally shortened); returns the result
    summary, the partition snapshots closest to ``snapshot_times`` and the landmarks."""

    data = json.loads((SCENARIOS / f"{name}.json").read_text())
    cov = data.setdefault("coverage", {})
    if t_final is not None:
        cov["t_final"] = t_final
    cov["progress_every_s"] = 0.1
    scenario = load_scenario(data, base_dir=str(SCENARIOS))
    wanted = sorted(t for t in snapshot_times if t <= cov.get("t_final", 100.0) + 1e-9)
    snaps: list[dict] = []

    def grab(event: dict) -> None:
        if len(snaps) < len(wanted) and event["t"] >= wanted[len(snaps)] - 1e-6 and "landmark_owner" in event:
            snaps.append(
                {
                    "t": event["t"],
                    "owner": list(event["landmark_owner"]),
                    "p": [a["p"] for a in event["agents"]],
                    "n": [a["n"] for a in event["agents"]],
                }
            )

    result = run_plan(scenario, progress=grab)
    problem_q = build_problem(scenario).q
    return result, snaps, problem_q


def _residual_rows(label: str, res) -> list[dict]:
    vr = res.extra["voronoi_residuals"]
    tol = res.extra["voronoi_tolerances"]
    gp = (
        float(np.max(vr["grad_position_per_landmark"]))
        if np.ndim(vr["grad_position_per_landmark"])
        else float(vr["grad_position_per_landmark"])
    )
    go = (
        float(np.max(vr["grad_orientation_per_landmark"]))
        if np.ndim(vr["grad_orientation_per_landmark"])
        else float(vr["grad_orientation_per_landmark"])
    )
    return [
        row(
            CHAPTER,
            f"{label}: max position gradient per landmark at the end",
            0.0,
            gp,
            f"def. 6.1 (i); seed: 0 'within numerical accuracy'; project tolerance {tol}",
            kind="zero",
            unit="1/m",
        ),
        row(
            CHAPTER, f"{label}: max orientation gradient per landmark at the end", 0.0, go, "def. 6.1 (ii)", kind="zero"
        ),
        row(
            CHAPTER,
            f"{label}: misassigned landmarks at the end",
            0.0,
            float(vr["misassigned"]),
            "def. 6.1 (iii)",
            kind="zero",
        ),
    ]


def _draw_3d(res, snaps, q, out: Path, snapshot_fig: tuple[str, str], coverage_fig: tuple[str, str]) -> list[Path]:
    """3-D snapshots and the coverage curves of one run (file name, title each)."""
    h = res.history
    return [
        figures.coverage_snapshots_3d(q, snaps, out / snapshot_fig[0], snapshot_fig[1]),
        figures.coverage_over_time(h["t"], h["gamma"], h["gamma_per_agent"], out / coverage_fig[0], coverage_fig[1]),
    ]


def _lab_planar(out: Path, summary: dict) -> list[Path]:
    """§6.10 planar lab experiment (Figs 6.8-6.9, 500 tiles on 5 m x 4 m, 180 s; about 9 s
    of CPU, so quick mode runs it too). The seed prints no number for it: its Voronoi
    residuals, coverage and snapshot poses go to ``summary.json`` only."""
    res, snaps, q = run_scenario("thesis_ch6_lab_planar", snapshot_times=[t for g in LAB_SNAPSHOTS for t in g])
    paths = []
    for k, group in enumerate(LAB_SNAPSHOTS):
        sel = [s for s in snaps if any(abs(s["t"] - g) < 0.11 for g in group)]
        if sel:
            paths.append(
                figures.partition_snapshots(
                    q,
                    sel,
                    out / f"fig6_{8 + k}_lab_partition.png",
                    f"Planar lab experiment, partition snapshots (seed Fig. 6.{8 + k})",
                    tile=5.0 / 25,
                )
            )
    h = res.history
    paths.append(
        figures.coverage_over_time(
            h["t"], h["gamma"], h["gamma_per_agent"], out / "lab_planar_coverage.png", "Planar lab: coverage"
        )
    )
    summary["lab_planar"] = {
        "landmarks": len(q),
        "voronoi_residuals": res.extra["voronoi_residuals"],
        "voronoi_tolerances": res.extra["voronoi_tolerances"],
        "converged": res.extra["converged"],
        "gamma_final": res.extra["gamma_final"],
        "max_flow_drop_relative": res.extra["max_flow_drop_relative"],
        "communications": res.extra["communications"],
        "snapshot_times": [s["t"] for s in snaps],
        "snapshot_positions": {f"{s['t']:.1f}": s["p"] for s in snaps},
        "landmarks_per_agent": {
            f"{s['t']:.1f}": np.bincount(np.asarray(s["owner"]), minlength=len(s["p"])) for s in snaps
        },
    }
    return paths


def run(out: Path, quick: bool = False) -> dict:
    """Planar run (the seed's, about 10 s of CPU) and planar lab experiment (about 9 s) in both modes;
    cylinder and two-UAV experiment in full mode only."""
    out.mkdir(parents=True, exist_ok=True)
    cpu0 = time.process_time()
    rows: list = []
    paths: list = []
    summary: dict[str, Any] = {}
    planar_t = None
    times = [t for group in PLANAR_SNAPSHOTS for t in group]
    res, snaps, q = run_scenario("thesis_ch6_planar", t_final=planar_t, snapshot_times=times)
    for k, group in enumerate(PLANAR_SNAPSHOTS):
        sel = [s for s in snaps if any(abs(s["t"] - g) < 0.11 for g in group)]
        if sel:
            paths.append(
                figures.partition_snapshots(
                    q,
                    sel,
                    out / f"fig6_{3 + k}_planar_partition.png",
                    f"Planar surveillance, partition snapshots (seed Fig. 6.{3 + k})",
                    tile=6.0 / 25,
                )
            )
    h = res.history
    paths.append(
        figures.coverage_over_time(
            h["t"],
            h["gamma"],
            h["gamma_per_agent"],
            out / "planar_coverage.png",
            "Planar surveillance: coverage per agent and team",
        )
    )
    summary["planar"] = {
        "voronoi_residuals": res.extra["voronoi_residuals"],
        "converged": res.extra["converged"],
        "t_converged": res.t_complete,
        "gamma_final": res.extra["gamma_final"],
        "max_flow_drop_relative": res.extra["max_flow_drop_relative"],
        "communications": res.extra["communications"],
        "simulated_s": res.extra["simulated_s"],
        "snapshot_times": [s["t"] for s in snaps],
    }
    rows += _residual_rows("planar", res)
    rows.append(
        row(
            CHAPTER,
            "planar: largest relative drop of Gamma over the run",
            0.0,
            float(res.extra["max_flow_drop_relative"]),
            "seed: Gamma nondecreasing",
            kind="zero",
        )
    )
    paths += _lab_planar(out, summary)
    if not quick:
        res, snaps, q = run_scenario("thesis_ch6_cylinder", snapshot_times=CYLINDER_SNAPSHOTS)
        paths += _draw_3d(
            res,
            snaps,
            q,
            out,
            ("fig6_6_cylinder_snapshots.png", "Cylinder surveillance, snapshots (seed Fig. 6.6)"),
            ("fig6_7_cylinder_coverage.png", "Cylinder: coverage per agent and team (seed Fig. 6.7)"),
        )
        summary["cylinder"] = {
            "voronoi_residuals": res.extra["voronoi_residuals"],
            "converged": res.extra["converged"],
            "gamma_final": res.extra["gamma_final"],
            "max_flow_drop_relative": res.extra["max_flow_drop_relative"],
        }
        rows.append(
            row(
                CHAPTER,
                "cylinder: largest relative drop of Gamma over the run",
                0.0,
                float(res.extra["max_flow_drop_relative"]),
                "seed Fig. 6.7: Gamma nondecreasing",
                kind="zero",
            )
        )
        res, snaps, q = run_scenario("thesis_ch6_experiment", snapshot_times=(0.0, 30.0))
        # the surveillance poses the coverage flow ended at (the trajectories then fly home)
        final = np.array([st["p"] for st in sorted(res.extra["stations"], key=lambda st: st["agent"])])
        paths += _draw_3d(
            res,
            snaps,
            q,
            out,
            ("fig6_10_experiment_poses.png", "Two-UAV experiment: start and final poses (seed Figs 6.10-6.11)"),
            ("fig6_12_experiment_coverage.png", "Two-UAV experiment: coverage per agent and team (seed Fig. 6.12)"),
        )
        # match the seed's agents to ours by distance from the cylinder axis
        r_seed = np.linalg.norm(EXPERIMENT_FINAL[:, :2], axis=1)
        r_ours = np.linalg.norm(final[:, :2], axis=1)
        order = np.argsort(r_ours)[np.argsort(np.argsort(r_seed))]
        summary["experiment"] = {"final_positions": final, "seed_final_positions": EXPERIMENT_FINAL}
        r_pair, z_pair = np.sort(r_ours), final[:, 2]
        expl = (
            f"project: the two agents end {r_pair[0]:.2f} / {r_pair[1]:.2f} m from the axis at heights "
            f"{z_pair.min():.2f} / {z_pair.max():.2f} m, the symmetric equilibrium of two identical footprints "
            "(D* = 1.3) around the cylinder, level with the middle of the 0.5-1.1 m landmark band. The seed's "
            "poses (1.30 / 1.77 m, 0.68 / 0.80 m) are asymmetric: a real flight (NEO flying both trajectories "
            "in turn, motion capture, ground effect and attitude errors as the seed says), its own gains "
            "and landmark scan; here the scenario's chosen gains, 400 sampled landmarks and barriers"
        )
        summary["experiment"]["symmetry"] = {
            "distance_ratio": float(r_pair[1] / r_pair[0]),
            "height_spread_m": float(np.ptp(z_pair)),
        }
        for k in range(2):
            rows.append(
                row(
                    CHAPTER,
                    f"experiment agent {k + 1}: final distance from the cylinder axis",
                    r_seed[k],
                    float(r_ours[order[k]]),
                    expl,
                    unit="m",
                )
            )
            rows.append(
                row(
                    CHAPTER,
                    f"experiment agent {k + 1}: final height",
                    EXPERIMENT_FINAL[k, 2],
                    float(final[order[k], 2]),
                    expl,
                    unit="m",
                )
            )
    summary["cpu_s"] = time.process_time() - cpu0
    write_json(out / "summary.json", summary)
    return {"rows": rows, "summary": summary, "figures": [p.name for p in paths]}
