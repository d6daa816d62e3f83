"""Figures of the seed's numerical sections, drawn with the seed's axes and quantities.

Files only (matplotlib's Agg backend), one function per figure family; every function
returns the paths it wrote. Used by the chapter runners of :mod:`planner.thesis` and the
numbered scripts in ``examples/``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from planner.scenario import MODE_NAMES

__all__ = [
    "pinning_figures",
    "table_3_1_variants",
    "tolerance_sweep",
    "formation_figure",
    "gaps_figure",
    "trajectories_figure",
    "access_raster",
    "partition_snapshots",
    "coverage_snapshots_3d",
    "coverage_over_time",
    "inspection_figures",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _colours(n: int):
    cmap = _plt().get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


# ------------------------------------------------------------------------------ ch. 3


def pinning_figures(run, free, out: Path) -> list[Path]:
    """Figs 3.2-3.4: second state of every oscillator and of the reference (whole run and
    [0, 1]), the same without control, and the update instants on [0, 1]."""
    plt = _plt()
    paths = []
    fig, ax = plt.subplots(2, 1, figsize=(8, 6))
    for k, (lo, hi) in enumerate(((0.0, run.t[-1]), (0.0, 1.0))):
        sel = (run.t >= lo) & (run.t <= hi)
        for i in range(run.x.shape[1]):
            ax[k].plot(run.t[sel], run.x[sel, i, 1], lw=1, label=f"$x_{i + 1}^{{(2)}}$")
        ax[k].plot(run.t[sel], run.r[sel, 1], "k--", lw=1.2, label="$r^{(2)}$")
        ax[k].set_ylabel("$x_i^{(2)}(t)$")
    ax[0].legend(ncol=6, fontsize=7)
    ax[1].set_xlabel("t [s]")
    fig.suptitle("Event-triggered pinning, second state (seed Fig. 3.2)")
    paths.append(_save(fig, out / "fig3_2_pinning_states.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i in range(free.x.shape[1]):
        ax.plot(free.t, free.x[:, i, 1], lw=1, label=f"$x_{i + 1}^{{(2)}}$")
    ax.plot(free.t, free.r[:, 1], "k--", lw=1.2, label="$r^{(2)}$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$x_i^{(2)}(t)$")
    ax.legend(ncol=6, fontsize=7)
    ax.set_title("Same initial conditions, u = 0 (seed Fig. 3.3)")
    paths.append(_save(fig, out / "fig3_3_no_control.png"))

    fig, ax = plt.subplots(figsize=(8, 3))
    for i, times in enumerate(run.update_times):
        sel = times[times <= 1.0]
        ax.scatter(sel, np.full(len(sel), i + 1), marker="|", s=80)
    ax.set_yticks(range(1, len(run.update_times) + 1))
    ax.set_ylabel("node")
    ax.set_xlabel("t [s]")
    ax.set_xlim(0, 1)
    ax.set_title("Control updates on [0, 1] (seed Fig. 3.4)")
    paths.append(_save(fig, out / "fig3_4_updates.png"))
    return paths


def table_3_1_variants(variants: dict, thesis, path: Path, title: str) -> Path:
    """Table 3.1 checks: per-node mean inter-event time of each model variant (bars) against
    the seed's values (black ticks). ``variants``: {label: (N,) seconds}."""
    plt = _plt()
    labels = list(variants)
    nodes = len(thesis)
    fig, ax = plt.subplots(figsize=(10, 4))
    width = 0.8 / max(len(labels), 1)
    cmap = plt.get_cmap("tab20")  # more variants than tab10 has colours
    for k, (label, cols) in enumerate(zip(labels, [cmap(i % 20) for i in range(len(labels))])):
        ax.bar(np.arange(nodes) + (k - (len(labels) - 1) / 2) * width, variants[label], width, color=cols, label=label)
    for i, v in enumerate(thesis):
        ax.plot([i - 0.45, i + 0.45], [v, v], "k-", lw=2.5, label="seed Table 3.1" if i == 0 else None)
    ax.set_xticks(np.arange(nodes), [f"node {i + 1}" for i in range(nodes)])
    ax.set_ylabel("mean inter-event time [s]")
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    ax.set_title(title)
    return _save(fig, path)


