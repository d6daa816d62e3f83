"""Warm start, following the viewpoint plan (``inspection.warm_start_follow``): each agent flies
its UAV's schedule of the global plan (:class:`planner.planners.viewpoints.warmstart.PlanTrack`)
-- the plan's timed legs, then a hold at each stop -- before the chapter 7 rules take over.

Why: with goal lists alone each agent held a viewpoint until *its* target reached C* from
there, and flew the pose controller's exponential approach to it; the plan instead shares
hovers between the stops that see a landmark (views add up) and flies rest-to-rest within
a_max. Followed, an agent's mission is the plan's where the plan holds:

- a leg tracks the plan's trajectory from the time the agent leaves a stop (``v = v_ref +
  pose_gain (p_ref - p)``; the turn towards the reference axis), so an agent that left late
  or early flies the same path shifted in time; the safety projection and the separation
  filter act on it as on every other control;
- at a stop it holds the viewpoint for the planned time (separation wait and dwell). It
  leaves at once when it believes every landmark the stop is for done (someone else did
  them). At the end of the hold, when the stop is the plan's last view of some landmark it
  still lists, or a later stop of another UAV counts on what it saw here, it accesses the
  cloud first; then it keeps perceiving what the stop is the last view of while its
  estimates list it and it sees it (at most ``FOLLOW_EXTRA_FRACTION`` of the planned hold
  longer, ``FOLLOW_EXTRA_MIN_S`` at least), and flies on;
- after its last viewpoint the agent is past its list: the thesis rule (nearest unfinished
  landmark, after a sync) finishes what the cloud still lists -- what a lost or delayed UAV
  left, or what a stop could not finish -- and the agent goes home when the cloud says done.
  A landmark whose last view in the plan is another UAV's is left to it until the plan's
  time for it has passed (plus ``FOLLOW_DUE_GRACE_S``): when only such landmarks are open,
  the agent heads home and asks the cloud every ``RESYNC_S``, taking what a lost or delayed
  UAV has left once it is due (agents finishing early otherwise flew to landmarks the
  others' next stops were about to finish: panel field, 41 -> 44 s).
"""

from __future__ import annotations

import numpy as np

from planner.planners.inspection.config import GRADIENT, POSE, TRANSIT
from planner.planners.inspection.kinematics import _tangent
from planner.planners.inspection.switching import RESYNC_S, SwitchingMixin

OFF, LEG, STOP, WAIT = 0, 1, 2, 3
"""Follow phases: not following (thesis rule), flying a leg of the plan, holding a stop,
past the list waiting for the others' schedules (heading home)."""

FOLLOW_DUE_GRACE_S = 10.0
"""How long past the plan's time for a landmark (its last view's end) an agent past its list
leaves it to the UAV whose schedule finishes it, s (the followers run up to ~20 s ahead of
the plan on the open tower; a UAV lost or later than this has its landmarks taken)."""

FOLLOW_EXTRA_FRACTION = 1.0
"""Longest extension of a stop's hold, as a fraction of the planned hold, while the agent still
lists a landmark the stop is the plan's last view of and perceives it (beyond it, the thesis
rule picks the landmark up after the list)."""

FOLLOW_EXTRA_MIN_S = 2.0
"""Least such extension, s (a stop planned for a fraction of a second)."""


