"""Measure what a set of trajectories actually covers, with a perception model.

Every planner's trajectories (and the orbit baseline's) are scored the same way: the
cumulated coverage of landmark j is the time integral of its perception along every UAV's
trajectory, ``c_j = sum_i integral per(p_i(t), n_i(t), q_j, m_j) dt`` — the quantity the
chapter 7 inspection drives to ``C*``. Occlusion is included when the model has it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["sample_weights", "cumulated_coverage"]


def sample_weights(t: np.ndarray) -> np.ndarray:
    """Time each sample stands for (trapezoidal rule): ``t: (T,)`` -> ``(T,)`` seconds."""
    t = np.asarray(t, dtype=np.float64)
    if len(t) < 2:
        return np.zeros(len(t))
    dt = np.diff(t)
    w = np.zeros(len(t))
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def cumulated_coverage(trajectories, q: np.ndarray, m: np.ndarray, model, *,
                       tree: cKDTree | None = None, max_step: float | None = None) -> np.ndarray:
    """Cumulated coverage ``(M,)`` of landmarks ``q, m: (M, 3)`` over ``trajectories``.

    ``trajectories``: iterable of objects with ``t (T,)``, ``p (T, 3)``, ``n (T, 3)``
    (:class:`planner.scenario.AgentTrajectory`). ``model``: a perception model
    (:mod:`planner.perception`). Samples are first resampled so that no step exceeds
    ``max_step`` seconds (default: no resampling). Landmarks beyond the model's sensing
    radius of a sample are culled with a KD-tree, so the cost is proportional to the
    landmarks actually in view.
    """
    q = np.asarray(q, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    coverage = np.zeros(len(q))
    if len(q) == 0:
        return coverage
    tree = tree or cKDTree(q)
    radius = float(model.sensing_radius)
    if not np.isfinite(radius):
        radius = float(np.linalg.norm(np.ptp(q, axis=0))) + 1.0
    for traj in trajectories:
        t, p, n = _resample(np.asarray(traj.t), np.asarray(traj.p), np.asarray(traj.n), max_step)
        w = sample_weights(t)
        keep = w > 0
        neighbours = tree.query_ball_point(p[keep], r=radius)
        for pk, nk, wk, idx in zip(p[keep], n[keep], w[keep], neighbours):
            if not idx:
                continue
            idx = np.asarray(idx)
            per = model.value(pk[None], nk[None], q[idx], m[idx])[0]
            coverage[idx] += wk * np.clip(per, 0.0, None)
    return coverage


def _resample(t, p, n, max_step):
    if max_step is None or len(t) < 2:
        return t, p, n
    dt = np.diff(t)
    sub = np.maximum(1, np.ceil(dt / max_step).astype(int))
    if (sub == 1).all():
        return t, p, n
    seg = np.repeat(np.arange(len(dt)), sub)
    frac = (np.arange(len(seg)) - np.repeat(np.cumsum(sub) - sub, sub)) / np.repeat(sub, sub)
    t_new = np.concatenate([t[seg] + frac * dt[seg], t[-1:]])
    p_new = np.concatenate([p[seg] + frac[:, None] * (p[seg + 1] - p[seg]), p[-1:]])
    n_new = n[seg] + frac[:, None] * (n[seg + 1] - n[seg])
    n_new /= np.maximum(np.linalg.norm(n_new, axis=1, keepdims=True), 1e-12)
    n_new = np.concatenate([n_new, n[-1:]])
    return t_new, p_new, n_new


def trajectory_clearance(surface, p: np.ndarray, *, step: float = 0.25) -> float:
    """Minimum distance to ``surface`` over the polyline ``p: (T, 3)`` (samples and segments)."""
    if surface is None or len(p) == 0:
        return math.inf
    if len(p) == 1:
        return float(surface.distance(p)[0])
    # Skip zero-length segments (hovering) -- their samples are checked by the others.
    a, b = p[:-1], p[1:]
    moving = np.linalg.norm(b - a, axis=1) > 1e-9
    vals = [surface.distance(p).min()]
    if moving.any():
        vals.append(surface.segment_min_distance(a[moving], b[moving], step=step).min())
    return float(min(vals))
