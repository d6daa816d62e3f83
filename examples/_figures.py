"""Helpers shared by the numbered examples: ``--out`` parsing, the load note, the ch. 4
example body. The figures themselves are drawn by :mod:`planner.thesis.figures`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from planner.thesis.figures import (
    access_raster,  # noqa: F401
    formation_figure,
    gaps_figure,  # noqa: F401 (re-exported)
    pinning_figures,  # noqa: F401
    trajectories_figure,  # noqa: F401
)


def out_dir(description: str, default: str) -> Path:
    """Parse ``--out DIR`` (the only option of every example) and create it."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--out", default=default, help=f"folder for the PNG figures (default {default})")
    args = parser.parse_args()
    path = Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    return path


def load_note() -> str:
    """Load average, printed next to timings (the machine may be shared)."""
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def formation_example(cfg, out: Path, name: str, title: str) -> None:
    """Shared body of examples 01/02: simulate seed §4.8 with ``cfg``, print the checks of
    Theorem 4.1 and write ``out/name``."""
    import time

    from planner.planners.formation import practical_radius, seed_graph, simulate_formation

    rng = np.random.default_rng(0)
    p0, v0 = rng.uniform(-5, 5, (4, 2)), rng.uniform(-1, 1, (4, 2))
    t0 = time.perf_counter()
    run = simulate_formation(p0, v0, config=cfg)
    wall = time.perf_counter() - t0
    eps = practical_radius(cfg, seed_graph())
    print(f"lambda = {run.lam:.3f}, ||B_T|| = {run.norm_B_T:.3f}, c_F = {run.c_F:.2f}")
    print(
        f"||xi(0)|| = {run.xi_norm[0]:.3f}, max ||xi|| over the last 10 s = "
        f"{run.xi_norm[run.t >= cfg.t_final - 10].max():.3g} (epsilon of eq. 4.17 = {eps:.3f})"
    )
    for i, g in enumerate(np.diff(a) for a in run.access_times):
        print(f"agent {i + 1}: {len(g) + 1} accesses, interval min {g.min():.3f} s, mean {g.mean():.3f} s")
    print(f"max ||u_tilde|| / varsigma = {(run.u_tilde / cfg.varsigma(run.t)[:, None]).max():.3f} (<= 1)")
    print(f"wall time {wall:.2f} s ({load_note()})")
    formation_figure(run, out / name, title)
    print(f"wrote {out / name}")
    from planner.thesis.ch4 import access_rate_windows
    from planner.thesis.rows import write_json

    edges, rate = access_rate_windows(run, cfg.t_final)
    summary = out / (Path(name).stem + "_summary.json")
    write_json(
        summary,
        {
            "lambda": run.lam,
            "lambda_seed": 0.5,
            "norm_B_T": run.norm_B_T,
            "norm_B_T_seed": 2.45,
            "c_F": run.c_F,
            "xi_norm_final": float(run.xi_norm[-1]),
            "epsilon_eq_4_17": eps,
            "access_rate_edges_s": edges,
            "access_rate_per_agent_hz": rate,
            "accesses": [len(a) for a in run.access_times],
        },
    )
    print(f"wrote {summary}")


def chapter_example(chapter, description: str, default: str) -> dict:
    """Shared body of examples 03-05: run ``chapter`` (a :mod:`planner.thesis` runner) into
    ``--out``, print its report rows, its CPU time and the load; returns the runner's dict."""
    out = out_dir(description, default)
    res = chapter.run(out, quick=False)
    for r in res["rows"]:
        project = "-" if r["project"] is None else f"{r['project']:.4g}"
        print(f"{r['quantity']}: thesis {r['thesis']}, project {project}")
    print(f"CPU {res['summary']['cpu_s']:.1f} s ({load_note()}); figures: {', '.join(res['figures'])}")
    return res
