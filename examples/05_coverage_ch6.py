"""Seed §6.9-6.10: event-triggered coverage (Figs 6.3-6.12) and its report rows.

Runs the four ch. 6 scenarios of ``assets/scenarios`` (planar room, planar lab experiment
of Figs 6.8-6.9, cylinder, two-UAV experiment) through the coverage planner, draws the partition snapshots at the seed's
instants and the coverage curves, and writes ``summary.json`` (Voronoi residuals, final
coverage, final poses) next to them. Same code as ``inspection-planner thesis``.
Run: ``python examples/05_coverage_ch6.py --out figures/ch6``.
"""

from _figures import chapter_example
from planner.thesis import ch6


if __name__ == "__main__":
    chapter_example(ch6, __doc__.splitlines()[0], "figures/ch6")
