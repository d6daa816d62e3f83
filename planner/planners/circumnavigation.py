"""Cloud-supported circumnavigation in balanced formation (seed ch. 5).

N UAVs orbit a target (by default the structure's vertical axis) at distance ``D_star``,
counterclockwise, and spread out until consecutive UAVs are ``2 pi / N`` apart. Nobody
talks to anybody: each UAV

* measures the target's bearing only now and then (event-triggered, eq. 5.10: whenever its
  estimated bearing has turned a quarter turn since the last measurement) and in between
  assumes the target sits ``D_star`` ahead along the last measured bearing (eq. 5.6);
* flies ``u = D_star * omega * perp(phi_hat)`` (eq. 5.5b): it circles its own target
  estimate at radius ``D_star`` with angular speed ``omega`` (eq. 5.7);
* now and then accesses a shared repository (Table 5.1: one packet per UAV with the time of
  its latest access, its estimated bearing then, its angular speed and the time of its
  next access), predicts where the next UAV around the ring is now, estimates the gap
  ``beta_hat`` to it (eq. 5.9) and sets ``omega = kappa * (alpha + beta_hat)`` (eq. 5.5a):
  a UAV with a large gap ahead speeds up.

When to access next is decided at the access itself (self-triggered):

* **Rule A** (analytic, eqs 5.24-5.28): keep a computable bound ``sigma(t)`` on the error
  ``e_i = beta_hat_i - beta_i`` below the threshold ``varsigma(t) = varsigma_inf +
  (varsigma_0 - varsigma_inf) exp(-lambda_varsigma t)``; the gaps then reach consensus
  (Lemmas 5.2-5.3).
* **Rule B** (heuristic, eq. 5.29): access again after sweeping an angle ``beta_hat``.

Deviations from the printed seed, all on the safe side:

* eq. 5.9 rotates the downloaded bearing *clockwise*; bearings turn counterclockwise under
  eq. 5.7, so the prediction here rotates it counterclockwise (by ``omega_j * age``).
* the unknown part of the Rule A bound (after the neighbour's next access) integrates
  ``|omega_i - omega_j| <= kappa (gamma_i eta + varsigma_i + varsigma_j)``, capped by
  ``kappa 2 pi`` (gaps live in [0, 2 pi)), where ``eta`` is eq. 5.23 with the constant of
  ``||exp(-kappa R t)|| <= c_R exp(-kappa lambda t)`` computed rather than assumed 1, and
  ``gamma_i = 1`` except ``sqrt(N - 1)`` for the UAV whose gap difference is not an edge of
  the spanning tree (the seed's ``gamma_5 = 2`` for N = 5). The seed's eq. 5.26 bounds
  ``omega_j`` by ``kappa (eta + varsigma_j)``, which misses ``alpha`` and the gap itself.
* the known part is eq. 5.27 as printed by default (``rule_a_bound="seed"``: the sum of both
  angular speeds, conservative); ``"tight"`` uses ``|omega_i,k - omega_j,h|``.

Both rules reproduce the seed's §5.5 comparison qualitatively (``bench/
circumnavigation_rules.py``): Rule B's figures closely, Rule A converges about as fast
but accesses the cloud more often than the seed reports (its constants are not printed).

Real-vehicle additions: :func:`plan` lowers ``kappa`` (rather than clipping omega, which
would stall the consensus) so that the horizontal speed plus the climb speed never exceed
``vehicle.v_max``; optional altitude stagger between UAVs (vertical deconfliction); UAVs orbit at one altitude or climb through a
list of altitudes (each level is finished when the formation has converged there and every
UAV has swept its ``laps * 2 pi / N`` sector); the camera looks at the UAV's own target
estimate. Between events the motion is an exact circular arc, so :func:`simulate` is
event-driven and exact (no integration step).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np
from scipy.optimize import brentq

from planner.schema import Coordinate, param, section
from planner.planners.formation import decay_constant
from planner.cloud.packets import PacketRepository
from planner.scenario import (AgentTrajectory, MODE_NAMES, PlanResult, ScenarioError, check,
                              config_from_dict)

__all__ = [
    "CircumnavigationConfig",
    "CircumnavigationRun",
    "simulate",
    "ring_gaps",
    "ring_winding",
    "gap_target",
    "random_circle_starts",
    "plan",
]

TWO_PI = 2.0 * math.pi
_MODE = {name: i for i, name in enumerate(MODE_NAMES)}
_ORBIT_MODE = _MODE.get("orbit", _MODE["hold"])


@section
class CircumnavigationConfig:
    """Parameters of the ``circumnavigation`` planner (scenario section
    ``"circumnavigation"``). Seed symbols in brackets."""

    D_star: float | None = param(None, unit="m", gt=0, le=1e4)
    """Orbit radius about the target axis, m [D*]. Default: the structure's largest
    horizontal radius about the axis plus max(2 * vehicle.min_clearance, 1 m)."""
    kappa: float = param(1.0, gt=0, le=1e3)
    """Gain of the angular speed law omega = kappa (alpha + beta_hat), 1/s [kappa]."""
    alpha: float = param(0.5, gt=0, le=1e3)
    """Offset of the angular speed law, rad (> 0 keeps every UAV moving) [alpha]."""
    rule: Literal["A", "B"] = "B"
    """Cloud-access scheduling: "A" analytic self-triggered bound (eq. 5.28, converges
    faster, many accesses) or "B" heuristic (eq. 5.29, far fewer accesses)."""
    varsigma0: float = param(10.0, unit="rad", gt=0, le=100)
    """Rule A: initial threshold on the gap-estimate error, rad [varsigma_i,0]."""
    lambda_varsigma: float = param(0.68, gt=0, le=1e3)
    """Rule A: decay rate of the threshold, 1/s [lambda_varsigma]. Should stay below
    kappa * lambda (lambda = smallest real part of the ring's reduced edge Laplacian)."""
    varsigma_inf: float | None = param(None, unit="rad", ge=0, le=10)
    """Rule A: floor of the threshold, rad. 0 is the seed (asymptotic: the access rate
    grows without bound after convergence); > 0 gives practical convergence with a bounded
    access rate. Default (None): 0 in :func:`simulate`, and spacing_tolerance * 2 pi / N in
    :func:`plan`, whose missions go on after convergence."""
    rule_a_bound: Literal["seed", "tight"] = "seed"
    """Rule A: which bound sigma(t) on the gap-estimate error is kept below the threshold.
    "seed": eq. 5.27 as printed, (t - tau) omega_i + (min(t, tau_j') - tau) omega_j + integral
    of mu (conservative: many accesses, no overtaking in practice); "tight": the known part
    uses |omega_i - omega_j| (fewer accesses, but with a large varsigma0 a UAV can overtake
    its neighbour, which ends in the wrong, doubly wound formation)."""
    y0_bound: float | None = param(None, unit="rad", gt=0, le=1000)
    """Rule A: a priori bound on the norm of the initial gap differences, rad. Default
    2 pi sqrt(N - 1) (always true)."""
    min_access_interval: float = param(0.0, unit="s", ge=0, le=3600)
    """Shortest allowed time between two accesses of one UAV, s (0 = no limit; a positive
    value overrides Rule A, whose guarantee then no longer holds)."""
    target: list[Coordinate] | None = param(None, unit="m")
    """Target axis (x, y) in the structure frame, m. Default: the centre of the structure's
    footprint (bounding box in x, y)."""
    altitude: float | None = param(None, unit="m", ge=-1e4, le=1e4)
    """Single orbit altitude, m (z of the structure frame). Ignored if ``altitudes`` is set."""
    altitudes: list[Coordinate] | None = param(None, unit="m")
    """Orbit altitudes flown in this order, m. Default: layers ``layer_spacing`` apart
    covering the structure's height (at least vehicle.min_clearance above its base)."""
    layer_spacing: float | None = param(None, unit="m", gt=0, le=1e4)
    """Vertical spacing of the default altitude layers, m. Default 0.5 * D_star."""
    stagger: float = param(0.0, unit="rad", ge=-10, le=10)
    """Vertical offset between UAVs of consecutive index, m: UAV i flies each level at
    ``altitude + (i - (N - 1) / 2) * stagger``. The seed's controller has no collision
    avoidance (its ch. 5 leaves it to future work) and UAVs converging from arbitrary
    starts cross each other's paths; ``stagger > vehicle.min_separation`` keeps them apart
    whatever the horizontal paths do (starts should then be staggered the same way)."""
    laps: float = param(1.0, ge=0, le=1000)
    """Per level, after convergence each UAV sweeps laps * 2 pi / N (1 = the team covers the
    full circle once) before the team climbs to the next level."""
    climb_speed: float | None = param(None, unit="m/s", gt=0, le=30)
    """Vertical speed between levels, m/s. Default 0.4 * vehicle.v_max."""
    gimbal_pitch_deg: float = param(0.0, unit="deg", ge=-90, le=90)
    """Camera pitch, degrees (negative looks down). The camera yaw faces the target."""
    C_star: float | None = param(None, gt=0, le=1e6)
    """Coverage a landmark needs to count as seen when the trajectories are scored with
    the scenario's perception model (coverage_fraction). Default: inspection.C_star, else 2."""
    radius_tolerance: float = param(0.01, gt=0, le=1)
    """Converged when every | |y_i - x| - D* | <= radius_tolerance * D* ..."""
    spacing_tolerance: float = param(0.01, gt=0, le=1)
    """... and every |beta_i - 2 pi w / N| <= spacing_tolerance * 2 pi / N (seed: 1 %), w
    the winding number of the ring (1 when the starts are in counterclockwise order of
    their index; the seed's ROS starts wind twice and end as a regular pentagram, whose
    vertices are still a regular pentagon)."""
    t_max: float = param(600.0, unit="s", gt=0, le=86_400)
    """Simulated time limit, s."""
    sample_dt: float | None = param(None, unit="s", ge=1e-3, le=60)
    """Trajectory sampling period, s. Default: about 3 degrees of arc per sample."""

    def validate(self) -> None:
        for name in ("kappa", "alpha", "varsigma0", "lambda_varsigma", "t_max", "laps",
                     "radius_tolerance", "spacing_tolerance"):
            check(getattr(self, name) > 0, f"{name}: must be > 0, got {getattr(self, name)}")
        check(self.alpha < TWO_PI, f"alpha: must be < 2 pi, got {self.alpha}")
        check(self.varsigma_inf is None or 0 <= self.varsigma_inf < self.varsigma0,
              f"varsigma_inf: must satisfy 0 <= varsigma_inf < varsigma0, got {self.varsigma_inf}")
        check(self.stagger >= 0, f"stagger: must be >= 0, got {self.stagger}")
        check(self.min_access_interval >= 0,
              f"min_access_interval: must be >= 0, got {self.min_access_interval}")
        check(-90 <= self.gimbal_pitch_deg <= 90,
              f"gimbal_pitch_deg: must be in [-90, 90], got {self.gimbal_pitch_deg}")
        for name in ("D_star", "y0_bound", "layer_spacing", "climb_speed", "sample_dt", "C_star"):
            v = getattr(self, name)
            check(v is None or v > 0, f"{name}: must be > 0, got {v}")
        check(self.target is None or len(self.target) == 2,
              f"target: must be [x, y], got {self.target}")
        if self.altitudes is not None:
            check(len(self.altitudes) >= 1, "altitudes: must not be empty")
        check(self.sample_dt is None or self.sample_dt <= self.t_max,
              f"sample_dt: must be <= t_max, got {self.sample_dt}")


@dataclass
class CircumnavigationRun:
    """What :func:`simulate` returns. ``T`` samples, ``N`` UAVs."""

    t: np.ndarray
    """(T,) sample times, s"""
    p: np.ndarray
    """(N, T, 3) positions (z = 0 for a planar run)"""
    n: np.ndarray
    """(N, T, 3) unit camera axes"""
    mode: np.ndarray
    """(N, T) int indices into planner.scenario.MODE_NAMES"""
    beta: np.ndarray
    """(T, N) true counterclockwise gap from each UAV to the next, rad"""
    radius_error: np.ndarray
    """(T,) max over UAVs of | |y_i - x| - D* |, m"""
    spacing_error: np.ndarray
    """(T,) max over UAVs of |beta_i - 2 pi w / N|, rad (w = :func:`ring_winding`)"""
    level: np.ndarray
    """(T,) index of the altitude level being flown (0 for a planar run)"""
    access_times: list[np.ndarray]
    """per UAV, (K_i,) cloud access times"""
    measurement_times: list[np.ndarray]
    """per UAV, (H_i,) bearing measurement times"""
    access_log: list[dict]
    """every access in service order: {"t", "agent", "reason", "beta_hat", "omega"}"""
    t_converged: float | None
    """first access time at which all gaps (and radii) are within tolerance (the seed's
    t_c), or None"""
    accesses_before_convergence: int | None
    """total number of accesses up to and including t_converged"""
    level_done_times: list[float] = field(default_factory=list)
    """time each altitude level was finished"""
    t_end: float = 0.0
    """simulated time at which the run stopped, s"""
    completed: bool = False
    """all levels finished (altitude runs) / converged (stop_at_convergence runs)"""
    stopped: bool = False
    """should_stop() ended the run"""


# --------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------


def ring_gaps(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Counterclockwise angles subtended at the target by consecutive UAVs (eq. 5.2).

    ``y: (N, 2)`` positions, ``x: (2,)`` target; returns ``(N,)`` in [0, 2 pi):
    gap ``i`` goes from UAV ``i`` to UAV ``(i + 1) % N``.
    """
    d = np.asarray(y, dtype=np.float64)[:, :2] - np.asarray(x, dtype=np.float64)[:2]
    ang = np.arctan2(d[:, 1], d[:, 0])
    return np.mod(np.roll(ang, -1) - ang, TWO_PI)


def ring_winding(gaps: np.ndarray) -> int:
    """How many times the ring 1 -> 2 -> ... -> N -> 1 winds around the target: ``gaps:
    (N,)`` counterclockwise gaps (:func:`ring_gaps`), which sum to 2 pi times it."""
    return max(1, int(round(float(np.sum(gaps)) / TWO_PI)))


def gap_target(gaps: np.ndarray) -> float:
    """Common value the gaps converge to (eq. 5.4b): ``2 pi w / N`` for winding ``w``."""
    return TWO_PI * ring_winding(gaps) / len(gaps)


def random_circle_starts(n: int, *, radius: float = 1.0, centre=(0.0, 0.0),
                         seed: int = 0) -> np.ndarray:
    """``(n, 2)`` random points on a circle, in counterclockwise order of their index (so
    the ring of gaps winds once, as the seed's Monte Carlo assumes)."""
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0.0, TWO_PI, n))
    return np.asarray(centre, dtype=np.float64) + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def _ring_bound_terms(n: int, kappa: float) -> tuple[float, float, float]:
    """Constants of the Rule A bound for a directed ring of ``n`` UAVs.

    Returns ``(lam, c_R, norm_S)`` with ``lam`` = min Re eig(R) (R the reduced edge
    Laplacian), ``c_R`` such that ``||exp(-kappa R t)|| <= c_R exp(-kappa lam t)`` for all
    t >= 0, and ``||S||`` (S = B_T^T L).
    """
    if n == 1:
        return 1.0, 1.0, 0.0
    L = np.eye(n) - np.roll(np.eye(n), 1, axis=1)   # gap i listens to gap i + 1
    B_T = np.zeros((n, n - 1))                        # y_i = beta_{i+1} - beta_i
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


class _RuleABound:
    """The computable error bound of Rule A as sums of exponentials in time."""

    def __init__(self, cfg: CircumnavigationConfig, n: int):
        self.kappa = cfg.kappa
        lam, c_R, norm_S = _ring_bound_terms(n, cfg.kappa)
        self.lam = lam
        k = cfg.kappa * lam
        ls = cfg.lambda_varsigma
        if abs(k - ls) < 1e-9:           # avoid the t exp(-k t) special case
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
        self.span = cfg.kappa * TWO_PI   # |omega_i - omega_j| can never exceed this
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


# --------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------


def simulate(starts: np.ndarray, *, config: CircumnavigationConfig, target=(0.0, 0.0),
             altitudes: list[float] | None = None, climb_speed: float = 1.0,
             omega_max: float | None = None, t_max: float | None = None,
             sample_dt: float | None = None, stop_at_convergence: bool = False,
             progress: Callable[[dict], None] | None = None, progress_every: float = 1.0,
             should_stop: Callable[[], bool] | None = None) -> CircumnavigationRun:
    """Simulate the ch. 5 controller exactly (event-driven).

    ``starts: (N, 2) or (N, 3)`` start positions (z used only with ``altitudes``),
    ``target: (2,)`` target position. ``config.D_star`` must be set. With ``altitudes``
    the team flies the levels in order (climbing at ``climb_speed``) and the run ends when
    the last level is finished; ``stop_at_convergence`` ends it at the first access at which
    the formation has converged (the seed's Monte Carlo). ``omega_max`` clips the angular
    speed (vehicle speed limit). ``progress`` receives ``{"t", "agents": [{"id", "mode",
    "p", "n"}], "cloud_accesses": [...], "radius_error", "spacing_error", "level"}`` every
    ``progress_every`` simulated seconds.
    """
    cfg = config
    if cfg.D_star is None:
        raise ScenarioError("circumnavigation.D_star: must be set for simulate()")
    D = float(cfg.D_star)
    starts = np.asarray(starts, dtype=np.float64)
    if starts.ndim != 2 or starts.shape[1] not in (2, 3) or len(starts) < 1:
        raise ValueError(f"starts: must be (N, 2) or (N, 3), got shape {starts.shape}")
    N = len(starts)
    x = np.asarray(target, dtype=np.float64)[:2]
    y0 = starts[:, :2].copy()
    d0 = np.linalg.norm(y0 - x, axis=1)
    if np.any(d0 < 1e-9):
        i = int(np.argmin(d0))
        raise ScenarioError(f"agents.starts[{i}]: start is on the target axis (bearing undefined)")
    t_max = float(cfg.t_max if t_max is None else t_max)
    om_cap = math.inf if omega_max is None else float(omega_max)
    om_top = min(cfg.kappa * (cfg.alpha + TWO_PI), om_cap)
    if sample_dt is None:
        sample_dt = cfg.sample_dt or min(0.5, math.radians(3.0) / om_top)
    sample_dt = float(sample_dt)
    gap_star = TWO_PI / N
    rule_a = _RuleABound(cfg, N) if cfg.rule == "A" else None
    pitch = math.radians(cfg.gimbal_pitch_deg)

    # ---- state: every UAV circles its target estimate c_i at radius D ----
    c = np.zeros((N, 2))
    th = np.zeros(N)             # phase of y - c at t_ref
    t_ref = np.zeros(N)
    om = np.full(N, min(cfg.kappa * cfg.alpha, om_cap))
    swept = np.zeros(N)          # angle swept since the last bearing measurement
    cum = np.zeros(N)            # total angle swept (lap counting)
    next_access = np.zeros(N)
    meas_times: list[list[float]] = [[] for _ in range(N)]
    access_times: list[list[float]] = [[] for _ in range(N)]
    access_log: list[dict] = []
    repo = PacketRepository(N)

    planar = altitudes is None
    levels = [0.0] if planar else [float(z) for z in altitudes]
    z_ref = np.zeros(N) if planar or starts.shape[1] == 2 else starts[:, 2].copy()
    # vertical deconfliction (product addition): UAV i flies its level + offset_i
    z_offsets = np.zeros(N) if planar else (np.arange(N) - 0.5 * (N - 1)) * cfg.stagger
    t_zref = np.zeros(N)
    climbing = np.zeros(N, dtype=bool)
    level = 0
    level_converged_at: np.ndarray | None = None   # cum angles when the level converged
    level_done: list[float] = []

    def phase(t: float) -> np.ndarray:
        return th + om * (t - t_ref)

    def positions(t: float) -> np.ndarray:
        ph = phase(t)
        return c + D * np.stack([np.cos(ph), np.sin(ph)], axis=1)

    def altitudes_at(t: float) -> np.ndarray:
        if planar:
            return np.zeros(N)
        goal = levels[level] + z_offsets
        dz = goal - z_ref
        step = np.where(climbing, climb_speed * np.maximum(t - t_zref, 0.0), 0.0)
        return z_ref + np.sign(dz) * np.minimum(np.abs(dz), step)

    def advance(i: int, t: float) -> None:
        d = om[i] * (t - t_ref[i])
        th[i] += d
        swept[i] += d
        cum[i] += d
        t_ref[i] = t

    def measure(i: int, t: float) -> None:
        advance(i, t)
        yi = c[i] + D * np.array([math.cos(th[i]), math.sin(th[i])])
        phi = (x - yi) / np.linalg.norm(x - yi)
        c[i] = yi + D * phi                          # eq. 5.6a
        th[i] = math.atan2(-phi[1], -phi[0])
        swept[i] = 0.0
        meas_times[i].append(t)

    def bearing_angle(i: int) -> float:            # angle of phi_hat_i at t_ref[i]
        return th[i] + math.pi

    def status(t: float) -> tuple[np.ndarray, float, float, np.ndarray]:
        y = positions(t)
        gaps = ring_gaps(y, x) if N > 1 else np.array([TWO_PI])
        r_err = float(np.max(np.abs(np.linalg.norm(y - x, axis=1) - D)))
        s_err = float(np.max(np.abs(gaps - gap_target(gaps))))
        return y, r_err, s_err, gaps

    def converged(r_err: float, s_err: float) -> bool:
        return r_err <= cfg.radius_tolerance * D and s_err <= cfg.spacing_tolerance * gap_star

    def access(i: int, t: float) -> tuple[float, float]:
        advance(i, t)
        j = (i + 1) % N
        a_i = bearing_angle(i)
        pkt = repo.download([j])[0]
        pred = pkt["angle"] + pkt["omega"] * (t - pkt["t"])        # eq. 5.9 (ccw)
        beta_hat = float(np.mod(pred - a_i, TWO_PI)) if N > 1 else TWO_PI
        omega = min(cfg.kappa * (cfg.alpha + beta_hat), om_cap)   # eq. 5.5a
        if rule_a is not None:
            nxt = rule_a.next_access(i, t, omega, pkt["omega"], pkt["next"])
            reason = "rule_A"
        else:
            nxt = t + max(beta_hat, 1e-6) / omega                  # eq. 5.29
            reason = "rule_B"
        nxt = max(nxt, t + cfg.min_access_interval)
        om[i] = omega
        next_access[i] = nxt
        repo.access(i, t, {"t": t, "angle": a_i, "omega": omega, "next": nxt}, reason=reason)
        access_times[i].append(t)
        access_log.append({"t": t, "agent": i, "reason": reason, "beta_hat": beta_hat, "omega": omega})
        return beta_hat, omega

    # ---- t = 0: first bearing measurement, seed the repository, first accesses ----
    for i in range(N):
        th[i] = 0.0                                   # so that measure() sees y = y0
        c[i] = y0[i] - D * np.array([1.0, 0.0])
        measure(i, 0.0)
        repo.upload(i, {"t": 0.0, "angle": bearing_angle(i), "omega": om[i], "next": 0.0})
    for i in range(N):
        access(i, 0.0)

    # ---- output buffers ----
    out_t: list[float] = []
    out_p: list[np.ndarray] = []
    out_n: list[np.ndarray] = []
    out_mode: list[np.ndarray] = []
    out_beta: list[np.ndarray] = []
    out_r: list[float] = []
    out_s: list[float] = []
    out_level: list[int] = []
    t_conv: float | None = None
    acc_conv: int | None = None
    completed = False
    stopped = False
    next_sample = 0.0
    next_progress = 0.0
    pending_events: list[dict] = []

    def emit(t: float) -> bool:
        """Record a sample at t; handle level progress. Returns True when all levels done."""
        nonlocal level, level_converged_at, next_progress, pending_events
        y, r_err, s_err, gaps = status(t)
        z = altitudes_at(t)
        radial = np.abs(np.linalg.norm(y - x, axis=1) - D)
        done_all = False
        if not planar:
            # climb only once the UAV is out on its orbit (keeps it clear of the structure)
            start = ~climbing & (radial <= 0.05 * D)
            if np.any(start):
                z_ref[start] = z[start]
                t_zref[start] = t
                climbing[start] = True
            at_level = np.all(np.abs(z - levels[level] - z_offsets) <= 1e-6 + 1e-3 * D)
            conv = converged(r_err, s_err) and at_level
            if level_converged_at is None and conv:
                level_converged_at = cum + om * (t - t_ref)
            if level_converged_at is not None:
                swept_now = cum + om * (t - t_ref) - level_converged_at
                if np.min(swept_now) >= cfg.laps * gap_star:
                    level_done.append(t)
                    if level + 1 < len(levels):
                        z_ref[:] = z
                        t_zref[:] = t
                        level += 1
                        level_converged_at = None
                    else:
                        done_all = True
            conv_mode = level_converged_at is not None
        else:
            conv_mode = converged(r_err, s_err)
        ph = phase(t)
        phi_hat = -np.stack([np.cos(ph), np.sin(ph)], axis=1)
        cam = np.concatenate([math.cos(pitch) * phi_hat, np.full((N, 1), math.sin(pitch))], axis=1)
        out_t.append(t)
        out_p.append(np.concatenate([y, z[:, None]], axis=1))
        out_n.append(cam)
        out_mode.append(np.full(N, _ORBIT_MODE if conv_mode else _MODE["transit"]))
        out_beta.append(gaps)
        out_r.append(r_err)
        out_s.append(s_err)
        out_level.append(level)
        if progress is not None and t >= next_progress:
            next_progress = t + progress_every
            progress({
                "t": t, "coverage_fraction": len(level_done) / len(levels),
                "E_true": None, "E_cloud": None,
                "agents": [{"id": i, "mode": MODE_NAMES[int(out_mode[-1][i])],
                            "p": out_p[-1][i].tolist(), "n": cam[i].tolist()} for i in range(N)],
                "cloud_accesses": pending_events, "radius_error": r_err, "spacing_error": s_err,
                "level": level,
            })
            pending_events = []
        return done_all

    n_access_total = N
    t_now = 0.0
    while True:
        t_meas = t_ref + (math.pi / 2 - swept) / om
        i_m = int(np.argmin(t_meas))
        i_a = int(np.argmin(next_access))
        t_ev = min(t_meas[i_m], next_access[i_a])
        # samples up to the event
        finished = False
        while next_sample <= min(t_ev, t_max):
            if emit(next_sample):
                finished = True
                t_now = next_sample
                break
            next_sample += sample_dt
        if finished:
            completed = True
            break
        if t_ev > t_max:
            t_now = t_max
            break
        if should_stop is not None and should_stop():
            stopped = True
            t_now = t_ev
            break
        t_now = t_ev
        if t_meas[i_m] <= next_access[i_a]:
            measure(i_m, t_ev)
        else:
            access(i_a, t_ev)
            n_access_total += 1
            pending_events.append({"t": t_ev, "agent": i_a, "reason": access_log[-1]["reason"]})
            if t_conv is None:
                _, r_err, s_err, _ = status(t_ev)
                if converged(r_err, s_err):
                    t_conv, acc_conv = t_ev, n_access_total
                    if stop_at_convergence:
                        completed = True
                        break
    if not out_t or out_t[-1] < t_now:
        emit(t_now)
    mode = np.stack(out_mode, axis=1)
    if completed and not planar:
        mode[:, -1] = _MODE["done"]
    return CircumnavigationRun(
        t=np.asarray(out_t), p=np.stack(out_p, axis=1), n=np.stack(out_n, axis=1), mode=mode,
        beta=np.asarray(out_beta), radius_error=np.asarray(out_r), spacing_error=np.asarray(out_s),
        level=np.asarray(out_level), access_times=[np.asarray(a) for a in access_times],
        measurement_times=[np.asarray(m) for m in meas_times], access_log=access_log,
        t_converged=t_conv, accesses_before_convergence=acc_conv, level_done_times=level_done,
        t_end=t_now, completed=completed, stopped=stopped,
    )


# --------------------------------------------------------------------------------------
# Planner entry point
# --------------------------------------------------------------------------------------


def default_geometry(points: np.ndarray, cfg: CircumnavigationConfig, *, min_clearance: float,
                     standoff: float | None = None) -> tuple[np.ndarray, float, list[float]]:
    """Target axis, orbit radius and altitude levels for a structure.

    ``points: (P, 3)`` structure vertices or points. Returns ``(target (2,), D_star,
    altitudes)``; fields set in ``cfg`` win over the defaults documented there.
    """
    pts = np.asarray(points, dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    target = np.asarray(cfg.target if cfg.target is not None else 0.5 * (lo[:2] + hi[:2]), dtype=np.float64)
    r_max = float(np.max(np.linalg.norm(pts[:, :2] - target, axis=1)))
    margin = max(standoff or 0.0, 2.0 * min_clearance, 1.0)
    D = float(cfg.D_star) if cfg.D_star is not None else r_max + margin
    if cfg.altitudes is not None:
        levels = [float(z) for z in cfg.altitudes]
    elif cfg.altitude is not None:
        levels = [float(cfg.altitude)]
    else:
        spacing = cfg.layer_spacing or 0.5 * D
        bottom = float(lo[2]) + max(min_clearance, 0.5 * spacing)
        top = float(hi[2])
        count = max(1, int(math.ceil((top - bottom) / spacing)) + 1) if top > bottom else 1
        levels = [bottom + k * spacing for k in range(count)] if count > 1 else [max(bottom, 0.5 * (lo[2] + hi[2]))]
    return target, D, levels


def _thin(n: int, cap: int) -> np.ndarray:
    """Indices of at most ``cap`` evenly spread samples out of ``n`` (first and last kept)."""
    if n <= cap:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))


