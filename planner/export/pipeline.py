"""Export pipeline: a plan folder -> missions (cut to the format's item cap) -> validation -> files.

:func:`load_plan_dir` reads ``result.json`` and the structure and builds the missions;
:func:`render_missions` validates them against every safety rule and the format's limits and
renders them; :func:`write_export` writes one file or a zip atomically; :func:`export_plan_dir`
does all of it for the CLI and the API.
"""

from __future__ import annotations

import dataclasses
import os
import uuid
from collections import OrderedDict
from pathlib import Path

from planner.export.formats import LOCAL_FORMATS, GeoReference, format_module, zip_bytes
from planner.scenario import ScenarioError
from planner.mission import validate_missions
from planner.scenario import read_result
from planner.geometry.structure import load_structure
from planner.mission import build_missions, mission_config_for
from planner.export._mavlink import HELD, check_firmware
from planner.export.summary import _target_name, mission_summary

__all__ = [
    "file_names",
    "render_missions",
    "write_export",
    "load_plan_dir",
    "mission_figures",
    "export_plan_dir",
    "export_missions",
    "plan_summary",
]


def file_names(missions, fmt: str) -> list[tuple[str, object]]:
    """``[(file name, mission or sortie)]`` in the order they are written."""
    module = format_module(fmt)
    out = []
    for m in missions:
        if module.PER_SORTIE:
            for s in range(m.n_sorties):
                suffix = f"_sortie_{s}" if m.n_sorties > 1 else ""
                out.append((f"uav_{m.uav}{suffix}.{module.EXTENSION}", m.sortie_mission(s)))
        else:
            out.append((f"uav_{m.uav}.{module.EXTENSION}", m))
    return out


def render_missions(
    missions, fmt: str, *, geo: GeoReference | None, config, surface, firmware: str = "px4"
) -> dict[str, bytes]:
    """Validate ``missions`` (all safety rules plus the format's limits) and render them.

    Returns ``{file name: content}``; raises :class:`planner.mission.MissionError` on the
    first violation (nothing rendered) and ScenarioError on a bad format/firmware/home.
    """

    module = format_module(fmt)
    if geo is None and fmt not in LOCAL_FORMATS:
        raise ScenarioError(f"home: required for format {fmt} (LAT,LON,ALT of the local origin)")
    limits = module.limits(firmware)
    validate_missions(
        missions,
        surface,
        config,
        limits=limits,
        item_count=lambda s: module.item_count(s, firmware=firmware, config=config),
    )
    return {name: module.render(m, geo, firmware=firmware, config=config) for name, m in file_names(missions, fmt)}


def write_export(files: dict[str, bytes], out: str | os.PathLike, *, zip_name: str) -> Path:
    """Write one file: the only entry of ``files``, or a zip of all of them.

    ``out`` is a folder (existing, or a path without suffix: the file goes inside with its own
    name, ``zip_name`` for a zip) or a file path (a ``.zip`` when there are several files).
    Written to a temporary name in the same folder and renamed, so a reader never sees a
    partial file.
    """
    out = Path(out)
    if not files:
        raise ScenarioError("export: nothing to write")
    single = len(files) == 1
    if out.is_dir() or not out.suffix:
        out.mkdir(parents=True, exist_ok=True)
        target = out / (next(iter(files)) if single else zip_name)
    else:
        if not single and out.suffix.lower() != ".zip":
            raise ScenarioError(f"out: {len(files)} mission files go into a zip; name it *.zip, got {out.name}")
        out.parent.mkdir(parents=True, exist_ok=True)
        target = out
    content = next(iter(files.values())) if single else zip_bytes(files)
    tmp = target.with_name(f".{target.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(content)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()
    return target


_SURFACES: "OrderedDict[tuple, object]" = OrderedDict()
"""The last structures' surface queries, by file (path, size, modification time) and load options."""
_SURFACES_KEPT = 2


def _structure_surface(path: Path, *, scale: float, up_axis: str, recentre: bool):
    """The :class:`planner.geometry.surface.SurfaceQuery` of a structure file, loaded once per
    file version and options: exporting a plan in every format loads its structure once (a
    point cloud is cleaned and reconstructed in ~10 s), and the query keeps what it measured."""
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns, scale, up_axis, recentre)
    if key in _SURFACES:
        _SURFACES.move_to_end(key)
        return _SURFACES[key]
    structure = load_structure(path, scale=scale, up_axis=up_axis, recentre=recentre)
    surface = structure.surface_query()
    _SURFACES[key] = surface
    while len(_SURFACES) > _SURFACES_KEPT:
        _SURFACES.popitem(last=False)
    return surface


