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
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
