"""Speed of the chapter 6 coverage planner: wall time per simulated second, and speed-up
over the per-landmark loop reference (:mod:`bench.coverage_reference`).

Run: ``.venv/bin/python bench/coverage.py [--scenarios planar cylinder] [--reference-s 2]``

For each thesis scenario (``assets/scenarios/thesis_ch6_<name>.json``):

1. the vectorised planner (:func:`planner.coverage.simulate`) over the scenario's whole
   horizon, without stopping at convergence: wall time per simulated second;
2. both implementations over the first ``--reference-s`` simulated seconds (the reference
   is slow): wall time per simulated second of each, the speed-up, and a check that they
   computed the same thing (largest relative difference of the Gamma history, same final
   partition, same communication instants).

The machine is shared: the load average is printed with the figures, which are inflated
when it is high. Timings are one run each on one thread.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.coverage_reference import simulate_reference  # noqa: E402
from planner.coverage import CoverageConfig, make_model, simulate  # noqa: E402
from planner.plan import build_problem  # noqa: E402
from planner.scenario import config_from_dict, config_to_dict, load_scenario  # noqa: E402


def _load(name: str):
    scenario = load_scenario(ROOT / "assets" / "scenarios" / f"thesis_ch6_{name}.json")
    problem = build_problem(scenario)
    config = config_from_dict(CoverageConfig, scenario.section("coverage"), "coverage")
    return scenario, problem, config, make_model(scenario.perception)


def _vectorised(problem, scenario, config, model):
    t0 = time.perf_counter()
    run = simulate(problem.q, problem.m, problem.starts, problem.start_directions, model, config,
                   vehicle=scenario.vehicle, surface=problem.surface)
    return run, time.perf_counter() - t0


def bench(name: str, reference_s: float) -> dict:
    scenario, problem, config, model = _load(name)
    full = CoverageConfig(**{**config_to_dict(config), "stop_when_converged": False})
    run, wall = _vectorised(problem, scenario, full, model)
    sim_s = float(run.t[-1])

    short = CoverageConfig(**{**config_to_dict(full), "t_final": reference_s, "record_every_s": full.dt})
    vec, vec_wall = _vectorised(problem, scenario, short, model)
    t0 = time.perf_counter()
    ref = simulate_reference(problem.q, problem.m, problem.starts, problem.start_directions, model, short,
                             vehicle=scenario.vehicle, surface=problem.surface)
    ref_wall = time.perf_counter() - t0
    rel = np.max(np.abs(vec.gamma - ref["gamma"]) / np.maximum(np.abs(ref["gamma"]), 1e-300))
    same_comms = [(c["t"], c["from"], c["to"], c["count"]) for c in vec.communications] == \
        [(c["t"], c["from"], c["to"], c["count"]) for c in ref["communications"]]
    return {
        "scenario": name, "agents": len(problem.starts), "landmarks": len(problem.q), "dt": full.dt,
        "simulated_s": sim_s, "wall_s": wall, "wall_per_sim_s": wall / sim_s,
        "max_flow_drop_relative": run.max_flow_drop, "converged": run.converged,
        "reference_sim_s": reference_s, "vec_wall_per_sim_s": vec_wall / reference_s,
        "ref_wall_per_sim_s": ref_wall / reference_s, "speedup": ref_wall / vec_wall,
        "gamma_rel_diff": float(rel), "same_partition": bool(np.array_equal(vec.owner, ref["owner"])),
        "same_communications": same_comms, "communications": len(vec.communications),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["planar", "cylinder"])
    parser.add_argument("--reference-s", type=float, default=2.0,
                        help="simulated seconds run by both implementations (the reference is slow)")
    args = parser.parse_args(argv)
    print(f"load average before: {tuple(round(x, 2) for x in os.getloadavg())}  (2 cores shared; figures "
          "are inflated by contention)")
    for name in args.scenarios:
        r = bench(name, args.reference_s)
        print(f"\n[{r['scenario']}] N = {r['agents']}, M = {r['landmarks']}, dt = {r['dt']} s")
        print(f"  vectorised, whole run: {r['simulated_s']:.1f} simulated s in {r['wall_s']:.2f} s wall "
              f"-> {1e3 * r['wall_per_sim_s']:.1f} ms per simulated s "
              f"(converged: {r['converged']}, largest flow drop of Gamma {r['max_flow_drop_relative']:.1e} rel.)")
        print(f"  first {r['reference_sim_s']:g} simulated s, {r['communications']} communications: "
              f"vectorised {1e3 * r['vec_wall_per_sim_s']:.1f} ms/sim s, per-landmark loops "
              f"{1e3 * r['ref_wall_per_sim_s']:.0f} ms/sim s -> speed-up {r['speedup']:.0f}x")
        print(f"  same result: Gamma history max rel. diff {r['gamma_rel_diff']:.1e}, partition "
              f"{'equal' if r['same_partition'] else 'DIFFERENT'}, communications "
              f"{'equal' if r['same_communications'] else 'DIFFERENT'}")
        print(f"  load average now: {tuple(round(x, 2) for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
