"""``GET /api/health``: liveness and queue figures (never needs the API token)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from app.models import HealthResponse
from planner import __version__

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthResponse, summary="Liveness, worker count and jobs per state")
async def health(request: Request) -> HealthResponse:
    """On the event loop, not in the thread pool: under load every pool thread may be busy with
    other routes, and health must still answer at once. Its one query is a read of a small
    table (WAL: never blocked by writers)."""

    state = request.app.state
    workers = len(state.pool.pids) if state.pool is not None else 0
    status = "ok" if workers == state.settings.workers else "degraded"
    return HealthResponse(status=status, version=__version__, workers=workers, jobs=state.store.counts())
