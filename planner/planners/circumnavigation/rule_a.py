"""Rule A of seed §5.4 (eqs 5.23-5.28): the computable bound on the gap-estimate error
and the self-triggered next access time."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from planner.planners.formation import decay_constant

from planner.planners.circumnavigation.config import TWO_PI, CircumnavigationConfig


def ring_bound_terms(n: int, kappa: float) -> tuple[float, float, float]:
    """Constants of the Rule A bound for a directed ring of ``n`` UAVs.

    Returns ``(lam, c_R, norm_S)`` with ``lam`` = min Re eig(R) (R the reduced edge
    Laplacian), ``c_R`` such that ``||exp(-kappa R t)|| <= c_R exp(-kappa lam t)`` for all
    t >= 0, and ``||S||`` (S = B_T^T L).
    """
    if n == 1:
        return 1.0, 1.0, 0.0
    L = np.eye(n) - np.roll(np.eye(n), 1, axis=1)  # gap i listens to gap i + 1
    B_T = np.zeros((n, n - 1))  # y_i = beta_{i+1} - beta_i
    for i in range(n - 1):
        B_T[i, i], B_T[i + 1, i] = -1.0, 1.0
    R = B_T.T @ L @ B_T @ np.linalg.inv(B_T.T @ B_T)
    S = B_T.T @ L
    lam = float(np.min(np.linalg.eigvals(R).real))
    c_R = decay_constant(-kappa * R, kappa * lam)
    return lam, c_R, float(np.linalg.norm(S, 2))


def _exp_integral(rate: float, a: float, b: float) -> float:
    """Integral of exp(-rate s) over [a, b]."""
    if abs(rate) < 1e-12:
        return b - a
    return (math.exp(-rate * a) - math.exp(-rate * b)) / rate


class RuleABound:
    """The computable error bound of Rule A as sums of exponentials in time."""

    def __init__(self, cfg: CircumnavigationConfig, n: int):
        self.kappa = cfg.kappa
        lam, c_R, norm_S = ring_bound_terms(n, cfg.kappa)
        self.lam = lam
        k = cfg.kappa * lam
        ls = cfg.lambda_varsigma
        if abs(k - ls) < 1e-9:  # avoid the t exp(-k t) special case
            ls = k * (1 - 1e-6)
        s0, sinf = cfg.varsigma0, cfg.varsigma_inf or 0.0
        y0 = cfg.y0_bound if cfg.y0_bound is not None else TWO_PI * math.sqrt(max(n - 1, 1))
        K2 = cfg.kappa * norm_S * math.sqrt(n)
        # eta(t) = c_R (y0 e^{-kt} + K2 int_0^t e^{-k(t-s)} varsigma(s) ds)  (eq. 5.23)
        self.eta_terms = [  # (coefficient, rate)
            (c_R * K2 * sinf / k, 0.0),
            (c_R * (y0 - K2 * sinf / k - K2 * (s0 - sinf) / (k - ls)), k),
            (c_R * K2 * (s0 - sinf) / (k - ls), ls),
        ]
        self.s0, self.sinf, self.ls = s0, sinf, cfg.lambda_varsigma
        self.gamma = np.ones(n)
        self.gamma[-1] = math.sqrt(max(n - 1, 1))
        self.span = cfg.kappa * TWO_PI  # |omega_i - omega_j| can never exceed this
        self.literal = cfg.rule_a_bound == "seed"

    def varsigma(self, t: float) -> float:
        return self.sinf + (self.s0 - self.sinf) * math.exp(-self.ls * t)

    def eta(self, t: float) -> float:
        return sum(c * math.exp(-r * t) for c, r in self.eta_terms)

    def mu_integral(self, i: int, a: float, b: float) -> float:
        """Integral over [a, b] of kappa (gamma_i eta + 2 varsigma), capped by span."""
        if b <= a:
            return 0.0
        g = self.gamma[i]
        val = sum(g * c * _exp_integral(r, a, b) for c, r in self.eta_terms)
        val += 2 * (self.sinf * (b - a) + (self.s0 - self.sinf) * _exp_integral(self.ls, a, b))
        return min(self.kappa * val, self.span * (b - a))

    def next_access(self, i: int, t: float, omega_i: float, omega_j: float, t_neigh_next: float) -> float:
        """Earliest s > t with sigma(s) >= varsigma(s) (eq. 5.28)."""
        known_rate = abs(omega_i - omega_j)
        b = max(t_neigh_next, t)

        def g(s: float) -> float:
            if self.literal:
                sigma = (s - t) * omega_i + (min(s, b) - t) * omega_j + self.mu_integral(i, b, max(s, b))
            else:
                sigma = known_rate * (min(s, b) - t) + self.mu_integral(i, b, max(s, b))
            return sigma - self.varsigma(s)

        h = max(1e-6, self.varsigma(t) / (known_rate + self.span + 1e-12))
        hi = t + h
        while g(hi) < 0:
            h *= 2.0
            hi = t + h
            if h > 1e6:
                return hi
        lo = t
        if g(lo) >= 0:
            return t + 1e-9
        return brentq(g, lo, hi, xtol=1e-10, rtol=1e-12)
