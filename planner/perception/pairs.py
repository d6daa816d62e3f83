"""Compiled perception of one (pose, landmark) pair for the camera and ellipsoid models.

``pair_model_params(model)`` gives a model's kind code and parameters (None for any other
model, which keeps its numpy path); :func:`pair_value` is the scalar perception the compiled
kernels of the planners call per pair (the inspection planner's line search and gradients,
:mod:`planner.planners.inspection.kernels`; the viewpoint planner's perception matrix,
:mod:`planner.planners.viewpoints.candidates`), without occlusion, which callers ray cast for
the pairs that count. The numpy references are the models' ``value`` and ``evaluate``
(``tests/planner/test_jit.py`` holds them equal).
"""

from __future__ import annotations

import math

import numpy as np

from planner._jit import compiled

__all__ = ["PAIR_CAMERA", "PAIR_ELLIPSOID", "pair_model_params", "pair_value"]

PAIR_CAMERA = 0
PAIR_ELLIPSOID = 1


def pair_model_params(model) -> tuple[int, np.ndarray] | None:
    """``(kind, params)`` of the pair kernels for ``model``, or None when they do not
    compute it (another model, or a subclass that may change the formulas)."""
    module = type(model).__module__
    if module == "planner.perception.camera":
        # deferred: only the model in use is imported (this one is already loaded)
        from planner.perception.camera import Camera

        if type(model) is not Camera:
            return None
        tol = float(model.config.standoff_tolerance_m)
        band_lo, band_hi = model.standoff - tol, model.standoff + tol
        cos_fov, cos_inc = math.cos(model.half_fov), math.cos(model.max_incidence)
        return PAIR_CAMERA, np.array(
            [
                model.min_distance**2,
                model.max_distance**2,
                cos_fov**2,
                cos_inc**2,
                band_lo,
                band_hi,
                1.0 / (band_lo - model.min_distance),
                1.0 / (model.max_distance - band_hi),
                1.0 / (1.0 - cos_fov),
                1.0 / (1.0 - cos_inc),
            ]
        )
    if module == "planner.perception.ellipsoid":
        # deferred: as above
        from planner.perception.ellipsoid import Ellipsoid

        if type(model) is not Ellipsoid:
            return None
        return PAIR_ELLIPSOID, np.array([model.r, model.R, 1.0 / model.r**2 - 1.0 / model.R**2])
    return None


@compiled
def pair_value(kind, prm, px, py, pz, nx, ny, nz, qx, qy, qz, mx, my, mz):
    """Perception of the landmark ``(q, m)`` from the pose ``(p, n)`` (scalars)."""
    if kind == PAIR_CAMERA:
        wx, wy, wz = qx - px, qy - py, qz - pz
        rho2 = wx * wx + wy * wy + wz * wz
        if not (rho2 > prm[0] and rho2 < prm[1]):
            return 0.0
        along = wx * nx + wy * ny + wz * nz
        if not (along > 0.0 and along * along > prm[2] * rho2):
            return 0.0
        facing = -(wx * mx + wy * my + wz * mz)
        if not (facing > 0.0 and facing * facing > prm[3] * rho2):
            return 0.0
        rho = math.sqrt(rho2)
        x = 0.0
        if rho < prm[4]:
            x = (rho - prm[4]) * prm[6]
        elif rho > prm[5]:
            x = (rho - prm[5]) * prm[7]
        b_d = max(1.0 - x * x, 0.0)
        x = (1.0 - along / rho) * prm[8]
        b_a = max(1.0 - x * x, 0.0)
        x = (1.0 - facing / rho) * prm[9]
        b_i = max(1.0 - x * x, 0.0)
        return (b_d * b_d) * (b_a * b_a) * (b_i * b_i)
    r, R, c = prm[0], prm[1], prm[2]
    dx, dy, dz = qx - px - r * nx, qy - py - r * ny, qz - pz - r * nz
    s = min(dx * nx + dy * ny + dz * nz, 0.0)
    f = max(1.0 - (dx * dx + dy * dy + dz * dz) / (R * R) - c * (s * s), 0.0)
    return f * max(-(nx * mx + ny * my + nz * mz), 0.0)
