"""Seed §7.6 (Figs 7.5-7.9): cloud-supported inspection of an extruded sinusoid.

Only reads the inspection controller (owned elsewhere): the scenario
``assets/scenarios/thesis_ch7_sinusoid.json`` is run as the planner runs it, with the
cloud's estimates captured at four instants for the snapshots of Fig. 7.9.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from planner.thesis import figures
from planner.thesis.rows import row, write_json
from planner.cloud.repository import InMemoryRepository
from planner.distributed.agent import load_problem
from planner.planners.inspection import simulate
from planner.scenario import MODE_NAMES

CHAPTER = "7"
SCENARIO = Path(__file__).resolve().parents[2] / "assets" / "scenarios" / "thesis_ch7_sinusoid.json"
SNAPSHOT_TIMES = (0.0, 15.0, 30.0, 45.0)
"""Instants of the Fig. 7.9 snapshots, s (the seed does not print its instants)."""


def run(out: Path, quick: bool = False) -> dict:
    """Run the §7.6 scenario (the same in quick mode: it takes seconds); figures and rows."""

    out.mkdir(parents=True, exist_ok=True)
    cpu0 = time.process_time()
    problem, config, model, floor = load_problem(SCENARIO)
    scenario = problem.scenario
    repo = InMemoryRepository(np.full(len(problem.q), config.C_star))
    snaps: list[dict] = []

    def grab(event: dict) -> None:
        if len(snaps) < len(SNAPSHOT_TIMES) and event["t"] >= SNAPSHOT_TIMES[len(snaps)] - 1e-6:
            snaps.append(
                {
                    "t": event["t"],
                    "p": [a["p"] for a in event["agents"]],
                    "n": [a["n"] for a in event["agents"]],
                    "e_cloud": repo.estimates().tolist(),
                }
            )

    res = simulate(
        problem.q,
        problem.m,
        problem.starts,
        problem.start_directions,
        model,
        config,
        scenario.vehicle,
        problem.surface,
        repository=repo,
        floor=floor,
        progress=grab,
    )
    paths = figures.inspection_figures(res, problem.q, snaps, config.C_star, out)
    N = res.p.shape[1]
    accesses = [sum(1 for e in res.events if e.agent == i) for i in range(N)]
    active = res.t <= (res.t_complete or res.t[-1])
    share = {name: float(np.mean(res.mode[active] == MODE_NAMES.index(name))) for name in ("gradient", "pose", "done")}
    rows = [
        row(
            CHAPTER,
            "inspection complete (cloud error reaches 0)",
            65.0,
            res.t_complete,
            "seed: 'about 65 s' read off Fig. 7.5; starts and the parameters the seed leaves open are in the "
            "scenario file",
            unit="s",
        ),
        row(
            CHAPTER,
            "cloud accesses of the busiest agent",
            15,
            max(accesses),
            f"seed: 'less than 15' per agent; per agent {accesses}",
            kind="upper_bound",
        ),
        row(
            CHAPTER,
            "share of agent-time in pose mode before completion",
            None,
            share["pose"],
            "seed Fig. 7.8 shows both controllers in use; here the pose controller is "
            f"{'never' if share['pose'] == 0 else 'rarely'} active (gradient {share['gradient']:.2f}, done "
            f"{share['done']:.2f}); the controller is owned by the inspection module",
            kind="qualitative",
        ),
    ]
    summary = {
        "t_complete": res.t_complete,
        "t_true_complete": res.t_true_complete,
        "accesses": accesses,
        "mode_share_before_completion": share,
        "snapshot_times": [s["t"] for s in snaps],
        "cpu_s": time.process_time() - cpu0,
    }
    write_json(out / "summary.json", summary)
    return {"rows": rows, "summary": summary, "figures": [p.name for p in paths]}
