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

import numpy as np

from planner.schema import param, section
from planner._jit import compiled
from planner.perception._common import as_points, as_pose_arrays
from planner.scenario import check

__all__ = ["Footprint6Config", "Footprint6", "OwnerSums"]


@section
class Footprint6Config:
    """Parameters of the chapter 6 footprint (eq. 6.10)."""

    D: float = param(default=1.0, unit="m", gt=0, le=1000)
    """Preferred viewing distance along the camera axis, m."""
    alpha: float = param(default=2.1, gt=0, le=1e3)
    """Isotropic weight of the squared offset from the focal point (> beta). The seed's
    contour plot (Fig. 6.2) uses 2.1."""
    beta: float = param(default=1.9, gt=0, le=1e3)
    """Anisotropic weight (0 < beta < alpha): penalty difference between a landmark behind
    the focal point and one in front of it. The seed's Fig. 6.2 uses 1.9."""
    gamma: float = param(default=1.0, ge=0, le=1e3)
    """Weight of the frontal-view term (>= 0); 0 ignores landmark orientation (planar
    scenes, points without normals)."""

    def validate(self) -> None:
        check(self.alpha > self.beta, f"alpha: must be > beta = {self.beta}, got {self.alpha}")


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

    def evaluate(
        self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *, visible: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f (N, K), df_dp (N, K, 3), df_dn (N, K, 3))``; ``visible`` is ignored (no
        occlusion in this model)."""
        return self._dense(p, n, q, m, grad=True)

    def value(
        self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *, visible: np.ndarray | None = None
    ) -> np.ndarray:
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

    def evaluate_pairs(
        self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *, coords_first: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Footprint of aligned pairs: ``p, n, q, m: (P, 3)`` (row k = agent pose k with
        landmark k). Returns ``f (P,)``, ``df_dp (P, 3)``, ``df_dn (P, 3)`` -- what a
        controller needs when each landmark is scored only by its owner. With
        ``coords_first`` every input and gradient is ``(3, P)`` instead (the fast layout)."""
        return self._pairs(p, n, q, m, grad=True, coords_first=coords_first)

    def value_pairs(
        self, p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray, *, coords_first: bool = False
    ) -> np.ndarray:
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


@compiled
def _owner_sums_kernel(p, n, q, m, order, starts, D, alpha, beta, gamma, tangent, out):
    """Scalar version of :class:`OwnerSums` (compiled by numba): agent i's landmarks are
    ``order[starts[i]:starts[i + 1]]``; their footprint terms are summed in registers and
    written to row i of ``out (N, 8)``."""
    for i in range(out.shape[0]):
        ux, uy, uz = n[i, 0], n[i, 1], n[i, 2]
        cx, cy, cz = p[i, 0] + D * ux, p[i, 1] + D * uy, p[i, 2] + D * uz  # focal point
        f_sum = fpx_sum = fpy_sum = fpz_sum = fnx_sum = fny_sum = fnz_sum = perceived_sum = 0.0
        for jj in range(starts[i], starts[i + 1]):
            j = order[jj]
            # Camera term g(w1, n), w1 = p + D n - q.
            wx, wy, wz = cx - q[j, 0], cy - q[j, 1], cz - q[j, 2]
            sq = wx * wx + wy * wy + wz * wz
            uw = ux * wx + uy * wy + uz * wz
            r = math.sqrt(sq)
            k = 2.0 * alpha + beta * (uw / max(r, 1e-300))
            br = beta * r
            gx, gy, gz = k * wx + br * ux, k * wy + br * uy, k * wz + br * uz  # dg/dw
            f = -(alpha * sq + br * uw)
            fpx, fpy, fpz = -gx, -gy, -gz
            fnx_sum -= D * gx + br * wx  # -(D dg/dw + dg/du)
            fny_sum -= D * gy + br * wy
            fnz_sum -= D * gz + br * wz
            perceived = sq > 0.0
            if gamma > 0.0:
                # Frontal term gamma g(w2, -m), w2 = p - (q + D m).
                vx, vy, vz = -m[j, 0], -m[j, 1], -m[j, 2]
                ex = p[i, 0] - (q[j, 0] + D * m[j, 0])
                ey = p[i, 1] - (q[j, 1] + D * m[j, 1])
                ez = p[i, 2] - (q[j, 2] + D * m[j, 2])
                sq2 = ex * ex + ey * ey + ez * ez
                uw2 = vx * ex + vy * ey + vz * ez
                r2 = math.sqrt(sq2)
                k2 = 2.0 * alpha + beta * (uw2 / max(r2, 1e-300))
                br2 = beta * r2
                f -= gamma * (alpha * sq2 + br2 * uw2)
                fpx -= gamma * (k2 * ex + br2 * vx)
                fpy -= gamma * (k2 * ey + br2 * vy)
                fpz -= gamma * (k2 * ez + br2 * vz)
                perceived = perceived or sq2 > 0.0
            f_sum += f
            fpx_sum += fpx
            fpy_sum += fpy
            fpz_sum += fpz
            if perceived:
                perceived_sum += 1.0
        if tangent:  # (I - n n^T) df/dn
            d = fnx_sum * ux + fny_sum * uy + fnz_sum * uz
            fnx_sum, fny_sum, fnz_sum = fnx_sum - d * ux, fny_sum - d * uy, fnz_sum - d * uz
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = f_sum, fpx_sum, fpy_sum, fpz_sum
        out[i, 4], out[i, 5], out[i, 6], out[i, 7] = fnx_sum, fny_sum, fnz_sum, perceived_sum
    return out


