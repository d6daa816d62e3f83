"""Seed §3.9 (Table 3.1, Figs 3.2-3.4): event-triggered pinning of five Chua oscillators.

What the runs show about Table 3.1 (module docstring of :mod:`planner.planners.pinning`
has the same account):

* the printed constants are used literally (a = b = 0.9, m0 = -1.34, m1 = -0.73, C = 5 I,
  K = 30 I, all-to-all unit couplings, the pin schedule, varsigma0 = 1, lambda = 0.3) and
  they reproduce every other number of §3.9 exactly (lambda(t) = 6.14 / 2.88 / 0). The
  printed 6.14 also pins the coupling: a degree-normalised Laplacian gives 2.20, C and K
  swapped or -L other values (``summary.json``, ``coupling_checks_lambda0``).
* with exactly located update instants, after a transient of a few seconds each node's
  inter-event time is *stationary*: the error shrinks in proportion to the threshold, so the
  pattern of updates repeats at every scale. The pinned nodes 1-2 are reproduced (stationary
  0.058-0.061 s), the unpinned nodes 3-5 are not (0.084-0.097 s against 0.115-0.123 s) for
  every variant of the model tried (``variants``: other and larger initial conditions, a
  reference at the origin, the max norm, lambda_varsigma = 0.1, fixed-step RK4 and Euler
  checks down to 0.1 ms), nor for any reading of "average" (``averaging_definitions``).
  Other information patterns move away from the table: neighbour states held at their
  broadcasts give 0.018 s on every node; polled at one's own updates the loop is not
  stationary and the pinned nodes average about half the seed's values over [0, 30] s
  (``polled_states_0_30``).
* traced cause: the seed's values come out when the trigger is checked only at the accepted
  steps of an adaptive RK45 solver restarted after every update (a MATLAB ode45 loop without
  event location): three random initial conditions give 0.058 / 0.052 / 0.110 / 0.107 /
  0.116 s (rows "adaptive solver (seed-like)"). The late detection lengthens every interval.
  The value depends on the solver tolerance (``tolerance_sweep``, fig3_t31_tolerance_sweep:
  rtol 1e-4 gives 0.045 s everywhere, 1e-7 0.13 s), and rtol 1e-6 is the one of the six tried
  closest to the table, so the runs demonstrate the mechanism; the seed's own settings are
  not printed. Nodes 3-5 are interchangeable, so their spread (seed 0.115-0.123 s) is
  initial-condition noise: compare their mean.
* the event pattern is sensitive: moving one update instant by ~1e-9 s changes a node's
  [0, 10] s mean by up to 12 %, so single short runs are noisy.
"""

from __future__ import annotations

import time
from typing import Any
from pathlib import Path

import numpy as np

from planner.planners.pinning import (
    SEED_TABLE_3_1,
    ChuaParams,
    PinningConfig,
    connectivity,
    seed_pin_schedule,
    simulate_pinning,
)
from planner.thesis import figures
from planner.thesis.rows import row, write_json

CHAPTER = "3"
R0 = np.array([0.5, 0.1, -0.2])
"""Reference initial state (the seed does not print its initial conditions)."""


