"""Exports: autopilot / ground-station missions of a succeeded plan (planner.export)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import threading
import uuid
import zipfile
from pathlib import Path
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import FileResponse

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
_locks: dict[str, threading.Lock] = {}
_locks_guard = threading.Lock()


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
    "waypoint. Exports are cached per (format, home, firmware).",
    response_class=FileResponse,
    responses={
        200: {
            "content": {"application/octet-stream": {}, "application/zip": {}},
            "description": "The mission file or a zip of them.",
        },
        **errors(404, 409, 422),
    },
)
def export_plan(
    plan_id: ResourceId,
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
    result_dir = _result_dir(settings, store, plan_id)
    key = hashlib.sha256(
        repr((fmt_name, firmware, home_point, json.dumps(overrides, sort_keys=True))).encode()
    ).hexdigest()[:16]
    folder = settings.data_dir / "exports" / plan_id / f"{fmt_name}-{key}"
    with _lock_for(str(folder)):
        if not folder.is_dir():
            _write_export(
                result_dir,
                folder,
                fmt=fmt_name,
                home=home_point,
                firmware=firmware,
                mission=overrides,
                structure_path=_structure_path(store, plan_id),
            )
    files = sorted(p for p in folder.iterdir() if p.is_file())
    if not files:
        raise api_error(409, f"plan {plan_id!r}: the export produced no file")
    path = files[0] if len(files) == 1 else _zip(folder, files, f"{plan_id}-{fmt_name}.zip")
    return FileResponse(path, media_type=_MEDIA.get(path.suffix, "application/octet-stream"), filename=path.name)


@router.get(
    "/plans/{plan_id}/missions/summary",
    summary="Pre-flight summary of a plan's missions",
    description="Per UAV and sortie: take-off time on the fleet clock, flight time, battery use, distance, "
    "waypoints and items per format, photos, min AGL, clearance and separation, peak speed, "
    "acceleration and jerk, warnings; and which formats can be exported (and why not). "
    "The missions are built for `fmt` (sorties cut to its item cap).",
    responses=errors(404, 409, 422),
)
def mission_summary(
    plan_id: ResourceId,
    fmt: ExportFormat = ExportFormat.json,
    firmware: Annotated[Literal["px4", "ardupilot"], Query(description="Autopilot firmware.")] = "px4",
    mission: Annotated[
        str | None, Query(max_length=4000, description="JSON object of mission overrides, as for the export.")
    ] = None,
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> dict:
    from planner.errors import InputError
    from planner.export.pipeline import plan_summary

    result_dir = _result_dir(settings, store, plan_id)
    try:
        return plan_summary(
            result_dir,
            fmt=fmt.value,
            firmware=firmware,
            mission=parse_mission(mission),
            structure_path=_structure_path(store, plan_id),
        )
    except InputError as exc:
        raise api_error(422, str(exc)) from None


def _lock_for(key: str) -> threading.Lock:
    with _locks_guard:
        return _locks.setdefault(key, threading.Lock())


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
    return value


def _structure_path(store: JobStore, plan_id: str) -> Path | None:
    """The stored structure file of a plan (result.json references it by id only)."""
    job = store.get_job(plan_id)
    meta = store.get_structure(job["structure_id"]) if job else None
    path = (meta or {}).get("path") or (job or {}).get("structure_path")
    return Path(path) if path else None


def _write_export(
    result_dir: Path, folder: Path, *, fmt: str, home, firmware: str, mission: dict | None, structure_path: Path | None
) -> None:
    """Run planner.export into a temporary folder and rename it into place (no partial export)."""
    try:
        from planner.export import export_plan_dir
    except ImportError:
        raise api_error(409, "mission export is not available in this installation") from None
    from planner.scenario import ScenarioError

    user_errors: tuple[type[BaseException], ...] = (ScenarioError,)
    try:
        from planner.mission import MissionError
    except ImportError:
        MissionError = None  # noqa: N806
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.parent / f".tmp-{folder.name}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        written = export_plan_dir(
            result_dir, fmt=fmt, home=home, out=tmp, firmware=firmware, mission=mission, structure_path=structure_path
        )
        for path in written:  # the exporter may write elsewhere when out is a file name
            path = Path(path)
            if path.is_file() and path.parent.resolve() != tmp.resolve():
                shutil.copy2(path, tmp / path.name)
        os.rename(tmp, folder)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if MissionError is not None and isinstance(exc, MissionError):
            raise api_error(409, f"the plan cannot be exported safely: {exc}") from None
        if isinstance(exc, user_errors) or type(exc) is ValueError:
            raise api_error(422, str(exc)) from None
        raise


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
