"""The compiled motion step of one team: its parameters and structure built once, and the
calls into :mod:`planner.planners.inspection.move_kernel` at every step.

The numpy ``MotionMixin._move`` is the reference (the ``PLANNER_JIT=0`` path, tested equal
in ``tests/planner/planners/test_inspection_reference.py``). Two ways to call the kernels:

- **whole**: no structure, or a mesh whose closest points are in compiled code too (a small
  mesh, or the closest-point hierarchy of a larger one such as the turbine's:
  ``SurfaceQuery._closest_mesh``); :func:`move_kernel` does the whole step in one call.
- **phases**: a structure queried outside the kernels (a point cloud, a mesh without its
  closest-point hierarchy; the velocity filter only): the phase kernels :func:`move_kernel` is
  made of, with ``surface.closest`` between them in the numpy method's batches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from planner.geometry.surface import SurfaceQuery
from planner.planners.inspection.move_kernel import (
    MOVE_PARAMS,
    command_kernel,
    keepers_idle_kernel,
    move_kernel,
    project_floor_kernel,
    project_fix_kernel,
    slide_step_kernel,
)

if TYPE_CHECKING:
    from planner.planners.inspection.state import TeamState

__all__ = ["CompiledMove"]

_KAPPA = MOVE_PARAMS.index("kappa")

Keepers = Callable[[np.ndarray, np.ndarray | None], None]
"""``keepers(p_old, others)``: the numpy displacement and acceleration keepers with the
velocity update (motion ``_keepers``)."""


def _others_array(others: np.ndarray | None) -> np.ndarray:
    """``(K, 3)`` float UAVs outside the team (``(0, 3)``: none), as the kernels take them."""
    if others is None or len(others) == 0:
        return np.zeros((0, 3))
    return np.ascontiguousarray(others, dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True)
class CompiledMove:
    """The compiled motion step of one team (:meth:`for_team`), flown by :meth:`step`."""

    whole: bool
    """:func:`move_kernel` does the whole step (else the phase kernels)."""
    mesh: tuple
    """The structure as :func:`move_kernel` reads it (an empty mesh when not in ``whole``)."""
    prm: np.ndarray
    """``(len(MOVE_PARAMS),)`` the step's parameters."""
    kernels: tuple[Callable, ...]
    """move, command, slide-step, floor projection, projection fix and keepers kernels."""

    @classmethod
    def for_team(cls, team: TeamState, kappa: float) -> CompiledMove | None:
        """The compiled step for ``team`` (``kappa``: its approach rate to the safety
        shell, motion ``_approach_rate``), or None when the numpy ``_move`` runs:
        ``PLANNER_JIT=0``, a one-agent team (an agent process of a distributed run:
        importing numba would pause a process that must heartbeat from its first step), or
        the radial barrier on a structure queried outside the kernels."""
        surface = team.surface
        # The mesh whose closest points the surface answers in compiled code (a small mesh, or
        # the closest-point hierarchy of a larger one whose rays go to open3d). A surface with
        # distances of its own (a point cloud's, its raw points too) keeps the phases unless
        # its mesh is small, as before the hierarchy of larger meshes.
        small = None
        if surface is not None:
            kind = type(surface)
            own = kind.distance is SurfaceQuery.distance and kind.closest is SurfaceQuery.closest
            small = getattr(surface, "_closest_mesh" if own else "_small", None)
        whole = surface is None or small is not None
        if not (move_kernel.enabled and team.N > 1 and (whole or team.config.safety_filter == "velocity")):
            return None
        if surface is not None and small is not None:
            mesh = (*small._kernel_mesh, small.normals, np.asarray(surface.origin, dtype=np.float64))
        else:  # no structure, or one queried outside the kernels: an empty mesh of the same types
            z3, zi = np.zeros((1, 3)), np.zeros(1, dtype=np.int64)
            mesh = (z3, z3, z3, z3, z3, zi, zi, zi, zi, zi, z3, np.zeros(3))
        cfg, veh = team.config, team.vehicle
        dt = cfg.dt
        jerk_max = veh.j_max if cfg.jerk_max is None else cfg.jerk_max
        acc_mode = 0.0 if not cfg.limit_acceleration else (1.0 if jerk_max <= 0 else 2.0)
        values = {
            "dt": dt,
            "v_max": veh.v_max,
            "a_max": veh.a_max,
            "acc_mode": acc_mode,
            "tau": max(dt, 2.0 * veh.a_max / jerk_max) if acc_mode == 2.0 else dt,
            "jerk_dt": jerk_max * dt if acc_mode == 2.0 else 0.0,
            "d_safe": team.d_safe,
            "sep_safe": team.sep_safe,
            "barrier_width": cfg.barrier_width,
            "barrier_gain": cfg.barrier_gain,
            "radial": float(cfg.safety_filter == "barrier"),
            "velocity_filter": float(cfg.safety_filter == "velocity"),
            "kappa": kappa,
            "has_floor": float(team.floor is not None),
            "floor": 0.0 if team.floor is None else float(team.floor),
            "has_surface": float(team.surface is not None),
            "has_band": float(team.band is not None),
            "band_lo": -1.0 if team.band is None else team.band[0],
            "band_hi": 1.0 if team.band is None else team.band[1],
            "turn_limit": veh.omega_max * dt,
        }
        kernels = (
            move_kernel,
            command_kernel,
            slide_step_kernel,
            project_floor_kernel,
            project_fix_kernel,
            keepers_idle_kernel,
        )
        prm = np.array([float(values[k]) for k in MOVE_PARAMS])
        return cls(whole, mesh, prm, tuple(k.get() for k in kernels))

    def step(
        self,
        team: TeamState,
        v: np.ndarray,
        ndot: np.ndarray,
        others: np.ndarray | None,
        keepers: Keepers,
    ) -> None:
        """One motion step of every agent of ``team`` (``v, ndot (N, 3)`` the commands),
        without the landing test; ``keepers`` for the steps where the phase kernels leave
        them work."""
        if self.whole:
            self._whole(team, v, ndot, others)
        else:
            self._phases(team, v, ndot, others, keepers)

    def _whole(self, team: TeamState, v: np.ndarray, ndot: np.ndarray, others: np.ndarray | None) -> None:
        p, n = np.empty_like(team.p), np.empty_like(team.n)
        velocity, acceleration = np.empty_like(team.velocity), np.empty_like(team.acceleration)
        self.kernels[0](
            team.p,
            team.n,
            np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(ndot, dtype=np.float64),
            _others_array(others),
            team.mode,
            team._heading,
            team._d_lb,
            team.velocity,
            team.acceleration,
            self.mesh,
            self.prm,
            p,
            n,
            velocity,
            acceleration,
        )
        team.p, team.n, team.velocity, team.acceleration = p, n, velocity, acceleration

    def _phases(
        self,
        team: TeamState,
        v: np.ndarray,
        ndot: np.ndarray,
        others: np.ndarray | None,
        keepers: Keepers,
    ) -> None:
        """The phase kernels with the closest points between them, then the numpy
        displacement and acceleration keepers when they have work (rarely: they query the
        structure themselves)."""
        _, command_kernel_, slide_step_kernel_, project_floor_kernel_, project_fix_kernel_, keepers_idle_kernel_ = (
            self.kernels
        )
        prm, surface = self.prm, team.surface
        assert surface is not None  # whole-step kernels otherwise
        others_ = _others_array(others)
        N = team.N
        near_d, near_c, ahead_c = np.empty(N), np.empty((N, 3)), np.empty((N, 3))
        command = command_kernel_(
            team.p,
            np.ascontiguousarray(v, dtype=np.float64),
            others_,
            team.mode,
            team._heading,
            team._d_lb,
            team.velocity,
            team.acceleration,
            near_d,  # not read: no radial barrier here
            near_c,
            prm,
            np.empty((N, 3)),
        )
        kappa = prm[_KAPPA]
        near = np.flatnonzero(team._d_lb < team.d_safe + team.vehicle.v_max / kappa)
        if len(near):
            # One query for both points, as the numpy method makes it.
            d, c, _ = surface.closest(np.vstack([team.p[near], team.p[near] + command[near] / kappa]))
            near_d[near], near_c[near], ahead_c[near] = d[: len(near)], c[: len(near)], c[len(near) :]
        p_old = team.p
        p, n = np.empty_like(p_old), np.empty_like(team.n)
        slide_step_kernel_(
            p_old,
            team.n,
            command,
            np.ascontiguousarray(ndot, dtype=np.float64),
            team._d_lb,
            near_d,
            near_c,
            ahead_c,
            prm,
            p,
            n,
        )
        team.p, team.n = p, n
        check, moved = np.empty(N, dtype=np.int64), np.empty((N, 3))
        for _ in range(3):
            changed, count = project_floor_kernel_(p, team._d_lb, prm, check)
            if count:
                d, c, normal = surface.closest(p[check[:count]])
                d, c, normal = (np.ascontiguousarray(x, dtype=np.float64) for x in (d, c, normal))
            else:
                d, c, normal = near_d, near_c, ahead_c  # not read
            fixed = project_fix_kernel_(p, others_, team.mode, check, count, d, c, normal, team._d_lb, prm, moved)
            if not (changed or fixed):
                break
        velocity, acceleration = np.empty((N, 3)), np.empty((N, 3))
        if keepers_idle_kernel_(p_old, team.p, team.mode, team.velocity, prm, velocity, acceleration):
            team.velocity, team.acceleration = velocity, acceleration
        else:
            keepers(p_old, others)
