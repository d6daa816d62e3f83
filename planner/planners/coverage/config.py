"""Parameters of the coverage planner (scenario section ``"coverage"``)."""

from __future__ import annotations

from typing import Literal


from planner.scenario import (
    MODE_NAMES,
    check,
)
from planner.schema import param, section

MODE_TRANSIT = MODE_NAMES.index("transit")
MODE_HOLD = MODE_NAMES.index("hold")

# Cap on the number of control steps of one run (t_final / dt), protecting the machine.
MAX_STEPS = 2_000_000


@section
class CoverageConfig:
    """Parameters of the coverage planner (scenario section ``"coverage"``)."""

    t_final: float = param(default=100.0, unit="s", gt=0, le=86_400)
    """Simulated duration, s (the run may stop earlier, see ``stop_when_converged``)."""
    dt: float = param(default=0.02, unit="s", ge=1e-4, le=1.0)
    """Control / integration step, s (explicit Euler in position, exact rotation of the
    camera axis)."""
    gain_position: float = param(default=1.0, unit="1/s", gt=0, le=1e3)
    """Gain of the position gradient climb (6.16a), 1/s per unit gradient."""
    gain_orientation: float = param(default=1.0, unit="1/s", gt=0, le=1e3)
    """Gain of the orientation gradient climb (6.16b)."""
    normalise_gain: bool = True
    """Divide both gains of agent i by the number of its landmarks it perceives (f != 0;
    |L_i| for footprint6, at least 1): the agent climbs its MEAN footprint. A positive
    per-agent rescaling keeps every property of the seed's flow (Gamma nondecreasing, same
    equilibria) while keeping the step well conditioned whatever the number of landmarks an
    agent owns."""
    eps_t: float = param(default=1.0, unit="s", gt=0, le=3600)
    """Minimum time between two communications initiated by the same agent, s (6.23)."""
    eps_v: float = param(default=0.05, unit="m/s", gt=0, le=100)
    """An agent may initiate a communication only when its speed is below this, m/s."""
    eps_omega: float = param(default=0.05, unit="rad/s", gt=0, le=100)
    """... and its camera turn rate below this, rad/s."""
    initial_assignment: Literal["best", "nearest", "single"] = "best"
    """Initial partition: each landmark to the agent that perceives it best, to the
    nearest agent, or all landmarks to ``initial_agent`` (the seed's planar simulation)."""
    initial_agent: int = param(default=0, ge=0, le=63)
    """Owner of all landmarks when ``initial_assignment`` is "single"."""
    landmark_barrier: bool = False
    """Treat every landmark as a body to avoid (the seed's cylinder simulation, B_i = all
    landmarks)."""
    landmark_barrier_radius: float = param(default=0.5, unit="m", gt=0, le=100)
    """Safety radius rho of the landmark bodies, m."""
    surface_barrier: bool = True
    """Avoid the structure's surface, inflated by ``vehicle.min_clearance``."""
    surface_barrier_radius: float = param(default=1.0, unit="m", gt=0, le=100)
    """Width rho of the surface barrier beyond ``vehicle.min_clearance``, m."""
    agent_barrier: bool = True
    """Avoid the other UAVs, inflated by ``vehicle.min_separation`` (6.36-6.37)."""
    agent_barrier_radius: float = param(default=1.0, unit="m", gt=0, le=100)
    """Width rho of the inter-UAV barrier beyond ``vehicle.min_separation``, m."""
    barrier_weight: float = param(default=1.0, ge=0, le=1e6)
    """Weight of every barrier term relative to the footprint sum."""
    barrier_shape: Literal["c1", "seed"] = "c1"
    """"seed": the barrier of eq. 6.32, whose slope jumps at the safety radius (an Euler
    step entering a zone can then lower Gamma slightly); "c1": the same barrier plus a
    linear term that makes it continuously differentiable (see :func:`barrier`)."""
    seek_when_idle: bool = True
    """With a bounded-range model (the camera): a UAV that perceives none of its landmarks
    has no gradient to climb, so it flies at ``v_max`` towards a view pose (the model's
    standoff along the normal) of its nearest owned landmark and turns its camera towards
    it, until it perceives something and the gradient flow takes over (the seed's agents
    always perceive their cells; real starts on the ground often do not). The safety
    projection applies as in the flow. No effect with footprint6 (perceived everywhere)."""
    stop_when_converged: bool = True
    """End the run as soon as the state is a generalized Voronoi tessellation within the
    tolerances below (checked at every record instant)."""
    tol_grad_position: float = param(default=1e-3, gt=0, le=1e3)
    """Voronoi tolerance on |dGamma/dp_i| per perceived landmark (def. 6.1 a; the divisor
    is |L_i| for footprint6, see ``normalise_gain``)."""
    tol_grad_orientation: float = param(default=1e-3, gt=0, le=1e3)
    """Voronoi tolerance on |n_i x dGamma/dn_i| per perceived landmark (def. 6.1 b)."""
    record_every_s: float = param(default=0.1, unit="s", ge=1e-3, le=3600)
    """Sampling interval of the history and of the trajectories, s."""
    progress_every_s: float = param(default=1.0, unit="s", ge=1e-3, le=3600)
    """Interval between progress events, simulated s."""
    cull_margin: float = param(default=1.0, unit="m", gt=0, le=1000)
    """Motion margin of the landmark culling for models with bounded support, m."""
    occlusion_refresh_s: float = param(default=1.0, unit="s", ge=0.01, le=3600)
    """Refresh interval of the visibility matrix for occluding models, s."""
    hold_s: float = param(default=60.0, unit="s", ge=0, le=86_400)
    """Time each UAV holds its surveillance station in the mission, s."""

    def validate(self) -> None:
        check(
            self.t_final / self.dt <= MAX_STEPS,
            f"dt: t_final / dt must be <= {MAX_STEPS} steps, got {self.t_final / self.dt:.0f}",
        )
