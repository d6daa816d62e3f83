"""Cloud-supported formation control of second-order agents (seed ch. 4).

``N`` agents ``p_i'' = u_i + d_i`` (eq. 4.1) never talk to each other. Each one now and
then surfaces, measures its own position and velocity, and accesses a shared repository
(:class:`planner.cloud.packets.PacketRepository`) that holds one packet per agent:
time of its latest access, position, velocity, the control it applies until its next
access and the time of that next access (Table 4.1). From its neighbours' packets it
predicts where they are now (eq. 4.6b-c), holds the consensus control (eq. 4.6a) constant
until its next access, and schedules that access itself (eqs 4.15-4.16): as late as a
computable bound ``sigma`` on the mismatch between its held control and the ideal
continuously updated one stays below the threshold ``varsigma(t)`` (eq. 4.8), and the bound
``Omega`` on what the disturbances did to it stays below ``alpha / nu_i varsigma(t)``.
The cloud also hands out ``eta_hat`` (eq. 4.10c), a bound on the disagreement computed
from all packets, which bounds the neighbours' unknown future controls (eq. 4.16c).

Guarantees (Theorem 4.1) checked by the tests: the mismatch stays below ``varsigma``
(Lemma 4.3), ``||xi|| <= eta_hat`` at every access (Lemma 4.1), practical convergence with
radius ``epsilon`` (eq. 4.17) under persistent disturbances, asymptotic convergence under
vanishing ones, and a positive minimum interval between one agent's accesses (no Zeno).

Choices where the printed seed is loose, all on the safe side:

* ``||exp(F t)|| <= c_F exp(-lambda t)`` with ``c_F`` computed (the seed takes ``c_F = 1``,
  which does not hold for the non-normal ``F`` of its own example, c_F ~ 3.4);
* the unknown-control terms of eq. 4.16b carry the gains ``k_v``, ``k_p`` that the proof's
  eq. 4.38 gives them, and the agent's own and its neighbours' known drifts enter the norm
  with opposite signs (``u_tilde = own drift - neighbour drift``, eq. 4.38);
* ``||B_T||`` is the Frobenius norm (an upper bound of the spectral one; the seed's 2.45
  for its example is this value).

The simulation is exact for piecewise-constant controls: positions and velocities follow
closed forms between accesses, and the disturbance enters through its running integrals
on a time grid of step ``dt`` (trapezoidal). Accesses happen on grid instants: an access is
placed at the last grid instant before its trigger condition first holds, so the
thresholds are never exceeded on the grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.linalg import expm

from planner.cloud.packets import PacketRepository
from planner.scenario import check

__all__ = [
    "FormationConfig",
    "FormationGraph",
    "FormationRun",
    "seed_graph",
    "seed_disturbance",
    "simulate_formation",
    "practical_radius",
    "decay_constant",
]


# --------------------------------------------------------------------------------------
# Graph
# --------------------------------------------------------------------------------------


@dataclass
class FormationGraph:
    """Who downloads whom: directed edges ``(j, i)`` meaning agent ``i`` listens to ``j``.

    The first ``N - 1`` edges must form a spanning tree (Assumption 4.2); the rest are the
    cycle edges ``C``. Every derived matrix below follows seed §4.2: incidence ``B`` with
    +1 at the head (listener) and -1 at the tail, weights ``W`` (row i holds the weights of
    the edges that i listens on), ``B_C = B_T T``, reduced edge Laplacian
    ``R = B_T^T (W_T + W_C T^T)``.
    """

    n_agents: int
    edges: list[tuple[int, int]]
    """(M,) edges (j, i), 0-based; the first n_agents - 1 span the agents."""
    weights: list[float] | None = None
    """(M,) edge weights w_ij > 0 (default 1)."""

    def __post_init__(self) -> None:
        N, M = self.n_agents, len(self.edges)
        if self.weights is None:
            self.weights = [1.0] * M
        if N < 2 or M < N - 1 or len(self.weights) != M:
            raise ValueError("graph: need N >= 2 agents, at least N - 1 edges and one weight per edge")
        B = np.zeros((N, M))
        W = np.zeros((N, M))
        for k, ((j, i), w) in enumerate(zip(self.edges, self.weights)):
            if i == j or not (0 <= i < N and 0 <= j < N) or w <= 0:
                raise ValueError(f"graph: bad edge {k}: {(j, i)} with weight {w}")
            B[j, k], B[i, k] = -1.0, 1.0
            W[i, k] = w
        B_T, B_C = B[:, : N - 1], B[:, N - 1 :]
        if np.linalg.matrix_rank(B_T) < N - 1:
            raise ValueError("graph: the first N - 1 edges do not form a spanning tree")
        self.B, self.W, self.B_T = B, W, B_T
        self.T = np.linalg.lstsq(B_T, B_C, rcond=None)[0]  # B_C = B_T T
        self.W_eff = W[:, : N - 1] + W[:, N - 1 :] @ self.T.T  # W_T + W_C T^T  (N, N-1)
        self.R = B_T.T @ self.W_eff
        self.neighbours = [[j for (j, ii) in self.edges if ii == i] for i in range(N)]
        self.w = np.zeros((N, N))  # w[i, j] = w_ij
        for (j, i), wt in zip(self.edges, self.weights):
            self.w[i, j] = wt


def seed_graph() -> FormationGraph:
    """The 4-agent, 5-edge graph of seed Fig. 4.2, recovered from its reduced edge
    Laplacian (eq. 4.71): tree 1 -> 2 -> 3 -> 4 plus 3 -> 1 and 4 -> 2 (``a -> b``: b
    downloads a's packet), unit weights."""
    return FormationGraph(4, [(0, 1), (1, 2), (2, 3), (2, 0), (3, 1)])


# --------------------------------------------------------------------------------------
# Configuration and result
# --------------------------------------------------------------------------------------


@dataclass
class FormationConfig:
    """Parameters of the ch. 4 simulation (seed symbols in brackets; defaults = §4.8,
    first simulation)."""

    kp: float = 0.5
    """Position gain [k_p]."""
    kv: float = 1.0
    """Velocity gain [k_v, printed k_d in §4.8]."""
    delta0: float = 0.2
    """Initial disturbance bound [delta_0]."""
    delta_inf: float = 0.02
    """Asymptotic disturbance bound [delta_inf]; 0 = vanishing disturbances."""
    lambda_delta: float = 0.45
    """Decay rate of the disturbance bound, 1/s [lambda_delta]."""
    varsigma0: float = 5.0
    """Initial threshold [varsigma_0]."""
    varsigma_inf: float = 0.5
    """Asymptotic threshold [varsigma_inf]; 0 = asymptotic convergence."""
    lambda_varsigma: float = 0.4
    """Decay rate of the threshold, 1/s [lambda_varsigma]."""
    alpha: float = 0.05
    """Share of the threshold left to the disturbance bound Omega (0 < alpha < 1) [alpha]."""
    t_final: float = 40.0
    """Simulated time, s."""
    dt: float = 1e-3
    """Time grid step, s (accesses happen on it; disturbance integrals use it)."""
    c_F: float | None = None
    """Constant of ||exp(F t)|| <= c_F exp(-lambda t) used by the cloud's bound eta_hat
    (>= 1). None = computed (safe, ~3.4 for the seed's example); 1 = the seed's choice,
    which under-bounds ||exp(F t)|| here (a sensitivity check of the access rate only)."""

    def validate(self) -> None:
        for name in ("kp", "kv", "lambda_delta", "varsigma0", "lambda_varsigma", "t_final", "dt"):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        check(0 <= self.delta_inf <= self.delta0, "delta_inf: must satisfy 0 <= delta_inf <= delta0")
        check(0 <= self.varsigma_inf < self.varsigma0, "varsigma_inf: must satisfy 0 <= varsigma_inf < varsigma0")
        check(0 < self.alpha < 1, f"alpha: must be in (0, 1), got {self.alpha}")
        check(self.dt < self.t_final, "dt: must be < t_final")
        check(self.c_F is None or self.c_F >= 1, f"c_F: must be >= 1 (or null), got {self.c_F}")

    def delta(self, t):
        """Disturbance bound delta(t) (eq. 4.3); ``t`` scalar or array."""
        return (self.delta0 - self.delta_inf) * np.exp(-self.lambda_delta * np.asarray(t)) + self.delta_inf

    def varsigma(self, t):
        """Threshold varsigma(t) (eq. 4.8)."""
        return self.varsigma_inf + (self.varsigma0 - self.varsigma_inf) * np.exp(-self.lambda_varsigma * np.asarray(t))

    def delta_integrals(self, t) -> tuple[np.ndarray, np.ndarray]:
        """``I1(t) = int_0^t delta``, ``I2(t) = int_0^t I1`` in closed form."""
        t = np.asarray(t, dtype=np.float64)
        a, lam, dinf = self.delta0 - self.delta_inf, self.lambda_delta, self.delta_inf
        e = np.exp(-lam * t)
        return dinf * t + a * (1 - e) / lam, 0.5 * dinf * t**2 + a * (t / lam - (1 - e) / lam**2)


@dataclass
class FormationRun:
    """What :func:`simulate_formation` returns. ``G`` grid instants, ``N`` agents, 2-D."""

    t: np.ndarray
    """(G,) time grid, s"""
    p: np.ndarray
    """(G, N, 2) positions"""
    v: np.ndarray
    """(G, N, 2) velocities"""
    u: np.ndarray
    """(G, N, 2) applied (held) controls"""
    u_tilde: np.ndarray
    """(G, N) ||u_i - z_i||: held control minus the ideal continuously updated one (eq. 4.24)"""
    xi_norm: np.ndarray
    """(G,) norm of the disagreement vector xi = [x; y] over the spanning tree"""
    x_tree: np.ndarray
    """(G, N-1, 2) position mismatches across the spanning-tree edges (Fig. 4.3 top)"""
    access_times: list[np.ndarray]
    """per agent, (K_i,) access times (t = 0 included)"""
    access_reasons: list[list[str]]
    """per agent, why each access after t = 0 was triggered: "sigma" (red in Fig. 4.3) or
    "Omega" (green)"""
    eta_hat_at_access: list[tuple[float, float, float]]
    """every access: (t, eta_hat(t), ||xi(t)||) -- Lemma 4.1 says the second bounds the third"""
    lam: float
    """lambda of eq. 4.12"""
    c_F: float
    """constant with ||exp(F t)|| <= c_F exp(-lambda t)"""
    norm_B_T: float
    """Frobenius norm of B_T"""
    repository: PacketRepository | None = field(repr=False, default=None)


def seed_disturbance(t: np.ndarray, n_agents: int, cfg: FormationConfig) -> np.ndarray:
    """Disturbances of seed eq. 4.72: ``t: (G,)`` -> ``(G, N, 2)``, agent ``i`` (1-based in
    the seed) rotating at ``2 pi i / N`` with phase ``2 pi (N - i) / N``, magnitude delta(t)."""
    i = np.arange(1, n_agents + 1)
    ang = 2 * np.pi * (i / n_agents) * t[:, None] + 2 * np.pi * (n_agents - i) / n_agents
    return cfg.delta(t)[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], axis=2)


