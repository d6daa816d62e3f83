"""Cloud-supported effective coverage (seed chapter 7): hybrid controllers and simulation.

Every agent ``i`` has a pose ``(p_i, n_i)`` (position, unit camera axis), a discrete mode,
local estimates ``e_hat[i, j]`` of the remaining coverage error of every landmark ``j``
(start ``C*``), its contributions ``contrib[i, j]`` since its previous cloud access and their
sum ``C_i``. With ``rate_i = sum_{j: e_hat_ij > 0} per_ij`` (the decay of its estimated error):

- *gradient* (seed 7.18, ascent form of DESIGN §5): ``v = k_p sum dper/dp``,
  ``n' = k_n (I - n n^T) sum dper/dn`` over the landmarks it still thinks unfinished, so
  ``rate_i`` is nondecreasing along the flow (seed 7.10);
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
the target is finished or ``rate_i >= epsilon_prime``. A cloud access (seed 7.19) happens when
``C_i >= varsigma_prime (M_i + 1)`` (``M_i`` = landmarks it thinks unfinished) or when its
estimated error reaches 0; accesses go through a :class:`planner.cloud.repository.CloudRepository`, one
at a time.

Vehicle limits the seed leaves out: speed and turn-rate saturation (a positive rescaling of
the ascent direction, so 7.10 still holds), a barrier of the seed §6.8 kind near the
structure (gradient mode only: pose targets and routes are safe by construction) and near
other UAVs, removal of the velocity component that would cross the safety shell (agents
slide along it), and a safety projection that keeps every sample at least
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

Landmarks beyond the perception support are culled per agent with a cKDTree query,
refreshed when the agent has moved more than ``cull_margin``; pairs the agent believes
finished or cannot see (occluding models: line of sight cast for front-facing candidates
every ``occlusion_refresh`` s and held in between) are dropped before the perception is
evaluated.

Entry points: :func:`plan` (a :class:`planner.plan.PlanningProblem` to a
:class:`planner.scenario.PlanResult`), :func:`simulate` (arrays in, :class:`InspectionRun`
out; no structure file needed) and :class:`InspectionTeam` (the steppable controllers of
one or more agents; a team of one is one agent process talking to a remote repository).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from planner.schema import param, section
from planner.cloud.repository import CloudRepository, InMemoryRepository
from planner.scenario import MODE_NAMES, PlanResult, AgentTrajectory, VehicleLimits, check, config_from_dict

__all__ = ["InspectionConfig", "InspectionTeam", "InspectionRun", "AccessEvent", "simulate", "plan",
           "DEFAULT_PERCEPTION", "GRADIENT", "POSE", "DONE", "TRANSIT", "HOLD"]

GRADIENT, POSE, DONE, TRANSIT, HOLD = (MODE_NAMES.index(k) for k in ("gradient", "pose", "done", "transit", "hold"))

DEFAULT_PERCEPTION = "camera"
"""Perception model of a scenario that names none: the real camera, as the scorer of
planner.compare and the other planners assume (the thesis scenario names "ellipsoid")."""

# Relative tolerance under which a landmark counts as finished (sums in different orders).
_DONE_RTOL = 1e-9


@section
class InspectionConfig:
    """Parameters of the chapter 7 planner (the scenario's ``inspection`` section)."""

    C_star: float = param(2.0, gt=0, le=1e6, label="coverage target")
    """Required cumulated coverage C* of every landmark (perception x seconds): the
    default asks for two seconds of perfect view (the thesis scenario uses 100)."""
    epsilon: float = param(0.1, gt=0, lt=1)
    """epsilon: gradient -> pose when the agent's perception rate drops below it (seed 7.11)."""
    epsilon_prime: float = param(0.5, gt=0, lt=1)
    """epsilon': pose -> gradient when the rate reaches it (seed 7.12); epsilon < epsilon' < 1."""
    varsigma: float = param(0.5, gt=0, le=1e3)
    """varsigma in (0, 1): the pose controller first rotates about a fixed axis while
    n . n* < -varsigma (seed 7.6d)."""
    varsigma_prime: float | None = param(None, gt=0, le=1e6)
    """varsigma' > 0: cloud access when C_i >= varsigma' (M_i + 1) (seed 7.19); default
    C* / 10 (the trigger then scales with the work asked per landmark)."""
    dt: float = param(0.1, unit="s", ge=1e-3, le=5)
    """Simulation step, s."""
    t_max: float = param(1800.0, unit="s", gt=0, le=86_400)
    """Simulated time limit, s; the run stops there, complete or not."""
    gain_p: float = param(1.0, gt=0, le=1e3)
    """Gain of the position gradient ascent (then saturated at v_max)."""
    gain_n: float = param(1.0, gt=0, le=1e3)
    """Gain of the orientation gradient ascent (then saturated at omega_max)."""
    pose_gain: float = param(1.0, unit="1/s", gt=0, le=1e3)
    """Gain of the pose controller: v = pose_gain (p* - p), 1/s (seed: 1)."""
    pose_timeout: float = param(60.0, unit="s", gt=0, le=86_400)
    """Give up a pose target after this long in pose mode without finishing it, s."""
    max_pose_attempts: int = param(3, ge=1, le=1000)
    """After this many pose timeouts on one landmark (its target pose is safe but no agent
    gets there, e.g. deep in a gap the roadmap cannot enter), the landmark counts as having
    no reachable pose: it is listed in ``unreachable_landmarks`` and agents stop trying it,
    so the mission ends instead of circling until ``t_max``."""
    return_home: bool = True
    """Finished agents fly back to their start and hold there."""
    home_tolerance: float = param(0.5, unit="m", gt=0, le=100)
    """Distance to home at which a returning agent counts as landed, m."""
    cull_margin: float = param(2.0, unit="m", ge=0, le=1000)
    """Landmarks within sensing radius + margin are kept per agent; the list is refreshed
    when the agent has moved more than the margin, m."""
    occlusion_refresh: float | None = param(None, unit="s", ge=0.01, le=3600)
    """Period of the line-of-sight refresh of occluding perception models, s; default: the
    model's own ``occlusion_refresh_s`` (camera) or 0.5 s."""
    barrier_width: float = param(1.0, unit="m", gt=0, le=100)
    """The collision barrier acts within this distance beyond the safety distances, m."""
    barrier_gain: float = param(1.0, ge=0, le=1e6)
    """Barrier strength in units of v_max (speed of the push at half the width is ~7x this)."""
    z_min: float | None = param(None, unit="m", ge=-1e4, le=1e4)
    """Lowest allowed altitude (ENU z), m; default: the structure's lowest point (its
    ground). Use a very negative value for structures floating in the air."""
    progress_interval: float = param(0.25, unit="s", ge=0.01, le=3600)
    """Simulated time between progress events, s (the API throttles what it stores; at
    this rate a live viewer gets >= 10 updates/s on large structures)."""
    history_interval: float = param(0.5, unit="s", ge=0.01, le=3600)
    """Simulated time between history samples (E_true, E_cloud, ...), s."""
    landmark_coverage_every: int = param(2, ge=1, le=1000)
    """Attach the per-landmark coverage to every k-th progress event (0: never)."""
    stall_timeout: float = param(5.0, unit="s", gt=0, le=86_400)
    """A goal-directed agent (pose, transit, homing) that has not got 0.25 m closer to the
    point it flies to for this long re-plans its way there (route, or another view of its
    target), s."""
    roadmap_spacing: float | None = param(None, unit="m", ge=0.1, le=1000)
    """Grid spacing of the transit roadmap, m; default max(clearance, structure diagonal / 40)."""

    def validate(self) -> None:
        check(self.C_star > 0, f"C_star: must be > 0, got {self.C_star}")
        check(0 < self.epsilon < 1, f"epsilon: must be in (0, 1), got {self.epsilon}")
        check(self.epsilon < self.epsilon_prime < 1,
              f"epsilon_prime: must be in (epsilon, 1) = ({self.epsilon}, 1), got {self.epsilon_prime}")
        check(0 < self.varsigma < 1, f"varsigma: must be in (0, 1), got {self.varsigma}")
        if self.varsigma_prime is not None:
            check(self.varsigma_prime > 0, f"varsigma_prime: must be > 0, got {self.varsigma_prime}")
        check(self.dt > 0, f"dt: must be > 0, got {self.dt}")
        check(self.t_max > self.dt, f"t_max: must be > dt, got {self.t_max}")
        if self.occlusion_refresh is not None:
            check(self.occlusion_refresh > 0, f"occlusion_refresh: must be > 0, got {self.occlusion_refresh}")
        for name in ("gain_p", "gain_n", "pose_gain", "pose_timeout", "home_tolerance", "stall_timeout",
                     "progress_interval", "history_interval"):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("cull_margin", "barrier_width", "barrier_gain"):
            check(getattr(self, name) >= 0, f"{name}: must be >= 0, got {getattr(self, name)}")
        check(self.landmark_coverage_every >= 0, "landmark_coverage_every: must be >= 0")
        check(self.max_pose_attempts >= 1, f"max_pose_attempts: must be >= 1, got {self.max_pose_attempts}")
        if self.roadmap_spacing is not None:
            check(self.roadmap_spacing > 0, f"roadmap_spacing: must be > 0, got {self.roadmap_spacing}")


@dataclass(frozen=True)
class AccessEvent:
    """One cloud access of one agent."""

    t: float
    agent: int
    reason: str
    """"threshold" (C_i >= varsigma'(M_i + 1)), "done" (estimated error reached 0) or
    "unreachable" (only landmarks no safe pose perceives seem left: a last sync)."""
    uploaded: float
    """Sum of the uploaded contributions."""
    remaining: float
    """The agent's estimated total error after the access."""

    def to_dict(self) -> dict:
        return {"t": self.t, "agent": self.agent, "reason": self.reason, "uploaded": self.uploaded,
                "remaining": self.remaining}


# ------------------------------------------------------------------------------ helpers


def _norm(v: np.ndarray) -> np.ndarray:
    """``(N,)`` Euclidean norms of ``v: (N, 3)``."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _saturate(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale the rows of ``v: (N, 3)`` down to norm <= ``limit`` (direction kept)."""
    nv2 = np.einsum("ij,ij->i", v, v)
    if not len(v) or nv2.max() <= limit * limit:   # the common case: nothing to scale
        return v
    nv = np.sqrt(nv2)
    scale = np.where(nv > limit, limit / np.maximum(nv, 1e-300), 1.0)
    return v * scale[:, None]


def _tangent(n: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Projection ``(I - n n^T) g`` of ``g: (N, 3)`` on the tangent planes at ``n: (N, 3)``."""
    return g - np.einsum("ij,ij->i", n, g)[:, None] * n


def _rotate(n: np.ndarray, ndot: np.ndarray, dt: float) -> np.ndarray:
    """Exact step on the sphere: rotate ``n`` towards the tangent ``ndot`` by |ndot| dt."""
    speed = _norm(ndot)
    moving = speed > 1e-12
    out = n.copy()
    if moving.any():
        u = ndot[moving] / speed[moving, None]
        ang = speed[moving] * dt
        out[moving] = n[moving] * np.cos(ang)[:, None] + u * np.sin(ang)[:, None]
    return out / _norm(out)[:, None]


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v: (N, 3)`` scaled to unit length."""
    return v / np.maximum(_norm(v), 1e-12)[:, None]


def _any_orthogonal(n: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to the unit vector ``n: (3,)``."""
    other = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    z = np.cross(n, other)
    return z / np.linalg.norm(z)


# The planned axes keep this far inside a gimbal limit below +90 / above -90 deg: a mission
# averages and interpolates axes (planner.mission: 0.5 s smoothing, chords between
# thinned waypoints), which lifts an axis that yaws along the upper edge of the band (the
# chord of a latitude circle bulges poleward); on the turbine at +30 deg that was 0.51 deg
# with a 0.5 deg margin (Litchi refused it), at most 0.14 deg with this one.
_PITCH_MARGIN_DEG = 1.0


def _pitch_band(vehicle: VehicleLimits) -> tuple[float, float] | None:
    """``(sin(min), sin(max))`` of the vehicle's gimbal pitch range (``_PITCH_MARGIN_DEG``
    inside each limit that is not straight down / up), or None when it spans the whole
    sphere (-90..+90 deg: no constraint on the camera axis)."""
    lo, hi = vehicle.gimbal_pitch_min_deg, vehicle.gimbal_pitch_max_deg
    if lo <= -90.0 and hi >= 90.0:
        return None
    lo = -90.0 if lo <= -90.0 else lo + _PITCH_MARGIN_DEG
    hi = 90.0 if hi >= 90.0 else hi - _PITCH_MARGIN_DEG
    if lo >= hi:   # a range narrower than the margins: its middle
        lo = hi = 0.5 * (vehicle.gimbal_pitch_min_deg + vehicle.gimbal_pitch_max_deg)
    return math.sin(math.radians(lo)), math.sin(math.radians(hi))


def _in_band(n: np.ndarray, band: tuple[float, float] | None, tol: float = 1e-9) -> np.ndarray:
    """``(K,)`` whether the unit axes ``n: (K, 3)`` have their pitch ``asin(n_z)`` in the band."""
    if band is None:
        return np.ones(len(n), dtype=bool)
    return (n[:, 2] >= band[0] - tol) & (n[:, 2] <= band[1] + tol)


def _clip_pitch(n: np.ndarray, band: tuple[float, float] | None, heading: np.ndarray | None = None) -> np.ndarray:
    """Nearest axes in the pitch band to the unit axes ``n: (K, 3)``: ``n_z`` clipped to
    the band, the horizontal part rescaled (same heading). Where ``n`` is (nearly)
    vertical, the heading of ``heading: (K, 3)`` is used (default +x)."""
    if band is None:
        return n
    z = np.clip(n[:, 2], band[0], band[1])
    out = n.copy()
    change = z != n[:, 2]
    if not change.any():
        return out
    h = n[change, :2]
    hn = np.linalg.norm(h, axis=1)
    flat = hn < 1e-9
    if flat.any():
        alt = np.tile([1.0, 0.0], (int(flat.sum()), 1)) if heading is None else heading[change][flat, :2]
        an = np.linalg.norm(alt, axis=1)
        alt = np.where(an[:, None] > 1e-9, alt / np.maximum(an, 1e-12)[:, None], [[1.0, 0.0]])
        h[flat], hn[flat] = alt, 1.0
    zc = z[change]
    out[change, :2] = h / hn[:, None] * np.sqrt(np.maximum(1.0 - zc * zc, 0.0))[:, None]
    out[change, 2] = zc
    return out


def _band_tangent(n: np.ndarray, ndot: np.ndarray, band: tuple[float, float] | None, tol: float = 1e-6) -> np.ndarray:
    """Remove from the turn rates ``ndot: (K, 3)`` (tangent at ``n: (K, 3)``) the pitch
    component that would take an axis on the edge of the band out of it (projection on
    the tangent cone: the ascent direction stays an ascent, ``g . P g >= 0``)."""
    if band is None or not len(n):
        return ndot
    up = np.array([0.0, 0.0, 1.0]) - n[:, 2:3] * n          # towards the zenith, tangent
    un = _norm(up)
    ok = un > 1e-9
    up = np.where(ok[:, None], up / np.maximum(un, 1e-12)[:, None], 0.0)
    c = np.einsum("ij,ij->i", ndot, up)
    out_ = ((n[:, 2] >= band[1] - tol) & (c > 0)) | ((n[:, 2] <= band[0] + tol) & (c < 0))
    if not out_.any():
        return ndot
    ndot = ndot.copy()
    ndot[out_] -= c[out_, None] * up[out_]
    return ndot


# Viewing directions tried around a landmark's normal for target poses (rings, nearest first).
_TILTS = np.radians([15.0, 30.0, 45.0, 60.0, 75.0])
_AZIMUTHS = np.arange(8) * np.pi / 4


def _ring_frame(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``u, w: (K, 3)`` completing each unit normal ``m: (K, 3)`` to an
    orthonormal frame."""
    u = _unit(np.cross(m, np.where(np.abs(m[:, 0:1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])))
    return u, np.cross(m, u)


def _tilted(m: np.ndarray, u: np.ndarray, w: np.ndarray, tilt: float, azim: np.ndarray) -> np.ndarray:
    """``(K, A, 3)`` unit directions ``cos(tilt) m + sin(tilt) (cos(a) u + sin(a) w)`` for
    every frame ``m, u, w: (K, 3)`` and azimuth ``a`` of ``azim: (A,)``."""
    return np.cos(tilt) * m[:, None, :] + np.sin(tilt) * (
        np.cos(azim)[None, :, None] * u[:, None, :] + np.sin(azim)[None, :, None] * w[:, None, :])


def _barrier_speed(excess: np.ndarray, width: float, gain: float, v_max: float) -> np.ndarray:
    """Push speed of the collision barrier at ``excess`` metres beyond the safety distance.

    The gradient of the seed's 6.32 barrier grows like 1/e^3 near the body; shifted to
    vanish at the edge of its band: ``gain v_max ((w/e)^3 - 1)`` for 0 < e < w.
    """
    if width <= 0:
        return np.zeros_like(excess)
    e = np.maximum(excess, 1e-3 * width)
    return np.where(excess < width, gain * v_max * ((width / e) ** 3 - 1.0), 0.0)


# ------------------------------------------------------------------------------ controllers


class InspectionTeam:
    """The hybrid controllers of a group of agents, stepped together (vectorised).

    ``q, m: (M, 3)`` landmarks; ``starts, dirs: (N, 3)`` initial positions and camera axes;
    ``model`` a perception model (planner.perception interface); ``surface`` an optional
    planner.geometry.surface.SurfaceQuery of the structure (clearance, routing); ``repository`` any
    :class:`planner.cloud.repository.CloudRepository` (default: a new in-memory one at C*);
    ``agent_ids`` the ids used at the repository (default 0..N-1); ``homes`` where finished
    agents return (default: the starts).

    A team of one agent with a networked repository is one agent of a distributed
    deployment: call :meth:`step` with ``others`` (positions of the other UAVs, as known)
    to keep separation from them.
    """

    def __init__(self, q, m, model, config: InspectionConfig, vehicle: VehicleLimits, *, starts, dirs,
                 surface=None, repository: CloudRepository | None = None, agent_ids=None, homes=None,
                 floor: float | None = None, roadmap=None, track_truth: bool = True):
        self.q = np.ascontiguousarray(q, dtype=np.float64)
        self.m = np.ascontiguousarray(m, dtype=np.float64)
        self.model = model
        self.config = config
        self.vehicle = vehicle
        self.surface = surface
        self.p = np.array(starts, dtype=np.float64).reshape(-1, 3)
        n = np.array(dirs, dtype=np.float64).reshape(-1, 3)
        self.band = _pitch_band(vehicle)
        """``(sin(min), sin(max))`` of the gimbal pitch range the camera axes keep (None: any)."""
        self.n = _clip_pitch(n / _norm(n)[:, None], self.band)
        N, M = len(self.p), len(self.q)
        if N < 1 or M < 1:
            raise ValueError(f"need at least one agent and one landmark, got N={N}, M={M}")
        if len(self.n) != N:
            raise ValueError(f"dirs: need {N} directions, got {len(self.n)}")
        self.N, self.M = N, M
        self.homes = self.p.copy() if homes is None else np.array(homes, dtype=np.float64).reshape(N, 3)
        self.agent_ids = list(range(N)) if agent_ids is None else [int(a) for a in agent_ids]
        self.repository = repository if repository is not None else InMemoryRepository(
            np.full(M, float(config.C_star)))
        if self.repository.n_landmarks != M:
            raise ValueError(f"repository holds {self.repository.n_landmarks} landmarks, expected {M}")
        self.floor = floor
        self.varsigma_prime = float(config.varsigma_prime if config.varsigma_prime is not None
                                    else 0.1 * config.C_star)
        """The access trigger's varsigma' in use (the config's, or C* / 10)."""
        self.t = 0.0
        dt = config.dt
        # Safety distances of the samples: segments between samples then keep the limits.
        self.buffer = vehicle.v_max * dt + 1e-6
        self.d_safe = vehicle.min_clearance + self.buffer if surface is not None else None
        self.sep_safe = vehicle.min_separation + self.buffer if vehicle.min_separation > 0 else 0.0

        # Discrete and estimation state.
        self.mode = np.full(N, GRADIENT, dtype=np.int64)
        self.e_hat = np.full((N, M), float(config.C_star))
        self.contrib = np.zeros((N, M))
        self.C = np.zeros(N)
        self.n_unfinished = np.full(N, M, dtype=np.int64)  # M_i
        self.rate = np.zeros(N)
        self.contributing = np.zeros(N, dtype=bool)
        self.contributed_total = np.zeros(N)               # sum over time of rate_i dt
        self.target = np.full(N, -1, dtype=np.int64)
        self.rotating = np.zeros(N, dtype=bool)
        self.rot_axis = np.zeros((N, 3))
        self.routes: list[np.ndarray | None] = [None] * N
        self.route_k = np.zeros(N, dtype=np.int64)
        self.homing = np.zeros(N, dtype=bool)
        self.stuck = np.zeros(N, dtype=bool)   # only landmarks no safe pose perceives are left
        self.gave_up = np.zeros(N, dtype=bool)
        self.pose_since = np.zeros(N)
        self.excluded: list[set[int]] = [set() for _ in range(N)]
        self.done_t = np.full(N, np.nan)     # when the agent knew the inspection was done
        self.landed_t = np.full(N, np.nan)   # when it reached home
        self.access_times: list[list[float]] = [[] for _ in range(N)]
        self.warnings: list[str] = []
        # True coverage (an observer of the simulation; agents never read it).
        self.gamma = np.zeros(M) if track_truth else None

        # Landmark culling and visibility caches.
        self._tree = cKDTree(self.q)
        self._view_radius = float(model.sensing_radius) + config.cull_margin
        self._cand: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * N
        self._cand_ref = np.full((N, 3), np.inf)
        self._occludes = bool(getattr(model, "occludes", False)) and hasattr(model, "visibility")
        self._vis_period = (config.occlusion_refresh if config.occlusion_refresh is not None
                            else float(getattr(getattr(model, "config", None), "occlusion_refresh_s", 0.5)))
        self._vis_t = np.full(N, -np.inf)
        self._visible_cand: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * N

        # Target poses of the pose mode: the model's optimal poses, made safe and visible
        # lazily (refine_targets) when a landmark is first considered as a target.
        p0, n0 = model.optimal_pose(self.q, self.m)
        self.p_star = np.array(p0, dtype=np.float64)
        self.n_star = np.array(n0, dtype=np.float64)
        self._standoff = _norm(self.p_star - self.q)
        self.star_value = np.full(M, np.nan)   # perception at the target pose; nan: not refined yet
        self.pose_failures = np.zeros(M, dtype=np.int64)  # pose timeouts per landmark
        self._star_tree = cKDTree(self.p_star)  # on the model's optimal poses (stable ordering)
        self._roadmap = roadmap
        self._d_lb = np.full(N, -np.inf)  # lower bound of each agent's surface distance
        self._heading = np.full((N, 3), np.nan)  # point a goal-directed agent flies to (nan: none)
        # Pose the pose mode flies to: its target's (p*, n*), or another view of the same
        # landmark when a UAV that stays there occupies p* (see _avoid_occupied_goal).
        self.goal_p = np.full((N, 3), np.nan)
        self.goal_n = np.full((N, 3), np.nan)
        self._retarget_t = np.full(N, -np.inf)
        self._others: np.ndarray | None = None   # the other UAVs of the current step
        # Progress watch of goal-directed agents: heading, best distance to it, since when.
        self._watch_goal = np.full((N, 3), np.nan)
        self._watch_best = np.full(N, np.inf)
        self._watch_since = np.zeros(N)
        self.replans = np.zeros(N, dtype=np.int64)
        """Times each agent re-planned because it made no progress."""
        self._project(np.ones(N, dtype=bool))

    # ------------------------------------------------------------------ public state

    @property
    def estimated_errors(self) -> np.ndarray:
        """``(N,)`` each agent's estimated total error."""
        return self.e_hat.sum(axis=1)

    def true_error(self) -> float:
        """Total true coverage error E (needs ``track_truth``)."""
        return float(np.maximum(self.config.C_star - self.gamma, 0.0).sum())

    def finished(self) -> np.ndarray:
        """``(M,) bool``: landmarks whose true coverage reached C*."""
        return self.gamma >= self.config.C_star * (1 - _DONE_RTOL)

    @property
    def all_landed(self) -> bool:
        return bool(np.all(self.mode == DONE))

    # ------------------------------------------------------------------ one step

    def step(self, others: np.ndarray | None = None) -> list[AccessEvent]:
        """Advance the team by ``config.dt``; returns the cloud accesses made at the end of
        the step. ``others: (K, 3)`` positions of UAVs outside this team to keep away from."""
        cfg = self.config
        dt = cfg.dt
        self._others = None if others is None or len(others) == 0 else np.asarray(others, dtype=np.float64)
        self._refresh_views()
        a, lm, per, dp, dn = self._evaluate()
        N = self.N
        rate = np.bincount(a, per, minlength=N)
        gp = np.stack([np.bincount(a, dp[:, k], minlength=N) for k in range(3)], axis=1)
        gn = np.stack([np.bincount(a, dn[:, k], minlength=N) for k in range(3)], axis=1)
        self.rate = rate
        self.contributing = rate > 0
        self._switch(rate)
        self.step_mode = self.mode.copy()
        v, ndot = self._controls(gp, gn)

        # Coverage over [t, t + dt] at the pose of time t (explicit Euler, as the controls).
        w = per * dt
        old = self.e_hat[a, lm]
        new = np.maximum(old - w, 0.0)
        self.e_hat[a, lm] = new
        self.contrib[a, lm] += w
        self.C += rate * dt
        self.contributed_total += rate * dt
        crossed = (old > 0) & (new <= 0)
        if crossed.any():
            self.n_unfinished -= np.bincount(a[crossed], minlength=N)
        if self.gamma is not None and len(lm):
            self.gamma += np.bincount(lm, w, minlength=self.M)

        self._move(v, ndot, others)
        self.t += dt
        self._watch_progress()
        return self._accesses()

    # ------------------------------------------------------------------ culling + perception

    def _refresh_views(self) -> None:
        active = self.mode != DONE
        active &= ~self.homing
        moved = _norm(self.p - self._cand_ref) > self.config.cull_margin
        need = np.flatnonzero(active & moved)
        if len(need):
            lists = self._tree.query_ball_point(self.p[need], r=self._view_radius)
            for i, idx in zip(need, lists):
                idx = np.asarray(idx, dtype=np.int64)
                self._cand[i] = idx[self.e_hat[i, idx] > 0]
            self._cand_ref[need] = self.p[need]
            self._vis_t[need] = -np.inf
        if self._occludes:
            stale = np.flatnonzero(active & (self.t - self._vis_t >= self._vis_period - 1e-9))
            reach = self.vehicle.v_max * self._vis_period
            for i in stale:
                cand = self._cand[i]
                cand = cand[self.e_hat[i, cand] > 0]
                # A camera sees a landmark only from the front of its tangent plane; skip
                # the rays of those the agent cannot get in front of before the next refresh.
                front = np.einsum("ij,ij->i", self.p[i] - self.q[cand], self.m[cand]) > -reach
                cand = cand[front]
                if len(cand):
                    vis = np.asarray(self.model.visibility(self.p[i:i + 1], self.q[cand]), dtype=bool).reshape(-1)
                    cand = cand[vis]
                self._visible_cand[i] = cand
                self._vis_t[i] = self.t

    def _pairs(self) -> list[np.ndarray]:
        """Per agent, the landmarks to evaluate: in range, visible, believed unfinished."""
        out = []
        for i in range(self.N):
            if self.mode[i] == DONE or self.homing[i]:
                out.append(np.zeros(0, dtype=np.int64))
                continue
            cand = self._visible_cand[i] if self._occludes else self._cand[i]
            out.append(cand[self.e_hat[i, cand] > 0])
        return out

    def _evaluate(self):
        """Perception of every (agent, landmark) pair that matters, flattened:
        ``agent (P,), landmark (P,), per (P,), dper_dp (P, 3), dper_dn (P, 3)``."""
        pairs = self._pairs()
        sizes = np.array([len(x) for x in pairs])
        P = int(sizes.sum())
        if P == 0:
            z = np.zeros(0)
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), z, np.zeros((0, 3)), np.zeros((0, 3))
        a = np.repeat(np.arange(self.N), sizes)
        lm = np.concatenate(pairs)
        union = np.flatnonzero(np.bincount(lm, minlength=self.M))   # sorted, no hashing
        # One dense (N, |U|) evaluation beats N small calls unless the agents look at
        # mostly different landmarks.
        # Occluding models: the pairs were already filtered by the cached line of sight.
        dense = self.N * len(union) <= 2 * P + 1500 * self.N
        kw = {"visible": np.ones((self.N, len(union)) if dense else (1, sizes.max()), dtype=bool)} \
            if self._occludes else {}
        if dense:
            per_u, dp_u, dn_u = self.model.evaluate(self.p, self.n, self.q[union], self.m[union], **kw)
            col = np.searchsorted(union, lm)
            return a, lm, per_u[a, col], dp_u[a, col], dn_u[a, col]
        per, dp, dn = [], [], []
        for i in np.flatnonzero(sizes):
            kw_i = {"visible": kw["visible"][:, :sizes[i]]} if kw else {}
            r = self.model.evaluate(self.p[i:i + 1], self.n[i:i + 1], self.q[pairs[i]], self.m[pairs[i]], **kw_i)
            per.append(r[0][0])
            dp.append(r[1][0])
            dn.append(r[2][0])
        return a, lm, np.concatenate(per), np.concatenate(dp), np.concatenate(dn)

    # ------------------------------------------------------------------ switching

    def _switch(self, rate: np.ndarray) -> None:
        cfg = self.config
        for i in range(self.N):
            mode = self.mode[i]
            if mode == DONE or self.homing[i]:
                continue
            if mode == GRADIENT:
                if rate[i] < cfg.epsilon and self.n_unfinished[i] > 0:
                    self._enter_pose(i)
            else:  # POSE or TRANSIT towards a landmark
                j = self.target[i]
                if self.e_hat[i, j] <= 0 or rate[i] >= cfg.epsilon_prime:
                    self._leave_pose(i)
                elif self.t - self.pose_since[i] > cfg.pose_timeout:
                    self.excluded[i].add(int(j))
                    self._count_pose_failure(int(j))
                    self._leave_pose(i)
                    if rate[i] < cfg.epsilon:
                        self._enter_pose(i)
                else:
                    self._avoid_occupied_goal(i)

    def _count_pose_failure(self, j: int) -> None:
        self.pose_failures[j] += 1
        if self.pose_failures[j] >= self.config.max_pose_attempts and self.star_value[j] > 0:
            self.star_value[j] = 0.0          # from now on: no reachable pose (see _enter_pose)
            self.warnings.append(f"t={self.t:.1f}: landmark {j}: its target pose was not reached in "
                                 f"{self.pose_failures[j]} attempts of {self.config.pose_timeout:g} s; "
                                 "treated as unreachable")

    def _leave_pose(self, i: int) -> None:
        self.mode[i] = GRADIENT
        self.target[i] = -1
        self.routes[i] = None
        self.rotating[i] = False

    def _choose_target(self, i: int) -> int:
        """Nearest target pose among the landmarks agent ``i`` thinks unfinished; landmarks
        no safe pose perceives are chosen only when nothing else is left."""
        open_ = self.e_hat[i] > 0
        if self.excluded[i]:
            ex = np.fromiter(self.excluded[i], dtype=np.int64)
            if open_.sum() > open_[ex].sum():        # skip them while something else is open
                open_[ex] = False
        k = min(64, self.M)
        _, idx = self._star_tree.query(self.p[i], k=k)
        near = np.atleast_1d(idx)
        order = near[open_[near]]
        if not len(order):
            cand = np.flatnonzero(open_)
            order = cand[np.argsort(_norm(self.p_star[cand] - self.p[i]), kind="stable")]
        for s in range(0, len(order), 8):
            batch = order[s:s + 8]
            self.refine_targets(batch)
            good = batch[self.star_value[batch] > 0]
            if len(good):
                return int(good[0])
            if s + 8 >= len(order) and len(order) < open_.sum():
                # Everything near is unreachable: look at every open landmark once.
                cand = np.flatnonzero(open_)
                self.refine_targets(cand)
                good = cand[self.star_value[cand] > 0]
                if len(good):
                    return int(good[np.argmin(_norm(self.p_star[good] - self.p[i]))])
        return int(order[0])

    def refine_targets(self, idx=None) -> None:
        """Make the target poses of landmarks ``idx`` (default: all) safe and visible (see
        :meth:`_target_poses`); each landmark is refined once."""
        idx = np.arange(self.M) if idx is None else np.asarray(idx, dtype=np.int64).reshape(-1)
        idx = idx[np.isnan(self.star_value[idx])]
        if not len(idx):
            return
        p, n, value = self._target_poses(idx)
        self.p_star[idx], self.n_star[idx], self.star_value[idx] = p, n, value
        bad = idx[value <= 0]
        if len(bad):
            self.warnings.append(f"t={self.t:.1f}: {len(bad)} landmarks have no safe pose that perceives them "
                                 f"(e.g. {bad[:5].tolist()}); the inspection cannot complete")

    def _enter_pose(self, i: int) -> None:
        j = self._choose_target(i)
        if self.star_value[j] <= 0:
            # Everything it still thinks open is out of reach: sync with the cloud at the
            # end of this step, then go home if that is still so.
            self.stuck[i] = True
        self.target[i] = j
        self.pose_since[i] = self.t
        self.goal_p[i], self.goal_n[i] = self.p_star[j], self.n_star[j]
        self._retarget_t[i] = -np.inf
        if not self._avoid_occupied_goal(i):
            self._aim(i)

    def _aim(self, i: int) -> None:
        """Start flying agent ``i`` to its goal pose: initial rotation if needed, route."""
        self.mode[i] = POSE
        n_star = self.goal_n[i]
        if self.n[i] @ n_star < -self.config.varsigma:
            # Initial rotation about a fixed axis orthogonal to n (seed 7.6b); the one in
            # the plane of n and n* is the shortest way round.
            z = np.cross(self.n[i], n_star)
            if self.band is not None and min(np.hypot(*self.n[i, :2]), np.hypot(*n_star[:2])) > 1e-6:
                # A rotation in the plane of n and n* may pass the zenith or nadir, out of
                # the gimbal's range; a yaw rotation keeps the pitch.
                z = np.array([0.0, 0.0, 1.0 if z[2] >= 0 else -1.0])
            nz = np.linalg.norm(z)
            self.rot_axis[i] = z / nz if nz > 1e-9 else _any_orthogonal(self.n[i])
            self.rotating[i] = True
        else:
            self.rotating[i] = False
        self._set_route(i, self.goal_p[i])

    def _yaw_aligned(self, i: int, n_goal: np.ndarray) -> bool:
        """Whether agent ``i``'s yaw-only initial rotation (pitch band active) has turned its
        heading to that of ``n_goal`` (to within one step): the rest is the ordinary
        controller's, whatever ``n . n*`` is then."""
        if self.band is None or self.rot_axis[i, 2] == 0:
            return False
        a, b = self.n[i, :2], n_goal[:2]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na < 1e-9 or nb < 1e-9:
            return True
        return bool(a @ b >= na * nb * math.cos(self.vehicle.omega_max * self.config.dt))

    def _obstacles(self, i: int) -> np.ndarray:
        """``(K, 3)`` positions of the UAVs other than agent ``i`` (team and others)."""
        pts = np.delete(self.p, i, axis=0)
        return pts if self._others is None else np.vstack([pts, self._others])

    def _avoid_occupied_goal(self, i: int) -> bool:
        """When another UAV sits where agent ``i``'s goal pose is (closer than the safety
        separation plus half the barrier band, where the barrier beats the pose
        controller), fly instead to the best view of the same landmark that is clear of
        every UAV (rings of tilted directions at the target's standoff). The goal changes
        at most every 2 s (UAVs passing by). Returns whether it changed."""
        if self.sep_safe <= 0 or self.t - self._retarget_t[i] < 2.0:
            return False
        obstacles = self._obstacles(i)
        if not len(obstacles):
            return False
        reach = self.sep_safe + 0.5 * self.config.barrier_width
        if _norm(obstacles - self.goal_p[i]).min() >= reach:
            return False
        self._retarget_t[i] = self.t
        j = int(self.target[i])
        q, m = self.q[j:j + 1], self.m[j:j + 1]
        u, w = _ring_frame(m)
        dirs = [m] + [_tilted(m, u, w, tilt, _AZIMUTHS)[0] for tilt in _TILTS]
        cand = self._safe_points(q + self._standoff[j] * np.vstack(dirs))
        cand_n = _unit(q - cand)
        clear = np.min(np.linalg.norm(cand[:, None, :] - obstacles[None, :, :], axis=2), axis=1) >= reach
        clear &= _in_band(cand_n, self.band)
        if not clear.any():
            return False
        value = np.where(clear, self._pair_value(cand, cand_n, np.repeat(q, len(cand), 0),
                                                 np.repeat(m, len(cand), 0)), 0.0)
        if value.max() <= 0:
            return False
        # Among the good views (within 10 % of the best), the nearest.
        good = np.flatnonzero(value >= 0.9 * value.max())
        k = good[np.argmin(_norm(cand[good] - self.p[i]))]
        self.goal_p[i], self.goal_n[i] = cand[k], cand_n[k]
        self._aim(i)
        return True

    def _set_route(self, i: int, goal: np.ndarray) -> None:
        """Direct flight if the segment is clear, else a roadmap path (transit)."""
        self.routes[i] = None
        self.route_k[i] = 0
        if self.surface is None or self._segment_clear(self.p[i], goal):
            return
        try:
            path = self.roadmap().path(self.p[i], goal)
        except ValueError as exc:  # RoadmapError: fly direct, the projection keeps it safe
            self.warnings.append(f"t={self.t:.1f} agent {self.agent_ids[i]}: {exc}")
            return
        if len(path) > 2:
            self.routes[i] = path[1:]
            if not self.homing[i]:
                self.mode[i] = TRANSIT

    def _segment_clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        d = self.surface.segment_min_distance(a[None], b[None], step=max(self.buffer, 0.05))[0]
        return bool(d >= self.vehicle.min_clearance)

    def roadmap(self):
        """The transit roadmap around the structure (built on first use)."""
        if self._roadmap is None:
            from planner.geometry.roadmap import Roadmap

            # Edges keep min_clearance (plus half the sample buffer); path ends sit at the
            # full sample safety distance, so their first legs can pass the check.
            self._roadmap = Roadmap.build(self.surface, clearance=self.vehicle.min_clearance + 0.5 * self.buffer,
                                          spacing=self.config.roadmap_spacing, floor=self.floor)
        return self._roadmap

    # ------------------------------------------------------------------ continuous controls

    def _controls(self, gp: np.ndarray, gn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg, veh = self.config, self.vehicle
        N = self.N
        v = np.zeros((N, 3))
        ndot = np.zeros((N, 3))
        grad = self.mode == GRADIENT
        self._heading[:] = np.nan
        if grad.any():
            v[grad] = _saturate(cfg.gain_p * gp[grad], veh.v_max)
            ndot[grad] = _saturate(cfg.gain_n * _tangent(self.n[grad], gn[grad]), veh.omega_max)
        for i in np.flatnonzero(~grad):
            if self.mode[i] == DONE:
                continue
            if self.homing[i]:
                goal, n_goal = self.homes[i], None
            else:
                goal, n_goal = self.goal_p[i], self.goal_n[i]
            route = self.routes[i]
            if route is not None:
                tol = max(1.5 * veh.v_max * cfg.dt, 1e-3)
                while self.route_k[i] < len(route) - 1 and np.linalg.norm(route[self.route_k[i]] - self.p[i]) < tol:
                    self.route_k[i] += 1
                w = route[self.route_k[i]]
                if self.route_k[i] == len(route) - 1:  # last leg: the ordinary controller
                    self.routes[i] = None
                    if not self.homing[i]:
                        self.mode[i] = POSE
                    v[i] = cfg.pose_gain * (goal - self.p[i])
                else:
                    d = w - self.p[i]
                    v[i] = veh.v_max * d / max(np.linalg.norm(d), 1e-12)
                    goal = w
            elif self.homing[i]:
                v[i] = veh.v_max * (goal - self.p[i]) / max(np.linalg.norm(goal - self.p[i]), 1e-12)
            else:
                v[i] = cfg.pose_gain * (goal - self.p[i])
            self._heading[i] = goal
            if n_goal is not None:
                if self.rotating[i] and (self.n[i] @ n_goal >= -cfg.varsigma or self._yaw_aligned(i, n_goal)):
                    self.rotating[i] = False
                if self.rotating[i]:
                    ndot[i] = veh.omega_max * np.cross(self.rot_axis[i], self.n[i])
                else:
                    ndot[i] = _tangent(self.n[i][None], n_goal[None])[0]
        moving = self.mode != GRADIENT
        v[moving] = _saturate(v[moving], veh.v_max)
        ndot[moving] = _saturate(ndot[moving], veh.omega_max)
        # The gimbal's pitch range: no turning out of it at its edge. Like the speed limit,
        # this can stop an ascent (the rate then stays flat; it never decreases by it).
        ndot = _band_tangent(self.n, ndot, self.band)
        return v, ndot

    def _watch_progress(self) -> None:
        """Re-plan for every goal-directed agent that has not got 0.25 m closer to the point
        it flies to (waypoint or goal) within ``stall_timeout``: whatever holds it (a UAV
        that does not give way, a route leg the safety shell cuts off), a fresh route from
        where it is, or another view of its target, gets it going again."""
        heading = self._heading
        active = np.isfinite(heading[:, 0]) & (self.mode != DONE)
        d = np.full(self.N, np.inf)
        d[active] = _norm(heading[active] - self.p[active])
        # Agents at their goal (pose mode holding its target) are not stalled.
        active &= d > max(0.5, 2 * self.vehicle.v_max * self.config.dt)
        same = np.all(heading == self._watch_goal, axis=1)
        reset = ~active | ~same | (d < self._watch_best - 0.25)
        self._watch_goal[reset] = heading[reset]
        self._watch_best[reset] = d[reset]
        self._watch_since[reset] = self.t
        for i in np.flatnonzero(active & (self.t - self._watch_since >= self.config.stall_timeout - 1e-9)):
            # Counted, not a warning: among busy neighbours it is part of normal flight.
            self.replans[i] += 1
            if self.homing[i]:
                self._set_route(i, self.homes[i])
            else:
                self._retarget_t[i] = -np.inf
                if not self._avoid_occupied_goal(i):
                    self._aim(i)
            self._watch_goal[i] = np.nan
            self._watch_since[i] = self.t

    # ------------------------------------------------------------------ motion + safety

    def _move(self, v: np.ndarray, ndot: np.ndarray, others: np.ndarray | None) -> None:
        cfg, veh = self.config, self.vehicle
        v = v + self._barriers(others, v)
        v = _saturate(v, veh.v_max)
        v[self.mode == DONE] = 0.0
        v = self._slide(v)
        step = v * cfg.dt
        p_old = self.p.copy()
        self.p = self.p + step
        self._d_lb -= _norm(step)
        self.n = self._turn(self.n, ndot, cfg.dt)
        self._project(np.ones(self.N, dtype=bool), others)
        self._limit_displacement(p_old)
        # Returning agents land when close to home.
        for i in np.flatnonzero(self.homing & (self.mode != DONE)):
            if np.linalg.norm(self.p[i] - self.homes[i]) <= max(cfg.home_tolerance, veh.v_max * cfg.dt):
                self.mode[i] = DONE
                self.landed_t[i] = self.t + cfg.dt

    def _turn(self, n: np.ndarray, ndot: np.ndarray, dt: float) -> np.ndarray:
        """Rotate the axes ``n: (N, 3)`` by ``ndot`` for ``dt``, then back into the gimbal's
        pitch band (a step that started inside the band can cross its edge by a sliver);
        where that moved an axis further than ``omega_max dt`` from ``n``, the longest
        shorter step that does not is found by bisection (a zero step keeps ``n``)."""
        out = _clip_pitch(_rotate(n, ndot, dt), self.band, heading=n)
        if self.band is None:
            return out
        limit = self.vehicle.omega_max * dt

        def angle(a, b):
            return np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0))

        far = np.flatnonzero(angle(n, out) > limit)
        if len(far):
            nf, df = n[far], ndot[far]
            lo, hi = np.zeros(len(far)), np.ones(len(far))
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                ok = angle(nf, _clip_pitch(_rotate(nf, df * mid[:, None], dt), self.band, heading=nf)) <= limit
                lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
            out[far] = _clip_pitch(_rotate(nf, df * lo[:, None], dt), self.band, heading=nf)
        return out

    def _slide(self, v: np.ndarray) -> np.ndarray:
        """Remove the part of ``v: (N, 3)`` that would take an agent inside the sample
        safety distance within this step (it slides along the safety shell instead of
        being pushed back by the projection). Removing a component never lengthens v."""
        if self.surface is None:
            return v
        dt = self.config.dt
        near = np.flatnonzero(self._d_lb < self.d_safe + self.vehicle.v_max * dt)
        if not len(near):
            return v
        d, c, _ = self.surface.closest(self.p[near])
        self._d_lb[near] = d
        u = (self.p[near] - c) / np.maximum(d, 1e-12)[:, None]
        vu = np.einsum("ij,ij->i", v[near], u)
        # Allowed approach speed: what keeps d >= d_safe to first order.
        allowed = -np.maximum(d - self.d_safe, 0.0) / dt
        cut = np.minimum(vu - allowed, 0.0)
        v = v.copy()
        v[near] -= cut[:, None] * u
        return v

    def _limit_displacement(self, p_old: np.ndarray) -> None:
        """Keep the speed limit after the safety projection: a projected step longer than
        ``v_max dt`` is shortened along itself; if the shortened point is not safe the agent
        holds its (safe) previous position for this step."""
        lim = self.vehicle.v_max * self.config.dt
        disp = self.p - p_old
        length = _norm(disp)
        over = np.flatnonzero(length > lim)
        if not len(over):
            return
        cand = p_old[over] + disp[over] * (lim / length[over])[:, None]
        for _ in range(3):
            # Shortened points may dip under the safety distance (curved surface): push
            # them out again and re-shorten, slightly more each time.
            ok = np.ones(len(over), dtype=bool)
            if self.floor is not None:
                ok &= cand[:, 2] >= self.floor - 1e-12
            if self.surface is not None:
                ok &= self.surface.distance(cand) >= self.d_safe
            if ok.all():
                break
            bad = ~ok
            cand[bad] = self._safe_points(cand[bad])
            step = cand[bad] - p_old[over][bad]
            cand[bad] = p_old[over][bad] + _saturate(step, lim * (1 - 1e-3))
        else:
            ok = np.ones(len(over), dtype=bool)
            if self.floor is not None:
                ok &= cand[:, 2] >= self.floor - 1e-12
            if self.surface is not None:
                ok &= self.surface.distance(cand) >= self.d_safe
        self.p[over] = np.where(ok[:, None], cand, p_old[over])   # last resort: hold this step
        self._d_lb[over] = -np.inf

    def _barriers(self, others: np.ndarray | None, v: np.ndarray) -> np.ndarray:
        """Barrier velocities ``(N, 3)`` near the structure and near other UAVs, for the
        commanded velocities ``v: (N, 3)``."""
        cfg, veh = self.config, self.vehicle
        push = np.zeros((self.N, 3))
        if self.surface is not None and cfg.barrier_width > 0:
            # Only the gradient flow needs it: pose targets and roadmap routes are safe by
            # construction (and the projection guards every sample), while a barrier there
            # would hold the agent off targets that sit at the safety distance.
            near = np.flatnonzero((self._d_lb < self.d_safe + cfg.barrier_width) & (self.mode == GRADIENT))
            if len(near):
                d, c, _ = self.surface.closest(self.p[near])
                self._d_lb[near] = d
                speed = _barrier_speed(d - self.d_safe, cfg.barrier_width, cfg.barrier_gain, veh.v_max)
                u = (self.p[near] - c) / np.maximum(d, 1e-12)[:, None]
                push[near] += speed[:, None] * u
        if self.sep_safe > 0 and cfg.barrier_width > 0:
            pts = self.p if others is None or len(others) == 0 else np.vstack([self.p, others])
            diff = self.p[:, None, :] - pts[None, :, :]
            dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
            dist[np.arange(self.N), np.arange(self.N)] = np.inf
            speed = _barrier_speed(dist - self.sep_safe, cfg.barrier_width, cfg.barrier_gain, veh.v_max)
            speed[~np.isfinite(dist)] = 0.0
            push += np.einsum("ij,ijk->ik", speed / np.maximum(dist, 1e-12), diff)
            push += self._detour(diff, dist, speed, v)
        return push

    def _detour(self, diff: np.ndarray, dist: np.ndarray, speed: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Sideways barrier term ``(N, 3)`` that takes a goal-directed agent (pose, transit,
        homing) around a UAV standing between it and the point it flies to.

        ``diff: (N, K, 3)`` offsets from the K UAVs, ``dist, speed: (N, K)`` their distances
        and radial barrier speeds, ``v: (N, 3)`` the commanded velocities. The radial push
        alone grows without bound, so flying straight at a UAV that does not move (a
        finished one hovering, a slow one in a distributed run) ends in a dead stop where
        the push equals v_max (a saddle, but an exact one on the line). The term is as
        strong as the radial push, along the part of ``v`` across the line to the other
        UAV, or to the agent's left (about +z) when it flies straight at it; head-on pairs
        thus pass each other on opposite sides. Gradient-mode agents get none (their flow
        is the seed's ascent)."""
        out = np.zeros((self.N, 3))
        goal = self._heading
        rows = np.flatnonzero(np.isfinite(goal[:, 0]) & (speed > 0).any(axis=1))
        for i in rows:
            u = diff[i] / np.maximum(dist[i], 1e-12)[:, None]          # (K, 3) away from them
            to_goal = goal[i] - self.p[i]
            # Only UAVs the agent approaches and that stand before its goal.
            ahead = (speed[i] > 0) & (u @ v[i] < 0) & (-(u @ to_goal) > dist[i])
            if not ahead.any():
                continue
            uk = u[ahead]
            side = v[i][None, :] - (uk @ v[i])[:, None] * uk             # part of v across the line
            head_on = _norm(side) < 0.05 * max(np.linalg.norm(v[i]), 1e-12)
            if head_on.any():
                left = np.cross(uk[head_on], np.array([0.0, 0.0, 1.0]))   # agent's left, about +z
                vertical = _norm(left) < 1e-6
                if vertical.any():
                    left[vertical] = _any_orthogonal(uk[head_on][vertical][0])
                side[head_on] = left
            out[i] = np.einsum("k,kj->j", speed[i, ahead], _unit(side))
        return out

    def _target_poses(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose-mode targets ``p*, n*: (K, 3)`` of landmarks ``idx: (K,)`` and their
        perception ``(K,)``.

        Start from the model's optimal pose (seed P3: perception 1). Where the safety
        distance or the floor moves it, the camera is re-aimed at the landmark. Where the
        result perceives the landmark poorly (the pose is hidden behind another part of
        the structure, or pushed too far), poses on a cone of tilted viewing directions at
        the same standoff are tried and the best safe one is kept, so that every landmark
        the vehicles can see at all has a reachable target (Theorem 7.2 needs one).
        """
        q, m = self.q[idx], self.m[idx]
        p0, n0 = self.model.optimal_pose(q, m)
        p0 = np.asarray(p0, dtype=np.float64)
        n0 = np.asarray(n0, dtype=np.float64)
        standoff = self._standoff[idx]
        p_star = self._safe_points(p0)
        moved = _norm(p_star - p0) > 1e-9
        n_star = n0.copy()
        if moved.any():
            n_star[moved] = _unit(q[moved] - p_star[moved])
        value = np.where(_in_band(n_star, self.band), self._pair_value(p_star, n_star, q, m), 0.0)

        def keep_best(rows: np.ndarray, dirs: np.ndarray) -> None:
            """Try the viewing directions ``dirs: (len(rows) * K, 3)`` (from the landmark,
            K per row of ``rows``) at each landmark's standoff; keep the best safe one in
            the pitch band where it beats the current pose."""
            K = len(dirs) // len(rows)
            qq = np.repeat(q[rows], K, axis=0)
            cand = self._safe_points(qq + np.repeat(standoff[rows], K)[:, None] * dirs)
            cand_n = _unit(qq - cand)
            val = np.where(_in_band(cand_n, self.band),
                           self._pair_value(cand, cand_n, qq, np.repeat(m[rows], K, axis=0)), 0.0)
            val = val.reshape(len(rows), K)
            best = np.argmax(val, axis=1)
            better = val[np.arange(len(rows)), best] > value[rows]
            pick = rows[better]
            flat = np.flatnonzero(better) * K + best[better]
            p_star[pick], n_star[pick], value[pick] = cand[flat], cand_n[flat], val[better, best[better]]

        if self.band is not None:
            # Optimal axes out of the gimbal's range: the nearest pitch within it, at the
            # same standoff, for headings around the optimal one (a landmark facing down
            # is seen from beside it, looking up at the band's edge).
            out_ = np.flatnonzero(~_in_band(n0, self.band))
            if len(out_):
                # Pitches a sliver (the safety push may re-aim the camera a little), 10 and
                # 20 deg inside the edge; 24 headings from the optimal one's.
                lo, hi = np.arcsin(self.band[0]), np.arcsin(self.band[1])
                inward = np.where(n0[out_, 2] > self.band[1], -1.0, 1.0)
                edge = np.where(inward < 0, hi, lo)
                pitch = np.clip(edge[:, None] + inward[:, None] * np.radians([0.6, 10.0, 20.0])[None, :], lo, hi)
                az0 = np.arctan2(n0[out_, 1], n0[out_, 0])
                az = az0[:, None, None] + (np.arange(24) * np.pi / 12)[None, None, :]
                pitch, az = (np.broadcast_to(x, (len(out_), 3, 24)).ravel() for x in (pitch[:, :, None], az))
                keep_best(out_, -np.column_stack([np.cos(pitch) * np.cos(az), np.cos(pitch) * np.sin(az),
                                                  np.sin(pitch)]))
        # Rings of tilted directions m' = cos(t) m + sin(t) (cos(a) u + sin(a) w), nearest
        # ring first, each only for the landmarks still poorly seen.
        u_all, w_all = _ring_frame(m)
        for tilt in _TILTS:
            poor = np.flatnonzero(value < 0.9)
            if not len(poor):
                break
            keep_best(poor, _tilted(m[poor], u_all[poor], w_all[poor], tilt, _AZIMUTHS).reshape(-1, 3))
        return p_star, n_star, value

    def _pair_value(self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, chunk: int = 128) -> np.ndarray:
        """Perception of aligned pairs ``(p[k], n[k]) -> (q[k], m[k])``, ``(K,)``, with
        line of sight for occluding models (one batch of rays)."""
        visible = None
        if self._occludes_model():
            visible = np.asarray(self.surface.visible(p, q, target_margin=getattr(
                getattr(self.model, "config", None), "occlusion_margin_m", 1e-3)), dtype=bool)
        out = np.empty(len(p))
        for s in range(0, len(p), chunk):
            e = min(s + chunk, len(p))
            kw = {} if visible is None else {"visible": np.diag(visible[s:e])}
            out[s:e] = np.diagonal(self.model.value(p[s:e], n[s:e], q[s:e], m[s:e], **kw))
        return out

    def _occludes_model(self) -> bool:
        return bool(getattr(self.model, "occludes", False)) and self.surface is not None

    def _safe_points(self, pts: np.ndarray) -> np.ndarray:
        """Push points ``(K, 3)`` out to the sample safety distance and above the floor."""
        pts = pts.copy()
        if self.floor is not None:
            pts[:, 2] = np.maximum(pts[:, 2], self.floor)
        if self.surface is None:
            return pts
        for _ in range(4):
            d, c, normal = self.surface.closest(pts)
            bad = d < self.d_safe
            if not bad.any():
                break
            u = pts[bad] - c[bad]
            nu = _norm(u)
            u = np.where(nu[:, None] > 1e-9, u / np.maximum(nu, 1e-12)[:, None], normal[bad])
            pts[bad] = c[bad] + u * (self.d_safe * (1 + 1e-6))
            if self.floor is not None:
                pts[:, 2] = np.maximum(pts[:, 2], self.floor)
        return pts

    def _project(self, which: np.ndarray, others: np.ndarray | None = None) -> None:
        """Safety projection: clearance from the surface, floor, separation."""
        for _ in range(3):
            changed = False
            if self.floor is not None:
                low = self.p[:, 2] < self.floor
                if low.any():
                    self.p[low, 2] = self.floor
                    changed = True
            if self.surface is not None:
                check_ = np.flatnonzero(which & (self._d_lb < self.d_safe))
                if len(check_):
                    d, c, normal = self.surface.closest(self.p[check_])
                    self._d_lb[check_] = d
                    bad = d < self.d_safe
                    if bad.any():
                        idx = check_[bad]
                        u = self.p[idx] - c[bad]
                        nu = _norm(u)
                        u = np.where(nu[:, None] > 1e-9, u / np.maximum(nu, 1e-12)[:, None], normal[bad])
                        self.p[idx] = c[bad] + u * (self.d_safe * (1 + 1e-6))
                        self._d_lb[idx] = -np.inf  # re-check: another part may now be nearer
                        changed = True
            if self.sep_safe > 0 and self.N + (0 if others is None else len(others)) > 1:
                changed |= self._separate(others)
            if not changed:
                break

    def _separate(self, others: np.ndarray | None) -> bool:
        """Move pairs closer than the safety separation apart (half each; all of it when
        the other UAV is outside the team)."""
        n_in = self.N
        pts = self.p if others is None or len(others) == 0 else np.vstack([self.p, others])
        diff = self.p[:, None, :] - pts[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        dist[np.arange(n_in), np.arange(n_in)] = np.inf
        deficit = np.where(dist < self.sep_safe, self.sep_safe * (1 + 1e-6) - dist, 0.0)
        if not deficit.any():
            return False
        share = np.ones_like(dist)
        share[:, :n_in] = 0.5
        share[:, :n_in][self.mode == DONE, :] = 0.0                 # landed agents do not move ...
        share[:, :n_in][:, self.mode == DONE] = 1.0                 # ... the other one moves all the way
        share[np.ix_(self.mode == DONE, self.mode == DONE)] = 0.5
        safe_dist = np.maximum(dist, 1e-9)
        u = diff / safe_dist[:, :, None]
        coincident = dist < 1e-9
        if coincident.any():
            u[coincident] = np.array([1.0, 0, 0])
        moved = np.einsum("ij,ijk->ik", deficit * share, u)
        self.p = self.p + moved
        self._d_lb -= _norm(moved)
        return True

    # ------------------------------------------------------------------ cloud

    def _accesses(self) -> list[AccessEvent]:
        cfg = self.config
        events = []
        trig_done = self.n_unfinished == 0
        trig_threshold = self.C >= self.varsigma_prime * (self.n_unfinished + 1)
        candidates = np.flatnonzero((trig_done | trig_threshold | self.stuck) & ~self.homing & (self.mode != DONE))
        for i in candidates:  # serialised, in agent order
            reason = "done" if trig_done[i] else "threshold" if trig_threshold[i] else "unreachable"
            uploaded = float(self.contrib[i].sum())
            est = self.repository.access(self.agent_ids[i], self.contrib[i], self.t)
            self.e_hat[i] = est
            self.contrib[i] = 0.0
            self.C[i] = 0.0
            self.n_unfinished[i] = int(np.count_nonzero(est > 0))
            self.excluded[i].clear()
            self._cand[i] = self._cand[i][est[self._cand[i]] > 0]
            self._vis_t[i] = -np.inf
            self.access_times[i].append(self.t)
            events.append(AccessEvent(t=self.t, agent=self.agent_ids[i], reason=reason, uploaded=uploaded,
                                      remaining=float(est.sum())))
            if self.n_unfinished[i] == 0:
                self._finish(i)
            elif self.stuck[i] and self._only_unreachable_left(i):
                self.gave_up[i] = True
                self.warnings.append(f"t={self.t:.1f} agent {self.agent_ids[i]}: the {self.n_unfinished[i]} landmarks "
                                     "left have no safe pose that perceives them; giving up, flying home")
                self._finish(i, complete=False)
            elif self.mode[i] in (POSE, TRANSIT) and self.e_hat[i, self.target[i]] <= 0:
                self._leave_pose(i)
            self.stuck[i] = False
        return events

    def _only_unreachable_left(self, i: int) -> bool:
        open_ = np.flatnonzero(self.e_hat[i] > 0)
        self.refine_targets(open_)
        return bool(np.all(self.star_value[open_] <= 0))

    def _finish(self, i: int, complete: bool = True) -> None:
        """Agent ``i`` knows the inspection is complete (or that what is left is out of
        reach, ``complete=False``): go home (or hover)."""
        if complete:
            self.done_t[i] = self.t
        self.target[i] = -1
        self.rotating[i] = False
        self.routes[i] = None
        if self.config.return_home and np.linalg.norm(self.p[i] - self.homes[i]) > self.config.home_tolerance:
            self.homing[i] = True
            self.mode[i] = TRANSIT
            self._set_route(i, self.homes[i])
        else:
            self.mode[i] = DONE
            self.landed_t[i] = self.t


# ------------------------------------------------------------------------------ simulation


@dataclass
class InspectionRun:
    """Everything :func:`simulate` records. Samples are per step ``k`` (``T`` samples)."""

    t: np.ndarray
    """``(T,)`` sample times, s."""
    p: np.ndarray
    """``(T, N, 3)`` positions."""
    n: np.ndarray
    """``(T, N, 3)`` camera axes."""
    mode: np.ndarray
    """``(T, N)`` mode codes (indices into planner.scenario.MODE_NAMES)."""
    contributing: np.ndarray
    """``(T, N) bool``: the agent adds coverage to a landmark it thinks unfinished."""
    rate: np.ndarray
    """``(T, N)`` perception rate of the agent over the landmarks it thinks unfinished
    (the rate that drove the step starting at that sample)."""
    events: list[AccessEvent]
    history: dict
    """``t``, ``E_true``, ``E_cloud``, ``coverage_fraction``, ``E_agents`` (per agent),
    ``coverage_per_agent`` (cumulated contribution of each agent)."""
    team: InspectionTeam
    completed: bool
    t_complete: float | None
    """When the repository's estimated total error reached 0, s."""
    t_true_complete: float | None
    """When the true total error reached 0, s."""
    stopped: bool = False
    """True when ``should_stop`` ended the run early."""
    extra: dict = field(default_factory=dict)


def _agents_payload(team: InspectionTeam) -> list[dict]:
    return [{"id": team.agent_ids[i], "mode": MODE_NAMES[int(team.mode[i])], "p": team.p[i].tolist(),
             "n": team.n[i].tolist()} for i in range(team.N)]


def simulate(q, m, starts, dirs, model, config: InspectionConfig, vehicle: VehicleLimits | None = None,
             surface=None, *, repository: CloudRepository | None = None, homes=None, floor: float | None = None,
             roadmap=None, progress: Callable[[dict], None] | None = None,
             should_stop: Callable[[], bool] | None = None) -> InspectionRun:
    """Run the chapter 7 controllers of ``N`` agents until every agent is done (and home)
    or ``config.t_max``.

    ``q, m: (M, 3)`` landmarks, ``starts, dirs: (N, 3)``; see :class:`InspectionTeam` for
    the other arguments. ``progress`` receives the planner.plan event payload every
    ``config.progress_interval`` simulated seconds and at the end.
    """
    vehicle = vehicle if vehicle is not None else VehicleLimits(min_clearance=0.0, min_separation=0.0)
    team = InspectionTeam(q, m, model, config, vehicle, starts=starts, dirs=dirs, surface=surface,
                          repository=repository, homes=homes, floor=floor, roadmap=roadmap)
    dt = config.dt
    n_max = int(math.ceil(config.t_max / dt))
    hist_every = max(1, int(round(config.history_interval / dt)))
    prog_every = max(1, int(round(config.progress_interval / dt)))
    ts, ps, ns, modes, contributing, rates = [], [], [], [], [], []
    hist = {"t": [], "E_true": [], "E_cloud": [], "coverage_fraction": [], "E_agents": [], "coverage_per_agent": []}
    events: list[AccessEvent] = []
    pending: list[AccessEvent] = []
    t_complete = t_true_complete = None
    n_progress = 0
    stopped = False

    def record_history():
        e_cloud = float(team.repository.estimates().sum())
        hist["t"].append(team.t)
        hist["E_true"].append(team.true_error())
        hist["E_cloud"].append(e_cloud)
        hist["coverage_fraction"].append(float(team.finished().mean()))
        hist["E_agents"].append(team.estimated_errors.tolist())
        hist["coverage_per_agent"].append(team.contributed_total.tolist())

    def emit():
        nonlocal n_progress, pending
        if progress is None:
            return
        payload = {"t": team.t, "coverage_fraction": float(team.finished().mean()), "E_true": team.true_error(),
                   "E_cloud": float(team.repository.estimates().sum()), "agents": _agents_payload(team),
                   "cloud_accesses": [{"t": e.t, "agent": e.agent, "reason": e.reason} for e in pending]}
        every = config.landmark_coverage_every
        if every and n_progress % every == 0:
            payload["landmark_coverage"] = np.minimum(team.gamma / config.C_star, 1.0).astype(np.float32).tolist()
        progress(payload)
        pending = []
        n_progress += 1

    record_history()
    for k in range(n_max):
        if should_stop is not None and should_stop():
            stopped = True
            break
        ts.append(team.t)
        ps.append(team.p.copy())
        ns.append(team.n.copy())
        new = team.step()
        # The mode / rate that drove step k, recorded with its starting sample.
        modes.append(team.step_mode)
        contributing.append(team.contributing.copy())
        rates.append(team.rate.copy())
        events.extend(new)
        pending.extend(new)
        if t_true_complete is None and team.finished().all():
            t_true_complete = team.t
        if t_complete is None and new and not team.repository.estimates().any():
            t_complete = team.t
        if (k + 1) % hist_every == 0 or new:
            record_history()
        if (k + 1) % prog_every == 0:
            emit()
        if team.all_landed:
            break
    # Final sample.
    ts.append(team.t)
    ps.append(team.p.copy())
    ns.append(team.n.copy())
    modes.append(team.mode.copy())
    contributing.append(np.zeros(team.N, dtype=bool))
    rates.append(np.zeros(team.N))
    if not hist["t"] or hist["t"][-1] != team.t:
        record_history()
    emit()
    completed = t_complete is not None
    return InspectionRun(t=np.asarray(ts), p=np.asarray(ps), n=np.asarray(ns), mode=np.asarray(modes),
                         contributing=np.asarray(contributing), rate=np.asarray(rates), events=events,
                         history=hist, team=team, completed=completed, t_complete=t_complete,
                         t_true_complete=t_true_complete, stopped=stopped,
                         extra={"warnings": list(team.warnings)})


# ------------------------------------------------------------------------------ metrics


def min_pairwise_distance(p: np.ndarray) -> float:
    """Smallest distance between two agents over straight segments between samples.

    ``p: (T, N, 3)``; the relative position of each pair is linear along a step, so the
    minimum over the step is found in closed form.
    """
    T, N, _ = p.shape
    if N < 2:
        return math.inf
    ii, jj = np.triu_indices(N, 1)
    rel = p[:, ii, :] - p[:, jj, :]                        # (T, P, 3)
    if T < 2:
        return float(_norm(rel.reshape(-1, 3)).min())
    r0, r1 = rel[:-1], rel[1:]
    d = r1 - r0
    dd = np.einsum("tpk,tpk->tp", d, d)
    s = np.clip(-np.einsum("tpk,tpk->tp", r0, d) / np.maximum(dd, 1e-300), 0.0, 1.0)
    closest = r0 + s[..., None] * d
    return float(np.sqrt(np.einsum("tpk,tpk->tp", closest, closest)).min())


def trajectory_clearance(surface, p: np.ndarray, *, step: float = 0.25) -> float:
    """Minimum distance to ``surface`` over the polyline ``p: (T, 3)`` (samples and segments)."""
    if surface is None or len(p) == 0:
        return math.inf
    if len(p) == 1:
        return float(surface.distance(p)[0])
    # Skip zero-length segments (hovering) -- their samples are checked by the others.
    a, b = p[:-1], p[1:]
    moving = _norm(b - a) > 1e-9
    vals = [surface.distance(p).min()]
    if moving.any():
        vals.append(surface.segment_min_distance(a[moving], b[moving], step=step).min())
    return float(min(vals))


# ------------------------------------------------------------------------------ planner entry


def plan(problem, *, progress=None, should_stop=None, repository: CloudRepository | None = None) -> PlanResult:
    """Run the inspection planner on a :class:`planner.plan.PlanningProblem`."""
    from planner.perception import make_perception

    t0 = time.perf_counter()
    scenario = problem.scenario
    config = config_from_dict(InspectionConfig, scenario.section("inspection"), "inspection")
    vehicle = scenario.vehicle
    model = make_perception(scenario.perception, surface=problem.surface, default_model=DEFAULT_PERCEPTION)
    floor = problem.scenario.safe_floor(problem.structure, config.z_min)  # declared ground + vehicle.min_agl
    q, m = problem.q, problem.m
    if repository is None:
        repository = InMemoryRepository(np.full(len(q), config.C_star))
    run = simulate(q, m, problem.starts, problem.start_directions, model, config, vehicle, problem.surface,
                   repository=repository, floor=floor, progress=progress, should_stop=should_stop)
    return run_to_result(run, surface=problem.surface, wall_time=time.perf_counter() - t0)


def run_to_result(run: InspectionRun, *, surface=None, wall_time: float = 0.0) -> PlanResult:
    """Summarise an :class:`InspectionRun` as a :class:`PlanResult` (DESIGN §8 fields)."""
    team = run.team
    cfg = team.config
    trajectories = []
    agents = []
    min_intervals = []
    for i in range(team.N):
        traj = AgentTrajectory(t=run.t.copy(), p=run.p[:, i].copy(), n=run.n[:, i].copy(),
                               mode=run.mode[:, i].astype(np.int64), contributing=run.contributing[:, i].copy())
        trajectories.append(traj)
        times = np.asarray(team.access_times[i])
        interval = float(np.diff(times).min()) if len(times) > 1 else None
        if interval is not None:
            min_intervals.append(interval)
        landed = team.landed_t[i]
        flight = float(landed) if np.isfinite(landed) else float(run.t[-1])
        clearance = trajectory_clearance(surface, traj.p)
        agents.append({
            "id": team.agent_ids[i],
            "cloud_accesses": len(times),
            "path_length_m": traj.path_length,
            "flight_time_s": flight,
            "min_clearance_m": None if not math.isfinite(clearance) else clearance,
            "min_access_interval_s": interval,
            "t_done": None if not np.isfinite(team.done_t[i]) else float(team.done_t[i]),
            "final_mode": MODE_NAMES[int(team.mode[i])],
            "estimated_error_final": float(team.e_hat[i].sum()),
            "gave_up": bool(team.gave_up[i]),
            "replans": int(team.replans[i]),
        })
    sep = min_pairwise_distance(run.p)
    finished = team.finished()
    extra = {
        "cloud_access_events": [e.to_dict() for e in run.events],
        "min_access_interval_s": min(min_intervals) if min_intervals else None,
        "t_true_complete": run.t_true_complete,
        "t_all_landed": float(np.nanmax(team.landed_t)) if np.all(np.isfinite(team.landed_t)) else None,
        "E_true_final": team.true_error(),
        "E_cloud_final": float(team.repository.estimates().sum()),
        "landmark_final_coverage": np.round(team.gamma / cfg.C_star, 4).tolist(),
        "stopped": run.stopped,
        # Not covered, and no agent has a pose that reaches them.
        "unreachable_landmarks": np.flatnonzero((team.star_value <= 0) & ~finished).tolist(),
    }
    if run.extra.get("warnings"):
        extra["warnings"] = run.extra["warnings"][:50]
    return PlanResult(
        planner="inspection", completed=run.completed and not run.stopped, t_complete=run.t_complete,
        n_landmarks=team.M, coverage_fraction=float(finished.mean()), wall_time_s=wall_time, agents=agents,
        min_separation_m=None if not math.isfinite(sep) else sep, history=run.history,
        trajectories=trajectories, extra=extra)
