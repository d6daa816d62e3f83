"""Complete missions of a plan: :func:`build_missions`."""

from __future__ import annotations

import dataclasses

import numpy as np

from planner.mission.fleet import _fleet_missions
from planner.mission.config import MissionConfig, MissionError, mission_config_for
from planner.mission.model import Mission
from planner.mission.sorties import _assemble, _inspection_samples, _own_sorties, _routes
from planner.mission.transit import check_floor, declared_ground
from planner.mission.validation import _first_encounter
from planner.metrics import min_separation
from planner.scenario import AgentTrajectory


def build_missions(
    summary: dict,
    trajectories: list[AgentTrajectory],
    surface,
    config: MissionConfig | None = None,
    *,
    max_items: int | None = None,
    item_count=None,
    max_hold: float | None = None,
) -> list["Mission"]:
    """Complete, time-parametrised missions, one per UAV, from a plan's samples.

    ``summary`` is the result.json dict (its ``scenario.vehicle`` fills unset limits of
    ``config``); ``surface`` a :class:`planner.geometry.surface.SurfaceQuery` of the structure (or
    None to skip clearance-aware routing). Per UAV: photo samples (:func:`select_photos`),
    thinning (:func:`thin_samples`, photos kept), long legs subdivided, then sorties
    ``home -> take-off -> transit -> inspection -> return -> land`` cut so that each fits
    ``max_sortie_time`` (the next sortie resumes where the previous one left off), with
    ``sortie_turnaround`` on the ground between them, and, with ``max_items`` and
    ``item_count(sortie Mission) -> int`` (a format's cap and its way of counting), so that
    each sortie fits the format too; with ``max_hold`` (s), the fleet's de-confliction adds no
    wait at an airborne waypoint longer than that (what the format can express). Does not
    validate; see :func:`validate_missions`.
    """
    cfg = mission_config_for(summary.get("scenario"), config)
    if not trajectories:
        raise MissionError(None, None, "input", "the plan has no trajectories")
    for uav, traj in enumerate(trajectories):
        if len(traj.p) == 0:
            raise MissionError(uav, None, "input", "empty trajectory")
        if not (np.isfinite(traj.p).all() and np.isfinite(traj.n).all()):
            raise MissionError(uav, None, "input", "trajectory with non-finite samples")
    ground_z = declared_ground(cfg, surface, summary)
    check_floor([_inspection_samples(tr)[0] for tr in trajectories], ground_z, cfg.altitude_min, cfg.altitude_tolerance)
    cache: dict = {}  # the roadmap, built only if some transit needs it
    ctx = dict(surface=surface, cfg=cfg, ground_z=ground_z, cache=cache, max_items=max_items, item_count=item_count)
    if not (cfg.synchronise and len(trajectories) > 1):
        return [_assemble(r, _own_sorties(r, **ctx), cfg) for r in _routes(trajectories, cfg, surface, ground_z)]
    # Taking turns on the ground (the fleet's last resort) only for a plan that kept its
    # separations: a plan that did not is refused, not re-scheduled into another plan.
    plan_gap = min_separation(trajectories) if cfg.min_separation else None
    take_turns = plan_gap is None or plan_gap >= cfg.min_separation - cfg.separation_tolerance

    # The fleet is re-timed to keep min_separation plus the validator's separation_tolerance:
    # the tolerance is for what the exporter cannot move (a plan that came that close) and for
    # another motion model between the grid's samples, not a margin to use up.
    def strict_for(sync_window: float):
        strict = dataclasses.replace(cfg, separation_tolerance=0.0, sync_window=sync_window)
        strict.separation_tolerance = -cfg.separation_tolerance  # a margin (past the schema's >= 0 check)
        return strict

    def fleet(strict, near_uavs: bool = False) -> list:
        routes = _routes(trajectories, cfg, surface, ground_z, near_uavs=near_uavs)
        return _fleet_missions(routes, take_turns=take_turns, max_hold=max_hold, **{**ctx, "cfg": strict})

    strict = strict_for(cfg.sync_window)
    missions = fleet(strict)
    if cfg.min_separation and strict.sync_window > 0 and _first_encounter(missions, strict) is not None:
        # UAVs let run ahead of each other met where the de-confliction could not part them:
        # the whole fleet on the plan's clock instead.
        strict = strict_for(0.0)
        missions = fleet(strict)
    if cfg.min_separation and _first_encounter(missions, strict) is not None:
        # Thinning moved two UAVs closer than the plan had them: thin tighter where they are
        # near each other (costs waypoints and stops, so only when needed) and try again.
        tight = fleet(strict, near_uavs=True)
        if _first_encounter(tight, strict) is None:
            return tight
        if _first_encounter(missions, cfg) is not None and _first_encounter(tight, cfg) is None:
            return tight  # within the validator's tolerance at least
    return missions
