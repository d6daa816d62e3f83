"""The steppable team of chapter 7 agents: state, one step (perception, coverage update), view
bookkeeping and cloud accesses (seed 7.19).

One module because a step is one sequence over shared caches: the view lists feed the pairs,
the pairs the coverage update and the estimates, the estimates the accesses, and each access
edits the lists the next step reads."""

from __future__ import annotations

import operator

import numpy as np

from planner.cloud.repository import CloudRepository, InMemoryRepository
from planner.geometry.neighbours import PointIndex
from planner.planners.inspection.config import _DONE_RTOL, DONE, GRADIENT, POSE, TRANSIT, AccessEvent, InspectionConfig
from planner.planners.inspection.kernels import (
    PAIR_CAMERA,
    coverage_kernel,
    front_kernel,
    gradient_controls_kernel,
    line_search_kernel,
    turn_kernel,
    watch_kernel,
    limit_controls_kernel,
    refresh_kernel,
    pair_evaluate_kernel,
    pair_model_params,
)
from planner.planners.inspection.fused_step import FusedStep
from planner.planners.inspection.kinematics import _clip_pitch, _norm, _pitch_band
from planner.planners.inspection.motion import MotionMixin
from planner.planners.inspection.view_kernels import ball_kernel, sight_rays_kernel, sight_visible_kernel
from planner.scenario import VehicleLimits


_NO_PAIRS = np.zeros(0, dtype=np.int64)
_NO_PAIRS.flags.writeable = False  # shared by every agent without pairs


