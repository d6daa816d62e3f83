"""Compiled per-agent kernels of the chapter 7 controllers (:mod:`planner._jit`).

Each is the scalar version of a numpy method that stays the reference
(``tests/planner/test_jit.py`` holds them equal): at the thesis sizes (4 agents) the numpy
versions are dominated by the per-call overhead of small arrays.

- :func:`separation_kernel`: the cyclic projection of
  :meth:`planner.planners.inspection.motion.MotionMixin._separation_filter` (agents are
  independent: each one's velocity is projected on its own neighbours' half-spaces).
"""

from __future__ import annotations

import math

import numpy as np

from planner._jit import compiled

__all__ = ["separation_kernel", "SEPARATION_PASSES", "SEPARATION_TOL"]

SEPARATION_PASSES = 8
"""Passes of the cyclic projection (it converges in 1-3 with a few neighbours)."""
SEPARATION_TOL = 1e-9
"""An agent's projection stops after a pass whose largest cut is at most this, m/s."""


@compiled
def separation_kernel(p, pts, v, share, sep_safe, kappa, v_max, out):
    """``out (N, 3)``: ``v (N, 3)`` of the agents at ``p (N, 3)`` projected on the
    half-spaces ``closing speed to pts[k] <= share[i, k] kappa (dist - sep_safe)`` of every
    other point ``pts (K, 3)`` (the first N are the agents themselves) in reach, then
    saturated at ``v_max``."""
    N = p.shape[0]
    K = pts.shape[0]
    for i in range(N):
        vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
        for _ in range(SEPARATION_PASSES):
            worst = 0.0
            for k in range(K):
                if k == i:
                    continue
                dx, dy, dz = p[i, 0] - pts[k, 0], p[i, 1] - pts[k, 1], p[i, 2] - pts[k, 2]
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                if not dist - sep_safe < v_max / (kappa * share[i, k]):
                    continue
                inv = 1.0 / max(dist, 1e-12)
                ux, uy, uz = dx * inv, dy * inv, dz * inv
                allowed = share[i, k] * kappa * max(dist - sep_safe, 0.0)
                cut = max(-(ux * vx + uy * vy + uz * vz) - allowed, 0.0)
                vx += cut * ux
                vy += cut * uy
                vz += cut * uz
                worst = max(worst, cut)
            if worst <= SEPARATION_TOL:
                break
        speed2 = vx * vx + vy * vy + vz * vz
        scale = 1.0
        if speed2 > v_max * v_max:
            scale = v_max / math.sqrt(speed2)
        out[i, 0], out[i, 1], out[i, 2] = vx * scale, vy * scale, vz * scale
    return out


def separation_numpy(p, pts, v, share, sep_safe, kappa, v_max):
    """The numpy reference of :func:`separation_kernel` (same arithmetic, vectorised over
    agents, each agent stopping after its own converged pass)."""
    N = len(p)
    diff = p[:, None, :] - pts[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    dist[np.arange(N), np.arange(N)] = np.inf
    allowed = share * kappa * np.maximum(dist - sep_safe, 0.0)
    u = diff / np.maximum(dist, 1e-12)[:, :, None]
    u[~np.isfinite(dist)] = 0.0
    v = np.array(v, dtype=np.float64)
    in_reach = np.isfinite(dist) & (dist - sep_safe < v_max / (kappa * share))
    cols = np.flatnonzero(in_reach.any(axis=0))
    live = np.ones(N, dtype=bool)
    for _ in range(SEPARATION_PASSES):
        worst = np.zeros(N)
        for k in cols:
            closing = -(u[:, k, 0] * v[:, 0] + u[:, k, 1] * v[:, 1] + u[:, k, 2] * v[:, 2])
            cut = np.where(in_reach[:, k] & live, np.maximum(closing - allowed[:, k], 0.0), 0.0)
            v += cut[:, None] * u[:, k]
            worst = np.maximum(worst, cut)
        live &= worst > SEPARATION_TOL
        if not live.any():
            break
    speed = np.sqrt(np.einsum("ij,ij->i", v, v))
    scale = np.where(speed > v_max, v_max / np.maximum(speed, 1e-300), 1.0)
    return v * scale[:, None]