def tolerance_sweep(rtols, means, thesis, path: Path, title: str) -> Path:
    """Mean inter-event time per node against the adaptive solver's relative tolerance
    (``means: (T, S, N)`` for T tolerances and S initial conditions; mean +- spread over S),
    with the seed's values as dashed lines."""
    plt = _plt()
    m = np.asarray(means, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, c in enumerate(_colours(m.shape[2])):
        ax.errorbar(
            rtols,
            m[:, :, i].mean(axis=1),
            yerr=m[:, :, i].std(axis=1),
            color=c,
            marker="o",
            capsize=3,
            label=f"node {i + 1}",
        )
        ax.axhline(thesis[i], color=c, ls="--", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("solver rtol (atol = rtol / 1000)")
    ax.set_ylabel("mean inter-event time on [0, 30] s [s]")
    ax.legend(fontsize=7, ncol=5)
    ax.set_title(title)
    return _save(fig, path)


# ------------------------------------------------------------------------------ ch. 4


def formation_figure(run, path: Path, title: str) -> Path:
    """Figs 4.3/4.4: position mismatches across the spanning-tree edges, access instants
    (green = Omega trigger, red = sigma trigger), norm of the disagreement vector."""
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for e in range(run.x_tree.shape[1]):
        for k, style in enumerate(("-", "--")):
            ax[0].plot(run.t, run.x_tree[:, e, k], style, lw=1, label=f"edge {e + 1}, {'xy'[k]}")
    ax[0].set_ylabel("position mismatch [m]")
    ax[0].legend(ncol=3, fontsize=7)
    for i, (times, reasons) in enumerate(zip(run.access_times, run.access_reasons)):
        times = times[1 : len(reasons) + 1]
        col = np.where(np.asarray(reasons) == "Omega", "tab:green", "tab:red")
        ax[1].scatter(times, np.full(len(times), i + 1), c=col, marker="x", s=12)
    ax[1].set_ylabel("agent")
    ax[1].set_yticks(range(1, len(run.access_times) + 1))
    ax[2].semilogy(run.t, np.maximum(run.xi_norm, 1e-16))
    ax[2].set_ylabel(r"$\|\xi(t)\|$")
    ax[2].set_xlabel("t [s]")
    fig.suptitle(title)
    return _save(fig, path)


# ------------------------------------------------------------------------------ ch. 5


def gaps_figure(run, path: Path, title: str, target: float) -> Path:
    """Figs 5.2/5.3/5.5: counterclockwise gaps beta_i(t) and their target value."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i in range(run.beta.shape[1]):
        ax.plot(run.t, run.beta[:, i], lw=1, label=f"$\\beta_{i + 1}$")
    ax.axhline(target, color="k", ls="--", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\beta_i(t)$ [rad]")
    ax.legend(ncol=5, fontsize=7)
    ax.set_title(title)
    return _save(fig, path)


def trajectories_figure(run, target, path: Path, title: str) -> Path:
    """Fig. 5.4: planar trajectories, starts (circles) and final positions (dots)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for i in range(run.p.shape[0]):
        (line,) = ax.plot(run.p[i, :, 0], run.p[i, :, 1], lw=0.8, label=f"agent {i + 1}")
        ax.plot(*run.p[i, 0, :2], "o", mfc="none", color=line.get_color())
        ax.plot(*run.p[i, -1, :2], "o", color=line.get_color())
    ax.plot(*target, "k*", ms=10, label="target")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    ax.set_title(title)
    return _save(fig, path)


def access_raster(run, path: Path, title: str) -> Path:
    """Fig. 5.6: cloud accesses (x) and bearing measurements (|) of every agent over time."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3))
    for i, (acc, meas) in enumerate(zip(run.access_times, run.measurement_times)):
        ax.scatter(acc, np.full(len(acc), i + 1.1), marker="x", s=12, color="tab:red")
        ax.scatter(meas, np.full(len(meas), i + 0.9), marker="|", s=30, color="tab:blue")
    ax.set_yticks(range(1, len(run.access_times) + 1))
    ax.set_ylabel("agent")
    ax.set_xlabel("t [s]")
    ax.set_title(title)
    return _save(fig, path)


# ------------------------------------------------------------------------------ ch. 6


def partition_snapshots(q, snaps: list[dict], path: Path, title: str, tile: float) -> Path:
    """Figs 6.3-6.5: landmarks as square tiles coloured by owner, each agent an arrow from
    p_i to p_i + x_i. ``snaps``: [{"t", "owner": (M,), "p": (N, 3), "n": (N, 3)}]."""
    plt = _plt()
    cols = _colours(max(len(snaps[0]["p"]), 1))
    k = len(snaps)
    ncol = min(k, 3)
    nrow = int(np.ceil(k / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.6 * nrow), squeeze=False)
    for ax, s in zip(axes.ravel(), snaps):
        owner = np.asarray(s["owner"])
        ax.scatter(
            q[:, 0], q[:, 1], c=[cols[o] for o in owner], marker="s", s=(tile * 34) ** 2 / 4, alpha=0.45, linewidths=0
        )
        for i, (p, n) in enumerate(zip(np.asarray(s["p"]), np.asarray(s["n"]))):
            ax.annotate(
                "",
                xy=(p[0] + n[0], p[1] + n[1]),
                xytext=(p[0], p[1]),
                arrowprops={"arrowstyle": "-|>", "color": cols[i], "lw": 2},
            )
        ax.set_title(f"t = {s['t']:.1f} s", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(q[:, 0].min() - 0.5, q[:, 0].max() + 0.5)
        ax.set_ylim(q[:, 1].min() - 0.5, q[:, 1].max() + 0.5)
    for ax in axes.ravel()[k:]:
        ax.axis("off")
    fig.suptitle(title)
    return _save(fig, path)


def coverage_snapshots_3d(q, snaps: list[dict], path: Path, title: str) -> Path:
    """Fig. 6.6 / 6.10: landmarks as dots coloured by owner, agents as arrows (3-D)."""
    plt = _plt()
    cols = _colours(max(len(snaps[0]["p"]), 1))
    k = len(snaps)
    ncol = min(k, 3)
    nrow = int(np.ceil(k / ncol))
    fig = plt.figure(figsize=(3.8 * ncol, 3.6 * nrow))
    # one box for every panel, true to scale, holding the landmarks and every agent shown
    pts = np.vstack([q] + [np.asarray(s["p"]) for s in snaps])
    lo, hi = pts.min(axis=0) - 0.3, pts.max(axis=0) + 0.3
    for idx, s in enumerate(snaps):
        ax = fig.add_subplot(nrow, ncol, idx + 1, projection="3d")
        owner = np.asarray(s["owner"])
        ax.scatter(q[:, 0], q[:, 1], q[:, 2], c=[cols[o] for o in owner], s=4)
        p, n = np.asarray(s["p"]), np.asarray(s["n"])
        for i in range(len(p)):
            ax.quiver(p[i, 0], p[i, 1], p[i, 2], n[i, 0], n[i, 1], n[i, 2], color=cols[i], length=0.6, lw=2)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(tuple(hi - lo))
        ax.set_title(f"t = {s['t']:.0f} s", fontsize=9)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    fig.suptitle(title)
    return _save(fig, path)


def coverage_over_time(t, gamma, gamma_per_agent, path: Path, title: str) -> Path:
    """Fig. 6.7 / 6.12: coverage of each agent and total coverage of the team (<= 0)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    gpa = np.asarray(gamma_per_agent)
    for i, c in enumerate(_colours(gpa.shape[1])):
        ax.plot(t, gpa[:, i], lw=1, color=c, label=f"$\\Gamma_{i + 1}$")
    ax.plot(t, gamma, "k", lw=1.6, label=r"$\Gamma$ (team)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("coverage")
    ax.legend(ncol=5, fontsize=7)
    ax.set_title(title)
    return _save(fig, path)


# ------------------------------------------------------------------------------ ch. 7


def inspection_figures(run, q, snaps: list[dict], c_star: float, out: Path) -> list[Path]:
    """Figs 7.5-7.9 of the ch. 7 sinusoid run: cloud-estimated coverage error, cumulative
    cloud accesses per agent, trajectories, active controller per agent, four snapshots
    (agents as arrows p_i -> n_i, landmarks coloured red -> blue as e_cloud goes C* -> 0).
    ``snaps``: [{"t", "p": (N, 3), "n": (N, 3), "e_cloud": (M,)}]."""

    plt = _plt()
    paths = []
    hist = run.history
    N = run.p.shape[1]
    cols = _colours(N)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(hist["t"], hist["E_cloud"], "k", lw=1.4)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\sum_j \hat e_j^{cloud}$")
    ax.set_title("Coverage error estimated by the cloud (seed Fig. 7.5)")
    paths.append(_save(fig, out / "fig7_5_cloud_error.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    t_end = float(run.t[-1])
    for i in range(N):
        times = np.sort([e.t for e in run.events if e.agent == i])
        ax.step(
            np.concatenate([[0.0], times, [t_end]]),
            np.concatenate([[0], np.arange(1, len(times) + 1), [len(times)]]),
            where="post",
            color=cols[i],
            label=f"agent {i + 1}",
        )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("cloud accesses")
    ax.legend(fontsize=7)
    ax.set_title("Cloud accesses per agent (seed Fig. 7.6)")
    paths.append(_save(fig, out / "fig7_6_cloud_accesses.png"))

    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(111, projection="3d")
    ax.scatter(q[:, 0], q[:, 1], q[:, 2], s=3, c="0.6")
    for i in range(N):
        ax.plot(run.p[:, i, 0], run.p[:, i, 1], run.p[:, i, 2], color=cols[i], lw=1, label=f"agent {i + 1}")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=7)
    ax.set_title("Trajectories (seed Fig. 7.7)")
    paths.append(_save(fig, out / "fig7_7_trajectories.png"))

    fig, axes = plt.subplots(N, 1, figsize=(7, 1.2 * N + 1), sharex=True, squeeze=False)
    shown = [MODE_NAMES.index(m) for m in ("gradient", "pose", "done")]
    for i, ax in enumerate(axes[:, 0]):
        mode = np.asarray(run.mode[:, i])
        level = np.array([shown.index(m) if m in shown else np.nan for m in mode])
        ax.step(run.t, level, where="post", color=cols[i])
        ax.set_yticks(range(3))
        ax.set_yticklabels(["cov (q0)", "pose (q1)", "done"], fontsize=7)
        ax.set_ylim(-0.4, 2.4)
        ax.set_ylabel(f"agent {i + 1}", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Active controller per agent (seed Fig. 7.8)")
    paths.append(_save(fig, out / "fig7_8_modes.png"))

    fig = plt.figure(figsize=(10, 8))
    cmap = plt.get_cmap("coolwarm_r")
    for k, s in enumerate(snaps[:4]):
        ax = fig.add_subplot(2, 2, k + 1, projection="3d")
        frac = np.clip(np.asarray(s["e_cloud"]) / c_star, 0, 1)
        ax.scatter(q[:, 0], q[:, 1], q[:, 2], c=cmap(1 - frac), s=8)
        p, n = np.asarray(s["p"]), np.asarray(s["n"])
        ax.quiver(p[:, 0], p[:, 1], p[:, 2], n[:, 0], n[:, 1], n[:, 2], length=1.5, color="k", lw=1.5)
        ax.set_xlim(q[:, 0].min() - 1, q[:, 0].max() + 1)
        ax.set_ylim(q[:, 1].min() - 1, q[:, 1].max() + 1)
        ax.set_zlim(min(q[:, 2].min(), 0.0), max(q[:, 2].max(), run.p[..., 2].max()) + 0.5)
        ax.set_title(f"t = {s['t']:.0f} s", fontsize=9)
    fig.suptitle("Snapshots: landmarks red (e_cloud = C*) to blue (0), agents as arrows (seed Fig. 7.9)")
    paths.append(_save(fig, out / "fig7_9_snapshots.png"))
    return paths
