"""The simulation of chapter 6: gradient flow with saturation, self-triggered communications and
handovers, and a safety projection of every step."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from planner.geometry.neighbours import PointIndex
from planner.scenario import (
    ScenarioError,
    VehicleLimits,
)
from planner.planners.coverage.config import CoverageConfig
from planner.planners.coverage.objective import (
    Ascent,
    BarrierTerms,
    CoverageObjective,
    SurfaceDistances,
    _pair_distances,
    _rownorm,
    handover,
)
from planner.planners.coverage.step_kernels import (
    PlainSteps,
    _advance_kernel,
    _controls_kernel,
    _gradients_within_kernel,
)
from planner.planners.coverage.voronoi import VoronoiResiduals, _residuals, count_misassigned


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


def _initial_owner(config: CoverageConfig, objective: CoverageObjective, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    n_agents = len(p)
    q = objective.q
    if config.initial_assignment == "single":
        if config.initial_agent >= n_agents:
            raise ScenarioError(
                f"coverage.initial_agent: must be < the number of UAVs ({n_agents}), got {config.initial_agent}"
            )
        return np.full(len(q), config.initial_agent, dtype=np.int64)
    nearest = PointIndex(p).query(q)[1].astype(np.int64)
    if config.initial_assignment == "nearest":
        return nearest
    cols, F = objective.dense(p, n)
    cols_idx = np.arange(len(q)) if cols is None else cols
    owner = nearest.copy()
    tie = F.max(axis=0) <= F.min(axis=0)  # nobody perceives it (bounded models): nearest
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
        self._kernel: Any = _controls_kernel.get() if self.compiled else None

    def __call__(self, asc: Ascent, bars: BarrierTerms):
        if self.compiled:
            vn, rates = np.empty(asc.grad.shape), np.empty((len(asc.grad), 2))
            self._kernel(
                asc.grad, asc.perceived, self.gains, self.normalise, self.limits, bars.step_room, self.cap, vn, rates
            )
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
        np.minimum(scale, 1.0, out=scale)  # 1 below the limits
        norm *= scale
        scale *= gains
        vn = asc.grad * scale[:, :, None]
        return vn[:, 0], vn[:, 1], norm


class _Seek:
    """Controls of idle agents (``CoverageConfig.seek_when_idle``): towards a view pose of
    their nearest owned landmark, camera turning towards it at ``omega_max``."""

    def __init__(self, q: np.ndarray, m: np.ndarray, standoff: float, vehicle: VehicleLimits):
        self.q, self.m = q, m
        self.view = q + standoff * m  # (M, 3) view positions
        self.v_max, self.omega_max = vehicle.v_max, vehicle.omega_max

    def __call__(self, p, n, owner, idle, v, ndot, rates):
        v, ndot, rates = v.copy(), ndot.copy(), rates.copy()
        for i in np.flatnonzero(idle):
            own = np.flatnonzero(owner == i)
            k = own[np.argmin(np.einsum("ij,ij->i", self.view[own] - p[i], self.view[own] - p[i]))]
            to_goal = self.view[k] - p[i]
            dist = float(np.linalg.norm(to_goal))
            speed = min(self.v_max, dist)  # arrive without overshoot (dt <= 1 s)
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


def _advance(
    p: np.ndarray,
    n: np.ndarray,
    v: np.ndarray,
    ndot: np.ndarray,
    rates: np.ndarray,
    dt: float,
    *,
    kernel: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One flow step: positions ``p + v dt`` (Euler, before the safety projection) and the
    camera axes rotated along ``ndot`` (:func:`_rotate`; ``rates[:, 1] = |ndot|``), as new
    arrays; ``kernel``: the compiled :func:`_advance_kernel`, one call."""
    if kernel is not None:
        p_new, n_new = np.empty_like(p), np.empty_like(n)
        kernel(p, n, v, ndot, rates, dt, p_new, n_new)
        return p_new, n_new
    return p + v * dt, _rotate(n, ndot, dt, rates[:, 1])


def _gradients_within(asc: Ascent, tol: np.ndarray, *, kernel: Callable | None = None) -> bool:
    """Both gradients of every agent, per perceived landmark, within ``tol = [position,
    orientation]`` (def. 6.1 a-b; ``kernel``: the compiled :func:`_gradients_within_kernel`)."""
    if kernel is not None:
        return kernel(asc.grad, asc.perceived, tol[0], tol[1])
    per_landmark = np.sqrt((asc.grad * asc.grad).sum(axis=2)) / np.maximum(asc.perceived, 1)[:, None]
    return bool((per_landmark <= tol).all())


def _directions(rotations_or_dirs, n_agents: int) -> np.ndarray:
    a = np.asarray(rotations_or_dirs, dtype=np.float64)
    if a.shape == (n_agents, 3, 3):
        a = a[:, :, 0]  # the seed's x_i: first column of R_i
    if a.shape != (n_agents, 3):
        raise ValueError(f"directions: expected ({n_agents}, 3) or ({n_agents}, 3, 3), got {a.shape}")
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("directions: camera axes must be non-zero")
    return a / norm


