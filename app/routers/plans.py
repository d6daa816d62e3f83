"""Plans: submit a scenario as a durable job, follow it (status, server-sent events), cancel
it, download its result."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import re
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Query, Request, Response
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, StreamingResponse

from app.deps import ResourceId, api_error, errors, get_settings, get_store, require_token
from app.jobs.store import COMPARE, FINAL_STATES, JobConflict, JobStore, QueueFull, result_file_name
from app.models import JobState, PlanAccepted, PlanList, PlanStatus, ScenarioRequest
from app.settings import Settings
from app.wire import EventKind, JobState as WireState
from app.sse import event_stream_response, relay

router = APIRouter(prefix="/plans", tags=["plans"], dependencies=[Depends(require_token)])

_RESULT_FILES = re.compile(r"^(result\.json|agent_\d{1,3}\.(csv|npz))$")


def prevalidate(scenario, settings: Settings, structure: dict | None = None) -> None:
    """Checks that would otherwise only fail inside the worker: API limits, the planner's own
    section and the perception parameters (raise ScenarioError naming the field)."""
    # deferred: planner.plan and the structure routes load on the first submission (start-up stays light; no import cycle with structures)
    from planner.plan import planner_module
    from planner.scenario import ScenarioError, config_from_dict
    from planner.sections import planner_section

    spec = scenario.landmarks
    count = spec.grid[0] * spec.grid[1] if spec.grid is not None else spec.count
    if spec.spacing is None and count is not None and count > settings.max_landmarks:
        raise ScenarioError(f"landmarks.count: at most {settings.max_landmarks} on this server, got {count}")
    area = ((structure or {}).get("report") or {}).get("surface_area_m2")
    scale = getattr(scenario.structure, "scale", None) or 1.0
    if area:
        area *= scale * scale  # the report is of the file as stored; the scenario may scale it
    if spec.spacing is not None and area:
        implied = area / (spec.spacing * spec.spacing)  # Poisson-disk: about one landmark per spacing^2
        if implied > settings.max_landmarks:
            raise ScenarioError(
                f"landmarks.spacing: {spec.spacing:g} m on {area:.0f} m^2 of surface is about "
                f"{implied:.0f} landmarks, at most {settings.max_landmarks} on this server"
            )
    planner_module(scenario.planner)  # importable here, or a 422 now rather than a failed job
    config = config_from_dict(planner_section(scenario.planner), scenario.section(scenario.planner), scenario.planner)
    # Sizes derived from several fields, checked before anything is queued.
    horizon = getattr(config, "t_max", None) or getattr(config, "t_final", None)
    step = getattr(config, "dt", None)
    if horizon and step and horizon / step > settings.max_steps:
        raise ScenarioError(
            f"{scenario.planner}.dt: {horizon:g} s / {step:g} s = {horizon / step:.0f} control steps, "
            f"at most {settings.max_steps} on this server (raise dt or lower the horizon)"
        )
    params = dict(scenario.perception)
    name = params.pop("model", None)
    if name is not None:
        # deferred: planner.plan and the structure routes load on the first submission (start-up stays light; no import cycle with structures)
        from planner.perception import MODELS

        if not isinstance(name, str) or name not in MODELS:
            raise ScenarioError(f"perception.model: unknown model {name!r} (known: {', '.join(MODELS)})")
        try:
            config_cls = MODELS[name][0]
        except (ImportError, AttributeError):
            return  # the worker reports it
        config_from_dict(config_cls, params, "perception")


async def structure_report_for_spacing(request: Request, store: JobStore, data: dict) -> None:
    """A landmark spacing implies a count from the surface area: make sure a built-in
    structure's report (parsed lazily) is known before :func:`prevalidate` checks it."""
    # deferred: planner.plan and the structure routes load on the first submission (start-up stays light; no import cycle with structures)
    from app.routers.structures import with_report

    spacing = (data.get("landmarks") or {}).get("spacing") if isinstance(data.get("landmarks"), dict) else None
    sid = (data.get("structure") or {}).get("id") if isinstance(data.get("structure"), dict) else None
    if spacing is None or not isinstance(sid, str):
        return
    meta = await asyncio.to_thread(store.get_structure, sid)
    if meta is not None:
        await with_report(request, store, meta)


