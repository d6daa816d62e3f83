"""Seed §5.5: circumnavigation with Rule A and Rule B, and the ROS-like run (Figs 5.2-5.6).

First one random initial condition on the circle (N = 5, kappa = 1, alpha = 0.5) under
both rules (Figs 5.2, 5.3); then the seed's ROS run: starts (1, 0), (2, 3), (-2, -2),
(-1, -2), (2, 2), alpha = 0.4, kappa = 0.2, Rule B, target at the origin, D* = 1.5 (the
seed gives neither) -- trajectories, gaps and accesses (Figs 5.4-5.6). The 100-condition
comparison is ``bench/circumnavigation_rules.py``.
Run: ``python examples/04_circumnavigation_rules.py --out figures``.
"""

import math

import numpy as np

from _figures import access_raster, gaps_figure, load_note, out_dir, trajectories_figure
from planner.planners.circumnavigation import (CircumnavigationConfig, gap_target, random_circle_starts,
                                      ring_gaps, simulate)

ROS_STARTS = np.array([[1.0, 0.0], [2.0, 3.0], [-2.0, -2.0], [-1.0, -2.0], [2.0, 2.0]])


def main() -> None:
    out = out_dir(__doc__.splitlines()[0], "figures")
    starts = random_circle_starts(5, seed=0)
    for rule, fig in (("A", "fig5_2_rule_A_gaps.png"), ("B", "fig5_3_rule_B_gaps.png")):
        cfg = CircumnavigationConfig(D_star=1.0, kappa=1.0, alpha=0.5, rule=rule, t_max=25.0)
        run = simulate(starts, config=cfg, sample_dt=0.02, t_max=25.0 if rule == "B" else 12.0)
        print(f"Rule {rule}: converged at t_c = {run.t_converged:.2f} s after "
              f"{run.accesses_before_convergence} accesses")
        gaps_figure(run, out / fig, f"Rule {rule}: gaps beta_i(t) (seed Fig. {'5.2' if rule == 'A' else '5.3'})",
                    2 * math.pi / 5)
    cfg = CircumnavigationConfig(D_star=1.5, kappa=0.2, alpha=0.4, rule="B", t_max=300.0)
    run = simulate(ROS_STARTS, config=cfg, sample_dt=0.05)
    target = gap_target(ring_gaps(ROS_STARTS, np.zeros(2)))
    rates = [len(a) / run.t_end for a in run.access_times]
    print(f"ROS run: converged at t_c = {run.t_converged:.1f} s; final radius error {run.radius_error[-1]:.2e} m, "
          f"spacing error {run.spacing_error[-1]:.2e} rad (gaps -> {target:.4f} = 4 pi / 5: the starts wind "
          f"twice); access rate per UAV {np.mean(rates):.2f} Hz (seed: about 0.3 Hz)")
    print(load_note())
    trajectories_figure(run, (0.0, 0.0), out / "fig5_4_ros_trajectories.png", "ROS-like run: trajectories (seed Fig. 5.4)")
    gaps_figure(run, out / "fig5_5_ros_gaps.png", "ROS-like run: gaps beta_i(t) (seed Fig. 5.5)", target)
    access_raster(run, out / "fig5_6_ros_accesses.png", "ROS-like run: cloud accesses (x), bearing measurements (|)")
    for name in ("fig5_2_rule_A_gaps", "fig5_3_rule_B_gaps", "fig5_4_ros_trajectories", "fig5_5_ros_gaps",
                 "fig5_6_ros_accesses"):
        print(f"wrote {out / (name + '.png')}")


if __name__ == "__main__":
    main()
