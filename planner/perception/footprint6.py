"""The anisotropic camera footprint of the coverage chapter (thesis eq. 6.10).

For an agent at ``p`` with camera axis ``x`` and a landmark at ``q`` whose *inward* normal
is ``phi = -m``::

    g(p, u, q) = |w|^2 (alpha + beta u.w / |w|),   w = p + D u - q     (g = 0 at w = 0)
    f          = -g(p, x, q) - gamma g(p, phi, q)

The first term is smallest when the landmark sits on the line of sight at distance ``D``
(the factor ``alpha + beta u.w/|w|`` is ``alpha - beta`` in front of the camera and
``alpha + beta`` behind it); the second rewards standing on the landmark's outward normal,
so that the surface is seen frontally. ``f <= 0`` everywhere and ``f == 0`` exactly at
``p = q + D m`` with ``x = -m`` (with ``gamma = 0`` the orientation of the landmark is
ignored and every ``p = q - D x`` is optimal). ``f`` is C^1: ``|w| u.w`` has a zero
gradient at ``w = 0``.

Unlike the chapter 7 models, the footprint is negative and has unbounded support (it is
radially unbounded from below, as the coverage convergence proof needs), so
``sensing_radius`` is ``inf`` and callers cannot cull landmarks by distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.perception._common import as_points, as_pose_arrays
from planner.scenario import check

__all__ = ["Footprint6Config", "Footprint6"]


@dataclass
class Footprint6Config:
    """Parameters of the chapter 6 footprint (eq. 6.10)."""

    D: float = 1.0
    """Preferred viewing distance along the camera axis, m."""
    alpha: float = 2.1
    """Isotropic weight of the squared offset from the focal point (> beta). The seed's
    contour plot (Fig. 6.2) uses 2.1."""
    beta: float = 1.9
    """Anisotropic weight (0 < beta < alpha): penalty difference between a landmark behind
    the focal point and one in front of it. The seed's Fig. 6.2 uses 1.9."""
    gamma: float = 1.0
    """Weight of the frontal-view term (>= 0); 0 ignores landmark orientation (planar
    scenes, points without normals)."""

    def validate(self) -> None:
        check(math.isfinite(self.D) and self.D > 0, f"D: must be > 0, got {self.D}")
        check(self.beta > 0, f"beta: must be > 0, got {self.beta}")
        check(self.alpha > self.beta, f"alpha: must be > beta = {self.beta}, got {self.alpha}")
        check(self.gamma >= 0, f"gamma: must be >= 0, got {self.gamma}")


def _g_and_grad(w: np.ndarray, u: np.ndarray, alpha: float, beta: float, *, grad: bool):
    """Anisotropic penalty ``g`` of offsets ``w: (3, ...)`` along directions ``u: (3, ...)``
    (broadcast; coordinates on the FIRST axis, which keeps every operation on contiguous
    rows and is about twice as fast for the small arrays of a control step).

    Returns ``g (...)`` and, with ``grad``, ``dg_dw (3, ...)`` (``u`` held fixed) and the
    explicit derivative with respect to ``u``, ``dg_du (3, ...)``.
    """
    sq = np.einsum("i...,i...->...", w, w)
    r = np.sqrt(sq)
    uw = np.einsum("i...,i...->...", w, u) if u.shape == w.shape else (w * u).sum(axis=0)
    g = alpha * sq + beta * r * uw
    if not grad:
        return g, None, None
    # d(|w| u.w)/dw = (u.w) w/|w| + |w| u; the first part -> 0 as w -> 0 (|u.w|/|w| <= 1).
    coef = 2 * alpha + beta * (uw / np.where(r > 0, r, 1.0))
    br = beta * r
    dg_dw = coef * w + br * u
    dg_du = br * w
    return g, dg_dw, dg_du


