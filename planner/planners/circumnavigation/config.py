"""Configuration of the circumnavigation planner (scenario section ``"circumnavigation"``)."""

from __future__ import annotations

import math
from typing import Literal

from planner.schema import Coordinate, param, section
from planner.scenario import MODE_NAMES, check

TWO_PI = 2.0 * math.pi
_MODE = {name: i for i, name in enumerate(MODE_NAMES)}
_ORBIT_MODE = _MODE.get("orbit", _MODE["hold"])


@section
class CircumnavigationConfig:
    """Parameters of the ``circumnavigation`` planner (scenario section
    ``"circumnavigation"``). Seed symbols in brackets."""

    D_star: float | None = param(default=None, unit="m", gt=0, le=1e4)
    """Orbit radius about the target axis, m [D*]. Default: the structure's largest
    horizontal radius about the axis plus max(2 * vehicle.min_clearance, 1 m)."""
    kappa: float = param(default=1.0, gt=0, le=1e3)
    """Gain of the angular speed law omega = kappa (alpha + beta_hat), 1/s [kappa]."""
    alpha: float = param(default=0.5, gt=0, le=1e3)
    """Offset of the angular speed law, rad (> 0 keeps every UAV moving) [alpha]."""
    rule: Literal["A", "B"] = "B"
    """Cloud-access scheduling: "A" analytic self-triggered bound (eq. 5.28, converges
    faster, many accesses) or "B" heuristic (eq. 5.29, far fewer accesses)."""
    varsigma0: float = param(default=10.0, unit="rad", gt=0, le=100)
    """Rule A: initial threshold on the gap-estimate error, rad [varsigma_i,0]."""
    lambda_varsigma: float = param(default=0.68, gt=0, le=1e3)
    """Rule A: decay rate of the threshold, 1/s [lambda_varsigma]. Should stay below
    kappa * lambda (lambda = smallest real part of the ring's reduced edge Laplacian)."""
    varsigma_inf: float | None = param(default=None, unit="rad", ge=0, le=10)
    """Rule A: floor of the threshold, rad. 0 is the seed (asymptotic: the access rate
    grows without bound after convergence); > 0 gives practical convergence with a bounded
    access rate. Default (None): 0 in :func:`simulate`, and spacing_tolerance * 2 pi / N in
    :func:`plan`, whose missions go on after convergence."""
    rule_a_bound: Literal["seed", "tight"] = "seed"
    """Rule A: which bound sigma(t) on the gap-estimate error is kept below the threshold.
    "seed": eq. 5.27 as printed, (t - tau) omega_i + (min(t, tau_j') - tau) omega_j + integral
    of mu (conservative: many accesses, no overtaking in practice); "tight": the known part
    uses |omega_i - omega_j| (fewer accesses, but with a large varsigma0 a UAV can overtake
    its neighbour, which ends in the wrong, doubly wound formation)."""
    y0_bound: float | None = param(default=None, unit="rad", gt=0, le=1000)
    """Rule A: a priori bound on the norm of the initial gap differences, rad. Default
    2 pi sqrt(N - 1) (always true)."""
    access_step: float = param(default=0.0, unit="s", ge=0, le=1)
    """Trigger-check period, s (0..1; 0 = exact event times). > 0 evaluates the access
    trigger only on the grid k * access_step, as a fixed-step simulation does: each access
    moves to the first grid instant at or after its exact time, so one UAV accesses at most
    once per step (used to reproduce the seed's §5.5 Rule A figures, see the package docstring)."""
    min_access_interval: float = param(default=0.0, unit="s", ge=0, le=3600)
    """Shortest allowed time between two accesses of one UAV, s (0 = no limit; a positive
    value overrides Rule A, whose guarantee then no longer holds)."""
    target: list[Coordinate] | None = param(default=None, unit="m")
    """Target axis (x, y) in the structure frame, m. Default: the centre of the structure's
    footprint (bounding box in x, y)."""
    altitude: float | None = param(default=None, unit="m", ge=-1e4, le=1e4)
    """Single orbit altitude, m (z of the structure frame). Ignored if ``altitudes`` is set."""
    altitudes: list[Coordinate] | None = param(default=None, unit="m")
    """Orbit altitudes flown in this order, m. Default: layers ``layer_spacing`` apart
    covering the structure's height (at least vehicle.min_clearance above its base)."""
    layer_spacing: float | None = param(default=None, unit="m", gt=0, le=1e4)
    """Vertical spacing of the default altitude layers, m. Default 0.5 * D_star."""
    stagger: float = param(default=0.0, unit="rad", ge=-10, le=10)
    """Vertical offset between UAVs of consecutive index, m: UAV i flies each level at
    ``altitude + (i - (N - 1) / 2) * stagger``. The seed's controller has no collision
    avoidance (its ch. 5 leaves it to future work) and UAVs converging from arbitrary
    starts cross each other's paths; ``stagger > vehicle.min_separation`` keeps them apart
    whatever the horizontal paths do (starts should then be staggered the same way)."""
    laps: float = param(default=1.0, ge=0, le=1000)
    """Per level, after convergence each UAV sweeps laps * 2 pi / N (1 = the team covers the
    full circle once) before the team climbs to the next level."""
    climb_speed: float | None = param(default=None, unit="m/s", gt=0, le=30)
    """Vertical speed between levels, m/s. Default 0.4 * vehicle.v_max."""
    gimbal_pitch_deg: float = param(default=0.0, unit="deg", ge=-90, le=90)
    """Camera pitch, degrees (negative looks down). The camera yaw faces the target."""
    C_star: float | None = param(default=None, gt=0, le=1e6)
    """Coverage a landmark needs to count as seen when the trajectories are scored with
    the scenario's perception model (coverage_fraction). Default: inspection.C_star, else 2."""
    radius_tolerance: float = param(default=0.01, gt=0, le=1)
    """Converged when every | |y_i - x| - D* | <= radius_tolerance * D* ..."""
    spacing_tolerance: float = param(default=0.01, gt=0, le=1)
    """... and every |beta_i - 2 pi w / N| <= spacing_tolerance * 2 pi / N (seed: 1 %), w
    the winding number of the ring (1 when the starts are in counterclockwise order of
    their index; the seed's ROS starts wind twice and end as a regular pentagram, whose
    vertices are still a regular pentagon)."""
    t_max: float = param(default=600.0, unit="s", gt=0, le=86_400)
    """Simulated time limit, s."""
    sample_dt: float | None = param(default=None, unit="s", ge=1e-3, le=60)
    """Trajectory sampling period, s. Default: about 3 degrees of arc per sample."""

    def validate(self) -> None:
        for name in (
            "kappa",
            "alpha",
            "varsigma0",
            "lambda_varsigma",
            "t_max",
            "laps",
            "radius_tolerance",
            "spacing_tolerance",
        ):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        check(self.alpha < TWO_PI, f"alpha: must be < 2 pi, got {self.alpha}")
        check(
            self.varsigma_inf is None or 0 <= self.varsigma_inf < self.varsigma0,
            f"varsigma_inf: must satisfy 0 <= varsigma_inf < varsigma0, got {self.varsigma_inf}",
        )
        check(self.stagger >= 0, f"stagger: must be >= 0, got {self.stagger}")
        check(0 <= self.access_step <= 1, f"access_step: must be in [0, 1] s, got {self.access_step}")
        check(self.min_access_interval >= 0, f"min_access_interval: must be >= 0, got {self.min_access_interval}")
        check(
            -90 <= self.gimbal_pitch_deg <= 90, f"gimbal_pitch_deg: must be in [-90, 90], got {self.gimbal_pitch_deg}"
        )
        for name in ("D_star", "y0_bound", "layer_spacing", "climb_speed", "sample_dt", "C_star"):
            v = getattr(self, name)
            check(v is None or v > 0, f"{name}: must be > 0, got {v}")
        check(self.target is None or len(self.target) == 2, f"target: must be [x, y], got {self.target}")
        if self.altitudes is not None:
            check(len(self.altitudes) >= 1, "altitudes: must not be empty")
        check(
            self.sample_dt is None or self.sample_dt <= self.t_max, f"sample_dt: must be <= t_max, got {self.sample_dt}"
        )