def load_plan_dir(
    plan_dir: str | os.PathLike,
    *,
    mission: dict | None = None,
    fmt: str | None = None,
    firmware: str = "px4",
    structure_path: str | os.PathLike | None = None,
):
    """Read a plan folder and build its missions.

    Returns ``(summary, missions, config, surface)``: the result.json dict, the
    :class:`planner.mission.Mission` list, the resolved
    :class:`planner.mission.MissionConfig` (scenario vehicle limits + ``mission``
    overrides) and the structure's :class:`planner.geometry.surface.SurfaceQuery` (from the
    ``structure_path`` given by the caller -- the API's store for a structure id -- else the
    ``structure_file`` a CLI plan records in result.json). With ``fmt`` (and
    ``MissionConfig.fit_format_limits``), sorties are also cut to fit the format's item cap.
    """

    plan_dir = Path(plan_dir)
    if not (plan_dir / "result.json").is_file():
        raise ScenarioError(f"{plan_dir}: no result.json here (expected a folder written by `plan`)")
    try:
        summary, trajectories = read_result(plan_dir)
    except (OSError, ValueError, KeyError) as exc:
        raise ScenarioError(f"{plan_dir}: cannot read the plan ({exc})") from None
    structure_file = structure_path or summary.get("structure_file")
    if not structure_file:
        raise ScenarioError(f"{plan_dir}/result.json: no structure_file; clearance cannot be checked")
    path = Path(structure_file)
    if not path.is_absolute():
        path = plan_dir / path
    if not path.is_file():
        raise ScenarioError(f"structure_file: {structure_file} not found; clearance cannot be checked")
    ref = (summary.get("scenario") or {}).get("structure") or {}
    surface = _structure_surface(
        path,
        scale=float(ref.get("scale", 1.0)),
        up_axis=ref.get("up_axis", "z"),
        recentre=bool(ref.get("recentre", False)),
    )
    config = mission_config_for(summary.get("scenario"), mission)
    if fmt is not None:
        # Holding the pitch, heading or speed within a tolerance only pays where the format spends
        # an item on each change (MAVLink); elsewhere the planned values are written as they are,
        # unless the settings were given explicitly.
        saving = getattr(format_module(fmt), "held_settings", lambda fw: ())(firmware)
        given = set(mission) if isinstance(mission, dict) else set()
        free = [name for name in HELD if name not in saving and name not in given]
        if free:
            config = dataclasses.replace(config)
            for name in free:
                setattr(config, name, 0.0)
    if fmt is not None and hasattr(format_module(fmt), "check_config"):
        format_module(fmt).check_config(config)  # e.g. the DJI aircraft/payload, before the long build
    cap = {}
    if fmt is not None and config.fit_format_limits:
        module = format_module(fmt)
        limits = module.limits(firmware)
        if limits.max_items is not None:
            cap = {
                "max_items": limits.max_items,
                "item_count": lambda s: module.item_count(s, firmware=firmware, config=config),
            }
        if limits.max_hold is not None:
            cap["max_hold"] = limits.max_hold
    if fmt is not None:
        limits = format_module(fmt).limits(firmware)
        if limits.photo_stop and not config.stop_for_photos:
            # The format cannot take a photo in passing (Litchi): stop at every photo.
            config = dataclasses.replace(config, stop_for_photos=True)
    missions = build_missions(summary, trajectories, surface, config, **cap)
    return summary, missions, config, surface


