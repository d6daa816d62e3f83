"""Exports: autopilot / ground-station missions of a succeeded plan (planner.export).

Exports and pre-flight summaries run in a sandboxed child process under the server's export
budgets (:mod:`app.export_worker`), never in the API process; finished exports are cached by
content hash with an LRU size cap, failures are remembered briefly."""

from __future__ import annotations

import asyncio
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import FileResponse

from app.export_worker import ExportCache
from app.deps import ResourceId, api_error, errors, get_settings, get_store, require_token
from app.jobs.store import JobStore
from app.models import ExportFormat, ExportFormats
from app.routers.plans import _result_dir
from app.settings import Settings

router = APIRouter(tags=["exports"], dependencies=[Depends(require_token)])

FORMATS = {
    "plan": "QGroundControl .plan (PX4 or ArduPilot), one per UAV",
    "waypoints": "MAVLink QGC WPL 110 .waypoints (Mission Planner, MAVProxy), one per UAV",
    "kmz": "DJI WPML .kmz (DJI Pilot 2 / FlightHub), one per UAV",
    "litchi": "Litchi mission CSV, one per UAV",
    "csv": "plain CSV waypoints in the local ENU frame (no home needed)",
    "json": "plain JSON waypoints in the local ENU frame (no home needed)",
}
_LOCAL_FORMATS = {"csv", "json"}
_MEDIA = {
    ".plan": "application/json",
    ".json": "application/json",
    ".csv": "text/csv",
    ".zip": "application/zip",
    ".kmz": "application/vnd.google-earth.kmz",
    ".waypoints": "text/plain",
}


def parse_home(text: str | None, fmt: str) -> tuple[float, float, float] | None:
    """``"LAT,LON,ALT"`` (degrees, metres) -> tuple; raises 422 naming ``home``."""
    if text is None or not text.strip():
        if fmt in _LOCAL_FORMATS:
            return None
        raise api_error(422, f"home: required for format {fmt} (LAT,LON,ALT of the local origin, e.g. 59.35,18.07,20)")
    parts = text.split(",")
    try:
        lat, lon, alt = (float(v) for v in parts)
    except ValueError:
        raise api_error(422, f"home: must be three numbers LAT,LON,ALT, got {text[:60]!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise api_error(
            422, f"home: latitude must be in [-90, 90], longitude in [-180, 180], finite altitude; got {text[:60]!r}"
        )
    if not -1000 <= alt <= 10000:
        raise api_error(422, f"home: altitude must be within [-1000, 10000] m, got {alt}")
    return lat, lon, alt


@router.get(
    "/exports", response_model=ExportFormats, summary="Mission formats available for export", responses=errors()
)
def list_formats() -> ExportFormats:
    return ExportFormats(formats=FORMATS)


