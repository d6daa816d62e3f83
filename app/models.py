"""Pydantic request/response models of the REST API.

The scenario sections are generated from the planner's own dataclasses
(:mod:`planner.scenario`) by :func:`model_from_dataclass`, field docstrings included, so the
OpenAPI schema documents exactly the parameters the planner reads and cannot drift from it.
Request bodies are still validated by :func:`planner.scenario.load_scenario` (range checks,
field-named messages); the pydantic layer documents and type-checks.
"""

from __future__ import annotations

from datetime import datetime, timezone
from enum import Enum
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, create_model
from pydantic.fields import FieldInfo

from app.wire import JobState
from planner.scenario import AgentsSpec, LandmarkSpec, StructureRef, VehicleLimits
from planner.sections import PERCEPTION_SECTIONS, PLANNERS, perception_section, planner_section

__all__ = [
    "ErrorResponse",
    "JobState",
    "ScenarioRequest",
    "CompareRequest",
    "PlanStatus",
    "PlanList",
    "PlanAccepted",
    "StructureInfo",
    "StructureList",
    "HealthResponse",
    "ExportFormat",
    "ExportFormats",
    "section_model",
    "timestamp",
]


def section_model(
    cls: type,
    *,
    name: str,
    exclude: tuple[str, ...] = (),
    required: tuple[str, ...] = (),
    extra_fields: dict[str, Any] | None = None,
) -> type[BaseModel]:
    """A pydantic model with the fields of section ``cls`` exactly as declared there (type,
    default, bounds, unit, help: :mod:`planner.schema`), for request bodies and the OpenAPI
    schema. ``exclude`` drops fields the API does not accept (a server file path),
    ``required`` makes optional ones required, ``extra_fields`` adds (type, Field) pairs."""
    fields: dict[str, Any] = {}
    for field_name, info in cls.__pydantic_fields__.items():
        if field_name in exclude:
            continue
        if field_name in required:
            info = FieldInfo.merge_field_infos(info, default=...)
        fields[field_name] = (info.annotation, info)
    fields.update(extra_fields or {})
    return create_model(name, __config__=ConfigDict(extra="forbid"), __doc__=(cls.__doc__ or "").strip(), **fields)


def timestamp(value: float | None) -> datetime | None:
    """Unix time (the store's format) to an aware UTC datetime."""
    return None if value is None else datetime.fromtimestamp(value, tz=timezone.utc)


# ------------------------------------------------------------------------------ errors


class ErrorResponse(BaseModel):
    """Every error: a status code and one clear sentence."""

    detail: str = Field(description="What went wrong, naming the offending field or resource.")


# ------------------------------------------------------------------------------ scenario

StructureRefModel = section_model(StructureRef, name="StructureRef", exclude=("path",), required=("id",))
AgentsModel = section_model(AgentsSpec, name="Agents")
LandmarksModel = section_model(LandmarkSpec, name="Landmarks")
VehicleModel = section_model(VehicleLimits, name="VehicleLimits")
PerceptionModel = Annotated[
    Union[
        tuple(  # type: ignore[valid-type]
            section_model(
                perception_section(model),
                name=f"{model.capitalize()}Perception",
                extra_fields={"model": (Literal[model], Field(description="Perception model name."))},
            )
            for model in PERCEPTION_SECTIONS
        )
    ],
    Field(discriminator="model"),
]
"""``{"model": NAME, ...}``: one schema per perception model, told apart by ``model``."""
PLANNER_SECTION_MODELS = {
    name: section_model(planner_section(name), name=f"{name.capitalize()}Section") for name in PLANNERS
}


