"""Exact, event-driven simulation of the ch. 5 controller (bearing measurements, cloud
accesses under Rule A or B, optional altitude levels)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from planner.cloud.packets import PacketRepository
from planner.scenario import MODE_NAMES, ScenarioError

from planner.planners.circumnavigation.config import TWO_PI, _MODE, _ORBIT_MODE, CircumnavigationConfig
from planner.planners.circumnavigation.geometry import gap_target, ring_gaps
from planner.planners.circumnavigation.rule_a import RuleABound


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


def simulate(
    starts: np.ndarray,
    *,
    config: CircumnavigationConfig,
    target=(0.0, 0.0),
    altitudes: list[float] | None = None,
    climb_speed: float = 1.0,
    omega_max: float | None = None,
    t_max: float | None = None,
    sample_dt: float | None = None,
    stop_at_convergence: bool = False,
    progress: Callable[[dict], None] | None = None,
    progress_every: float = 1.0,
    should_stop: Callable[[], bool] | None = None,
) -> CircumnavigationRun:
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
    rule_a = RuleABound(cfg, N) if cfg.rule == "A" else None
    pitch = math.radians(cfg.gimbal_pitch_deg)

    # ---- state: every UAV circles its target estimate c_i at radius D ----
    c = np.zeros((N, 2))
    th = np.zeros(N)  # phase of y - c at t_ref
    t_ref = np.zeros(N)
    om = np.full(N, min(cfg.kappa * cfg.alpha, om_cap))
    swept = np.zeros(N)  # angle swept since the last bearing measurement
    cum = np.zeros(N)  # total angle swept (lap counting)
    next_access = np.zeros(N)
    meas_times: list[list[float]] = [[] for _ in range(N)]
    access_times: list[list[float]] = [[] for _ in range(N)]
    access_log: list[dict] = []
    repo = PacketRepository(N)

    planar = altitudes is None
    levels = [0.0] if altitudes is None else [float(z) for z in altitudes]
    z_ref = np.zeros(N) if planar or starts.shape[1] == 2 else starts[:, 2].copy()
    # vertical deconfliction (product addition): UAV i flies its level + offset_i
    z_offsets = np.zeros(N) if planar else (np.arange(N) - 0.5 * (N - 1)) * cfg.stagger
    t_zref = np.zeros(N)
    climbing = np.zeros(N, dtype=bool)
    level = 0
    level_converged_at: np.ndarray | None = None  # cum angles when the level converged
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
        c[i] = yi + D * phi  # eq. 5.6a
        th[i] = math.atan2(-phi[1], -phi[0])
        swept[i] = 0.0
        meas_times[i].append(t)

    def bearing_angle(i: int) -> float:  # angle of phi_hat_i at t_ref[i]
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
        pred = pkt["angle"] + pkt["omega"] * (t - pkt["t"])  # eq. 5.9 (ccw)
        beta_hat = float(np.mod(pred - a_i, TWO_PI)) if N > 1 else TWO_PI
        omega = min(cfg.kappa * (cfg.alpha + beta_hat), om_cap)  # eq. 5.5a
        if rule_a is not None:
            nxt = rule_a.next_access(i, t, omega, pkt["omega"], pkt["next"])
            reason = "rule_A"
        else:
            nxt = t + max(beta_hat, 1e-6) / omega  # eq. 5.29
            reason = "rule_B"
        nxt = max(nxt, t + cfg.min_access_interval)
        if cfg.access_step > 0:  # fixed-step trigger check (seed §5.5 emulation)
            k_now = round(t / cfg.access_step)
            nxt = max(math.ceil(nxt / cfg.access_step - 1e-9), k_now + 1) * cfg.access_step
        om[i] = omega
        next_access[i] = nxt
        repo.access(i, t, {"t": t, "angle": a_i, "omega": omega, "next": nxt}, reason=reason)
        access_times[i].append(t)
        access_log.append({"t": t, "agent": i, "reason": reason, "beta_hat": beta_hat, "omega": omega})
        return beta_hat, omega

    # ---- t = 0: first bearing measurement, seed the repository, first accesses ----
    for i in range(N):
        th[i] = 0.0  # so that measure() sees y = y0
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
            progress(
                {
                    "t": t,
                    "coverage_fraction": len(level_done) / len(levels),
                    "E_true": None,
                    "E_cloud": None,
                    "agents": [
                        {
                            "id": i,
                            "mode": MODE_NAMES[int(out_mode[-1][i])],
                            "p": out_p[-1][i].tolist(),
                            "n": cam[i].tolist(),
                        }
                        for i in range(N)
                    ],
                    "cloud_accesses": pending_events,
                    "radius_error": r_err,
                    "spacing_error": s_err,
                    "level": level,
                }
            )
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
        t=np.asarray(out_t),
        p=np.stack(out_p, axis=1),
        n=np.stack(out_n, axis=1),
        mode=mode,
        beta=np.asarray(out_beta),
        radius_error=np.asarray(out_r),
        spacing_error=np.asarray(out_s),
        level=np.asarray(out_level),
        access_times=[np.asarray(a) for a in access_times],
        measurement_times=[np.asarray(m) for m in meas_times],
        access_log=access_log,
        t_converged=t_conv,
        accesses_before_convergence=acc_conv,
        level_done_times=level_done,
        t_end=t_now,
        completed=completed,
        stopped=stopped,
    )
