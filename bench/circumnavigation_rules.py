"""Seed §5.5: Rule A vs Rule B over random initial conditions on the circle.

N = 5 UAVs already on the circle (the seed starts its Monte Carlo there), kappa = 1,
alpha = 0.5, Rule A with varsigma_i,0 = 10 and lambda_varsigma = 0.68; each initial
condition is used for Rule B, Rule A with exact event times and Rule A with the trigger
checked every 25 ms (the seed's figures, see planner/planners/circumnavigation/__init__.py).
t_c is the first cloud access at which every gap is within 1 % of 2 pi / N. Prints, per
rule, the mean convergence time, accesses before convergence, access frequency before and
after convergence next to the seed's (A: 6.32 s, 316, 50 Hz, 203 Hz; B: 14.98 s, 103,
7 Hz, 7 Hz), paired t-tests, CPU time and the load average.

    python -m bench.circumnavigation_rules [--ics 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import stats

from planner.thesis.ch5 import SEED_STEP, monte_carlo

SEED = {"A": (6.32, 316, 50, 203), "A_grid": (6.32, 316, 50, 203), "B": (14.98, 103, 7, 7)}
LABEL = {"A": "A exact", "A_grid": f"A {SEED_STEP * 1000:.0f} ms", "B": "B"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ics", type=int, default=100, help="number of random initial conditions")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first initial condition")
    args = parser.parse_args()
    cpu0 = time.process_time()
    mc = monte_carlo(args.ics, seed=args.seed)
    cpu = time.process_time() - cpu0
    print(
        f"{args.ics} initial conditions (seeds {args.seed}..{args.seed + args.ics - 1}), N = 5, kappa = 1, alpha = 0.5"
    )
    print("rule        conv   t_c [s] (seed)  accesses (seed)  before [Hz] (seed)  after [Hz] (seed)")
    for key in ("A", "A_grid", "B"):
        rec = {k: np.asarray(v, dtype=np.float64) for k, v in mc[key].items()}
        ok = np.isfinite(rec["t_c"])
        s = SEED[key]
        print(
            f"{LABEL[key]:<10} {ok.sum():>3}/{len(ok):<3} {np.nanmean(rec['t_c']):>6.2f} ({s[0]:>5.2f})"
            f"  {np.nanmean(rec['accesses']):>8.1f} ({s[1]:>3})  {np.nanmean(rec['rate_before_hz']):>10.1f} ({s[2]:>3})"
            f"  {np.nanmean(rec['rate_after_hz']):>9.1f} ({s[3]:>3})"
        )
    a, b = (np.asarray(mc[k]["t_c"], dtype=np.float64) for k in ("A", "B"))
    aa, ba = (np.asarray(mc[k]["accesses"], dtype=np.float64) for k in ("A", "B"))
    both = np.isfinite(a) & np.isfinite(b)
    if both.sum() > 1:
        print(
            f"paired t-test A vs B: convergence time p = {stats.ttest_rel(a[both], b[both]).pvalue:.2g}, "
            f"accesses p = {stats.ttest_rel(aa[both], ba[both]).pvalue:.2g}"
        )
    print("exact Rule A 'after' is measured on [t_c, t_c + 1 s]: its rate grows without bound")
    print(f"CPU {cpu:.1f} s; load average %.2f %.2f %.2f" % os.getloadavg())


if __name__ == "__main__":
    main()
