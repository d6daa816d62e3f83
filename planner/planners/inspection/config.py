"""Configuration, mode codes and access events of the chapter 7 inspection planner."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from planner.scenario import MODE_NAMES, check
from planner.schema import param, section

GRADIENT, POSE, DONE, TRANSIT, HOLD = (MODE_NAMES.index(k) for k in ("gradient", "pose", "done", "transit", "hold"))

DEFAULT_PERCEPTION = "camera"
"""Perception model of a scenario that names none: the real camera, as the scorer of
planner.compare and the other planners assume (the thesis scenario names "ellipsoid")."""

# Relative tolerance under which a landmark counts as finished (sums in different orders).
_DONE_RTOL = 1e-9


@section
class InspectionConfig:
    """Parameters of the chapter 7 planner (the scenario's ``inspection`` section)."""

    C_star: float = param(default=2.0, gt=0, le=1e6, label="coverage target")
    """Required cumulated coverage C* of every landmark (perception x seconds): the
    default asks for two seconds of perfect view (the thesis scenario uses 100)."""
    epsilon: float = param(default=0.1, gt=0, lt=1)
    """epsilon: gradient -> pose when the agent's perception rate drops below it (seed 7.11)."""
    epsilon_prime: float = param(default=0.5, gt=0, lt=1)
    """epsilon': pose -> gradient when the rate reaches it (seed 7.12); epsilon < epsilon' < 1."""
    varsigma: float = param(default=0.5, gt=0, le=1e3)
    """varsigma in (0, 1): the pose controller first rotates about a fixed axis while
    n . n* < -varsigma (seed 7.6d)."""
    varsigma_prime: float | None = param(default=None, gt=0, le=1e6)
    """varsigma' > 0: cloud access when C_i >= varsigma' (M_i + 1) (seed 7.19); default
    C* / 10 (the trigger then scales with the work asked per landmark)."""
    dt: float = param(default=0.1, unit="s", ge=1e-3, le=5)
    """Simulation step, s."""
    t_max: float = param(default=1800.0, unit="s", gt=0, le=86_400)
    """Simulated time limit, s; the run stops there, complete or not."""
    gain_p: float = param(default=1.0, gt=0, le=1e3)
    """Gain of the position gradient ascent (then saturated at v_max)."""
    gain_n: float = param(default=1.0, gt=0, le=1e3)
    """Gain of the orientation gradient ascent (then saturated at omega_max)."""
    pose_gain: float = param(default=1.0, unit="1/s", gt=0, le=1e3)
    """Gain of the pose controller: v = pose_gain (p* - p), 1/s (seed: 1)."""
    pose_timeout: float = param(default=60.0, unit="s", gt=0, le=86_400)
    """Give up a pose target after this long in pose mode without finishing it, s (time
    spent at the goal pose perceiving the target does not count: a poor best view needs
    long dwelling, not another attempt)."""
    max_pose_attempts: int = param(default=3, ge=1, le=1000)
    """After this many pose timeouts on one landmark (its target pose is safe but no agent
    gets there, e.g. deep in a gap the roadmap cannot enter), the landmark counts as having
    no reachable pose: it is listed in ``unreachable_landmarks`` and agents stop trying it,
    so the mission ends instead of circling until ``t_max``."""
    warm_start: Literal["auto", "on", "off"] | bool = "auto"
    """Fly the global viewpoint plan (planner ``viewpoints``) first: each agent flies its UAV's
    schedule of the plan (``warm_start_follow``; else it takes its route's viewpoints in order
    as goals, holding each until the landmarks it sees there are done); the cloud scheme is
    kept (a lost agent's landmarks stay open in the repository and, once the plan's time for
    them has passed, the nearest-unfinished rule gives them to the others). "auto": on
    for a structure seen with the camera model, where it shortened every mission measured
    (0.25-0.9x the thesis rule's makespan), off for the thesis' analytic perception models
    (their scenarios reproduced as printed); "on"/true, "off"/false. A viewpoint plan that
    cannot be routed leaves the thesis rule to fly, with a warning."""
    warm_start_follow: bool = True
    """Warm-started, fly the viewpoint plan's own schedule first: its timed legs (the
    roadmap's clear paths, within v_max and a_max) and a hold of the planned time at each
    stop, leaving early when the stop's landmarks are already done and perceiving on (up to
    twice the hold) what the stop was the plan's last view of while the cloud still lists it;
    then the thesis rule finishes what is left, leaving to each UAV what its schedule has yet
    to finish until the plan's time for it (+10 s). The plan shares hovers between the stops
    that see a landmark. False: each agent takes its viewpoints (of a plan with one hover per
    viewpoint) as pose goals and holds each until its target landmark is done."""
    return_home: bool = True
    """Finished agents fly back to their start and hold there."""
    home_tolerance: float = param(default=0.5, unit="m", gt=0, le=100)
    """Distance to home at which a returning agent counts as landed, m."""
    cull_margin: float = param(default=2.0, unit="m", ge=0, le=1000)
    """Landmarks within sensing radius + margin are kept per agent; the list is refreshed
    when the agent has moved more than the margin, m."""
    occlusion_refresh: float | None = param(default=None, unit="s", ge=0.01, le=3600)
    """Period of the line-of-sight refresh of occluding perception models, s; default: the
    model's own ``occlusion_refresh_s`` (camera) or 0.5 s."""
    barrier_width: float = param(default=1.0, unit="m", gt=0, le=100)
    """The collision barrier acts within this distance beyond the safety distances, m."""
    barrier_gain: float = param(default=1.0, ge=0, le=1e6)
    """Barrier strength in units of v_max (speed of the push at half the width is ~7x this)."""
    z_min: float | None = param(default=None, unit="m", ge=-1e4, le=1e4)
    """Lowest allowed altitude (ENU z), m; default: the structure's lowest point (its
    ground). Use a very negative value for structures floating in the air."""
    progress_interval: float = param(default=0.25, unit="s", ge=0.01, le=3600)
    """Simulated time between progress events, s (the API throttles what it stores; at
    this rate a live viewer gets >= 10 updates/s on large structures)."""
    history_interval: float = param(default=0.5, unit="s", ge=0.01, le=3600)
    """Simulated time between history samples (E_true, E_cloud, ...), s."""
    landmark_coverage_every: int = param(default=2, ge=1, le=1000)
    """Attach the per-landmark coverage to every k-th progress event (0: never)."""
    stall_timeout: float = param(default=5.0, unit="s", gt=0, le=86_400)
    """A goal-directed agent (pose, transit, homing) that has not got 0.25 m closer to the
    point it flies to for this long re-plans its way there (route, or another view of its
    target), s."""
    roadmap_spacing: float | None = param(default=None, unit="m", ge=0.1, le=1000)
    """Grid spacing of the transit roadmap, m; default max(clearance, structure diagonal / 40)."""

    ascent_line_search: bool = True
    """Shorten a gradient-mode step that would lower the agent's perception rate (halving
    down to 1/16, else no step): the discrete flow then keeps seed 7.10's nondecreasing
    rate over a fixed set of landmarks, and the agents stop jumping over the maximum and
    back every step. False: the plain explicit Euler step of seed 7.18."""
    limit_acceleration: bool = True
    """Fly each commanded velocity within ``vehicle.a_max`` and ``jerk_max`` from the
    previous step's velocity and acceleration (the safety projection still has the last
    word)."""
    jerk_max: float | None = param(default=None, unit="m/s3", ge=0, le=1000)
    """Largest change of the commanded acceleration, m/s3 (0..1000; 0: no jerk limit, only
    a_max). Default: the scenario's ``vehicle.j_max``."""

    trigger_sum: Literal["unfinished", "all"] = "unfinished"
    """What the access trigger's C_i sums (seed 7.19, 7.20a): "all" -- the perception of
    every landmark in view, as (7.20a) prints it (the contributions uploaded then cover
    every landmark seen, 7.15); "unfinished" -- only the landmarks the agent still
    believes unfinished (the ones its controls use)."""
    safety_filter: Literal["velocity", "barrier"] = "velocity"
    """How gradient-mode agents keep off the structure and each other before the safety
    projection: "velocity" cuts the approach speed to a gap h at kappa h (kappa =
    a_max / v_max, a control barrier function: smooth, within a_max); "barrier" adds
    the radial push field of seed 6.32 within ``barrier_width`` (steep: with 0.2 s steps
    it pushes out and lets in on alternate steps, the chattering of the thesis scenario)."""

    def validate(self) -> None:
        check(self.C_star > 0, f"C_star: must be > 0, got {self.C_star}")
        check(0 < self.epsilon < 1, f"epsilon: must be in (0, 1), got {self.epsilon}")
        check(
            self.epsilon < self.epsilon_prime < 1,
            f"epsilon_prime: must be in (epsilon, 1) = ({self.epsilon}, 1), got {self.epsilon_prime}",
        )
        check(0 < self.varsigma < 1, f"varsigma: must be in (0, 1), got {self.varsigma}")
        if self.varsigma_prime is not None:
            check(self.varsigma_prime > 0, f"varsigma_prime: must be > 0, got {self.varsigma_prime}")
        check(self.dt > 0, f"dt: must be > 0, got {self.dt}")
        check(self.t_max > self.dt, f"t_max: must be > dt, got {self.t_max}")
        if self.occlusion_refresh is not None:
            check(self.occlusion_refresh > 0, f"occlusion_refresh: must be > 0, got {self.occlusion_refresh}")
        for name in (
            "gain_p",
            "gain_n",
            "pose_gain",
            "pose_timeout",
            "home_tolerance",
            "stall_timeout",
            "progress_interval",
            "history_interval",
        ):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("cull_margin", "barrier_width", "barrier_gain"):
            check(getattr(self, name) >= 0, f"{name}: must be >= 0, got {getattr(self, name)}")
        check(
            self.trigger_sum in ("all", "unfinished"),
            f"trigger_sum: must be 'all' or 'unfinished', got {self.trigger_sum!r}",
        )
        check(
            self.safety_filter in ("velocity", "barrier"),
            f"safety_filter: must be 'velocity' or 'barrier', got {self.safety_filter!r}",
        )
        check(self.landmark_coverage_every >= 0, "landmark_coverage_every: must be >= 0")
        check(self.max_pose_attempts >= 1, f"max_pose_attempts: must be >= 1, got {self.max_pose_attempts}")
        if self.roadmap_spacing is not None:
            check(self.roadmap_spacing > 0, f"roadmap_spacing: must be > 0, got {self.roadmap_spacing}")


def warm_started(config: InspectionConfig, model, surface) -> bool:
    """Whether ``config.warm_start`` flies the viewpoint plan for this perception ``model``
    and structure ``surface`` (see the field's help)."""
    if config.warm_start == "auto":
        return surface is not None and getattr(model, "name", None) == "camera"
    return config.warm_start in ("on", True)


@dataclass(frozen=True)
class AccessEvent:
    """One cloud access of one agent."""

    t: float
    agent: int
    reason: str
    """"threshold" (C_i >= varsigma'(M_i + 1)), "done" (estimated error reached 0),
    "unreachable" (only landmarks no safe pose perceives seem left: a last sync) or "next
    target" (warm start: past its list of the plan, before it flies to another landmark)."""
    uploaded: float
    """Sum of the uploaded contributions."""
    remaining: float
    """The agent's estimated total error after the access."""

    def to_dict(self) -> dict:
        return {
            "t": self.t,
            "agent": self.agent,
            "reason": self.reason,
            "uploaded": self.uploaded,
            "remaining": self.remaining,
        }