def _safe_step(
    p: np.ndarray,
    p_new: np.ndarray,
    objective: CoverageObjective,
    vehicle: VehicleLimits,
    surf_old: SurfaceDistances | None,
) -> tuple[np.ndarray, SurfaceDistances | None, tuple | None]:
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
    while True:  # each pass freezes at least one moving offender
        bad: np.ndarray | None = None
        if objective.surface is not None:
            surf = objective.surface_distance(out)
            # A violating agent is within the barrier zone, so its distance is exact.
            if surf.any_exact:
                old_d = surf_old.d if surf_old is not None else np.full(len(surf.d), np.inf)
                bad = surf.exact & (surf.d < vehicle.min_clearance) & (surf.d < old_d)
        if check_pairs:
            d = _pair_distances(out, kernel=objective.pair_kernel)
            if d[1] < vehicle.min_separation:
                d_old = _pair_distances(p, kernel=objective.pair_kernel)[0] if d_old is None else d_old
                worse = np.asarray(((d[0] < vehicle.min_separation) & (d[0] < d_old)).any(axis=1))
                bad = worse if bad is None else np.asarray(bad | worse)
        if bad is None or not bad.any():
            break
        moving = np.any(out != p, axis=1) if moving is None else moving
        bad &= moving
        if not bad.any():
            break
        out[bad] = p[bad]
        moving &= ~bad
    return out, surf, d


def simulate(
    q: np.ndarray,
    m: np.ndarray,
    starts: np.ndarray,
    rotations_or_dirs: np.ndarray,
    model,
    config: CoverageConfig | None = None,
    *,
    vehicle: VehicleLimits | None = None,
    surface=None,
    owner: np.ndarray | None = None,
    progress: Callable[[dict], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    floor: float | None = None,
) -> CoverageRun:
    """Run the event-triggered coverage controller.

    ``q, m: (M, 3)`` landmarks (outward unit normals), ``starts: (N, 3)`` initial positions,
    ``rotations_or_dirs``: ``(N, 3)`` camera axes or ``(N, 3, 3)`` rotation matrices (the
    first column is the camera axis), ``model`` a perception model, ``surface`` an optional
    :class:`planner.geometry.surface.SurfaceQuery` (used when ``config.surface_barrier``),
    ``owner: (M,) int`` an optional initial partition (else ``config.initial_assignment``),
    ``floor`` the lowest height (m) a step may reach (:meth:`planner.scenario.Scenario.safe_floor`).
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
        q,
        m,
        model,
        landmark_radius=config.landmark_barrier_radius if config.landmark_barrier else None,
        surface=use_surface,
        clearance=vehicle.min_clearance,
        surface_radius=config.surface_barrier_radius,
        separation=vehicle.min_separation,
        agent_radius=config.agent_barrier_radius if config.agent_barrier else None,
        weight=config.barrier_weight,
        smooth_barrier=config.barrier_shape == "c1",
        cull_margin=config.cull_margin,
    )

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
    last_comm = np.zeros(n_agents)  # t_i^(0) = 0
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
    seek = (
        _Seek(q, m, float(getattr(model, "standoff", None) or 0.5 * model.sensing_radius), vehicle)
        if config.seek_when_idle and bounded
        else None
    )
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
    plain = PlainSteps.for_run(objective, plain_controls, floor)
    eps_comm = (config.eps_t, config.eps_v, config.eps_omega)
    # The loop must see these steps itself: progress reports and stop requests.
    visit_every = progress_every if progress is not None or should_stop is not None else 0
    while True:
        if plain is not None:
            # The steps where only the flow happens, in one compiled call; this step (the
            # first that is not plain) continues below.
            converged = converged_at is not None and not handed_over and not config.stop_when_converged
            k_plain, p_plain, n_plain, min_sep, records, converged = plain.run(
                p, n, asc, k, n_steps, record_every, visit_every, progress_every, converged, dt, first_comm,
                last_comm, eps_comm, tol_grads, step_before, step_after, min_sep,
            )  # fmt: skip
            for rt, rg, rgi, rp, rn in records:  # instants with no convergence test to make
                rec_t.append(float(rt))
                rec_gamma.append(float(rg))
                rec_gi.append(rgi)
                rec_cov.append(float(rgi.sum()))  # no barrier: Gamma_i is the footprint sum
                rec_p.append(rp)
                rec_n.append(rn)
            if records:
                handed_over = False
                converged_at = converged_at if converged else None
            if k_plain != k:
                k, t, p, n = k_plain, k_plain * dt, p_plain, n_plain
                bars = objective.barriers(p)
                asc = objective.ascent(p, n, owner, bars)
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
                    else:  # one full perception serves the whole step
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
            grads_ok = grads_ok and not idle.any()  # an agent still seeking is not at rest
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
        if floor is not None:
            # The floor of the safe set (declared ground + min_agl): no step goes below it
            # (an agent that starts lower may only climb).
            p_new[:, 2] = np.maximum(p_new[:, 2], np.minimum(floor, p[:, 2]))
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
        t=np.asarray(rec_t),
        gamma=np.asarray(rec_gamma),
        gamma_per_agent=np.asarray(rec_gi),
        gamma_coverage=np.asarray(rec_cov),
        p=np.asarray(rec_p),
        n=np.asarray(rec_n),
        owner=owner,
        owner_initial=owner_initial,
        handovers=handovers,
        communications=communications,
        residuals=residuals,
        converged=converged,
        t_converged=converged_at if converged else None,
        stopped=stopped,
        step_gamma_before=step_before[: k + 1],
        step_gamma_after=step_after[: k + 1],
        min_separation=min_sep,
        min_surface_distance=min_surf,
        min_landmark_distance=min_lm,
    )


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
        "cloud_accesses": [
            {"t": e["t"], "agent": e["from"], "reason": f"handover to {e['to']} ({e['count']} landmarks)"}
            for e in events
        ],
        "landmark_owner": owner.tolist(),
    }
