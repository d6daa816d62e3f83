"""Thesis-style figures: each is written when its data is there, and only then."""

import numpy as np

from planner.plots import write_plots, write_plots_from_dir
from planner.scenario import AgentTrajectory, PlanResult, write_result

PNG = b"\x89PNG\r\n\x1a\n"


def _result(history: dict, events: list[dict]) -> PlanResult:
    t = np.linspace(0.0, 10.0, 21)
    trajectories = [
        AgentTrajectory(
            t=t, p=np.c_[np.cos(t + k), np.sin(t + k), t], n=np.tile([1.0, 0, 0], (21, 1)), mode=np.zeros(21, int)
        )
        for k in range(2)
    ]
    return PlanResult(
        planner="inspection",
        completed=True,
        t_complete=10.0,
        n_landmarks=5,
        coverage_fraction=1.0,
        wall_time_s=0.1,
        agents=[{"id": 0}, {"id": 1}],
        min_separation_m=1.0,
        history=history,
        trajectories=trajectories,
        extra={"cloud_access_events": events},
    )


def test_inspection_result_gets_error_access_coverage_and_path_figures(tmp_path):
    t = np.linspace(0.0, 10.0, 11)
    E_true = 100 * np.exp(-t / 3)
    history = {
        "t": t.tolist(),
        "E_true": E_true.tolist(),
        "E_cloud": (E_true + 5).tolist(),
        "E_agents": np.c_[E_true + 7, E_true + 9].tolist(),
        "coverage_per_agent": np.c_[t, 2 * t].tolist(),
        "coverage_fraction": (t / 10).tolist(),
    }
    events = [{"t": 2.0, "agent": 0}, {"t": 4.0, "agent": 1}, {"t": 6.0, "agent": 0}]
    written = write_plots(_result(history, events), tmp_path)
    assert sorted(p.name for p in written) == [
        "accesses.png",
        "coverage_per_agent.png",
        "error.png",
        "history.png",
        "trajectories.png",
    ]
    for p in written:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 5000


def test_missing_or_malformed_series_are_skipped_not_fatal(tmp_path):
    # No error series, no accesses, a series of the wrong length and a non-numeric one.
    history = {"t": [0.0, 1.0, 2.0], "radius_error": [1.0, 0.5], "labels": ["a", "b", "c"]}
    written = write_plots(_result(history, []), tmp_path)
    assert [p.name for p in written] == ["trajectories.png"]


def test_figures_from_a_result_folder(tmp_path):
    t = np.linspace(0.0, 5.0, 6)
    history = {"t": t.tolist(), "gamma": (t**0.5).tolist(), "gamma_per_agent": np.c_[t, t].tolist()}
    write_result(_result(history, [{"t": 1.0, "agent": 1}]), tmp_path / "run")
    written = write_plots_from_dir(tmp_path / "run", tmp_path / "figures")
    assert {p.name for p in written} == {"coverage_per_agent.png", "accesses.png", "trajectories.png"}
    assert all(p.parent == tmp_path / "figures" for p in written)
