"""Speed of the chapter 6 coverage planner: wall time per simulated second, and speed-up
over the per-landmark loop reference (:mod:`bench.coverage_reference`).

Run: ``.venv/bin/python -m bench.coverage [--scenarios planar cylinder] [--reference-s 2]
[--repeats 3]``

For each thesis scenario (``assets/scenarios/thesis_ch6_<name>.json``):

1. the planner (:func:`planner.planners.coverage.simulate`) over the scenario's whole horizon,
   without stopping at convergence: wall time per simulated second, for both of its paths
   -- with the compiled kernels (numba, :mod:`planner._jit`) and the pure numpy path
   (``PLANNER_JIT=0``). The kernels are loaded (or compiled) by a short warm-up run first;
   that one-off cost per process is printed separately;
2. the reference over the first ``--reference-s`` simulated seconds (it is slow): wall
   time per simulated second and the speed-up of each path, both over the whole-run figure
   and over a run of the same interval (set-up included), plus a check that both
   implementations computed the same thing over that interval (largest relative
   difference of the Gamma history, same partition, same communications);
3. scaling with the number of landmarks: the same on the planar room with ``--grids``
   finer landmark grids (50 x 50 = 2500 and 100 x 100 = 10 000 by default; the planner
   over ``--grid-vectorised-s``). The numpy path's step is about fifty numpy calls
   whatever M; at the thesis sizes (M = 300-625) their fixed cost of ~1 us each dominates,
   which is what the compiled kernels remove.

``--reference-s 100`` runs the reference over (nearly) the whole horizon instead: slow
(about a minute per scenario) but it checks both implementations over hundreds of
communications.

Every timing is the fastest of ``--repeats`` runs (the reference: of ``--repeats`` too),
on one thread. The machine is shared: the load average is printed with the figures, and
CPU time (``time.process_time``) next to wall time, as it is less sensitive to other
processes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]

import numpy as np  # noqa: E402

from tests.reference.coverage_reference import simulate_reference  # noqa: E402
from planner._jit import jit_enabled  # noqa: E402
from planner.planners.coverage import CoverageConfig, make_model, simulate  # noqa: E402
from planner.plan import build_problem  # noqa: E402
from planner.scenario import config_from_dict, config_to_dict, load_scenario  # noqa: E402


def _load(name: str, grid: int | None = None):
    path = ROOT / "assets" / "scenarios" / f"thesis_ch6_{name}.json"
    if grid is None:
        scenario = load_scenario(path)
    else:  # the same room, a finer landmark grid
        data = json.loads(path.read_text())
        data["landmarks"] = {"grid": [grid, grid]}
        scenario = load_scenario(data, base_dir=str(path.parent))
    problem = build_problem(scenario)
    config = config_from_dict(CoverageConfig, scenario.section("coverage"), "coverage")
    return scenario, problem, config, make_model(scenario.perception)


class _Clock:
    """Wall time and CPU time (``time.process_time``, less sensitive to other processes on
    a shared machine) of a block."""

    def __enter__(self):
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self._w, time.process_time() - self._c


def _vectorised(problem, scenario, config, model):
    with _Clock() as clock:
        run = simulate(
            problem.q,
            problem.m,
            problem.starts,
            problem.start_directions,
            model,
            config,
            vehicle=scenario.vehicle,
            surface=problem.surface,
        )
    return run, clock


def _fastest(run, repeats: int):
    """``run()`` ``repeats`` times: its last result and the fastest clock."""
    best = None
    for _ in range(max(1, repeats)):
        result, clock = run()
        best = clock if best is None or clock.wall < best.wall else best
    return result, best


class _Path:
    """``with _Path(jit):`` the planner's compiled kernels on (if available) or off."""

    def __init__(self, jit: bool):
        self.jit = jit

    def __enter__(self):
        self._old = os.environ.get("PLANNER_JIT")
        os.environ["PLANNER_JIT"] = "1" if self.jit else "0"

    def __exit__(self, *exc):
        if self._old is None:
            os.environ.pop("PLANNER_JIT", None)
        else:
            os.environ["PLANNER_JIT"] = self._old