class FollowMixin(SwitchingMixin):
    """The plan-following part of :class:`InspectionTeam` (state lives there)."""

    tracks: list | None
    """Per agent, its PlanTrack or None (None: no agent follows a plan)."""
    follow_phase: np.ndarray
    """``(N,) int`` OFF, LEG or STOP."""
    follow_k: np.ndarray
    """``(N,) int`` the stop of the track flown to or held."""
    _follow_offset: np.ndarray
    """``(N,)`` simulation time minus plan time during a leg, s."""
    _stop_since: np.ndarray
    """``(N,)`` when the hold of the current stop began, s."""
    _stop_synced: np.ndarray
    """``(N,) bool`` the end-of-hold access of the current stop was asked for."""
    _extra_since: np.ndarray
    """``(N,)`` when the extension of the current hold began (NaN: none yet), s."""
    _due: np.ndarray | None
    """``(M,)`` the plan's time for each landmark (PlanTrack.due; None: no plan followed)."""
    _mine: np.ndarray
    """``(N, M) bool`` the landmarks each agent's own track is the plan's last view of."""

    def _init_follow(self, tracks) -> None:
        N = self.N
        self.tracks = None if tracks is None else list(tracks)
        self.follow_phase = np.full(N, OFF, dtype=np.int64)
        self.follow_k = np.zeros(N, dtype=np.int64)
        self._follow_offset = np.zeros(N)
        self._stop_since = np.zeros(N)
        self._stop_synced = np.zeros(N, dtype=bool)
        self._extra_since = np.full(N, np.nan)
        self._due = None
        self._mine = np.zeros((N, 0), dtype=bool)
        if self.tracks is None:
            return
        if len(self.tracks) != N:
            raise ValueError(f"tracks: need one per agent ({N}), got {len(self.tracks)}")
        for i, track in enumerate(self.tracks):
            if track is not None and len(track.arrive) > 2:  # some stop between take-off and landing
                self.follow_phase[i] = LEG
                self.follow_k[i] = 1
            if track is not None and self._due is None:
                self._due = np.asarray(track.due, dtype=np.float64)
        self._mine = np.zeros((N, self.M), dtype=bool)
        for i, track in enumerate(self.tracks):
            if track is not None and len(track.own):
                self._mine[i, np.concatenate(track.own).astype(np.int64)] = True

    def _follows(self, i: int) -> bool:
        """Agent ``i`` flies or holds a stop of its plan track."""
        return bool(self.follow_phase[i] != OFF)

    def _track(self, i: int):
        """Agent ``i``'s PlanTrack (it follows one)."""
        assert self.tracks is not None and self.tracks[i] is not None
        return self.tracks[i]

    def _reference(self, i: int, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(3,)`` and unit camera axis ``(3,)`` of agent ``i``'s track at plan time ``tau``."""
        track = self._track(i)
        p = np.array([np.interp(tau, track.t, track.p[:, k]) for k in range(3)])
        n = np.array([np.interp(tau, track.t, track.n[:, k]) for k in range(3)])
        return p, n / max(float(np.linalg.norm(n)), 1e-12)

    # ------------------------------------------------------------------ switching

    def _follow_switch(self, i: int) -> bool:
        """The follow rules of agent ``i`` for this step (see the module docstring); False
        when the agent does not follow (any more): the chapter 7 rules then act."""
        if not self._follows(i):
            return False
        if self.follow_phase[i] == WAIT:
            if self._since_access(i) >= RESYNC_S:
                self.sync_request[i] = True
            elif not self._wait_for_plan(i, start=False):
                self.follow_phase[i] = OFF  # something is due: the thesis rule takes it
                self.mode[i] = GRADIENT
                return False
            return True
        track = self._track(i)
        k = int(self.follow_k[i])
        if self.follow_phase[i] == LEG:
            if self.t - self._follow_offset[i] < track.arrive[k] - 1e-9:
                self.mode[i] = TRANSIT
                return True
            self._start_stop(i, k)
            return True
        landmarks, own = track.landmarks[k], track.own[k]
        if len(landmarks) and not (self.e_hat[i, landmarks] > 0).any():
            return self._depart(i)  # all it came for is done (by others, or sooner than planned)
        hold = float(track.leave[k] - track.arrive[k])
        if self.t - self._stop_since[i] < hold - 1e-9:
            return True
        open_own = own[self.e_hat[i, own] > 0]
        if not self._stop_synced[i] and (len(open_own) or bool(track.handoff[k])):
            # Tell the cloud what this stop saw and hear what the others did, then decide.
            self._stop_synced[i] = True
            self.sync_request[i] = True
            return True
        if len(open_own):
            extra = max(FOLLOW_EXTRA_MIN_S, FOLLOW_EXTRA_FRACTION * hold)
            j = int(self.target[i])
            if j < 0 or self.e_hat[i, j] <= 0:
                # The next landmark this stop is the last view of (the most still to do).
                self.target[i] = int(open_own[np.argmax(self.e_hat[i, open_own])])
                if np.isnan(self._extra_since[i]):
                    self._extra_since[i] = self.t
                return True  # its perception rate is measured in the next step
            if self.target_rate[i] > 0 and self.t - self._extra_since[i] < extra:
                return True  # keeps perceiving it
        return self._depart(i)

    def _start_stop(self, i: int, k: int) -> None:
        track = self._track(i)
        self.follow_phase[i] = STOP
        self._stop_since[i] = self.t
        self._stop_synced[i] = False
        self._extra_since[i] = np.nan
        self.target[i] = -1
        self.mode[i] = POSE
        self.rotating[i] = False
        self.routes[i] = None
        self.goal_p[i], self.goal_n[i] = track.stop_p[k], track.stop_n[k]

    def _depart(self, i: int) -> bool:
        """Agent ``i`` leaves its stop for the next one of its track; after its last viewpoint
        it stops following (returns False: the chapter 7 rules take it from here)."""
        track = self._track(i)
        k = int(self.follow_k[i])
        self.target[i] = -1
        self.routes[i] = None
        if k + 1 >= len(track.arrive) - 1:  # the next stop is the landing: the list is done
            self.follow_phase[i] = OFF
            self.mode[i] = GRADIENT
            if self.goals is not None and i < len(self.goals):
                self._goal_next[i] = len(self.goals[i])
            return False
        self._follow_offset[i] = self.t - float(track.leave[k])
        self.follow_k[i] = k + 1
        self.follow_phase[i] = LEG
        self.mode[i] = TRANSIT
        return True

    # ------------------------------------------------------------------ past the list

    def _pending(self, i: int) -> np.ndarray | None:
        """``(M,) bool`` landmarks another UAV's schedule than agent ``i``'s has yet to finish
        (within the grace); its own, left open by its stops, are its to take now."""
        if self._due is None:
            return None
        return (self._due + FOLLOW_DUE_GRACE_S > self.t) & ~self._mine[i]

    def _left_to_plan(self, i: int, open_: np.ndarray) -> np.ndarray:
        pending = self._pending(i)
        if pending is None or not (open_ & ~pending).any():
            return open_
        return open_ & ~pending

    def _wait_for_plan(self, i: int, start: bool = True) -> bool:
        """Whether agent ``i`` (past its list) has nothing to take but landmarks the others'
        schedules have yet to finish; ``start``: it then begins to wait (heads home)."""
        pending = self._pending(i)
        if pending is None or self.homing[i]:
            return False
        open_ = self.e_hat[i] > 0
        # Landmarks found to have no reachable pose are no work (NaN: not looked at yet).
        free = open_ & ~pending & ~(self.star_value <= 0)
        if free.any() or not (open_ & pending).any():
            return False
        if start and self.follow_phase[i] != WAIT:
            self.follow_phase[i] = WAIT
            self.target[i] = -1
            self.goal_p[i], self.goal_n[i] = self.homes[i], self.n[i].copy()
            self._aim(i)
        return True

    # ------------------------------------------------------------------ controls

    def _follow_controls(self, i: int, v: np.ndarray, ndot: np.ndarray) -> bool:
        """Agent ``i``'s velocity and turn rate on a leg of its track, written into ``v,
        ndot: (N, 3)`` (saturated by the caller); False when it is not on a leg."""
        if self.follow_phase[i] != LEG or self.routes[i] is not None or self.homing[i]:
            return False
        dt = self.config.dt
        tau = self.t - self._follow_offset[i]
        p_now, _ = self._reference(i, tau)
        p_next, n_next = self._reference(i, tau + dt)
        v[i] = (p_next - p_now) / dt + self.config.pose_gain * (p_now - self.p[i])
        ndot[i] = _tangent(self.n[i][None], (n_next - self.n[i])[None])[0] / dt
        # Not watched for stalls on a leg: the reference moves on every step (a leg around
        # the structure may lead away from the stop for a while).
        self._heading[i] = p_next
        return True