@router.get(
    "/plans/{plan_id}/export/{fmt}",
    summary="Download the missions of a succeeded plan",
    description="One file per UAV, zipped when there are several. The missions are validated "
    "(clearance along every segment, separation, altitude, waypoint limits) before "
    "anything is written; a plan that violates a rule gets 409 naming the UAV and "
    "waypoint. Exports run in a sandboxed child process under the server's memory, CPU and "
    "time budgets (409 when exceeded) and are cached by content (plan, structure, format, "
    "home, firmware, overrides); a failure is remembered for a minute.",
    response_class=FileResponse,
    responses={
        200: {
            "content": {"application/octet-stream": {}, "application/zip": {}},
            "description": "The mission file or a zip of them.",
        },
        **errors(404, 409, 422, 507),
    },
)
async def export_plan(
    plan_id: ResourceId,
    request: Request,
    fmt: ExportFormat,
    home: Annotated[
        str | None,
        Query(
            max_length=100,
            description="LAT,LON,ALT of the local origin (WGS84 degrees, metres); required except for csv/json.",
        ),
    ] = None,
    firmware: Annotated[
        Literal["px4", "ardupilot"], Query(description="Autopilot firmware (QGC .plan / waypoints).")
    ] = "px4",
    mission: Annotated[
        str | None,
        Query(
            max_length=4000,
            description="JSON object of mission "
            "overrides (planner.mission.MissionConfig fields, e.g. "
            '{"altitude_max": 60}), as the CLI\'s --mission.',
        ),
    ] = None,
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> FileResponse:
    fmt_name = fmt.value
    home_point = parse_home(home, fmt_name)
    overrides = parse_mission(mission)
    result_dir, structure_path = await asyncio.to_thread(_inputs, settings, store, plan_id)
    cache: ExportCache = request.app.state.exports
    params = {"fmt": fmt_name, "firmware": firmware, "home": home_point, "mission": overrides}
    key = await asyncio.to_thread(cache.key, [result_dir / "result.json", structure_path], params)
    job = {**params, "result_dir": str(result_dir), "structure_path": str(structure_path) if structure_path else None}
    outcome, folder = await cache.get(key, job)
    if not outcome.ok:
        raise api_error(outcome.status, outcome.detail or "the export failed")
    files = sorted(p for p in folder.iterdir() if p.is_file())
    path = files[0] if len(files) == 1 else await asyncio.to_thread(_zip, folder, files, f"{plan_id}-{fmt_name}.zip")
    return FileResponse(path, media_type=_MEDIA.get(path.suffix, "application/octet-stream"), filename=path.name)


def _inputs(settings: Settings, store: JobStore, plan_id: str) -> tuple[Path, Path | None]:
    return _result_dir(settings, store, plan_id), _structure_path(store, plan_id)


@router.get(
    "/plans/{plan_id}/missions/summary",
    summary="Pre-flight summary of a plan's missions",
    description="Per UAV and sortie: take-off time on the fleet clock, flight time, battery use, distance, "
    "waypoints and items per format, photos, min AGL, clearance and separation, peak speed, "
    "acceleration and jerk, warnings; and which formats can be exported (and why not). "
    "The missions are built for `fmt` (sorties cut to its item cap).",
    responses=errors(404, 409, 422),
)
async def mission_summary(
    plan_id: ResourceId,
    request: Request,
    fmt: ExportFormat = ExportFormat.json,
    firmware: Annotated[Literal["px4", "ardupilot"], Query(description="Autopilot firmware.")] = "px4",
    mission: Annotated[
        str | None, Query(max_length=4000, description="JSON object of mission overrides, as for the export.")
    ] = None,
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> dict:
    overrides = parse_mission(mission)
    result_dir, structure_path = await asyncio.to_thread(_inputs, settings, store, plan_id)
    outcome = await request.app.state.exports.summary(
        {
            "fmt": fmt.value,
            "firmware": firmware,
            "mission": overrides,
            "result_dir": str(result_dir),
            "structure_path": str(structure_path) if structure_path else None,
        }
    )
    if not outcome.ok:
        raise api_error(outcome.status, outcome.detail or "the summary failed")
    return outcome.summary


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def parse_mission(text: str | None) -> dict | None:
    """The ``mission`` query parameter (a JSON object) -> dict; raises 422 naming ``mission``."""
    if text is None or not text.strip():
        return None
    try:
        value = json.loads(text, parse_constant=_reject_constant)
    except ValueError as exc:
        raise api_error(422, f"mission: must be a JSON object ({exc})") from None
    if not isinstance(value, dict):
        raise api_error(422, "mission: must be a JSON object of MissionConfig fields")
    try:  # the schema's bounds, checked here at once (the export child gets only sane values)
        # deferred: the mission stack loads only when an export request is checked
        from planner.mission import MissionConfig
        from planner.scenario import ScenarioError, config_from_dict

        config_from_dict(MissionConfig, value, "mission")
    except ImportError:
        pass
    except ScenarioError as exc:
        raise api_error(422, str(exc)) from None
    return value


def _structure_path(store: JobStore, plan_id: str) -> Path | None:
    """The stored structure file of a plan (result.json references it by id only)."""
    job = store.get_job(plan_id)
    meta = store.get_structure(job["structure_id"]) if job else None
    path = (meta or {}).get("path") or (job or {}).get("structure_path")
    return Path(path) if path else None


def _zip(folder: Path, files: list[Path], name: str) -> Path:
    out = folder / ".zip" / name
    if not out.is_file():
        out.parent.mkdir(exist_ok=True)
        tmp = out.with_suffix(".tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for path in files:
                zf.write(path, arcname=path.name)
        os.replace(tmp, out)
    return out