class Footprint6:
    """Chapter 6 footprint ``f(p, x; q, m) <= 0`` with the common perception interface.

    ``evaluate(p, n, q, m)`` takes ``p: (N, 3)`` positions, ``n: (N, 3)`` unit camera axes
    (the seed's ``x_i``), ``q: (K, 3)`` landmark positions and ``m: (K, 3)`` OUTWARD unit
    normals, and returns ``f (N, K)``, ``df_dp (N, K, 3)`` and the Euclidean
    ``df_dn (N, K, 3)`` (not projected onto the sphere's tangent plane).
    """

    name = "footprint6"
    sensing_radius = math.inf
    """Unbounded support: the footprint is negative everywhere and decays without limit."""
    occludes = False

    def __init__(self, config: Footprint6Config | None = None, *, surface=None, **params):
        if config is None:
            config = Footprint6Config(**params)
        elif params:
            raise TypeError("pass either a Footprint6Config or keyword parameters, not both")
        config.validate()
        self.config = config
        self.D = float(config.D)
        self.alpha = float(config.alpha)
        self.beta = float(config.beta)
        self.gamma = float(config.gamma)

    def __repr__(self) -> str:
        return f"Footprint6(D={self.D}, alpha={self.alpha}, beta={self.beta}, gamma={self.gamma})"

    def _footprint(self, w1, n, w2, m, *, grad: bool):
        """Footprint of broadcast offsets, coordinates first (``(3, ...)``): ``w1`` focal
        point minus landmark, ``n`` camera axes, ``w2`` position minus the landmark's
        frontal point, ``m`` outward normals. Gradients are ``(3, ...)``."""
        g1, dg1_dw, dg1_du = _g_and_grad(w1, n, self.alpha, self.beta, grad=grad)
        f = -g1
        if grad:
            df_dp = -dg1_dw
            df_dn = -(self.D * dg1_dw + dg1_du)
        if self.gamma > 0:
            g2, dg2_dw, _ = _g_and_grad(w2, -m, self.alpha, self.beta, grad=grad)
            f = f - self.gamma * g2
            if grad:
                df_dp = df_dp - self.gamma * dg2_dw
        return (f, df_dp, df_dn) if grad else f

    def _dense(self, p, n, q, m, *, grad: bool):
        p, n, q, m = as_pose_arrays(p, n, q, m)
        pt, nt, qt, mt = p.T[:, :, None], n.T[:, :, None], q.T[:, None, :], m.T[:, None, :]
        w1 = (pt + self.D * nt) - qt
        w2 = pt - (qt + self.D * mt) if self.gamma > 0 else None
        out = self._footprint(w1, nt, w2, mt, grad=grad)
        if not grad:
            return out
        f, df_dp, df_dn = out
        return f, np.moveaxis(df_dp, 0, -1), np.moveaxis(df_dn, 0, -1)

    def evaluate(self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *,
                 visible: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f (N, K), df_dp (N, K, 3), df_dn (N, K, 3))``; ``visible`` is ignored (no
        occlusion in this model)."""
        return self._dense(p, n, q, m, grad=True)

    def value(self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *,
              visible: np.ndarray | None = None) -> np.ndarray:
        """Footprint only, ``(N, K)``."""
        return self._dense(p, n, q, m, grad=False)

    def _pairs(self, p, n, q, m, *, grad: bool, coords_first: bool):
        if not coords_first:
            p, n, q, m = p.T, n.T, q.T, m.T
        w1 = p + self.D * n - q
        w2 = p - (q + self.D * m) if self.gamma > 0 else None
        out = self._footprint(w1, n, w2, m, grad=grad)
        if not grad or coords_first:
            return out
        return out[0], out[1].T, out[2].T

    def evaluate_pairs(self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *,
                       coords_first: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Footprint of aligned pairs: ``p, n, q, m: (P, 3)`` (row k = agent pose k with
        landmark k). Returns ``f (P,)``, ``df_dp (P, 3)``, ``df_dn (P, 3)`` -- what a
        controller needs when each landmark is scored only by its owner. With
        ``coords_first`` every input and gradient is ``(3, P)`` instead (the fast layout)."""
        return self._pairs(p, n, q, m, grad=True, coords_first=coords_first)

    def value_pairs(self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *,
                    coords_first: bool = False) -> np.ndarray:
        """Footprint of aligned pairs, ``(P,)`` (inputs ``(3, P)`` with ``coords_first``)."""
        return self._pairs(p, n, q, m, grad=False, coords_first=coords_first)

    def optimal_pose(self, q: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best pose per landmark: ``p* = q + D m`` (``(K, 3)``), ``n* = -m`` (``(K, 3)``)."""
        q = as_points(q, "q")
        m = as_points(m, "m")
        return q + self.D * m, -m
