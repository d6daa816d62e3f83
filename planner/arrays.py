"""Small array helpers that keep the planning path off numpy's slow corners."""

from __future__ import annotations

import numpy as np

__all__ = ["unique_values"]


def unique_values(a: np.ndarray) -> np.ndarray:
    """``(K,)`` the sorted distinct values of ``a`` (any shape; integers, or floats without
    NaN), as ``np.unique(a)``. Not ``np.unique`` itself: its first plain call imports
    ``numpy.ma`` (~15 ms of CPU, a twentieth of a thesis plan process)."""
    flat = np.sort(np.asarray(a).ravel())
    if len(flat) < 2:
        return flat
    return flat[np.r_[True, flat[1:] != flat[:-1]]]
