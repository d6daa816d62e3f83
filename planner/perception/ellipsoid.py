"""The thesis chapter 7 perception model ("ellipsoid", seed eqs 7.21-7.22).

The sensor sees a landmark well when the landmark sits near a focal point at distance
``r`` in front of it. With ``d = q - p - r n`` (offset of the landmark from the focal
point) and ``s = d . n`` (how far beyond the focal point along the axis)::

    s > 0:   f = max(0, 1 - |d|^2 / R^2)                         (a ball of radius R)
    s <= 0:  f = max(0, 1 - s^2 / r^2 - (|d|^2 - s^2) / R^2)     (half-ellipsoid towards p)
    per = f * max(0, -n . m)

The incidence factor is ``max(0, -n . m)``, not the seed's ``max(0, n . m)``: normals ``m``
point out of the structure, so a camera looking at the surface frontally has ``n = -m``
(DESIGN.md §4.1). Properties of seed §7.2:

- P2: ``per = 0`` whenever ``|p - q| > r + R`` (``sensing_radius``), since ``|d| < R`` is
  needed for ``f > 0``;
- P3: ``per = 1`` at ``p* = q + r m``, ``n* = -m``; there ``dper_dp = 0`` and the Euclidean
  ``dper_dn = -m = n*`` is normal to the sphere, so its tangent projection vanishes;
- P1: both branches and their gradients agree across ``s = 0`` (the extra ``s^2`` term has
  zero value and slope there). The two ``max(0, .)`` clamps make the model only C^0 on the
  zero level set of ``f`` and on the plane ``n . m = 0``, where perception is already zero;
  the gradient returned there is the one-sided gradient from the zero side (zero).

The whole model reduces to three ``(N, K)`` dot-product fields (``q . n``, ``|q - p|^2``,
``n . m``) computed with matrix products, so no ``(N, K, 3)`` temporary is built until the
gradients are assembled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.perception._common import as_points, as_pose_arrays
from planner.scenario import check

__all__ = ["EllipsoidConfig", "Ellipsoid"]


@dataclass
class EllipsoidConfig:
    """Parameters of the thesis chapter 7 perception model (``0 < r < R``)."""

    r: float = 1.0
    """Distance from the sensor to its focal point along the camera axis, m; also the
    standoff of the optimal pose ``p* = q + r m``."""
    R: float = 2.0
    """Radius of the sensing ball around the focal point, m; must exceed ``r``."""

    def validate(self) -> None:
        check(self.r > 0, f"r: must be > 0, got {self.r}")
        check(self.R > 0, f"R: must be > 0, got {self.R}")
        check(self.r < self.R, f"r: must be < R, got r={self.r}, R={self.R}")


class Ellipsoid:
    """Thesis chapter 7 perception (see the module docstring)."""

    name = "ellipsoid"
    occludes = False

    def __init__(self, config: EllipsoidConfig | None = None, *, surface=None):
        self.config = config if config is not None else EllipsoidConfig()
        self.config.validate()
        self.r = float(self.config.r)
        self.R = float(self.config.R)
        self.sensing_radius = self.r + self.R
        # Extra curvature of the near half-ellipsoid: 1/r^2 - 1/R^2 > 0.
        self._c = 1.0 / self.r**2 - 1.0 / self.R**2

    # ------------------------------------------------------------------ fields

    def _fields(self, p, n, q, m):
        """The (N, K) scalar fields shared by value and evaluate."""
        # Shift to a local origin so |q - p|^2 from dot products keeps its precision far
        # from the frame origin.
        origin = p.mean(axis=0) if len(p) else np.zeros(3)
        p = p - origin
        q = q - origin
        nn = np.einsum("ij,ij->i", n, n)                            # (N,)
        pn = np.einsum("ij,ij->i", p, n)                            # (N,)
        wn = n @ q.T
        wn -= pn[:, None]                                           # (q - p) . n
        ww = -2.0 * (p @ q.T)
        ww += np.einsum("ij,ij->i", q, q)[None, :]
        ww += np.einsum("ij,ij->i", p, p)[:, None]                  # |q - p|^2
        np.maximum(ww, 0.0, out=ww)
        s = wn - self.r * nn[:, None]                               # d . n
        dd = ww - 2.0 * self.r * wn + (self.r**2) * nn[:, None]     # |d|^2
        s_neg = np.minimum(s, 0.0)
        f = 1.0 - dd / self.R**2 - self._c * s_neg * s_neg
        np.maximum(f, 0.0, out=f)
        inc = -(n @ m.T)
        np.maximum(inc, 0.0, out=inc)
        return p, q, f, inc, s_neg

    def value(self, p, n, q, m, *, visible=None) -> np.ndarray:
        """Perception ``(N, K)`` of landmarks ``q, m: (K, 3)`` from poses ``p, n: (N, 3)``."""
        p, n, q, m = as_pose_arrays(p, n, q, m)
        _, _, f, inc, _ = self._fields(p, n, q, m)
        per = f * inc
        if visible is not None:
            per *= visible
        return per

    def evaluate(self, p, n, q, m, *, visible=None):
        """Perception ``(N, K)`` and its Euclidean gradients ``dper_dp, dper_dn: (N, K, 3)``.

        ``visible: (N, K) bool`` (optional) multiplies everything; this model does not
        occlude by itself.
        """
        p, n, q, m = as_pose_arrays(p, n, q, m)
        p_loc, q_loc, f, inc, s_neg = self._fields(p, n, q, m)
        per = f * inc
        active = f > 0.0
        if visible is not None:
            vis = np.asarray(visible, dtype=bool)
            per *= vis
            inc = inc * vis
            active &= vis
        # f = 1 - |d|^2/R^2 - c min(s,0)^2 with d = q - p - r n, s = d.n:
        #   df/dp = (2/R^2) d + 2 c s_ n
        #   df/dn = (2r/R^2) d - 2 c s_ (d - r n)
        # Written as coefficient fields times (q - p) and n, expanded to q, p and n.
        g = np.where(active, inc, 0.0)
        alpha = g * (2.0 / self.R**2)
        beta = g * (2.0 * self._c) * s_neg
        gamma = g * (2.0 * self.r / self.R**2) - beta
        # dper_dp = alpha (q - p) + (beta - alpha r) n
        # dper_dn = gamma (q - p) + (beta r - gamma r) n - f [inc > 0] m
        f_inc = np.where(inc > 0.0, f, 0.0)
        coef_n_p = beta - self.r * alpha
        coef_n_n = self.r * (beta - gamma)
        dper_dp = _combine(alpha, q_loc, p_loc, coef_n_p, n)
        dper_dn = _combine(gamma, q_loc, p_loc, coef_n_n, n)
        dper_dn -= f_inc[:, :, None] * m[None, :, :]
        return per, dper_dp, dper_dn

    def optimal_pose(self, q, m) -> tuple[np.ndarray, np.ndarray]:
        """Best pose for each landmark: ``p* = q + r m``, ``n* = -m`` (both ``(K, 3)``)."""
        q = as_points(q, "q")
        m = as_points(m, "m")
        return q + self.r * m, -m


def _combine(a: np.ndarray, q: np.ndarray, p: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``a[i,k] (q[k] - p[i]) + b[i,k] n[i]`` as ``(N, K, 3)`` with few temporaries.

    ``a, b: (N, K)``, ``q: (K, 3)``, ``p, n: (N, 3)``.
    """
    out = a[:, :, None] * q[None, :, :]
    # a p_i + ... varies with k only through a and b: a (-p_i) + b n_i, per component.
    for c in range(3):
        out[:, :, c] += b * n[:, c, None] - a * p[:, c, None]
    return out
