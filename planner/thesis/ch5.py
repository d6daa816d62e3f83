"""Seed §5.5 (Figs 5.2-5.6): Rule A vs Rule B Monte Carlo and the ROS-like run.

Rule A's access figures, traced (module docstring of
:mod:`planner.planners.circumnavigation` has the same account):

* with exact event times the printed bound (5.27) grows at rate omega_i + omega_j ~ 3.5
  rad/s while the threshold varsigma(t) = 10 e^{-0.68 t} shrinks, so after convergence the
  interval between two accesses of one agent is ~varsigma(t) / 3.5 and the access rate
  grows like e^{0.68 t} without bound (about 1e7 accesses/s by t = 25 s). A *finite*
  post-convergence average such as the printed 203 Hz needs a cap: a fixed-step simulation
  that checks the trigger once per step allows at most N / step accesses per second, and
  5 / 203 Hz = 0.0246 s. Re-running with the trigger checked on a 0.025 s grid
  (``access_step = 0.025``) gives ~200 Hz after convergence, ~50 Hz before it and ~390
  accesses before convergence instead of ~750 with exact events: the seed's Rule A figures
  are those of a simulation with a ~25 ms step, not of the event-exact rule.
* Rule B (5.29) only depends on the sweep angle, so its figures do not depend on the step.
"""

from __future__ import annotations

import math
import time
from typing import Literal
from pathlib import Path

import numpy as np

from planner.planners.circumnavigation import (
    CircumnavigationConfig,
    gap_target,
    ring_bound_terms,
    random_circle_starts,
    ring_gaps,
    simulate,
)
from planner.thesis import figures
from planner.thesis.rows import row, write_json

CHAPTER = "5"
T_SEED = 25.0
"""Duration of each Monte Carlo run in the seed, s."""
SEED_STEP = 0.025
"""Trigger-check grid that reproduces the seed's post-convergence access rate, s (5 / 203 Hz)."""
ROS_STARTS = np.array([[1.0, 0.0], [2.0, 3.0], [-2.0, -2.0], [-1.0, -2.0], [2.0, 2.0]])


def _cfg(rule: Literal["A", "B"], **kw) -> CircumnavigationConfig:
    return CircumnavigationConfig(
        D_star=1.0, kappa=1.0, alpha=0.5, rule=rule, t_max=T_SEED, varsigma0=10.0, lambda_varsigma=0.68, **kw
    )


def _accesses(run) -> np.ndarray:
    return np.sort(np.concatenate(run.access_times))


def monte_carlo(n_ics: int, *, exact_post: bool = True, t_grid: float = T_SEED, seed: int = 0) -> dict:
    """Per initial condition: t_c, accesses up to t_c and the access rates before and after
    t_c, for Rule B, Rule A (exact events) and Rule A on the seed's 25 ms grid. Post-
    convergence rates are measured on [t_c, 25 s], except for the exact Rule A (only on
    [t_c, t_c + 1 s], and only with ``exact_post``) whose rate diverges; ``t_grid`` shortens
    the runs of Rule A on the grid (its post-convergence rate is saturated within a second)."""
    out: dict[str, dict[str, list[float]]] = {
        k: {"t_c": [], "accesses": [], "rate_before_hz": [], "rate_after_hz": []} for k in ("A", "A_grid", "B")
    }
    for k in range(n_ics):
        starts = random_circle_starts(5, seed=seed + k)
        for key, cfg in (("B", _cfg("B")), ("A_grid", _cfg("A", access_step=SEED_STEP)), ("A", _cfg("A"))):
            exact = key == "A"
            first = simulate(
                starts,
                config=cfg,
                stop_at_convergence=exact,
                sample_dt=0.5,
                t_max=t_grid if key == "A_grid" else T_SEED,
            )
            tc, rec = first.t_converged, out[key]
            if tc is None:
                for name in rec:
                    rec[name].append(math.nan)
                continue
            rec["t_c"].append(tc)
            accesses = int(first.accesses_before_convergence or 0)  # set whenever t_converged is
            rec["accesses"].append(accesses)
            rec["rate_before_hz"].append(accesses / tc)
            after = math.nan
            if not exact:
                after = np.count_nonzero(_accesses(first) > tc) / (first.t_end - tc)
            elif exact_post:
                post = simulate(starts, config=cfg, t_max=tc + 1.0, sample_dt=0.5)
                after = np.count_nonzero(_accesses(post) > tc) / 1.0
            rec["rate_after_hz"].append(after)
    return out


