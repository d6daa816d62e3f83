"""The web app: :func:`create_app` (FastAPI, routers under ``/api``) and :func:`serve`.

The lifespan owns every resource: the job store (SQLite), start-up recovery of jobs that
were running when the server died, the built-in structures, the planning worker pool and
its supervisor task, the upload-parsing slots, and (hook) the live viewer.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sqlite3
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.jobs.pool import WorkerPool
from app.jobs.store import JobStore
from app.export_worker import ExportCache
from app.disk import disk_full_detail, ensure_reserve, is_disk_full
from app.limits import BodySizeLimit
from app.security import AuthThrottle, RequestGuard
from app.routers import compares, exports, health, missions, plans, scene, schema, structures
from app.settings import Settings
from planner import __version__
from planner.perception import MODELS
from app.models import ErrorResponse
from planner.schema import error_message

__all__ = ["create_app", "serve"]

log = logging.getLogger("app")
STATIC_DIR = Path(__file__).resolve().parent.parent / "static"


_API_DESCRIPTION = """\
Jobs are durable: plans and comparisons are queued in an embedded SQLite store and run by
worker processes; after a restart every finished job and its result are still there.
A job that was **running** when the server stopped ends `failed` with an error starting
with `interrupted:` (it is not re-run: resubmit it); queued jobs stay queued and run.
Each job runs within the server's wall-clock, CPU-time and memory budgets and fails with
the reason when it exceeds one.

