"""Seed §7.6: cloud-supported inspection of an extruded sinusoid (Figs 7.5-7.9).

Runs ``assets/scenarios/thesis_ch7_sinusoid.json``, draws the cloud-estimated error, the
cumulative cloud accesses, the trajectories, the active controller of every agent and four
snapshots (landmarks red -> blue as the cloud's estimate goes C* -> 0), and writes
``summary.json`` (completion time, accesses per agent, time share of each controller).
Same code as ``inspection-planner thesis``.
Run: ``python examples/06_inspection_ch7.py --out figures/ch7``.
"""

from _figures import load_note, out_dir
from planner.thesis import ch7


def main() -> None:
    out = out_dir(__doc__.splitlines()[0], "figures/ch7")
    res = ch7.run(out, quick=False)
    s = res["summary"]
    print(
        f"complete at t = {s['t_complete']:.1f} s (seed: about 65 s); accesses per agent {s['accesses']} "
        f"(seed: fewer than 15); controller time shares {s['mode_share_before_completion']}"
    )
    print(f"CPU {s['cpu_s']:.1f} s ({load_note()}); figures: {', '.join(res['figures'])}")


if __name__ == "__main__":
    main()