class OwnerSums:
    """Per-agent sums of the footprint and its gradients over the landmarks each agent
    owns, for a fixed landmark set -- the inner loop of the coverage controller.

    ``OwnerSums(model, q, m)`` with ``q, m: (M, 3)`` landmarks (outward normals); calling
    it with poses ``p, n: (N, 3)`` and the partition ``owner: (M,) int`` (agent of each
    landmark; replaced, never edited in place: work arrays are cached on its identity)
    returns ``(N, 8)``: column 0 the footprint sum of agent i, columns 1-3 its gradient w.r.t.
    ``p_i``, 4-6 the Euclidean gradient w.r.t. ``n_i``, 7 the number of owned landmarks
    with ``f != 0`` (those not exactly at the optimum, see below).

    Same numbers as summing :meth:`Footprint6.evaluate_pairs` per owner, computed with a
    fixed, small number of numpy calls whatever M (a control step is dominated by call
    overhead at the thesis sizes). Both terms of the footprint are ``g(w, u)`` of eq.
    6.10b -- the camera term with ``w1 = p + D n - q``, ``u = n`` and the frontal term with
    ``w2 = p - (q + D m)``, ``u = -m`` -- so they share one ``(rows, 2, M)`` block: each
    numpy call below evaluates both halves at once. One product of the stacked poses with
    the (block-diagonal) ownership matrix gathers each landmark's owner pose, a constant
    is added (``-q``, ``-(q + D m)``, ``-m``), every per-landmark quantity is written into
    the block in place, one product with ``onehot`` sums it per agent and halves, and a
    constant ``(rows, 8)`` matrix combines the sums, using ``dg/dw = 2 alpha w + beta
    (u.w/|w|) w + beta |w| u`` and ``dg/du = beta |w| w``. ``f == 0`` exactly iff both
    offsets are zero (``g >= (alpha - beta) |w|^2``); as that almost never happens the
    count is taken from the ownership matrix unless some offset is exactly zero. The
    instance holds work buffers: one per simulation, not thread-safe.

    With numba (see :mod:`planner._jit`) the same sums come from a compiled one-pass
    kernel instead (``compiled`` True): 3-4 times faster at the thesis sizes, equal to the
    numpy path up to summation order.
    """

    # Block rows: 0-2 u, 3-5 w, 6 u.w, 7 |w|^2, 8 |w| u.w, 9 cos = u.w/|w|, 10 |w|,
    # 11-13 cos w, 14-16 |w| w, 17-19 |w| u. Rows 3-19 are summed per agent.
    _ROWS = 20
    _SUMMED = 3

    def __init__(self, model: "Footprint6", q: np.ndarray, m: np.ndarray):
        q = as_points(q, "q")
        m = as_points(m, "m")
        a, b, g, D = model.alpha, model.beta, model.gamma, model.D
        self.D = D
        self.halves = 2 if g > 0 else 1
        h, n_lm = self.halves, len(q)
        self.n_landmarks = n_lm
        self._n_agents = -1
        self._owner: np.ndarray | None = None
        self.compiled = _owner_sums_kernel.enabled
        """The compiled kernel computes the sums (numba available and enabled)."""
        if self.compiled:  # no numpy work blocks needed
            self._kernel = _owner_sums_kernel.get()
            self._params = (float(D), float(a), float(b), float(g))
            self._q_rows, self._m_rows = np.ascontiguousarray(q), np.ascontiguousarray(m)
            return
        H = np.zeros((self._ROWS, h, n_lm))
        flat = H.reshape(self._ROWS, h * n_lm)  # both halves side by side: (rows, h M)
        offset = np.zeros((6, h, n_lm))  # added after the gather
        offset[3:6, 0] = -q.T
        if h == 2:
            offset[0:3, 1] = -m.T  # u = -m (the gather leaves 0 there)
            offset[3:6, 1] = -(q + D * m).T
        self._offset = offset.reshape(6, h * n_lm)
        self._gathered = flat[0:6]
        self._u_w = flat[0:6].reshape(2, 3, h * n_lm)
        self._w = flat[3:6]
        self._uw_sq = flat[6:8]
        self._uw, self._sq, self._ruw, self._cos, self._r = flat[6], flat[7], flat[8], flat[9], flat[10]
        self._cos_r = flat[9:11, None, :]
        self._cw_rw = flat[11:17].reshape(2, 3, h * n_lm)
        self._u, self._ru = flat[0:3], flat[17:20]
        # Per-agent sums of rows 3-19 of both halves: columns (row - 3) * h + half.
        self._summed = H[self._SUMMED :].reshape((self._ROWS - self._SUMMED) * h, n_lm)
        L = np.zeros(((self._ROWS - self._SUMMED) * h, 8))

        def add(row, half, column, value):
            L[(row - self._SUMMED) * h + half, column] += value

        add(7, 0, 0, -a)  # f = -(alpha |w1|^2 + beta |w1| u.w1)
        add(8, 0, 0, -b)
        for k in range(3):
            # -sum dg1/dw (position) and -(D sum dg1/dw + sum dg1/du) (camera axis)
            for row, kp, kn in (
                (3 + k, -2 * a, -2 * a * D),
                (11 + k, -b, -b * D),
                (17 + k, -b, -b * D),
                (14 + k, 0.0, -b),
            ):
                add(row, 0, 1 + k, kp)
                add(row, 0, 4 + k, kn)
        if h == 2:  # - gamma g(w2, -m): position only
            add(7, 1, 0, -g * a)
            add(8, 1, 0, -g * b)
            for k in range(3):
                for row, kp in ((3 + k, -2 * g * a), (11 + k, -g * b), (17 + k, -g * b)):
                    add(row, 1, 1 + k, kp)
        self._L = L

    def _prepare(self, n_agents: int, owner: np.ndarray) -> None:
        """Work arrays of ``n_agents`` and the ownership matrices of ``owner`` (cached on
        its identity)."""
        h, n_lm = self.halves, self.n_landmarks
        if n_agents != self._n_agents:
            self._n_agents = n_agents
            if not self.compiled:
                self._poses = np.zeros((6, h * n_agents))  # [n; p + D n] per agent, [0; p] (frontal)
                self._blocks = np.zeros((h * n_agents, h * n_lm))
            self._owner = None
        if owner is not self._owner:
            if np.shape(owner) != (n_lm,) or (n_lm and (np.min(owner) < 0 or np.max(owner) >= n_agents)):
                raise ValueError(
                    f"owner: expected ({n_lm},) agent indices in [0, {n_agents}), got shape {np.shape(owner)}"
                )
            owner_idx = np.asarray(owner, dtype=np.int64)
            if self.compiled:  # the kernel's view: landmarks grouped by owner
                self._order = np.argsort(owner_idx, kind="stable")
                self._starts = np.searchsorted(owner_idx[self._order], np.arange(n_agents + 1))
            else:
                onehot = self._onehot = (owner_idx[None, :] == np.arange(n_agents)[:, None]).astype(np.float64)
                for half in range(h):
                    self._blocks[half * n_agents : (half + 1) * n_agents, half * n_lm : (half + 1) * n_lm] = onehot
                self._owned = onehot.sum(axis=1)
            self._owner = owner

    def __call__(self, p: np.ndarray, n: np.ndarray, owner: np.ndarray, *, tangent: bool = False) -> np.ndarray:
        """``(N, 8)`` sums (see the class docstring); ``tangent``: columns 4-6 projected
        onto the tangent plane of each ``n_i``, ``(I - n n^T) df/dn`` (what the controller
        climbs)."""
        n_agents = len(p)
        self._prepare(n_agents, owner)
        if self.compiled:
            return self._kernel(
                np.ascontiguousarray(p, dtype=np.float64),
                np.ascontiguousarray(n, dtype=np.float64),
                self._q_rows,
                self._m_rows,
                self._order,
                self._starts,
                *self._params,
                tangent,
                np.empty((n_agents, 8)),
            )
        out = self._numpy_sums(p, n)
        if tangent:
            grad_n = out[:, 4:7]
            grad_n -= (grad_n * n).sum(axis=1)[:, None] * n
        return out

    def _numpy_sums(self, p: np.ndarray, n: np.ndarray) -> np.ndarray:
        """The numpy path of :meth:`__call__` for the partition of the last call."""
        n_agents, onehot = len(p), self._onehot
        poses = self._poses
        poses[0:3, :n_agents] = n.T
        poses[3:6, :n_agents] = (p + self.D * n).T  # focal points
        if self.halves == 2:
            poses[3:6, n_agents:] = p.T
        np.matmul(poses, self._blocks, out=self._gathered)  # exact: one 1 per column
        self._gathered += self._offset
        np.einsum("kij,ij->kj", self._u_w, self._w, out=self._uw_sq)
        np.sqrt(self._sq, out=self._r)
        np.multiply(self._r, self._uw, out=self._ruw)
        np.maximum(self._r, 1e-300, out=self._cos)  # |w| > 0 unless w == 0 (then u.w == 0)
        np.divide(self._uw, self._cos, out=self._cos)
        np.multiply(self._cos_r, self._w, out=self._cw_rw)  # cos w and |w| w
        np.multiply(self._r, self._u, out=self._ru)
        out = (onehot @ self._summed.T) @ self._L
        if np.count_nonzero(self._sq) == self._sq.size:  # no offset is exactly zero: all perceived
            out[:, 7] = self._owned
        else:
            optimal = (self._sq == 0).reshape(self.halves, self.n_landmarks).all(axis=0)
            out[:, 7] = onehot @ (~optimal).astype(np.float64)
        return out