def validated_scenario(data: dict, settings: Settings, store: JobStore, *, planners=None):
    """Parse and check a scenario request: ``(Scenario, structure meta)``; 422 naming the
    field otherwise. ``planners`` (a comparison) checks each planner's section too."""
    # deferred: planner.plan and the structure routes load on the first submission (start-up stays light; no import cycle with structures)
    from planner.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(data)
        structure = store.get_structure(scenario.structure.id)
        if structure is None:
            known = ", ".join(m["id"] for m in store.list_structures(builtin=True)) or "none"
            raise ScenarioError(
                f"structure.id: unknown structure {scenario.structure.id!r} (upload one with "
                f"POST /api/structures; built-in: {known})"
            )
        if planners is None:
            others = sorted(set(scenario.sections) - {scenario.planner})
            if others:
                raise ScenarioError(
                    f"{others[0]}: a section for another planner (this plan runs "
                    f"{scenario.planner!r}); remove it, or compare planners with POST /api/compares"
                )
        for name in planners or (scenario.planner,):
            prevalidate(dataclasses.replace(scenario, planner=name), settings, structure)
    except ScenarioError as exc:
        raise api_error(422, str(exc)) from None
    return scenario, structure


def _job_or_404(store: JobStore, job_id: str) -> dict:
    job = store.get_job(job_id)
    if job is None:
        raise api_error(404, f"plan {job_id!r} not found")
    return job


