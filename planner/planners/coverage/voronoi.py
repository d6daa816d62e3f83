"""Distance of a state from a generalized Voronoi tessellation (definition 6.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.planners.coverage.objective import Ascent, CoverageObjective, _rownorm


@dataclass
class VoronoiResiduals:
    """How far a configuration is from a generalized Voronoi tessellation (def. 6.1)."""

    grad_position: np.ndarray
    """(N,) |dGamma/dp_i| (6.11a)."""
    grad_orientation: np.ndarray
    """(N,) |n_i x dGamma/dn_i| = |omega_i| of the unit-gain flow (6.11b)."""
    misassigned: int
    """Number of landmarks whose owner is not (one of) their best perceiver(s) (6.11c)."""
    perceived: np.ndarray
    """(N,) owned landmarks each agent perceives (f != 0), to normalise the gradient
    residuals (see :attr:`Ascent.perceived`)."""

    @property
    def grad_position_per_landmark(self) -> float:
        """max_i |dGamma/dp_i| / max(1, perceived_i)."""
        return float(np.max(self.grad_position / np.maximum(self.perceived, 1)))

    @property
    def grad_orientation_per_landmark(self) -> float:
        """max_i |n_i x dGamma/dn_i| / max(1, perceived_i)."""
        return float(np.max(self.grad_orientation / np.maximum(self.perceived, 1)))

    def gradients_within(self, *, tol_position: float, tol_orientation: float) -> bool:
        return self.grad_position_per_landmark <= tol_position and self.grad_orientation_per_landmark <= tol_orientation

    def is_tessellation(self, *, tol_position: float, tol_orientation: float) -> bool:
        """All three conditions of def. 6.1 hold within the (per-landmark) tolerances."""
        return self.misassigned == 0 and self.gradients_within(
            tol_position=tol_position, tol_orientation=tol_orientation
        )

    def to_dict(self) -> dict:
        return {
            "grad_position": self.grad_position.tolist(),
            "grad_orientation": self.grad_orientation.tolist(),
            "grad_position_per_landmark": self.grad_position_per_landmark,
            "grad_orientation_per_landmark": self.grad_orientation_per_landmark,
            "misassigned": int(self.misassigned),
        }


def count_misassigned(F: np.ndarray, cols: np.ndarray | None, owner: np.ndarray) -> int:
    """Landmarks some agent perceives strictly better than their owner (6.11c violations);
    ``F: (N, K)`` perception of the landmarks ``cols`` (None: all), ``owner: (M,)``."""
    own_cols = owner if cols is None else owner[cols]
    best = F.max(axis=0)
    mine = F[own_cols, np.arange(F.shape[1])]
    # Relative slack so that ties up to rounding are not counted.
    return int(np.count_nonzero(best > mine + 1e-12 * (1.0 + np.abs(best))))


def _residuals(
    objective: CoverageObjective, p, n, owner, asc: Ascent, *, dense: tuple | None = None
) -> VoronoiResiduals:
    cols, F = dense if dense is not None else objective.dense(p, n)
    return VoronoiResiduals(
        grad_position=_rownorm(asc.grad_p),
        grad_orientation=_rownorm(asc.grad_n),
        misassigned=count_misassigned(F, cols, owner),
        perceived=asc.perceived,
    )


def voronoi_residuals(
    p: np.ndarray,
    n: np.ndarray,
    q: np.ndarray,
    m: np.ndarray,
    owner: np.ndarray,
    model,
    *,
    objective: CoverageObjective | None = None,
) -> VoronoiResiduals:
    """Residuals of definition 6.1 for poses ``p, n: (N, 3)``, landmarks ``q, m: (M, 3)`` and
    partition ``owner: (M,) int`` under ``model``.

    Gradients are those of the full objective (6.36) of ``objective`` (barriers included)
    when given, else of the footprint sum alone.
    """
    p = np.asarray(p, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    owner = np.asarray(owner, dtype=np.int64)
    if objective is None:
        objective = CoverageObjective(q, m, model)
    asc = objective.ascent(p, n, owner, objective.barriers(p))
    return _residuals(objective, p, n, owner, asc)
