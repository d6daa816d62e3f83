"""Plotting helpers shared by the numbered examples (matplotlib, files only, no display)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
    print(f"||xi(0)|| = {run.xi_norm[0]:.3f}, max ||xi|| over the last 10 s = "
          f"{run.xi_norm[run.t >= cfg.t_final - 10].max():.3g} (epsilon of eq. 4.17 = {eps:.3f})")
    for i, g in enumerate(np.diff(a) for a in run.access_times):
        print(f"agent {i + 1}: {len(g) + 1} accesses, interval min {g.min():.3f} s, mean {g.mean():.3f} s")
    print(f"max ||u_tilde|| / varsigma = {(run.u_tilde / cfg.varsigma(run.t)[:, None]).max():.3f} (<= 1)")
    print(f"wall time {wall:.2f} s ({load_note()})")
    formation_figure(run, out / name, title)
    print(f"wrote {out / name}")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def formation_figure(run, path: Path, title: str) -> None:
    """Seed Figs 4.3/4.4: tree-edge position mismatches, access raster (green = Omega
    trigger, red = sigma trigger), norm of the disagreement vector."""
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for e in range(run.x_tree.shape[1]):
        for k, style in enumerate(("-", "--")):
            ax[0].plot(run.t, run.x_tree[:, e, k], style, lw=1, label=f"edge {e + 1}, {'xy'[k]}")
    ax[0].set_ylabel("position mismatch")
    ax[0].legend(ncol=3, fontsize=7)
    for i, (times, reasons) in enumerate(zip(run.access_times, run.access_reasons)):
        times = times[1:len(reasons) + 1]
        col = np.where(np.asarray(reasons) == "Omega", "tab:green", "tab:red")
        ax[1].scatter(times, np.full(len(times), i + 1), c=col, marker="x", s=12)
    ax[1].set_ylabel("agent")
    ax[1].set_yticks(range(1, len(run.access_times) + 1))
    ax[2].semilogy(run.t, np.maximum(run.xi_norm, 1e-16))
    ax[2].set_ylabel("||xi(t)||")
    ax[2].set_xlabel("t [s]")
    fig.suptitle(title)
    _save(fig, path)


def pinning_figures(run, free, out: Path) -> list[Path]:
    """Seed Figs 3.2-3.4: second state of every oscillator and of the reference (over the
    whole run and over [0, 1]), the same without control, and the update raster on [0, 1]."""
    paths = []
    fig, ax = plt.subplots(2, 1, figsize=(8, 6))
    for k, (lo, hi) in enumerate(((0.0, run.t[-1]), (0.0, 1.0))):
        sel = (run.t >= lo) & (run.t <= hi)
        for i in range(run.x.shape[1]):
            ax[k].plot(run.t[sel], run.x[sel, i, 1], lw=1, label=f"x_{i + 1}")
        ax[k].plot(run.t[sel], run.r[sel, 1], "k--", lw=1.2, label="r")
        ax[k].set_ylabel("second state")
    ax[0].legend(ncol=6, fontsize=7)
    ax[1].set_xlabel("t")
    fig.suptitle("Event-triggered pinning control (seed Fig. 3.2)")
    paths.append(_save(fig, out / "fig3_2_pinning_states.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i in range(free.x.shape[1]):
        ax.plot(free.t, free.x[:, i, 1], lw=1, label=f"x_{i + 1}")
    ax.plot(free.t, free.r[:, 1], "k--", lw=1.2, label="r")
    ax.set_xlabel("t")
    ax.set_ylabel("second state")
    ax.legend(ncol=6, fontsize=7)
    ax.set_title("No control input (seed Fig. 3.3)")
    paths.append(_save(fig, out / "fig3_3_no_control.png"))

    fig, ax = plt.subplots(figsize=(8, 3))
    for i, times in enumerate(run.update_times):
        sel = times[times <= 1.0]
        ax.scatter(sel, np.full(len(sel), i + 1), marker="|", s=80)
    ax.set_yticks(range(1, len(run.update_times) + 1))
    ax.set_ylabel("node")
    ax.set_xlabel("t")
    ax.set_title("Control updates on [0, 1] (seed Fig. 3.4)")
    paths.append(_save(fig, out / "fig3_4_updates.png"))
    return paths


def gaps_figure(run, path: Path, title: str, target: float) -> None:
    """Seed Figs 5.2/5.3/5.5: counterclockwise gaps beta_i(t) and their target value."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i in range(run.beta.shape[1]):
        ax.plot(run.t, run.beta[:, i], lw=1, label=f"beta_{i + 1}")
    ax.axhline(target, color="k", ls="--", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("gap [rad]")
    ax.legend(ncol=5, fontsize=7)
    ax.set_title(title)
    _save(fig, path)


def trajectories_figure(run, target, path: Path, title: str) -> None:
    """Seed Fig. 5.4: planar trajectories, starts (circles) and final positions (dots)."""
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for i in range(run.p.shape[0]):
        line, = ax.plot(run.p[i, :, 0], run.p[i, :, 1], lw=0.8, label=f"UAV {i + 1}")
        ax.plot(*run.p[i, 0, :2], "o", mfc="none", color=line.get_color())
        ax.plot(*run.p[i, -1, :2], "o", color=line.get_color())
    ax.plot(*target, "k*", ms=10, label="target")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    ax.set_title(title)
    _save(fig, path)


def access_raster(run, path: Path, title: str) -> None:
    """Cloud accesses (x) and bearing measurements (|) of every UAV over time."""
    fig, ax = plt.subplots(figsize=(8, 3))
    for i, (acc, meas) in enumerate(zip(run.access_times, run.measurement_times)):
        ax.scatter(acc, np.full(len(acc), i + 1.1), marker="x", s=12, color="tab:red")
        ax.scatter(meas, np.full(len(meas), i + 0.9), marker="|", s=30, color="tab:blue")
    ax.set_yticks(range(1, len(run.access_times) + 1))
    ax.set_ylabel("UAV")
    ax.set_xlabel("t [s]")
    ax.set_title(title)
    _save(fig, path)