def mission_figures(missions) -> list[dict]:
    """Per UAV: waypoints, photos, sorties, flight time (s), duration (s), path length (m) and
    the take-off time of each sortie on the fleet clock (start the UAVs' missions then: the
    synchronisation assumes it; the MAVLink/DJI/Litchi files cannot express a ground wait)."""
    return [
        {
            "uav": m.uav,
            "waypoints": len(m),
            "photos": int(m.photo.sum()),
            "sorties": m.n_sorties,
            "flight_time_s": round(m.flight_time, 1),
            "duration_s": round(m.duration, 1),
            "path_length_m": round(m.path_length, 1),
            "takeoff_times_s": [
                round(float(m.t[m.sortie_slice(s).start] + m.hold[m.sortie_slice(s).start]), 1)
                for s in range(m.n_sorties)
            ],
        }
        for m in missions
    ]


def export_plan_dir(
    plan_dir: str | os.PathLike,
    *,
    fmt: str,
    home: tuple[float, float, float] | None,
    out: str | os.PathLike | None = None,
    firmware: str = "px4",
    mission: dict | None = None,
    figures: list | None = None,
    report: dict | None = None,
    structure_path: str | os.PathLike | None = None,
) -> list[Path]:
    """Build, validate and write the missions of a plan folder; returns the written file.

    ``home`` = (lat, lon, alt) of the local origin (ignored by csv/json). ``out``: file or
    folder (default ``plan_dir/export``). ``mission``: :class:`MissionConfig` overrides
    (JSON object). ``structure_path``: the structure file when result.json references it by id
    (see :func:`load_plan_dir`). When ``figures`` is a list, :func:`mission_figures` are appended to it;
    when ``report`` is a dict, it receives the pre-flight :func:`planner.export.summary.mission_summary`.
    Nothing is written when a rule is violated.
    """
    format_module(fmt)

    check_firmware(firmware)
    geo = None
    if home is not None and fmt not in LOCAL_FORMATS:
        geo = GeoReference(*(float(v) for v in home))
    elif fmt not in LOCAL_FORMATS:
        raise ScenarioError(f"home: required for format {fmt} (LAT,LON,ALT of the local origin)")
    summary, missions, config, surface = load_plan_dir(
        plan_dir, mission=mission, fmt=fmt, firmware=firmware, structure_path=structure_path
    )
    out = Path(plan_dir) / "export" if out is None else Path(out)
    target = export_missions(missions, fmt, out, geo=geo, config=config, surface=surface, firmware=firmware)
    if figures is not None:
        figures.extend(mission_figures(missions))
    if report is not None:
        report.update(
            mission_summary(
                missions, config, surface, ground_z=float(missions[0].ground_z), built_for=_target_name(fmt, firmware)
            )
        )
    return [target]


def export_missions(
    missions, fmt: str, out: str | os.PathLike, *, geo: GeoReference | None, config, surface, firmware: str = "px4"
) -> Path:
    """:func:`render_missions` then :func:`write_export`: validated, then one atomic write
    (``uav_<i>[_sortie_<s>].<ext>`` or ``missions_<ext>.zip``); nothing written on error."""
    files = render_missions(missions, fmt, geo=geo, config=config, surface=surface, firmware=firmware)
    return write_export(files, out, zip_name=f"missions_{fmt}.zip")


def plan_summary(
    plan_dir, *, fmt: str = "json", firmware: str = "px4", mission: dict | None = None, structure_path=None
) -> dict:
    """Build the missions of a plan folder for ``fmt`` (sorties cut to its cap) and return
    their :func:`mission_summary` (JSON-ready): the function the API route calls."""

    summary, missions, config, surface = load_plan_dir(
        plan_dir, mission=mission, fmt=fmt, firmware=firmware, structure_path=structure_path
    )
    ground = float(missions[0].ground_z) if missions else None
    return mission_summary(missions, config, surface, ground_z=ground, built_for=_target_name(fmt, firmware))
