"""Wall-clock and CPU figures of the chapter 7 inspection planner, against the targets of
issue 21.

Run: ``.venv/bin/python -m bench.inspection [--quick] [--skip-turbine] [--skip-scaling] [--big]
[--turbine-seeds] [--startup-only]``

Prints

1. the thesis scenario (``assets/scenarios/thesis_ch7_sinusoid.json``): the planning alone
   (the simulation of a built problem, target <= 0.03 s CPU) and end to end through
   ``run_plan`` (structure loading, landmark sampling, simulation, result), best of 3; then
   the seed's dynamics against the defaults and both access-trigger sums side by side
   (completion time, accesses, peak acceleration and jerk, reversals), and the CPU time of a
   whole ``python -m planner.cli plan`` process of it (target <= 0.4 s) and of the
   chapter 6 thesis scenario (``thesis_ch6_planar.json``, target <= 0.5 s), and where a
   process's start-up goes (fresh processes importing more and more of the plan path);
2. the wind turbine scenario at 20,000 landmarks x 6 UAVs run to completion (target
   <= 2 s CPU); with ``--big`` also 100,000 x 16 (target <= 40 s); with ``--turbine-seeds``
   5k, 10k and 20k landmarks for landmark seeds 0-3 (the mission time's spread, which any
   comparison of two versions' t_complete has to beat);
3. a scaling table: M = 1k, 10k, 100k landmarks on the turbine x N = 1, 4, 16 UAVs, camera
   with occlusion, agents placed at the standoff around the tower and blades; each cell
   runs a FIXED number of steps (``--steps``, default 25) after a warm-up step, so every
   cell is bounded in time; reported as ms per simulated step and pairs evaluated per step;
4. the speed-up of :class:`planner.planners.inspection.InspectionTeam` over the straightforward
   per-agent, per-landmark loop of ``tests/reference/inspection_reference.py`` on the same problem
   (ellipsoid model, no structure), a fixed number of steps (targets >= 50x at M = 100,
   >= 200x at M = 10k);
5. the targets side by side with the figures measured in this run.

The machine is shared: every section prints ``os.getloadavg()``, and the end-to-end runs
also their CPU time (closer to the idle wall time when other processes compete); figures
measured under load are inflated accordingly. Compiled kernels are loaded from numba's
cache (the first run after a change of planner/planners/inspection/kernels.py compiles
them: run twice).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from planner.planners.inspection import InspectionConfig, InspectionTeam  # noqa: E402
from planner.perception import make_perception  # noqa: E402
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig  # noqa: E402
from planner.plan import run_plan  # noqa: E402
from planner.scenario import VehicleLimits, load_scenario  # noqa: E402
from planner.geometry.structure import load_structure  # noqa: E402

SCENARIOS = ROOT / "assets" / "scenarios"

TARGETS: list[tuple[str, str, float, float]] = []
"""(figure, unit, measured, target) of this run, printed at the end (lower is better except
for speed-ups, marked by the unit "x")."""


def record(name: str, unit: str, value: float, target: float) -> None:
    TARGETS.append((name, unit, value, target))


def print_targets() -> None:
    print(f"[targets] this run; {load()}")
    print(f"  {'figure':<48} {'measured':>10} {'target':>10}  met")
    for name, unit, value, target in TARGETS:
        met = value >= target if unit == "x" else value <= target
        bound = ">=" if unit == "x" else "<="
        print(f"  {name:<48} {value:>9.3g}{unit:<1} {bound}{target:>7g}{unit:<1}  {'yes' if met else 'NO'}")


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def _reference_module():
    from tests.reference import inspection_reference

    return inspection_reference


# ------------------------------------------------------------------------------ 1. thesis


def _thesis_variant(overrides: dict) -> dict:
    """One thesis run with ``inspection`` overrides: figures of §7.6 and of the motion."""
    from planner.planners.inspection import GRADIENT

    data = json.loads((SCENARIOS / "thesis_ch7_sinusoid.json").read_text())
    data["inspection"].update(overrides)
    scenario = load_scenario(data, base_dir=str(SCENARIOS))
    c0 = time.process_time()
    result = run_plan(scenario)
    cpu = time.process_time() - c0
    p = np.stack([t.p for t in result.trajectories], axis=1)
    dt = float(data["inspection"]["dt"])
    v = np.diff(p, axis=0) / dt
    moving = np.linalg.norm(v, axis=2) > 0.05
    reversals = (np.einsum("tnk,tnk->tn", v[1:], v[:-1]) < 0) & moving[1:] & moving[:-1]
    modes = np.stack([t.mode for t in result.trajectories], axis=1)
    return {
        "cpu": cpu,
        "t": result.t_complete,
        "acc": [a["cloud_accesses"] for a in result.agents],
        "a": max(a["peak_acceleration_mps2"] for a in result.agents),
        "jerk": max(a["peak_jerk_mps3"] for a in result.agents),
        "rev": float(reversals.mean()),
        "modes": sorted({int(x) for x in np.unique(modes)}),
        "grad": float((modes == GRADIENT).mean()),
    }


def bench_thesis_variants() -> None:
    """Seed dynamics (plain Euler, radial barrier, no a_max) against the defaults, and the
    two access-trigger sums, side by side from one run."""
    from tests.reference.inspection_reference import SEED_DYNAMICS

    print(f"[thesis variants] one run each; {load()}")
    print(
        f"  {'variant':<34} {'CPU s':>6} {'t_complete':>10} {'accesses':>16} {'peak|a|':>8} {'jerk':>7} "
        f"{'reversals':>9}"
    )
    for name, over in (
        ("seed dynamics (before)", SEED_DYNAMICS),
        ("defaults (after)", {}),
        ("defaults, trigger_sum='all' (7.20a)", {"trigger_sum": "all"}),
    ):
        r = _thesis_variant(over)
        print(
            f"  {name:<34} {r['cpu']:>6.2f} {r['t']:>10.1f} {str(r['acc']):>16} {r['a']:>8.2f} {r['jerk']:>7.1f} "
            f"{100 * r['rev']:>8.1f}% (modes used {r['modes']})",
            flush=True,
        )
    print("  thesis §7.6: about 65 s, fewer than 15 accesses per agent; vehicle a_max 2 m/s2")


def _process_cpu(name: str, repeats: int, env: dict[str, str]) -> float:
    """Best CPU time of ``repeats`` whole ``python -m planner.cli plan`` processes."""
    import resource
    import subprocess
    import tempfile

    best = np.inf
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(
                [sys.executable, "-m", "planner.cli", "plan", str(SCENARIOS / name), "--out", out, "--quiet"],
                check=True,
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                env={**os.environ, **env},
            )
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
        best = min(best, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
    return best


def bench_process(name: str = "thesis_ch7_sinusoid.json", target: float = 0.4, repeats: int = 3) -> None:
    """CPU time of a whole ``python -m planner.cli plan`` process on a scenario (imports
    included), best of ``repeats``: with the ahead-of-time kernels (the target's figure) and,
    side by side, with numba's dispatchers and on-disk cache (``PLANNER_AOT=0``, as before
    them) and with the numpy path (``PLANNER_JIT=0``)."""
    from planner._jit import aot_kernels

    best = _process_cpu(name, repeats, {})
    numba = _process_cpu(name, repeats, {"PLANNER_AOT": "0"})
    numpy_path = _process_cpu(name, repeats, {"PLANNER_JIT": "0"})
    built = "built" if aot_kernels() is not None else "NOT built (python -m scripts.build_kernels)"
    print(
        f"[process] python -m planner.cli plan {name}: CPU {best:.2f} s best of {repeats} (target <= {target:g} s; "
        f"ahead-of-time kernels {built}); numba's cache (PLANNER_AOT=0) {numba:.2f} s, numpy path (PLANNER_JIT=0) "
        f"{numpy_path:.2f} s; {load()}",
        flush=True,
    )
    record(f"plan process {name}, CPU s", "s", best, target)


_ONE_KERNEL_CALL = (
    "import numpy as np, planner.plan, planner.planners.inspection, planner.metrics\n"
    "from planner.geometry.small_mesh import SmallMesh\n"
    "SmallMesh(np.eye(3), np.array([[0, 1, 2]])).closest(np.zeros((1, 3)))"
)

_STARTUP_STEPS = (
    ("python (no imports)", "pass"),
    ("numpy", "import numpy"),
    ("planner.scenario (numpy, pydantic, the sections)", "import planner.scenario"),
    (
        "every module of the inspection plan path",
        "import planner.cli, planner.plan, planner.planners.inspection, planner.metrics, planner.geometry.small_mesh",
    ),
    (
        "  + one kernel call, ahead-of-time module (make setup)",
        _ONE_KERNEL_CALL,
    ),
    ("  + numba", "import planner.plan, planner.planners.inspection, planner.metrics, numba"),
    ("  + numba's compiler target and one cached kernel", "#PLANNER_AOT=0\n" + _ONE_KERNEL_CALL),
)
"""(label, code) of the start-up probes; code starting ``#PLANNER_AOT=0`` runs with the
ahead-of-time kernels ignored (numba's dispatcher and on-disk cache, as before them)."""


def bench_startup(repeats: int = 3) -> None:
    """Where a one-shot ``plan`` process's start-up goes: CPU of fresh processes that import
    more and more of the plan path (best of ``repeats`` each; the differences are the
    costs). Compare with :func:`bench_process` (the whole plan)."""
    import resource
    import subprocess

    print(f"[start-up] CPU of a fresh python process (best of {repeats}); {load()}")
    for name, code in _STARTUP_STEPS:
        best = np.inf
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        if code.startswith("#PLANNER_AOT=0"):
            env["PLANNER_AOT"] = "0"
        for _ in range(repeats):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=env)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            best = min(best, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
        print(f"  {name:<52} {best:6.2f} s", flush=True)
    print(f"[start-up] done; {load()}")


def bench_thesis(repeats: int = 3) -> None:
    from planner.plan import build_problem
    from planner.planners.inspection import plan

    scenario = load_scenario(SCENARIOS / "thesis_ch7_sinusoid.json")
    problem = build_problem(scenario)
    plan(problem)  # warm-up: kernels loaded (or compiled) once
    # The fused ordinary step (fused_step) against the team's methods alone (the event path
    # every step: what a step cost before it), alternated in one run under the same load.
    best_by_path = {True: np.inf, False: np.inf}
    for _ in range(max(repeats, 5)):
        for fused in (True, False):
            InspectionTeam.fused = fused
            c0 = time.process_time()
            plan(problem)
            best_by_path[fused] = min(best_by_path[fused], time.process_time() - c0)
    InspectionTeam.fused = True
    best_plan, best_methods = best_by_path[True], best_by_path[False]
    # The share of the result's clearance metric (every trajectory's distance from the
    # structure, planner.metrics: closest-point queries along the samples).
    from planner.metrics import trajectory_clearance

    planned = plan(problem)
    best_clearance = np.inf
    for _ in range(max(repeats, 5)):
        c0 = time.process_time()
        for trajectory in planned.trajectories:
            trajectory_clearance(problem.surface, trajectory.p)
        best_clearance = min(best_clearance, time.process_time() - c0)
    best, best_cpu, result = np.inf, np.inf, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = run_plan(scenario)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    acc = [a["cloud_accesses"] for a in result.agents]
    steps = len(result.trajectories[0].t) - 1
    print(
        f"[thesis_ch7_sinusoid] planning (simulation of the built problem) CPU {best_plan:.3f} s "
        f"({1e3 * best_plan / steps:.3f} ms/step over {steps} steps; target <= 0.03 s; the team's methods alone "
        f"{best_methods:.3f} s, best of {max(repeats, 5)} alternated; of it the result's clearance metric "
        f"{best_clearance:.3f} s); run_plan wall {best:.3f} s, "
        f"CPU {best_cpu:.3f} s (best of {repeats}); t_complete {result.t_complete:.1f} s simulated, accesses {acc}, "
        f"coverage {result.coverage_fraction:.3f}; {load()}",
        flush=True,
    )
    record("thesis ch.7 (§7.6) planning, CPU s", "s", best_plan, 0.03)


# ------------------------------------------------------------------------------ 2. turbine


def bench_turbine(count: int = 20000, agents: int = 6, target: float | None = 2.0, seed: int | None = None) -> None:
    data = json.loads((SCENARIOS / "wind_turbine_inspection.json").read_text())
    data = copy.deepcopy(data)
    data["landmarks"]["count"] = count
    data["agents"]["count"] = agents
    if seed is not None:
        data["landmarks"]["seed"] = seed
    # The thesis controllers' own speed: no viewpoint plan first (bench.warmstart has that).
    data.setdefault("inspection", {})["warm_start"] = "off"
    scenario = load_scenario(data, base_dir=str(SCENARIOS))
    t0, c0 = time.perf_counter(), time.process_time()
    result = run_plan(scenario)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    clear = min(a["min_clearance_m"] for a in result.agents)
    seed_label = "" if seed is None else f", landmark seed {seed}"
    print(
        f"[wind turbine {result.n_landmarks} landmarks x {len(result.agents)} UAVs{seed_label}] wall {wall:.1f} s, "
        f"CPU {cpu:.1f} s "
        f"(target <= {target} s); completed {result.completed}, coverage {result.coverage_fraction:.4f}, "
        f"t_complete {result.t_complete and round(result.t_complete, 1)} s simulated, "
        f"accesses {[a['cloud_accesses'] for a in result.agents]}, min clearance {clear:.2f} m, "
        f"min separation {result.min_separation_m:.2f} m; {load()}",
        flush=True,
    )
    if target is not None:
        record(f"turbine {count} x {agents} to completion, CPU s", "s", cpu, target)


def bench_turbine_seeds(sizes=(5000, 10000, 20000), seeds=(0, 1, 2, 3), agents: int = 6) -> None:
    """The turbine to completion for several landmark sets: its mission time spreads far more
    with the landmark seed (and with rounding: float32 against float64 closest points, or
    open3d's origin moved by 0.4 mm) than with any change of arithmetic, so one seed's
    t_complete says little about a change (turbine 20k x 6, open3d closest points, seeds 0-3:
    297-605 s; the same seed 0 with the float32 origin moved by 0.37-4.1 mm: 419-517 s)."""
    print(f"[wind turbine seeds] {len(sizes)} sizes x {len(seeds)} landmark seeds x {agents} UAVs; {load()}")
    for count in sizes:
        for seed in seeds:
            bench_turbine(count, agents, target=None, seed=seed)


# ------------------------------------------------------------------------------ 3. scaling


def _turbine_problem(M: int, N: int, seed: int = 0):
    structure = load_structure(ROOT / "assets" / "wind_turbine.ply")
    surface = structure.surface_query()
    mesh = trimesh.Trimesh(structure.vertices, structure.faces, process=False)
    q, face = trimesh.sample.sample_surface(mesh, M, seed=seed)
    m = mesh.face_normals[face]
    # Agents at 10 m from random landmarks (standoff), looking at them: mid-mission poses.
    rng = np.random.default_rng(seed)
    pick = rng.choice(M, N, replace=False)
    starts = q[pick] + 10.0 * m[pick]
    dirs = -m[pick]
    return surface, np.asarray(q), np.asarray(m), starts, dirs


def bench_scaling(sizes=(1000, 10000, 100000), teams=(1, 4, 16), steps: int = 25) -> None:
    print(
        f"[scaling] camera + occlusion on the turbine, {steps} steps per cell after one warm-up step "
        f"(dt 0.2 s; visibility refreshed every 1 s); {load()}"
    )
    print(f"{'M':>8} {'N':>4} {'ms/step':>9} {'pairs/step':>11} {'build s':>8}")
    spec = json.loads((SCENARIOS / "wind_turbine_inspection.json").read_text())
    vehicle = VehicleLimits(**spec["vehicle"])
    for M in sizes:
        for N in teams:
            surface, q, m, starts, dirs = _turbine_problem(M, N)
            model = make_perception(spec["perception"], surface=surface)
            cfg = InspectionConfig(C_star=1e6, dt=0.2, varsigma_prime=0.05, return_home=False)
            t0 = time.perf_counter()
            team = InspectionTeam(q, m, model, cfg, vehicle, starts=starts, dirs=dirs, surface=surface, floor=0.0)
            build = time.perf_counter() - t0
            team.step()
            t0 = time.perf_counter()
            for _ in range(steps):
                team.step()
            per_step = (time.perf_counter() - t0) / steps
            n_pairs = sum(len(c) for c in team._pairs())
            print(f"{M:>8} {N:>4} {1e3 * per_step:>9.2f} {n_pairs:>11} {build:>8.2f}", flush=True)
    print(f"[scaling] done; {load()}")


# ------------------------------------------------------------------------------ 4. speed-up


def bench_speedup(cells=((100, 4), (1000, 4), (10000, 4), (10000, 16)), steps: int = 20) -> None:
    """Both implementations from the same state for ``steps`` steps after one untimed
    warm-up step each (each cell bounded)."""
    ref_mod = _reference_module()
    print(
        f"[speed-up] ellipsoid model on an extruded sinusoid (thesis r=2, R=10 at M=100; r=1, R=3 on the "
        f"larger sheets, same landmark density), {steps} steps per cell after a warm-up step, no structure; {load()}"
    )
    for M, n_agents in cells:
        rng = np.random.default_rng(0)
        side = np.sqrt(M / 100.0)
        x = rng.uniform(-5 * side, 5 * side, M)
        y = rng.uniform(-2 * side, 2 * side, M)
        q = np.column_stack([x, y, 1 + np.sin(2 * np.pi * x / 5)])
        slope = (2 * np.pi / 5) * np.cos(2 * np.pi * x / 5)
        m = np.column_stack([-slope, np.zeros(M), np.ones(M)])
        m /= np.linalg.norm(m, axis=1, keepdims=True)
        starts = np.column_stack(
            [
                rng.uniform(-5 * side, 5 * side, n_agents),
                rng.uniform(-2 * side, 2 * side, n_agents),
                np.full(n_agents, 3.0),
            ]
        )
        dirs = np.tile([0.0, 0.0, -1.0], (n_agents, 1))
        r, R = (2.0, 10.0) if M <= 100 else (1.0, 3.0)
        cfg = InspectionConfig(C_star=100.0, dt=0.2, varsigma_prime=4.0, **ref_mod.SEED_DYNAMICS)
        veh = VehicleLimits(v_max=1.0, omega_max=1.0, min_clearance=0.0, min_separation=0.0)
        # Best of 3 fresh runs of both at the small sizes (a few ms in all: one run is at the
        # mercy of the other processes); one run each at 10k (seconds for the reference).
        repeats = 3 if M <= 1000 else 1
        fast = slow = np.inf
        for _ in range(repeats):
            team = InspectionTeam(q, m, Ellipsoid(EllipsoidConfig(r=r, R=R)), cfg, veh, starts=starts, dirs=dirs)
            team.step()  # warm-up, untimed (loads the compiled kernels for this cell's array types)
            c0 = time.process_time()
            for _ in range(steps):
                team.step()
            fast = min(fast, (time.process_time() - c0) / steps)
            ref = ref_mod.ReferenceInspection(q, m, starts, dirs, r=r, R=R, config=cfg, v_max=1.0, omega_max=1.0)
            ref.step()  # the same warm-up step: both then run the same steps
            c0 = time.process_time()
            for _ in range(steps):
                ref.step()
            slow = min(slow, (time.process_time() - c0) / steps)
        drift = float(np.abs(team.p - np.asarray(ref.p)).max())
        target = {100: 50.0, 10000: 200.0}.get(M)
        print(
            f"  M={M:>6} N={n_agents:>2}: vectorised {1e3 * fast:8.3f} ms/step CPU, loop reference {1e3 * slow:9.1f} "
            f"ms/step, speed-up {slow / fast:6.1f}x (target {'>= %gx' % target if target else 'none'}); same "
            f"trajectories to {drift:.0e} m; fused steps {team.fused_steps}/{steps + 1}; best of {repeats}; {load()}",
            flush=True,
        )
        if target is not None and n_agents == 4:
            record(f"speed-up over the loop reference, M={M} N=4", "x", slow / fast, target)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller scaling table and turbine (for a smoke run)")
    ap.add_argument("--skip-turbine", action="store_true")
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--big", action="store_true", help="also the turbine at 100,000 landmarks x 16 UAVs")
    ap.add_argument("--steps", type=int, default=25, help="steps per scaling cell")
    ap.add_argument(
        "--turbine-seeds",
        action="store_true",
        help="also the turbine at 5k, 10k, 20k landmarks x 6 UAVs for landmark seeds 0-3 (mission-time spread)",
    )
    ap.add_argument(
        "--startup-only",
        action="store_true",
        help="only the start-up figures: thesis planning, the whole plan processes and their breakdown",
    )
    args = ap.parse_args()
    print(load())
    bench_thesis()
    if not args.startup_only:
        bench_thesis_variants()
    bench_process("thesis_ch7_sinusoid.json", 0.4)
    bench_process("thesis_ch6_planar.json", 0.5)
    bench_startup()
    if args.startup_only:
        print_targets()
        return 0
    bench_speedup()
    if not args.skip_turbine:
        if args.quick:
            bench_turbine(5000, target=None)
        else:
            bench_turbine(20000, 6, 2.0)
        if args.big:
            bench_turbine(100000, 16, 40.0)
        if args.turbine_seeds:
            bench_turbine_seeds()
    if not args.skip_scaling:
        if args.quick:
            bench_scaling(sizes=(1000, 10000), teams=(1, 4), steps=5)
        else:
            bench_scaling(steps=args.steps)
    print_targets()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