def _cumtrapz(f: np.ndarray, dt: float) -> np.ndarray:
    """Running trapezoidal integral along axis 0 starting at 0."""
    return cumulative_trapezoid(f, dx=dt, axis=0, initial=0.0)


def decay_constant(F: np.ndarray, lam: float) -> float:
    """``c`` with ``||exp(F t)|| <= c exp(-lam t)`` for t >= 0 (sampled sup, + 1 %).

    ``F: (n, n)`` Hurwitz with spectral abscissa ``-lam`` (not defective there)."""
    ts = np.linspace(0.0, 30.0 / lam, 600)
    c = max(float(np.linalg.norm(expm(F * t), 2)) * math.exp(lam * t) for t in ts)
    return 1.01 * max(c, 1.0)


def practical_radius(cfg: FormationConfig, graph: FormationGraph, *, with_c_F: bool = False) -> float:
    """Ultimate bound epsilon of eq. 4.17 on ||xi||: ``sqrt(N) ||B_T|| (varsigma_inf +
    delta_inf) / lambda`` (times c_F if ``with_c_F``)."""
    F, lam = _error_matrix(cfg, graph)
    eps = math.sqrt(graph.n_agents) * np.linalg.norm(graph.B_T) * (cfg.varsigma_inf + cfg.delta_inf) / lam
    return float(eps * (decay_constant(F, lam) if with_c_F else 1.0))


