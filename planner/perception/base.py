"""The common interface of perception models.

A perception model maps agent poses and oriented landmarks to a perception value in
[0, 1] (thesis chapter 7; chapter 6's footprint is <= 0 instead) and its Euclidean
gradients::

    per, dper_dp, dper_dn = model.evaluate(p, n, q, m)

    p: (N, 3) float   agent positions
    n: (N, 3) float   unit camera axes
    q: (K, 3) float   landmark positions
    m: (K, 3) float   outward unit landmark normals
    per:     (N, K)    perception of landmark k by agent i
    dper_dp: (N, K, 3) gradient with respect to p_i
    dper_dn: (N, K, 3) Euclidean gradient with respect to n_i (controllers project it
                       onto the tangent plane of the sphere)

``sensing_radius`` bounds the support: per == 0 (and both gradients vanish) whenever
|p - q| > sensing_radius, which lets callers cull landmarks with a spatial index.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["PerceptionModel"]


@runtime_checkable
class PerceptionModel(Protocol):
    name: str
    sensing_radius: float

    def evaluate(
        self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def value(self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Perception only, ``(N, K)``; cheaper than :meth:`evaluate`."""
        ...

    def optimal_pose(self, q: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``p, n: (M, 3)`` the pose that perceives each landmark ``q, m: (M, 3)`` best,
        obstacles and limits ignored (the inspection planner's pose-mode start)."""
        ...