def plan(problem, *, progress=None, should_stop=None) -> PlanResult:
    """Plan a circumnavigation of ``problem`` (a :class:`planner.plan.PlanningProblem`).

    The UAVs take off from their starts, spiral out to the orbit of radius ``D_star``
    about the target axis, spread into a balanced polygon and fly the altitude levels in
    order. The trajectories are scored with the scenario's perception model like every
    other planner's (:func:`planner.metrics.cumulated_coverage`).
    """
    from planner.metrics import cumulated_coverage
    from planner.planners.orbit import min_separation
    from planner.perception import make_perception

    t0 = time.perf_counter()
    scenario = problem.scenario
    cfg = config_from_dict(CircumnavigationConfig, scenario.section("circumnavigation"), "circumnavigation")
    vehicle = scenario.vehicle
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    standoff = getattr(model, "standoff", None) or getattr(getattr(model, "config", None), "standoff_m", None)
    target, D, levels = default_geometry(problem.structure.coordinates, cfg,
                                         min_clearance=vehicle.min_clearance, standoff=standoff)
    r_struct = float(np.max(np.linalg.norm(problem.structure.coordinates[:, :2] - target, axis=1)))
    if D < r_struct + vehicle.min_clearance - 1e-9:
        raise ScenarioError(f"circumnavigation.D_star: {D:.2f} m is within vehicle.min_clearance = "
                            f"{vehicle.min_clearance} m of the structure (its radius about the target is "
                            f"{r_struct:.2f} m)")
    cfg.D_star = D
    climb = cfg.climb_speed or 0.4 * vehicle.v_max
    check(climb < vehicle.v_max, f"circumnavigation.climb_speed: must be < vehicle.v_max = {vehicle.v_max}")
    # horizontal speed D * omega and climb speed together stay within v_max
    omega_max = math.sqrt(vehicle.v_max ** 2 - climb ** 2) / D
    notes = []
    if cfg.kappa * (cfg.alpha + TWO_PI) > omega_max:
        # Clipping omega would stall the consensus (all UAVs with a large gap ahead would
        # fly at the same capped speed); a smaller gain keeps the law linear instead.
        kappa = omega_max / (cfg.alpha + TWO_PI)
        notes.append(f"kappa lowered from {cfg.kappa:g} to {kappa:.4g} 1/s so that D* omega stays within "
                     f"vehicle.v_max")
        cfg.kappa = kappa
    if cfg.varsigma_inf is None:
        cfg.varsigma_inf = cfg.spacing_tolerance * TWO_PI / len(problem.starts)
    if cfg.rule == "A" and len(problem.starts) > 1:
        lam_ring = _ring_bound_terms(len(problem.starts), cfg.kappa)[0]
        if cfg.lambda_varsigma >= cfg.kappa * lam_ring:   # Lemma 5.2 needs a slower threshold
            notes.append(f"lambda_varsigma lowered from {cfg.lambda_varsigma:g} to "
                         f"{0.98 * cfg.kappa * lam_ring:.4g} 1/s (must stay below kappa lambda)")
            cfg.lambda_varsigma = 0.98 * cfg.kappa * lam_ring
    run = simulate(problem.starts, config=cfg, target=target, altitudes=levels, climb_speed=climb,
                   omega_max=omega_max, progress=progress, should_stop=should_stop)
    trajectories = [AgentTrajectory(t=run.t.copy(), p=run.p[i], n=run.n[i], mode=run.mode[i])
                    for i in range(len(run.p))]
    C_star = cfg.C_star or float(scenario.section("inspection").get("C_star", 2.0))
    coverage = cumulated_coverage(trajectories, problem.q, problem.m, model)
    surface = problem.surface
    agents = []
    for i, tr in enumerate(trajectories):
        clear = float(surface.segment_min_distance(tr.p[:-1], tr.p[1:]).min()) if len(tr.p) > 1 else \
            float(surface.distance(tr.p).min())
        agents.append({"id": i, "cloud_accesses": int(len(run.access_times[i])),
                       "bearing_measurements": int(len(run.measurement_times[i])),
                       "path_length_m": tr.path_length, "flight_time_s": float(tr.t[-1] - tr.t[0]),
                       "min_clearance_m": clear})
    keep = _thin(len(run.t), 4000)
    history = {"t": run.t[keep], "radius_error": run.radius_error[keep],
               "spacing_error": run.spacing_error[keep], "beta": run.beta[keep], "level": run.level[keep]}
    completed = bool(run.completed and not run.stopped)
    min_sep = min_separation(trajectories)
    warnings = list(notes)
    if min_sep is not None and min_sep < vehicle.min_separation:
        # the seed's controller has no collision avoidance (its ch. 5 names it future work)
        warnings.append(f"UAVs come {min_sep:.2f} m close, below vehicle.min_separation = "
                        f"{vehicle.min_separation} m, while converging to the orbit")
    return PlanResult(
        planner="circumnavigation", completed=completed,
        t_complete=float(run.t_end) if completed else None, n_landmarks=len(problem.q),
        coverage_fraction=float(np.mean(coverage >= C_star)), wall_time_s=time.perf_counter() - t0,
        agents=agents, min_separation_m=min_sep, history=history,
        trajectories=trajectories,
        extra={
            "circumnavigation": {
                "rule": cfg.rule, "D_star_m": D, "target_xy_m": target.tolist(), "altitudes_m": levels,
                "stagger_m": cfg.stagger,
                "kappa": cfg.kappa, "alpha": cfg.alpha, "omega_max_rad_s": omega_max,
                "kappa_requested": float(scenario.section("circumnavigation").get("kappa", 1.0)),
                "t_converged_s": run.t_converged, "accesses_before_convergence": run.accesses_before_convergence,
                "level_done_times_s": run.level_done_times, "C_star": C_star,
                "final_radius_error_m": float(run.radius_error[-1]),
                "final_spacing_error_rad": float(run.spacing_error[-1]),
            },
            "cloud_access_events": [{"t": e["t"], "agent": e["agent"], "reason": e["reason"]}
                                    for e in run.access_log[:20000]],
            "landmark_coverage": coverage.tolist(),
            "warnings": warnings,
        })
