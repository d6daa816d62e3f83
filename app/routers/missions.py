"""Distributed inspections (planner.distributed.agent processes sharing a Redis repository): their
status and a server-sent-event relay of the observer's progress events.

The observer (``inspection-planner observe ... --publish``) rebuilds the true coverage
from the agents' published poses and appends progress events -- the same payload as a
plan's ``progress`` events -- to the mission's Redis stream ``inspection:{ID}:progress``,
ending with one ``end`` event. ``GET /missions/{id}/events`` relays that stream with the
framing of ``GET /plans/{id}/events`` (ids are Redis stream ids; ``Last-Event-ID``
resumes), so a client that follows plans can follow a mission the same way.

Needs ``INSPECTION_PLANNER_REDIS_URL``; without it these routes answer 409.
"""

from __future__ import annotations

import asyncio
import json
import re
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request

from app.deps import ResourceId, api_error, errors, get_settings, require_token
from app.settings import Settings
from app.sse import event_stream_response, relay

router = APIRouter(prefix="/missions", tags=["missions"], dependencies=[Depends(require_token)])

_STREAM_ID = re.compile(r"^\d{1,20}-\d{1,20}$")


def _repository(settings: Settings, mission: str):
    # deferred: redis is the optional [distributed] extra
    from planner.cloud.redis_repository import RedisRepository

    if not settings.redis_url:
        raise api_error(409, "distributed missions need a Redis server: set INSPECTION_PLANNER_REDIS_URL")
    repo = RedisRepository(settings.redis_url, mission)
    if not repo.exists():
        raise api_error(404, f"mission {mission!r} not found")
    return repo


@router.get(
    "/{mission}",
    summary="Status of a distributed inspection (agents, repository estimate)",
    responses=errors(404, 409, 422),
)
def mission_status(mission: ResourceId, settings: Settings = Depends(get_settings)) -> dict:
    repo = _repository(settings, mission)
    est = repo.estimates()
    meta = repo.meta()
    scenario = json.loads(meta["scenario"]) if meta.get("scenario") else None
    return {
        "id": mission,
        "n_landmarks": repo.n_landmarks,
        "n_agents": int(meta.get("n_agents", 0)),
        "scenario": scenario,
        "E_cloud": float(est.sum()),
        "unfinished_in_cloud": int((est > 0).sum()),
        "completed": not est.any(),
        "cloud_accesses": len(repo.access_log),
        "agents": {str(k): v for k, v in sorted(repo.statuses().items())},
    }


@router.get(
    "/{mission}/events",
    summary="Server-sent events of a distributed inspection (observer relay)",
    responses=errors(400, 404, 409, 422),
)
async def mission_events(
    mission: ResourceId,
    request: Request,
    last_event_id: Annotated[str | None, Header(description="Resume after this event id.")] = None,
    settings: Settings = Depends(get_settings),
):
    after = "0-0"
    if last_event_id is not None and last_event_id.strip():
        if not _STREAM_ID.match(last_event_id.strip()):
            raise api_error(400, f"Last-Event-ID must look like 123-0, got {last_event_id[:40]!r}")
        after = last_event_id.strip()
    repo = await asyncio.to_thread(_repository, settings, mission)
    return event_stream_response(_relay(request, repo, after, settings.poll_interval_s))


def _relay(request: Request, repo, after: str, poll_s: float):
    cursor = {"after": after}

    def fetch():
        rows = repo.read_progress(after=cursor["after"])
        if rows:
            cursor["after"] = rows[-1][0]
        return rows

    return relay(request, fetch, poll_s=max(poll_s, 0.05))
