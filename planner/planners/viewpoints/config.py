"""Parameters of the global viewpoint planner (the scenario's ``viewpoints`` section)."""

from __future__ import annotations

from dataclasses import dataclass

from planner.scenario import check

__all__ = ["ViewpointsConfig"]


@dataclass
class ViewpointsConfig:
    """What the ``viewpoints`` planner may choose. Vehicle limits, clearance, separation and
    the gimbal band come from the scenario's ``vehicle`` section, the camera from its
    ``perception`` section, as for every other planner."""

    C_star: float | None = None
    """Cumulated coverage a landmark needs (perception x s, same meaning as the inspection
    planner's), > 0. Default: the scenario's ``inspection.C_star``, else 2.0."""
    perception_levels: tuple[float, ...] = (0.3, 0.5, 0.75)
    """Perception thresholds of the hover options offered at every candidate pose (each in
    0.05..1): hovering ``C* / (level x overlap)`` s brings every landmark the pose perceives
    at ``>= level`` to C* (with ``overlap`` such views). Low levels see more per photo stop
    but hover longer; the weighted cover picks the cheapest mix."""
    dwell_s: float | None = None
    """One fixed hover time at every viewpoint instead of the levels, s (0.1..600); the
    level is then ``C* / (dwell_s x overlap)``, which must be <= 1."""
    overlap: int = 1
    """Selected viewpoints that must see every reachable landmark (1..5); 2 or more for
    photogrammetry. The hover is divided by it, so C* is still met; with overlap > 1 only
    the middle perception level is offered (the views must be distinct poses)."""
    tilts_deg: tuple[float, ...] = (0.0, 25.0, 50.0)
    """Angles between a candidate's viewing ray and the landmark normal, degrees (0..85).
    Landmarks no candidate sees get a second round with wider tilts (65, 80 deg)."""
    azimuths: int = 6
    """Headings per tilted ring of candidate directions (1..36)."""
    cluster_m: float | None = None
    """Size of the landmark cells whose mean pose seeds the multi-landmark candidates, m
    (0.1..1000). Default: the radius of the camera's footprint at the standoff."""
    exact_max_candidates: int = 20000
    """Solve the exact set-cover ILP (HiGHS) when there are at most this many candidate
    (pose, level) options (0..1e6); larger instances use the lazy greedy alone."""
    ilp_time_limit_s: float = 10.0
    """Wall-clock limit of the exact ILP, s (0.1..3600); on time-out the best cover found
    and the dual bound are reported."""
    routing_time_s: float = 6.0
    """Total wall-clock budget of the VRP solver (PyVRP) over its makespan search, s
    (0.1..3600)."""
    routing_iterations: int = 4000
    """Iterations of each VRP solve in the makespan search (10..1e7); with the time budget,
    whichever ends first (iterations make small instances reproducible)."""
    max_sortie_time_s: float = 1200.0
    """Battery: longest flight of one sortie, take-off to touchdown, s (10..36000). A route
    longer than this returns home, waits ``sortie_turnaround_s`` and goes on."""
    sortie_turnaround_s: float = 300.0
    """Time on the ground between two sorties (battery swap), s (0..36000)."""
    min_agl_m: float = 2.0
    """Lowest viewpoint and path height above the structure's base, m (0..500), when the
    scenario's vehicle section has no ``min_agl``."""
    clearance_margin_m: float = 0.3
    """Extra distance kept from the structure beyond ``vehicle.min_clearance`` by every
    viewpoint and roadmap edge, m (0..50); it absorbs the mission pipeline's smoothing."""
    roadmap_spacing_m: float | None = None
    """Grid spacing of the transit roadmap, m (0.1..100). Default: the roadmap's own."""
    sample_dt_s: float = 0.5
    """Time between trajectory samples, s (0.01..10)."""
    seed: int = 0
    """Seed of the VRP solver."""

    def validate(self) -> None:
        check(self.C_star is None or self.C_star > 0, f"C_star: must be > 0, got {self.C_star}")
        check(len(self.perception_levels) >= 1, "perception_levels: at least one level is required")
        for level in self.perception_levels:
            check(0.05 <= level <= 1.0, f"perception_levels: every level must be in [0.05, 1], got {level}")
        check(self.dwell_s is None or 0.1 <= self.dwell_s <= 600, f"dwell_s: must be in [0.1, 600] s, got {self.dwell_s}")
        check(1 <= self.overlap <= 5, f"overlap: must be in 1..5, got {self.overlap}")
        check(len(self.tilts_deg) >= 1, "tilts_deg: at least one tilt is required")
        for t in self.tilts_deg:
            check(0.0 <= t <= 85.0, f"tilts_deg: every tilt must be in [0, 85] degrees, got {t}")
        check(1 <= self.azimuths <= 36, f"azimuths: must be in 1..36, got {self.azimuths}")
        check(self.cluster_m is None or 0.1 <= self.cluster_m <= 1000, f"cluster_m: must be in [0.1, 1000] m, got {self.cluster_m}")
        check(0 <= self.exact_max_candidates <= 1_000_000,
              f"exact_max_candidates: must be in 0..1000000, got {self.exact_max_candidates}")
        check(0.1 <= self.ilp_time_limit_s <= 3600, f"ilp_time_limit_s: must be in [0.1, 3600] s, got {self.ilp_time_limit_s}")
        check(10 <= self.routing_iterations <= 10_000_000,
              f"routing_iterations: must be in 10..10000000, got {self.routing_iterations}")
        check(0.1 <= self.routing_time_s <= 3600, f"routing_time_s: must be in [0.1, 3600] s, got {self.routing_time_s}")
        check(10 <= self.max_sortie_time_s <= 36000,
              f"max_sortie_time_s: must be in [10, 36000] s, got {self.max_sortie_time_s}")
        check(0 <= self.sortie_turnaround_s <= 36000,
              f"sortie_turnaround_s: must be in [0, 36000] s, got {self.sortie_turnaround_s}")
        check(0 <= self.min_agl_m <= 500, f"min_agl_m: must be in [0, 500] m, got {self.min_agl_m}")
        check(0 <= self.clearance_margin_m <= 50, f"clearance_margin_m: must be in [0, 50] m, got {self.clearance_margin_m}")
        check(self.roadmap_spacing_m is None or 0.1 <= self.roadmap_spacing_m <= 100,
              f"roadmap_spacing_m: must be in [0.1, 100] m, got {self.roadmap_spacing_m}")
        check(0.01 <= self.sample_dt_s <= 10, f"sample_dt_s: must be in [0.01, 10] s, got {self.sample_dt_s}")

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
