"""Seed §5.5: Rule A vs Rule B and the ROS-like run (Figs 5.2-5.6) with the report rows.

20 random initial conditions on the circle (N = 5, kappa = 1, alpha = 0.5) under Rule B,
Rule A with exact event times and Rule A with its trigger checked every 25 ms (what the
seed's figures correspond to, see planner/planners/circumnavigation/__init__.py); one of
them drawn under both rules (Figs 5.2, 5.3); the seed's ROS run (starts (1, 0), (2, 3),
(-2, -2), (-1, -2), (2, 2), alpha = 0.4, kappa = 0.2, Rule B, D* = 1.5 m, not printed) --
trajectories, gaps, accesses (Figs 5.4-5.6). Writes ``summary.json`` (``rule_A``,
``rule_B``: convergence time, accesses, frequencies before and after convergence).
The 100-condition comparison is ``python -m bench.circumnavigation_rules``.
Run: ``python examples/04_circumnavigation_rules.py --out figures/ch5``.
"""

from _figures import chapter_example
from planner.thesis import ch5


if __name__ == "__main__":
    chapter_example(ch5, __doc__.splitlines()[0], "figures/ch5")
