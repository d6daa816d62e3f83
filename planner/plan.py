"""Run a scenario end to end: structure -> landmarks -> planner -> :class:`PlanResult`.

Each planner is a module exposing ``plan(problem, *, progress=None, should_stop=None)``
that returns a :class:`planner.scenario.PlanResult`. :data:`PLANNERS` maps scenario
planner names to those modules (imported lazily so that a planner's dependencies load only
when it is used).

``progress`` receives dicts (the same payload the API streams as server-sent events)::

    {"t": simulated s, "coverage_fraction": float, "E_true": float | None,
     "E_cloud": float | None, "agents": [{"id", "mode", "p", "n"}, ...],
     "cloud_accesses": [{"t", "agent", "reason"}, ...],       # since the previous event
     "landmark_coverage": (M,) float in [0, 1] (optional, may be throttled)}

``should_stop()`` returning True asks the planner to stop early (cancellation); it then
returns a result with ``completed=False``.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from planner.scenario import PlanResult, Scenario, ScenarioError
from planner.sections import PLANNERS
from planner.assets import find_structure
from planner.landmarks import sample_landmarks, grid_landmarks
from planner.geometry.structure import load_structure

__all__ = ["PLANNERS", "PlanningProblem", "build_problem", "run_plan", "resolve_structure_path", "safe_floor"]

ProgressCallback = Callable[[dict], None]


@dataclass
class PlanningProblem:
    """What a planner gets: the parsed scenario and everything derived from it."""

    scenario: Scenario
    structure: Any
    """planner.geometry.structure.Structure"""
    surface: Any
    """planner.geometry.surface.SurfaceQuery of the structure"""
    q: np.ndarray
    """(M, 3) landmark positions"""
    m: np.ndarray
    """(M, 3) outward unit landmark normals"""
    starts: np.ndarray
    """(N, 3) start (home) positions"""
    start_directions: np.ndarray
    """(N, 3) initial unit camera axes"""


def safe_floor(problem: PlanningProblem, z_min: float | None = None) -> float | None:
    """The floor of ``problem``'s safe set (:meth:`planner.scenario.Scenario.safe_floor`)."""
    return problem.scenario.safe_floor(problem.structure, z_min)


def resolve_structure_path(scenario: Scenario, *, structure_dirs: list[Path] | None = None) -> Path:
    """Find the structure file of a scenario (path relative to the scenario's folder, the
    current directory, or an id among ``structure_dirs``)."""
    ref = scenario.structure
    if ref.path is not None:
        candidates = [Path(scenario.base_dir) / ref.path, Path(ref.path)]
        for c in candidates:
            if c.is_file():
                return c
        raise ScenarioError(f"structure.path: file not found: {ref.path}")

    if ref.id is None:
        raise ScenarioError("structure: give a path or an id")
    found = find_structure(ref.id, extra_dirs=structure_dirs or [])
    if found is None:
        raise ScenarioError(f"structure.id: unknown structure {ref.id!r}")
    return found


def build_problem(scenario: Scenario, *, structure_path: Path | None = None) -> PlanningProblem:
    """Load the structure, sample the landmarks and place the agents."""

    path = structure_path or resolve_structure_path(scenario)
    ref = scenario.structure
    structure = load_structure(path, scale=ref.scale, up_axis=ref.up_axis, recentre=ref.recentre)
    spec = scenario.landmarks
    drop_below = spec.drop_downward_below
    if drop_below is None and spec.ground_contact_margin is not None:
        drop_below = float(structure.bounds[0][2]) + spec.ground_contact_margin
    if spec.grid is not None:
        lm = grid_landmarks(structure, shape=spec.grid)
    else:
        lm = sample_landmarks(
            structure,
            count=None if spec.spacing is not None else spec.count,
            spacing=spec.spacing,
            seed=spec.seed,
            height_band=spec.height_band,
            drop_downward_below=drop_below,
            region=None if spec.region_min is None else (spec.region_min, spec.region_max),
        )
    if len(lm.q) == 0:
        raise ScenarioError("landmarks: no landmark left after sampling and filtering")
    surface = structure.surface_query()
    starts, dirs = place_agents(scenario, structure, surface)
    return PlanningProblem(
        scenario=scenario, structure=structure, surface=surface, q=lm.q, m=lm.m, starts=starts, start_directions=dirs
    )


