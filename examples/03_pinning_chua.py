"""Seed §3.9: event-triggered pinning of 5 Chua oscillators (Figs 3.2-3.4, Table 3.1).

a = b = 0.9, m0 = -1.34, m1 = -0.73, C = 5 I, K = 30 I, all-to-all unit couplings, nodes 1
and 2 pinned on [0, 0.75), node 2 on [0.75, 0.9), none on [0.9, 1), repeated every time
unit; varsigma0 = 1, lambda_varsigma = 0.3, t in [0, 30]. The seed does not print its
initial conditions: random ones in [-1, 1]^3 (fixed seed), reference from (0.5, 0.1, -0.2).
Also runs the variants that test what could explain Table 3.1 and the seed-like simulation
that reproduces it (trigger checked at adaptive RK45 steps; see planner/thesis/ch3.py),
draws them (``fig3_t31_variants.png``, ``fig3_t31_tolerance_sweep.png``) and writes
``summary.json`` (``inter_event_times``, ``inter_event_times_seed_like``, window means,
variants, tolerance sweep). Same code as ``inspection-planner thesis``.
Run: ``python examples/03_pinning_chua.py --out figures/ch3``.
"""

from _figures import chapter_example
from planner.thesis import ch3


if __name__ == "__main__":
    chapter_example(ch3, __doc__.splitlines()[0], "figures/ch3")
