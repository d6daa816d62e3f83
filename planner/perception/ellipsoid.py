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


import numpy as np

from planner.schema import param, section
from planner.perception._common import as_points, as_pose_arrays
from planner.scenario import check

__all__ = ["EllipsoidConfig", "Ellipsoid"]

# Below this fraction of non-zero pairs the gradients are assembled on those pairs only
# (gather/scatter); above it on the full (N, K) grid. Measured cross-over: about 0.2.
_SPARSE_FRACTION = 0.2


@section
class EllipsoidConfig:
    """Parameters of the thesis chapter 7 perception model (``0 < r < R``)."""

    r: float = param(default=1.0, unit="m", gt=0, le=1000)
    """Distance from the sensor to its focal point along the camera axis, m; also the
    standoff of the optimal pose ``p* = q + r m``."""
    R: float = param(default=2.0, unit="m", gt=0, le=1000)
    """Radius of the sensing ball around the focal point, m; must exceed ``r``."""

    def validate(self) -> None:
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
        """The ``(N, K)`` scalar fields shared by value and evaluate.

        Returns ``focal (N, 3)`` and ``q (K, 3)`` in a local frame, ``f``, the clamped
        incidence ``inc`` and ``s_neg = min(s, 0)``.
        """
        # d = q - focal with focal = p + r n, so |d|^2 and s = d.n come from matrix
        # products. Shifting to a local origin keeps |d|^2 = |q|^2 - 2 q.focal + |focal|^2
        # precise far from the frame origin.
        origin = p.mean(axis=0) if len(p) else np.zeros(3)
        focal = p + self.r * n - origin
        q = q - origin
        dd = focal @ q.T
        dd *= -2.0
        dd += np.einsum("ij,ij->i", q, q)[None, :]
        dd += np.einsum("ij,ij->i", focal, focal)[:, None]  # |d|^2
        s_neg = n @ q.T
        s_neg -= np.einsum("ij,ij->i", focal, n)[:, None]  # s = d . n
        np.minimum(s_neg, 0.0, out=s_neg)
        f = dd
        f *= -1.0 / self.R**2
        f += 1.0
        f -= self._c * (s_neg * s_neg)
        np.maximum(f, 0.0, out=f)
        inc = n @ m.T
        np.negative(inc, out=inc)
        np.maximum(inc, 0.0, out=inc)
        return focal, q, f, inc, s_neg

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
        focal, q_loc, f, inc, s_neg = self._fields(p, n, q, m)
        if visible is not None:
            inc = inc * np.asarray(visible, dtype=bool)
        per = f * inc
        # f = 1 - |d|^2/R^2 - c min(s,0)^2 with d = q - p - r n, s = d.n, so
        #   df/dp = (2/R^2) d + 2 c s_ n,   df/dn = (2r/R^2) d - 2 c s_ (d - r n),
        # and d max(0, -n.m)/dn = -m. Gradients vanish wherever per does (both clamps sit
        # at zero there), so after culling only part of the pairs needs work.
        idx = np.flatnonzero(per)
        if len(idx) < _SPARSE_FRACTION * per.size:
            dper_dp, dper_dn = self._gradients_sparse(idx, per.shape, focal, n, q_loc, m, f, inc, s_neg)
        else:
            dper_dp, dper_dn = self._gradients_dense(focal, n, q_loc, m, f, inc, s_neg)
        return per, dper_dp, dper_dn

    def _gradients_sparse(self, idx, shape, focal, n, q, m, f, inc, s_neg):
        """Gradients on the listed flat pair indices ``idx``; zero elsewhere."""
        n_agents, n_landmarks = shape
        dper_dp = np.zeros((n_agents * n_landmarks, 3))
        dper_dn = np.zeros((n_agents * n_landmarks, 3))
        if len(idx):
            i, k = np.divmod(idx, n_landmarks)
            f_a, inc_a, s_a = f.ravel()[idx], inc.ravel()[idx], s_neg.ravel()[idx]
            n_a = n[i]
            d = q[k] - focal[i]
            alpha = (2.0 / self.R**2) * inc_a[:, None]
            beta = (2.0 * self._c * inc_a * s_a)[:, None]
            dper_dp[idx] = alpha * d + beta * n_a
            dper_dn[idx] = (self.r * alpha - beta) * d + (self.r * beta) * n_a - f_a[:, None] * m[k]
        return dper_dp.reshape(n_agents, n_landmarks, 3), dper_dn.reshape(n_agents, n_landmarks, 3)

    def _gradients_dense(self, focal, n, q, m, f, inc, s_neg):
        """Gradients on every pair, one coordinate at a time ((N, K) temporaries only).

        With alpha = (2/R^2) inc, beta = 2 c s_ inc and d = q - focal::

            dper_dp = alpha d + beta n
            dper_dn = r dper_dp - beta d - f m
        """
        inc_live = np.where(f > 0.0, inc, 0.0)
        f_live = np.where(inc > 0.0, f, 0.0)
        beta = inc_live * s_neg
        beta *= 2.0 * self._c
        alpha = 2.0 / self.R**2
        dper_dp = np.empty(f.shape + (3,))
        dper_dn = np.empty(f.shape + (3,))
        tmp = np.empty(f.shape)
        for c in range(3):
            d_c = q[:, c] - focal[:, c, None]
            out_p = dper_dp[:, :, c]
            np.multiply(inc_live, d_c, out=tmp)
            np.multiply(tmp, alpha, out=out_p)
            np.multiply(beta, n[:, c, None], out=tmp)
            out_p += tmp
            out_n = dper_dn[:, :, c]
            np.multiply(out_p, self.r, out=out_n)
            np.multiply(beta, d_c, out=d_c)
            out_n -= d_c
            np.multiply(f_live, m[:, c], out=tmp)
            out_n -= tmp
        return dper_dp, dper_dn

    def optimal_pose(self, q, m) -> tuple[np.ndarray, np.ndarray]:
        """Best pose for each landmark: ``p* = q + r m``, ``n* = -m`` (both ``(K, 3)``)."""
        q = as_points(q, "q")
        m = as_points(m, "m")
        return q + self.r * m, -m
