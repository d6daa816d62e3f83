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
    ``(N, 8)``: column 0 the footprint sum of agent i, columns 1-3 its gradient w.r.t.
    ``p_i``, 4-6 the Euclidean gradient w.r.t. ``n_i``, 7 the number of owned landmarks
    with ``f != 0`` (those not exactly at the optimum, see below).

    Same numbers as summing :meth:`Footprint6.evaluate_pairs` per owner, computed with a
    fixed, small number of numpy calls whatever M (a control step is dominated by call
    overhead at the thesis sizes): one product with ``onehot`` gathers each landmark's
    owner pose into a preallocated ``(R, M)`` block, every per-landmark quantity is
    written into that block in place (two dot products per einsum, two scaled offsets per
    multiply), one product with ``onehot.T`` sums the block per agent and a constant
    ``(R, 8)`` matrix combines the sums. It uses that every landmark j of agent i has the
    same ``u = n_i``: ``sum_j dg/dw_j = 2 alpha sum w_j + beta sum (u.w_j/|w_j|) w_j + beta
    sum |w_j| u``. ``f == 0`` exactly iff both offsets are zero (``g >= (alpha - beta)
    |w|^2``), which is what row 7 counts. The instance holds work buffers: one per
    simulation, not thread-safe.
    """

    def __init__(self, model: "Footprint6", q: np.ndarray, m: np.ndarray):
        q = as_points(q, "q")
        m = as_points(m, "m")
        a, b, g, D = model.alpha, model.beta, model.gamma, model.D
        self.D = D
        self.frontal = g > 0
        n_lm = len(q)
        # Block rows: 0-2 u (gathered n), 3-5 w1 = c - q (gathered focal point c = p + D n,
        # minus q in place); with the frontal term also 6-8 w2 = p - (q + D m) and 9-11 m.
        # Then scalar rows from s0: u.w1, |w1|^2, |w1| u.w1, cos1 = u.w1/|w1|, |w1|,
        # cos1 w1 (3), |w1| w1 (3), f != 0, |w1| u (3); frontal: |w2|^2, m.w2, |w2| m.w2,
        # cos2 = m.w2/|w2|, |w2|, cos2 w2 (3), |w2| m (3). Rows from 3 on are summed.
        s0 = 12 if self.frontal else 6
        rows = s0 + (26 if self.frontal else 15)
        H = self._H = np.zeros((rows, n_lm))
        self._q = np.ascontiguousarray(q.T)
        self._gather = H[0:9] if self.frontal else H[0:6]
        self._PN = np.empty((0, 9 if self.frontal else 6))
        v = {}
        v["w1"], v["uw1_block"] = H[3:6], H[0:6].reshape(2, 3, n_lm)
        v["dots1"], v["uw1"], v["sq1"], v["ruw1"] = H[s0:s0 + 2], H[s0], H[s0 + 1], H[s0 + 2]
        v["cos1"], v["r1"], v["cr1"] = H[s0 + 3], H[s0 + 4], H[s0 + 3:s0 + 5, None, :]
        v["cw1_rw1"] = H[s0 + 5:s0 + 11].reshape(2, 3, n_lm)
        v["perc"], v["ru"] = H[s0 + 11], H[s0 + 12:s0 + 15]
        if self.frontal:
            H[9:12] = m.T
            self._qf = np.ascontiguousarray((q + D * m).T)
            v["w2"], v["m"], v["w2m_block"] = H[6:9], H[9:12], H[6:12].reshape(2, 3, n_lm)
            f0 = s0 + 15
            v["dots2"], v["sq2"], v["mw2"], v["rmw2"] = H[f0:f0 + 2], H[f0], H[f0 + 1], H[f0 + 2]
            v["cos2"], v["r2"], v["cw2"], v["rm"] = H[f0 + 3], H[f0 + 4], H[f0 + 5:f0 + 8], H[f0 + 8:f0 + 11]
        self._v = v
        self._summed = H[3:]
        # out = L @ (per-agent sums of rows 3..): columns are block rows minus 3.
        L = np.zeros((8, rows - 3))
        c = lambda row: row - 3                                       # noqa: E731
        L[0, c(s0 + 1)], L[0, c(s0 + 2)] = -a, -b                     # -(alpha |w1|^2 + beta |w1| u.w1)
        for k in range(3):
            for row, (kp, kn) in {3 + k: (-2 * a, -2 * a * D),       # -sum dg1/dw, -(D sum dg1/dw + sum dg1/du)
                                  s0 + 5 + k: (-b, -b * D),
                                  s0 + 12 + k: (-b, -b * D),
                                  s0 + 8 + k: (0.0, -b)}.items():
                L[1 + k, c(row)] += kp
                L[4 + k, c(row)] += kn
        L[7, c(s0 + 11)] = 1.0
        if self.frontal:
            f0 = s0 + 15
            L[0, c(f0)], L[0, c(f0 + 2)] = -g * a, g * b              # -gamma (alpha |w2|^2 + beta |w2| u2.w2)
            for k in range(3):                                        # -gamma sum dg2/dw, u2 = -m
                L[1 + k, c(6 + k)] = -2 * g * a
                L[1 + k, c(f0 + 5 + k)] = g * b
                L[1 + k, c(f0 + 8 + k)] = g * b
        self._LT = np.ascontiguousarray(L.T)

    def __call__(self, p: np.ndarray, n: np.ndarray, onehot: np.ndarray) -> np.ndarray:
        v = self._v
        if self._PN.shape[0] != len(p):
            self._PN = np.empty((len(p), self._PN.shape[1]))
        PN = self._PN
        np.multiply(n, self.D, out=PN[:, 3:6])
        PN[:, 3:6] += p                                 # focal points c = p + D n
        PN[:, 0:3] = n
        if self.frontal:
            PN[:, 6:9] = p
        np.matmul(PN.T, onehot, out=self._gather)       # exact: one 1 per column
        w1 = v["w1"]
        w1 -= self._q
        np.einsum("kij,ij->kj", v["uw1_block"], w1, out=v["dots1"])
        np.sqrt(v["sq1"], out=v["r1"])
        np.multiply(v["r1"], v["uw1"], out=v["ruw1"])
        np.maximum(v["r1"], 1e-300, out=v["cos1"])      # |w| > 0 unless w == 0 (then u.w == 0)
        np.divide(v["uw1"], v["cos1"], out=v["cos1"])
        np.multiply(v["cr1"], w1, out=v["cw1_rw1"])     # cos1 w1 and |w1| w1
        np.multiply(v["r1"], v["uw1_block"][0], out=v["ru"])
        np.greater(v["sq1"], 0.0, out=v["perc"])
        if self.frontal:
            w2 = v["w2"]
            w2 -= self._qf
            np.einsum("kij,ij->kj", v["w2m_block"], w2, out=v["dots2"])
            np.sqrt(v["sq2"], out=v["r2"])
            np.multiply(v["r2"], v["mw2"], out=v["rmw2"])
            np.multiply(v["r2"], v["m"], out=v["rm"])
            np.maximum(v["r2"], 1e-300, out=v["cos2"])
            np.divide(v["mw2"], v["cos2"], out=v["cos2"])
            np.multiply(v["cos2"], w2, out=v["cw2"])
            np.logical_or(v["perc"], v["sq2"], out=v["perc"])   # f != 0 iff some offset is non-zero
        return (onehot @ self._summed.T) @ self._LT
