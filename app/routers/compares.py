"""Comparisons: run several planners on one scenario as one durable job
(:func:`planner.compare.compare_planners`), then download ``compare.json``, ``report.md``
and the charts. A comparison is a job like a plan: it is listed by ``GET /plans``, its
events stream from ``GET /plans/{id}/events``, and it is cancelled the same way."""

from __future__ import annotations

from typing import Annotated

import asyncio

from fastapi import APIRouter, Depends, Request, Response
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from app.deps import ResourceId, api_error, errors, get_settings, get_store, require_token
from app.jobs.store import COMPARE, JobStore, QueueFull
from app.models import CompareRequest, PlanAccepted, PlanStatus
from app.routers.plans import _job_or_404, _result_dir, cancel_plan, structure_report_for_spacing, validated_scenario
from app.settings import Settings

router = APIRouter(prefix="/compares", tags=["compares"], dependencies=[Depends(require_token)])

_FILES = r"^(compare\.json|report\.md|[a-z_]{1,40}\.png)$"
_MEDIA = {".json": "application/json", ".md": "text/markdown", ".png": "image/png"}


@router.post(
    "",
    status_code=202,
    response_model=PlanAccepted,
    summary="Queue a comparison of planners",
    description="Runs each planner on the same landmarks and starts, scores every result with the "
    "same perception model and writes a report. Follow it with `GET /compares/{id}` or "
    "`GET /plans/{id}/events` (progress events: `{planner, done, of}`).",
    responses=errors(400, 413, 422, 429, 507),
)
async def submit_compare(
    body: CompareRequest,
    request: Request,
    response: Response,
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> PlanAccepted:
    # deferred: the API loads planner.compare only when a comparison is submitted
    from planner.compare import DEFAULT_PLANNERS

    planners = tuple(body.planners) if body.planners else None
    data = body.scenario.to_scenario_dict()
    await structure_report_for_spacing(request, store, data)
    scenario, structure = await asyncio.to_thread(
        validated_scenario, data, settings, store, planners=planners or DEFAULT_PLANNERS
    )
    options = {"scenario": scenario.to_dict(), "planners": list(planners) if planners else None, "C_star": body.C_star}
    try:
        job = await asyncio.to_thread(
            store.create_job,
            scenario=options,
            planner=COMPARE,
            structure_id=structure["id"],
            structure_path=structure["path"],
            max_queued=settings.max_queued_jobs,
        )
    except QueueFull as exc:
        raise api_error(429, str(exc)) from None
    status = PlanStatus.from_job(job)
    response.headers["Location"] = status.links.self
    return PlanAccepted(id=job["id"], state=job["state"], links=status.links)


@router.get(
    "/{compare_id}",
    response_model=PlanStatus,
    summary="State, progress and summary of a comparison",
    description="Once succeeded, `summary.planners` is the metrics table (one row per planner).",
    responses=errors(404, 409, 422),
)
def get_compare(compare_id: ResourceId, store: JobStore = Depends(get_store)) -> PlanStatus:
    job = _job_or_404(store, compare_id)
    if job["planner"] != COMPARE:
        raise api_error(409, f"job {compare_id!r} is a plan (see /api/plans/{compare_id})")
    return PlanStatus.from_job(job)


@router.post(
    "/{compare_id}/cancel",
    response_model=PlanStatus,
    summary="Cancel a queued or running comparison",
    responses=errors(404, 409, 422),
)
def cancel_compare(compare_id: ResourceId, store: JobStore = Depends(get_store)) -> PlanStatus:
    get_compare(compare_id, store)
    return cancel_plan(compare_id, store)


@router.get(
    "/{compare_id}/result",
    summary="compare.json of a succeeded comparison",
    responses={
        200: {
            "content": {"application/json": {"schema": {"type": "object"}}},
            "description": "Metrics per planner, skipped planners, missed landmarks.",
        },
        **errors(404, 409, 422),
    },
)
def get_compare_result(
    compare_id: ResourceId, settings: Settings = Depends(get_settings), store: JobStore = Depends(get_store)
) -> FileResponse:
    folder = _result_dir(settings, store, compare_id, compare=True)
    return FileResponse(folder / "compare.json", media_type="application/json")


@router.get(
    "/{compare_id}/files/{name}",
    summary="A file of the report (compare.json, report.md, charts)",
    responses={
        200: {"content": {"text/markdown": {}, "image/png": {}, "application/json": {}}},
        **errors(404, 409, 422),
    },
)
def get_compare_file(
    compare_id: ResourceId,
    name: Annotated[str, PathParam(pattern=_FILES, description="compare.json, report.md or a chart (*.png)")],
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> FileResponse:
    path = _result_dir(settings, store, compare_id, compare=True) / name
    if not path.is_file():
        raise api_error(404, f"comparison {compare_id!r} has no file {name!r}")
    return FileResponse(path, media_type=_MEDIA[path.suffix], filename=name)
