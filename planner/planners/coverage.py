"""Event-triggered anisotropic coverage with landmark handover (thesis chapter 6).

Every UAV ``i`` owns a set ``L_i`` of landmarks (the sets partition all landmarks) and
climbs the gradient of its own share of the coverage (eq. 6.16)::

    Gamma_i = sum_{j in L_i} f(p_i, n_i; q_j, m_j) + sum_{b in B_i} phi(p_i, b)     (6.33)
    Gamma   = sum_i Gamma_i + sum_{i<k} phi(p_i, p_k)                             (6.36)

    v_i   = s_i dGamma/dp_i                     (6.16a, 6.37)
    ndot_i = s'_i (I - n_i n_i^T) dGamma/dn_i   (6.16b; omega_i = n_i x dGamma/dn_i)

where ``s_i, s'_i > 0`` are per-agent gains (optionally divided by ``|L_i|``, see
:class:`CoverageConfig`) and the result is saturated at the vehicle's speed and turn-rate
limits -- a positive rescaling of an ascent direction, so ``Gamma`` stays nondecreasing
along the flow. ``phi(p, b) = 1/rho^2 - 1/|p - b|^2`` inside the radius ``rho`` (6.32),
made C^1 by default (see :func:`barrier`), is the collision barrier; its bodies are the
landmarks themselves (as in the seed's cylinder simulation), the structure's surface
inflated by ``vehicle.min_clearance`` (through :class:`planner.geometry.surface.SurfaceQuery`)
and the other UAVs inflated by ``vehicle.min_separation``. A safety projection keeps every
step out of the inflated zones even when the explicit step would overshoot.

At a communication instant agent ``i`` hands every landmark it owns that the recipient
``k`` perceives strictly better over to ``k`` (6.20), so ``Gamma`` never decreases (lemma
6.2). Agent ``i`` initiates when at least ``eps_t`` has passed since its previous
initiation and it has nearly stopped, ``|v_i| < eps_v`` and ``|omega_i| < eps_omega``
(6.23-6.24); recipients cycle through the other agents. The run converges to a generalized
Voronoi tessellation (definition 6.1); :func:`voronoi_residuals` measures the distance.

The final poses are surveillance stations: :func:`plan` turns each UAV's simulated path
into a mission (fly to the station, hold, fly back along the same collision-free path).

Perception is ``footprint6`` (eq. 6.10) by default; any model of :mod:`planner.perception`
(e.g. the real ``camera``) can replace it. Models with a bounded support are culled with a
KD-tree refreshed with a motion margin; occluding models get a visibility matrix refreshed
at a coarser rate than the control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from planner.schema import param, section
from planner._jit import compiled
from planner.scenario import (
    MODE_NAMES,
    AgentTrajectory,
    PlanResult,
    ScenarioError,
    VehicleLimits,
    check,
    config_from_dict,
)

__all__ = [
    "CoverageConfig",
    "CoverageObjective",
    "CoverageRun",
    "VoronoiResiduals",
    "barrier",
    "handover",
    "voronoi_residuals",
    "simulate",
    "plan",
]

MODE_TRANSIT = MODE_NAMES.index("transit")
MODE_HOLD = MODE_NAMES.index("hold")

# Cap on the number of control steps of one run (t_final / dt), protecting the machine.
MAX_STEPS = 2_000_000


@section
class CoverageConfig:
    """Parameters of the coverage planner (scenario section ``"coverage"``)."""

    t_final: float = param(100.0, unit="s", gt=0, le=86_400)
    """Simulated duration, s (the run may stop earlier, see ``stop_when_converged``)."""
    dt: float = param(0.02, unit="s", ge=1e-4, le=1.0)
    """Control / integration step, s (explicit Euler in position, exact rotation of the
    camera axis)."""
    gain_position: float = param(1.0, unit="1/s", gt=0, le=1e3)
    """Gain of the position gradient climb (6.16a), 1/s per unit gradient."""
    gain_orientation: float = param(1.0, unit="1/s", gt=0, le=1e3)
    """Gain of the orientation gradient climb (6.16b)."""
    normalise_gain: bool = True
    """Divide both gains of agent i by the number of its landmarks it perceives (f != 0;
    |L_i| for footprint6, at least 1): the agent climbs its MEAN footprint. A positive
    per-agent rescaling keeps every property of the seed's flow (Gamma nondecreasing, same
    equilibria) while keeping the step well conditioned whatever the number of landmarks an
    agent owns."""
    eps_t: float = param(1.0, unit="s", gt=0, le=3600)
    """Minimum time between two communications initiated by the same agent, s (6.23)."""
    eps_v: float = param(0.05, unit="m/s", gt=0, le=100)
    """An agent may initiate a communication only when its speed is below this, m/s."""
    eps_omega: float = param(0.05, unit="rad/s", gt=0, le=100)
    """... and its camera turn rate below this, rad/s."""
    initial_assignment: Literal["best", "nearest", "single"] = "best"
    """Initial partition: each landmark to the agent that perceives it best, to the
    nearest agent, or all landmarks to ``initial_agent`` (the seed's planar simulation)."""
    initial_agent: int = param(0, ge=0, le=63)
    """Owner of all landmarks when ``initial_assignment`` is "single"."""
    landmark_barrier: bool = False
    """Treat every landmark as a body to avoid (the seed's cylinder simulation, B_i = all
    landmarks)."""
    landmark_barrier_radius: float = param(0.5, unit="m", gt=0, le=100)
    """Safety radius rho of the landmark bodies, m."""
    surface_barrier: bool = True
    """Avoid the structure's surface, inflated by ``vehicle.min_clearance``."""
    surface_barrier_radius: float = param(1.0, unit="m", gt=0, le=100)
    """Width rho of the surface barrier beyond ``vehicle.min_clearance``, m."""
    agent_barrier: bool = True
    """Avoid the other UAVs, inflated by ``vehicle.min_separation`` (6.36-6.37)."""
    agent_barrier_radius: float = param(1.0, unit="m", gt=0, le=100)
    """Width rho of the inter-UAV barrier beyond ``vehicle.min_separation``, m."""
    barrier_weight: float = param(1.0, ge=0, le=1e6)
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
    tol_grad_position: float = param(1e-3, gt=0, le=1e3)
    """Voronoi tolerance on |dGamma/dp_i| per perceived landmark (def. 6.1 a; the divisor
    is |L_i| for footprint6, see ``normalise_gain``)."""
    tol_grad_orientation: float = param(1e-3, gt=0, le=1e3)
    """Voronoi tolerance on |n_i x dGamma/dn_i| per perceived landmark (def. 6.1 b)."""
    record_every_s: float = param(0.1, unit="s", ge=1e-3, le=3600)
    """Sampling interval of the history and of the trajectories, s."""
    progress_every_s: float = param(1.0, unit="s", ge=1e-3, le=3600)
    """Interval between progress events, simulated s."""
    cull_margin: float = param(1.0, unit="m", gt=0, le=1000)
    """Motion margin of the landmark culling for models with bounded support, m."""
    occlusion_refresh_s: float = param(1.0, unit="s", ge=0.01, le=3600)
    """Refresh interval of the visibility matrix for occluding models, s."""
    hold_s: float = param(60.0, unit="s", ge=0, le=86_400)
    """Time each UAV holds its surveillance station in the mission, s."""

    def validate(self) -> None:
        check(self.t_final / self.dt <= MAX_STEPS,
              f"dt: t_final / dt must be <= {MAX_STEPS} steps, got {self.t_final / self.dt:.0f}")


# --------------------------------------------------------------------------------------
# Barriers and the objective
# --------------------------------------------------------------------------------------


def barrier(d: np.ndarray, rho: float, *, smooth: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Collision barrier of distances ``d: (...)`` within the radius ``rho``, and its slope.

    ``smooth=False`` is the seed's (6.32): ``phi = 1/rho^2 - 1/d^2`` for ``d <= rho`` and 0
    beyond, slope ``2/d^3``. It is continuous but its slope jumps from 0 to ``2/rho^3`` at
    ``d = rho``, so an explicit step that enters the zone can lower Gamma by up to about
    ``2/rho^3`` times the step length. ``smooth=True`` (default) adds the linear term
    ``2 (rho - d) / rho^3``, giving the C^1 barrier

        phi = 1/rho^2 - 1/d^2 + 2 (rho - d) / rho^3,   dphi/dd = 2/d^3 - 2/rho^3,

    which has every property the seed asks of a barrier (``phi <= 0``, 0 at and beyond
    ``rho``, increasing in ``d``, ``-> -inf`` as ``d -> 0``) and keeps the Euler flow an
    ascent up to O(dt^2). Distances are clamped at 1e-9 so a degenerate contact gives a
    huge finite penalty instead of a division by zero.
    """
    d = np.maximum(np.asarray(d, dtype=np.float64), 1e-9)
    inside = d <= rho
    inv2 = 1.0 / (d * d)                       # finite: d >= 1e-9
    phi = 1.0 / (rho * rho) - inv2
    slope = 2.0 * inv2 / d
    if smooth:
        phi += 2.0 * (rho - d) / rho**3
        slope -= 2.0 / rho**3
    # 0 beyond rho (np.where, not a product: d may be inf, e.g. a UAV with itself).
    return np.where(inside, phi, 0.0), np.where(inside, slope, 0.0)


class SurfaceDistances(NamedTuple):
    """Distances of the UAVs to the surface where they matter (see
    :meth:`CoverageObjective.surface_distance`)."""

    d: np.ndarray
    """(N,) exact distances where ``exact``, lower bounds elsewhere, m."""
    closest: np.ndarray
    """(N, 3) closest surface points (NaN where not exact)."""
    normal: np.ndarray
    """(N, 3) outward normals there (NaN where not exact)."""
    exact: np.ndarray
    """(N,) bool: the agent may be within the barrier zone, and ``d`` is exact."""
    any_exact: bool
    """``exact.any()``."""


@dataclass
class BarrierTerms:
    """Collision-barrier part of the objective at one set of positions."""

    static_phi: np.ndarray
    """(N,) barrier terms of the static bodies (landmarks, surface) per agent."""
    static_grad: np.ndarray
    """(N, 3) their gradient w.r.t. p_i."""
    pair_phi: float
    """Sum over unordered UAV pairs of the inter-UAV barrier."""
    pair_grad: np.ndarray
    """(N, 3) gradient of that sum w.r.t. p_i."""
    step_room: np.ndarray
    """(N,) gap to the nearest active barrier body (inf when none is within its radius), m."""
    min_pair_distance: float
    """Smallest distance between two UAVs (inf for one UAV), m."""
    active: bool = True
    """Some barrier term or step cap is non-zero (False: every term above is zero and
    ``step_room`` is all inf, so callers may skip them)."""


@dataclass
class Ascent:
    """Partition-dependent quantities: shares of the objective and its gradients."""

    gamma_i: np.ndarray
    """(N,) Gamma_i (6.33): own footprint sum + static barriers."""
    coverage_i: np.ndarray
    """(N,) own footprint sum only."""
    gamma: float
    """Gamma (6.36)."""
    grad: np.ndarray
    """(N, 2, 3) ``[dGamma/dp_i, (I - n_i n_i^T) dGamma/dn_i]`` (one block, so the controls
    treat both with the same few calls); see :attr:`grad_p`, :attr:`grad_n`."""
    counts: np.ndarray
    """(N,) |L_i|."""
    perceived: np.ndarray
    """(N,) owned landmarks the agent perceives at all (f != 0): the normaliser of the gains
    and of the Voronoi tolerances (= |L_i| for footprint6, which is negative everywhere;
    only those in range for bounded models such as the camera)."""

    @property
    def grad_p(self) -> np.ndarray:
        """(N, 3) dGamma/dp_i."""
        return self.grad[:, 0]

    @property
    def grad_n(self) -> np.ndarray:
        """(N, 3) tangent part of dGamma/dn_i, (I - n n^T) dGamma/dn_i (|.| = |omega_i|)."""
        return self.grad[:, 1]


def _rownorm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", a, a))


@compiled
def _lower_bound_kernel(p, at, lb, out):
    """``out = lb - |p - at|`` per row, then ``at = p`` (compiled :meth:`CoverageObjective._lower_bound`)."""
    for i in range(p.shape[0]):
        dx, dy, dz = p[i, 0] - at[i, 0], p[i, 1] - at[i, 1], p[i, 2] - at[i, 2]
        out[i] = lb[i] - math.sqrt(dx * dx + dy * dy + dz * dz)
        at[i, 0], at[i, 1], at[i, 2] = p[i, 0], p[i, 1], p[i, 2]


@compiled
def _landmark_barrier_kernel(p, q, agent, body, reach, lb, rho, smooth, weight, phi, grad, room):
    """Compiled landmark-body part of :meth:`CoverageObjective.barriers`: for the candidate
    pairs ``(agent, body)``, add the barrier (:func:`barrier`) of each landmark within
    ``rho`` to ``phi (N,)``, ``grad (N, 3)`` and the nearest such distance to ``room (N,)``;
    lower ``reach (N,)`` to the exact nearest distances and raise the bounds ``lb`` to it.
    Returns the smallest candidate distance and whether some landmark is within ``rho``."""
    smallest, inside = math.inf, False
    for k in range(agent.shape[0]):
        i, j = agent[k], body[k]
        dx, dy, dz = p[i, 0] - q[j, 0], p[i, 1] - q[j, 1], p[i, 2] - q[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        smallest = min(smallest, d)
        reach[i] = min(reach[i], d)
        if d <= rho:
            inside = True
            dc = max(d, 1e-9)
            inv2 = 1.0 / (dc * dc)
            value, slope = 1.0 / (rho * rho) - inv2, 2.0 * inv2 / dc
            if smooth:
                value += 2.0 * (rho - dc) / rho**3
                slope -= 2.0 / rho**3
            phi[i] += weight * value
            s = weight * slope / max(d, 1e-12)
            grad[i, 0] += s * dx
            grad[i, 1] += s * dy
            grad[i, 2] += s * dz
            room[i] = min(room[i], d)
    for i in range(lb.shape[0]):
        lb[i] = max(lb[i], reach[i])
    return smallest, inside


@compiled
def _pair_distances_kernel(p, out):
    """Compiled :func:`_pair_distances` into ``out (N, N)``; returns the minimum."""
    smallest = math.inf
    for i in range(p.shape[0]):
        out[i, i] = math.inf
        for k in range(i + 1, p.shape[0]):
            dx, dy, dz = p[i, 0] - p[k, 0], p[i, 1] - p[k, 1], p[i, 2] - p[k, 2]
            out[i, k] = out[k, i] = math.sqrt(dx * dx + dy * dy + dz * dz)
            smallest = min(smallest, out[i, k])
    return smallest


class CoverageObjective:
    """The coverage objective (6.36) of a fixed landmark set, bodies and limits.

    ``q, m: (M, 3)`` landmarks (outward normals), ``model`` a perception model. Barriers:
    landmarks as bodies within ``landmark_radius`` (None: off), the ``surface``
    (:class:`planner.geometry.surface.SurfaceQuery`, None: off) inflated by ``clearance`` with width
    ``surface_radius``, and the UAVs inflated by ``separation`` with width ``agent_radius``
    (None: off). All barrier terms are multiplied by ``weight``; ``smooth_barrier`` selects
    the C^1 barrier or the seed's (6.32), see :func:`barrier`.

    Each landmark is scored only by its owner, so a step costs O(M) model evaluations when
    the model offers aligned-pair evaluation (``evaluate_pairs``) and O(N K) on the culled
    landmarks otherwise; the full ``(N, M)`` perception is computed only at communication
    instants and convergence checks (:meth:`dense`). A model that sums its footprint per
    owner itself (``owner_sums``, e.g. ``footprint6``: :class:`planner.perception.footprint6.OwnerSums`)
    does a step in a fixed number of numpy calls; at the thesis sizes (M of a few hundred)
    a step is bound by call overhead, not arithmetic, which is why the barrier terms also
    avoid per-step allocations when no body is near.
    """

    def __init__(self, q: np.ndarray, m: np.ndarray, model, *, landmark_radius: float | None = None,
                 surface=None, clearance: float = 0.0, surface_radius: float = 1.0,
                 separation: float = 0.0, agent_radius: float | None = None, weight: float = 1.0,
                 smooth_barrier: bool = True, cull_margin: float = 1.0):
        self.q = np.asarray(q, dtype=np.float64)
        self.m = np.asarray(m, dtype=np.float64)
        self.model = model
        self.landmark_radius = landmark_radius
        self.surface = surface
        self.clearance = float(clearance)
        self.surface_radius = float(surface_radius)
        self.separation = float(separation)
        self.agent_radius = agent_radius
        self.weight = float(weight)
        self.smooth_barrier = bool(smooth_barrier)
        self.cull_margin = float(cull_margin)
        radius = float(getattr(model, "sensing_radius", math.inf))
        self.culled = math.isfinite(radius)
        self.cull_radius = radius + self.cull_margin
        self.pairwise = hasattr(model, "evaluate_pairs") and not self.culled
        # Fastest path: the model sums its footprint per owner itself (footprint6).
        self._owner_sums = model.owner_sums(self.q, self.m) if self.pairwise and hasattr(model, "owner_sums") \
            else None
        self.occludes = bool(getattr(model, "occludes", False))
        self.jit = _lower_bound_kernel.enabled
        """Small per-step helpers run as compiled kernels (:mod:`planner._jit`)."""
        self._lower_bound_kernel = _lower_bound_kernel.get() if self.jit else None
        self.pair_kernel = _pair_distances_kernel.get() if self.jit else None
        """The compiled :func:`_pair_distances` (None: numpy)."""
        self._landmark_barrier_kernel = _landmark_barrier_kernel.get() if self.jit else None
        self.tree = cKDTree(self.q)
        self._qT = np.ascontiguousarray(self.q.T)
        self._mT = np.ascontiguousarray(self.m.T)
        self._cull_at: np.ndarray | None = None
        self._cols: np.ndarray | None = None
        self.visible: np.ndarray | None = None
        """(N, K) cached visibility of the culled landmarks (occluding models)."""
        self._onehot_matrix = None
        self._onehot_key = None
        self._counts_key = None
        self._constants: dict[tuple, np.ndarray] = {}
        self._no_barrier_terms: dict[int, BarrierTerms] = {}
        self._lm_candidates: tuple | None = None
        self._counts_value = np.zeros(0, dtype=np.int64)
        self._bounds: dict[str, tuple] = {}
        self.min_landmark_distance = math.inf
        """Smallest agent-landmark distance measured by :meth:`barriers` (only agents within
        the landmark barrier radius are measured), m."""

    @property
    def n_landmarks(self) -> int:
        return len(self.q)

    # ------------------------------------------------------------------ perception

    def columns(self, p: np.ndarray) -> np.ndarray | None:
        """Landmarks that any agent may perceive before it moves ``cull_margin`` (None: all).
        Refreshed when an agent has moved that far since the last cull."""
        if not self.culled:
            return None
        if self._cull_at is None or len(self._cull_at) != len(p) or \
                np.max(_rownorm(p - self._cull_at)) >= self.cull_margin:
            hits = self.tree.query_ball_point(p, self.cull_radius, return_sorted=False)
            self._cols = np.unique(np.concatenate([np.asarray(h, dtype=np.int64) for h in hits]))
            self._cull_at = p.copy()
            self.visible = None
        return self._cols

    def refresh_visibility(self, p: np.ndarray) -> None:
        """Recompute the cached visibility of the culled landmarks (occluding models)."""
        if self.occludes:
            cols = self.columns(p)
            self.visible = self.model.visibility(p, self.q if cols is None else self.q[cols])

    def _model_kwargs(self, p: np.ndarray, n_cols: int) -> dict:
        if not self.occludes:
            return {}
        if self.visible is None or self.visible.shape != (len(p), n_cols):
            self.refresh_visibility(p)
        return {"visible": self.visible}

    def _subset(self, cols):
        return (self.q, self.m) if cols is None else (self.q[cols], self.m[cols])

    def dense(self, p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """``(cols, F (N, K))``: perception of the culled landmarks ``cols`` (None: all) by
        every agent. Landmarks outside ``cols`` are perceived by nobody (bounded models)."""
        cols = self.columns(p)
        q, m = self._subset(cols)
        return cols, self.model.value(p, n, q, m, **self._model_kwargs(p, len(q)))

    def handover(self, p: np.ndarray, n: np.ndarray, owner: np.ndarray, giver: int,
                 recipient: int) -> tuple[np.ndarray, np.ndarray, float]:
        """:func:`handover` at poses ``p, n: (N, 3)``, evaluating only what it compares:
        the giver's landmarks as seen by the giver and by the recipient (aligned pairs,
        the same numbers as :meth:`dense`), instead of the full ``(N, M)`` perception.
        Falls back to :meth:`dense` for models without aligned-pair evaluation."""
        if not self.pairwise:
            cols, F = self.dense(p, n)
            return handover(owner, F, cols, giver, recipient)
        idx = np.flatnonzero(owner == giver)
        two = [giver, recipient]
        f = self.model.value_pairs(p[two].T[:, :, None], n[two].T[:, :, None], self._qT[:, None, idx],
                                   self._mT[:, None, idx], coords_first=True)             # (2, K)
        better = f[1] > f[0]
        moved = idx[better]
        new_owner = owner.copy()
        new_owner[moved] = recipient
        return new_owner, moved, float(np.sum(f[1, better] - f[0, better]))

    def owned(self, p: np.ndarray, n: np.ndarray, owner: np.ndarray):
        """Perception of each landmark by its owner over the culled landmarks: ``agent
        (K,)``, ``f (K,)`` and the gradients ``df_dp, df_dn`` as ``(3, K)`` (coordinates
        first, the layout of the per-agent sums)."""
        cols = self.columns(p)
        agent = owner if cols is None else owner[cols]
        if self.pairwise:                          # never culled: all landmarks
            # Owner poses per landmark, (3, K): a product with the 0/1 ownership matrix is
            # exact and several times faster than fancy indexing.
            onehot = self._onehot(owner, agent, len(p))
            f, gp, gn = self.model.evaluate_pairs(p.T @ onehot, n.T @ onehot, self._qT, self._mT,
                                                  coords_first=True)
            return agent, f, gp, gn
        q, m = self._subset(cols)
        F, dF_dp, dF_dn = self.model.evaluate(p, n, q, m, **self._model_kwargs(p, len(q)))
        k = np.arange(len(q))
        return agent, F[agent, k], dF_dp[agent, k].T, dF_dn[agent, k].T

    # ------------------------------------------------------------------ barriers

    def _lower_bound(self, body: str, p: np.ndarray) -> np.ndarray:
        """``(N,)`` lower bounds of the distances from ``p`` to a static ``body`` ("surface"
        or "landmark"): the last known distances minus how far each agent has moved since
        (a distance is 1-Lipschitz; a bound may go negative). Callers overwrite entries
        they compute exactly in ``self._bounds[body][1]``; unknown ones start at 0."""
        at, lb = self._bounds.get(body, (None, None))
        if at is None or at.shape != p.shape:
            self._bounds[body] = (p.copy(), np.zeros(len(p)))
        elif self.jit:
            new = np.empty_like(lb)
            self._lower_bound_kernel(p, at, lb, new)          # also moves ``at`` to p
            self._bounds[body] = (at, new)
        else:
            diff = p - at
            diff *= diff
            self._bounds[body] = (p.copy(), lb - np.sqrt(diff.sum(axis=1)))
        return self._bounds[body][1]

    def _read_only(self, key: str, n_agents: int, shape: tuple, value: float) -> np.ndarray:
        """A cached read-only array filled with ``value`` (shared zero / inf / NaN terms)."""
        a = self._constants.get((key, n_agents))
        if a is None:
            a = np.full(shape, value)
            a.flags.writeable = False
            self._constants[(key, n_agents)] = a
        return a

    def surface_distance(self, p: np.ndarray) -> SurfaceDistances:
        """Distances of ``p: (N, 3)`` to the surface, computed only where they matter:
        exact answers of :meth:`planner.geometry.surface.SurfaceQuery.closest` for the agents that
        may be within the barrier zone (``clearance + surface_radius``), lower bounds (and
        NaN closest points) for the others, whose barrier is then zero anyway. Saves most
        ray queries while the UAVs are away from the structure. Treat the arrays as
        read-only."""
        lb = self._lower_bound("surface", p)
        zone = self.clearance + self.surface_radius
        if lb.min() > zone:
            nan = self._read_only("nan3", len(p), (len(p), 3), np.nan)
            return SurfaceDistances(lb, nan, nan, self._read_only("false", len(p), (len(p),), False), False)
        exact = lb <= zone
        d = lb.copy()
        closest = np.full((len(p), 3), np.nan)
        normal = np.full((len(p), 3), np.nan)
        d[exact], closest[exact], normal[exact] = self.surface.closest(p[exact])
        lb[exact] = d[exact]
        return SurfaceDistances(d, closest, normal, exact, True)

    def barriers(self, p: np.ndarray, *, surface_distance: SurfaceDistances | None = None,
                 pair_distance: tuple[np.ndarray, float] | None = None) -> BarrierTerms:
        """Barrier terms at positions ``p: (N, 3)``; ``surface_distance`` may pass the
        :meth:`surface_distance` answer at ``p`` and ``pair_distance`` the ``(N, N)`` UAV
        distances and their minimum (:func:`_pair_distances`). Bodies are looked up only
        for the agents that may be within their radius (distance lower bounds, see
        :meth:`_lower_bound`); when no term is active the terms are one shared instance of
        read-only zeros (``active`` False, see :meth:`_inactive_terms`)."""
        n_agents = len(p)
        if self.landmark_radius is None and self.surface is None and self.agent_radius is None:
            return self._no_barriers(p)
        shared = self._inactive_terms(n_agents, math.inf)
        static_phi, static_grad, pair_grad, room = shared.static_phi, shared.static_grad, shared.pair_grad, \
            shared.step_room
        active = False
        w = self.weight
        if self.landmark_radius is not None:
            rho = self.landmark_radius
            lb = self._lower_bound("landmark", p)
            near = lb.min() <= rho
            if near and self._landmark_barrier_kernel is not None:
                agent, body, reach = self._landmark_candidates(p)
                phi, grad, nearest = np.zeros(n_agents), np.zeros((n_agents, 3)), np.full(n_agents, np.inf)
                closest, inside = self._landmark_barrier_kernel(p, self.q, agent, body, reach, lb, rho,
                                                                self.smooth_barrier, w, phi, grad, nearest)
                self.min_landmark_distance = min(self.min_landmark_distance, closest)
                if inside:
                    static_phi, static_grad, room, active = phi, grad, nearest, True
            elif near:
                agent, body, reach = self._landmark_candidates(p)
                diff = p[agent] - self.q[body]
                d = _rownorm(diff)
                if len(d):
                    self.min_landmark_distance = min(self.min_landmark_distance, float(d.min()))
                # Exact nearest distance where it is within reach, else reach bounds it.
                np.minimum.at(reach, agent, d)
                np.maximum(lb, reach, out=lb)
                inside = d <= rho
                if inside.any():
                    agent, diff, d = agent[inside], diff[inside], d[inside]
                    phi, slope = barrier(d, rho, smooth=self.smooth_barrier)
                    static_phi = w * np.bincount(agent, phi, minlength=n_agents)
                    g = (w * slope / np.maximum(d, 1e-12))[:, None] * diff
                    static_grad = np.stack([np.bincount(agent, g[:, c], minlength=n_agents) for c in range(3)],
                                           axis=1)
                    room = np.full(n_agents, np.inf)
                    np.minimum.at(room, agent, d)
                    active = True
        if self.surface is not None:
            d, closest, normal, exact, any_exact = surface_distance if surface_distance is not None else \
                self.surface_distance(p)
            if any_exact:                               # the others are beyond the zone
                i = np.flatnonzero(exact)
                if not active:
                    static_phi, static_grad, room = np.zeros(n_agents), np.zeros((n_agents, 3)), room.copy()
                gap = d[i] - self.clearance
                phi, slope = barrier(gap, self.surface_radius, smooth=self.smooth_barrier)
                direction = np.where((d[i] > 1e-9)[:, None],
                                     (p[i] - closest[i]) / np.maximum(d[i], 1e-12)[:, None], normal[i])
                static_phi[i] += w * phi
                static_grad[i] += (w * slope)[:, None] * direction
                # An agent already inside the inflated zone gets no cap: its (huge) barrier
                # gradient points out and it leaves at full speed.
                zone = (gap > 0) & (gap <= self.surface_radius)
                room[i] = np.where(zone, np.minimum(room[i], gap), room[i])
                active = True
        pair_phi = 0.0
        min_pair = math.inf
        if n_agents > 1:
            d, min_pair = _pair_distances(p, kernel=self.pair_kernel) if pair_distance is None else pair_distance
            if self.agent_radius is not None and min_pair - self.separation <= self.agent_radius:
                diff = p[:, None, :] - p[None, :, :]
                gap_ij = d - self.separation
                phi, slope = barrier(gap_ij, self.agent_radius, smooth=self.smooth_barrier)
                pair_phi = float(w * np.triu(phi, 1).sum())
                pair_grad = np.einsum("ij,ijk->ik", w * slope / np.maximum(d, 1e-12), diff)
                near = np.where((gap_ij > self.agent_radius) | (gap_ij <= 0), np.inf, gap_ij)
                # Both agents of a pair may move towards each other: each gets half the gap.
                room = np.minimum(room, 0.5 * near.min(axis=1))
                active = True
        if not active:
            return self._inactive_terms(n_agents, min_pair)
        return BarrierTerms(static_phi=static_phi, static_grad=static_grad, pair_phi=pair_phi,
                            pair_grad=pair_grad, step_room=room, min_pair_distance=min_pair, active=active)

    def _landmark_candidates(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmark bodies that may be within the barrier radius ``rho`` of the agents at
        ``p: (N, 3)``: pairs ``agent (A,)``, ``body (A,)`` and ``reach (N,)`` -- every
        landmark within ``reach_i`` of ``p_i`` is a candidate of agent i. The KD-tree is
        queried with the radius ``1.5 rho`` and the answer reused until an agent has moved
        ``0.5 rho`` (a motion margin), instead of one tree query per step."""
        margin = 0.5 * self.landmark_radius
        cache = self._lm_candidates
        moved = None
        if cache is not None and cache[0].shape == p.shape:
            diff = p - cache[0]
            moved = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            if moved.max() >= margin:
                moved = None
        if moved is None:
            hits = self.tree.query_ball_point(p, self.landmark_radius + margin, return_sorted=False)
            counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(p))
            body = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
            cache = self._lm_candidates = (p.copy(), np.repeat(np.arange(len(p)), counts), body)
            moved = np.zeros(len(p))
        return cache[1], cache[2], (self.landmark_radius + margin) - moved

    def _no_barriers(self, p: np.ndarray) -> BarrierTerms:
        """Barrier terms when every barrier is off: only the smallest UAV distance is
        measured (see :meth:`_inactive_terms`)."""
        n_agents = len(p)
        min_pair = _pair_distances(p, kernel=self.pair_kernel)[1] if n_agents > 1 else math.inf
        return self._inactive_terms(n_agents, min_pair)

    def _inactive_terms(self, n_agents: int, min_pair: float) -> BarrierTerms:
        """Barrier terms with nothing active: one shared instance of read-only zeros per
        agent count (valid until the next call) with ``min_pair_distance`` set."""
        terms = self._no_barrier_terms.get(n_agents)
        if terms is None:
            zero3 = self._read_only("zero3", n_agents, (n_agents, 3), 0.0)
            terms = BarrierTerms(static_phi=self._read_only("zero", n_agents, (n_agents,), 0.0),
                                 static_grad=zero3, pair_phi=0.0, pair_grad=zero3,
                                 step_room=self._read_only("inf", n_agents, (n_agents,), np.inf),
                                 min_pair_distance=math.inf, active=False)
            self._no_barrier_terms[n_agents] = terms
        terms.min_pair_distance = min_pair
        return terms

    # ------------------------------------------------------------------ objective

    def _onehot(self, owner: np.ndarray, agent: np.ndarray, n_agents: int) -> np.ndarray:
        """(N, K) 0/1 ownership matrix of the evaluated landmarks, cached on the identity of
        the partition and of the culled set (partitions are replaced, never edited)."""
        key = self._onehot_key
        if key is None or key[0] is not owner or key[1] is not self._cols or key[2] != n_agents:
            self._onehot_matrix = (agent[None, :] == np.arange(n_agents)[:, None]).astype(np.float64)
            self._onehot_key = (owner, self._cols, n_agents)
        return self._onehot_matrix

    def ascent(self, p: np.ndarray, n: np.ndarray, owner: np.ndarray, bars: BarrierTerms) -> Ascent:
        """Shares of Gamma and its gradients at poses ``p, n: (N, 3)`` for the partition
        ``owner: (M,) int`` and the barrier terms ``bars`` of the same positions.

        ``owner`` must not be modified in place between calls (pass a new array instead,
        as :func:`handover` does): the ownership matrix is cached on its identity."""
        n_agents = len(p)
        if self._owner_sums is not None:
            sums = self._owner_sums(p, n, owner, tangent=True)   # (N, 8)
            grad = sums[:, 1:7].reshape(n_agents, 2, 3)      # a view: edited in place below
        else:
            agent, f, gp, gn = self.owned(p, n, owner)
            sums = self._onehot(owner, agent, n_agents) @ np.column_stack([f, gp.T, gn.T, f != 0])
            grad = sums[:, 1:7].reshape(n_agents, 2, 3)
            g_n = grad[:, 1]
            g_n -= (g_n * n).sum(axis=1)[:, None] * n       # tangent part
        coverage_i = sums[:, 0]
        perceived = sums[:, 7].astype(np.int64)             # exact: sums of zeros and ones
        if not bars.active:
            return Ascent(gamma_i=coverage_i, coverage_i=coverage_i, gamma=sum(coverage_i.tolist()), grad=grad,
                          counts=self._counts(owner, n_agents), perceived=perceived)
        grad[:, 0] += bars.static_grad
        grad[:, 0] += bars.pair_grad
        gamma_i = coverage_i + bars.static_phi
        return Ascent(gamma_i=gamma_i, coverage_i=coverage_i, gamma=float(gamma_i.sum() + bars.pair_phi),
                      grad=grad, counts=self._counts(owner, n_agents), perceived=perceived)

    def _counts(self, owner: np.ndarray, n_agents: int) -> np.ndarray:
        """(N,) |L_i|, cached on the identity of the partition (see :meth:`_onehot`)."""
        if self._counts_key is not owner or len(self._counts_value) != n_agents:
            self._counts_value = np.bincount(owner, minlength=n_agents)
            self._counts_key = owner
        return self._counts_value


