"""Seed §4.8, second simulation: vanishing disturbances, asymptotic convergence (Fig. 4.4).

N = 4 agents in the plane, graph of Fig. 4.2, kp = 0.5, kv = 1, delta0 = 0.2,
lambda_delta = 0.45, delta_inf = 0, varsigma0 = 5, lambda_varsigma = 0.4,
varsigma_inf = 0, alpha = 0.05. The seed gives no initial conditions: random ones with
a fixed seed. Run: ``python examples/02_formation_asymptotic.py --out figures``.
"""

import time

import numpy as np

from _figures import formation_figure, load_note, out_dir
from planner.formation import FormationConfig, practical_radius, seed_graph, simulate_formation


def main() -> None:
    out = out_dir(__doc__.splitlines()[0], "figures")
    cfg = FormationConfig(delta_inf=0.0, varsigma_inf=0.0, t_final=40.0)
    rng = np.random.default_rng(0)
    p0, v0 = rng.uniform(-5, 5, (4, 2)), rng.uniform(-1, 1, (4, 2))
    t0 = time.perf_counter()
    run = simulate_formation(p0, v0, config=cfg)
    wall = time.perf_counter() - t0
    eps = practical_radius(cfg, seed_graph())
    gaps = [np.diff(a) for a in run.access_times]
    print(f"lambda = {run.lam:.3f}, ||B_T|| = {run.norm_B_T:.3f}, c_F = {run.c_F:.2f}")
    print(f"||xi(0)|| = {run.xi_norm[0]:.3f}, max ||xi|| over the last 10 s = "
          f"{run.xi_norm[run.t >= cfg.t_final - 10].max():.4f} (epsilon of eq. 4.17 = {eps:.3f})")
    for i, g in enumerate(gaps):
        print(f"agent {i + 1}: {len(g) + 1} accesses, interval min {g.min():.3f} s, mean {g.mean():.3f} s")
    print(f"max ||u_tilde|| / varsigma = {(run.u_tilde / cfg.varsigma(run.t)[:, None]).max():.3f} (<= 1)")
    print(f"wall time {wall:.2f} s ({load_note()})")
    formation_figure(run, out / "fig4_4_formation_asymptotic.png",
                     "Vanishing disturbances: asymptotic convergence (seed Fig. 4.4)")
    print(f"wrote {out / 'fig4_4_formation_asymptotic.png'}")


if __name__ == "__main__":
    main()
