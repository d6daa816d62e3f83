"""Mode switching and goal poses of the chapter 7 controllers (seed 7.11, 7.12): when an agent
leaves the gradient flow, which landmark it flies to, the safe target poses and routes.

One module because the switching rules, the target choice and the target poses read and
write the same per-landmark state (the refined poses and their perception, the failed
attempts, the exclusions): a timeout here marks a landmark unreachable that the choice there
skips and the pose search never refines again."""

from __future__ import annotations

import math

import numpy as np

from planner.planners.inspection.state import TeamState
from planner.planners.inspection.config import DONE, GRADIENT, POSE, TRANSIT
from planner.planners.inspection.kinematics import (
    _AZIMUTHS,
    _TILTS,
    _any_orthogonal,
    _in_band,
    _norm,
    _ring_frame,
    _tilted,
    _unit,
)


def _way_distance(start: np.ndarray, ends: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(E,)`` smallest distance from ``points: (K, 3)`` to each straight way ``start -> ends[e]``
    (``ends: (E, 3)``), its first metre left out (the UAVs the agent is next to now)."""
    d = ends - start
    length = np.maximum(_norm(d), 1e-12)
    u = d / length[:, None]
    rel = points[None, :, :] - start[None, None, :]  # (1, K, 3)
    s = np.clip(
        np.einsum("ekj,ej->ek", np.broadcast_to(rel, (len(ends),) + rel.shape[1:]), u),
        np.minimum(1.0, length)[:, None],
        length[:, None],
    )
    closest = start[None, None, :] + s[:, :, None] * u[:, None, :]
    return np.min(np.linalg.norm(points[None, :, :] - closest, axis=2), axis=1)


DWELL_RATE_FRACTION = 0.1
"""Least fraction of a goal pose's planned perception (``star_value``) at which dwelling
there suspends the pose timeout (see :meth:`SwitchingMixin._dwelling`)."""


NO_VIEW_MIN_PERCEPTION = 0.01
"""Warm start: least perception at its own best pose for which a landmark no viewpoint of the
plan sees counts as reachable (below it, C* takes over 100 C* s of hover: a scanned panel's
edge seen at 0.002-0.005; the turbine's hardest landmarks, 0.02-0.03, stay reachable)."""

MIN_TARGET_PERCEPTION = NO_VIEW_MIN_PERCEPTION
"""Thesis rule (no warm start): least perception at a landmark's best safe pose for which it
counts as reachable. Below it the dwelling rule (:meth:`SwitchingMixin._dwelling`) suspends
the pose timeout for any trace of perception, so one agent hovered there until ``t_max``
(turbine 10k x 6, landmark seed 1: a pose perceiving its target at 3.4e-4, C* = 2 needing
~5,900 s; that agent never accessed the cloud again and the run hit t_max). Turbine 5k, 10k,
20k x 6, landmark seeds 0-3: mission times 245-338 s with it, 276-801 s without; coverage
0.9997-1.0000 against 0.9998-1.0000 (the landmarks it leaves would each need > 200 s of
hover from their best pose)."""

NO_VIEW_DWELL_S = 10.0
"""Warm start: time beyond twice the straight flight a pose attempt at a landmark no viewpoint
of the plan sees is given, s (see :meth:`SwitchingMixin._enter_pose`)."""

RESYNC_S = 5.0
"""Warm start: how often an agent past its list of the plan asks the cloud whether the target
it flies to or holds is still open, s (the others finish what is left as it flies: statue,
a UAV flew 20 s to a landmark finished meanwhile)."""


class SwitchingMixin(TeamState):
    """Switching, target choice and target poses of :class:`InspectionTeam` (state lives there)."""

    # ------------------------------------------------------------------ switching

    def _switch(self, rate: np.ndarray) -> None:
        cfg = self.config
        for i in range(self.N):
            mode = self.mode[i]
            if mode == DONE or self.homing[i]:
                continue
            if self._follow_switch(i):  # warm start: flying the plan's schedule
                continue
            mode = self.mode[i]
            if mode == GRADIENT:
                # Warm-started, an agent with viewpoints of the plan left flies to the next
                # one from the start, not after a gradient climb.
                if (rate[i] < cfg.epsilon or self._plan_goals_left(i)) and self.n_unfinished[i] > 0:
                    self._next_target(i)
            else:  # POSE or TRANSIT towards a landmark
                j = self.target[i]
                # Warm start: a landmark's viewpoint of the plan, and any goal of its list, is
                # held until done (or timed out); the ε' rule would swap a landmark of the list
                # without a viewpoint for the gradient flow, the list hand it back the step after.
                held = self._plan_sees(j) or bool(self.from_list[i])
                if self.goals is not None and self._since_access(i) >= RESYNC_S and not self._plan_goals_left(i):
                    self.sync_request[i] = True  # past its list: is the target still open?
                if self.e_hat[i, j] <= 0 or (rate[i] >= cfg.epsilon_prime and not held):
                    self._leave_pose(i)
                    if held and self.n_unfinished[i] > 0:
                        self._next_target(i)  # the next viewpoint of the plan at once
                    continue
                if self.mode[i] == POSE and self._dwelling(i):
                    # Dwelling at the goal pose, perceiving: the target is being finished,
                    # however poor its best view (turbine: perception 0.02 needs > 60 s).
                    self.pose_since[i] += cfg.dt
                if self.t - self.pose_since[i] > self.pose_limit[i]:
                    self.excluded[i].add(int(j))
                    if not self._contested(i, int(j)) or self._plan_found_no_view(int(j)):
                        self._count_pose_failure(int(j), reached=self.mode[i] == POSE)
                    self._leave_pose(i)
                    if rate[i] < cfg.epsilon:
                        self._next_target(i)
                else:
                    self._avoid_occupied_goal(i)

    def _follow_switch(self, i: int) -> bool:
        """Warm start: the plan-following rules of agent ``i`` (``follow.FollowMixin``);
        False: the chapter 7 rules act this step."""
        return False

    def _wait_for_plan(self, i: int) -> bool:
        """Warm start, following the plan (``follow.FollowMixin``): agent ``i``, past its
        list, waits for the others' schedules; False: it takes a target."""
        return False

    def _left_to_plan(self, i: int, open_: np.ndarray) -> np.ndarray:
        """Warm start, following the plan: ``open_: (M,) bool`` without the landmarks another
        UAV's schedule has yet to finish (``follow.FollowMixin``)."""
        return open_

    def _next_target(self, i: int) -> None:
        """Agent ``i`` takes its next target (:meth:`_enter_pose`). Warm-started and past its
        list of the plan, it first asks the cloud (at the end of this step; the choice comes
        the step after) unless it has just done so: a team whose lists
        run out at about the same time otherwise flies to landmarks the others finished
        meanwhile, on estimates as old as its last threshold access (statue: one UAV spent
        23 s on a landmark seen 1.4x C* already)."""
        if self.goals is not None and self._since_access(i) > 0.5 * self.config.dt and not self._plan_goals_left(i):
            self.sync_request[i] = True
            return
        self._enter_pose(i)

    def _since_access(self, i: int) -> float:
        times = self.access_times[i]
        return self.t - (times[-1] if times else 0.0)

    def _plan_found_no_view(self, j: int) -> bool:
        """Warm start: no safe viewpoint candidate of the global plan sees landmark ``j`` (it
        had every landmark's view cone at the standoff; the pose search of this planner may
        still find one, e.g. an ellipsoid's view from off the standoff). One failed pose makes
        it unreachable, counted even when several agents try it at once: a warm team uses up
        its lists at about the same time and would otherwise chase such landmarks together
        until t_max, every attempt "contested" (open tower: 1,800 s instead of ~200 s)."""
        return self.plan_view is not None and not self.plan_view[j]

    def _plan_sees(self, j: int) -> bool:
        """Warm start: landmark ``j`` has a viewpoint of the plan (flown to and held)."""
        return self.plan_view is not None and bool(self.plan_view[j])

    def _plan_goals_left(self, i: int) -> bool:
        """Warm start: agent ``i``'s list of the viewpoint plan's goals is not used up."""
        return self._next_plan_goal(i) >= 0

    def _next_plan_goal(self, i: int) -> int:
        """Warm start: the first goal of agent ``i``'s own list it still believes open, not
        excluded and seen from a safe pose (the list is advanced past the others); -1: none."""
        if self.goals is None or i >= len(self.goals):
            return -1
        goals = self.goals[i]
        while self._goal_next[i] < len(goals):
            j = int(goals[self._goal_next[i]])
            if self.e_hat[i, j] > 0 and j not in self.excluded[i]:
                self.refine_targets([j])
                if self.star_value[j] > 0:
                    return j
            self._goal_next[i] += 1
        return -1

    def _contested(self, i: int, j: int) -> bool:
        """Another agent flies to or holds a pose of landmark ``j`` too. Late in a mission the
        few open landmarks draw several agents to one spot, where they hold each other off at
        the separation distance (turbine: four UAVs on landmark 848 while a fifth had reached
        its pose); their timeouts say the spot is crowded, not that the pose is unreachable."""
        others = np.flatnonzero((self.target == j) & np.isin(self.mode, (POSE, TRANSIT)))
        return bool(np.any(others != i))

    def _dwelling(self, i: int) -> bool:
        """Agent ``i`` perceives at a useful rate -- its target itself when warm-started
        (wherever it is), at its goal pose anything open under the thesis rule: at least
        ``DWELL_RATE_FRACTION`` of what the target's pose was chosen for (its ``star_value``).
        A trace of perception (the camera not yet turned, a neighbour in the way: turbine,
        3e-6 where 0.03 was planned) would otherwise hold the agent there until t_max,
        timeout suspended, never going home; so would the perception of other landmarks
        (a warm-started agent holding a poor view of its target while it saw its neighbours
        well: a plan from a scan flew until t_max, 12 % covered)."""
        # The thesis rule keeps the agent's whole rate (its dwelling perceives the others
        # too: the turbine at 20k landmarks completes in 297 s with it, 461 s without).
        rate = float(self.target_rate[i] if self.goals is not None else self.rate[i])
        planned = float(self.star_value[self.target[i]])
        useful = rate > 0 and rate >= DWELL_RATE_FRACTION * (planned if planned > 0 else 0.0)
        # Warm-started, perceiving the target itself that well finishes it wherever the agent
        # holds (turbine: 3.5 m short of a pose another UAV crowded, at 6x the planned rate,
        # 92 % done -- the timeout declared it unreachable and the plan ended 0.9998 covered).
        return useful and (self.goals is not None or self._at_goal(i))

    def _at_goal(self, i: int) -> bool:
        """Agent ``i`` is at its goal position (within what one step at v_max covers)."""
        return bool(np.linalg.norm(self.p[i] - self.goal_p[i]) <= max(0.5, 2 * self.vehicle.v_max * self.config.dt))

    def _count_pose_failure(self, j: int, reached: bool = True) -> None:
        # A landmark no viewpoint of the warm start's plan sees gets one attempt at its pose;
        # one timed out still in transit counts as an ordinary failure (its time is for a
        # straight flight: turbine, 8 m of a 16 m flight done, the landmark left uncovered).
        no_view = self._plan_found_no_view(j)
        self.pose_failures[j] += self.config.max_pose_attempts if no_view and reached else 1
        if self.pose_failures[j] >= self.config.max_pose_attempts and self.star_value[j] > 0:
            self.star_value[j] = 0.0  # from now on: no reachable pose (see _enter_pose)
            tried = (
                "in one attempt (no viewpoint of the warm start's plan sees it)"
                if no_view
                else f"in {self.pose_failures[j]} attempts of {self.config.pose_timeout:g} s"
            )
            self.warnings.append(
                f"t={self.t:.1f}: landmark {j}: its target pose was not reached {tried}; treated as unreachable"
            )

    def _leave_pose(self, i: int) -> None:
        self.mode[i] = GRADIENT
        self.target[i] = -1
        self.routes[i] = None
        self.rotating[i] = False

    def _choose_target(self, i: int) -> int:
        """Nearest target pose among the landmarks agent ``i`` thinks unfinished; landmarks
        no safe pose perceives are chosen only when nothing else is left."""
        j = self._next_plan_goal(i)
        self.from_list[i] = j >= 0
        if j >= 0:
            return j
        open_ = self._left_to_plan(i, self.e_hat[i] > 0)
        if self.excluded[i]:
            ex = np.fromiter(self.excluded[i], dtype=np.int64)
            if open_.sum() > open_[ex].sum():  # skip them while something else is open
                open_[ex] = False
        if self.plan_view is not None:
            # Warm start, past its list: a landmark another agent flies to or holds is left
            # to it (for one the plan found no view of, one attempt decides it) while
            # something else reachable is open -- not for a landmark no safe pose sees
            # (statue: two UAVs waited out a 60 s pose timeout each at such landmarks, a
            # third held off for 20 s by the UAV finishing its target).
            taken = self.target[(np.arange(self.N) != i) & (self.target >= 0)]
            if len(taken) and open_.sum() > open_[taken].sum():
                free = open_.copy()
                free[taken] = False
                j = self._nearest_reachable(i, free)
                if self.star_value[j] > 0:
                    return j
        return self._nearest_reachable(i, open_)

    def _nearest_reachable(self, i: int, open_: np.ndarray) -> int:
        """The landmark of ``open_: (M,) bool`` with the target pose nearest agent ``i``
        among those a safe pose perceives; one of the others only if there is none."""
        k = min(64, self.M)
        _, idx = self._star_tree.query(self.p[i], k=k)
        near = np.atleast_1d(idx)
        order = near[open_[near]]
        if not len(order):
            cand = np.flatnonzero(open_)
            order = cand[np.argsort(_norm(self.p_star[cand] - self.p[i]), kind="stable")]
        for s in range(0, len(order), 8):
            batch = order[s : s + 8]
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
        if self.plan_view is not None:
            # Warm start: a landmark no viewpoint of the plan sees, with only a poor view of
            # its own (e.g. 0.002 on a scanned panel's edge: a 500 s hover), is out of reach.
            value = np.where(~self.plan_view[idx] & (value < NO_VIEW_MIN_PERCEPTION), 0.0, value)
        else:
            # Thesis rule: so is any landmark seen that poorly from its best pose.
            value = np.where(value < MIN_TARGET_PERCEPTION, 0.0, value)
        self.p_star[idx], self.n_star[idx], self.star_value[idx] = p, n, value
        bad = idx[value <= 0]
        if len(bad):
            self.warnings.append(
                f"t={self.t:.1f}: {len(bad)} landmarks have no safe pose that perceives them "
                f"(e.g. {bad[:5].tolist()}); the inspection cannot complete"
            )

    def _enter_pose(self, i: int) -> None:
        if self._wait_for_plan(i):
            return
        j = self._choose_target(i)
        if self.star_value[j] <= 0:
            # Everything it still thinks open is out of reach: sync with the cloud at the
            # end of this step, then go home if that is still so.
            self.stuck[i] = True
        self.target[i] = j
        self.pose_since[i] = self.t
        self.pose_limit[i] = self.config.pose_timeout
        if self._plan_found_no_view(j):
            # No candidate of the plan sees it: the attempt gets what a straight flight there
            # and a short dwell would need (open tower: ~20 such landmarks inside the open
            # top, a full 60 s timeout each).
            flight = 2.0 * float(np.linalg.norm(self.p_star[j] - self.p[i])) / self.vehicle.v_max
            self.pose_limit[i] = min(self.config.pose_timeout, flight + NO_VIEW_DWELL_S)
        self.goal_p[i], self.goal_n[i] = self.p_star[j], self.n_star[j]
        if self.goal_poses is not None and self._plan_sees(j):
            # Warm start: the viewpoint that sees j and its neighbours in one stop (safe and in
            # the gimbal band by construction of the candidates).
            self.goal_p[i], self.goal_n[i] = self.goal_poses[0][j], self.goal_poses[1][j]
        self._retarget_t[i] = -np.inf
        if not self._avoid_occupied_goal(i):
            self._aim(i)

    def _aim(self, i: int, force_route: bool = False) -> None:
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
        self._set_route(i, self.goal_p[i], force=force_route)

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

    def _avoid_occupied_goal(self, i: int, stalled: bool = False) -> bool:
        """When another UAV sits where agent ``i``'s goal pose is (closer than the safety
        separation plus half the barrier band, where the barrier beats the pose
        controller), fly instead to the best view of the same landmark that is clear of
        every UAV (rings of tilted directions at the target's standoff). The goal changes
        at most every 2 s (UAVs passing by). ``stalled`` (the agent made no progress): the
        goal also counts as occupied when UAVs stand on the straight way to it, and only
        views whose straight way is clear are taken (UAVs holding still on both sides of
        the way wedge an agent that the separation filter lets slide only away from
        them). Returns whether it changed."""
        if self.sep_safe <= 0 or self.t - self._retarget_t[i] < 2.0:
            return False
        if self.N == 1 and self._others is None:
            return False  # no other UAV
        reach = self.sep_safe + 0.5 * self.config.barrier_width
        stalled = stalled and self.routes[i] is None  # a route is not the straight way
        # The distances of the other UAVs to the goal without gathering them first (called
        # every step of every goal-directed agent; the same row norms as of the gathered set).
        to_goal = _norm(self.p - self.goal_p[i])
        to_goal[i] = np.inf
        occupied = bool(to_goal.min() < reach)
        if self._others is not None:
            occupied |= bool(_norm(self._others - self.goal_p[i]).min() < reach)
        if not (occupied or stalled):
            return False
        obstacles = self._obstacles(i)
        if stalled:
            occupied |= bool(_way_distance(self.p[i], self.goal_p[i][None], obstacles)[0] < reach)
        if not occupied:
            return False
        self._retarget_t[i] = self.t
        j = int(self.target[i])
        q, m = self.q[j : j + 1], self.m[j : j + 1]
        # The views of a landmark (safe points, axes, their perception) depend on nothing
        # but the landmark: computed once, at its first occupied goal (the UAVs waiting at
        # one ask again every 2 s; turbine 20k x 6: 1,300 asks about a few dozen landmarks).
        views = self._ring_views.get(j)
        if views is None:
            u, w = _ring_frame(m)
            dirs = [m] + [_tilted(m, u, w, tilt, _AZIMUTHS)[0] for tilt in _TILTS]
            cand = self._safe_points(q + self._standoff[j] * np.vstack(dirs))
            cand_n = _unit(q - cand)
            views = self._ring_views[j] = [cand, cand_n, _in_band(cand_n, self.band), None]
        cand, cand_n, in_band, view_value = views
        clear = np.min(np.linalg.norm(cand[:, None, :] - obstacles[None, :, :], axis=2), axis=1) >= reach
        if stalled:
            clear &= _way_distance(self.p[i], cand, obstacles) >= self.sep_safe
        clear &= in_band
        if not clear.any():
            return False
        if view_value is None:
            view_value = views[3] = self._pair_value(
                cand, cand_n, np.repeat(q, len(cand), 0), np.repeat(m, len(cand), 0)
            )
        value = np.where(clear, view_value, 0.0)
        poor = self.goals is not None and value.max() < DWELL_RATE_FRACTION * float(self.star_value[j])
        if value.max() <= 0 or poor:
            # Warm start: a view at which it would not even count as dwelling is no way
            # round; waiting for the UAV on the goal to leave is faster (statue: 0.015 for a
            # target planned at 0.32, held 30 s).
            return False
        # Among the good views (within 10 % of the best), the nearest.
        good = np.flatnonzero(value >= 0.9 * value.max())
        k = good[np.argmin(_norm(cand[good] - self.p[i]))]
        self.goal_p[i], self.goal_n[i] = cand[k], cand_n[k]
        self._aim(i)
        return True

    def _set_route(self, i: int, goal: np.ndarray, force: bool = False) -> None:
        """Direct flight if the segment is clear, else a roadmap path (transit). ``force``
        (the agent stalled): the roadmap path even where the segment keeps min_clearance --
        a segment that dips under the sample safety distance (min_clearance + v_max dt, what
        the safety filter holds every sample to) pins the agent to the shell where the way
        runs into it."""
        self.routes[i] = None
        self.route_k[i] = 0
        if self.surface is None or (not force and self._segment_clear(self.p[i], goal)):
            return
        try:
            path = self.roadmap().path(self.p[i], goal)
        except ValueError as exc:  # RoadmapError: fly direct, the projection keeps it safe
            self.warnings.append(f"t={self.t:.1f} agent {self.agent_ids[i]}: {exc}")
            j = int(self.target[i])
            if not self.homing[i] and j >= 0 and self._plan_found_no_view(j):
                # Warm start: no candidate of the plan sees it and the roadmap cannot reach
                # its own pose either; the straight way is blocked: that is its one attempt
                # (open tower: poses above the open top's axis, climbed at for 60 s each).
                self.excluded[i].add(j)
                self._count_pose_failure(j, reached=True)
                self._leave_pose(i)
            return
        if len(path) > 2:
            self.routes[i] = path[1:]
            if not self.homing[i]:
                self.mode[i] = TRANSIT

    def _segment_clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        assert self.surface is not None  # called only with a surface
        # segment_min_distance >= min_clearance, decided from the ends when they are far enough.
        return bool(
            self.surface.segments_keep(a[None], b[None], self.vehicle.min_clearance, step=max(self.buffer, 0.05))[0]
        )

    def roadmap(self):
        """The transit roadmap around the structure (built on first use)."""
        if self._roadmap is None:
            # deferred: the roadmap (scipy's graph search) only for a transit that needs it
            from planner.geometry.roadmap import Roadmap

            # Edges keep min_clearance (plus half the sample buffer); path ends sit at the
            # full sample safety distance, so their first legs can pass the check.
            self._roadmap = Roadmap.build(
                self.surface,
                clearance=self.vehicle.min_clearance + 0.5 * self.buffer,
                spacing=self.config.roadmap_spacing,
                floor=self.floor,
            )
        return self._roadmap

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
            val = np.where(
                _in_band(cand_n, self.band), self._pair_value(cand, cand_n, qq, np.repeat(m[rows], K, axis=0)), 0.0
            )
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
                edge = lo + (hi - lo) * (inward < 0)  # the band edge the axis is pulled to
                pitch = np.clip(edge[:, None] + inward[:, None] * np.radians([0.6, 10.0, 20.0])[None, :], lo, hi)
                az0 = np.arctan2(n0[out_, 1], n0[out_, 0])
                az = az0[:, None, None] + (np.arange(24) * np.pi / 12)[None, None, :]
                pitch, az = (np.broadcast_to(x, (len(out_), 3, 24)).ravel() for x in (pitch[:, :, None], az))
                keep_best(
                    out_, -np.column_stack([np.cos(pitch) * np.cos(az), np.cos(pitch) * np.sin(az), np.sin(pitch)])
                )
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
        if self._occludes_model() and self.surface is not None:
            visible = np.asarray(
                self.surface.visible(
                    p, q, target_margin=getattr(getattr(self.model, "config", None), "occlusion_margin_m", 1e-3)
                ),
                dtype=bool,
            )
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
        # Only the points the last pass moved are queried again: the others keep their
        # closest points (the same query gives the same answer) and stay clear.
        d, c, normal = np.zeros(len(pts)), np.zeros((len(pts), 3)), np.zeros((len(pts), 3))
        ask = np.ones(len(pts), dtype=bool)
        for _ in range(4):
            if ask.all():
                d, c, normal = self.surface.closest(pts)
            else:
                d[ask], c[ask], normal[ask] = self.surface.closest(pts[ask])
            bad = ask & (d < self.d_safe)
            if not bad.any():
                break
            ask = bad
            u = pts[bad] - c[bad]
            nu = _norm(u)
            u = np.where(nu[:, None] > 1e-9, u / np.maximum(nu, 1e-12)[:, None], normal[bad])
            if self.floor is not None:
                # A push through the floor would be undone by the clamp (a point on a face
                # looking down at the floor, e.g. a structure's base, stays on it): push
                # sideways instead, away from the structure's centre where the face gives no
                # horizontal direction. (open3d's float32 rounding used to hide this: its
                # closest point was off by ~1e-7 m in a random direction.)
                through = c[bad, 2] + u[:, 2] * self.d_safe < self.floor
                if through.any():
                    side = u[through].copy()
                    side[:, 2] = 0.0
                    weak = _norm(side) < 1e-6
                    away = pts[bad][through] - self.surface.origin
                    away[:, 2] = 0.0
                    side[weak] = away[weak]
                    still = _norm(side) < 1e-9
                    side[still] = [1.0, 0.0, 0.0]
                    u[through] = _unit(side)
            pts[bad] = c[bad] + u * (self.d_safe * (1 + 1e-6))
            if self.floor is not None:
                pts[:, 2] = np.maximum(pts[:, 2], self.floor)
        return pts
