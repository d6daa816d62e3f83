"""A polyline flown within speed and acceleration limits (planner.planners.timed_path), checked
by finite differences of its samples (planner.metrics.path_dynamics) and by distances to the
polyline's segments computed here."""

import math

import numpy as np
import pytest

from planner.metrics import path_dynamics
from planner.planners.timed_path import timed_polyline


def _distance_to_polyline(q: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(Q,)`` distance from ``q: (Q, 3)`` to the segments of ``points: (W, 3)``."""
    best = np.full(len(q), np.inf)
    for a, b in zip(points[:-1], points[1:]):
        ab = b - a
        denom = float(ab @ ab)
        s = np.zeros(len(q)) if denom == 0 else np.clip((q - a) @ ab / denom, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(q - (a + s[:, None] * ab), axis=1))
    return best


def _random_polyline(rng: np.random.Generator) -> np.ndarray:
    W = int(rng.integers(2, 9))
    points = rng.normal(size=(W, 3)) * rng.choice([0.05, 1.0, 10.0, 60.0])
    if W >= 3 and rng.random() < 0.3:
        points[2] = points[0]  # turning back on itself
    if W >= 3 and rng.random() < 0.3:
        points[1] = points[0]  # a repeated vertex
    return points


@pytest.mark.parametrize("seed", range(6))
def test_random_polylines_stay_within_the_limits_and_near_the_polyline(seed):
    rng = np.random.default_rng(seed)
    for _ in range(40):
        points = _random_polyline(rng)
        v_max, a_max = rng.uniform(0.5, 6.0), rng.uniform(0.3, 5.0)
        dt = float(rng.choice([0.05, 0.2, 0.5, 1.0]))
        path = timed_polyline(points, v_max=v_max, a_max=a_max, dt=dt, max_cut=0.02)
        speed, accel, _ = path_dynamics(path.t, path.p)
        assert speed <= v_max * (1 + 1e-9)
        assert accel <= a_max * (1 + 1e-9)
        assert np.all(np.diff(path.t) > 0)
        assert np.all(np.diff(path.t) <= dt + 1e-9)
        np.testing.assert_allclose(path.p[0], points[0])
        np.testing.assert_allclose(path.p[-1], points[-1])
        assert np.all(_distance_to_polyline(path.p, points) <= 0.02 + 1e-9)
        # Every vertex is passed at a sample, within the cut of it.
        at = np.searchsorted(path.t, path.t_vertex)
        np.testing.assert_allclose(path.t[at], path.t_vertex)
        assert np.all(np.linalg.norm(path.p[at] - points, axis=1) <= 0.02 + 1e-9)
        assert np.all(np.diff(path.t_vertex) >= 0)
        assert path.t[-1] == pytest.approx(path.duration)
        np.testing.assert_allclose(path.progress[-1], path.progress.max())


def test_a_straight_line_is_the_trapezoid():
    v_max, a_max, length = 3.0, 2.0, 40.0
    path = timed_polyline(np.array([[0.0, 0, 0], [length, 0, 0]]), v_max=v_max, a_max=a_max, dt=0.1)
    a = 0.98 * a_max  # planned at 98 % of the limit
    assert path.duration == pytest.approx(length / v_max + v_max / a, rel=1e-9)
    assert path.progress[-1] == pytest.approx(length)


def test_a_fine_circle_is_flown_at_full_speed_and_a_corner_is_nearly_a_stop():
    v_max, a_max, radius = 3.0, 2.0, 13.0  # v^2 / r = 0.69 < 0.8 a_max
    phi = np.linspace(0.0, 2 * math.pi, 721)
    ring = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.zeros_like(phi)])
    path = timed_polyline(ring, v_max=v_max, a_max=a_max, dt=0.1)
    circumference = float(np.sum(np.linalg.norm(np.diff(ring, axis=0), axis=1)))
    # Speeding up and slowing down with what the turn leaves of a_max (planned at 98 %).
    along = math.sqrt((0.98 * a_max) ** 2 - (v_max**2 / radius) ** 2)
    assert path.duration == pytest.approx(circumference / v_max + v_max / along, rel=2e-3)
    # A right angle: two rest-to-rest legs, up to the crawl through its 2 cm arc.
    corner = np.array([[0.0, 0, 0], [20.0, 0, 0], [20.0, 0, 20.0]])
    path = timed_polyline(corner, v_max=v_max, a_max=a_max, dt=0.1)
    legs = 2 * (20.0 / v_max + v_max / (0.98 * a_max))
    assert legs - 0.1 < path.duration < legs + 0.5
    middle = np.searchsorted(path.t, path.t_vertex[1])
    passing = np.linalg.norm(path.p[middle + 1] - path.p[middle - 1]) / (path.t[middle + 1] - path.t[middle - 1])
    assert passing < 0.5


def test_a_longer_duration_slows_the_same_flight_down():
    points = np.array([[0.0, 0, 0], [10.0, 0, 0], [10.0, 10.0, 5.0]])
    fast = timed_polyline(points, v_max=3.0, a_max=2.0, dt=0.2)
    slow = timed_polyline(points, v_max=3.0, a_max=2.0, dt=0.2, duration=2 * fast.duration)
    assert slow.duration == pytest.approx(2 * fast.duration)
    speed, accel, _ = path_dynamics(slow.t, slow.p)
    assert speed <= 1.5 + 1e-9 and accel <= 0.5 + 1e-9
    np.testing.assert_allclose(slow.t_vertex, 2 * fast.t_vertex)


def test_a_single_point_holds_for_the_duration():
    path = timed_polyline(np.array([[1.0, 2, 3], [1.0, 2, 3]]), v_max=3.0, a_max=2.0, dt=0.2, duration=4.0)
    assert path.duration == 4.0
    np.testing.assert_allclose(path.p, [[1.0, 2, 3], [1.0, 2, 3]])
    np.testing.assert_allclose(path.t_vertex, [0.0, 0.0])