Every error is JSON `{"detail": "one sentence"}` with a 4xx status. When the server has an
API token (`INSPECTION_PLANNER_API_TOKEN`), every route except `/api/health` needs
`Authorization: Bearer <token>` (the docs too, unless `protect_docs` is off; a browser may
open `/docs?token=<token>`); repeated wrong tokens from one address get 429 for a while.
Requests must name an allowed `Host` (loopback by default; 400 otherwise), and
state-changing requests from a browser must come from this server's own origin (403).
A full data disk is answered 507.
"""


def _start_viewer(settings: Settings):
    """Viewer hook: start the live 3D viewer (:mod:`app.viewer.app`) beside the API.

    The viewer runs in this process on ``settings.viewer_port`` and follows the same events
    the API streams, over HTTP (``GET /api/plans/{id}/events``), so it shows exactly what
    any client sees. Returns an object with ``stop()``, or None (disabled, not installed,
    or it failed to start -- the API keeps serving either way). The viewer never opens the
    job store: scenarios, landmarks and structures come from the API too.
    """
    if not settings.viewer:
        return None
    try:
        # deferred: viser and the viewer load only when the viewer is enabled
        from app.viewer import guard
        from app.viewer.app import start_viewer

        guard.install(settings)  # Host and Origin checks on the viewer's websocket upgrade
    except ImportError as exc:
        log.warning("live viewer not available: %s", exc)
        return None
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::", "") else settings.host
    try:
        return start_viewer(
            api_url=f"http://{host}:{settings.port}",
            host=settings.host,
            port=settings.viewer_port,
            token_required=bool(settings.api_token),
            public_api_url=_public_url(settings),
        )
    except Exception:
        log.exception("the live viewer failed to start; the API keeps serving")
        return None


def _public_url(settings: Settings) -> str:
    """The API as a browser on this machine reaches it (links from the viewer to the map)."""
    shown = "localhost" if settings.host in ("127.0.0.1", "0.0.0.0", "::", "") else settings.host
    return f"http://{shown}:{settings.port}"


def create_app(settings: Settings | None = None, *, start_workers: bool = True) -> FastAPI:
    """Build the app. ``start_workers=False`` runs the API without planning workers (jobs then
    stay queued); tests of the HTTP layer use it."""
    settings = settings or Settings()
    settings = settings.model_copy(update={"data_dir": Path(settings.data_dir).resolve()})
    JobStore.check_file(settings.db_path)  # a corrupt database: one line naming it and the fix

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        for folder in (
            settings.data_dir,
            settings.structures_dir,
            settings.results_dir,
            settings.tmp_dir,
            settings.exports_dir,
        ):
            folder.mkdir(parents=True, exist_ok=True)
        await asyncio.to_thread(ensure_reserve, settings.data_dir, settings.disk_reserve_mb)
        store = JobStore(settings.db_path)
        recovered = store.recover(settings.results_dir)
        if recovered:
            log.warning("recovered %d job(s) interrupted by the previous stop: %s", len(recovered), recovered)
        structures.register_builtin_structures(store)
        app.state.settings = settings
        app.state.store = store
        app.state.parse_slots = asyncio.Semaphore(settings.parse_concurrency)
        app.state.parse_inflight = {}
        app.state.exports = ExportCache(settings)
        await asyncio.to_thread(app.state.exports.evict)  # a cap lowered since the last run
        warm = asyncio.get_running_loop().run_in_executor(None, _warm_imports)  # first submission stays fast
        app.state.shutting_down = False
        app.state.pool = _worker_pool(settings, store) if start_workers else None
        supervisor = None
        if app.state.pool is not None:
            app.state.pool.start()
            supervisor = asyncio.create_task(_supervise(app.state.pool, settings))
        app.state.viewer = _start_viewer(settings)
        try:
            yield
        finally:
            app.state.shutting_down = True
            with contextlib.suppress(Exception):
                await warm
            if app.state.viewer is not None:
                app.state.viewer.stop()
            if supervisor is not None:
                supervisor.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await supervisor
            if app.state.pool is not None:
                await asyncio.to_thread(app.state.pool.stop)
            store.close()

    app = FastAPI(
        title="UAV inspection planner",
        version=_version(),
        summary="Plan multi-UAV inspections of 3D structures: upload a structure, queue a plan, "
        "follow it live, download missions.",
        description=_API_DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.auth_throttle = AuthThrottle(settings.auth_failures_max, settings.auth_window_s)
    for router in (
        health.router,
        structures.router,
        plans.router,
        compares.router,
        exports.router,
        missions.router,
        schema.router,
        scene.router,
    ):
        app.include_router(router, prefix="/api")
    app.include_router(scene.pages)
    _install_error_handlers(app)
    _document_errors_as_json(app)
    app.add_middleware(
        BodySizeLimit,
        max_bytes=settings.max_request_bytes,
        drain_bytes=settings.max_drain_bytes,
        exempt=("/api/structures",),
    )
    app.add_middleware(RequestGuard, settings=settings, throttle=app.state.auth_throttle)  # outermost

    @app.get("/docs", include_in_schema=False)
    def docs(request: Request):
        """Swagger UI; with a token (already checked by RequestGuard) the schema URL carries it."""
        from urllib.parse import quote

        from fastapi.openapi.docs import get_swagger_ui_html

        token = request.query_params.get("token")
        url = "/openapi.json" + (f"?token={quote(token, safe='')}" if token else "")
        return get_swagger_ui_html(openapi_url=url, title=f"{app.title} - docs")

    @app.get("/", include_in_schema=False)
    def landing() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/config.json", include_in_schema=False)
    def public_config(request: Request) -> dict:
        """What the landing page needs: the viewer port and whether a token is required."""
        s = request.app.state.settings
        return {"viewer_port": s.viewer_port, "token_required": bool(s.api_token)}

    return app


def _worker_pool(settings: Settings, store: JobStore):
    """Task engine selection: embedded worker processes, or RQ workers (app/jobs/rq_engine.py)."""
    if settings.task_engine == "rq":
        # deferred: rq and redis (the [distributed] extra) only with the rq engine
        from app.jobs.rq_engine import RqDispatcher

        return RqDispatcher(settings, store)
    return WorkerPool(settings, store)


def _warm_imports() -> None:
    """Import what validating a plan request needs (planner modules, perception models)."""
    import importlib

    # deferred: the warm-up itself, run once the app has started
    from planner.plan import PLANNERS

    for name in (*PLANNERS.values(), "planner.perception", "planner.export"):
        try:
            importlib.import_module(name)
        except Exception:  # reported when a request needs it
            pass


async def _supervise(pool: WorkerPool, settings: Settings, period_s: float = 0.5) -> None:
    ticks = 0
    while True:
        try:
            pool.check()
        except Exception:  # never let supervision die silently
            log.exception("worker supervision failed")
        ticks += 1
        if ticks % 20 == 0:  # every 10 s: a released disk reserve comes back once there is room
            await asyncio.to_thread(ensure_reserve, settings.data_dir, settings.disk_reserve_mb)
        await asyncio.sleep(period_s)


def _version() -> str:

    return __version__


def _document_errors_as_json(app: FastAPI) -> None:
    """Make the schema say what the handlers send: FastAPI documents 422 as its own
    ``HTTPValidationError`` list, but every error here is ``ErrorResponse`` (``{"detail":
    str}``). Rewriting the generated schema covers every router, including one that forgets
    ``errors(422)``."""
    from fastapi.openapi.utils import get_openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title,
                version=app.version,
                summary=app.summary,
                description=app.description,
                routes=app.routes,
            )
            for ops in schema.get("paths", {}).values():
                for op in ops.values():
                    answer = op.get("responses", {}).get("422")
                    content = (answer or {}).get("content", {}).get("application/json", {})
                    if content.get("schema", {}).get("$ref", "").endswith("/HTTPValidationError"):
                        answer["description"] = "Invalid input; the message names the field."
                        content["schema"] = {"$ref": "#/components/schemas/ErrorResponse"}
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for name in ("HTTPValidationError", "ValidationError"):
                components.pop(name, None)

            components.setdefault("ErrorResponse", ErrorResponse.model_json_schema())
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi


def _install_error_handlers(app: FastAPI) -> None:
    """Every error is JSON ``{"detail": "one sentence"}``."""

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 400 and detail == "There was an error parsing the body":
            detail = "the request body is not valid JSON"
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": format_validation_errors(exc.errors())}, status_code=422)

    async def storage_error(request: Request, exc: Exception) -> JSONResponse:
        if is_disk_full(exc):
            log.error("disk full on %s %s: %s", request.method, request.url.path, exc)
            detail = disk_full_detail(request.app.state.settings.data_dir, "the request could not be stored")
            return JSONResponse({"detail": detail}, status_code=507)
        return await internal_error(request, exc)

    app.add_exception_handler(OSError, storage_error)
    app.add_exception_handler(sqlite3.OperationalError, storage_error)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse({"detail": f"internal error ({type(exc).__name__}); see the server log"}, status_code=500)


def format_validation_errors(errors) -> str:
    """pydantic errors -> ``"agents.count: must be an integer, got 'x'; ..."`` (the wording of
    :func:`planner.schema.error_message`, as the CLI says it)."""

    parts = []
    for err in list(errors)[:5]:
        loc = list(err.get("loc", ()))
        if loc and loc[0] in ("body", "query", "path", "header", "cookie"):
            loc = loc[1:]
        if len(loc) >= 2 and loc[0] == "scenario":
            loc = loc[1:]  # a comparison's scenario: name fields as in the file
        if len(loc) >= 2 and loc[0] == "perception" and loc[1] in MODELS:
            loc = [loc[0], *loc[2:]]  # the discriminated union's tag is not a field
        if loc == ["perception"] and err.get("type") in ("union_tag_not_found", "union_tag_invalid"):
            tag = (err.get("ctx") or {}).get("tag")
            what = f"unknown model {tag!r}" if err["type"] == "union_tag_invalid" else "required"
            parts.append(f"perception.model: {what} (one of {', '.join(MODELS)}); the model's parameters depend on it")
            continue
        parts.append(error_message({**err, "loc": tuple(loc)}) if loc else f"body: {err.get('msg', 'invalid value')}")
    more = len(list(errors)) - 5
    return "; ".join(parts) + (f" (and {more} more)" if more > 0 else "")


def exposure_warnings(settings: Settings) -> list[str]:
    """What is reachable from other machines when the server binds beyond loopback."""
    if settings.host in ("127.0.0.1", "localhost", "::1"):
        return []
    out = []
    if not settings.api_token:
        out.append(
            f"the API on {settings.host}:{settings.port} is reachable from the network without a token; "
            "set INSPECTION_PLANNER_API_TOKEN"
        )
    if settings.viewer:
        out.append(
            f"the live viewer on {settings.host}:{settings.viewer_port} has no authentication and does "
            "not check the websocket Origin; expose it only behind a reverse proxy that does"
        )
    return out


def serve(
    host: str | None = None,
    port: int | None = None,
    viewer_port: int | None = None,
    data_dir: str | None = None,
    *,
    recover: bool = False,
) -> None:
    """Run the web app with uvicorn (``inspection-planner serve``); prints the URLs.

    Arguments left as None come from the environment (``INSPECTION_PLANNER_*``) or defaults.
    ``recover``: a corrupt job database is moved aside (``jobs.sqlite3.corrupt-<time>``) and
    a fresh one started; stored results stay on disk.
    """
    import uvicorn

    overrides = {
        k: v
        for k, v in {"host": host, "port": port, "viewer_port": viewer_port, "data_dir": data_dir}.items()
        if v is not None
    }
    settings = Settings(**overrides)
    if recover:
        moved = JobStore.move_aside_if_corrupt(Path(settings.data_dir) / "jobs.sqlite3")
        if moved:
            print(f"inspection-planner: moved the corrupt job database aside to {moved}", flush=True)
    app = create_app(settings)
    shown = "localhost" if settings.host in ("127.0.0.1", "0.0.0.0", "::") else settings.host
    print(f"inspection-planner: API and landing page  http://{shown}:{settings.port}/", flush=True)
    print(f"inspection-planner: API docs              http://{shown}:{settings.port}/docs", flush=True)
    print(f"inspection-planner: live viewer           http://{shown}:{settings.viewer_port}/", flush=True)
    print(f"inspection-planner: data directory        {Path(settings.data_dir).resolve()}", flush=True)
    for line in exposure_warnings(settings):
        print(f"inspection-planner: warning: {line}", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="info", timeout_graceful_shutdown=3)
