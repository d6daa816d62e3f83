"""What a 3D client needs to draw a plan without re-running anything itself.

- ``GET /plans/{id}/scenario``: the scenario a plan (or comparison) was submitted with.
- ``GET /plans/{id}/landmarks``: the plan's landmarks (positions, normals) and UAV starts,
  exactly those its events refer to (the planner's own sampling, same seed).
- ``POST /scenarios/preview``: the same for a scenario that is not planned yet.
- ``GET /structures/{id}/geometry``: the structure after scale / up axis / recentre, with
  warnings (below ground, implausible size) saying what to change.
- ``GET /plans/{id}/waypoints``: every UAV's local-frame mission (the JSON export) in one answer.

:data:`pages` (no ``/api`` prefix) serves the map page, the favicon and the bundled static files.

Geometry is computed in a worker thread under strict caps (landmark count, face count,
points, at most :data:`_SLOTS` computations at a time) and the last few answers are cached,
so a browser opening a plan costs one sampling, not one per browser.
"""

from __future__ import annotations

import asyncio
import json
import threading
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Body, Depends, Query, Request
from fastapi.responses import FileResponse

from app.deps import ResourceId, api_error, errors, get_settings, get_store, require_token
from app.jobs.store import JobStore
from app.settings import Settings
from app.wire import LandmarkSet, StructureGeometry, encode_f32, encode_i32, structure_warnings

router = APIRouter(tags=["scene"], dependencies=[Depends(require_token)])

PREVIEW_MAX_LANDMARKS = 50_000
"""A preview samples at most this many landmarks (a plan's own count is capped by the server)."""
MAX_FACES = 500_000
"""Meshes with more faces are refused for drawing (the plan itself may still use them)."""
MAX_POINTS = 300_000
"""Point clouds are subsampled (deterministically) to at most this many points for drawing."""
_SLOTS = threading.BoundedSemaphore(2)
_CACHE: OrderedDict[str, object] = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 12


def _cached(key: str, compute):
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    with _SLOTS:
        value = compute()
    with _CACHE_LOCK:
        _CACHE[key] = value
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return value


def _landmarks_of(scenario_dict: dict, structure_path: str) -> LandmarkSet:
    # deferred: building a scene loads the planning stack only when a viewer asks for one (and avoids a cycle with the plan routes)
    from planner.plan import build_problem
    from planner.scenario import load_scenario

    scenario = load_scenario(scenario_dict)
    key = (
        json.dumps(
            {k: scenario_dict.get(k) for k in ("structure", "landmarks", "agents", "vehicle")},
            sort_keys=True,
            default=str,
        )
        + "|"
        + structure_path
    )

    def compute() -> LandmarkSet:
        problem = build_problem(scenario, structure_path=Path(structure_path))
        return LandmarkSet.from_arrays(problem.q, problem.m, problem.starts, seed=scenario.landmarks.seed)

    return _cached("lm:" + key, compute)


def _geometry_of(path: str, scale: float, up_axis: str, recentre: bool) -> StructureGeometry:
    # deferred: building a scene loads the planning stack only when a viewer asks for one (and avoids a cycle with the plan routes)
    from planner.geometry.structure import load_structure

    def compute() -> StructureGeometry:
        st = load_structure(path, scale=scale, up_axis=up_axis, recentre=recentre)
        bounds = np.asarray(st.bounds, dtype=np.float64)
        warnings = structure_warnings(bounds) + [str(w) for w in (getattr(st, "warnings", None) or [])][:5]
        if st.kind == "mesh":
            if len(st.faces) > MAX_FACES:
                raise ValueError(f"the mesh has {len(st.faces)} faces; at most {MAX_FACES} are drawn")
            return StructureGeometry(
                kind="mesh",
                bounds=bounds.tolist(),
                vertices_f32=encode_f32(st.vertices),
                faces_i32=encode_i32(st.faces),
                warnings=warnings,
            )
        pts = np.asarray(st.points)
        if len(pts) > MAX_POINTS:
            pts = pts[np.random.default_rng(0).choice(len(pts), MAX_POINTS, replace=False)]
        return StructureGeometry(kind="points", bounds=bounds.tolist(), points_f32=encode_f32(pts), warnings=warnings)

    return _cached(f"geo:{path}|{scale!r}|{up_axis}|{recentre}", compute)