def place_agents(scenario: Scenario, structure, surface) -> tuple[np.ndarray, np.ndarray]:
    """Start positions and camera axes: explicit ones (checked against the structure) or a
    ring around the structure's footprint at a safe distance, at least ``vehicle.min_agl``
    above the declared ground (explicit starts are taken as given: a planner that honours
    the floor lifts them, and the export reports any sample left below it)."""
    spec = scenario.agents
    lo, hi = structure.bounds
    centre = 0.5 * (lo + hi)
    clearance = scenario.vehicle.min_clearance
    floor = scenario.floor_z(float(lo[2]))
    if spec.starts is not None:
        starts = np.asarray(spec.starts, dtype=np.float64)
        dist = surface.distance(starts)
        inside = surface.inside(starts)
        for i in range(len(starts)):
            if inside[i]:
                raise ScenarioError(f"agents.starts[{i}]: start is inside the structure")
            if dist[i] < clearance - 1e-9:
                raise ScenarioError(
                    f"agents.starts[{i}]: start is {dist[i]:.2f} m from the structure, closer than "
                    f"vehicle.min_clearance = {clearance} m"
                )
    else:
        n = int(spec.count or 0)  # set by AgentsSpec when starts are not given
        extent = float(np.linalg.norm((hi - lo)[:2])) / 2
        radius = extent + max(2 * clearance, 0.2 * extent, 1.0)
        sep = scenario.vehicle.min_separation
        radius = max(radius, n * max(sep, 1.0) / (2 * np.pi) * 1.5)
        ang = 2 * np.pi * np.arange(n) / n
        z = max(float(lo[2]) + max(clearance, 0.05 * float(hi[2] - lo[2]), 0.0), floor)
        starts = np.stack([centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang), np.full(n, z)], axis=1)
    if spec.start_directions is not None:
        dirs = np.asarray(spec.start_directions, dtype=np.float64)
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    else:
        to_c = centre - starts
        to_c[:, 2] = 0
        norm = np.linalg.norm(to_c, axis=1, keepdims=True)
        dirs = np.where(norm > 1e-9, to_c / np.maximum(norm, 1e-12), np.array([1.0, 0, 0]))
    return starts, dirs


def planner_module(name: str):
    if name not in PLANNERS:
        raise ScenarioError(f"planner: unknown planner {name!r} (known: {', '.join(PLANNERS)})")
    try:
        return importlib.import_module(PLANNERS[name])
    except ModuleNotFoundError as exc:
        raise ScenarioError(f"planner: {name!r} is not available in this installation ({exc})") from None


def run_plan(
    scenario: Scenario,
    *,
    structure_path: Path | None = None,
    progress: ProgressCallback | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> PlanResult:
    """Run ``scenario`` to completion (or until ``should_stop()``) and return the result."""
    module = planner_module(scenario.planner)
    t0 = time.perf_counter()
    path = structure_path or resolve_structure_path(scenario)
    problem = build_problem(scenario, structure_path=path)
    result = module.plan(problem, progress=progress, should_stop=should_stop)
    if result.trajectories:
        # One evaluation for every planner: camera coverage, clearance, separation, floor, dynamics.
        from planner.metrics import apply_evaluation, evaluate_plan

        apply_evaluation(result, evaluate_plan(result, problem))
    result.wall_time_s = time.perf_counter() - t0
    result.scenario = scenario.to_dict()
    result.landmarks = (problem.q, problem.m)
    # The plan folder is self-contained: its landmarks, and the structure by reference -- the
    # store's id for an uploaded or built-in structure (no server path in result.json), the
    # user's own file for a scenario that names one (exports and the viewer reload it).
    if scenario.structure.path is not None:
        result.extra.setdefault("structure_file", str(Path(path).resolve()))
    # The declared ground and the floor every sample must respect (export checks against them).
    low = float(np.asarray(problem.structure.bounds[0])[2])
    result.extra.setdefault("ground_z", scenario.ground_z(low))
    result.extra.setdefault("floor_z", scenario.floor_z(low))
    return result
