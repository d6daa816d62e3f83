"""Small hard instances for the viewpoint planner (fixed shapes and seeds)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planner.plan import build_problem
from planner.scenario import load_scenario


def two_blocks() -> trimesh.Trimesh:
    """A tall block and a low one beside it with a 3 m gap: faces that hide each other."""
    tall = trimesh.creation.box(extents=(4.0, 4.0, 10.0))
    tall.apply_translation((0.0, 0.0, 5.0))
    low = trimesh.creation.box(extents=(3.0, 6.0, 4.0))
    low.apply_translation((6.5, 0.0, 2.0))
    return trimesh.util.concatenate([tall, low])


def random_blocks(seed: int) -> trimesh.Trimesh:
    """2-3 boxes of random sizes on the ground, not overlapping."""
    rng = np.random.default_rng(seed)
    parts = []
    for k in range(int(rng.integers(2, 4))):
        ext = rng.uniform([2.0, 2.0, 3.0], [5.0, 5.0, 9.0])
        box = trimesh.creation.box(extents=ext)
        box.apply_translation((k * 8.0 + rng.uniform(-1, 1), rng.uniform(-2, 2), ext[2] / 2))
        parts.append(box)
    return trimesh.util.concatenate(parts)


def make_problem(
    tmp_path,
    mesh,
    *,
    planner="viewpoints",
    agents=3,
    landmarks=150,
    seed=0,
    vehicle=None,
    section=None,
    c_star=1.0,
    perception=None,
):
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / f"structure_{seed}.ply"
    mesh.export(path)
    data = {
        "planner": planner,
        "structure": {"path": str(path)},
        "agents": {"count": agents},
        "landmarks": {"count": landmarks, "seed": seed},
        "vehicle": {
            "v_max": 3.0,
            "a_max": 2.0,
            "omega_max": 0.8,
            "min_clearance": 1.5,
            "min_separation": 2.0,
            **(vehicle or {}),
        },
        "perception": {
            "model": "camera",
            "standoff_m": 4.0,
            "hfov_deg": 70.0,
            "vfov_deg": 52.0,
            "max_incidence_deg": 60.0,
            "occlusion": True,
            **(perception or {}),
        },
        "inspection": {"C_star": c_star, "t_max": 600.0},
        "viewpoints": {
            "routing_time_s": 120.0,
            "routing_iterations": 300,
            "ilp_time_limit_s": 120.0,
            **(section or {}),
        },
    }
    return build_problem(load_scenario(data, base_dir=str(tmp_path)))


@pytest.fixture(scope="module")
def blocks_plan(tmp_path_factory):
    """The two-block instance planned once for the module."""
    from planner.planners.viewpoints import plan

    tmp = tmp_path_factory.mktemp("blocks")
    problem = make_problem(tmp, two_blocks())
    return problem, plan(problem)
