"""Seed §3.9 (Table 3.1, Figs 3.2-3.4): event-triggered pinning of five Chua oscillators.

What the runs show about Table 3.1 (module docstring of :mod:`planner.planners.pinning`
has the same account):

* the printed constants are used literally (a = b = 0.9, m0 = -1.34, m1 = -0.73, C = 5 I,
  K = 30 I, all-to-all unit couplings, the pin schedule, varsigma0 = 1, lambda = 0.3) and
  they reproduce every other number of §3.9 exactly (lambda(t) = 6.14 / 2.88 / 0);
* after a transient of a few seconds each node's inter-event time is *stationary*: the
  closed loop is piecewise linear, the error shrinks in proportion to the threshold, so the
  pattern of updates repeats at every scale. The unpinned nodes 3-5 average 0.088-0.094 s
  in the windows [10, 20) and [20, 30) s of the main run, and 0.084-0.097 s in the window
  [5, 10) s of every variant tried: two more random initial conditions, initial conditions
  3x larger, the max norm instead of the 2-norm in the trigger, a trigger checked only at
  the end of each 10 ms step, and lambda_varsigma = 0.1 instead of 0.3 (``summary.json``,
  ``variants``). No choice of the unknown initial conditions can therefore move the
  [0, 30] s average of nodes 3-5 to the printed 0.115-0.123 s.
* the pinned nodes 1-2 are reproduced: [0, 30] s means 0.056 / 0.050 s against 0.061 /
  0.054 s (-9 %, -8 %), stationary windows 0.061 / 0.058 s.
* the remaining 21-33 % on the unpinned nodes is not explained by anything printed; the
  report lists it as *not reproduced* with the runs above as evidence. The event pattern
  is also very sensitive: moving one update instant by ~1e-9 s (another root finder)
  changes a node's [0, 10] s mean by up to 12 %, so single short runs are noisy.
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


def run(out: Path, quick: bool = False) -> dict:
    """Simulate §3.9, draw Figs 3.2-3.4 into ``out`` and return ``{"rows", "summary", "figures"}``."""
    out.mkdir(parents=True, exist_ok=True)
    t_final = 10.0 if quick else 30.0
    cpu0 = time.process_time()
    x0, r0 = initial_states(0)
    main = simulate_pinning(x0, r0, config=PinningConfig(t_final=t_final))
    free = simulate_pinning(x0, r0, config=PinningConfig(t_final=t_final, c_gain=1e-12, k_gain=1e-12, varsigma0=1e12))
    means = main.mean_inter_event()
    edges = np.arange(0.0, t_final + 1e-9, 5.0 if quick else 10.0)
    windows = window_means(main.update_times, edges)
    variants = {}
    if not quick:  # what could explain Table 3.1: each on [0, 10], stationary window [5, 10)
        specs: dict[str, tuple[Any, dict[str, Any]]] = {
            "ics_seed1": (initial_states(1), {}),
            "ics_seed2": (initial_states(2), {}),
            "ics_3x_larger": (initial_states(3, 3.0), {}),
            "max_norm": (initial_states(0), {"trigger_norm": "inf"}),
            "grid_check_10ms": (initial_states(0), {"event_detection": "grid", "dt": 0.01}),
            "lambda_varsigma_0.1": (initial_states(0), {"lambda_varsigma": 0.1}),
        }
        for name, ((vx, vr), kw) in specs.items():
            v = simulate_pinning(vx, vr, config=PinningConfig(t_final=10.0, **kw))
            variants[name] = {
                "mean_0_10": v.mean_inter_event(),
                "stationary_5_10": window_means(v.update_times, [5.0, 10.0])[0],
            }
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
    for i, (ref, val) in enumerate(zip(SEED_TABLE_3_1, means)):
        pinned = i < 2
        expl = f"mean over {horizon}; stationary last-window mean {stationary[i]:.3f} s. "
        if pinned:
            expl += (
                "Pinned node: the transient of the first seconds (shorter intervals from the "
                "unknown initial conditions) pulls the average down; the stationary value is "
                "the comparable one."
            )
        else:
            expl += (
                "NOT reproduced: the stationary inter-event time of the unpinned nodes is "
                "0.084-0.097 s for every initial condition, threshold decay, norm and event "
                "detection tried (summary.json 'variants'), so the printed value cannot come "
                "from the printed model and unknown initial conditions; cause not found."
            )
        rows.append(row(CHAPTER, f"Table 3.1 node {i + 1} mean inter-event time", ref, float(val), expl, unit="s"))
    summary = {
        "inter_event_times": {"project": means, "thesis": SEED_TABLE_3_1, "horizon_s": t_final},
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
        "cpu_s": cpu,
    }
    paths = figures.pinning_figures(main, free, out)
    write_json(out / "summary.json", summary)
    return {"rows": rows, "summary": summary, "figures": [p.name for p in paths]}
