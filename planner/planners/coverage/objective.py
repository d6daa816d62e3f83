"""The coverage objective of chapter 6: footprint sums per owner, collision barriers (6.32-6.37)
and the landmark handover (6.20); compiled kernels of its inner loops.

It is one module because the value, the gradient and the barriers share the per-step caches
of :class:`CoverageObjective` and its kernels (the tests check the gradient as a whole)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np

from planner._jit import compiled
from planner.geometry.neighbours import PointIndex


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
    inv2 = 1.0 / (d * d)  # finite: d >= 1e-9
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

    def __init__(
        self,
        q: np.ndarray,
        m: np.ndarray,
        model,
        *,
        landmark_radius: float | None = None,
        surface=None,
        clearance: float = 0.0,
        surface_radius: float = 1.0,
        separation: float = 0.0,
        agent_radius: float | None = None,
        weight: float = 1.0,
        smooth_barrier: bool = True,
        cull_margin: float = 1.0,
    ):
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
        self._owner_sums = model.owner_sums(self.q, self.m) if self.pairwise and hasattr(model, "owner_sums") else None
        self.occludes = bool(getattr(model, "occludes", False))
        self.jit = _lower_bound_kernel.enabled
        """Small per-step helpers run as compiled kernels (:mod:`planner._jit`)."""
        self._lower_bound_kernel: Any = _lower_bound_kernel.get() if self.jit else None
        self.pair_kernel = _pair_distances_kernel.get() if self.jit else None
        """The compiled :func:`_pair_distances` (None: numpy)."""
        self._landmark_barrier_kernel = _landmark_barrier_kernel.get() if self.jit else None
        self.tree = PointIndex(self.q)
        self._qT = np.ascontiguousarray(self.q.T)
        self._mT = np.ascontiguousarray(self.m.T)
        self._cull_at: np.ndarray | None = None
        self._cols: np.ndarray | None = None
        self.visible: np.ndarray | None = None
        """(N, K) cached visibility of the culled landmarks (occluding models)."""
        self._onehot_matrix = np.zeros((0, 0))
        self._onehot_key: tuple | None = None
        self._counts_key: np.ndarray | None = None
        self._constants: dict[tuple, np.ndarray] = {}
        self._no_barrier_terms: dict[int, BarrierTerms] = {}
        self._lm_candidates: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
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
        if (
            self._cull_at is None
            or len(self._cull_at) != len(p)
            or np.max(_rownorm(p - self._cull_at)) >= self.cull_margin
        ):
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

    def handover(
        self, p: np.ndarray, n: np.ndarray, owner: np.ndarray, giver: int, recipient: int
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """:func:`handover` at poses ``p, n: (N, 3)``, evaluating only what it compares:
        the giver's landmarks as seen by the giver and by the recipient (aligned pairs,
        the same numbers as :meth:`dense`), instead of the full ``(N, M)`` perception.
        Falls back to :meth:`dense` for models without aligned-pair evaluation."""
        if not self.pairwise:
            cols, F = self.dense(p, n)
            return handover(owner, F, cols, giver, recipient)
        idx = np.flatnonzero(owner == giver)
        two = [giver, recipient]
        f = self.model.value_pairs(
            p[two].T[:, :, None],
            n[two].T[:, :, None],
            self._qT[:, None, idx],
            self._mT[:, None, idx],
            coords_first=True,
        )  # (2, K)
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
        if self.pairwise:  # never culled: all landmarks
            # Owner poses per landmark, (3, K): a product with the 0/1 ownership matrix is
            # exact and several times faster than fancy indexing.
            onehot = self._onehot(owner, agent, len(p))
            f, gp, gn = self.model.evaluate_pairs(p.T @ onehot, n.T @ onehot, self._qT, self._mT, coords_first=True)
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
            self._lower_bound_kernel(p, at, lb, new)  # also moves ``at`` to p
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

    def barriers(
        self,
        p: np.ndarray,
        *,
        surface_distance: SurfaceDistances | None = None,
        pair_distance: tuple[np.ndarray, float] | None = None,
    ) -> BarrierTerms:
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
        static_phi, static_grad, pair_grad, room = (
            shared.static_phi,
            shared.static_grad,
            shared.pair_grad,
            shared.step_room,
        )
        active = False
        w = self.weight
        if self.landmark_radius is not None:
            rho = self.landmark_radius
            lb = self._lower_bound("landmark", p)
            near = lb.min() <= rho
            if near and self._landmark_barrier_kernel is not None:
                agent, body, reach = self._landmark_candidates(p)
                phi, grad, nearest = np.zeros(n_agents), np.zeros((n_agents, 3)), np.full(n_agents, np.inf)
                closest, inside = self._landmark_barrier_kernel(
                    p, self.q, agent, body, reach, lb, rho, self.smooth_barrier, w, phi, grad, nearest
                )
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
                    static_grad = np.stack([np.bincount(agent, g[:, c], minlength=n_agents) for c in range(3)], axis=1)
                    room = np.full(n_agents, np.inf)
                    np.minimum.at(room, agent, d)
                    active = True
        if self.surface is not None:
            d, closest, normal, exact, any_exact = (
                surface_distance if surface_distance is not None else self.surface_distance(p)
            )
            if any_exact:  # the others are beyond the zone
                i = np.flatnonzero(exact)
                if not active:
                    static_phi, static_grad, room = np.zeros(n_agents), np.zeros((n_agents, 3)), room.copy()
                gap = d[i] - self.clearance
                phi, slope = barrier(gap, self.surface_radius, smooth=self.smooth_barrier)
                direction = np.where(
                    (d[i] > 1e-9)[:, None], (p[i] - closest[i]) / np.maximum(d[i], 1e-12)[:, None], normal[i]
                )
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
        return BarrierTerms(
            static_phi=static_phi,
            static_grad=static_grad,
            pair_phi=pair_phi,
            pair_grad=pair_grad,
            step_room=room,
            min_pair_distance=min_pair,
            active=active,
        )

    def _landmark_candidates(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmark bodies that may be within the barrier radius ``rho`` of the agents at
        ``p: (N, 3)``: pairs ``agent (A,)``, ``body (A,)`` and ``reach (N,)`` -- every
        landmark within ``reach_i`` of ``p_i`` is a candidate of agent i. The KD-tree is
        queried with the radius ``1.5 rho`` and the answer reused until an agent has moved
        ``0.5 rho`` (a motion margin), instead of one tree query per step."""
        assert self.landmark_radius is not None  # called only with landmark barriers on
        radius = float(self.landmark_radius)
        margin = 0.5 * radius
        cache = self._lm_candidates
        moved = None
        if cache is not None and cache[0].shape == p.shape:
            diff = p - cache[0]
            moved = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            if moved.max() >= margin:
                moved = None
        if moved is None:
            hits = self.tree.query_ball_point(p, radius + margin, return_sorted=False)
            counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(p))
            body = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
            cache = self._lm_candidates = (p.copy(), np.repeat(np.arange(len(p)), counts), body)
            moved = np.zeros(len(p))
        assert cache is not None
        return cache[1], cache[2], (radius + margin) - moved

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
            terms = BarrierTerms(
                static_phi=self._read_only("zero", n_agents, (n_agents,), 0.0),
                static_grad=zero3,
                pair_phi=0.0,
                pair_grad=zero3,
                step_room=self._read_only("inf", n_agents, (n_agents,), np.inf),
                min_pair_distance=math.inf,
                active=False,
            )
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
            sums = self._owner_sums(p, n, owner, tangent=True)  # (N, 8)
            grad = sums[:, 1:7].reshape(n_agents, 2, 3)  # a view: edited in place below
        else:
            agent, f, gp, gn = self.owned(p, n, owner)
            sums = self._onehot(owner, agent, n_agents) @ np.column_stack([f, gp.T, gn.T, f != 0])
            grad = sums[:, 1:7].reshape(n_agents, 2, 3)
            g_n = grad[:, 1]
            g_n -= (g_n * n).sum(axis=1)[:, None] * n  # tangent part
        coverage_i = sums[:, 0]
        perceived = sums[:, 7].astype(np.int64)  # exact: sums of zeros and ones
        if not bars.active:
            return Ascent(
                gamma_i=coverage_i,
                coverage_i=coverage_i,
                gamma=sum(coverage_i.tolist()),
                grad=grad,
                counts=self._counts(owner, n_agents),
                perceived=perceived,
            )
        grad[:, 0] += bars.static_grad
        grad[:, 0] += bars.pair_grad
        gamma_i = coverage_i + bars.static_phi
        return Ascent(
            gamma_i=gamma_i,
            coverage_i=coverage_i,
            gamma=float(gamma_i.sum() + bars.pair_phi),
            grad=grad,
            counts=self._counts(owner, n_agents),
            perceived=perceived,
        )

    def _counts(self, owner: np.ndarray, n_agents: int) -> np.ndarray:
        """(N,) |L_i|, cached on the identity of the partition (see :meth:`_onehot`)."""
        if self._counts_key is not owner or len(self._counts_value) != n_agents:
            self._counts_value = np.bincount(owner, minlength=n_agents)
            self._counts_key = owner
        return self._counts_value


def handover(
    owner: np.ndarray, F: np.ndarray, cols: np.ndarray | None, giver: int, recipient: int
) -> tuple[np.ndarray, np.ndarray, float]:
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