def initial_states(seed: int = 0, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Random agent states in [-scale, scale]^3 (fixed ``seed``) and the reference start."""
    rng = np.random.default_rng(seed)
    return scale * rng.uniform(-1, 1, (5, 3)), R0 * scale


def window_means(update_times: list[np.ndarray], edges) -> np.ndarray:
    """(W, N) mean inter-event time per window [edges[k], edges[k+1]) of the later event."""
    out = np.full((len(edges) - 1, len(update_times)), np.nan)
    for i, u in enumerate(update_times):
        gaps, ends = np.diff(u), u[1:]
        for k in range(len(edges) - 1):
            sel = (ends >= edges[k]) & (ends < edges[k + 1])
            if sel.any():
                out[k, i] = gaps[sel].mean()
    return out


def lipschitz_constant(params: ChuaParams = ChuaParams()) -> float:
    """Exact Lipschitz constant of the piecewise-linear Chua field in the 2-norm: the
    largest spectral norm of its Jacobian over the inner (slope m0) and outer (m1) regions."""

    def jac(m):
        return np.array([[-params.a * (1 + m), params.a, 0.0], [1.0, -1.0, 1.0], [0.0, -params.b, 0.0]])

    return float(max(np.linalg.norm(jac(params.m0), 2), np.linalg.norm(jac(params.m1), 2)))


SOLVER_RTOLS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
"""Relative tolerances of the adaptive-solver sweep (atol = rtol / 1000)."""
SEED_LIKE: dict[str, Any] = {"event_detection": "solver_steps", "solver_rtol": 1e-6, "solver_atol": 1e-9}
"""The simulation that reproduces Table 3.1: trigger checked at the accepted steps of RK45."""
IC_SEEDS = (0, 1, 2)
"""Random initial conditions the seed-like runs average over."""


def seed_like_means(seeds=IC_SEEDS, t_final: float = 30.0, **overrides) -> np.ndarray:
    """(S, N) [0, t_final] mean inter-event times of the seed-like simulation, one row per
    initial-condition seed."""
    kw = {**SEED_LIKE, **overrides}
    return np.array(
        [
            simulate_pinning(*initial_states(s), config=PinningConfig(t_final=t_final, **kw)).mean_inter_event()
            for s in seeds
        ]
    )


def averaging_definitions(run, t_final: float) -> dict:
    """(N,) per-node averages under the readings of "average inter-event time" one could take."""
    ups, reasons = run.update_times, run.update_reasons
    return {
        "mean_gap": run.mean_inter_event(),
        "T_over_updates_after_0": np.array([t_final / max(len(u) - 1, 1) for u in ups]),
        "T_over_updates_with_0": np.array([t_final / len(u) for u in ups]),
        "threshold_events_only": np.array([t_final / max(sum(r == "threshold" for r in rs), 1) for rs in reasons]),
    }


def coupling_checks() -> dict:
    """lambda(0) (eq. 3.16, pins 1 and 2) under the readings of the coupling one could take:
    only unit weights with the plain Laplacian L = D - W and C = 5 I, K = 30 I give the
    printed 6.14."""
    W = np.ones((5, 5)) - np.eye(5)
    p0 = seed_pin_schedule(0.1)
    C, K = 5 * np.eye(3), 30 * np.eye(3)
    return {
        "unit_weights_L": connectivity(W, p0, C, K),
        "degree_normalised_L_over_4": connectivity(W / 4, p0, C, K),
        "C_and_K_swapped": connectivity(W, p0, K, C),
        "minus_L": float(np.linalg.eigvalsh(np.kron(-(np.diag(W.sum(1)) - W), C) + np.kron(np.diag(p0), K)).min()),
    }


def run(out: Path, quick: bool = False) -> dict:
    """Simulate §3.9, draw Figs 3.2-3.4 and the Table 3.1 checks into ``out`` and return
    ``{"rows", "summary", "figures"}``."""
    out.mkdir(parents=True, exist_ok=True)
    t_final = 10.0 if quick else 30.0
    cpu0 = time.process_time()
    x0, r0 = initial_states(0)
    main = simulate_pinning(x0, r0, config=PinningConfig(t_final=t_final))
    free = simulate_pinning(x0, r0, config=PinningConfig(t_final=t_final, c_gain=1e-12, k_gain=1e-12, varsigma0=1e12))
    means = main.mean_inter_event()
    edges = np.arange(0.0, t_final + 1e-9, 5.0 if quick else 10.0)
    windows = window_means(main.update_times, edges)
    # the seed-like simulation is cheap (< 1 s of CPU per 30 s run): always the seed's horizon
    seed_like = seed_like_means()
    sweep_seeds = IC_SEEDS[:1] if quick else IC_SEEDS
    sweep = np.array([seed_like_means(sweep_seeds, solver_rtol=rt, solver_atol=rt / 1000) for rt in SOLVER_RTOLS])
    probe = simulate_pinning(x0, r0, config=PinningConfig(t_final=30.0, **SEED_LIKE))
    variants = {}
    if not quick:  # what else could explain Table 3.1: each on [0, 10], stationary window [5, 10)
        specs: dict[str, tuple[Any, dict[str, Any]]] = {
            "ics_seed1": (initial_states(1), {}),
            "ics_seed2": (initial_states(2), {}),
            "ics_3x_larger": (initial_states(3, 3.0), {}),
            "reference_at_origin": ((x0, np.zeros(3)), {}),
            "max_norm": (initial_states(0), {"trigger_norm": "inf"}),
            "grid_check_10ms": (initial_states(0), {"event_detection": "grid", "dt": 0.01}),
            "euler_grid_1ms": (initial_states(0), {"integrator": "euler", "event_detection": "grid", "dt": 1e-3}),
            "euler_grid_0.1ms": (initial_states(0), {"integrator": "euler", "event_detection": "grid", "dt": 1e-4}),
            "lambda_varsigma_0.1": (initial_states(0), {"lambda_varsigma": 0.1}),
            "broadcast_states": (initial_states(0), {"neighbour_states": "broadcast"}),
            "polled_states": (initial_states(0), {"neighbour_states": "polled"}),
        }
        for name, ((vx, vr), kw) in specs.items():
            v = simulate_pinning(vx, vr, config=PinningConfig(t_final=10.0, **kw))
            variants[name] = {
                "mean_0_10": v.mean_inter_event(),
                "stationary_5_10": window_means(v.update_times, [5.0, 10.0])[0],
            }
        # polled states are not stationary (the pinned nodes keep speeding up): the whole horizon
        polled = simulate_pinning(x0, r0, config=PinningConfig(t_final=30.0, neighbour_states="polled"))
        variants_30 = {
            "polled_states_0_30": {
                "mean_0_30": polled.mean_inter_event(),
                "window_means_10s": window_means(polled.update_times, [0.0, 10.0, 20.0, 30.0]),
            }
        }
    else:
        variants_30 = {}
    cpu = time.process_time() - cpu0
    W = np.ones((5, 5)) - np.eye(5)
    C, K = 5 * np.eye(3), 30 * np.eye(3)
    lams = [connectivity(W, seed_pin_schedule(t), C, K) for t in (0.1, 0.8, 0.95)]
    horizon = f"[0, {t_final:g}] s" + (" (quick run; the seed averages over [0, 30] s)" if quick else "")
    rows = [
        row(CHAPTER, "lambda(0) (pins 1, 2)", 6.14, lams[0], "min eig(L kron C + P kron K), exact"),
        row(CHAPTER, "lambda after t = 0.75 (pin 2)", 2.88, lams[1], "exact"),
        row(CHAPTER, "lambda after t = 0.90 (no pin)", 0.0, lams[2], "exact", kind="zero"),
        row(
            CHAPTER,
            "Lipschitz constant lambda_f",
            3.54,
            lipschitz_constant(),
            "project: the exact constant (largest spectral norm of the Jacobian over both linear regions). "
            "The seed quotes 3.54 from Liuzza et al. (2013): a valid but conservative constant; the "
            "connectivity condition (time-average lambda = 4.97 > lambda_f + lambda_varsigma) holds with both",
        ),
    ]
    stationary = windows[-1]
    like_mean = seed_like.mean(axis=0)
    unpinned_seed = float(np.mean(SEED_TABLE_3_1[2:]))
    for i, (ref, val) in enumerate(zip(SEED_TABLE_3_1, means)):
        expl = (
            f"exact event location (the printed model); mean over {horizon}; stationary last-window mean "
            f"{stationary[i]:.3f} s. "
        )
        if i < 2:
            expl += (
                "Pinned node: the transient of the first seconds (shorter intervals from the unknown initial "
                "conditions) pulls the average down; the stationary value is the comparable one."
            )
        else:
            expl += (
                "Exactly located events give 0.084-0.097 s for every initial condition, threshold decay, norm, "
                "fixed-step check and integrator tried (summary.json 'variants'); neighbour states held at "
                "their broadcasts give 0.018 s, polled at one's own updates the pinned nodes fall to about "
                "half the seed's values ('polled_states_0_30'). "
                f"Traced cause: the seed's value is reproduced ({like_mean[i]:.3f} s, rows 'adaptive solver') "
                "when the trigger is checked only at the accepted steps of an adaptive RK45 solver restarted "
                "at each update (late detection lengthens every interval)."
            )
        rows.append(row(CHAPTER, f"Table 3.1 node {i + 1} mean inter-event time", ref, float(val), expl, unit="s"))
    for i, ref in enumerate(SEED_TABLE_3_1):
        expl = (
            f"trigger checked at the accepted steps of RK45 (rtol 1e-6, atol 1e-9, restarted at every update, "
            f"as a MATLAB ode45 loop without event location does); [0, 30] s, mean over {len(IC_SEEDS)} random "
            f"initial conditions (per IC: {', '.join(f'{v:.3f}' for v in seed_like[:, i])} s). The seed does "
            "not state its integrator; the value depends on the tolerance (fig3_t31_tolerance_sweep.png: "
            "rtol 1e-4 gives 0.045 s, 1e-7 0.13 s), so this demonstrates the mechanism, it is not a unique "
            "reconstruction."
        )
        if i >= 2:
            expl += (
                " Nodes 3-5 are interchangeable (same couplings, never pinned): their differences here and in "
                f"the seed (0.115-0.123 s) are initial-condition noise; nodes 3-5 together average "
                f"{seed_like[:, 2:].mean():.3f} s against the seed's {unpinned_seed:.3f} s."
            )
        rows.append(
            row(
                CHAPTER,
                f"Table 3.1 node {i + 1} mean inter-event time, adaptive solver (seed-like)",
                ref,
                float(like_mean[i]),
                expl,
                unit="s",
            )
        )
    summary = {
        "inter_event_times": {"project": means, "thesis": SEED_TABLE_3_1, "horizon_s": t_final},
        "inter_event_times_seed_like": {
            "config": SEED_LIKE,
            "ic_seeds": IC_SEEDS,
            "per_ic_s": seed_like,
            "mean_s": like_mean,
            "unpinned_mean_s": float(seed_like[:, 2:].mean()),
            "max_mismatch_ratio": probe.max_mismatch_ratio,
            "error_norm_t30": float(probe.error_norm[-1]),
        },
        "tolerance_sweep": {"rtol": SOLVER_RTOLS, "ic_seeds": sweep_seeds, "means_s": sweep},
        "averaging_definitions": averaging_definitions(main, t_final),
        "coupling_checks_lambda0": coupling_checks(),
        "window_means": {"edges_s": edges, "per_node_s": windows},
        "updates": [len(u) for u in main.update_times],
        "shortest_inter_event_s": float(min(np.diff(u).min() for u in main.update_times)),
        "error_norm": {
            "t0": float(main.error_norm[0]),
            "t_final": float(main.error_norm[-1]),
            "bound_e0_exp": float(main.error_norm[0] * np.exp(-0.3 * t_final)),
        },
        "uncontrolled_error_t_final": float(free.error_norm[-1]),
        "max_mismatch_ratio": main.max_mismatch_ratio,
        "messages": {"broadcasts": main.broadcasts, "acquisitions": main.acquisitions},
        "variants": variants,
        **variants_30,
        "cpu_s": cpu,
    }
    paths = figures.pinning_figures(main, free, out)
    bars = {
        "exact events, last window (main run)": stationary,
        "adaptive solver steps, rtol 1e-6, [0, 30] s (3 ICs)": like_mean,
    }
    bars.update({name: v["stationary_5_10"] for name, v in variants.items() if name != "polled_states"})
    if variants_30:  # not stationary: its whole-run mean is the comparable number
        bars["polled_states, [0, 30] s"] = variants_30["polled_states_0_30"]["mean_0_30"]
    paths.append(
        figures.table_3_1_variants(
            bars,
            SEED_TABLE_3_1,
            out / "fig3_t31_variants.png",
            "Table 3.1 checks: mean inter-event time per model variant (variants: [5, 10) s window)",
        )
    )
    paths.append(
        figures.tolerance_sweep(
            SOLVER_RTOLS,
            sweep,
            SEED_TABLE_3_1,
            out / "fig3_t31_tolerance_sweep.png",
            "Trigger checked at adaptive RK45 steps: mean inter-event time vs tolerance",
        )
    )
    write_json(out / "summary.json", summary)
    return {"rows": rows, "summary": summary, "figures": [p.name for p in paths]}