def handover(owner: np.ndarray, F: np.ndarray, cols: np.ndarray | None, giver: int,
             recipient: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Landmark transfer (6.20) when ``giver`` initiates a communication with ``recipient``.

    ``owner: (M,) int`` partition, ``F: (N, K)`` perception of the landmarks ``cols`` (None:
    all). Every landmark of ``giver`` that ``recipient`` perceives strictly better moves.
    Returns the new partition (a copy), the indices of the moved landmarks and the change
    of Gamma, ``sum(F[recipient, moved] - F[giver, moved]) >= 0`` (lemma 6.2).
    """
    cols_idx = np.arange(len(owner)) if cols is None else cols
    better = (owner[cols_idx] == giver) & (F[recipient] > F[giver])
    moved = cols_idx[better]
    new_owner = owner.copy()
    new_owner[moved] = recipient
    return new_owner, moved, float(np.sum(F[recipient, better] - F[giver, better]))


# --------------------------------------------------------------------------------------
# Voronoi residuals (definition 6.1)
# --------------------------------------------------------------------------------------


@dataclass
class VoronoiResiduals:
    """How far a configuration is from a generalized Voronoi tessellation (def. 6.1)."""

    grad_position: np.ndarray
    """(N,) |dGamma/dp_i| (6.11a)."""
    grad_orientation: np.ndarray
    """(N,) |n_i x dGamma/dn_i| = |omega_i| of the unit-gain flow (6.11b)."""
    misassigned: int
    """Number of landmarks whose owner is not (one of) their best perceiver(s) (6.11c)."""
    perceived: np.ndarray
    """(N,) owned landmarks each agent perceives (f != 0), to normalise the gradient
    residuals (see :attr:`Ascent.perceived`)."""

    @property
    def grad_position_per_landmark(self) -> float:
        """max_i |dGamma/dp_i| / max(1, perceived_i)."""
        return float(np.max(self.grad_position / np.maximum(self.perceived, 1)))

    @property
    def grad_orientation_per_landmark(self) -> float:
        """max_i |n_i x dGamma/dn_i| / max(1, perceived_i)."""
        return float(np.max(self.grad_orientation / np.maximum(self.perceived, 1)))

    def gradients_within(self, *, tol_position: float, tol_orientation: float) -> bool:
        return (self.grad_position_per_landmark <= tol_position
                and self.grad_orientation_per_landmark <= tol_orientation)

    def is_tessellation(self, *, tol_position: float, tol_orientation: float) -> bool:
        """All three conditions of def. 6.1 hold within the (per-landmark) tolerances."""
        return self.misassigned == 0 and self.gradients_within(tol_position=tol_position,
                                                               tol_orientation=tol_orientation)

    def to_dict(self) -> dict:
        return {
            "grad_position": self.grad_position.tolist(),
            "grad_orientation": self.grad_orientation.tolist(),
            "grad_position_per_landmark": self.grad_position_per_landmark,
            "grad_orientation_per_landmark": self.grad_orientation_per_landmark,
            "misassigned": int(self.misassigned),
        }


def count_misassigned(F: np.ndarray, cols: np.ndarray | None, owner: np.ndarray) -> int:
    """Landmarks some agent perceives strictly better than their owner (6.11c violations);
    ``F: (N, K)`` perception of the landmarks ``cols`` (None: all), ``owner: (M,)``."""
    own_cols = owner if cols is None else owner[cols]
    best = F.max(axis=0)
    mine = F[own_cols, np.arange(F.shape[1])]
    # Relative slack so that ties up to rounding are not counted.
    return int(np.count_nonzero(best > mine + 1e-12 * (1.0 + np.abs(best))))


def _residuals(objective: CoverageObjective, p, n, owner, asc: Ascent, *,
               dense: tuple | None = None) -> VoronoiResiduals:
    cols, F = dense if dense is not None else objective.dense(p, n)
    return VoronoiResiduals(grad_position=_rownorm(asc.grad_p), grad_orientation=_rownorm(asc.grad_n),
                            misassigned=count_misassigned(F, cols, owner), perceived=asc.perceived)


def voronoi_residuals(p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, owner: np.ndarray,
                      model, *, objective: CoverageObjective | None = None) -> VoronoiResiduals:
    """Residuals of definition 6.1 for poses ``p, n: (N, 3)``, landmarks ``q, m: (M, 3)`` and
    partition ``owner: (M,) int`` under ``model``.

    Gradients are those of the full objective (6.36) of ``objective`` (barriers included)
    when given, else of the footprint sum alone.
    """
    p = np.asarray(p, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    owner = np.asarray(owner, dtype=np.int64)
    if objective is None:
        objective = CoverageObjective(q, m, model)
    asc = objective.ascent(p, n, owner, objective.barriers(p))
    return _residuals(objective, p, n, owner, asc)


# --------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------


@dataclass
class CoverageRun:
    """What :func:`simulate` returns."""

    t: np.ndarray
    """(T,) record instants, s."""
    gamma: np.ndarray
    """(T,) Gamma (6.36) at the record instants."""
    gamma_per_agent: np.ndarray
    """(T, N) Gamma_i (6.33)."""
    gamma_coverage: np.ndarray
    """(T,) footprint part of Gamma (no barriers)."""
    p: np.ndarray
    """(T, N, 3) positions at the record instants."""
    n: np.ndarray
    """(T, N, 3) camera axes."""
    owner: np.ndarray
    """(M,) final partition."""
    owner_initial: np.ndarray
    """(M,) initial partition."""
    handovers: list[dict]
    """Landmark transfers: {"t", "from", "to", "count", "gain"} (gain = jump of Gamma)."""
    communications: list[dict]
    """Every communication instant: {"t", "from", "to", "count"}."""
    residuals: VoronoiResiduals
    """Voronoi residuals of the final state."""
    converged: bool
    """The final state is a Voronoi tessellation within the configured tolerances."""
    t_converged: float | None
    """First record instant at which it was (None if never)."""
    stopped: bool
    """``should_stop`` ended the run early."""
    step_gamma_before: np.ndarray
    """(S,) Gamma at every control step before its communications."""
    step_gamma_after: np.ndarray
    """(S,) Gamma at every control step after its communications (before the flow)."""
    min_separation: float
    """Smallest distance between two UAVs over all steps (inf for one UAV), m."""
    min_surface_distance: float
    """Smallest distance to the surface over all steps (inf without a surface), m."""
    min_landmark_distance: float
    """Smallest distance to a landmark over all steps, m."""

    @property
    def max_flow_drop(self) -> float:
        """Largest decrease of Gamma over one flow step, relative to |Gamma| (0 if none)."""
        if len(self.step_gamma_before) < 2:
            return 0.0
        drop = self.step_gamma_after[:-1] - self.step_gamma_before[1:]
        rel = drop / np.maximum(np.abs(self.step_gamma_after[:-1]), 1e-300)
        return float(max(rel.max(), 0.0))

    @property
    def min_jump(self) -> float:
        """Smallest change of Gamma across the communications of one step (>= 0 by lemma 6.2)."""
        return float((self.step_gamma_after - self.step_gamma_before).min()) if len(self.step_gamma_after) else 0.0


def _initial_owner(config: CoverageConfig, objective: CoverageObjective, p: np.ndarray,
                   n: np.ndarray) -> np.ndarray:
    n_agents = len(p)
    q = objective.q
    if config.initial_assignment == "single":
        if config.initial_agent >= n_agents:
            raise ScenarioError(f"coverage.initial_agent: must be < the number of UAVs ({n_agents}), "
                                f"got {config.initial_agent}")
        return np.full(len(q), config.initial_agent, dtype=np.int64)
    nearest = cKDTree(p).query(q)[1].astype(np.int64)
    if config.initial_assignment == "nearest":
        return nearest
    cols, F = objective.dense(p, n)
    cols_idx = np.arange(len(q)) if cols is None else cols
    owner = nearest.copy()
    tie = F.max(axis=0) <= F.min(axis=0)          # nobody perceives it (bounded models): nearest
    owner[cols_idx] = np.where(tie, nearest[cols_idx], np.argmax(F, axis=0))
    return owner


class _Controls:
    """Commanded velocities of a run: ``controls(asc, bars)`` gives ``v (N, 3)``, ``ndot
    (N, 3)`` and their norms ``(N, 2)`` (``[|v|, |ndot|]``) -- gains, saturation at the
    vehicle limits, barrier step cap. Constants are prepared once per run; with numba
    (:mod:`planner._jit`) the arithmetic is one compiled call (:func:`_controls_kernel`)."""

    def __init__(self, config: CoverageConfig, vehicle: VehicleLimits, n_agents: int):
        self.gains = np.array([config.gain_position, config.gain_orientation])
        self.normalise = config.normalise_gain
        self.v_max = vehicle.v_max
        self.cap = 0.25 / config.dt
        self.limits = np.array([[vehicle.v_max, vehicle.omega_max]] * n_agents)
        self.limits.flags.writeable = False
        self._tiny = np.full((n_agents, 2), 1e-300)
        self._ones = np.ones(3)
        self.compiled = _controls_kernel.enabled
        self._kernel = _controls_kernel.get() if self.compiled else None

    def __call__(self, asc: Ascent, bars: BarrierTerms):
        if self.compiled:
            vn, rates = np.empty(asc.grad.shape), np.empty((len(asc.grad), 2))
            self._kernel(asc.grad, asc.perceived, self.gains, self.normalise, self.limits, bars.step_room, self.cap,
                         vn, rates)
            return vn[:, 0], vn[:, 1], rates
        # A few calls on (N, 2) arrays: at the thesis sizes a step is bound by call overhead.
        gains = self.gains / np.maximum(asc.perceived, 1)[:, None] if self.normalise else self.gains
        norm = np.sqrt((asc.grad * asc.grad) @ self._ones)
        norm *= gains
        limit = self.limits
        if bars.active:
            # Speed limit, and at most a quarter of the gap to the nearest barrier body per
            # step (the barrier is stiff near contact; this keeps explicit Euler an ascent).
            limit = limit.copy()
            limit[:, 0] = np.minimum(self.v_max, bars.step_room * self.cap)
        scale = limit / np.maximum(norm, self._tiny)
        np.minimum(scale, 1.0, out=scale)                                # 1 below the limits
        norm *= scale
        scale *= gains
        vn = asc.grad * scale[:, :, None]
        return vn[:, 0], vn[:, 1], norm


@compiled
def _controls_kernel(grad, perceived, gains, normalise, limits, step_room, cap, vn, rates):
    """Scalar version of :meth:`_Controls.__call__` (compiled by numba): ``vn (N, 2, 3)``
    and ``rates (N, 2)`` from ``grad (N, 2, 3)``. ``step_room`` is inf without barriers,
    where ``min(v_max, inf)`` leaves the speed limit as it is."""
    for i in range(grad.shape[0]):
        divisor = max(perceived[i], 1) if normalise else 1
        for part in range(2):
            gain = gains[part] / divisor
            gx, gy, gz = grad[i, part, 0], grad[i, part, 1], grad[i, part, 2]
            norm = math.sqrt(gx * gx + gy * gy + gz * gz) * gain
            limit = limits[i, part]
            if part == 0:
                limit = min(limit, step_room[i] * cap)
            scale = min(limit / max(norm, 1e-300), 1.0)
            rates[i, part] = norm * scale
            factor = scale * gain
            vn[i, part, 0], vn[i, part, 1], vn[i, part, 2] = gx * factor, gy * factor, gz * factor


class _Seek:
    """Controls of idle agents (``CoverageConfig.seek_when_idle``): towards a view pose of
    their nearest owned landmark, camera turning towards it at ``omega_max``."""

    def __init__(self, q: np.ndarray, m: np.ndarray, standoff: float, vehicle: VehicleLimits):
        self.q, self.m = q, m
        self.view = q + standoff * m                  # (M, 3) view positions
        self.v_max, self.omega_max = vehicle.v_max, vehicle.omega_max

    def __call__(self, p, n, owner, idle, v, ndot, rates):
        v, ndot, rates = v.copy(), ndot.copy(), rates.copy()
        for i in np.flatnonzero(idle):
            own = np.flatnonzero(owner == i)
            k = own[np.argmin(np.einsum("ij,ij->i", self.view[own] - p[i], self.view[own] - p[i]))]
            to_goal = self.view[k] - p[i]
            dist = float(np.linalg.norm(to_goal))
            speed = min(self.v_max, dist)              # arrive without overshoot (dt <= 1 s)
            v[i] = to_goal * (speed / max(dist, 1e-12))
            look = self.q[k] - p[i]
            look /= max(float(np.linalg.norm(look)), 1e-12)
            tangent = look - float(look @ n[i]) * n[i]
            size = float(np.linalg.norm(tangent))
            ndot[i] = tangent * (self.omega_max / size) if size > 1e-9 else 0.0
            rates[i] = (speed, self.omega_max if size > 1e-9 else 0.0)
        return v, ndot, rates


def _rotate(n: np.ndarray, ndot: np.ndarray, dt: float, rate: np.ndarray | None = None) -> np.ndarray:
    """Rotate unit vectors ``n: (N, 3)`` along tangent velocities ``ndot`` for ``dt``
    (``rate``: ``|ndot|`` if known)."""
    rate = _rownorm(ndot) if rate is None else rate
    theta = rate * dt
    sin = np.sin(theta)
    sin /= np.maximum(rate, 1e-300)
    out = n * np.cos(theta)[:, None]
    out += ndot * sin[:, None]
    out /= np.sqrt((out * out).sum(axis=1))[:, None]
    return out


def _advance(p: np.ndarray, n: np.ndarray, v: np.ndarray, ndot: np.ndarray, rates: np.ndarray, dt: float, *,
             kernel: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One flow step: positions ``p + v dt`` (Euler, before the safety projection) and the
    camera axes rotated along ``ndot`` (:func:`_rotate`; ``rates[:, 1] = |ndot|``), as new
    arrays; ``kernel``: the compiled :func:`_advance_kernel`, one call."""
    if kernel is not None:
        p_new, n_new = np.empty_like(p), np.empty_like(n)
        kernel(p, n, v, ndot, rates, dt, p_new, n_new)
        return p_new, n_new
    return p + v * dt, _rotate(n, ndot, dt, rates[:, 1])


@compiled
def _advance_kernel(p, n, v, ndot, rates, dt, p_new, n_new):
    """Scalar version of :func:`_advance` (compiled by numba)."""
    for i in range(p.shape[0]):
        rate = rates[i, 1]
        theta = rate * dt
        sin = math.sin(theta) / max(rate, 1e-300)
        cos = math.cos(theta)
        ox = n[i, 0] * cos + ndot[i, 0] * sin
        oy = n[i, 1] * cos + ndot[i, 1] * sin
        oz = n[i, 2] * cos + ndot[i, 2] * sin
        size = math.sqrt(ox * ox + oy * oy + oz * oz)
        n_new[i, 0], n_new[i, 1], n_new[i, 2] = ox / size, oy / size, oz / size
        for c in range(3):
            p_new[i, c] = p[i, c] + v[i, c] * dt


def _gradients_within(asc: Ascent, tol: np.ndarray, *, kernel: Callable | None = None) -> bool:
    """Both gradients of every agent, per perceived landmark, within ``tol = [position,
    orientation]`` (def. 6.1 a-b; ``kernel``: the compiled :func:`_gradients_within_kernel`)."""
    if kernel is not None:
        return kernel(asc.grad, asc.perceived, tol[0], tol[1])
    per_landmark = np.sqrt((asc.grad * asc.grad).sum(axis=2)) / np.maximum(asc.perceived, 1)[:, None]
    return bool((per_landmark <= tol).all())


@compiled
def _gradients_within_kernel(grad, perceived, tol_position, tol_orientation):
    """Compiled :func:`_gradients_within`."""
    for i in range(grad.shape[0]):
        divisor = max(perceived[i], 1)
        for part in range(2):
            gx, gy, gz = grad[i, part, 0], grad[i, part, 1], grad[i, part, 2]
            if math.sqrt(gx * gx + gy * gy + gz * gz) / divisor > (tol_position if part == 0 else tol_orientation):
                return False
    return True


def _directions(rotations_or_dirs, n_agents: int) -> np.ndarray:
    a = np.asarray(rotations_or_dirs, dtype=np.float64)
    if a.shape == (n_agents, 3, 3):
        a = a[:, :, 0]                            # the seed's x_i: first column of R_i
    if a.shape != (n_agents, 3):
        raise ValueError(f"directions: expected ({n_agents}, 3) or ({n_agents}, 3, 3), got {a.shape}")
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("directions: camera axes must be non-zero")
    return a / norm


def _safe_step(p: np.ndarray, p_new: np.ndarray, objective: CoverageObjective, vehicle: VehicleLimits,
               surf_old: SurfaceDistances | None) -> tuple[np.ndarray, SurfaceDistances | None, tuple | None]:
    """Safety projection of one Euler step ``p -> p_new`` (both ``(N, 3)``): an agent whose
    step would bring it closer than ``min_clearance`` to the structure, or closer than
    ``min_separation`` to another UAV, and *closer than it was*, stays where it is (its
    barrier turns it away at the next step; an agent that starts inside a zone may still
    leave it). Only the active barriers are enforced. ``surf_old`` is
    ``objective.surface_distance(p)`` (None without surface). Returns the positions, the
    ``surface_distance`` answer and the UAV distances with their minimum
    (:func:`_pair_distances`, None when separation is not enforced) at them. ``p_new`` may
    be edited in place."""
    check_pairs = objective.agent_radius is not None and len(p) > 1 and vehicle.min_separation > 0
    if objective.surface is None and not check_pairs:
        return p_new, None, None
    out, surf, d, d_old, moving = p_new, None, None, None, None
    while True:                           # each pass freezes at least one moving offender
        bad = None
        if objective.surface is not None:
            surf = objective.surface_distance(out)
            # A violating agent is within the barrier zone, so its distance is exact.
            if surf.any_exact:
                bad = surf.exact & (surf.d < vehicle.min_clearance) & (surf.d < surf_old.d)
        if check_pairs:
            d = _pair_distances(out, kernel=objective.pair_kernel)
            if d[1] < vehicle.min_separation:
                d_old = _pair_distances(p, kernel=objective.pair_kernel)[0] if d_old is None else d_old
                worse = ((d[0] < vehicle.min_separation) & (d[0] < d_old)).any(axis=1)
                bad = worse if bad is None else bad | worse
        if bad is None or not bad.any():
            break
        moving = np.any(out != p, axis=1) if moving is None else moving
        bad &= moving
        if not bad.any():
            break
        out[bad] = p[bad]
        moving &= ~bad
    return out, surf, d


def _pair_distances(p: np.ndarray, *, kernel: Callable | None = None) -> tuple[np.ndarray, float]:
    """``(N, N)`` distances between the rows of ``p: (N, 3)``, inf on the diagonal, and
    their minimum (``kernel``: the compiled :func:`_pair_distances_kernel`, one call)."""
    if kernel is not None:
        out = np.empty((len(p), len(p)))
        return out, kernel(p, out)
    diff = p[:, None, :] - p[None, :, :]
    diff *= diff
    d = np.sqrt(diff.sum(axis=2))
    d.flat[:: len(p) + 1] = np.inf
    return d, float(d.min())


def simulate(q: np.ndarray, m: np.ndarray, starts: np.ndarray, rotations_or_dirs: np.ndarray, model,
             config: CoverageConfig | None = None, *, vehicle: VehicleLimits | None = None, surface=None,
             owner: np.ndarray | None = None, progress: Callable[[dict], None] | None = None,
             should_stop: Callable[[], bool] | None = None) -> CoverageRun:
    """Run the event-triggered coverage controller.

    ``q, m: (M, 3)`` landmarks (outward unit normals), ``starts: (N, 3)`` initial positions,
    ``rotations_or_dirs``: ``(N, 3)`` camera axes or ``(N, 3, 3)`` rotation matrices (the
    first column is the camera axis), ``model`` a perception model, ``surface`` an optional
    :class:`planner.geometry.surface.SurfaceQuery` (used when ``config.surface_barrier``),
    ``owner: (M,) int`` an optional initial partition (else ``config.initial_assignment``).
    """
    config = config or CoverageConfig()
    config.validate()
    vehicle = vehicle or VehicleLimits()
    q = np.asarray(q, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    p = np.array(starts, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"starts: expected (N, 3) with N >= 1, got {p.shape}")
    if q.ndim != 2 or q.shape[1] != 3 or q.shape != m.shape or len(q) == 0:
        raise ValueError(f"q, m: expected two (M, 3) arrays with M >= 1, got {q.shape} and {m.shape}")
    n = _directions(rotations_or_dirs, len(p))
    n_agents = len(p)
    dt = config.dt
    use_surface = surface if config.surface_barrier else None
    objective = CoverageObjective(
        q, m, model, landmark_radius=config.landmark_barrier_radius if config.landmark_barrier else None,
        surface=use_surface, clearance=vehicle.min_clearance, surface_radius=config.surface_barrier_radius,
        separation=vehicle.min_separation, agent_radius=config.agent_barrier_radius if config.agent_barrier else None,
        weight=config.barrier_weight, smooth_barrier=config.barrier_shape == "c1", cull_margin=config.cull_margin)

    surf = objective.surface_distance(p) if use_surface is not None else None
    bars = objective.barriers(p, surface_distance=surf)
    if owner is None:
        owner = _initial_owner(config, objective, p, n)
    else:
        owner = np.asarray(owner, dtype=np.int64).copy()
        if owner.shape != (len(q),) or owner.min() < 0 or owner.max() >= n_agents:
            raise ValueError(f"owner: expected ({len(q)},) ints in [0, {n_agents}), got shape {owner.shape}")
    owner_initial = owner.copy()
    asc = objective.ascent(p, n, owner, bars)

    n_steps = int(math.ceil(config.t_final / dt - 1e-9))
    record_every = max(1, int(round(config.record_every_s / dt)))
    progress_every = max(1, int(round(config.progress_every_s / dt)))
    occlusion_every = max(1, int(round(config.occlusion_refresh_s / dt)))
    tol = {"tol_position": config.tol_grad_position, "tol_orientation": config.tol_grad_orientation}
    tol_grads = np.array([config.tol_grad_position, config.tol_grad_orientation])
    last_comm = np.zeros(n_agents)            # t_i^(0) = 0
    cycle = np.zeros(n_agents, dtype=np.int64)
    rec_t, rec_gamma, rec_gi, rec_cov, rec_p, rec_n = [], [], [], [], [], []
    step_before = np.empty(n_steps + 1)
    step_after = np.empty(n_steps + 1)
    handovers: list[dict] = []
    communications: list[dict] = []
    pending_events: list[dict] = []
    min_sep = bars.min_pair_distance
    min_surf = math.inf
    converged_at = None
    handed_over = False
    stopped = False
    k = 0
    t = 0.0

    def record():
        rec_t.append(t)
        rec_gamma.append(asc.gamma)
        rec_gi.append(asc.gamma_i.copy())
        rec_cov.append(float(asc.coverage_i.sum()))
        rec_p.append(p.copy())
        rec_n.append(n.copy())

    plain_controls = _Controls(config, vehicle, n_agents)
    advance_kernel = _advance_kernel.get() if plain_controls.compiled else None
    gradients_kernel = _gradients_within_kernel.get() if plain_controls.compiled else None
    bounded = math.isfinite(float(getattr(model, "sensing_radius", math.inf)))
    seek = (_Seek(q, m, float(getattr(model, "standoff", None) or 0.5 * model.sensing_radius), vehicle)
            if config.seek_when_idle and bounded else None)
    idle = np.zeros(n_agents, dtype=bool)

    def controls(asc, bars):
        nonlocal idle
        v, ndot, rates = plain_controls(asc, bars)
        if seek is not None:
            idle = (asc.perceived == 0) & (asc.counts > 0)
            if idle.any():
                v, ndot, rates = seek(p, n, owner, idle, v, ndot, rates)
        return v, ndot, rates

    eps_rates = np.array([config.eps_v, config.eps_omega])
    # Nobody may initiate before the earliest last initiation + eps_t: a scalar test first.
    first_comm = config.eps_t - 1e-9 if n_agents > 1 else math.inf
    while True:
        v, ndot, rates = controls(asc, bars)
        step_before[k] = asc.gamma
        # Communication instants (6.23-6.24), serialised in agent order within a step.
        if t - first_comm > 0 and (ready := (rates < eps_rates).all(axis=1)).any():
            ready &= t - last_comm > config.eps_t - 1e-9
            if ready.any():
                changed = False
                dense = None
                for i in np.flatnonzero(ready):
                    j = int((i + 1 + cycle[i] % (n_agents - 1)) % n_agents)
                    cycle[i] += 1
                    last_comm[i] = t
                    if objective.pairwise:
                        owner, moved, gain = objective.handover(p, n, owner, int(i), j)
                    else:                          # one full perception serves the whole step
                        dense = objective.dense(p, n) if dense is None else dense
                        owner, moved, gain = handover(owner, dense[1], dense[0], int(i), j)
                    event = {"t": t, "from": int(i), "to": j, "count": int(len(moved))}
                    communications.append(event)
                    pending_events.append(event)
                    if len(moved):
                        handovers.append({**event, "gain": gain})
                        changed = handed_over = True
                first_comm = float(last_comm.min()) + config.eps_t - 1e-9
                if changed:
                    asc = objective.ascent(p, n, owner, bars)
                    v, ndot, rates = controls(asc, bars)
        step_after[k] = asc.gamma
        if k % record_every == 0:
            record()
            grads_ok = _gradients_within(asc, tol_grads, kernel=gradients_kernel)
            # The partition test needs the full perception: only when the gradients pass,
            # and once passed again only at progress ticks (a handover since resets it).
            grads_ok = grads_ok and not idle.any()    # an agent still seeking is not at rest
            if grads_ok and (converged_at is None or handed_over or k % progress_every == 0):
                done = _residuals(objective, p, n, owner, asc).is_tessellation(**tol)
            else:
                done = grads_ok and converged_at is not None
            handed_over = False
            converged_at = (t if converged_at is None else converged_at) if done else None
            if done and config.stop_when_converged:
                break
        if progress is not None and k % progress_every == 0:
            progress(_progress_payload(t, asc, objective, owner, p, n, pending_events, config))
            pending_events = []
        if should_stop is not None and k % record_every == 0 and should_stop():
            stopped = True
            break
        if k >= n_steps:
            break
        # Flow: Euler in position, exact rotation of the camera axis.
        p_new, n = _advance(p, n, v, ndot, rates, dt, kernel=advance_kernel)
        p, surf, pair_d = _safe_step(p, p_new, objective, vehicle, surf)
        t = (k + 1) * dt
        k += 1
        if objective.visible is not None and k % occlusion_every == 0:
            objective.refresh_visibility(p)
        bars = objective.barriers(p, surface_distance=surf, pair_distance=pair_d)
        asc = objective.ascent(p, n, owner, bars)
        min_sep = min(min_sep, bars.min_pair_distance)
        if surf is not None and surf.any_exact:
            min_surf = min(min_surf, float(surf.d[surf.exact].min()))
    if rec_t[-1] != t:
        record()
    # Steps near a body were measured exactly above (distances within the barrier zones);
    # the record instants cover the rest of the path.
    path = np.concatenate(rec_p)
    min_lm = min(objective.min_landmark_distance, float(objective.tree.query(path)[0].min()))
    if use_surface is not None:
        min_surf = min(min_surf, float(use_surface.distance(path).min()))
    residuals = _residuals(objective, p, n, owner, asc)
    converged = residuals.is_tessellation(**tol)
    if progress is not None:
        progress(_progress_payload(t, asc, objective, owner, p, n, pending_events, config))
    return CoverageRun(
        t=np.asarray(rec_t), gamma=np.asarray(rec_gamma), gamma_per_agent=np.asarray(rec_gi),
        gamma_coverage=np.asarray(rec_cov), p=np.asarray(rec_p), n=np.asarray(rec_n), owner=owner,
        owner_initial=owner_initial, handovers=handovers, communications=communications,
        residuals=residuals, converged=converged, t_converged=converged_at if converged else None,
        stopped=stopped, step_gamma_before=step_before[: k + 1], step_gamma_after=step_after[: k + 1],
        min_separation=min_sep, min_surface_distance=min_surf, min_landmark_distance=min_lm)


def _progress_payload(t, asc: Ascent, objective: CoverageObjective, owner, p, n, events, config) -> dict:
    cols, F = objective.dense(p, n)
    return {
        "t": float(t),
        "t_final": float(config.t_final),
        "coverage_fraction": 1.0 - count_misassigned(F, cols, owner) / max(len(owner), 1),
        "E_true": None,
        "E_cloud": None,
        "gamma": asc.gamma,
        "gamma_per_agent": asc.gamma_i.tolist(),
        "agents": [{"id": i, "mode": "transit", "p": p[i].tolist(), "n": n[i].tolist()} for i in range(len(p))],
        "cloud_accesses": [{"t": e["t"], "agent": e["from"], "reason": f"handover to {e['to']} ({e['count']} landmarks)"}
                           for e in events],
        "landmark_owner": owner.tolist(),
    }


# --------------------------------------------------------------------------------------
# Planner entry point
# --------------------------------------------------------------------------------------


def make_model(spec: dict | None, *, surface=None):
    """The perception model of a coverage scenario (default ``footprint6``)."""
    from planner.perception import make_perception

    return make_perception(spec or {}, surface=surface, default_model="footprint6")


def surveillance_missions(run: CoverageRun, *, hold_s: float) -> list[AgentTrajectory]:
    """One mission per UAV from a run: the simulated path to the final station (transit),
    a hold of ``hold_s`` at the station, and the way back along the same path with the
    stationary samples removed (transit; the path is collision-free by construction and
    is flown back at the outbound speeds)."""
    missions = []
    t_end = float(run.t[-1])
    for i in range(run.p.shape[1]):
        p_out, n_out, t_out = run.p[:, i], run.n[:, i], run.t
        moving = np.concatenate([[True], np.linalg.norm(np.diff(p_out, axis=0), axis=1) > 1e-4])
        kept = np.flatnonzero(moving)
        if kept[-1] != len(t_out) - 1:
            kept = np.append(kept, len(t_out) - 1)
        back_dur = np.diff(t_out[kept])[::-1]
        t_back = t_end + hold_s + np.concatenate([[0.0], np.cumsum(back_dur)])
        p_back, n_back = p_out[kept][::-1], n_out[kept][::-1]
        hold = [t_end + hold_s] if hold_s > 0 else []
        t_all = np.concatenate([t_out, hold, t_back[1:]])
        p_all = np.concatenate([p_out, p_out[-1:][: len(hold)], p_back[1:]])
        n_all = np.concatenate([n_out, n_out[-1:][: len(hold)], n_back[1:]])
        mode = np.full(len(t_all), MODE_TRANSIT, dtype=np.int64)
        if hold:
            mode[len(t_out) - 1: len(t_out) + 1] = MODE_HOLD
        missions.append(AgentTrajectory(t=t_all, p=p_all, n=n_all, mode=mode, contributing=mode == MODE_HOLD))
    return missions


def plan(problem, *, progress: Callable[[dict], None] | None = None,
         should_stop: Callable[[], bool] | None = None) -> PlanResult:
    """Run the coverage planner on a :class:`planner.plan.PlanningProblem`."""
    scenario = problem.scenario
    config = config_from_dict(CoverageConfig, scenario.section("coverage"), "coverage")
    model = make_model(scenario.perception, surface=problem.surface)
    run = simulate(problem.q, problem.m, problem.starts, problem.start_directions, model, config,
                   vehicle=scenario.vehicle, surface=problem.surface, progress=progress, should_stop=should_stop)
    result = result_from_run(run, config, problem.surface, n_landmarks=len(problem.q))
    if math.isfinite(float(getattr(model, "sensing_radius", math.inf))) and run.gamma_coverage.max() <= 0:
        # A bounded-range model (camera) gives no gradient when no landmark is in range:
        # the agents stay put at a trivial tessellation. Not a useful plan.
        result.completed = False
        result.t_complete = None
        result.extra["warnings"] = [
            f"no UAV perceives any landmark along the run: with the {getattr(model, 'name', 'chosen')} model "
            f"(range {model.sensing_radius:g} m) the starts must be within range of the structure, or use "
            "footprint6"]
    return result


def result_from_run(run: CoverageRun, config: CoverageConfig, surface, *, n_landmarks: int) -> PlanResult:
    """Package a :class:`CoverageRun` as a :class:`PlanResult` (result.json contract)."""
    missions = surveillance_missions(run, hold_s=config.hold_s)
    if surface is not None:
        sizes = [len(tr.p) for tr in missions]
        dist = surface.distance(np.concatenate([tr.p for tr in missions]))
        clearances = [float(c.min()) for c in np.split(dist, np.cumsum(sizes)[:-1])]
    else:
        clearances = [None] * len(missions)
    n_agents = run.p.shape[1]
    initiated = np.bincount([c["from"] for c in run.communications], minlength=n_agents)
    agents = []
    for i, tr in enumerate(missions):
        given = sum(h["count"] for h in run.handovers if h["from"] == i)
        taken = sum(h["count"] for h in run.handovers if h["to"] == i)
        agents.append({
            "id": i,
            "cloud_accesses": int(initiated[i]),
            "communications_initiated": int(initiated[i]),
            "landmarks_given": int(given),
            "landmarks_received": int(taken),
            "landmarks_owned": int(np.count_nonzero(run.owner == i)),
            "gamma_final": float(run.gamma_per_agent[-1, i]),
            "station": {"p": run.p[-1, i].tolist(), "n": run.n[-1, i].tolist()},
            "path_length_m": tr.path_length,
            "flight_time_s": float(tr.t[-1] - tr.t[0]),
            "min_clearance_m": clearances[i],
        })
    comm_gaps = []
    for i in range(n_agents):
        times = np.array([c["t"] for c in run.communications if c["from"] == i])
        comm_gaps.append(float(np.diff(times).min()) if len(times) > 1 else None)
    well = 1.0 - run.residuals.misassigned / max(n_landmarks, 1)
    history = {
        "t": run.t.tolist(),
        "gamma": run.gamma.tolist(),
        "gamma_per_agent": run.gamma_per_agent.tolist(),
        "gamma_coverage": run.gamma_coverage.tolist(),
    }
    extra = {
        "converged": run.converged,
        "stopped": run.stopped,
        "handovers": run.handovers,
        "communications": len(run.communications),
        "min_communication_interval_s": comm_gaps,
        "partition": run.owner.tolist(),
        "initial_partition_counts": np.bincount(run.owner_initial, minlength=n_agents).tolist(),
        "voronoi_residuals": run.residuals.to_dict(),
        "voronoi_tolerances": {"grad_position_per_landmark": config.tol_grad_position,
                               "grad_orientation_per_landmark": config.tol_grad_orientation,
                               "misassigned": 0},
        "stations": [{"agent": i, "p": run.p[-1, i].tolist(), "n": run.n[-1, i].tolist()} for i in range(n_agents)],
        "gamma_final": float(run.gamma[-1]),
        "max_flow_drop_relative": run.max_flow_drop,
        "min_handover_gain": min((h["gain"] for h in run.handovers), default=None),
        "min_landmark_distance_m": run.min_landmark_distance,
        "simulated_s": float(run.t[-1]),
    }
    return PlanResult(
        planner="coverage", completed=bool(run.converged and not run.stopped),
        t_complete=run.t_converged if run.converged else None, n_landmarks=n_landmarks,
        coverage_fraction=well, wall_time_s=0.0, agents=agents,
        min_separation_m=run.min_separation if math.isfinite(run.min_separation) else None,
        history=history, trajectories=missions, extra=extra)
