"""The camera's reach filter of the gradient flow's line search (kernels.camera_reach_kernel):
every landmark the camera perceives from a candidate pose is kept, and it does cut the list."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.perception import make_perception
from planner.perception.pairs import pair_model_params, pair_value
from planner.planners.inspection.kernels import camera_reach_kernel

CAMERA = {
    "model": "camera",
    "hfov_deg": 70.0,
    "vfov_deg": 52.0,
    "image_width_px": 4000,
    "standoff_m": 10.0,
    "min_distance_m": 5.0,
    "max_distance_m": 18.0,
    "max_incidence_deg": 70.0,
    "occlusion": False,
}
"""The turbine scenario's camera (its occlusion is the line-of-sight lists', not the pairs')."""


def _scene(seed: int, count: int = 4000):
    """A pose and landmarks around it out to 22 m, their normals mostly facing it."""
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 3, 3)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    q = p + rng.normal(size=(count, 3)) * rng.uniform(2.0, 22.0, (count, 1)) / math.sqrt(3)
    m = (p - q) / np.linalg.norm(p - q, axis=1, keepdims=True) + rng.normal(0, 0.8, (count, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    return rng, p, n, q, m


def _candidates(rng, p, n, reach, turn, count):
    """Poses within ``reach`` m of ``p`` (a quarter of them at exactly that distance) with
    axes within ``turn`` rad of ``n`` (a quarter at exactly that angle)."""
    u = rng.normal(size=(count, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = np.where(np.arange(count) % 4 == 0, reach, rng.uniform(0, reach, count))
    axis = np.cross(n, rng.normal(size=(count, 3)))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.where(np.arange(count) % 4 == 1, turn, rng.uniform(0, turn, count))
    # Rodrigues about an axis orthogonal to n: n cos + (axis x n) sin.
    nn = n[None] * np.cos(ang)[:, None] + np.cross(axis, n[None]) * np.sin(ang)[:, None]
    return p[None] + r[:, None] * u, nn


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "python"])
def test_reach_filter_keeps_every_landmark_a_candidate_pose_perceives(seed, compiled):
    kind, prm = pair_model_params(make_perception(CAMERA))
    rng, p, n, q, m = _scene(seed)
    lm = np.arange(len(q), dtype=np.int64)
    reach, turn = 0.6, 0.16  # the turbine's v_max dt and omega_max dt
    kernel = camera_reach_kernel.get() if compiled else camera_reach_kernel.function
    if compiled:
        pytest.importorskip("numba")
    sel = np.empty(len(lm), dtype=np.int64)
    count = kernel(prm, *p, *n, q, m, lm, 0, len(lm), reach, math.cos(turn), sel)
    kept = set(sel[:count].tolist())
    assert list(sel[:count]) == sorted(kept)  # in list order
    cp, cn = _candidates(rng, p, n, reach, turn, 300)
    seen = set()
    for x, a in zip(np.vstack([p[None], cp]), np.vstack([n[None], cn])):
        for j in range(len(q)):
            if pair_value.function(kind, prm, *x, *a, *q[j], *m[j]) > 0:
                seen.add(j)
    assert len(seen) > 50  # the candidates perceive plenty
    assert seen <= kept  # none of them is filtered out
    assert count < 0.5 * len(lm)  # and the filter does cut the list


def test_reach_filter_keeps_everything_when_the_reach_is_too_long_to_bound():
    kind, prm = pair_model_params(make_perception(CAMERA))
    _, p, n, q, m = _scene(3, count=200)
    lm = np.arange(10, 150, dtype=np.int64)
    sel = np.empty(len(lm), dtype=np.int64)
    count = camera_reach_kernel.function(prm, *p, *n, q, m, lm, 5, 100, 2.6, 1.0, sel)
    assert count == 95 and np.array_equal(sel[:count], lm[5:100])
