"""Request body limit for every route except the streaming structure upload.

The upload route enforces its own (much larger) limit while it streams to disk; every
other body is a small JSON document. :class:`BodySizeLimit` is a pure ASGI middleware: it
refuses a declared ``Content-Length`` above the limit at once, and for a chunked body it
reads at most the limit (buffered, then replayed to the app) before answering 413. The
app therefore never parses more than ``max_bytes`` of JSON, whatever the client sends.

A refused body is drained (read and discarded, up to ``drain_bytes``) before the answer so
that a client that sends its whole body before reading -- most do -- reads the 413 instead
of a connection reset. A declared body beyond ``drain_bytes`` is not read: the answer goes
out at once and the connection is closed.
"""

from __future__ import annotations

import json

__all__ = ["BodySizeLimit", "drain"]


class BodySizeLimit:
    """ASGI middleware: 413 for request bodies over ``max_bytes`` (paths in ``exempt`` skip it)."""

    def __init__(self, app, *, max_bytes: int, drain_bytes: int = 0, exempt: tuple[str, ...] = ()):
        self.app, self.max_bytes, self.drain_bytes, self.exempt = app, max_bytes, drain_bytes, exempt

    async def __call__(self, scope, receive, send):
        if (
            scope["type"] != "http"
            or scope["method"] in ("GET", "HEAD", "OPTIONS", "DELETE")
            or scope["path"].rstrip("/") in self.exempt
        ):
            return await self.app(scope, receive, send)
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            if declared <= self.drain_bytes:
                await drain(receive, self.drain_bytes)
            return await self._reject(send, declared)
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                if message.get("more_body", False):
                    await drain(receive, self.drain_bytes - size)
                return await self._reject(send, None)
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)

    async def _reject(self, send, declared: int | None) -> None:
        size = f"{declared} bytes" if declared is not None else "larger than the limit"
        payload = json.dumps({"detail": f"the request body is {size}; the limit is {self.max_bytes} bytes"}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(payload)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": payload})


async def drain(receive, limit: int) -> None:
    """Read and discard the rest of a request body, at most ``limit`` bytes."""
    read = 0
    while read <= limit:
        message = await receive()
        if message["type"] != "http.request":
            return
        read += len(message.get("body", b""))
        if not message.get("more_body", False):
            return


def _content_length(scope) -> int | None:
    for key, value in scope.get("headers", ()):
        if key == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None
