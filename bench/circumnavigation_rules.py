"""Seed §5.5: Rule A vs Rule B over random initial conditions on the circle.

N = 5 UAVs already on the circle (the seed starts its Monte Carlo there), kappa = 1,
alpha = 0.5, Rule A with varsigma_i,0 = 10 and lambda_varsigma = 0.68; each initial
condition is used for both rules. t_c is the first cloud access at which every gap is
within 1 % of 2 pi / N. Prints the mean convergence time and the mean number of accesses
before convergence per rule next to the seed's figures (A: 6.32 s, 316; B: 14.98 s, 103).

    .venv/bin/python -m bench.circumnavigation_rules [--ics 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import stats

from planner.planners.circumnavigation import CircumnavigationConfig, random_circle_starts, simulate

SEED = {"A": (6.32, 316), "B": (14.98, 103)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ics", type=int, default=100, help="number of random initial conditions")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first initial condition")
    parser.add_argument("--t-max", type=float, default=25.0, help="simulated time limit per run (seed: 25 s)")
    args = parser.parse_args()
    rows = {"A": [], "B": []}
    wall = {"A": 0.0, "B": 0.0}
    for k in range(args.ics):
        starts = random_circle_starts(5, seed=args.seed + k)
        for rule in "AB":
            cfg = CircumnavigationConfig(D_star=1.0, kappa=1.0, alpha=0.5, rule=rule, t_max=args.t_max,
                                         varsigma0=10.0, lambda_varsigma=0.68)
            t0 = time.perf_counter()
            run = simulate(starts, config=cfg, stop_at_convergence=True, sample_dt=0.1)
            wall[rule] += time.perf_counter() - t0
            rows[rule].append((np.nan if run.t_converged is None else run.t_converged,
                               np.nan if run.accesses_before_convergence is None else run.accesses_before_convergence))
    print(f"{args.ics} initial conditions (seeds {args.seed}..{args.seed + args.ics - 1}), N = 5, kappa = 1, alpha = 0.5")
    print("rule  converged  mean t_c [s]  (seed)  mean accesses  (seed)  access rate [Hz]  wall [s]")
    res = {}
    for rule in "AB":
        arr = np.asarray(rows[rule], dtype=np.float64)
        ok = np.isfinite(arr[:, 0])
        res[rule] = arr
        rate = np.nanmean(arr[:, 1] / arr[:, 0])
        print(f"{rule:>4}  {ok.sum():>5}/{len(arr):<3}  {np.nanmean(arr[:, 0]):>12.2f}  {SEED[rule][0]:>6.2f}"
              f"  {np.nanmean(arr[:, 1]):>13.1f}  {SEED[rule][1]:>6d}  {rate:>16.1f}  {wall[rule]:>8.1f}")
    both = np.isfinite(res["A"][:, 0]) & np.isfinite(res["B"][:, 0])
    dt = stats.ttest_rel(res["A"][both, 0], res["B"][both, 0])
    da = stats.ttest_rel(res["A"][both, 1], res["B"][both, 1])
    print(f"paired t-test A vs B: convergence time p = {dt.pvalue:.2g}, accesses p = {da.pvalue:.2g}")
    print(f"A faster on {np.mean(res['A'][both, 0] < res['B'][both, 0]) * 100:.0f} % of the ICs, "
          f"B fewer accesses on {np.mean(res['B'][both, 1] < res['A'][both, 1]) * 100:.0f} %")
    print("load average %.2f %.2f %.2f (wall times are inflated on a shared machine)" % os.getloadavg())


if __name__ == "__main__":
    main()
