"""Seed §6.9-6.10: event-triggered coverage (Figs 6.3-6.7, 6.10-6.12) and its report rows.

Runs the three ch. 6 scenarios of ``assets/scenarios`` (planar room, cylinder, two-UAV
experiment) through the coverage planner, draws the partition snapshots at the seed's
instants and the coverage curves, and writes ``summary.json`` (Voronoi residuals, final
coverage, final poses) next to them. Same code as ``inspection-planner thesis``.
Run: ``python examples/05_coverage_ch6.py --out figures/ch6``.
"""

from _figures import load_note, out_dir
from planner.thesis import ch6


def main() -> None:
    out = out_dir(__doc__.splitlines()[0], "figures/ch6")
    res = ch6.run(out, quick=False)
    for r in res["rows"]:
        print(f"{r['quantity']}: seed {r['thesis']}, project {r['project']:.4g}")
    print(f"CPU {res['summary']['cpu_s']:.1f} s ({load_note()}); figures: {', '.join(res['figures'])}")


if __name__ == "__main__":
    main()