class _ScenarioCommon(BaseModel):
    """A planning scenario -- the same schema as the CLI's scenario file, except that the
    structure is referenced by ``id`` (an uploaded structure or a built-in demo name).

    Planner-specific parameters go in a section named after the planner (``"inspection":
    {...}``, ``"coverage": {...}``); they are validated by the planner itself."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"planner": "inspection", "structure": {"id": "thesis_sinusoid"}, "agents": {"count": 3}}]
        },
    )

    planner: str = Field(description="Planner name, e.g. inspection, coverage, circumnavigation, orbit.")
    structure: StructureRefModel = Field(description="Structure to plan on.")  # type: ignore[valid-type]
    agents: AgentsModel | None = Field(None, description="The UAV team.")  # type: ignore[valid-type]
    landmarks: LandmarksModel | None = Field(None, description="Landmark sampling.")  # type: ignore[valid-type]
    vehicle: VehicleModel | None = Field(None, description="Vehicle limits.")  # type: ignore[valid-type]
    perception: PerceptionModel | None = Field(  # type: ignore[valid-type]
        None, description='Perception model: {"model": NAME, ...parameters}.'
    )
    name: str | None = Field(None, description="Free-form scenario name.")
    description: str | None = Field(None, description="Free-form description.")

    def to_scenario_dict(self) -> dict:
        """The JSON object for :func:`planner.scenario.load_scenario` (only what was sent)."""
        return self.model_dump(mode="json", exclude_unset=True, exclude_none=True)


ScenarioRequest = create_model(
    "ScenarioRequest",
    __base__=_ScenarioCommon,
    __doc__=_ScenarioCommon.__doc__,
    **{
        name: (model | None, Field(None, description=f"Parameters of the {name} planner."))  # type: ignore[valid-type]
        for name, model in PLANNER_SECTION_MODELS.items()
    },
)
"""The scenario request with one typed section per planner (from :data:`planner.sections.PLANNERS`)."""


# ------------------------------------------------------------------------------ plans


class PlanLinks(BaseModel):
    self: str
    events: str
    result: str
    cancel: str


class PlanStatus(BaseModel):
    """A planning job: state, latest progress and, once finished, its summary."""

    id: str
    state: JobState
    planner: str
    structure_id: str
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    cancel_requested: bool = False
    progress: dict[str, Any] | None = Field(
        None, description="Latest progress event (simulated time t, coverage_fraction, E_true, E_cloud, agents)."
    )
    summary: dict[str, Any] | None = Field(
        None, description="result.json without history: completed, t_complete, coverage_fraction, agents, ..."
    )
    error: str | None = Field(None, description="Why the job failed or was cancelled.")
    queued_reason: str | None = Field(
        None, description="While queued: why it is not running yet (e.g. no worker registered, all busy)."
    )
    links: PlanLinks

    @classmethod
    def from_job(cls, job: dict, *, prefix: str = "/api") -> "PlanStatus":
        base = f"{prefix}/{'compares' if job['planner'] == 'compare' else 'plans'}/{job['id']}"
        return cls(
            id=job["id"],
            state=job["state"],
            planner=job["planner"],
            structure_id=job["structure_id"],
            created_at=timestamp(job["created_at"]),
            started_at=timestamp(job["started_at"]),
            finished_at=timestamp(job["finished_at"]),
            cancel_requested=job["cancel_requested_at"] is not None,
            progress=job["progress"],
            summary=job["summary"],
            error=job["error"],
            links=PlanLinks(
                self=base, events=f"{prefix}/plans/{job['id']}/events", result=f"{base}/result", cancel=f"{base}/cancel"
            ),
        )


class PlanAccepted(BaseModel):
    """Answer to a plan submission (202): the job id and where to follow it."""

    id: str
    state: JobState
    links: PlanLinks


PlannerName = Literal[tuple(PLANNERS)]  # type: ignore[valid-type]
"""A planner of :data:`planner.plan.PLANNERS` (the schema lists them)."""


class CompareRequest(BaseModel):
    """Run several planners on one scenario's structure, team and camera and score them all
    with the same perception model (``inspection-planner compare``)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "scenario": {"planner": "orbit", "structure": {"id": "thesis_sinusoid"}, "agents": {"count": 2}},
                    "planners": ["orbit", "inspection"],
                }
            ]
        },
    )

    scenario: ScenarioRequest = Field(
        description="The shared scenario (its planner sections are used by "
        "each planner; its `planner` field is ignored)."
    )
    planners: list[PlannerName] | None = Field(
        None,
        min_length=1,
        max_length=len(PLANNERS),
        description="Planners to run (default: orbit, inspection, coverage, circumnavigation).",
    )
    C_star: float | None = Field(
        None,
        gt=0,
        le=1e9,
        allow_inf_nan=False,
        description="Coverage each landmark needs to count as done (default: the "
        "scenario's inspection.C_star, else 2).",
    )


class PlanList(BaseModel):
    items: list[PlanStatus]
    total: int = Field(description="Number of jobs matching the filter (for paging).")


# ------------------------------------------------------------------------------ structures


class StructureInfo(BaseModel):
    """An uploaded or built-in structure."""

    id: str = Field(description="Server-generated id (uploads) or demo name (built-ins).")
    builtin: bool
    name: str | None = Field(None, description="Demo description, or the upload's name.")
    filename: str | None = Field(None, description="Sanitised client filename (metadata only).")
    size_bytes: int | None = None
    sha256: str | None = None
    created_at: datetime | None = None
    report: dict[str, Any] | None = Field(
        None, description="planner.geometry.structure report: kind, counts, bounds, surface area, watertight, warnings."
    )

    @classmethod
    def from_meta(cls, meta: dict) -> "StructureInfo":
        return cls(
            id=meta["id"],
            builtin=meta["builtin"],
            name=meta.get("name"),
            filename=meta.get("filename"),
            size_bytes=meta.get("size_bytes"),
            sha256=meta.get("sha256"),
            created_at=timestamp(meta.get("created_at")),
            report=meta.get("report"),
        )


class StructureList(BaseModel):
    items: list[StructureInfo]


# ------------------------------------------------------------------------------ exports


class ExportFormat(str, Enum):
    plan = "plan"
    waypoints = "waypoints"
    kmz = "kmz"
    litchi = "litchi"
    csv = "csv"
    json = "json"


class ExportFormats(BaseModel):
    formats: dict[str, str] = Field(description="Format name -> what it is for.")


# ------------------------------------------------------------------------------ health


class HealthResponse(BaseModel):
    status: Literal["ok", "degraded"]
    version: str
    workers: int = Field(description="Planning worker processes alive.")
    jobs: dict[str, int] = Field(description="Number of jobs per state.")
