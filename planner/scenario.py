"""Scenario (input) and result (output) of a planning run, with their JSON round trip.

A scenario file (the CLI's ``SCENARIO.json`` and the body of ``POST /api/plans``) is::

    {
      "planner": "inspection",                 # required: a name in planner.plan.PLANNERS
      "structure": {"path": "assets/wind_turbine.glb"},   # CLI; the API uses {"id": ...}
      "agents": {"count": 4},                  # or {"starts": [[x, y, z], ...]}
      "landmarks": {"count": 5000, "seed": 0},
      "vehicle": {"v_max": 3.0, "min_clearance": 5.0},
      "perception": {"model": "camera", ...},  # model name + its parameters
      "inspection": {...}                      # the section named after the planner
    }

Every field but ``planner`` and ``structure`` has a default. Unknown fields, wrong types,
non-finite numbers and out-of-range values raise :class:`ScenarioError` naming the field
(``agents.count: must be >= 1, got 0``).

The planner-specific section is kept as a raw dict in :attr:`Scenario.sections` and parsed
by the planner's own config dataclass with :func:`config_from_dict`, so that each planner
owns its parameters and their docstrings.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field

from planner.errors import ScenarioError
from planner.schema import Coordinate, UnitComponent, param, section
from planner.schema import parse as config_from_dict
from planner.schema import to_dict as config_to_dict
from planner.sections import PLANNERS

__all__ = [
    "ScenarioError",
    "StructureRef",
    "AgentsSpec",
    "LandmarkSpec",
    "VehicleLimits",
    "Scenario",
    "AgentTrajectory",
    "PlanResult",
    "config_from_dict",
    "config_to_dict",
    "load_scenario",
    "write_result",
    "read_result",
]

# Hard caps on sizes a scenario may ask for; they protect the machine from absurd requests.
MAX_AGENTS = 64
MAX_LANDMARKS = 500_000
GridCount = Annotated[int, Field(ge=1, le=100_000)]


def check(condition: bool, message: str) -> None:
    """Raise :class:`ScenarioError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise ScenarioError(message)


# --------------------------------------------------------------------------------------
# Common scenario sections
# --------------------------------------------------------------------------------------


@section
class StructureRef:
    """Which structure to plan on and how to read it."""

    path: str | None = None
    """File path (CLI). Relative paths resolve against the scenario file's folder, then the
    current directory."""
    id: str | None = None
    """Structure id (API): an uploaded structure or a built-in demo name."""
    scale: float = param(default=1.0, gt=1e-6, le=1e6, label="unit scale")
    """Unit scale applied to the file's coordinates (e.g. 0.001 for millimetres)."""
    up_axis: Literal["z", "y"] = "z"
    """Up axis of the file; y-up files are rotated to z-up."""
    recentre: bool = False
    """Translate the structure so that its footprint centre is at the origin and its lowest
    point at z = 0."""
    ground_z: float | None = param(default=None, unit="m", ge=-1e4, le=1e4, label="declared ground")
    """Declared ground: local height of the ground around the structure (take-off pads, the
    reference of ``vehicle.min_agl``); default: the structure's lowest point."""

    def validate(self) -> None:
        check((self.path is None) != (self.id is None), "exactly one of path or id is required")


Point3 = tuple[Coordinate, Coordinate, Coordinate]
Direction3 = tuple[UnitComponent, UnitComponent, UnitComponent]


@section
class AgentsSpec:
    """The UAV team: a count with automatic starts, or explicit starts."""

    count: int | None = param(default=None, ge=1, le=MAX_AGENTS, label="UAVs")
    """Number of UAVs; starts are placed automatically on a ring around the structure at a
    safe distance. Ignored when ``starts`` is given."""
    starts: list[Point3] | None = param(default=None, unit="m", label="start positions")
    """Explicit start (and home) positions in the local ENU frame."""
    start_directions: list[Direction3] | None = param(default=None, label="initial camera axes")
    """Initial camera axes (unit vectors); default: horizontal, towards the structure."""

    def validate(self) -> None:
        if self.starts is None and self.count is None:
            self.count = 3
        if self.starts is not None:
            check(len(self.starts) >= 1, "starts: at least one start is required")
            check(len(self.starts) <= MAX_AGENTS, f"starts: at most {MAX_AGENTS} UAVs, got {len(self.starts)}")
            self.count = len(self.starts)
        if self.start_directions is not None:
            check(
                len(self.start_directions) == self.count,
                f"start_directions: need {self.count} directions, got {len(self.start_directions)}",
            )
            for i, d in enumerate(self.start_directions):
                check(math.hypot(*d) > 1e-9, f"start_directions[{i}]: must be non-zero")


@section
class LandmarkSpec:
    """How oriented landmarks are sampled on the structure (see planner.landmarks)."""

    count: int | None = param(default=2000, ge=1, le=MAX_LANDMARKS, label="landmarks")
    """Target number of landmarks (Poisson-disk on meshes). Ignored when ``spacing`` is set."""
    spacing: float | None = param(default=None, unit="m", ge=0.01, le=1000, label="landmark spacing")
    """Target spacing between landmarks (the landmark count it implies is capped too)."""
    seed: int = param(default=0, ge=0, le=2**31 - 1)
    """Random seed of the sampling."""
    height_band: tuple[Coordinate, Coordinate] | None = param(default=None, unit="m")
    """Keep only landmarks with z in [lo, hi] (the thesis experiment keeps 0.5-1.1 m)."""
    drop_downward_below: float | None = param(default=None, unit="m", ge=-1e4, le=1e4)
    """Drop landmarks whose normal points down (ground contact) below this height."""
    ground_contact_margin: float | None = param(default=0.25, unit="m", ge=0, le=100)
    """When ``drop_downward_below`` is not set: drop downward-facing landmarks less than this
    many metres above the structure's lowest point -- faces resting on the ground (a pile
    cap's underside, a base plate) that no camera can see. ``null`` keeps them."""
    region_min: Point3 | None = param(default=None, unit="m")
    """Keep only landmarks inside the box [region_min, region_max]."""
    region_max: Point3 | None = param(default=None, unit="m")
    """Upper corner of the region box."""
    grid: tuple[GridCount, GridCount] | None = None
    """Instead of random sampling, a regular grid of landmarks over the structure's
    footprint (used by the thesis planar scenario)."""

    def validate(self) -> None:
        if self.spacing is None and self.grid is None:
            check(self.count is not None, "count: must be >= 1, got None")
        if self.height_band is not None:
            check(self.height_band[0] < self.height_band[1], "height_band: lo must be < hi")
        check((self.region_min is None) == (self.region_max is None), "region_min and region_max go together")
        if self.grid is not None:
            check(self.grid[0] * self.grid[1] <= MAX_LANDMARKS, f"grid: at most {MAX_LANDMARKS} landmarks")


@section
class VehicleLimits:
    """Limits of the real vehicles that every planner must respect."""

    v_max: float = param(default=3.0, unit="m/s", gt=0, le=30, label="max speed")
    """Maximum speed."""
    omega_max: float = param(default=0.8, unit="rad/s", gt=0, le=10, label="max camera turn rate")
    """Maximum turn rate of the camera axis."""
    a_max: float = param(default=2.0, unit="m/s^2", gt=0, le=20, label="max acceleration")
    """Maximum acceleration (used by the time parametrisation of missions)."""
    j_max: float = param(default=8.0, unit="m/s^3", ge=0.1, le=200, label="max jerk")
    """Maximum jerk (rate of change of the acceleration) of the controllers and of the missions' speed
    profiles; default 8, PX4's MPC_JERK_MAX."""
    min_clearance: float = param(default=2.0, unit="m", ge=0, le=200, label="min clearance")
    """Minimum distance of every trajectory sample and segment from the structure."""
    min_separation: float = param(default=2.0, unit="m", ge=0, le=200, label="min separation")
    """Minimum distance between any two UAVs at all times."""
    gimbal_pitch_min_deg: float = param(default=-90.0, unit="deg", ge=-90, le=90, label="gimbal pitch min")
    """Lowest pitch the camera gimbal reaches (negative looking down; -90 straight down)."""
    gimbal_pitch_max_deg: float = param(default=30.0, unit="deg", ge=-90, le=90, label="gimbal pitch max")
    """Highest pitch the camera gimbal reaches (positive looking up; many inspection
    gimbals tilt further up than the 30 degrees of consumer cameras)."""
    min_agl: float = param(default=2.0, unit="m", ge=0, le=500, label="min height above ground")
    """Minimum height above the declared ground (``structure.ground_z``) of every airborne
    sample, inspection and transit: the floor of every planner's safe set."""

    def validate(self) -> None:
        check(
            self.gimbal_pitch_min_deg < self.gimbal_pitch_max_deg,
            f"gimbal_pitch_min_deg: must be < gimbal_pitch_max_deg ({self.gimbal_pitch_max_deg}), "
            f"got {self.gimbal_pitch_min_deg}",
        )


@dataclass
class Scenario:
    """A parsed scenario; see the module docstring for the JSON layout."""

    planner: str
    """Planner name, e.g. "inspection", "coverage", "circumnavigation", "orbit"."""
    structure: StructureRef
    """The structure to plan on."""
    agents: AgentsSpec = field(default_factory=AgentsSpec)
    """The UAV team."""
    landmarks: LandmarkSpec = field(default_factory=LandmarkSpec)
    """Landmark sampling."""
    vehicle: VehicleLimits = field(default_factory=VehicleLimits)
    """Vehicle limits."""
    perception: dict = field(default_factory=dict)
    """Perception model: ``{"model": NAME, ...parameters}``; parsed by planner.perception."""
    sections: dict = field(default_factory=dict)
    """Planner-specific sections by name (raw JSON objects)."""
    name: str = ""
    """Free-form scenario name."""
    description: str = ""
    """Free-form description."""
    base_dir: str = "."
    """Folder that relative structure paths resolve against (the scenario file's folder)."""

    def ground_z(self, structure_low_z: float) -> float:
        """The declared ground (m): ``structure.ground_z``, else the structure's lowest point
        ``structure_low_z`` (DESIGN.md section 8.1)."""
        return float(structure_low_z if self.structure.ground_z is None else self.structure.ground_z)

    def floor_z(self, structure_low_z: float) -> float:
        """The floor of the safe set (m): declared ground + ``vehicle.min_agl``."""
        return self.ground_z(structure_low_z) + float(self.vehicle.min_agl)

    def safe_floor(self, structure, z_min: float | None = None) -> float | None:
        """The floor (m, local z) of a planner's safe set: an explicit planner ``z_min`` if
        given, else :meth:`floor_z` of ``structure`` (its ``bounds``); None without a structure."""
        if z_min is not None:
            return float(z_min)
        if structure is None:
            return None
        return self.floor_z(float(np.asarray(structure.bounds[0])[2]))

    def section(self, name: str) -> dict:
        """The raw planner section ``name`` (empty dict when absent)."""
        return self.sections.get(name) or {}

    def to_dict(self) -> dict:
        """JSON object that :func:`load_scenario` reads back to an equal scenario."""
        out = {
            "planner": self.planner,
            "structure": config_to_dict(self.structure),
            "agents": config_to_dict(self.agents),
            "landmarks": config_to_dict(self.landmarks),
            "vehicle": config_to_dict(self.vehicle),
            "perception": dict(self.perception),
        }
        if self.name:
            out["name"] = self.name
        if self.description:
            out["description"] = self.description
        out.update({k: v for k, v in self.sections.items()})
        return out


_COMMON_KEYS = {
    "planner",
    "structure",
    "agents",
    "landmarks",
    "vehicle",
    "perception",
    "name",
    "description",
    "$schema",
    "comment",
    "notes",
}


def known_planners() -> tuple[str, ...]:
    """Names of the planners this installation provides."""
    return tuple(PLANNERS)


def load_scenario(source: str | os.PathLike | dict, *, base_dir: str | None = None) -> Scenario:
    """Parse a scenario from a JSON file path or an already-decoded dict.

    Raises :class:`ScenarioError` with a message naming the field on any problem.
    """
    if isinstance(source, dict):
        data = source
        base = base_dir or "."
    else:
        path = Path(source)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ScenarioError(f"scenario file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"cannot read scenario file {path}: {exc}") from None
        try:
            data = json.loads(text, parse_constant=_reject_constant)
        except ScenarioError:
            raise
        except json.JSONDecodeError as exc:
            raise ScenarioError(f"scenario file {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
        base = base_dir or str(path.parent)
    if not isinstance(data, dict):
        raise ScenarioError("scenario: must be a JSON object")
    if "planner" not in data:
        raise ScenarioError("planner: missing required field")
    planner = data["planner"]
    planners = known_planners()
    if not isinstance(planner, str) or planner not in planners:
        raise ScenarioError(f"planner: unknown planner {planner!r} (known: {', '.join(planners)})")
    if "structure" not in data:
        raise ScenarioError("structure: missing required field")
    unknown = sorted(set(data) - _COMMON_KEYS - set(planners))
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown field")
    perception = data.get("perception") or {}
    if not isinstance(perception, dict):
        raise ScenarioError("perception: must be an object")
    sections = {}
    for name in planners:
        if name in data:
            if not isinstance(data[name], dict):
                raise ScenarioError(f"{name}: must be an object")
            sections[name] = data[name]
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise ScenarioError(f"{key}: must be a string")
    return Scenario(
        planner=planner,
        structure=config_from_dict(StructureRef, data["structure"], "structure"),
        agents=config_from_dict(AgentsSpec, data.get("agents"), "agents"),
        landmarks=config_from_dict(LandmarkSpec, data.get("landmarks"), "landmarks"),
        vehicle=config_from_dict(VehicleLimits, data.get("vehicle"), "vehicle"),
        perception=dict(perception),
        sections=sections,
        name=data.get("name", ""),
        description=data.get("description", ""),
        base_dir=base,
    )


def _reject_constant(name: str) -> Any:
    raise ScenarioError(f"scenario: {name} is not a valid JSON number")


# --------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------

LANDMARKS_FILE = "landmarks.npz"
"""Landmarks of a plan folder: ``q (M, 3)`` positions and ``m (M, 3)`` outward normals."""

MODE_NAMES = ("gradient", "pose", "done", "transit", "hold")
"""Mode codes used in trajectories: index into this tuple."""


@dataclass
class AgentTrajectory:
    """Dense simulated samples of one UAV.

    ``t: (T,) float`` seconds, ``p: (T, 3) float`` positions (ENU, m), ``n: (T, 3) float``
    unit camera axes, ``mode: (T,) int`` indices into :data:`MODE_NAMES`, and optionally
    ``contributing: (T,) bool`` -- whether the camera adds coverage at that sample (photo
    trigger candidates).
    """

    t: np.ndarray
    p: np.ndarray
    n: np.ndarray
    mode: np.ndarray
    contributing: np.ndarray | None = None

    @property
    def path_length(self) -> float:
        """Length of the polyline through the samples, m."""
        if len(self.p) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.p, axis=0), axis=1).sum())


@dataclass
class PlanResult:
    """Everything a planning run produces. ``summary`` is what goes to result.json (besides
    ``history`` and ``agents``); trajectories go to per-UAV CSV/NPZ files."""

    planner: str
    completed: bool
    t_complete: float | None
    n_landmarks: int
    coverage_fraction: float
    wall_time_s: float
    agents: list[dict]
    """Per UAV: id, cloud_accesses, path_length_m, flight_time_s, min_clearance_m, ..."""
    min_separation_m: float | None
    history: dict
    """Time series: ``t`` plus planner-specific series (E_true, E_cloud / gamma, ...)."""
    trajectories: list[AgentTrajectory] = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    """Planner-specific fields merged into result.json (events, partition, residuals, ...)."""
    scenario: dict = field(default_factory=dict)
    """The scenario that produced this result (for reproducibility and export)."""
    landmarks: tuple[np.ndarray, np.ndarray] | None = None
    """``(q (M, 3), m (M, 3))``: the landmarks planned for, written to ``landmarks.npz``."""

    def to_json_dict(self) -> dict:
        out = {
            "planner": self.planner,
            "completed": bool(self.completed),
            "t_complete": None if self.t_complete is None else float(self.t_complete),
            "n_landmarks": int(self.n_landmarks),
            "coverage_fraction": float(self.coverage_fraction),
            "wall_time_s": float(self.wall_time_s),
            "agents": config_to_dict(self.agents),
            "min_separation_m": None if self.min_separation_m is None else float(self.min_separation_m),
            "history": config_to_dict(self.history),
            "trajectory_files": [
                {"agent": i, "csv": f"agent_{i}.csv", "npz": f"agent_{i}.npz"} for i in range(len(self.trajectories))
            ],
        }
        if self.landmarks is not None:
            out["landmarks_file"] = LANDMARKS_FILE
        for key, value in self.extra.items():
            out[key] = config_to_dict(value)
        out["scenario"] = self.scenario
        return _json_safe(out)


def _json_safe(obj: Any) -> Any:
    """Replace non-finite floats by None so the file is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_result(result: PlanResult, out_dir: str | os.PathLike) -> Path:
    """Write ``result.json`` and ``agent_<i>.csv`` / ``agent_<i>.npz`` into ``out_dir``.

    Every file is written to a temporary name and renamed, so a crash never leaves a
    half-written result; result.json is written last.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for i, traj in enumerate(result.trajectories):
        arrays = {"t": traj.t, "p": traj.p, "n": traj.n, "mode": traj.mode}
        if traj.contributing is not None:
            arrays["contributing"] = traj.contributing
        # Uncompressed: float trajectories shrink ~2x at 15x the CPU (14 of the 6.9 thesis
        # plan's ~70 ms of writing); the CSV beside it is the portable copy anyway.
        _atomic_write(out / f"agent_{i}.npz", lambda fh, a=arrays: np.savez(fh, **a))
        _atomic_write(out / f"agent_{i}.csv", lambda fh, tr=traj: fh.write(_trajectory_csv(tr).encode()))
    if result.landmarks is not None:
        q, m = (np.asarray(a, dtype=np.float64) for a in result.landmarks)
        _atomic_write(out / LANDMARKS_FILE, lambda fh: np.savez_compressed(fh, q=q, m=m))
    text = json.dumps(result.to_json_dict(), indent=1, allow_nan=False)
    _atomic_write(out / "result.json", lambda fh: fh.write(text.encode()))
    return out / "result.json"


def _trajectory_csv(traj: AgentTrajectory) -> str:
    header = "t,x,y,z,nx,ny,nz,mode" + (",contributing" if traj.contributing is not None else "")
    # One %-format per row over plain Python values (8x faster than formatting each number;
    # "%.6f" writes what f"{v:.6f}" writes, nan and inf included).
    row = "%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%.6f,%s" + (",%s" if traj.contributing is not None else "")
    names = list(MODE_NAMES)
    columns = [
        np.asarray(traj.t, dtype=np.float64)[:, None],
        np.asarray(traj.p, dtype=np.float64),
        np.asarray(traj.n, dtype=np.float64),
    ]
    values = np.concatenate(columns, axis=1).tolist()
    modes = [names[m] for m in np.asarray(traj.mode, dtype=np.int64).tolist()]
    if traj.contributing is None:
        rows = [row % (*v, mode) for v, mode in zip(values, modes)]
    else:
        flags = ["1" if c else "0" for c in np.asarray(traj.contributing).tolist()]
        rows = [row % (*v, mode, flag) for v, mode, flag in zip(values, modes, flags)]
    return "\n".join([header, *rows]) + "\n"


def read_result(out_dir: str | os.PathLike) -> tuple[dict, list[AgentTrajectory]]:
    """Read ``result.json`` and the per-UAV NPZ trajectories written by :func:`write_result`."""
    out = Path(out_dir)
    with open(out / "result.json", encoding="utf-8") as fh:
        summary = json.load(fh)
    trajectories = []
    for entry in summary.get("trajectory_files", []):
        with np.load(out / entry["npz"]) as z:
            trajectories.append(
                AgentTrajectory(
                    t=z["t"],
                    p=z["p"],
                    n=z["n"],
                    mode=z["mode"],
                    contributing=z["contributing"] if "contributing" in z else None,
                )
            )
    return summary, trajectories
