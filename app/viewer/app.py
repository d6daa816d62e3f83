"""The live 3D viewer: a viser server beside the REST API, an API client only.

:class:`InspectionViewer` runs in the API process (started and stopped by the app's
lifespan, see :func:`start_viewer`) but talks to the API only over HTTP, so it shows
exactly what ``GET /api/plans/{id}/events`` carries and works the same against a remote
API. It never opens the job store and never loads a structure or samples landmarks itself:
scenario, landmarks, structure geometry, results and exports come from the API
(:mod:`app.routers.scene` and the plan routes).

Every browser that connects gets its own :class:`~app.viewer.session.Session` (viser's
per-client GUI and scene): its own form, structure choice, plan being followed, replay,
mission review and overlays. What is shared lives in the API (the structure library, the
list of plans). Module map:

- :mod:`app.viewer.session` -- one browser: GUI, actions, following a plan;
- :mod:`app.viewer.panel` -- forms from ``GET /api/schema`` (:func:`~app.viewer.panel.form_fields`), presets;
- :mod:`app.viewer.scene` -- drawing on one browser's scene;
- :mod:`app.viewer.plots`, :mod:`app.viewer.missions` -- the Plots and Missions tabs;
- :mod:`app.viewer.state` -- a plan's state folded from its events;
- :mod:`app.viewer.stream` -- the HTTP / server-sent-events client.

Rendering is throttled: one render thread wakes at ``render_hz`` and asks each session to
send only the properties whose state version changed, so the cost per frame does not grow
with the number of events.
"""

from __future__ import annotations

import logging
import threading
import time

from app.viewer.session import EXPORT_FORMATS, Session

__all__ = ["InspectionViewer", "start_viewer", "EXPORT_FORMATS"]

log = logging.getLogger("inspection_planner.viewer")


class InspectionViewer:
    """The viser application. ``api_url``: base URL of the REST API (loopback);
    ``token_required``: the API has a token, so each browser must enter it;
    ``public_api_url``: the API as a browser reaches it (links to the map page)."""

    def __init__(
        self,
        api_url: str,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        token_required: bool = False,
        public_api_url: str | None = None,
        render_hz: float = 15.0,
        verbose: bool = False,
        watch_period_s: float = 1.5,
    ):
        self.api_url = api_url.rstrip("/")
        self.public_api_url = (public_api_url or self.api_url).rstrip("/")
        self.token_required = token_required
        self.host, self.port = host, port
        self.render_hz = render_hz
        self.verbose = verbose
        self.watch_period_s = watch_period_s
        self.server = None
        self.sessions: dict[int, Session] = {}
        self.frames_rendered = 0
        """Render ticks that sent at least one update to some browser (for the bench)."""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "InspectionViewer":
        import viser

        self.server = viser.ViserServer(
            host=self.host, port=self.port, verbose=self.verbose, label="Inspection planner"
        )
        self.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.gui.configure_theme(
            control_width="large", dark_mode=False, show_logo=False, show_share_button=False
        )
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        for target, name in (
            (self._render_loop, "viewer-render"),
            (self._watch_loop, "viewer-watch"),
            (self._preview_loop, "viewer-preview"),
        ):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def stop(self) -> None:
        self._stop.set()
        for session in self.session_list():
            session.close()
        for th in self._threads:
            th.join(timeout=5)
        if self.server is not None:
            self.server.stop()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def session_list(self) -> list[Session]:
        with self._lock:
            return list(self.sessions.values())

    def _on_connect(self, client) -> None:
        session = Session(self, client)
        with self._lock:
            self.sessions[client.client_id] = session
        self.spawn(session, session.start, name="session-start")

    def _on_disconnect(self, client) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def spawn(self, session: Session, target, *args, name: str = "viewer-task") -> threading.Thread:
        """Run ``target(*args)`` in a thread; a failure is reported in that browser only."""

        def run():
            try:
                target(*args)
            except Exception as exc:  # noqa: BLE001 - report in the panel, keep serving
                log.warning("viewer task %s failed: %s", name, exc, exc_info=self.verbose)
                if not session.closed:
                    session.notify("Error", str(exc))

        th = threading.Thread(target=run, name=name, daemon=True)
        th.start()
        return th

    # ------------------------------------------------------------------ loops

    def _watch_loop(self) -> None:
        """Each idle browser that asked for it switches to plans submitted elsewhere."""
        while not self._stop.wait(self.watch_period_s):
            for session in self.session_list():
                try:
                    session.watch_plans()
                except Exception:  # noqa: BLE001 - the API may be restarting
                    continue

    def _preview_loop(self) -> None:
        """Previews of each browser's latest choice: GUI changes only raise a flag, so a
        burst of them (options replaced, then a value chosen) loads one structure."""
        while not self._stop.wait(0.2):
            for session in self.session_list():
                if not session.preview_wanted.is_set():
                    continue
                generation = session.generation  # a plan opened after this request wins
                while session.preview_wanted.is_set():  # let a burst of edits settle first
                    session.preview_wanted.clear()
                    self._stop.wait(0.3)
                self.spawn(session, session.preview, generation, name="preview")

    def _render_loop(self) -> None:
        period = 1.0 / self.render_hz
        last = next_tick = time.monotonic()
        # Ticks on a fixed clock: the time a render takes (or a late wake-up on a busy
        # machine) is not added to the period.
        while True:
            next_tick = max(next_tick + period, time.monotonic() - period)
            if self._stop.wait(max(0.0, next_tick - time.monotonic())):
                break
            now = time.monotonic()
            if self.render_once(now, now - last):
                self.frames_rendered += 1
            last = now

    def render_once(self, now: float | None = None, dt: float = 0.0) -> bool:
        """One tick for every browser; True if anything was sent to any."""
        now = time.monotonic() if now is None else now
        changed = False
        for session in self.session_list():
            try:
                changed |= session.tick(now, dt)
            except Exception:  # noqa: BLE001 - never let drawing kill the viewer
                log.exception("viewer render failed")
        return changed


def start_viewer(
    *,
    settings=None,
    api_url: str | None = None,
    host: str | None = None,
    port: int | None = None,
    token_required: bool | None = None,
    **kwargs,
) -> InspectionViewer:
    """Start the viewer; the app's lifespan calls it and ``.stop()`` on shutdown. The viewer
    reaches the API at ``settings.host:port`` over loopback; explicit arguments override the
    settings."""
    if settings is not None:
        api_host = settings.host if settings.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
        api_url = api_url or f"http://{api_host}:{settings.port}"
        host = host or settings.host
        port = settings.viewer_port if port is None else port
        token_required = bool(settings.api_token) if token_required is None else token_required
    if api_url is None:
        raise ValueError("start_viewer: api_url (or settings) is required")
    return InspectionViewer(
        api_url,
        host=host or "127.0.0.1",
        port=8080 if port is None else port,
        token_required=bool(token_required),
        **kwargs,
    ).start()
