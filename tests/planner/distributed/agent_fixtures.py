"""A small chapter 7 scenario for the distributed tests (4 agents, 24 landmarks on the
thesis sinusoid), written as a scenario file because agent processes read one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ASSETS = Path(__file__).resolve().parents[3] / "assets"


def small_scenario(n_agents: int = 4, **inspection) -> dict:
    """The scenario dict (the first ``n_agents`` of 4 starts); ``inspection`` overrides
    fields of its ``inspection`` section."""
    section = {"C_star": 3.0, "dt": 0.1, "t_max": 200.0, "varsigma_prime": 1.0, "return_home": False}
    section.update(inspection)
    return {
        "planner": "inspection",
        "name": "small ch7 sinusoid (distributed tests)",
        "structure": {"path": str(ASSETS / "thesis_sinusoid.ply")},
        "agents": {"starts": [[-6, -3, 3], [-6, 3, 3], [6, -3, 3], [6, 3, 3]][:n_agents]},
        "landmarks": {"count": 24, "seed": 1, "drop_downward_below": 0.0},
        "vehicle": {"v_max": 2.0, "omega_max": 1.0, "min_clearance": 0.3, "min_separation": 0.5},
        "perception": {"model": "ellipsoid", "r": 1.0, "R": 2.0},
        "inspection": section,
    }


def write_scenario(folder: Path, name: str = "scenario.json", n_agents: int = 4, **inspection) -> Path:
    path = Path(folder) / name
    path.write_text(json.dumps(small_scenario(n_agents, **inspection)))
    return path


@pytest.fixture(scope="module")
def scenario_path(tmp_path_factory):
    """The small scenario written to a temporary file (one per test module)."""
    return write_scenario(tmp_path_factory.mktemp("scenario"))


@pytest.fixture(scope="module")
def loaded(scenario_path):
    """``planner.distributed.agent.load_problem`` of :func:`scenario_path`."""
    from planner.distributed.agent import load_problem

    return load_problem(scenario_path)
