"""Seed §3.9: event-triggered pinning of 5 Chua oscillators (Figs 3.2-3.4, Table 3.1).

a = b = 0.9, m0 = -1.34, m1 = -0.73, C = 5 I, K = 30 I, all-to-all unit couplings, nodes 1
and 2 pinned on [0, 0.75), node 2 on [0.75, 0.9), none on [0.9, 1), repeated every time
unit; varsigma0 = 1, lambda_varsigma = 0.3, t in [0, 30]. The seed does not print its
initial conditions: random ones in [-1, 1]^3 (fixed seed), reference from (0.5, 0.1, -0.2).
Run: ``python examples/03_pinning_chua.py --out figures``.
"""

import time

import numpy as np

from _figures import load_note, out_dir, pinning_figures
from planner.planners.pinning import SEED_TABLE_3_1, PinningConfig, simulate_pinning


def main() -> None:
    out = out_dir(__doc__.splitlines()[0], "figures")
    rng = np.random.default_rng(0)
    x0, r0 = rng.uniform(-1, 1, (5, 3)), np.array([0.5, 0.1, -0.2])
    t0 = time.perf_counter()
    run = simulate_pinning(x0, r0, config=PinningConfig())
    wall = time.perf_counter() - t0
    free = simulate_pinning(x0, r0, config=PinningConfig(c_gain=1e-12, k_gain=1e-12, varsigma0=1e12))
    print(f"||e(0)|| = {run.error_norm[0]:.3f}, ||e(30)|| = {run.error_norm[-1]:.2e}; "
          f"||e(0)|| exp(-lambda_varsigma 30) = {run.error_norm[0] * np.exp(-0.3 * 30):.2e} "
          "(eq. 3.18: the error decays at least at the threshold's rate)")
    print(f"without control ||e(30)|| = {free.error_norm[-1]:.3f}")
    print("node  updates  mean inter-event [s]  seed Table 3.1 [s]")
    for i, (mean, ref) in enumerate(zip(run.mean_inter_event(), SEED_TABLE_3_1)):
        print(f"{i + 1:>4}  {len(run.update_times[i]):>7}  {mean:>20.3f}  {ref:>18.3f}")
    gaps = [np.diff(u) for u in run.update_times]
    print(f"shortest inter-event time {min(g.min() for g in gaps):.2e} s; "
          f"messages: {run.broadcasts} control broadcasts, {run.acquisitions} state acquisitions")
    print(f"wall time {wall:.1f} s ({load_note()})")
    for path in pinning_figures(run, free, out):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
