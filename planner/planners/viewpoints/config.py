"""Parameters of the global viewpoint planner (the scenario's ``viewpoints`` section)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from planner.schema import param, section
from planner.scenario import check

__all__ = ["ViewpointsConfig"]


PerceptionLevel = Annotated[float, Field(ge=0.05, le=1.0)]
"""A perception threshold of a hover option (0.05..1)."""
TiltDeg = Annotated[float, Field(ge=0.0, le=85.0)]
"""An angle between a viewing ray and a landmark normal, degrees (0..85)."""


@section
class ViewpointsConfig:
    """What the ``viewpoints`` planner may choose. Vehicle limits, clearance, separation and
    the gimbal band come from the scenario's ``vehicle`` section, the camera from its
    ``perception`` section, as for every other planner."""

    C_star: float | None = param(default=None, gt=0, le=1e6)
    """Cumulated coverage a landmark needs (perception x s, same meaning as the inspection
    planner's), > 0. Default: the scenario's ``inspection.C_star``, else 2.0."""
    perception_levels: tuple[PerceptionLevel, ...] = param(default=(0.3, 0.5, 0.75))
    """Perception thresholds of the hover options offered at every candidate pose (each in
    0.05..1): hovering ``C* / (level x overlap)`` s brings every landmark the pose perceives
    at ``>= level`` to C* (with ``overlap`` such views). Low levels see more per photo stop
    but hover longer; the weighted cover picks the cheapest mix."""
    dwell_s: float | None = param(default=None, unit="s", ge=0.1, le=600)
    """One fixed hover time at every viewpoint instead of the levels, s (0.1..600); the
    level is then ``C* / (dwell_s x overlap)``, which must be <= 1."""
    overlap: int = param(default=1, ge=1, le=5)
    """Selected viewpoints that must see every reachable landmark (1..5); 2 or more for
    photogrammetry. The hover is divided by it, so C* is still met; with overlap > 1 only
    the middle perception level is offered (the views must be distinct poses)."""
    summed_views: bool = True
    """Share the hover between the chosen viewpoints so that each landmark's views *add up*
    to C* (coverage is cumulative: two views at 0.5 complete a landmark in 1 s each), the
    least total hover by an LP; off: every chosen option hovers its own level's time, each
    alone bringing what it sees to C*. Only views at the lowest perception level or better
    count; ignored with ``dwell_s`` or ``overlap`` > 1. The stop-and-shoot bound is that of
    the problem flown."""
    tilts_deg: tuple[TiltDeg, ...] = param(default=(0.0, 25.0, 50.0), unit="deg")
    """Angles between a candidate's viewing ray and the landmark normal, degrees (0..85).
    Landmarks no candidate sees get a second round with wider tilts (65, 80 deg)."""
    azimuths: int = param(default=6, ge=1, le=36)
    """Headings per tilted ring of candidate directions (1..36)."""
    cluster_m: float | None = param(default=None, unit="m", ge=0.1, le=1000)
    """Size of the landmark cells whose mean pose seeds the multi-landmark candidates, m
    (0.1..1000). Default: the radius of the camera's footprint at the standoff."""
    exact_max_candidates: int = param(default=2000, ge=0, le=1_000_000)
    """Solve the exact set-cover ILP (HiGHS) over every candidate (pose, level) option when
    there are at most this many (0..1e6; 0: never); larger instances solve it over the options
    the LP relaxation uses, started from the best of the greedy and LP-rounded covers. (The
    ILP's root node has no deterministic work limit: over the statue's 4.5k options it takes
    ~12 s CPU, over the ~200 the LP uses a fraction of a second, for a cover 2 % dearer.)"""
    ilp_max_nodes: int = param(default=20, ge=1, le=10_000_000)
    """Branch-and-bound nodes of each stage of the exact ILP (1..1e7); past them the best
    cover found and the dual bound are reported. A deterministic limit: the same instance
    gives the same cover on any machine, under any load."""
    ilp_time_limit_s: float = param(default=30.0, unit="s", ge=0.1, le=3600)
    """Wall-clock safety cap of each stage of the exact ILP, s (0.1..3600); the node limit
    ends the bench's instances long before it on a quiet or moderately loaded 2-core machine.
    A stage it cuts short keeps the best cover found (``cover.ilp_status`` in result.json
    then says ``Time limit reached``, and the cover depends on the machine's speed)."""
    lp_time_limit_s: float = param(default=60.0, unit="s", ge=0.1, le=3600)
    """Wall-clock safety cap of the set-cover LP (row generation, which otherwise stops
    deterministically: whole LP or stalled), s (0.1..3600); past it the last round's dual
    bound is kept (weaker, still valid; ``cover.lp_stopped_by`` says ``time``), and when not
    even the first round solved, the greedy's guarantee (greedy cost / H(d)) bounds the cover
    instead."""
    tour_bound_neighbours: int = param(default=8, ge=0, le=64)
    """Nearest poses each candidate pose gets travel edges to in the tour-and-cover LP of the
    stop-and-shoot lower bound (0..64; 0: no such LP, the cover LP's bound alone). More
    neighbours, a tighter bound and a larger LP."""
    tour_bound_iterations: int = param(default=100_000, ge=0, le=100_000_000)
    """Simplex (or interior-point) iterations of the tour-and-cover LP over all its solves
    and cut rounds (0..1e8); past them the dual bounds found so far are kept (weaker, still
    valid). A deterministic limit: the bound is the same on any machine, under any load."""
    tour_bound_time_s: float = param(default=120.0, unit="s", ge=0.1, le=3600)
    """Wall-clock safety cap of the tour-and-cover LP, s (0.1..3600); the iteration limit
    ends it first on a quiet or moderately loaded 2-core machine. Past it the dual bounds
    found so far are kept (weaker, still valid; ``cover.tour_bound_time_limited`` in
    result.json), and a first solve cut short leaves the cover LP's bound alone."""
    tour_bound_max_nonzeros: int = param(default=300_000, ge=0, le=100_000_000)
    """Largest option x landmark perception matrix (its nonzeros, 0..1e8) for which the
    tour-and-cover LP is solved; above it the cover LP's bound alone (the LP grows fast:
    ~0.2-5 s CPU at 16k-54k nonzeros -- panel field, bridge pier, statue, open tower -- and
    ~12 s by interior point for the quick wind turbine's 128k; the 20k-landmark turbine has
    2.4M)."""
    routing_iterations: int = param(default=400, ge=10, le=10_000_000)
    """Iterations of each VRP solve (PyVRP) of the makespan search (10..1e7; below 100
    viewpoints up to 4 times as many, in proportion: an iteration costs about in proportion
    to the stops). What ends a solve, so that the same scenario gives the same routes on
    any machine, under any load (~0.7 s per solve at 150 viewpoints on this 2-core machine,
    quiet)."""
    routing_time_s: float = param(default=60.0, unit="s", ge=0.1, le=3600)
    """Wall-clock safety cap of the VRP solver over its makespan search, s (0.1..3600; each
    of its solves gets an even share). The iterations end the bench's instances well before
    it on a quiet or moderately loaded machine; a solve it cuts short makes the routes
    depend on the machine's speed (``viewpoints.routing_time_stopped`` in result.json counts
    such solves)."""
    refine_stops: bool = True
    """After routing, drop, replace or merge viewpoints while the team's time shrinks: a stop
    goes when the others make up for its views by hovering longer by less than the detour
    saved, or gives way to a candidate nearer its route that sees what only it saw (views
    that add up only: with ``summed_views``, no ``dwell_s``, overlap 1); every reachable
    landmark still reaches C*. Kept when the re-balanced routes plan a shorter makespan."""
    orientation_trials: int = param(default=24, ge=0, le=10_000)
    """Route directions tried against separation waits (0..10000; 0: fly the routes as
    solved). Each UAV's route can be flown either way round at the same length; when the
    separation waits lengthen the mission, a descent flips one route at a time (keeping each
    flip that shortens the fleet's end) for at most this many de-confliction runs."""
    max_sortie_time_s: float = param(default=1200.0, unit="s", ge=10, le=36000)
    """Battery: longest flight of one sortie, take-off to touchdown, s (10..36000). A route
    longer than this returns home, waits ``sortie_turnaround_s`` and goes on."""
    sortie_turnaround_s: float = param(default=300.0, unit="s", ge=0, le=36000)
    """Time on the ground between two sorties (battery swap), s (0..36000)."""
    min_agl_m: float = param(default=2.0, unit="m", ge=0, le=500)
    """Lowest viewpoint and path height above the structure's base, m (0..500), when the
    scenario's vehicle section has no ``min_agl``."""
    clearance_margin_m: float = param(default=0.3, unit="m", ge=0, le=50)
    """Extra distance kept from the structure beyond ``vehicle.min_clearance`` by every
    viewpoint and roadmap edge, m (0..50); it absorbs the mission pipeline's smoothing."""
    roadmap_spacing_m: float | None = param(default=None, unit="m", ge=0.1, le=100)
    """Grid spacing of the transit roadmap, m (0.1..100). Default: the roadmap's own."""
    sample_dt_s: float = param(default=0.5, unit="s", ge=0.01, le=10)
    """Time between trajectory samples, s (0.01..10)."""
    score_full_trajectory: bool = False
    """Score the coverage along the whole trajectories with the perception model (transit
    views included; slow on large instances) instead of the hover views alone (a lower
    bound on it; ``compare`` always scores whole trajectories)."""
    seed: int = param(default=0, unbounded=True)
    """Seed of the VRP solver."""

    def validate(self) -> None:
        check(len(self.perception_levels) >= 1, "perception_levels: at least one level is required")
        check(len(self.tilts_deg) >= 1, "tilts_deg: at least one tilt is required")

    def levels(self, C_star: float) -> list[tuple[float, float]]:
        """``[(perception level, hover s), ...]``: each of the ``overlap`` views at a level
        adds ``hover x level >= C* / overlap``."""
        if self.dwell_s is not None:
            return [(C_star / (self.dwell_s * self.overlap), float(self.dwell_s))]
        levels = sorted(set(self.perception_levels))
        if self.overlap > 1:
            # Views must be distinct poses: two levels of one pose would count twice.
            levels = [levels[len(levels) // 2]]
        return [(float(lv), C_star / (lv * self.overlap)) for lv in levels]
