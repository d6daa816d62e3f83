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

__all__ = ["Footprint6Config", "Footprint6", "OwnerSums"]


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

    def owner_sums(self, q: np.ndarray, m: np.ndarray) -> "OwnerSums":
        """A prepared evaluator of per-owner sums over the landmarks ``q, m: (M, 3)``
        (see :class:`OwnerSums`), the fast path of the coverage controller."""
        return OwnerSums(self, q, m)

    def optimal_pose(self, q: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Best pose per landmark: ``p* = q + D m`` (``(K, 3)``), ``n* = -m`` (``(K, 3)``)."""
        q = as_points(q, "q")
        m = as_points(m, "m")
        return q + self.D * m, -m


class OwnerSums:
    """Per-agent sums of the footprint and its gradients over the landmarks each agent
    owns, for a fixed landmark set -- the inner loop of the coverage controller.

    ``OwnerSums(model, q, m)`` with ``q, m: (M, 3)`` landmarks (outward normals); calling
    it with poses ``p, n: (N, 3)`` and the 0/1 ownership matrix ``onehot: (N, M)`` returns
    ``(8, N)``: row 0 the footprint sum of agent i, rows 1-3 its gradient w.r.t. ``p_i``,
    rows 4-6 the Euclidean gradient w.r.t. ``n_i``, row 7 the number of owned landmarks
    with ``f != 0`` (those not exactly at the optimum, see below).

    Same numbers as summing :meth:`Footprint6.evaluate_pairs` per owner, computed with a
    fixed number of numpy calls per step whatever M: the owner poses are gathered by one
    product with ``onehot``, every per-landmark quantity is written into one preallocated
    ``(R, M)`` block, one product with ``onehot.T`` sums the block per agent, and a
    constant ``(9, R)`` matrix combines the sums. The identities used: with
    ``w_j = c_i - q_j`` and ``u = n_i`` for every landmark j of agent i, ``sum_j
    dg/dw_j = 2 alpha sum w_j + beta sum (u.w_j / |w_j|) w_j + beta (sum |w_j|) u``.
    ``f == 0`` exactly iff both offsets are zero (``g >= (alpha - beta) |w|^2``), which is
    what row 7 tests. The instance holds work buffers: one per simulation, not
    thread-safe.
    """

    def __init__(self, model: "Footprint6", q: np.ndarray, m: np.ndarray):
        q = as_points(q, "q")
        m = as_points(m, "m")
        a, b, g, D = model.alpha, model.beta, model.gamma, model.D
        self.D = D
        self.frontal = g > 0
        n_lm = len(q)
        self._q = np.ascontiguousarray(q.T)
        # Rows of the per-landmark block H (summed per agent):
        #   0-2 w1, 3 |w1|^2, 4 |w1|, 5 |w1| u.w1, 6-8 (u.w1/|w1|) w1, 9-11 |w1| w1, 12 f != 0,
        # and with the frontal term (gamma > 0), w2 = p - (q + D m), u2 = -m:
        #   13-15 w2, 16 |w2|^2, 17 |w2| m.w2, 18-20 (m.w2/|w2|) w2, 21-23 |w2| m.
        rows = 24 if self.frontal else 13
        self._H = np.empty((rows, n_lm))
        self._T = np.empty((3, n_lm))              # scratch: u.w1, cosines, m.w2
        self._X = np.empty((12, n_lm))             # owner's [c; p; n; D n] per landmark
        self._PN = np.empty((0, 12))
        if self.frontal:
            self._qf = np.ascontiguousarray((q + D * m).T)
            self._m = np.ascontiguousarray(m.T)
        # out = L @ sums; then rows 1-6 get -(beta sum|w1|) [u; D u] (the only product of
        # a sum with the pose), row 8 carries beta sum|w1| for that.
        L = np.zeros((9, rows))
        L[0, 3], L[0, 5] = -a, -b
        for c in range(3):
            L[1 + c, c] = -2 * a                   # -sum dg1/dw ...
            L[1 + c, 6 + c] = -b
            L[4 + c, c] = -2 * a * D               # -(D sum dg1/dw + sum dg1/du)
            L[4 + c, 6 + c] = -b * D
            L[4 + c, 9 + c] = -b
        L[7, 12] = 1.0
        L[8, 4] = b
        if self.frontal:
            L[0, 16], L[0, 17] = -g * a, g * b     # -gamma (alpha |w2|^2 + beta |w2| u2.w2)
            for c in range(3):                     # -gamma sum dg2/dw
                L[1 + c, 13 + c] = -2 * g * a
                L[1 + c, 18 + c] = g * b
                L[1 + c, 21 + c] = g * b
        self._L = L

    def __call__(self, p: np.ndarray, n: np.ndarray, onehot: np.ndarray) -> np.ndarray:
        H, T, X = self._H, self._T, self._X
        if self._PN.shape[0] != len(p):
            self._PN = np.empty((len(p), 12))
        PN = self._PN
        PN[:, 3:6] = p
        PN[:, 6:9] = n
        np.multiply(n, self.D, out=PN[:, 9:12])
        np.add(p, PN[:, 9:12], out=PN[:, 0:3])         # focal points c = p + D n
        np.matmul(PN.T, onehot, out=X)                 # exact: one 1 per column
        w1 = H[0:3]
        np.subtract(X[0:3], self._q, out=w1)
        np.einsum("ij,ij->j", w1, w1, out=H[3])
        np.sqrt(H[3], out=H[4])
        np.einsum("ij,ij->j", w1, X[6:9], out=T[0])
        np.multiply(H[4], T[0], out=H[5])
        np.maximum(H[4], 1e-300, out=T[1])             # |w| > 0 unless w == 0 (then u.w == 0)
        np.divide(T[0], T[1], out=T[1])
        np.multiply(T[1], w1, out=H[6:9])
        np.multiply(H[4], w1, out=H[9:12])
        np.greater(H[3], 0.0, out=H[12])
        if self.frontal:
            w2 = H[13:16]
            np.subtract(X[3:6], self._qf, out=w2)
            np.einsum("ij,ij->j", w2, w2, out=H[16])
            np.sqrt(H[16], out=T[2])
            np.multiply(T[2], self._m, out=H[21:24])
            np.einsum("ij,ij->j", w2, self._m, out=T[0])
            np.multiply(T[2], T[0], out=H[17])
            np.maximum(T[2], 1e-300, out=T[1])
            np.divide(T[0], T[1], out=T[1])
            np.multiply(T[1], w2, out=H[18:21])
            np.logical_or(H[12], H[16], out=H[12])     # f != 0 iff some offset is non-zero
        out = self._L @ (H @ onehot.T)
        out[1:7] -= out[8] * PN.T[6:12]
        return out[:8]
