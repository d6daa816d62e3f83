"""Configuration of the web app (pydantic-settings).

Every field can be set from the environment with the prefix ``INSPECTION_PLANNER_``
(``INSPECTION_PLANNER_DATA_DIR=/data``, ``INSPECTION_PLANNER_API_TOKEN=...``) or passed to
:func:`app.main.create_app` as a :class:`Settings` object.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["Settings", "DEFAULT_EXTENSIONS"]

DEFAULT_EXTENSIONS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".pcd", ".xyz", ".pts", ".las", ".laz")
"""Structure file types accepted for upload (what planner.geometry.structure can read)."""


class Settings(BaseSettings):
    """Web app settings; the defaults suit one engineer on a laptop."""

    model_config = SettingsConfigDict(env_prefix="INSPECTION_PLANNER_", extra="ignore", use_attribute_docstrings=True)

    data_dir: Path = Path("./data")
    """Folder holding the job database, uploaded structures and plan results."""
    host: str = "127.0.0.1"
    """Bind address of the API (and the viewer). Loopback by default: set 0.0.0.0 on purpose."""
    port: int = Field(8000, ge=0, le=65535)
    """Port of the REST API and the landing page."""
    viewer_port: int = Field(8080, ge=0, le=65535)
    """Port of the live 3D viewer."""
    viewer: bool = True
    """Start the live viewer with the API (``serve``); tests and headless servers turn it off."""
    api_token: str | None = None
    """If set, every route except /api/health requires ``Authorization: Bearer <token>``."""
    protect_docs: bool = True
    """With a token set, /docs and /openapi.json need it too (a browser may pass ``?token=``)."""
    allowed_hosts: Annotated[tuple[str, ...], NoDecode] = ("localhost", "127.0.0.1", "::1")
    """Host header values served (comma-separated; ``*`` any, ``.example.org`` its subdomains);
    other Hosts get 400 (DNS rebinding). Add the name clients use when serving beyond loopback."""
    allowed_origins: Annotated[tuple[str, ...], NoDecode] = ()
    """Browser origins (``https://ops.example.org``) allowed to change state besides this server
    itself (POST/DELETE from another origin get 403); also checked on the viewer's websocket."""
    auth_failures_max: int = Field(20, ge=1)
    """Wrong or missing tokens one client address may send within ``auth_window_s`` before 429."""
    auth_window_s: float = Field(60.0, gt=0)
    """Window of the failed-token throttle, s."""

    max_upload_bytes: int = Field(200 * 1024 * 1024, ge=1)
    """Largest structure file accepted; enforced while the upload streams in (413)."""
    max_request_bytes: int = Field(1024 * 1024, ge=1024)
    """Largest JSON request body (plan submissions); 413 beyond. Uploads have their own limit."""
    max_drain_bytes: int = Field(256 * 1024 * 1024, ge=0)
    """A refused body (413) is read and discarded up to this size so that the client reads
    the answer; a larger declared body gets the answer and the connection is closed."""
    allowed_extensions: Annotated[tuple[str, ...], NoDecode] = DEFAULT_EXTENSIONS
    """File extensions accepted for structure uploads (415 otherwise)."""
    parse_timeout_s: float = Field(120.0, gt=0)
    """Wall-clock limit for parsing one uploaded structure in its child process."""
    parse_cpu_s: int = Field(120, ge=1)
    """CPU-time limit (RLIMIT_CPU) of the parsing child process."""
    parse_memory_mb: int = Field(4096, ge=16)
    """Address-space budget (RLIMIT_AS) of the parsing child beyond what its libraries use."""
    parse_concurrency: int = Field(2, ge=1)
    """How many uploads are parsed at the same time; further uploads wait."""

    workers: int = Field(1, ge=1, le=64)
    """Number of planning worker processes (each runs one job at a time)."""
    max_queued_jobs: int = Field(100, ge=1)
    """Queued jobs beyond this are refused with 429."""
    job_timeout_s: float = Field(3600.0, gt=0)
    """Wall-clock limit of one planning job; it then ends failed."""
    job_memory_mb: int | None = Field(None, ge=16)
    """Optional memory budget of one planning job, MB: the worker's address-space limit
    (RLIMIT_AS) is set to what it already maps plus this; a job that exceeds it fails."""
    job_cpu_s: int | None = Field(None, ge=1)
    """Optional CPU-time budget of one planning job, s (RLIMIT_CPU); a job that exceeds it fails."""
    max_landmarks: int = Field(200_000, ge=1)
    """Largest landmark count a plan request may ask for (also the count a spacing implies)."""
    max_steps: int = Field(2_000_000, ge=1000)
    """Most control steps (horizon / dt) a plan request may ask for."""
    disk_reserve_mb: int = Field(4, ge=0, le=1024)
    """Space kept in reserve on the data disk (a file) so that jobs can still record their failure
    when the disk fills; released then, restored when there is room again (0: none)."""
    export_timeout_s: float = Field(120.0, gt=0)
    """Wall-clock limit of one mission export (or pre-flight summary) in its child process."""
    export_cpu_s: int = Field(120, ge=1)
    """CPU-time limit (RLIMIT_CPU) of one export child process."""
    export_memory_mb: int = Field(2048, ge=16)
    """Address-space budget (RLIMIT_AS) of one export child beyond what its libraries map."""
    export_concurrency: int = Field(2, ge=1, le=64)
    """Exports computed at the same time; further ones wait (a cached export is served at once)."""
    export_cache_mb: int = Field(512, ge=1)
    """Size cap of the export cache (data/exports); least recently used exports are evicted."""
    export_failure_ttl_s: float = Field(60.0, ge=0)
    """How long a failed export is remembered (answered again without recomputing)."""
    cancel_grace_s: float = Field(10.0, gt=0)
    """A cancelled or timed-out job whose planner does not stop within this time has its
    worker process killed (and replaced)."""
    event_interval_s: float = Field(0.05, ge=0)
    """Minimum wall time between two stored progress events of a job (cloud accesses in
    between are merged, nothing is lost). At 0.05 s (20/s) >= 10 live colour updates/s reach a viewer
    rendering at 15 Hz despite arrival jitter (0.08 s gave ~8.6/s)."""
    coverage_interval_s: float = Field(0.05, ge=0)
    """Minimum wall time between two updates of a job's per-landmark coverage snapshot (one
    row per job overwritten in place, uint8-encoded: it does not grow the event log)."""
    poll_interval_s: float = Field(0.1, gt=0)
    """How often idle workers look for queued jobs and event streams look for new events."""
    map_tiles_url: str = ""
    """Tiles of the map page (``/map``), an XYZ template such as an in-house tile server's
    ``https://tiles.example.org/{z}/{x}/{y}.png``; empty: a plain metric grid that needs no
    network (offline sites). A browser may override it on the page (kept in its local storage)."""

    # -- distributed task engine (app/jobs/rq_engine.py); the default needs no Redis.
    task_engine: Literal["embedded", "rq"] = "embedded"
    """Who runs plan jobs: ``embedded`` worker processes of the API (default) or ``rq``
    workers on any host sharing ``redis_url`` (``rq worker --url URL inspection-plans``)."""
    redis_url: str | None = None
    """Redis of the ``rq`` task engine, ``redis://HOST:PORT/DB``."""
    rq_queue: str = "inspection-plans"
    """RQ queue name of the plan jobs."""

    @field_validator("allowed_hosts", "allowed_origins", mode="before")
    @classmethod
    def _split_list(cls, value):
        if isinstance(value, str):
            value = [v.strip() for v in value.replace(";", ",").split(",") if v.strip()]
        return tuple(value)

    @field_validator("map_tiles_url")
    @classmethod
    def _tiles_template(cls, value: str) -> str:
        value = value.strip()
        if value and (
            not value.startswith(("http://", "https://", "/")) or not all(k in value for k in ("{z}", "{x}", "{y}"))
        ):
            raise ValueError("an http(s) or /path URL template with {z}, {x} and {y}, or empty for the offline grid")
        return value

    @field_validator("allowed_extensions", mode="before")
    @classmethod
    def _split_extensions(cls, value):
        if isinstance(value, str):
            value = [v for v in value.replace(";", ",").split(",") if v.strip()]
        out = []
        for ext in value:
            ext = str(ext).strip().lower()
            out.append(ext if ext.startswith(".") else "." + ext)
        return tuple(out)

    @property
    def db_path(self) -> Path:
        return self.data_dir / "jobs.sqlite3"

    @property
    def structures_dir(self) -> Path:
        return self.data_dir / "structures"

    @property
    def results_dir(self) -> Path:
        return self.data_dir / "results"

    @property
    def tmp_dir(self) -> Path:
        return self.data_dir / "tmp"

    @property
    def exports_dir(self) -> Path:
        return self.data_dir / "exports"
