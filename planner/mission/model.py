"""The time-parametrised mission of one UAV (:class:`Mission`) and its motion model."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from planner.mission.angles import camera_heading, gimbal_pitch
from planner.mission.config import HOME, LAND
from planner.mission.profile import leg_position


@dataclass
class Mission:
    """The time-parametrised mission of one UAV (all its sorties, in flight order).

    Waypoint arrays (``W`` waypoints): ``p: (W, 3)`` positions (local ENU, m), ``n: (W, 3)``
    unit camera axes, ``kind: (W,) int`` (index into :data:`WAYPOINT_KINDS`), ``sortie: (W,)
    int``, ``photo: (W,) bool`` (take one photo on arrival), ``t: (W,)`` arrival times (s
    from the first take-off), ``hold: (W,)`` waiting time after arrival (s), ``speed: (W,)``
    cruise speed of the leg that ends at the waypoint (``speed[0] = 0``), ``v_junction: (W,)``
    speed when passing the waypoint. ``home: (3,)`` is the take-off point on the ground.
    """

    uav: int
    p: np.ndarray
    n: np.ndarray
    kind: np.ndarray
    sortie: np.ndarray
    photo: np.ndarray
    t: np.ndarray
    hold: np.ndarray
    speed: np.ndarray
    v_junction: np.ndarray
    home: np.ndarray
    ground_z: float
    a_max: float
    extra: dict = field(default_factory=dict)
    """Free-form information (source sample indices, ...)."""
    j_max: float = math.inf
    """Jerk limit (m/s^3) of the legs' speed profiles (:mod:`planner.mission.profile`;
    infinite: trapezoids)."""

    def __len__(self) -> int:
        return len(self.p)

    # ---------------------------------------------------------------- derived arrays

    @property
    def heading(self) -> np.ndarray:
        """``(W,)`` ENU yaw of the camera axis (rad, counter-clockwise from east)."""
        return camera_heading(self.n)

    @property
    def pitch(self) -> np.ndarray:
        """``(W,)`` gimbal pitch (rad, negative looking down)."""
        return gimbal_pitch(self.n)

    @property
    def altitude(self) -> np.ndarray:
        """``(W,)`` height above home (m)."""
        return self.p[:, 2] - self.ground_z

    @property
    def leg_length(self) -> np.ndarray:
        """``(W,)`` length of the leg ending at each waypoint (``[0] = 0``)."""
        out = np.zeros(len(self.p))
        out[1:] = np.linalg.norm(np.diff(self.p, axis=0), axis=1)
        return out

    @property
    def path_length(self) -> float:
        """Flown distance (m)."""
        return float(self.leg_length.sum())

    @property
    def n_sorties(self) -> int:
        return int(self.sortie.max()) + 1 if len(self.sortie) else 0

    def sortie_slice(self, k: int) -> slice:
        """Index range of sortie ``k`` in the waypoint arrays."""
        idx = np.flatnonzero(self.sortie == k)
        return slice(int(idx[0]), int(idx[-1]) + 1)

    def sortie_times(self) -> np.ndarray:
        """``(S,)`` flight time (s) of each sortie, take-off to touchdown."""
        out = []
        for k in range(self.n_sorties):
            sl = self.sortie_slice(k)
            out.append(self.t[sl.stop - 1] - (self.t[sl.start] + self.hold[sl.start]))
        return np.asarray(out)

    @property
    def flight_time(self) -> float:
        """Airborne time (s), all sorties."""
        return float(self.sortie_times().sum())

    @property
    def duration(self) -> float:
        """Time (s) from the first take-off to the last touchdown (turnarounds included)."""
        return float(self.t[-1]) if len(self.t) else 0.0

    def sortie_mission(self, k: int) -> "Mission":
        """Sortie ``k`` alone (indices restart at 0, times keep the mission clock)."""
        return self.subset(self.sortie_slice(k))

    def subset(self, sl: slice) -> "Mission":
        arrays = {
            f.name: getattr(self, f.name)[sl]
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), np.ndarray) and f.name != "home"
        }
        return dataclasses.replace(self, **arrays)

    def flown_waypoints(self) -> np.ndarray:
        """Indices of the airborne waypoints (all but the ``home`` / ``land`` ground points):
        what formats that take off and land by themselves (DJI, Litchi) are given."""
        return np.flatnonzero(~np.isin(self.kind, (HOME, LAND)))

    def airborne_leg(self) -> np.ndarray:
        """``(W,) bool``: the leg ending at each waypoint is flown (not a ground wait)."""
        out = np.ones(len(self.p), dtype=bool)
        out[0] = False
        out[1:] &= ~((self.kind[:-1] == LAND) & (self.kind[1:] == HOME))
        return out

    # ---------------------------------------------------------------- motion

    def state_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position ``(G, 3)``, airborne flag ``(G,)`` and index of the current (or next)
        waypoint ``(G,)`` at times ``t: (G,)``, following each leg's jerk-limited profile.

        Leg ``k`` (waypoint ``k-1`` to ``k``) runs from ``t[k-1] + hold[k-1]`` to ``t[k]``;
        before the first and after the last waypoint the UAV is on the ground at home.
        """
        t = np.asarray(t, dtype=np.float64)
        W = len(self.t)
        if W == 1:
            return np.repeat(self.p[:1], len(t), 0), np.zeros(len(t), dtype=bool), np.zeros(len(t), dtype=int)
        depart = self.t + self.hold
        k = np.clip(np.searchsorted(self.t, t, side="right"), 1, W - 1)
        waiting = t < depart[k - 1]
        tau = np.clip(t - depart[k - 1], 0.0, None)
        T = np.maximum(self.t[k] - depart[k - 1], 1e-12)
        L = np.linalg.norm(self.p[k] - self.p[k - 1], axis=1)
        s = leg_position(
            np.minimum(tau, T), T, L, self.v_junction[k - 1], self.v_junction[k], self.speed[k], self.a_max, self.j_max
        )
        frac = np.where(L > 1e-12, np.clip(s / np.maximum(L, 1e-12), 0.0, 1.0), 1.0)
        frac = np.where(waiting, 0.0, frac)
        pos = self.p[k - 1] + frac[:, None] * (self.p[k] - self.p[k - 1])
        ground_wp = np.isin(self.kind, (HOME, LAND))
        airborne = np.where(waiting, ~ground_wp[k - 1], self.airborne_leg()[k])
        before, after = t < self.t[0], t >= self.t[-1]
        pos[before], pos[after] = self.p[0], self.p[-1]
        airborne &= ~before & ~after
        return pos, airborne, k