class InspectionTeam(MotionMixin):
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

    fused = True
    """Make the ordinary steps with :class:`FusedStep` when it applies (set False on a team
    before its first step for the methods alone: the reference it is tested against)."""

    def __init__(
        self,
        q,
        m,
        model,
        config: InspectionConfig,
        vehicle: VehicleLimits,
        *,
        starts,
        dirs,
        surface=None,
        repository: CloudRepository | None = None,
        agent_ids=None,
        homes=None,
        floor: float | None = None,
        roadmap=None,
        track_truth: bool = True,
        goals=None,
        goal_poses=None,
        tracks=None,
    ):
        self.goals = goals  # per agent, ordered landmark goals of the pose mode (warm start)
        self.goal_poses = goal_poses
        """Warm start: ``((M, 3), (M, 3))`` the pose of the viewpoint that sees each landmark
        (NaN: none), flown to instead of the landmark's own best pose."""
        self.plan_view = None if goal_poses is None else np.isfinite(np.asarray(goal_poses[0])[:, 0])
        """Warm start: ``(M,)`` bool, the landmark has a viewpoint of the plan (None: no warm start)."""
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
        self.repository = repository if repository is not None else InMemoryRepository(np.full(M, float(config.C_star)))
        if self.repository.n_landmarks != M:
            raise ValueError(f"repository holds {self.repository.n_landmarks} landmarks, expected {M}")
        self.floor = floor
        self.varsigma_prime = float(config.varsigma_prime if config.varsigma_prime is not None else 0.1 * config.C_star)
        """The access trigger's varsigma' in use (the config's, or C* / 10)."""
        self._count_all = config.trigger_sum == "all"
        self.t = 0.0
        dt = config.dt
        # Safety distances of the samples: segments between samples then keep the limits.
        self.buffer = vehicle.v_max * dt + 1e-6
        self.d_safe = vehicle.min_clearance + self.buffer  # used only with a surface
        self.sep_safe = vehicle.min_separation + self.buffer if vehicle.min_separation > 0 else 0.0

        # Discrete and estimation state.
        self.mode = np.full(N, GRADIENT, dtype=np.int64)
        self.e_hat = np.full((N, M), float(config.C_star))
        self.contrib = np.zeros((N, M))
        self.C = np.zeros(N)
        self.n_unfinished = np.full(N, M, dtype=np.int64)  # M_i
        self.rate = np.zeros(N)
        self.target_rate = np.zeros(N)
        self.velocity = np.zeros((N, 3))
        """``(N, 3)`` velocity flown in the last step (displacement / dt), m/s."""
        self.acceleration = np.zeros((N, 3))
        """``(N, 3)`` change of ``velocity`` over the last step / dt, m/s2."""
        self.contributing = np.zeros(N, dtype=bool)
        self.contributed_total = np.zeros(N)  # sum over time of rate_i dt
        self.target = np.full(N, -1, dtype=np.int64)
        self._goal_next = np.zeros(N, dtype=np.int64)
        self.from_list = np.zeros(N, dtype=bool)  # warm start: the target is a goal of its list
        self._init_follow(tracks)  # warm start: per agent, its track of the plan (follow.py)
        self.rotating = np.zeros(N, dtype=bool)
        self.rot_axis = np.zeros((N, 3))
        self.routes: list[np.ndarray | None] = [None] * N
        self.route_k = np.zeros(N, dtype=np.int64)
        self.homing = np.zeros(N, dtype=bool)
        self.stuck = np.zeros(N, dtype=bool)  # only landmarks no safe pose perceives are left
        # Warm start: an agent past its list of the plan asks the cloud before each target.
        self.sync_request = np.zeros(N, dtype=bool)
        self.gave_up = np.zeros(N, dtype=bool)
        self.pose_since = np.zeros(N)
        self.pose_limit = np.full(N, float(config.pose_timeout))  # of the current attempt, s
        self.excluded: list[set[int]] = [set() for _ in range(N)]
        self.done_t = np.full(N, np.nan)  # when the agent knew the inspection was done
        self.landed_t = np.full(N, np.nan)  # when it reached home
        self.access_times: list[list[float]] = [[] for _ in range(N)]
        self.warnings: list[str] = []
        # True coverage (an observer of the simulation; agents never read it).
        self.gamma = np.zeros(M) if track_truth else None
        self._open_truth: np.ndarray | None = None  # landmarks not finished at the last finished_count()

        # Landmark culling and visibility caches.
        self._tree = PointIndex(self.q)
        self._view_radius = float(model.sensing_radius) + config.cull_margin
        self._cand: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * N
        self._cand_ref = np.full((N, 3), np.inf)
        self._occludes = bool(getattr(model, "occludes", False)) and hasattr(model, "visibility")
        self._vis_period = (
            config.occlusion_refresh
            if config.occlusion_refresh is not None
            else float(getattr(getattr(model, "config", None), "occlusion_refresh_s", 0.5))
        )
        self._vis_t = np.full(N, -np.inf)
        # Compiled pair kernels of the built-in perception models (evaluate, line search);
        # None: the models' numpy methods. One-agent teams (an agent process of a
        # distributed run) keep numpy: importing numba would pause a process that must
        # heartbeat from its first step.
        self._pair_model = pair_model_params(model)
        self._pair_sums: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        """Per-agent sums ``(rate, dper_dp, dper_dn)`` of the last compiled evaluation."""
        self._turn_kernel = turn_kernel.get() if turn_kernel.enabled and N > 1 else None
        self._front_kernel = front_kernel.get() if front_kernel.enabled and N > 1 else None
        self._controls_kernel = gradient_controls_kernel.get() if gradient_controls_kernel.enabled and N > 1 else None
        self._pair_kernels = (
            (pair_evaluate_kernel.get(), line_search_kernel.get())
            if self._pair_model is not None and pair_evaluate_kernel.enabled and N > 1
            else None
        )
        self._visible_cand: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * N
        self._coverage_kernel = coverage_kernel.get() if coverage_kernel.enabled and N > 1 else None
        self._watch_kernel = watch_kernel.get() if watch_kernel.enabled and N > 1 else None
        self._limit_controls_kernel = limit_controls_kernel.get() if limit_controls_kernel.enabled and N > 1 else None
        self._refresh_kernel = refresh_kernel.get() if refresh_kernel.enabled and N > 1 else None
        self._refresh_out = (np.empty(N, dtype=np.int64), np.empty(N, dtype=np.int64))  # its outputs
        self._refresh_margin, self._refresh_period = float(config.cull_margin), float(self._vis_period)
        # The view lists by a compiled scan of the landmarks (the same sorted lists as the
        # KD-tree's multi-point queries), and the camera's line-of-sight rays built and
        # read in compiled code when they go to open3d (view_kernels).
        self._ball_kernel = ball_kernel.get() if ball_kernel.enabled and N > 1 else None
        self._ball_out = np.empty(M if self._ball_kernel is not None else 0, dtype=np.int64)  # its output
        camera_scene = (
            self._occludes
            and self._pair_model is not None
            and self._pair_model[0] == PAIR_CAMERA
            and bool(getattr(getattr(model, "surface", None), "casts_with_open3d", False))
        )
        self._sight_kernels = (
            (sight_rays_kernel.get(), sight_visible_kernel.get())
            if camera_scene and sight_rays_kernel.enabled and N > 1
            else None
        )
        self._last_pairs: tuple | None = None  # (pair lists, sizes, agents, landmarks) of the last _flat_pairs
        self._scratch = np.zeros(M)  # the coverage kernel's work array
        self._no_truth = np.zeros(0)  # its truth when not tracked

        # Target poses of the pose mode: the model's optimal poses, made safe and visible
        # lazily (refine_targets) when a landmark is first considered as a target.
        p0, n0 = model.optimal_pose(self.q, self.m)
        self.p_star = np.array(p0, dtype=np.float64)
        self.n_star = np.array(n0, dtype=np.float64)
        self._standoff = _norm(self.p_star - self.q)
        self.star_value = np.full(M, np.nan)  # perception at the target pose; nan: not refined yet
        self.pose_failures = np.zeros(M, dtype=np.int64)  # pose timeouts per landmark
        self._star_tree = PointIndex(self.p_star)  # on the model's optimal poses (stable ordering)
        self._roadmap = roadmap
        self._d_lb = np.full(N, -np.inf)  # lower bound of each agent's surface distance
        self._heading = np.full((N, 3), np.nan)  # point a goal-directed agent flies to (nan: none)
        # Pose the pose mode flies to: its target's (p*, n*), or another view of the same
        # landmark when a UAV that stays there occupies p* (see _avoid_occupied_goal).
        self.goal_p = np.full((N, 3), np.nan)
        self.goal_n = np.full((N, 3), np.nan)
        self._retarget_t = np.full(N, -np.inf)
        self._ring_views = {}  # the other views of a landmark whose goal is occupied (switching)
        self._others: np.ndarray | None = None  # the other UAVs of the current step
        # Progress watch of goal-directed agents: heading, best distance to it, since when.
        self._watch_goal = np.full((N, 3), np.nan)
        self._watch_best = np.full(N, np.inf)
        self._watch_since = np.zeros(N)
        self.replans = np.zeros(N, dtype=np.int64)
        """Times each agent re-planned because it made no progress."""
        self.fused_steps = 0
        """Steps made by the compiled ordinary step (:class:`FusedStep`), the others by the
        methods of :meth:`step`."""
        self._project(np.ones(N, dtype=bool))

    # ------------------------------------------------------------------ public state

    @property
    def estimated_errors(self) -> np.ndarray:
        """``(N,)`` each agent's estimated total error."""
        return self.e_hat.sum(axis=1)

    def true_error(self) -> float:
        """Total true coverage error E (needs ``track_truth``)."""
        return float(np.maximum(self.config.C_star - self._truth(), 0.0).sum())

    def finished(self) -> np.ndarray:
        """``(M,) bool``: landmarks whose true coverage reached C*."""
        return np.asarray(self._truth() >= self.config.C_star * (1 - _DONE_RTOL))

    def finished_count(self) -> int:
        """How many landmarks :meth:`finished` marks, without its ``(M,)`` pass: the truth
        only grows, so a landmark once finished stays so and only those not finished at the
        last count are tested again (run ``simulate`` asks every step and every history
        sample; at 20k landmarks a whole pass was ~15 us, the open ones are ~1 % of them after
        half the mission)."""
        truth = self._truth()
        open_ = self._open_truth
        if open_ is None:
            open_ = np.arange(self.M)
        open_ = open_[truth[open_] < self.config.C_star * (1 - _DONE_RTOL)]
        self._open_truth = open_
        return self.M - len(open_)

    def _truth(self) -> np.ndarray:
        if self.gamma is None:
            raise ValueError("the true coverage is not tracked (track_truth=False)")
        return self.gamma

    @property
    def all_landed(self) -> bool:
        return int(self.mode.min()) == DONE == int(self.mode.max())  # (run asks every step)

    # ------------------------------------------------------------------ one step

    def step(self, others: np.ndarray | None = None) -> list[AccessEvent]:
        """Advance the team by ``config.dt``; returns the cloud accesses made at the end of
        the step. ``others: (K, 3)`` positions of UAVs outside this team to keep away from."""
        cfg = self.config
        dt = cfg.dt
        self._others = None if others is None or len(others) == 0 else np.asarray(others, dtype=np.float64)
        self._refresh_views()
        fused = self._fused_step()
        if fused is not None:
            # The ordinary step in one compiled call; on a discrete event (a mode switch, an
            # agent outside the gradient flow) it stops after the pairs' evaluation and the
            # methods below go on from there.
            _, _, a, lm = self._flat_pairs()
            made = fused.step(self, a, lm, self._others)
            if isinstance(made, list):
                self.fused_steps += 1
                return made
            a, lm, per, dp, dn = made
        else:
            a, lm, per, dp, dn = self._evaluate()
        N = self.N
        if self._count_all:
            # (7.20a) as printed: C_i sums the perception of every landmark in view; the
            # controls and the rate (7.18, 7.11) use the open ones only.
            open_ = self.e_hat[a, lm] > 0
            C_rate = np.bincount(a, per, minlength=N)
            a_all, lm_all, w_all = a, lm, per * dt
            a, lm, per, dp, dn = a[open_], lm[open_], per[open_], dp[open_], dn[open_]
        if self._pair_sums is not None and not self._count_all:
            rate, gp, gn = self._pair_sums  # summed by the compiled kernel, in pair order
        else:
            rate = np.bincount(a, per, minlength=N)
            gp = np.stack([np.bincount(a, dp[:, k], minlength=N) for k in range(3)], axis=1)
            gn = np.stack([np.bincount(a, dn[:, k], minlength=N) for k in range(3)], axis=1)
        if not self._count_all:
            C_rate = rate
        self.rate = rate
        # Each agent's perception rate of its own target (pose mode's dwelling test).
        on_target = self.target[a] == lm
        self.target_rate = np.bincount(a[on_target], per[on_target], minlength=N)
        self.contributing = rate > 0
        self._switch(rate)
        self.step_mode = self.mode.copy()
        v, ndot = self._controls(gp, gn)
        if cfg.ascent_line_search:
            v, ndot = self._ascent_line_search(a, lm, rate, gp, gn, v, ndot)

        # Coverage over [t, t + dt] at the pose of time t (explicit Euler, as the controls).
        if self._coverage_kernel is not None and not self._count_all:
            self._cover_compiled(a, lm, per, rate)
        else:
            w = per * dt
            old = self.e_hat[a, lm]
            new = np.maximum(old - w, 0.0)
            self.e_hat[a, lm] = new
            self.C += C_rate * dt
            self.contributed_total += rate * dt
            crossed = (old > 0) & (new <= 0)
            if crossed.any():
                self.n_unfinished -= np.bincount(a[crossed], minlength=N)
                if not self._count_all:
                    self._drop_finished(np.unique(a[crossed]))
            if self._count_all:
                a, lm, w = a_all, lm_all, w_all  # contributions (7.15) and the truth: every landmark seen
            self.contrib[a, lm] += w
            if self.gamma is not None and len(lm):
                self.gamma += np.bincount(lm, w, minlength=self.M)

        self._move(v, ndot, others)
        self.t += dt
        self._watch_progress()
        return self._accesses()

    def _cover_compiled(self, a: np.ndarray, lm: np.ndarray, per: np.ndarray, rate: np.ndarray) -> None:
        """The coverage update of :meth:`step` (``trigger_sum="unfinished"``) in one compiled
        call (kernels.coverage_kernel; the numpy expressions of :meth:`step` are its reference)."""
        dt = self.config.dt
        self.C += rate * dt
        self.contributed_total += rate * dt
        if not len(a):
            return
        crossed = np.zeros(self.N, dtype=np.int64)
        gamma = self.gamma if self.gamma is not None else self._no_truth
        if self._coverage_kernel(a, lm, per, dt, self.e_hat, self.contrib, gamma, self._scratch, crossed):
            self.n_unfinished -= crossed
            self._drop_finished(np.flatnonzero(crossed))

    # ------------------------------------------------------------------ culling + perception

    def _refresh_views(self) -> None:
        stale = None
        if self._refresh_kernel is not None:
            need, stale = self._refresh_out  # work arrays: read before the next call
            n_need, n_stale = self._refresh_kernel(
                self.p,
                self._cand_ref,
                self.mode,
                self.homing,
                self._refresh_margin,
                float(self.t),
                self._vis_t,
                self._refresh_period,
                need,
                stale,
            )
            if not n_need and not (self._occludes and n_stale):  # most steps: nothing to refresh
                return
            need, stale = need[:n_need].copy(), stale[:n_stale].copy()
        else:
            active = self.mode != DONE
            active &= ~self.homing
            moved = _norm(self.p - self._cand_ref) > self.config.cull_margin
            need = np.flatnonzero(active & moved)
        if len(need) and self._ball_kernel is not None:
            r2, out = self._view_radius * self._view_radius, self._ball_out
            for agent in need.tolist():
                count = self._ball_kernel(
                    self.q, *self.p[agent].tolist(), r2, self.e_hat[agent], not self._count_all, out
                )
                self._cand[agent] = out[:count].copy()
        elif len(need):
            lists = self._tree.query_ball_point(self.p[need], r=self._view_radius)
            for i, idx in zip(need, lists):
                idx = np.asarray(idx, dtype=np.int64)
                self._cand[i] = idx if self._count_all else idx[self.e_hat[i, idx] > 0]
        if len(need):
            self._cand_ref[need] = self.p[need]
            self._vis_t[need] = -np.inf
        if self._occludes:
            if stale is None:
                stale = np.flatnonzero(active & (self.t - self._vis_t >= self._vis_period - 1e-9))
            if not len(stale):
                return
            reach = self.vehicle.v_max * self._vis_period
            cands = []
            for i in stale:
                cand = self._cand[i]  # believed unfinished only (see _drop_finished)
                # A camera sees a landmark only from the front of its tangent plane; skip
                # the rays of those the agent cannot get in front of before the next refresh.
                if self._front_kernel is not None:
                    out = np.empty_like(cand)
                    cands.append(out[: self._front_kernel(*self.p[i].tolist(), self.q, self.m, cand, reach, out)])
                else:
                    cands.append(cand[np.einsum("ij,ij->i", self.p[i] - self.q[cand], self.m[cand]) > -reach])
                self._vis_t[i] = self.t
            for k, vis in enumerate(self._lines_of_sight(stale, cands)):
                self._visible_cand[stale[k]] = cands[k][vis]

    def _lines_of_sight(self, agents: np.ndarray, cands: list[np.ndarray]) -> list[np.ndarray]:
        """Per agent of ``agents: (A,)``, ``(len(cands[k]),) bool``: nothing blocks its line of
        sight to each landmark of ``cands[k]``. The camera (planner.perception.camera, whose
        ``visibility`` is its surface's ``visible`` with its margin) gets one batch of rays
        for all of them (each ray is independent: the same answers as one call per agent,
        without the per-call cost); other models their own ``visibility`` per agent."""
        camera = self._pair_model is not None and self._pair_model[0] == PAIR_CAMERA
        if not camera:
            return [
                np.asarray(self.model.visibility(self.p[i : i + 1], self.q[c]), dtype=bool).reshape(-1)
                if len(c)
                else np.zeros(0, dtype=bool)
                for i, c in zip(agents, cands)
            ]
        sizes = [len(c) for c in cands]
        if not sum(sizes):
            return [np.zeros(0, dtype=bool) for _ in cands]
        if self._sight_kernels is not None:
            return self._lines_of_sight_compiled(agents, cands, sizes)
        owner = np.repeat(np.asarray(agents, dtype=np.int64), sizes)
        vis = self.model.surface.visible(
            self.p[owner], self.q[np.concatenate(cands)], target_margin=self.model.config.occlusion_margin_m
        )
        vis = np.asarray(vis, dtype=bool)
        return np.split(vis, np.cumsum(sizes)[:-1])

    def _lines_of_sight_compiled(
        self, agents: np.ndarray, cands: list[np.ndarray], sizes: list[int]
    ) -> list[np.ndarray]:
        """:meth:`_lines_of_sight` of the camera on an open3d scene: the rays built and their
        hits read by view_kernels (the float32 rays ``SurfaceQuery.visible`` casts, the same
        answers), one ``cast_rays`` call."""
        surface = self.model.surface
        assert self._sight_kernels is not None  # called only with them
        rays_kernel, visible_kernel = self._sight_kernels
        total = sum(sizes)
        flat = np.concatenate(cands)
        rays = np.empty((total, 6), dtype=np.float32)
        length, ok = np.empty(total), np.empty(total, dtype=np.bool_)
        agents = np.ascontiguousarray(agents, dtype=np.int64)
        origin = np.ascontiguousarray(surface.origin, dtype=np.float64)
        count = rays_kernel(self.p, agents, np.array(sizes, dtype=np.int64), self.q, flat, origin, rays, length, ok)
        t_hit = np.ascontiguousarray(surface.hit_distances(rays[:count]), dtype=np.float32)
        vis = np.empty(total, dtype=np.bool_)
        visible_kernel(t_hit, length, ok, float(self.model.config.occlusion_margin_m), vis)
        return np.split(vis, np.cumsum(sizes)[:-1])

    def _drop_finished(self, agents: np.ndarray) -> None:
        """Incremental view bookkeeping: take the landmarks that agents ``agents`` now believe
        finished out of their candidate lists (``trigger_sum="unfinished"``). The lists then
        hold only believed-unfinished landmarks at all times (built so, and ``e_hat`` only
        falls to 0 in :meth:`step` or at an access, which filters them too), so neither each
        step nor each line-of-sight refresh filters them again."""
        for i in agents.tolist():
            keep = self.e_hat[i, self._cand[i]] > 0
            if not keep.all():
                self._cand[i] = self._cand[i][keep]
            if self._occludes and len(self._visible_cand[i]):
                self._visible_cand[i] = self._visible_cand[i][self.e_hat[i, self._visible_cand[i]] > 0]

    def _pairs(self) -> list[np.ndarray]:
        """Per agent, the landmarks to evaluate: in range, visible, believed unfinished (the
        lists are kept so by :meth:`_drop_finished`; with ``trigger_sum="all"`` they hold
        every landmark in range)."""
        lists = self._visible_cand if self._occludes else self._cand
        return [_NO_PAIRS if self.mode[i] == DONE or self.homing[i] else lists[i] for i in range(self.N)]

    def _pair_rates(
        self, row: np.ndarray, lm: np.ndarray, p: np.ndarray, n: np.ndarray, K: int, n_blocks: int = 1
    ) -> np.ndarray:
        """Perception rates ``(B * R * K,)`` of ``K`` candidate poses per agent row and block:
        candidate poses ``p, n: (B * R * K, 3)`` (in block ``b``, row ``r`` owns
        ``(b R + r) K .. (b R + r) K + K - 1``), summed over that row's pairs ``row, lm: (P,)``
        (landmark ``lm[k]`` for row ``row[k]``); the line of sight of occluding models is the
        cached one (pairs are already filtered)."""
        R = len(p) // (K * n_blocks)
        out = np.zeros((n_blocks, R, K))
        if not len(lm):
            return out.reshape(-1)
        union, col = np.unique(lm, return_inverse=True)
        S = K * n_blocks  # candidate poses per row
        # Rows of the (agent, block) groups: block b of row r is group b R + r.
        group_rows = np.arange(n_blocks)[:, None] * R + np.arange(R)[None, :]  # (B, R)
        if R * S * len(union) <= 4 * S * len(lm) + 1500 * R * S:
            kw = {"visible": np.ones((len(p), len(union)), dtype=bool)} if self._occludes else {}
            val = self.model.value(p, n, self.q[union], self.m[union], **kw)  # (B R K, U)
            for b in range(n_blocks):
                picked = val[(group_rows[b][row] * K)[:, None] + np.arange(K)[None, :], col[:, None]]  # (P, K)
                for k in range(K):
                    out[b, :, k] = np.bincount(row, picked[:, k], minlength=R)
            return out.reshape(-1)
        for r in np.unique(row):
            mine = lm[row == r]
            sel = (group_rows[:, r][:, None] * K + np.arange(K)[None, :]).reshape(-1)
            kw = {"visible": np.ones((len(sel), len(mine)), dtype=bool)} if self._occludes else {}
            out[:, r] = (
                self.model.value(p[sel], n[sel], self.q[mine], self.m[mine], **kw).sum(axis=1).reshape(n_blocks, K)
            )
        return out.reshape(-1)

    def _fused_step(self) -> FusedStep | None:
        """The team's compiled ordinary step (:class:`FusedStep`), built at the first call;
        None when every step is made by the methods of :meth:`step` (``fused = False``
        before the first step chooses that too)."""
        if not hasattr(self, "_fused_cache"):
            self._fused_cache = FusedStep.for_team(self) if self.fused else None
        return self._fused_cache

    def _flat_pairs(self) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """``(lists, sizes (N,), agent (P,), landmark (P,))``: :meth:`_pairs` and their
        flattening in agent order (the last one's when the lists are the same objects)."""
        pairs = self._pairs()
        last = self._last_pairs
        if last is not None and all(map(operator.is_, pairs, last[0])):
            return last  # the same lists as last step (kept, never written): their flattening
        sizes = np.array([len(x) for x in pairs])
        a = np.repeat(np.arange(self.N), sizes)
        lm = np.concatenate(pairs)
        self._last_pairs = (pairs, sizes, a, lm)
        return self._last_pairs

    def _evaluate(self):
        """Perception of every (agent, landmark) pair that matters, flattened:
        ``agent (P,), landmark (P,), per (P,), dper_dp (P, 3), dper_dn (P, 3)``."""
        pairs, sizes, a, lm = self._flat_pairs()
        self._pair_sums = None
        P = len(a)
        if P == 0:
            z = np.zeros(0)
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), z, np.zeros((0, 3)), np.zeros((0, 3))
        if self._pair_kernels is not None:
            kind, prm = self._pair_model
            per, dp, dn = np.empty(P), np.empty((P, 3)), np.empty((P, 3))
            sums = (np.zeros(self.N), np.zeros((self.N, 3)), np.zeros((self.N, 3)))
            self._pair_kernels[0](kind, prm, self.p, self.n, self.q, self.m, a, lm, per, dp, dn, sums)
            self._pair_sums = sums
            return a, lm, per, dp, dn
        union = np.flatnonzero(np.bincount(lm, minlength=self.M))  # sorted, no hashing
        # One dense (N, |U|) evaluation beats N small calls unless the agents look at
        # mostly different landmarks.
        # Occluding models: the pairs were already filtered by the cached line of sight.
        dense = self.N * len(union) <= 2 * P + 1500 * self.N
        kw = (
            {"visible": np.ones((self.N, len(union)) if dense else (1, sizes.max()), dtype=bool)}
            if self._occludes
            else {}
        )
        if dense:
            per_u, dp_u, dn_u = self.model.evaluate(self.p, self.n, self.q[union], self.m[union], **kw)
            col = np.searchsorted(union, lm)
            return a, lm, per_u[a, col], dp_u[a, col], dn_u[a, col]
        per, dp, dn = [], [], []
        for i in np.flatnonzero(sizes):
            kw_i = {"visible": kw["visible"][:, : sizes[i]]} if kw else {}
            r = self.model.evaluate(self.p[i : i + 1], self.n[i : i + 1], self.q[pairs[i]], self.m[pairs[i]], **kw_i)
            per.append(r[0][0])
            dp.append(r[1][0])
            dn.append(r[2][0])
        return a, lm, np.concatenate(per), np.concatenate(dp), np.concatenate(dn)

    # ------------------------------------------------------------------ cloud

    def _accesses(self) -> list[AccessEvent]:
        events = []
        trig_done = self.n_unfinished == 0
        trig_threshold = self.C >= self.varsigma_prime * (self.n_unfinished + 1)
        asked = self.stuck | self.sync_request
        candidates = np.flatnonzero((trig_done | trig_threshold | asked) & ~self.homing & (self.mode != DONE))
        for i in candidates.tolist():  # serialised, in agent order
            reason = (
                "done"
                if trig_done[i]
                else "threshold"
                if trig_threshold[i]
                else "unreachable"
                if self.stuck[i]
                else "next target"
            )
            uploaded = float(self.contrib[i].sum())
            est = self.repository.access(self.agent_ids[i], self.contrib[i], self.t)
            self.e_hat[i] = est
            self.contrib[i] = 0.0
            self.C[i] = 0.0
            self.n_unfinished[i] = int(np.count_nonzero(est > 0))
            self.excluded[i].clear()
            if not self._count_all:
                self._drop_finished(np.array([i]))
            self._vis_t[i] = -np.inf
            self.access_times[i].append(self.t)
            events.append(
                AccessEvent(
                    t=self.t, agent=self.agent_ids[i], reason=reason, uploaded=uploaded, remaining=float(est.sum())
                )
            )
            if self.n_unfinished[i] == 0:
                self._finish(i)
            elif self.stuck[i] and self._only_unreachable_left(i):
                self.gave_up[i] = True
                self.warnings.append(
                    f"t={self.t:.1f} agent {self.agent_ids[i]}: the {self.n_unfinished[i]} landmarks "
                    "left have no safe pose that perceives them; giving up, flying home"
                )
                self._finish(i, complete=False)
            elif self.mode[i] in (POSE, TRANSIT) and not self._follows(i) and self.e_hat[i, self.target[i]] <= 0:
                self._leave_pose(i)
            self.stuck[i] = False
            self.sync_request[i] = False
        return events

    def no_safe_pose(self) -> np.ndarray:
        """``(M,)`` bool: landmarks no safe pose perceives (the pose search found none), not
        those whose pose some UAV failed to reach (a caged UAV: others may still reach it)."""
        return (self.star_value <= 0) & (self.pose_failures < self.config.max_pose_attempts)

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
