"""Compiled kernels of the inspection team's view bookkeeping (:mod:`planner._jit`): the
landmarks in sensing range of an agent, and the rays of the line-of-sight refresh.

- :func:`ball_kernel`: the landmarks within the culling radius of one agent, in increasing
  order, optionally only those it believes unfinished (reference: the team's
  ``PointIndex.query_ball_point`` -- scipy's ``cKDTree`` sorts the lists of a multi-point
  query -- followed by its ``e_hat > 0`` filter);
- :func:`sight_rays_kernel` and :func:`sight_visible_kernel`: the float32 rays that
  :meth:`planner.geometry.surface.SurfaceQuery.visible` casts for the (agent, landmark)
  pairs of a refresh, built from the pair lists directly, and the visibility from the hit
  distances (reference: ``visible`` itself, the same float64 expressions in the same order,
  so the same float32 rays and the same answers).

Why (cProfile of the turbine at 20,000 landmarks x 6 UAVs, thesis rule): the KD-tree's ball
queries returned Python lists of a few thousand indices each, 1.1 ms a query with their
conversion, 0.9 s of the run; the rays of the line-of-sight refreshes (1.5 M over the run)
spent 0.5 s in numpy's gathers, norms and casts around open3d's ``cast_rays``.
"""

from __future__ import annotations

import math

from planner._jit import compiled

__all__ = ["ball_kernel", "sight_rays_kernel", "sight_visible_kernel"]


@compiled
def ball_kernel(q, px, py, pz, r2, e_row, open_only, out):
    """``out[:count]`` (returned count): the indices ``j`` of ``q (M, 3)``, increasing, with
    ``|q[j] - p|^2 <= r2`` and, when ``open_only``, ``e_row[j] > 0``."""
    count = 0
    for j in range(q.shape[0]):
        dx, dy, dz = q[j, 0] - px, q[j, 1] - py, q[j, 2] - pz
        if dx * dx + dy * dy + dz * dz <= r2 and (not open_only or e_row[j] > 0):
            out[count] = j
            count += 1
    return count


@compiled
def sight_rays_kernel(p, agents, sizes, q, cand, origin, rays, length, ok):
    """The rays of the pairs ``(agents[k], cand[s_k .. s_k + sizes[k] - 1])`` (``cand`` the
    agents' lists one after the other): per pair ``length[r]`` the distance from the agent
    at ``p`` to the landmark ``q[cand[r]]``, ``ok[r]`` whether it exceeds 1e-12, and for
    those ``rays[:count]`` (float32, in the frame shifted by ``origin``: start, unit
    direction). Returns the count of rays."""
    r, count = 0, 0
    for k in range(agents.shape[0]):
        i = agents[k]
        ax, ay, az = p[i, 0], p[i, 1], p[i, 2]
        for _ in range(sizes[k]):
            j = cand[r]
            dx, dy, dz = q[j, 0] - ax, q[j, 1] - ay, q[j, 2] - az
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            length[r] = d
            ok[r] = d > 1e-12
            if ok[r]:
                rays[count, 0] = ax - origin[0]
                rays[count, 1] = ay - origin[1]
                rays[count, 2] = az - origin[2]
                rays[count, 3] = dx / d
                rays[count, 4] = dy / d
                rays[count, 5] = dz / d
                count += 1
            r += 1
    return count


@compiled
def sight_visible_kernel(t_hit, length, ok, margin, out):
    """``out (R,) bool``: nothing blocks the pair's ray (``t_hit`` the hit distances of the
    rays of the ``ok`` pairs, in order; a hit within ``margin`` of the landmark does not
    count), from what :func:`sight_rays_kernel` built."""
    count = 0
    for r in range(length.shape[0]):
        frac = math.inf
        if ok[r]:
            frac = t_hit[count] / length[r]
            count += 1
            if not math.isfinite(frac) or frac >= 1.0:
                frac = math.inf
        out[r] = not (frac * length[r] < length[r] - margin)
