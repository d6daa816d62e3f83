"""Server-sent-event relay shared by the plan and mission event routes."""

from __future__ import annotations

import asyncio
from typing import Any, AsyncIterator, Callable

from fastapi import Request
from fastapi.responses import StreamingResponse

from app.wire import EventKind

HEARTBEAT_S = 15.0
"""A comment line goes out after this long without events, so proxies keep the stream."""


def event_stream_response(body: AsyncIterator[str]) -> StreamingResponse:
    return StreamingResponse(
        body, media_type="text/event-stream", headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    )


IDLE_POLL_S = 0.25
"""Longest wait between two polls of an idle stream (the first event after idling is at most this late)."""


async def relay(
    request: Request,
    fetch: Callable[[], list[tuple[Any, str, str]]],
    *,
    poll_s: float,
    ended: Callable[[], bool] | None = None,
) -> AsyncIterator[str]:
    """Yield SSE frames of the rows ``fetch()`` returns (``(id, kind, json_text)``, each call
    the rows after the previous ones; run in a thread) until an ``end`` row, until
    ``ended()`` says nothing more will come (run in a thread when fetch had nothing), or
    until the app shuts down. Polls every ``poll_s`` seconds while events come; an idle stream
    (a queued job) backs off to ``IDLE_POLL_S`` so that many waiting streams do not keep the
    thread pool busy (under load they starved every other route)."""
    loop = asyncio.get_running_loop()
    yield "retry: 2000\n\n"
    last_sent = loop.time()
    sleep_s = poll_s
    while True:
        rows = await asyncio.to_thread(fetch)
        for eid, kind, data in rows:
            yield f"id: {eid}\nevent: {kind}\ndata: {data}\n\n"
            if kind == EventKind.end.value:
                return
        if rows:
            last_sent = loop.time()
            sleep_s = poll_s
            continue
        if ended is not None and await asyncio.to_thread(ended):
            return
        if getattr(request.app.state, "shutting_down", False):
            return
        if loop.time() - last_sent > HEARTBEAT_S:
            yield ": keep-alive\n\n"
            last_sent = loop.time()
        await asyncio.sleep(sleep_s)
        sleep_s = min(sleep_s * 1.5, max(poll_s, IDLE_POLL_S))