def bench(
    name: str, reference_s: float, grid: int | None = None, vectorised_s: float | None = None, repeats: int = 3
) -> dict:
    """Figures of one scenario; ``vectorised_s`` limits the planner's timing run (default:
    the scenario's whole horizon)."""
    scenario, problem, config, model = _load(name, grid)
    full = CoverageConfig(
        **{
            **config_to_dict(config),
            "stop_when_converged": False,
            **({} if vectorised_s is None else {"t_final": vectorised_s}),
        }
    )
    short = CoverageConfig(**{**config_to_dict(full), "t_final": reference_s, "record_every_s": full.dt})
    ref, ref_clock = _fastest(lambda: _timed_reference(problem, scenario, model, short), repeats)
    out = {
        "scenario": name if grid is None else f"{name}, {grid} x {grid} grid",
        "agents": len(problem.starts),
        "landmarks": len(problem.q),
        "dt": full.dt,
        "reference_sim_s": reference_s,
        "ref_wall_per_sim_s": ref_clock.wall / reference_s,
        "ref_cpu_per_sim_s": ref_clock.cpu / reference_s,
        "compiled_available": jit_enabled(),
        "paths": {},
    }
    for label, jit in (("compiled", True), ("numpy", False)):
        if jit and not out["compiled_available"]:
            continue
        with _Path(jit):
            warm = CoverageConfig(**{**config_to_dict(short), "t_final": 5 * full.dt})
            _, first = _vectorised(problem, scenario, warm, model)  # loads / compiles the kernels
            run, whole = _fastest(lambda: _vectorised(problem, scenario, full, model), repeats)
            vec, same = _fastest(lambda: _vectorised(problem, scenario, short, model), repeats)
        sim_s = float(run.t[-1])
        rel = np.max(np.abs(vec.gamma - ref["gamma"]) / np.maximum(np.abs(ref["gamma"]), 1e-300))
        same_comms = [(c["t"], c["from"], c["to"], c["count"]) for c in vec.communications] == [
            (c["t"], c["from"], c["to"], c["count"]) for c in ref["communications"]
        ]
        out["paths"][label] = {
            "warm_up_s": first.wall,
            "simulated_s": sim_s,
            "wall_s": whole.wall,
            "wall_per_sim_s": whole.wall / sim_s,
            "cpu_per_sim_s": whole.cpu / sim_s,
            "max_flow_drop_relative": run.max_flow_drop,
            "converged": run.converged,
            "communications": len(run.communications),
            "speedup": out["ref_wall_per_sim_s"] / (whole.wall / sim_s),
            "speedup_cpu": out["ref_cpu_per_sim_s"] / (whole.cpu / sim_s),
            "vec_short_wall_per_sim_s": same.wall / reference_s,
            "speedup_same_interval": ref_clock.wall / same.wall,
            "gamma_rel_diff": float(rel),
            "same_partition": bool(np.array_equal(vec.owner, ref["owner"])),
            "same_communications": same_comms,
            "short_communications": len(vec.communications),
        }
    return out


def _timed_reference(problem, scenario, model, config):
    with _Clock() as clock:
        ref = simulate_reference(
            problem.q,
            problem.m,
            problem.starts,
            problem.start_directions,
            model,
            config,
            vehicle=scenario.vehicle,
            surface=problem.surface,
        )
    return ref, clock


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="*", default=["planar", "cylinder"])
    parser.add_argument(
        "--reference-s",
        type=float,
        default=2.0,
        help="simulated seconds run by both implementations (the reference is slow)",
    )
    parser.add_argument(
        "--grids",
        nargs="*",
        type=int,
        default=[50, 100],
        help="also the planar room with a G x G landmark grid (scaling with M)",
    )
    parser.add_argument(
        "--grid-reference-s", type=float, default=0.2, help="simulated seconds of the reference in the scaling runs"
    )
    parser.add_argument(
        "--grid-vectorised-s",
        type=float,
        default=5.0,
        help="simulated seconds of the planner's timing in the scaling runs",
    )
    parser.add_argument("--repeats", type=int, default=3, help="timings are the fastest of this many runs")
    args = parser.parse_args(argv)
    print(
        f"load average before: {tuple(round(x, 2) for x in os.getloadavg())}  (2 cores shared; figures "
        "are inflated by contention)"
    )
    runs = [(name, args.reference_s, None) for name in args.scenarios]
    runs += [("planar", args.grid_reference_s, g) for g in args.grids]
    for name, reference_s, grid in runs:
        r = bench(
            name, reference_s, grid, vectorised_s=None if grid is None else args.grid_vectorised_s, repeats=args.repeats
        )
        print(f"\n[{r['scenario']}] N = {r['agents']}, M = {r['landmarks']}, dt = {r['dt']} s")
        print(
            f"  per-landmark loops: first {r['reference_sim_s']:g} simulated s -> "
            f"{1e3 * r['ref_wall_per_sim_s']:.0f} ms wall ({1e3 * r['ref_cpu_per_sim_s']:.0f} ms CPU) per "
            "simulated s"
        )
        if not r["compiled_available"]:
            print("  compiled kernels: not available (numba not installed, or PLANNER_JIT=0)")
        for label, f in r["paths"].items():
            print(
                f"  {label} path: {f['simulated_s']:.1f} simulated s ({f['communications']} communications) "
                f"in {f['wall_s']:.2f} s wall -> {1e3 * f['wall_per_sim_s']:.2f} ms wall "
                f"({1e3 * f['cpu_per_sim_s']:.2f} ms CPU) per simulated s -> speed-up {f['speedup']:.0f}x wall "
                f"({f['speedup_cpu']:.0f}x CPU); over the same {r['reference_sim_s']:g} s "
                f"{f['speedup_same_interval']:.0f}x wall ({1e3 * f['vec_short_wall_per_sim_s']:.1f} ms per "
                f"simulated s, set-up included); warm-up run {f['warm_up_s']:.2f} s"
            )
            print(
                f"    Voronoi reached: {f['converged']}, largest flow drop of Gamma "
                f"{f['max_flow_drop_relative']:.1e} rel.; same result as the reference over "
                f"{r['reference_sim_s']:g} s ({f['short_communications']} communications): Gamma history max "
                f"rel. diff {f['gamma_rel_diff']:.1e}, partition {'equal' if f['same_partition'] else 'DIFFERENT'}, "
                f"communications {'equal' if f['same_communications'] else 'DIFFERENT'}"
            )
        print(f"  load average now: {tuple(round(x, 2) for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
