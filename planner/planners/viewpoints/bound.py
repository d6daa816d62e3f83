"""Lower bounds on the mission makespan (the time until the last UAV is home).

Two bounds, for two problems:

``lower_bound_s`` -- valid for **any** planner that brings every landmark of ``q`` to C*
with ``N`` UAVs starting and ending at their homes, whatever its poses and motion (the
same speed and acceleration limits). It is the larger of

- *reach*: the landmark that is hardest to reach. A UAV perceives landmark j only within
  ``d_max`` (the model's sensing radius) of it; the UAV that gives j the most coverage
  (at least C*/N) spends that long within reach and must fly out at least
  ``L = |home - q_j| - d_max`` and back. Projected on the line to j, out-and-back from rest
  with ``|a| <= a_max`` takes at least ``2 t_free(L)``, ``t_free`` the time from rest over
  ``L`` with any final speed. Bound: ``max_j (min_i 2 t_free(L_ij) + C*/N)``;
- *work*: perception is at most 1 per landmark and zero beyond the camera's reach, so a
  pose perceives at most ``k_max`` landmarks at once, ``k_max`` the most landmarks in a
  ball of the diameter of the region a pose can perceive (the camera's cone of half-angle
  ``h`` up to ``d_max``: diameter ``d_max max(1, 2 sin h)``; a ball of ``2 d_max``
  otherwise) around any landmark (bounded above by a cell count, :func:`most_within`). The team needs ``M C*`` of coverage in total:
  ``N T k_max >= M C*``.

``stop_and_shoot_bound_s`` -- valid for the problem the ``viewpoints`` planner solves
(coverage counted only while hovering at candidate viewpoints): every cover costs at least
the set-cover LP value, where each viewpoint costs its dwell plus the shortest
rest-to-rest hop that can reach it (from its nearest other candidate or home); spread over
``N`` UAVs, plus the shortest rest-to-rest flight home from any useful candidate (every
UAV that works ends its mission with one, which no viewpoint's cost contains), and never
below the reach bound (computed in :mod:`planner.planners.viewpoints.run`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["free_end_time", "reach_bound", "work_bound", "most_within", "makespan_lower_bound", "perceivable_diameter"]


def free_end_time(length, v_max: float, a_max: float) -> np.ndarray:
    """Shortest time to fly ``length`` m from rest, any final speed."""
    L = np.maximum(np.asarray(length, dtype=np.float64), 0.0)
    return np.where(L >= v_max**2 / (2 * a_max), L / v_max + v_max / (2 * a_max), np.sqrt(2 * L / a_max))


def perceivable_diameter(model) -> float:
    """Diameter of the region one pose can perceive, m (see the module docstring)."""
    d_max = float(model.sensing_radius)
    half = getattr(model, "half_fov", None)
    if half is not None and half < math.pi / 2:
        return d_max * max(1.0, 2.0 * math.sin(half))
    return 2.0 * d_max


def reach_bound(q: np.ndarray, homes: np.ndarray, d_max: float, C_star: float, *, v_max: float, a_max: float) -> float:
    """``max_j (min_i 2 t_free(|h_i - q_j| - d_max)) + C*/N`` over landmarks ``q: (M, 3)``."""
    if len(q) == 0:
        return 0.0
    dist = np.linalg.norm(q[:, None, :] - homes[None, :, :], axis=2).min(axis=1)
    return float(2.0 * free_end_time(dist - d_max, v_max, a_max).max() + C_star / len(homes))


def most_within(q: np.ndarray, radius: float) -> int:
    """An upper bound on the most points of ``q: (M, 3)`` within ``radius`` of one of them:
    the largest count in a 3x3x3 block of cells of side ``radius`` (every such ball lies in
    the block around its centre's cell). Linear in M, unlike counting every ball."""
    cell = np.floor((q - q.min(axis=0)) / max(radius, 1e-9)).astype(np.int64)
    keys, counts = np.unique(cell, axis=0, return_counts=True)
    lookup = {tuple(k): c for k, c in zip(keys.tolist(), counts.tolist())}
    offsets = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)]
    best = 0
    for key in lookup:
        best = max(best, sum(lookup.get((key[0] + a, key[1] + b, key[2] + c), 0) for a, b, c in offsets))
    return best


def work_bound(q: np.ndarray, diameter: float, C_star: float, n_agents: int) -> float:
    """``M C* / (N k_max)``, ``k_max`` an upper bound on the landmarks within ``diameter``
    of a landmark (:func:`most_within`)."""
    if len(q) == 0:
        return 0.0
    return float(len(q) * C_star / (n_agents * max(most_within(q, diameter), 1)))


def makespan_lower_bound(q: np.ndarray, homes: np.ndarray, model, C_star: float, *, v_max: float, a_max: float) -> dict:
    """The any-planner bound for covering ``q`` (the reachable landmarks) with UAVs at
    ``homes: (N, 3)``: ``{"lower_bound_s", "reach_bound_s", "work_bound_s"}``."""
    reach = reach_bound(q, homes, float(model.sensing_radius), C_star, v_max=v_max, a_max=a_max)
    work = work_bound(q, perceivable_diameter(model), C_star, len(homes))
    return {"lower_bound_s": max(reach, work), "reach_bound_s": reach, "work_bound_s": work}
