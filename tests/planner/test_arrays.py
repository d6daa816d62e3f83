"""planner.arrays: the helpers give numpy's answers."""

from __future__ import annotations

import numpy as np

from planner.arrays import unique_values


def test_unique_values_are_numpys():
    rng = np.random.default_rng(0)
    cases = [
        rng.integers(0, 50, (300, 3)),  # faces
        rng.integers(-5, 5, 7),
        rng.normal(size=40).round(1),
        np.array([3]),
        np.zeros(0, dtype=np.int64),
        np.array([[2, 2], [2, 2]]),
    ]
    for a in cases:
        ours = unique_values(a)
        assert ours.dtype == a.dtype and np.array_equal(ours, np.unique(a))
    assert len(unique_values(cases[0])) < cases[0].size  # repeats were dropped
