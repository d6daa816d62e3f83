"""Thesis-style figures of a planning result, written as PNG (``plan --plots``).

What is drawn depends on what the planner recorded in ``history`` and ``extra``:

- ``error.png`` -- true and cloud-estimated total coverage error over time, with each
  agent's own estimate dashed (the kind of figure of seed ch. 7, Fig. 7.5); the
  invariant "estimates never below the true error" is visible as the curves' order;
- ``accesses.png`` -- cloud-access raster, one row per UAV (seed Fig. 7.6, 5.4);
- ``coverage_per_agent.png`` -- per-UAV coverage Γ_i over time, with the team's Γ when the
  coverage planner recorded it (seed ch. 6);
- ``history.png`` -- every other recorded series (radius and spacing errors of the
  circumnavigation planner, coverage fraction, ...), one panel each;
- ``trajectories.png`` -- top and side views of every UAV's path, coloured per UAV.

Only matplotlib's non-interactive Agg backend is used, so this runs on headless servers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from planner.scenario import read_result

__all__ = ["write_plots", "write_plots_from_dir"]

# Series drawn in their own figures; everything else numeric goes to history.png.
_OWN_FIGURE = {"t", "E_true", "E_cloud", "E_agents", "coverage_per_agent", "gamma", "gamma_per_agent"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _series(history: dict, key: str) -> np.ndarray | None:
    """``history[key]`` as a float array, or None when absent or not numeric."""
    if key not in history or history[key] is None:
        return None
    try:
        values = np.asarray(history[key], dtype=float)
    except (TypeError, ValueError):
        return None
    return values if values.size else None


def _agent_colours(n: int):
    plt = _pyplot()
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def _error_figure(history: dict, t: np.ndarray, out: Path) -> Path | None:
    E_true, E_cloud = _series(history, "E_true"), _series(history, "E_cloud")
    if E_true is None and E_cloud is None:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    E_agents = _series(history, "E_agents")
    if E_agents is not None and E_agents.ndim == 2 and len(E_agents) == len(t):
        for i, colour in enumerate(_agent_colours(E_agents.shape[1])):
            ax.plot(t, E_agents[:, i], "--", lw=0.9, color=colour, label=f"UAV {i} estimate")
    if E_cloud is not None and len(E_cloud) == len(t):
        ax.plot(t, E_cloud, color="tab:blue", lw=2, label="cloud estimate")
    if E_true is not None and len(E_true) == len(t):
        ax.plot(t, E_true, color="black", lw=2, label="true error")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("total coverage error")
    ax.set_title("Total coverage error: truth and estimates")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, out / "error.png")


def _access_figure(events: list[dict], n_agents: int, t_end: float, out: Path) -> Path | None:
    if not events:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 0.5 * max(n_agents, 2) + 1.2))
    colours = _agent_colours(max(n_agents, 1))
    by_agent: dict[int, list[float]] = {}
    for ev in events:
        by_agent.setdefault(int(ev["agent"]), []).append(float(ev["t"]))
    for agent, times in sorted(by_agent.items()):
        ax.vlines(times, agent - 0.35, agent + 0.35, color=colours[agent % len(colours)], lw=1.5)
    ax.set_yticks(sorted(by_agent), [f"UAV {a} ({len(by_agent[a])})" for a in sorted(by_agent)])
    ax.set_xlim(0, max(t_end, max(max(v) for v in by_agent.values())) * 1.02 or 1.0)
    ax.set_xlabel("simulated time (s)")
    ax.set_title("Cloud accesses (count per UAV)")
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, out / "accesses.png")


def _coverage_figure(history: dict, t: np.ndarray, out: Path) -> Path | None:
    per_agent = _series(history, "gamma_per_agent")
    label = "Γ_i"
    if per_agent is None:
        per_agent, label = _series(history, "coverage_per_agent"), "coverage of UAV i"
    gamma = _series(history, "gamma")
    if per_agent is None and gamma is None:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    if per_agent is not None and per_agent.ndim == 2 and len(per_agent) == len(t):
        for i, colour in enumerate(_agent_colours(per_agent.shape[1])):
            ax.plot(t, per_agent[:, i], color=colour, label=f"UAV {i}")
    if gamma is not None and gamma.ndim == 1 and len(gamma) == len(t):
        ax.plot(t, gamma, color="black", lw=2, label="team Γ")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel(label)
    ax.set_title("Coverage per UAV over time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, out / "coverage_per_agent.png")


def _other_history_figure(history: dict, t: np.ndarray, out: Path) -> Path | None:
    panels = []
    for key in history:
        if key in _OWN_FIGURE:
            continue
        values = _series(history, key)
        if values is not None and len(values) == len(t) and values.ndim <= 2:
            panels.append((key, values))
    if not panels:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.2 * len(panels)), sharex=True, squeeze=False)
    for ax, (key, values) in zip(axes[:, 0], panels):
        ax.plot(t, values, lw=1.2)
        ax.set_ylabel(key.replace("_", " "), fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("simulated time (s)")
    return _save(fig, out / "history.png")


def _trajectory_figure(trajectories, out: Path) -> Path | None:
    trajectories = [tr for tr in trajectories if len(tr.p)]
    if not trajectories:
        return None
    plt = _pyplot()
    fig, (top, side) = plt.subplots(1, 2, figsize=(11, 4.5))
    for i, (tr, colour) in enumerate(zip(trajectories, _agent_colours(len(trajectories)))):
        p = np.asarray(tr.p, dtype=float)
        top.plot(p[:, 0], p[:, 1], color=colour, lw=1, label=f"UAV {i}")
        top.plot(*p[0, :2], "o", color=colour, ms=4)
        side.plot(np.hypot(p[:, 0], p[:, 1]), p[:, 2], color=colour, lw=1)
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x east (m)")
    top.set_ylabel("y north (m)")
    top.set_title("Top view (dots: starts)")
    top.legend(fontsize=8)
    side.set_xlabel("horizontal distance from the origin (m)")
    side.set_ylabel("z up (m)")
    side.set_title("Side view")
    for ax in (top, side):
        ax.grid(alpha=0.3)
    return _save(fig, out / "trajectories.png")


def write_plots(result, out_dir: str | Path) -> list[Path]:
    """Write the figures a :class:`planner.scenario.PlanResult` supports into ``out_dir``;
    return their paths."""
    summary = {"history": result.history, "agents": result.agents, **result.extra}
    return _write(summary, result.trajectories, Path(out_dir))


def write_plots_from_dir(result_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """The same figures from a result folder written by :func:`planner.scenario.write_result`
    (into ``out_dir``, default the result folder itself)."""

    summary, trajectories = read_result(result_dir)
    return _write(summary, trajectories, Path(out_dir if out_dir is not None else result_dir))


def _write(summary: dict, trajectories: list, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    history = summary.get("history") or {}
    t = _series(history, "t")
    written: list[Path | None] = []
    if t is not None and t.ndim == 1:
        written += [
            _error_figure(history, t, out),
            _coverage_figure(history, t, out),
            _other_history_figure(history, t, out),
        ]
    events = list(summary.get("cloud_access_events") or [])
    t_end = float(t[-1]) if t is not None and len(t) else 0.0
    n_agents = len(trajectories) or len(summary.get("agents") or [])
    written.append(_access_figure(events, n_agents, t_end, out))
    written.append(_trajectory_figure(trajectories, out))
    return [p for p in written if p is not None]