def _job_or_404(store: JobStore, plan_id: str) -> dict:
    job = store.get_job(plan_id)
    if job is None:
        raise api_error(404, f"plan {plan_id!r} not found")
    return job


@router.get(
    "/plans/{plan_id}/scenario",
    summary="The scenario a plan was submitted with",
    responses={200: {"content": {"application/json": {"schema": {"type": "object"}}}}, **errors(404, 422)},
)
async def plan_scenario(plan_id: ResourceId, store: JobStore = Depends(get_store)) -> dict:
    job = await asyncio.to_thread(_job_or_404, store, plan_id)
    return job["scenario"] or {}


@router.get(
    "/plans/{plan_id}/landmarks",
    response_model=LandmarkSet,
    summary="Landmarks (positions, normals) and UAV starts of a plan",
    description="Exactly the landmarks the plan's events refer to (index k of "
    "`landmark_coverage_u8` is landmark k here). Arrays are base64 float32 little-endian.",
    responses=errors(404, 409, 422),
)
async def plan_landmarks(
    plan_id: ResourceId, store: JobStore = Depends(get_store), settings: Settings = Depends(get_settings)
) -> LandmarkSet:
    # deferred: building a scene loads the planning stack only when a viewer asks for one (and avoids a cycle with the plan routes)
    from app.jobs.store import COMPARE

    job = await asyncio.to_thread(_job_or_404, store, plan_id)
    if job["planner"] == COMPARE:
        raise api_error(409, f"job {plan_id!r} is a comparison (see /api/compares/{{id}}); it has no one landmark set")
    structure = await asyncio.to_thread(store.get_structure, job["structure_id"])
    path = (structure or {}).get("path") or job.get("structure_path")
    if not path or not Path(path).is_file():
        raise api_error(404, f"plan {plan_id!r}: its structure is no longer on the server")
    return await _answer(_landmarks_of, job["scenario"], path)


@router.post(
    "/scenarios/preview",
    response_model=LandmarkSet,
    summary="Landmarks and UAV starts of a scenario that is not planned yet",
    description=f"The body is a scenario, validated as for `POST /plans` (422 naming the field); at "
    f"most {PREVIEW_MAX_LANDMARKS} landmarks. Nothing is queued.",
    responses=errors(400, 404, 413, 422),
)
async def preview_scenario(
    body: Annotated[dict, Body(description="A scenario (as for POST /plans).")],
    store: JobStore = Depends(get_store),
    settings: Settings = Depends(get_settings),
) -> LandmarkSet:
    # deferred: building a scene loads the planning stack only when a viewer asks for one (and avoids a cycle with the plan routes)
    from app.routers.plans import validated_scenario

    scenario, structure = await asyncio.to_thread(validated_scenario, body, settings, store)
    spec = scenario.landmarks
    count = spec.grid[0] * spec.grid[1] if spec.grid is not None else spec.count
    if count is not None and count > PREVIEW_MAX_LANDMARKS:
        raise api_error(422, f"landmarks.count: a preview samples at most {PREVIEW_MAX_LANDMARKS}, got {count}")
    return await _answer(_landmarks_of, scenario.to_dict(), structure["path"])