@router.post(
    "",
    status_code=202,
    response_model=PlanAccepted,
    summary="Queue a planning job",
    description='The body is a scenario (the CLI\'s scenario file with `structure: {"id": ...}`). '
    "It is validated at once (422 naming the field); planning runs in a worker process. "
    "Follow the job with `GET /plans/{id}` or `GET /plans/{id}/events`.",
    responses=errors(400, 404, 413, 422, 429, 507),
)
async def submit_plan(
    body: ScenarioRequest,
    request: Request,
    response: Response,
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> PlanAccepted:
    data = body.to_scenario_dict()
    await structure_report_for_spacing(request, store, data)
    scenario, structure = await asyncio.to_thread(validated_scenario, data, settings, store)
    try:
        job = await asyncio.to_thread(
            store.create_job,
            scenario=scenario.to_dict(),
            planner=scenario.planner,
            structure_id=structure["id"],
            structure_path=structure["path"],
            max_queued=settings.max_queued_jobs,
        )
    except QueueFull as exc:
        raise api_error(429, str(exc)) from None
    status = PlanStatus.from_job(job)
    response.headers["Location"] = status.links.self
    return PlanAccepted(id=job["id"], state=job["state"], links=status.links)


@router.get("", response_model=PlanList, summary="List plans, newest first", responses=errors(422))
def list_plans(
    store: JobStore = Depends(get_store),
    state: Annotated[JobState | None, Query(description="Only jobs in this state.")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> PlanList:
    jobs, total = store.list_jobs(state=state.value if state else None, limit=limit, offset=offset)
    return PlanList(items=[PlanStatus.from_job(j) for j in jobs], total=total)


@router.get(
    "/{plan_id}", response_model=PlanStatus, summary="State, progress and summary of a plan", responses=errors(404, 422)
)
def get_plan(plan_id: ResourceId, request: Request, store: JobStore = Depends(get_store)) -> PlanStatus:
    status = PlanStatus.from_job(_job_or_404(store, plan_id))
    pool = getattr(request.app.state, "pool", None)
    if status.state == "queued":  # the task engine says why (no worker registered, all busy)
        status.queued_reason = pool.queue_reason() if pool is not None else "no planning workers in this server"
    return status


@router.post(
    "/{plan_id}/cancel",
    response_model=PlanStatus,
    summary="Cancel a queued or running plan",
    description="A queued plan is cancelled at once; a running plan stops at the planner's next "
    "check (its state becomes `cancelled` shortly after; follow the events).",
    responses=errors(404, 409, 422),
)
def cancel_plan(plan_id: ResourceId, store: JobStore = Depends(get_store)) -> PlanStatus:
    try:
        store.request_cancel(plan_id)
    except KeyError:
        raise api_error(404, f"plan {plan_id!r} not found") from None
    except JobConflict as exc:
        raise api_error(409, str(exc)) from None
    return PlanStatus.from_job(_job_or_404(store, plan_id))


def _result_dir(settings: Settings, store: JobStore, plan_id: str, *, compare: bool = False) -> Path:
    """Result folder of a succeeded plan (``compare``: of a succeeded comparison); 404/409 otherwise."""
    job = _job_or_404(store, plan_id)
    if (job["planner"] == COMPARE) != compare:
        other = "comparison (see /api/compares/{id})" if job["planner"] == COMPARE else "plan (see /api/plans/{id})"
        raise api_error(409, f"job {plan_id!r} is a {other}")
    if job["state"] != WireState.succeeded.value:
        detail = f"plan {plan_id!r} is {job['state']}; results exist only for succeeded plans"
        if job["error"]:
            detail += f" ({job['error']})"
        raise api_error(409, detail)
    folder = settings.results_dir / plan_id
    if not (folder / result_file_name(job["planner"])).is_file():
        raise api_error(404, f"plan {plan_id!r}: its result files are missing on the server")
    return folder


@router.get(
    "/{plan_id}/result",
    summary="result.json of a succeeded plan",
    responses={
        200: {
            "content": {"application/json": {"schema": {"type": "object"}}},
            "description": "The planner's result.json (DESIGN §8).",
        },
        **errors(404, 409, 422),
    },
)
def get_result(
    plan_id: ResourceId, settings: Settings = Depends(get_settings), store: JobStore = Depends(get_store)
) -> FileResponse:
    folder = _result_dir(settings, store, plan_id)
    return FileResponse(folder / "result.json", media_type="application/json")


@router.get(
    "/{plan_id}/files/{name}",
    summary="A file of the result (result.json, agent_<i>.csv / .npz)",
    responses={
        200: {"content": {"application/octet-stream": {}, "text/csv": {}, "application/json": {}}},
        **errors(404, 409, 422),
    },
)
def get_result_file(
    plan_id: ResourceId,
    name: Annotated[
        str, PathParam(pattern=_RESULT_FILES.pattern, description="result.json, agent_<i>.csv or agent_<i>.npz")
    ],
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> FileResponse:
    path = _result_dir(settings, store, plan_id) / name
    if not path.is_file():
        raise api_error(404, f"plan {plan_id!r} has no file {name!r}")
    media = {".json": "application/json", ".csv": "text/csv"}.get(path.suffix, "application/octet-stream")
    return FileResponse(path, media_type=media, filename=name)


@router.get(
    "/{plan_id}/events",
    summary="Server-sent events of a plan until it ends",
    description="`text/event-stream`. Events: `state` ({state}), `progress` (the payload of "
    "planner.plan: t, coverage_fraction, E_true, E_cloud, agents[{id, mode, p, n}], "
    "cloud_accesses since the previous event; plus wall_time_s) and one final `end` "
    "({state, error, summary}), after which the stream closes. Each event has an id "
    "(1, 2, ...); reconnect with `Last-Event-ID` (or `?last_event_id=`) to resume "
    "without loss or duplicates.\n\n"
    "Per-landmark state is the job's latest snapshot, attached to a `progress` or `end` "
    "event whenever it changed since the last one sent on this connection (a new or "
    "resumed connection gets the current one with its first such event), as base64 "
    "text: `landmark_coverage_u8` -- M bytes, byte k = floor(255 min(Gamma_k / C*, 1)), "
    "decode as byte/255, 255 = done; `landmark_owner_i16` -- M little-endian int16, "
    "the owning UAV of each landmark (coverage planner). Older plans may carry "
    "`landmark_coverage` as a list of floats instead.",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {"schema": {"type": "string"}}}, "description": "The event stream."},
        **errors(400, 404, 422),
    },
)
async def plan_events(
    plan_id: ResourceId,
    request: Request,
    last_event_id: Annotated[str | None, Header(description="Resume after this event id.")] = None,
    resume_after: Annotated[
        int | None, Query(alias="last_event_id", ge=0, le=2**62, description="Same as the header.")
    ] = None,
    store: JobStore = Depends(get_store),
    settings: Settings = Depends(get_settings),
):
    after = resume_after or 0
    if last_event_id is not None and last_event_id.strip():
        if not last_event_id.strip().isdigit() or len(last_event_id.strip()) > 18:
            raise api_error(400, f"Last-Event-ID must be a non-negative integer, got {last_event_id[:40]!r}")
        after = int(last_event_id.strip())
    if await asyncio.to_thread(store.job_state, plan_id) is None:
        raise api_error(404, f"plan {plan_id!r} not found")
    # Poll at least twice per event interval so that every stored event (and the landmark
    # snapshot it carries) goes out on its own instead of two arriving in one batch.
    poll_s = min(settings.poll_interval_s, max(settings.event_interval_s / 2, 0.01))
    return event_stream_response(_event_stream(request, store, plan_id, after, poll_s))


def _events_with_snapshot(
    store: JobStore, plan_id: str, after: int, snapshot_sent: int
) -> tuple[list[tuple[int, str, str]], int]:
    """The next events, the job's landmark snapshot attached to the newest ``progress`` event
    of the batch at or after the snapshot's own event (the ``end`` event when the batch has
    no such progress event) when it is newer than ``snapshot_sent``; returns (events, seq of
    the snapshot now sent)."""
    rows = store.events_after(plan_id, after)
    if not rows:
        return rows, snapshot_sent
    seq = store.landmark_snapshot_seq(plan_id)
    if seq <= snapshot_sent:
        return rows, snapshot_sent
    # Progress first: clients fold landmark state from progress events (an end event closes).
    fresh = [i for i, (ev_seq, _, data) in enumerate(rows) if ev_seq >= seq and data.endswith("}")]
    target = next(
        (i for i in reversed(fresh) if rows[i][1] == EventKind.progress.value),
        next((i for i in fresh if rows[i][1] == EventKind.end.value), None),
    )
    if target is None:
        return rows, snapshot_sent  # the snapshot's event is in a later batch
    seq, parts = store.landmark_snapshot(plan_id)
    if not parts:
        return rows, snapshot_sent
    ev_seq, kind, data = rows[target]
    extra = ",".join(f'"{k}":"{v}"' for k, v in parts.items())  # base64 needs no JSON escaping
    rows[target] = (ev_seq, kind, data[:-1] + ("," if data != "{}" else "") + extra + "}")
    return rows, seq


def _event_stream(request: Request, store: JobStore, plan_id: str, after: int, poll_s: float):
    cursor = {"after": after, "snapshot": 0}

    def fetch():
        rows, cursor["snapshot"] = _events_with_snapshot(store, plan_id, cursor["after"], cursor["snapshot"])
        if rows:
            cursor["after"] = rows[-1][0]
        return rows

    def ended() -> bool:
        # The end event is written with the final state; once nothing is left, stop.
        state = store.job_state(plan_id)
        return (state is None or state in FINAL_STATES) and not store.events_after(plan_id, cursor["after"])

    return relay(request, fetch, poll_s=poll_s, ended=ended)


def result_json(settings: Settings, store: JobStore, plan_id: str) -> dict:
    """The parsed result.json of a succeeded plan (for other routers)."""
    folder = _result_dir(settings, store, plan_id)
    return json.loads((folder / "result.json").read_text(encoding="utf-8"))
