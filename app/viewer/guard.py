"""Host and Origin checks on the viewer's own HTTP server and websocket upgrade.

viser serves the viewer page and its websocket from one ``websockets`` server and offers no
hook for the handshake; its ``process_request`` callback (``viser_http_server``) sees every
request first, the upgrade included. :func:`install` wraps ``websockets.asyncio.server.serve``
so that, for viser's servers only, that callback is preceded by the API's checks
(:func:`app.security.host_allowed`, :func:`app.security.origin_allowed`): a page on another
origin -- or a rebound DNS name -- gets 403 before the websocket opens, so it never receives
the scene, the plan list or the structures.
"""

from __future__ import annotations

import http

from app.security import host_allowed, origin_allowed, served_hosts
from app.settings import Settings

__all__ = ["install"]

_state: dict = {}


def install(settings: Settings) -> None:
    """Guard every viser server started from now on in this process with ``settings``."""
    import websockets.asyncio.server as ws_server

    _state["settings"] = settings
    if getattr(ws_server.serve, "_viewer_guard", False):
        return
    original = ws_server.serve

    def serve(*args, **kwargs):
        inner = kwargs.get("process_request")
        if inner is not None and getattr(inner, "__name__", "") == "viser_http_server":
            kwargs["process_request"] = _guarded(inner)
        return original(*args, **kwargs)

    serve._viewer_guard = True
    ws_server.serve = serve


def _guarded(inner):
    def process_request(connection, request):
        settings: Settings = _state["settings"]
        hosts, origins = request.headers.get_all("Host"), request.headers.get_all("Origin")
        host = hosts[0] if len(hosts) == 1 else None
        if host is None or not host_allowed(host, served_hosts(settings)):  # two Host headers: refused too
            return connection.respond(
                http.HTTPStatus.BAD_REQUEST, f"Host {', '.join(hosts)[:80]!r} is not served here\n"
            )
        upgrade = ",".join(request.headers.get_all("Upgrade")).lower()
        if "websocket" in upgrade and (
            len(origins) > 1 or not origin_allowed(next(iter(origins), None), host, settings)
        ):
            return connection.respond(http.HTTPStatus.FORBIDDEN, "websocket from a foreign Origin refused\n")
        return inner(connection, request)

    return process_request