@router.get(
    "/structures/{structure_id}/geometry",
    response_model=StructureGeometry,
    summary="A structure's geometry for drawing, with warnings",
    description=f"After `scale`, `up_axis` and `recentre` (as in a scenario's `structure`). Meshes over "
    f"{MAX_FACES} faces are refused (413); point clouds are subsampled to {MAX_POINTS} points.",
    responses=errors(404, 413, 422),
)
async def structure_geometry(
    structure_id: ResourceId,
    store: JobStore = Depends(get_store),
    scale: Annotated[float, Query(gt=1e-6, le=1e6, description="Unit scale.")] = 1.0,
    up_axis: Annotated[str, Query(pattern="^[yz]$", description="Up axis, y or z.")] = "z",
    recentre: Annotated[bool, Query(description="Base on z = 0, centred.")] = False,
) -> StructureGeometry:
    meta = await asyncio.to_thread(store.get_structure, structure_id)
    if meta is None:
        raise api_error(404, f"structure {structure_id!r} not found")
    if not Path(meta["path"]).is_file():
        raise api_error(404, f"structure {structure_id!r}: its file is missing on the server")
    try:
        return await asyncio.to_thread(_geometry_of, meta["path"], scale, up_axis, recentre)
    except ValueError as exc:
        raise api_error(413, str(exc)) from None


async def _answer(compute, scenario: dict, path: str) -> LandmarkSet:
    # deferred: building a scene loads the planning stack only when a viewer asks for one (and avoids a cycle with the plan routes)
    from planner.errors import InputError

    try:
        return await asyncio.to_thread(compute, scenario, path)
    except InputError as exc:
        raise api_error(422, str(exc)) from None


@router.get(
    "/plans/{plan_id}/waypoints",
    summary="Every UAV's mission in the plan's local frame (JSON)",
    description="The documents of the local JSON export (`GET /plans/{id}/export/json`: one per UAV, "
    "every sortie) in one JSON answer, for clients that draw or review the missions "
    "(the map page, the viewer's Missions tab). 409 with the reason when the missions "
    "cannot be exported.",
    responses=errors(404, 409, 422),
)
async def plan_waypoints(
    plan_id: ResourceId,
    request: Request,
    settings: Settings = Depends(get_settings),
    store: JobStore = Depends(get_store),
) -> dict:
    # deferred: building a scene loads the planning stack only when a viewer asks for one (and avoids a cycle with the plan routes)
    from app.routers.exports import ExportFormat, export_plan

    response = await export_plan(
        plan_id,
        request,
        ExportFormat("json"),
        home=None,
        firmware="px4",
        mission=None,
        settings=settings,
        store=store,
    )

    def read() -> list:
        path = Path(response.path)
        if path.suffix == ".zip":
            with zipfile.ZipFile(path) as zf:
                return [json.loads(zf.read(n)) for n in sorted(zf.namelist()) if n.endswith(".json")]
        return [json.loads(path.read_text(encoding="utf-8"))]

    return {"missions": await asyncio.to_thread(read)}


# ----------------------------------------------------------------------------- pages

pages = APIRouter(include_in_schema=False)
"""The map page and the static files it needs (no CDN: Leaflet is bundled in static/vendor)."""

STATIC_DIR = Path(__file__).resolve().parent.parent.parent / "static"
_STATIC_TYPES = {
    ".js": "text/javascript",
    ".css": "text/css",
    ".png": "image/png",
    ".svg": "image/svg+xml",
    ".html": "text/html",
}


@pages.get("/map")
def map_page() -> FileResponse:
    return FileResponse(STATIC_DIR / "map.html", media_type="text/html")


@pages.get("/map/config.json")
def map_config(request: Request) -> dict:
    """Map tiles URL (the ``map_tiles_url`` setting, ``INSPECTION_PLANNER_MAP_TILES_URL``;
    empty: a plain grid, offline) and whether the API needs a token."""
    return {
        "tiles_url": request.app.state.settings.map_tiles_url,
        "token_required": bool(request.app.state.settings.api_token),
    }


@pages.get("/favicon.ico")
@pages.get("/favicon.svg")
def favicon() -> FileResponse:
    return FileResponse(STATIC_DIR / "favicon.svg", media_type="image/svg+xml")


@pages.get("/static/{name:path}")
def static_file(name: str) -> FileResponse:
    path = (STATIC_DIR / name).resolve()
    if STATIC_DIR.resolve() not in path.parents or not path.is_file() or path.suffix not in _STATIC_TYPES:
        raise api_error(404, f"no static file {name!r}")
    return FileResponse(path, media_type=_STATIC_TYPES[path.suffix])
