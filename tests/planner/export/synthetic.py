"""Small synthetic plan folders for the trajectory and export tests (no planner run).

A 4 m x 4 m x 6 m box standing on z = 0 at the origin and UAVs circling it at a fixed
radius while looking at its axis, written with :func:`planner.scenario.write_result` exactly
as ``inspection-planner plan`` writes them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.scenario import MODE_NAMES, AgentTrajectory, PlanResult, write_result

BOX_HALF = 2.0
BOX_HEIGHT = 6.0


def box_mesh():
    """``(vertices (8, 3), faces (12, 3))`` of the box (outward winding)."""
    import trimesh

    box = trimesh.creation.box(extents=(2 * BOX_HALF, 2 * BOX_HALF, BOX_HEIGHT))
    box.apply_translation((0, 0, BOX_HEIGHT / 2))
    return np.asarray(box.vertices), np.asarray(box.faces)


def box_surface():
    from planner.geometry.surface import SurfaceQuery

    return SurfaceQuery.from_mesh(*box_mesh())


def circling_trajectory(
    radius: float = 6.0,
    z: float = 3.0,
    phase: float = 0.0,
    turns: float = 1.0,
    speed: float = 1.5,
    dt: float = 0.2,
    climb: float = 0.0,
) -> AgentTrajectory:
    """Samples of a UAV on a circle around the box axis, camera on the axis (horizontal)."""
    length = 2 * np.pi * radius * turns
    t = np.arange(0.0, length / speed + 1e-9, dt)
    ang = phase + t * speed / radius
    p = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), z + climb * t / max(t[-1], 1e-9)])
    n = np.column_stack([-np.cos(ang), -np.sin(ang), np.zeros_like(ang)])
    mode = np.full(len(t), MODE_NAMES.index("gradient"))
    mode[-3:] = MODE_NAMES.index("done")
    contributing = np.ones(len(t), dtype=bool)
    contributing[-3:] = False
    return AgentTrajectory(t=t, p=p, n=n, mode=mode, contributing=contributing)


def write_plan_dir(
    out: Path, trajectories: list[AgentTrajectory], *, vehicle: dict | None = None, structure_file: Path | None = None
) -> Path:
    """A plan folder with result.json, the trajectories and the box as STL."""
    import trimesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if structure_file is None:
        structure_file = out / "box.stl"
        trimesh.Trimesh(*box_mesh()).export(structure_file)
    vehicle = {
        "v_max": 3.0,
        "omega_max": 0.8,
        "a_max": 2.0,
        "min_clearance": 2.0,
        "min_separation": 2.0,
        "min_agl": 1.0,
        **(vehicle or {}),
    }
    agents = [
        {
            "id": i,
            "cloud_accesses": 0,
            "path_length_m": tr.path_length,
            "flight_time_s": float(tr.t[-1]),
            "min_clearance_m": 0.0,
        }
        for i, tr in enumerate(trajectories)
    ]
    result = PlanResult(
        planner="inspection",
        completed=True,
        t_complete=float(trajectories[0].t[-1]),
        n_landmarks=10,
        coverage_fraction=1.0,
        wall_time_s=0.0,
        agents=agents,
        min_separation_m=None,
        history={"t": [0.0]},
        trajectories=trajectories,
        extra={"structure_file": str(structure_file)},
        scenario={"planner": "inspection", "structure": {"path": str(structure_file)}, "vehicle": vehicle},
    )
    write_result(result, out)
    return out


def two_uav_plan(out: Path, **kw) -> Path:
    """Two UAVs on opposite sides of the box, one 2 m higher (never closer than ~8 m)."""
    return write_plan_dir(out, [circling_trajectory(phase=0.0, z=3.0), circling_trajectory(phase=np.pi, z=5.0)], **kw)
