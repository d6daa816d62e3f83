"""Exposure guards of the web app: Host allowlist, Origin check, security headers, the token on
the API docs, and throttling of failed token attempts.

:class:`RequestGuard` is a pure ASGI middleware in front of every route:

- **Host allowlist** (``Settings.allowed_hosts``, loopback by default): a request whose
  ``Host`` header names another host gets 400. This is what stops DNS rebinding: a page on
  ``evil.example`` whose name resolves to 127.0.0.1 reaches the socket but not the app.
- **Origin check** on state-changing requests (POST, PUT, PATCH, DELETE): a browser sends
  ``Origin`` with them; one that is not this server's (same host and port) nor in
  ``Settings.allowed_origins`` gets 403, and so does ``Sec-Fetch-Site: cross-site`` without
  an Origin. Cross-site form posts and multipart uploads are refused before any body is read.
- **Security headers** on every response (no sniffing, no framing, no referrer; a strict
  Content-Security-Policy on JSON, one fit for the landing page, the map and /docs on HTML).
- **The token**, when one is set, on every ``/api`` route but health -- checked here, before a
  route parses its body -- and (``Settings.protect_docs``) on ``/docs`` and ``/openapi.json``
  (``Authorization: Bearer`` or, for a browser, ``?token=``). The routers' ``require_token``
  dependency documents it in the schema and checks it again.

:class:`AuthThrottle` counts wrong or missing tokens per client address: past
``auth_failures_max`` in ``auth_window_s`` the client gets 429 with ``Retry-After`` for the
rest of the window, whatever token it sends (a correct guess is not told apart either).

:func:`origin_allowed` and :func:`host_allowed` are shared with the viewer's websocket
upgrade check (:mod:`app.viewer.guard`).
"""

from __future__ import annotations

import json
import secrets
import threading
import time
from collections import deque
from urllib.parse import parse_qs, urlsplit

from app.settings import Settings

__all__ = [
    "RequestGuard",
    "AuthThrottle",
    "host_allowed",
    "origin_allowed",
    "split_host",
    "served_hosts",
    "SECURITY_HEADERS",
]

_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS", "TRACE"})
DOCS_PATHS = ("/docs", "/docs/oauth2-redirect", "/openapi.json")

SECURITY_HEADERS = (
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
    (b"permissions-policy", b"camera=(), microphone=(), geolocation=()"),
)
_CSP_JSON = b"default-src 'none'; frame-ancestors 'none'"
# The landing page and the map use inline scripts and styles; /docs loads Swagger UI from its CDN;
# map tiles come from a configurable server.
_CSP_HTML = (
    b"default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    b"style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; img-src 'self' data: blob: https: http:; "
    b"connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
)


def split_host(value: str) -> tuple[str, str | None]:
    """``"Example.org:8000"`` -> ``("example.org", "8000")``; ``"[::1]:80"`` -> ``("::1", "80")``."""
    value = value.strip().lower()
    if value.startswith("["):
        host, _, rest = value[1:].partition("]")
        return host, rest[1:] if rest.startswith(":") else None
    if value.count(":") == 1:
        host, _, port = value.partition(":")
        return host, port
    return value, None


def served_hosts(settings: Settings) -> tuple[str, ...]:
    """The allowlist plus the address the server binds (its own, when not a wildcard)."""
    bound = () if settings.host in ("0.0.0.0", "::", "") else (settings.host,)
    return tuple(settings.allowed_hosts) + bound


def host_allowed(host_header: str | None, allowed: tuple[str, ...]) -> bool:
    """Whether a ``Host`` header names an allowed host (``*`` allows any; ``.example.org`` any
    subdomain of it). A request without a Host header (HTTP/1.0) is allowed."""
    if host_header is None:
        return True
    host, _ = split_host(host_header)
    for entry in allowed:
        entry = entry.strip().lower().strip("[]")
        if entry == "*" or entry == host or (entry.startswith(".") and host.endswith(entry)):
            return True
    return False


def origin_allowed(origin: str | None, host_header: str | None, settings: Settings) -> bool:
    """Whether a browser request from ``origin`` may change state here: the same host and port
    as the request's Host, or listed in ``settings.allowed_origins``. A missing Origin
    (curl, scripts, the viewer's own API client) is allowed; ``Origin: null`` is not."""
    if origin is None:
        return True
    origin = origin.strip().lower().rstrip("/")
    if origin in {o.strip().lower().rstrip("/") for o in settings.allowed_origins} or "*" in settings.allowed_origins:
        return True
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https") or not parts.hostname or host_header is None:
        return False
    host, port = split_host(host_header)
    origin_port = str(parts.port) if parts.port else {"http": "80", "https": "443"}[parts.scheme]
    return parts.hostname.strip("[]") == host and origin_port == (port or origin_port)


