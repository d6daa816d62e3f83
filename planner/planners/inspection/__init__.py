"""Cloud-supported effective coverage (seed chapter 7): hybrid controllers and simulation.

Every agent ``i`` has a pose ``(p_i, n_i)`` (position, unit camera axis), a discrete mode,
local estimates ``e_hat[i, j]`` of the remaining coverage error of every landmark ``j``
(start ``C*``), its contributions ``contrib[i, j]`` since its previous cloud access and their
sum ``C_i``. With ``rate_i = sum_{j: e_hat_ij > 0} per_ij`` (the decay of its estimated error):

- *gradient* (seed 7.18, ascent form of DESIGN §5): ``v = k_p sum dper/dp``,
  ``n' = k_n (I - n n^T) sum dper/dn`` over the landmarks it still thinks unfinished, so
  ``rate_i`` is nondecreasing along the continuous flow (seed 7.10). The discrete flow
  keeps it by step control (``ascent_line_search``: Armijo's condition, position and axis
  separately) when velocities are set directly (``limit_acceleration=False``: held on
  every step in the tests); with the vehicle's acceleration and jerk limits the agent's
  momentum can carry it past a maximum, so the rate over a fixed set of landmarks drops
  on some steps, by little (thesis scenario, 2026-12 run: on 28.8 % of the gradient
  steps, by at most 0.01 % of the rate; the plain Euler step of the seed: 46.6 %, by up
  to 18.6 %);
- *pose* (controller 7.1): go to the target pose ``(p*, n*)`` of one unfinished landmark
  (the nearest one), ``v = k (p* - p)``, ``n' = (I - n n^T) n*``, after an initial rotation
  about a fixed axis when ``n^T n* < -varsigma``; when the straight segment to ``p*`` is not
  clear of the structure the agent first follows a roadmap path around it (*transit*).
  Targets are the model's optimal poses (P3), pushed out to the safety distance and
  re-aimed where needed, or, where that pose is occluded or poor, the best safe pose on
  rings of tilted viewing directions at the same standoff;
- *done*: its estimated total error is 0 (hence the true one, seed 7.17b); it flies home
  (*transit*) and holds there.

Switching (seed 7.11, 7.12): gradient -> pose when ``rate_i < epsilon``; pose -> gradient when
the target is finished or ``rate_i >= epsilon_prime``. In the thesis scenario the pose
mode never runs: with R = 10 m every agent perceives enough of the sheet that its rate
stays above epsilon = 0.1 (lowest gradient-mode rate 0.6) until its estimate reaches 0.
A cloud access (seed 7.19) happens when ``C_i >= varsigma_prime (M_i + 1)`` (``M_i`` =
landmarks it thinks unfinished) or when its estimated error reaches 0; accesses go
through a :class:`planner.cloud.repository.CloudRepository`, one at a time. ``C_i`` sums
the perception of the landmarks the agent believes unfinished (``trigger_sum=
"unfinished"``, the default) or, as (7.20a) prints it, of all M (``"all"``, contributions
then uploaded for every landmark seen). Measured on the thesis scenario (same dynamics):
"unfinished" completes at 59.0 s with 10/10/9/10 accesses, "all" at 56.0 s with
24/24/24/23 -- the thesis reports about 65 s with fewer than 15, which only the first
meets: an agent sitting over landmarks it believes finished keeps counting them under
"all" and accesses the cloud about every 2.4 s instead of every 6.

Vehicle limits the seed leaves out: speed and turn-rate saturation (a positive rescaling of
the ascent direction, so 7.10 still holds), the acceleration limit ``vehicle.a_max`` and a
jerk limit (``jerk_max``) on the flown velocity (``limit_acceleration``), a velocity
filter near other UAVs and the structure (``safety_filter="velocity"``: the approach speed
to a gap h is at most ``kappa h``, kappa = a_max / v_max, a control barrier function; or
the seed §6.8 radial barrier field, ``"barrier"``, which with 0.2 s steps pushes out and
lets in on alternate steps: the thesis scenario's chattering, a reversal on ~89 % of the
steps at |a| = 10 m/s2 against a_max = 2; with the defaults: none above 0.05 m/s, peak
|a| 1.6 m/s2, peak jerk 7.1 m/s3), removal of the velocity component that would cross
the safety shell (agents slide along it), and a safety projection that keeps every sample at least
``min_clearance + v_max dt`` from the surface and ``min_separation + v_max dt`` from the
other UAVs, so that by the 1-Lipschitz distance every straight segment between samples
keeps ``min_clearance`` / ``min_separation``; a projected step longer than ``v_max dt`` is
shortened again, so the speed limit holds on every step.

The gimbal's pitch range (``VehicleLimits.gimbal_pitch_min_deg .. gimbal_pitch_max_deg``,
kept ``_PITCH_MARGIN_DEG`` inside each limit that is not straight down / up): every axis
stays in the band ``asin(n_z)`` in [min, max] — turn rates lose their outward pitch part on
the band's edge (a tangent-cone projection, so the ascent direction stays an ascent), each
rotated axis is clipped back into the band (same heading) without exceeding ``omega_max``,
the initial rotation of the pose controller is a yaw, and target poses and goals only use
axes in the band (a landmark no pose within it perceives has no safe pose). Like the speed
limit, the band can stop an ascent: on its edge the perception rate can stay flat where the
free gradient would still have raised it (seed 7.10 holds as "non-decreasing", not strictly).

Landmarks beyond the perception support are culled per agent with a ball query
(:class:`planner.geometry.neighbours.PointIndex`: numpy for small sets, a KD-tree for large),
refreshed when the agent has moved more than ``cull_margin``; pairs the agent believes
finished or cannot see (occluding models: line of sight cast for front-facing candidates
every ``occlusion_refresh`` s and held in between) are dropped before the perception is
evaluated.

With numba (:mod:`planner._jit`) teams of two or more agents run the hot loops as
compiled kernels (:mod:`planner.planners.inspection.kernels`: the perception pairs of
the camera and ellipsoid models, the line search, the camera-axis step, the separation
filter, the view filter); ``PLANNER_JIT=0`` runs their numpy references, the same
trajectories to 1e-9 m (tests/planner/planners/test_inspection_reference.py). A step where
every agent flies the gradient flow (or has landed) and none switches mode is one compiled
call of those kernels (:mod:`planner.planners.inspection.fused_step`), which hands back to
the team's methods on the discrete events (mode switches, finished landmarks, stalls, cloud
accesses); the same trajectories bit for bit (tests/planner/planners/test_inspection_fused.py).

Entry points: :func:`plan` (a :class:`planner.plan.PlanningProblem` to a
:class:`planner.scenario.PlanResult`), :func:`simulate` (arrays in, :class:`InspectionRun`
out; no structure file needed) and :class:`InspectionTeam` (the steppable controllers of
one or more agents; a team of one is one agent process talking to a remote repository).
"""

from __future__ import annotations

from planner.planners.inspection.config import (
    DEFAULT_PERCEPTION,
    DONE,
    GRADIENT,
    HOLD,
    POSE,
    TRANSIT,
    AccessEvent,
    InspectionConfig,
)
from planner.planners.inspection.kinematics import _band_tangent, _clip_pitch, _pitch_band
from planner.planners.inspection.run import (
    InspectionRun,
    min_pairwise_distance,
    peak_acceleration_and_jerk,
    plan,
    run_to_result,
    simulate,
)
from planner.planners.inspection.team import InspectionTeam

__all__ = [
    "InspectionConfig",
    "InspectionTeam",
    "InspectionRun",
    "AccessEvent",
    "simulate",
    "plan",
    "run_to_result",
    "min_pairwise_distance",
    "peak_acceleration_and_jerk",
    "DEFAULT_PERCEPTION",
    "GRADIENT",
    "POSE",
    "DONE",
    "TRANSIT",
    "HOLD",
]