def _error_matrix(cfg: FormationConfig, graph: FormationGraph) -> tuple[np.ndarray, float]:
    """F_{e,r} of eq. 4.11 and lambda of eq. 4.12."""
    n = graph.n_agents - 1
    F = np.block([[np.zeros((n, n)), np.eye(n)], [-cfg.kp * graph.R, -cfg.kv * graph.R]])
    lam = -float(np.max(np.linalg.eigvals(F).real))
    if lam <= 0:
        raise ValueError(f"gains: F_e,r is not Hurwitz for kp={cfg.kp}, kv={cfg.kv} (lambda = {lam:.3g})")
    return F, lam


# --------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------


def simulate_formation(
    p0: np.ndarray,
    v0: np.ndarray,
    *,
    config: FormationConfig | None = None,
    graph: FormationGraph | None = None,
    disturbance=None,
) -> FormationRun:
    """Simulate seed ch. 4 (Algorithm 2 with the scheduling rule 4.15-4.16).

    ``p0, v0: (N, 2)`` initial positions and velocities. ``disturbance(t: (G,)) -> (G, N,
    2)`` must satisfy ``||d_i(t)|| <= delta(t)`` (default: :func:`seed_disturbance`).
    """
    cfg = config or FormationConfig()
    cfg.validate()
    graph = graph or seed_graph()
    p0 = np.asarray(p0, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    N = graph.n_agents
    if p0.shape != (N, 2) or v0.shape != (N, 2):
        raise ValueError(f"p0, v0: must be ({N}, 2), got {p0.shape} and {v0.shape}")
    kp, kv = cfg.kp, cfg.kv
    F, lam = _error_matrix(cfg, graph)
    c_F = decay_constant(F, lam) if cfg.c_F is None else float(cfg.c_F)
    norm_BT = float(np.linalg.norm(graph.B_T))
    beta = math.hypot(kp, kv) * np.linalg.norm(graph.W_eff, axis=1)  # (N,) eq. 4.14a
    in_weight = graph.w.sum(axis=1)  # sum_{j in N_i} w_ij
    listeners = [[j for j in range(N) if graph.w[j, i] > 0] for i in range(N)]
    nu = np.array([max((in_weight[j] for j in listeners[i]), default=1.0) for i in range(N)])  # eq. 4.14b

    dt = cfg.dt
    G = int(round(cfg.t_final / dt)) + 1
    t = np.arange(G) * dt
    d = seed_disturbance(t, N, cfg) if disturbance is None else np.asarray(disturbance(t), dtype=np.float64)
    if d.shape != (G, N, 2):
        raise ValueError(f"disturbance: must return ({G}, {N}, 2), got {d.shape}")
    D1 = _cumtrapz(d, dt)  # int_0^t d
    D2 = _cumtrapz(D1, dt)  # int_0^t int_0^s d
    I1, I2 = cfg.delta_integrals(t)  # same for the bound delta
    vs = cfg.varsigma(t)
    cfg.delta(t)
    K_eta = c_F * math.sqrt(N) * norm_BT  # gain of the forcing term of eq. 4.13

    P = np.zeros((G, N, 2))
    V = np.zeros((G, N, 2))
    U = np.zeros((G, N, 2))
    P[0], V[0] = p0, v0
    u = np.zeros((N, 2))
    next_idx = np.zeros(N, dtype=np.int64)
    acc_idx: list[list[int]] = [[] for _ in range(N)]
    reasons: list[list[str]] = [[] for _ in range(N)]
    eta_log: list[tuple[float, float, float]] = []
    last_reason = [""] * N
    repo = PacketRepository(N)
    for j in range(N):  # the cloud starts with the initial states (Remark: no control yet)
        repo.upload(j, {"n": 0, "p": p0[j].copy(), "v": v0[j].copy(), "u": np.zeros(2), "next": 0})

    def omega_from(n_s: int, idx: np.ndarray) -> np.ndarray:
        """Omega of eq. 4.16a from grid instant n_s to the instants idx."""
        tau = t[idx] - t[n_s]
        return kp * (I2[idx] - I2[n_s] - tau * I1[n_s]) + kv * (I1[idx] - I1[n_s])

    def predict(pkt: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
        tau = t[n] - t[pkt["n"]]
        return (pkt["p"] + pkt["v"] * tau + 0.5 * pkt["u"] * tau**2, pkt["v"] + pkt["u"] * tau)

    def eta_hat(n: int, i: int) -> float:
        """eq. 4.10c at instant n, agent i's packet being the fresh measurement."""
        ph = np.zeros((N, 2))
        vh = np.zeros((N, 2))
        Delta = np.zeros(N)
        for j in range(N):
            if j == i:
                ph[j], vh[j] = P[n, j], V[n, j]
                continue
            pkt = repo.packets[j]
            ph[j], vh[j] = predict(pkt, n)
            n_s = pkt["n"]
            Delta[j] = (I2[n] - I2[n_s] - (t[n] - t[n_s]) * I1[n_s]) + (I1[n] - I1[n_s])
        xi_hat = np.concatenate([(graph.B_T.T @ ph).ravel(), (graph.B_T.T @ vh).ravel()])
        return float(np.linalg.norm(xi_hat) + norm_BT * np.linalg.norm(Delta))

    def eta_curve(n_a: int, eta0: float, idx: np.ndarray) -> np.ndarray:
        """eq. 4.13 from instant n_a (with c_F), evaluated at instants idx."""
        s = t[idx] - t[n_a]
        ta = t[n_a]
        out = c_F * eta0 * np.exp(-lam * s)
        # forcing varsigma + delta = const + A e^{-ls t} + B e^{-ld t}
        const = cfg.varsigma_inf + cfg.delta_inf
        out += K_eta * const * (1 - np.exp(-lam * s)) / lam
        for amp, r in (
            (cfg.varsigma0 - cfg.varsigma_inf, cfg.lambda_varsigma),
            (cfg.delta0 - cfg.delta_inf, cfg.lambda_delta),
        ):
            if abs(lam - r) < 1e-9:
                out += K_eta * amp * s * np.exp(-r * t[idx])
            else:
                out += K_eta * amp * (np.exp(-r * t[idx]) - np.exp(-lam * s - r * ta)) / (lam - r)
        return out

    def schedule(i: int, n_a: int, eta0: float, pkts: dict) -> tuple[int, str]:
        """Next access of i (eq. 4.15): last grid instant before sigma >= varsigma or
        Omega >= alpha / nu_i varsigma."""
        H = max(8, int(round(1.0 / dt)))
        while True:
            idx = np.arange(n_a + 1, min(n_a + 1 + H, G))
            if len(idx) == 0:
                return G, "end"
            tau = (t[idx] - t[n_a])[:, None]
            ui, vi = u[i], V[n_a, i]
            known = in_weight[i] * (kv * tau * ui + kp * (tau * vi + 0.5 * tau**2 * ui))
            unknown = np.zeros(len(idx))
            om_i = omega_from(n_a, idx)
            dist = in_weight[i] * om_i
            for j in graph.neighbours[i]:
                pkt = pkts[j]
                w = graph.w[i, j]
                n_s, n_b = pkt["n"], pkt["next"]
                s, b = t[n_s], t[n_b]
                tp = np.minimum(t[idx], b)[:, None]
                tpp = np.maximum(t[idx], b)[:, None]
                uj, vj = pkt["u"], pkt["v"]
                known -= w * (
                    kv * (tp - t[n_a]) * uj
                    + kp * (tau * vj + 0.5 * (tp - t[n_a]) * (tp + t[n_a] - 2 * s) * uj + (tpp - b) * (b - s) * uj)
                )
                dist += w * omega_from(n_s, idx)
                if idx[-1] > n_b:  # neighbour's control unknown after its next access
                    span = np.arange(n_b, idx[-1] + 1)
                    m1 = _cumtrapz(beta[j] * eta_curve(n_a, eta0, span) + vs[span], dt)  # eq. 4.16c
                    m2 = _cumtrapz(m1, dt)
                    k = np.clip(idx - n_b, 0, None)
                    unknown += w * (kv * m1[k] + kp * m2[k])
            sigma = np.linalg.norm(known, axis=1) + unknown + dist
            hit_s = sigma >= vs[idx]
            hit_o = om_i >= cfg.alpha / nu[i] * vs[idx]
            hit = hit_s | hit_o
            if hit.any():
                k = int(np.argmax(hit))
                reason = "sigma" if hit_s[k] else "Omega"
                return max(n_a + 1, int(idx[k]) - 1), reason
            if idx[-1] >= G - 1:
                return G, "end"
            H *= 2

    def fill(n0: int, n1: int) -> None:
        """Exact states on instants n0..n1 under the held controls u."""
        idx = np.arange(n0, n1 + 1)
        tau = (t[idx] - t[n0])[:, None, None]
        P[idx] = P[n0] + V[n0] * tau + 0.5 * u * tau**2 + (D2[idx] - D2[n0] - tau * D1[n0])
        V[idx] = V[n0] + u * tau + (D1[idx] - D1[n0])
        U[idx] = u

    n_cur = 0
    while True:
        n_ev = int(next_idx.min())
        if n_ev >= G:
            fill(n_cur, G - 1)
            break
        fill(n_cur, n_ev)
        n_cur = n_ev
        for i in np.flatnonzero(next_idx == n_ev).tolist():
            pkts = {j: repo.packets[j] for j in graph.neighbours[i]}
            eta0 = eta_hat(n_ev, i)
            xi_now = np.concatenate([(graph.B_T.T @ P[n_ev]).ravel(), (graph.B_T.T @ V[n_ev]).ravel()])
            eta_log.append((float(t[n_ev]), eta0, float(np.linalg.norm(xi_now))))
            ui = np.zeros(2)
            for j, pkt in pkts.items():  # eq. 4.6a with the predictions 4.6b-c
                pj, vj = predict(pkt, n_ev)
                ui += graph.w[i, j] * (kp * (pj - P[n_ev, i]) + kv * (vj - V[n_ev, i]))
            u[i] = ui
            U[n_ev, i] = ui
            nxt, reason = schedule(i, n_ev, eta0, pkts)
            if acc_idx[i]:
                reasons[i].append(last_reason[i])
            acc_idx[i].append(n_ev)
            last_reason[i] = reason
            next_idx[i] = nxt
            repo.access(
                int(i),
                float(t[n_ev]),
                {"n": n_ev, "p": P[n_ev, i].copy(), "v": V[n_ev, i].copy(), "u": ui.copy(), "next": min(nxt, G - 1)},
                reason=reason,
            )
    # ideal continuously updated controls z_i (eq. 4.18) and the mismatch
    z = kp * (np.einsum("ij,gjk->gik", graph.w, P) - in_weight[None, :, None] * P) + kv * (
        np.einsum("ij,gjk->gik", graph.w, V) - in_weight[None, :, None] * V
    )
    x_tree = np.einsum("ne,gnk->gek", graph.B_T, P)
    y_tree = np.einsum("ne,gnk->gek", graph.B_T, V)
    xi = np.sqrt((x_tree**2).sum(axis=(1, 2)) + (y_tree**2).sum(axis=(1, 2)))
    return FormationRun(
        t=t,
        p=P,
        v=V,
        u=U,
        u_tilde=np.linalg.norm(U - z, axis=2),
        xi_norm=xi,
        x_tree=x_tree,
        access_times=[t[np.asarray(a, dtype=np.int64)] for a in acc_idx],
        access_reasons=reasons,
        eta_hat_at_access=eta_log,
        lam=lam,
        c_F=c_F,
        norm_B_T=norm_BT,
        repository=repo,
    )