class AuthThrottle:
    """Failed token attempts per client address in a sliding window."""

    def __init__(self, max_failures: int, window_s: float):
        self.max_failures, self.window_s = max_failures, window_s
        self._failures: dict[str, deque] = {}
        self._lock = threading.Lock()

    def retry_after(self, client: str) -> int:
        """Seconds until ``client`` may try again (0: not throttled)."""
        now = time.monotonic()
        with self._lock:
            times = self._failures.get(client)
            if not times:
                return 0
            while times and now - times[0] > self.window_s:
                times.popleft()
            if len(times) < self.max_failures:
                return 0
            return max(1, int(self.window_s - (now - times[0])) + 1)

    def failed(self, client: str) -> None:
        with self._lock:
            if len(self._failures) > 10_000:  # many addresses: forget the oldest rather than grow
                self._failures.pop(next(iter(self._failures)))
            self._failures.setdefault(client, deque(maxlen=self.max_failures + 1)).append(time.monotonic())


def token_ok(presented: str | None, token: str) -> bool:
    return presented is not None and secrets.compare_digest(presented.encode(), token.encode())


def throttled_detail(retry_after: int) -> str:
    return f"too many failed token attempts from this address; retry in {retry_after} s"


class RequestGuard:
    """ASGI middleware: Host allowlist, Origin check, docs token, security headers."""

    def __init__(self, app, *, settings: Settings, throttle: AuthThrottle):
        self.app, self.settings, self.throttle = app, settings, throttle
        self.hosts = served_hosts(settings)

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        if scope["type"] == "websocket":  # no websocket routes here today; refuse foreign ones anyway
            headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", ())}
            host = headers.get("host")
            if not host_allowed(host, self.hosts) or not origin_allowed(headers.get("origin"), host, self.settings):
                return await send({"type": "websocket.close", "code": 1008})
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", ())}
        host = headers.get("host")
        settings = self.settings
        if not host_allowed(host, self.hosts):
            shown = (host or "")[:80]
            return await _answer(
                send,
                400,
                f"Host {shown!r} is not served here; add it to INSPECTION_PLANNER_ALLOWED_HOSTS to allow it",
            )
        method = scope.get("method", "GET")
        if method not in _SAFE_METHODS:
            origin = headers.get("origin")
            cross_site = origin is None and headers.get("sec-fetch-site") == "cross-site"
            if cross_site or not origin_allowed(origin, host, settings):
                return await _answer(
                    send,
                    403,
                    f"cross-site request refused: Origin {(origin or 'cross-site')[:80]!r} is not this server "
                    "(add it to INSPECTION_PLANNER_ALLOWED_ORIGINS to allow it)",
                )
        path = scope["path"]
        if settings.api_token and (
            (path.startswith("/api/") and path != "/api/health") or (settings.protect_docs and path in DOCS_PATHS)
        ):  # before the route reads the body: a request without the token learns nothing about it
            refused = self._token_refusal(scope, headers, query_token=path in DOCS_PATHS)
            if refused is not None:
                return await _answer(send, *refused)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", ())}
                extra = [h for h in SECURITY_HEADERS if h[0] not in present]
                if b"content-security-policy" not in present:
                    ctype = next((v for k, v in message.get("headers", ()) if k.lower() == b"content-type"), b"")
                    extra.append((b"content-security-policy", _CSP_HTML if b"html" in ctype else _CSP_JSON))
                message = {**message, "headers": [*message.get("headers", ()), *extra]}
            await send(message)

        return await self.app(scope, receive, send_with_headers)

    def _token_refusal(self, scope, headers, *, query_token: bool) -> tuple | None:
        client = (scope.get("client") or ("?", 0))[0]
        wait = self.throttle.retry_after(client)
        if wait:
            return 429, throttled_detail(wait), [(b"retry-after", str(wait).encode())]
        auth = headers.get("authorization", "")
        presented = auth[7:].strip() if auth.lower().startswith("bearer ") else None
        if presented is None and query_token:
            presented = (parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token") or [None])[0]
        if token_ok(presented, self.settings.api_token):
            return None
        self.throttle.failed(client)
        return 401, "missing or invalid API token", [(b"www-authenticate", b"Bearer")]


async def _answer(send, status: int, detail: str, headers: list | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *SECURITY_HEADERS,
                (b"content-security-policy", _CSP_JSON),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