def _stats(values) -> dict:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return {"mean": None, "sem": None, "n": 0}
    return {
        "mean": float(a.mean()),
        "sem": float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else None,
        "n": int(len(a)),
    }


def run(out: Path, quick: bool = False) -> dict:
    """Monte Carlo (quick: 3 initial conditions, else 20) and the ROS-like run; Figs 5.2-5.6."""
    out.mkdir(parents=True, exist_ok=True)
    cpu0 = time.process_time()
    n_ics = 3 if quick else 20
    mc = monte_carlo(n_ics, exact_post=not quick, t_grid=12.0 if quick else T_SEED)
    stats = {k: {m: _stats(v) for m, v in rec.items()} for k, rec in mc.items()}
    lam, _, _ = ring_bound_terms(5, 1.0)
    paths = []
    starts = random_circle_starts(5, seed=0)
    runs: tuple[tuple[Literal["A", "B"], str, str], ...] = (
        ("A", "fig5_2_rule_A_gaps.png", "5.2"),
        ("B", "fig5_3_rule_B_gaps.png", "5.3"),
    )
    for rule, fig, num in runs:
        r = simulate(starts, config=_cfg(rule), sample_dt=0.02, t_max=T_SEED if rule == "B" else 12.0)
        paths.append(figures.gaps_figure(r, out / fig, f"Rule {rule}: gaps (seed Fig. {num})", 2 * math.pi / 5))
    ros_cfg = CircumnavigationConfig(D_star=1.5, kappa=0.2, alpha=0.4, rule="B", t_max=150.0 if quick else 300.0)
    ros = simulate(ROS_STARTS, config=ros_cfg, sample_dt=0.05)
    ros_rate = float(np.mean([len(a) / ros.t_end for a in ros.access_times]))
    target = gap_target(ring_gaps(ROS_STARTS, np.zeros(2)))
    # Rule B once converged: one access per sweep of the gap, rate kappa (alpha + gap) / gap
    steady = {w: ros_cfg.kappa * (ros_cfg.alpha + w * 2 * math.pi / 5) / (w * 2 * math.pi / 5) for w in (1, 2)}
    paths.append(
        figures.trajectories_figure(
            ros, (0.0, 0.0), out / "fig5_4_ros_trajectories.png", "ROS-like run: trajectories (seed Fig. 5.4)"
        )
    )
    paths.append(figures.gaps_figure(ros, out / "fig5_5_ros_gaps.png", "ROS-like run: gaps (seed Fig. 5.5)", target))
    paths.append(
        figures.access_raster(
            ros,
            out / "fig5_6_ros_accesses.png",
            "ROS-like run: cloud accesses (x), bearing measurements (|) (seed Fig. 5.6)",
        )
    )

    def m(key, name):
        return stats[key][name]["mean"]

    def se(key, name):
        s = stats[key][name]["sem"]
        return "" if s is None else f" +- {s:.2g} (s.e.m., {stats[key][name]['n']} ICs)"

    grid = f"Rule A with the trigger checked every {SEED_STEP * 1000:.0f} ms (seed emulation)"
    rows = [
        row(CHAPTER, "lambda = min Re eig(R)", 0.69, lam, "exact"),
        row(
            CHAPTER,
            "Rule A mean convergence time t_c",
            6.32,
            m("A", "t_c"),
            f"exact events{se('A', 't_c')}; seed averages 100 random ICs",
            unit="s",
        ),
        row(CHAPTER, "Rule B mean convergence time t_c", 14.98, m("B", "t_c"), f"{se('B', 't_c')}", unit="s"),
        row(
            CHAPTER,
            "Rule A accesses before convergence",
            316,
            m("A", "accesses"),
            f"exact events{se('A', 'accesses')}: NOT the seed's simulation; the seed's figures are those of a "
            f"fixed-step trigger check (next rows)",
        ),
        row(
            CHAPTER,
            "Rule A accesses before convergence, 25 ms trigger grid",
            316,
            m("A_grid", "accesses"),
            f"{grid}{se('A_grid', 'accesses')}; the rest of the gap is the t_c of the ICs drawn "
            f"(accesses = t_c x rate)",
        ),
        row(CHAPTER, "Rule B accesses before convergence", 103, m("B", "accesses"), f"{se('B', 'accesses')}"),
        row(
            CHAPTER,
            "Rule A access frequency before convergence",
            50,
            m("A", "rate_before_hz"),
            f"exact events{se('A', 'rate_before_hz')}",
            unit="Hz",
        ),
        row(
            CHAPTER,
            "Rule A access frequency before convergence, 25 ms grid",
            50,
            m("A_grid", "rate_before_hz"),
            f"{grid}{se('A_grid', 'rate_before_hz')}",
            unit="Hz",
        ),
        row(
            CHAPTER,
            "Rule B access frequency before convergence",
            7,
            m("B", "rate_before_hz"),
            f"{se('B', 'rate_before_hz')}",
            unit="Hz",
        ),
        row(
            CHAPTER,
            "Rule A access frequency after convergence",
            203,
            m("A", "rate_after_hz"),
            "exact events, measured on [t_c, t_c + 1 s] only: the rate grows like e^{0.68 t} without bound "
            "(threshold -> 0), so no finite average over [t_c, 25 s] exists",
            unit="Hz",
        ),
        row(
            CHAPTER,
            "Rule A access frequency after convergence, 25 ms grid",
            203,
            m("A_grid", "rate_after_hz"),
            f"{grid}, on [t_c, {12 if quick else 25} s]{se('A_grid', 'rate_after_hz')}: saturates at "
            f"N / step = 200 Hz, the seed's 203 Hz",
            unit="Hz",
        ),
        row(
            CHAPTER,
            "Rule B access frequency after convergence",
            7,
            m("B", "rate_after_hz"),
            f"{se('B', 'rate_after_hz')}",
            unit="Hz",
        ),
        row(
            CHAPTER,
            "ROS run: access rate per agent",
            0.3,
            ros_rate,
            f"Rule B, kappa = 0.2, alpha = 0.4, the printed starts, D* = 1.5 m (not printed), mean over "
            f"{ros.t_end:.0f} s; seed: 'approximately 0.3 Hz' (one digit). Once converged Rule B accesses once "
            f"per sweep of the gap, kappa (alpha + gap) / gap = {steady[1]:.3f} Hz for gaps 2 pi / 5 and "
            f"{steady[2]:.3f} Hz for 4 pi / 5; the printed starts, taken in the ring order 1 -> 2 -> ... -> 5, "
            f"wind {'twice' if abs(target - 4 * math.pi / 5) < 1e-6 else 'once'} around the target "
            f"(gaps -> {target:.3f} rad), so the steady rate is {steady[2 if abs(target - 4 * math.pi / 5) < 1e-6 else 1]:.3f} Hz",
            unit="Hz",
        ),
    ]
    summary = {
        "rule_A": stats["A"],
        "rule_A_grid_25ms": stats["A_grid"],
        "rule_B": stats["B"],
        "per_ic": mc,
        "n_ics": n_ics,
        "lambda": lam,
        "ros": {
            "t_converged": ros.t_converged,
            "access_rate_per_agent_hz": ros_rate,
            "final_radius_error_m": float(ros.radius_error[-1]),
            "final_spacing_error_rad": float(ros.spacing_error[-1]),
        },
        "cpu_s": time.process_time() - cpu0,
    }
    write_json(out / "summary.json", summary)
    return {"rows": rows, "summary": summary, "figures": [p.name for p in paths]}
