"""Seed §4.8 (Figs 4.3, 4.4): cloud-supported formation, practical and asymptotic runs.

The seed reports two numbers (lambda = 0.5 and ||B_T|| = 2.45) and two qualitative facts:
accesses do not accumulate, and in the practical run they "seem to become less frequent
over time". The runs here measure the per-agent access rate in 5 s windows: it halves
during the first ~10 s and then stays at ~3.2 accesses/s per agent in both runs, every
access triggered by the sigma bound (none by Omega).

Why it plateaus (variants in ``summary.json``, practical run, 40 s): the plateau is set by
the conservatism of the bound, not by the threshold or the disturbance. After convergence
sigma grows mainly through the bound on the neighbours' unknown controls, which the cloud
computes from eta_hat; eta_hat settles at the practical radius, itself proportional to
varsigma_inf (+ delta_inf), so threshold and growth rate scale together and the interval
does not change: varsigma_inf = 2 instead of 0.5 gives 3.0/s, no disturbance at all 2.9/s,
while the seed's c_F = 1 (an under-estimate of ||exp(F t)|| for its non-normal F, kept
computed here) gives 1.85/s. So neither run can keep thinning its accesses; "less frequent
over time" describes the transient the seed's figure shows, and "no accumulation" (a
positive minimum interval, Lemma 4.5) holds in both runs.
"""

from __future__ import annotations

import time
from typing import Any
from pathlib import Path

import numpy as np

from planner.planners.formation import FormationConfig, practical_radius, seed_graph, simulate_formation
from planner.thesis import figures
from planner.thesis.rows import row, write_json

CHAPTER = "4"
WINDOW_S = 5.0
"""Width of the windows in which the access rate is measured, s."""


def access_rate_windows(run, t_final: float, window: float = WINDOW_S) -> tuple[np.ndarray, np.ndarray]:
    """(edges, per-agent accesses/s in each window) from every access after t = 0."""
    edges = np.arange(0.0, t_final + 1e-9, window)
    times = np.concatenate([a[1:] for a in run.access_times])
    counts, _ = np.histogram(times, edges)
    return edges, counts / window / len(run.access_times)


def run(out: Path, quick: bool = False) -> dict:
    """Both §4.8 simulations, Figs 4.3/4.4 into ``out``; returns rows, summary, figures."""
    out.mkdir(parents=True, exist_ok=True)
    t_final = 20.0 if quick else 40.0
    rng = np.random.default_rng(0)
    p0, v0 = rng.uniform(-5, 5, (4, 2)), rng.uniform(-1, 1, (4, 2))
    cpu0 = time.process_time()
    summary: dict[str, Any] = {}
    paths: list = []
    rows = []
    for name, fig, cfg in (
        ("practical", "fig4_3_practical.png", FormationConfig(t_final=t_final)),
        ("asymptotic", "fig4_4_asymptotic.png", FormationConfig(t_final=t_final, delta_inf=0.0, varsigma_inf=0.0)),
    ):
        res = simulate_formation(p0, v0, config=cfg)
        edges, rate = access_rate_windows(res, t_final)
        gaps = np.concatenate([np.diff(a) for a in res.access_times])
        reasons = [r for rs in res.access_reasons for r in rs]
        late = res.t >= t_final - 10.0
        summary[name] = {
            "lambda": res.lam,
            "norm_B_T": res.norm_B_T,
            "c_F": res.c_F,
            "xi_norm_0": float(res.xi_norm[0]),
            "xi_norm_max_last_10s": float(res.xi_norm[late].max()),
            "epsilon_eq_4_17": practical_radius(cfg, seed_graph()),
            "access_rate_edges_s": edges,
            "access_rate_per_agent_hz": rate,
            "min_access_interval_s": float(gaps.min()),
            "accesses": [len(a) for a in res.access_times],
            "omega_triggered_fraction": float(np.mean(np.asarray(reasons) == "Omega")) if reasons else None,
            "max_mismatch_ratio": float((res.u_tilde / cfg.varsigma(res.t)[:, None]).max()),
        }
        paths.append(
            figures.formation_figure(
                res, out / fig, f"{name.capitalize()} convergence (seed Fig. {'4.3' if name == 'practical' else '4.4'})"
            )
        )
        if name == "practical":
            rows += [
                row(CHAPTER, "lambda = -max Re eig(F_e,r)", 0.5, res.lam, "exact"),
                row(CHAPTER, "||B_T||", 2.45, res.norm_B_T, "Frobenius norm (the seed's value)"),
            ]
        first, last = rate[0], rate[-1]
        rows.append(
            row(
                CHAPTER,
                f"{name} run: accesses/s per agent, last window / first window",
                None,
                last / first,
                f"seed: qualitative ('{'become less frequent over time' if name == 'practical' else 'do not accumulate'}'). "
                f"Rate per 5 s window falls from {first:.2f} to {rate[min(2, len(rate) - 1)]:.2f} /s and then "
                f"plateaus (last {last:.2f} /s), set by the bound's conservatism: the cloud's bound on the "
                f"neighbours' controls scales with the threshold (see the module docstring and summary.json "
                f"'practical_variants': seed c_F = 1 lowers it, varsigma_inf and the disturbance do not); "
                f"minimum interval {gaps.min():.3f} s > 0, so no accumulation.",
                kind="qualitative",
            )
        )
    variants = (
        {"c_F_1": {"c_F": 1.0}}
        if quick
        else {
            "c_F_1": {"c_F": 1.0},
            "varsigma_inf_2": {"varsigma_inf": 2.0},
            "no_disturbance": {"delta0": 1e-9, "delta_inf": 0.0},
        }
    )
    summary["practical_variants"] = {}
    for name, kw in variants.items():
        cfg = FormationConfig(t_final=t_final, **kw)
        res = simulate_formation(p0, v0, config=cfg)
        summary["practical_variants"][name] = {
            "config": kw,
            "access_rate_per_agent_hz": access_rate_windows(res, t_final)[1],
        }
    summary["cpu_s"] = time.process_time() - cpu0
    write_json(out / "summary.json", summary)
    return {"rows": rows, "summary": summary, "figures": [p.name for p in paths]}
