"""Side-by-side comparison of the planners on one structure, team and camera.

``compare_planners(scenario)`` builds the planning problem once (same landmarks, same
starts), runs every requested planner on it, and scores every result with the SAME
perception model (occlusion included) through :func:`planner.metrics.cumulated_coverage`,
so coverage is measured the same way for all, never taken from a planner's own claim. The
safety figures (clearance along segments, separation on a common clock, height above the
declared ground, acceleration) are measured the same way (:func:`planner.metrics.evaluate_plan`)
and a violated limit is a flagged failure of that planner (``safe: false``, ``violations``).

``write_report(comparison, out_dir)`` writes ``compare.json``, ``report.md`` and PNG charts
(the metrics, and the structure coloured by which landmarks each planner missed).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from planner.metrics import evaluate_plan, unreachable_mask
from planner.plan import build_problem, planner_module, resolve_structure_path
from planner.scenario import Scenario, ScenarioError
from planner.perception import make_perception
from planner.planners.viewpoints.run import problem_lower_bound

__all__ = ["DEFAULT_PLANNERS", "compare_planners", "write_report"]

DEFAULT_PLANNERS = ("orbit", "inspection", "coverage", "circumnavigation", "viewpoints")

# Metric keys in the order of the report's table, with their headings.
METRICS = (
    ("coverage_fraction", "coverage (landmarks >= C*)"),
    ("mission_time_s", "mission time, slowest UAV (s)"),
    ("total_path_length_m", "total path (m)"),
    ("photos", "photos"),
    ("min_clearance_m", "min clearance (m)"),
    ("min_separation_m", "min separation (m)"),
    ("compute_time_s", "compute time (s)"),
    ("lower_bound_s", "makespan lower bound (s)"),
    ("optimality_gap", "gap to the bound"),
    ("own_bound_s", "bound of its own problem (s)"),
    ("own_gap", "gap to its own bound"),
    ("safe", "safety"),
)


def _photos(result, photo_interval_s: float) -> int:
    """Photos of a plan: the planner's own count, else one per ``photo_interval_s`` of
    flight during which the camera contributes to coverage."""
    if "photos" in result.extra:
        return int(result.extra["photos"])
    total = 0
    for tr in result.trajectories:
        if tr.contributing is None or len(tr.t) == 0:
            continue
        times = tr.t[np.asarray(tr.contributing, dtype=bool)]
        last = -np.inf
        for t in times:
            if t - last >= photo_interval_s:
                total += 1
                last = t
    return total


def compare_planners(
    scenario: Scenario,
    *,
    planners=DEFAULT_PLANNERS,
    C_star: float | None = None,
    photo_interval_s: float = 2.0,
    structure_path: Path | None = None,
    progress=None,
) -> dict:
    """Run ``planners`` on ``scenario``'s structure, team and camera; return the comparison.

    Planners not installed are reported as skipped; a planner that fails is reported with
    its error instead of aborting the whole comparison. ``C_star`` defaults to the
    scenario's ``inspection.C_star`` (else 2.0).
    """

    path = structure_path or resolve_structure_path(scenario)
    problem = build_problem(scenario, structure_path=path)
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    if C_star is None:
        C_star = float(scenario.section("inspection").get("C_star", 2.0))
    else:
        # The inspection planner flies until every landmark reaches the same C* it is scored on.
        sections = dict(scenario.sections)
        sections["inspection"] = {**scenario.section("inspection"), "C_star": float(C_star)}
        scenario = dataclasses.replace(scenario, sections=sections)
    rows, missed, skipped = [], {}, {}
    bound = None
    for name in planners:
        try:
            module = planner_module(name)
        except ScenarioError as exc:
            skipped[name] = str(exc)
            continue
        sub = dataclasses.replace(scenario, planner=name)
        sub_problem = dataclasses.replace(problem, scenario=sub)
        t0 = time.perf_counter()
        try:
            result = module.plan(sub_problem, progress=None)
        except ScenarioError as exc:
            skipped[name] = str(exc)
            continue
        except Exception as exc:  # one broken planner must not cost the user the others
            skipped[name] = f"failed: {type(exc).__name__}: {exc}"
            continue
        compute = time.perf_counter() - t0
        figures = evaluate_plan(result, sub_problem, model=model, C_star=C_star)
        done = figures["_done"]
        if done is None:  # a cost model (footprint6) scores no coverage: nothing counts as seen
            done = np.zeros(len(sub_problem.q), dtype=bool)
        missed[name] = ~done
        clearances = [a["min_clearance_m"] for a in figures["agents"] if a["min_clearance_m"] is not None]
        # Complete as in result.json (DESIGN.md 8.1): every reachable landmark at C*, the
        # landmarks the planner found no safe view of listed (and counted in the row).
        unreachable = unreachable_mask(result, len(done))
        rows.append(
            {
                "planner": name,
                "coverage_fraction": float(done.mean()),
                "planner_reported_coverage_fraction": float(result.coverage_fraction),
                "mission_time_s": max((a.get("flight_time_s") or 0.0) for a in result.agents) if result.agents else 0.0,
                "total_path_length_m": float(sum(a.get("path_length_m") or 0.0 for a in result.agents)),
                "photos": _photos(result, photo_interval_s),
                "min_clearance_m": min(clearances, default=None),
                "min_separation_m": figures["min_separation_m"],
                "planner_reported_min_separation_m": result.min_separation_m,
                "peak_accel_mps2": max((a["peak_accel_mps2"] for a in figures["agents"]), default=None),
                "peak_jerk_mps3": max((a["peak_jerk_mps3"] for a in figures["agents"]), default=None),
                "compute_time_s": compute,
                "completed": bool(result.completed) and bool((done | unreachable).all()),
                "unreachable_landmarks": int((unreachable & ~done).sum()),
                "safe": not figures["violations"],
                "violations": figures["violations"],
            }
        )
        if name == "viewpoints":
            bound = result.extra.get("lower_bound_s")
            rows[-1]["lower_bounds"] = result.extra.get("lower_bounds")
            # The bound of the problem the planner solves (stop and shoot at its candidate
            # poses): far tighter than the any-planner bound, which is mostly the reach of
            # the farthest landmark; the gap to it is how far this plan is from its optimum.
            own = (result.extra.get("lower_bounds") or {}).get("stop_and_shoot_bound_s")
            rows[-1]["own_bound_s"] = own
            rows[-1]["own_gap"] = rows[-1]["mission_time_s"] / own - 1.0 if own and rows[-1]["completed"] else None
        if progress is not None:
            progress({"planner": name, "done": len(rows), "of": len(planners)})
    # One makespan lower bound for the problem (any planner, every reachable landmark at
    # C*), and each plan's gap to it.
    if rows:
        if bound is None:
            bound = problem_lower_bound(problem, model, C_star)
        for row in rows:
            row["lower_bound_s"] = bound
            row["optimality_gap"] = row["mission_time_s"] / bound - 1.0 if bound and row["completed"] else None
    return {
        "scenario": scenario.to_dict(),
        # The structure by name only: compare.json of an API job carries no server path.
        "structure_name": Path(path).name,
        "n_landmarks": int(len(problem.q)),
        "n_agents": int(len(problem.starts)),
        "C_star": C_star,
        "perception": getattr(model, "name", "?"),
        "planners": rows,
        "skipped": skipped,
        "_missed": missed,
        "_q": problem.q,
    }


def write_report(comparison: dict, out_dir: str | Path) -> list[Path]:
    """Write compare.json, report.md, metrics.png and missed.png into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    public = {k: v for k, v in comparison.items() if not k.startswith("_")}
    public["missed_landmarks"] = {k: np.flatnonzero(v).tolist() for k, v in comparison["_missed"].items()}
    (out / "compare.json").write_text(json.dumps(public, indent=1, allow_nan=False, default=_none))
    written = [out / "compare.json"]
    written += _charts(comparison, out)
    (out / "report.md").write_text(_markdown(public))
    written.append(out / "report.md")
    return written


def _none(obj):
    return None


def _fmt(value, key) -> str:
    if value is None:
        return "—"
    if key == "coverage_fraction":
        return f"{100 * value:.1f} %"
    if key == "photos":
        return str(int(value))
    if key in ("optimality_gap", "own_gap"):
        return f"+{100 * value:.0f} %" if value >= 0 else f"{100 * value:.0f} %"
    if key == "safe":
        return "ok" if value else "**FAIL**"
    return f"{value:.1f}" if abs(value) >= 10 else f"{value:.2f}"


def markdown_table(rows: list[dict]) -> str:
    """The metrics table in Markdown (also used for the closing notes)."""
    head = "| planner | " + " | ".join(h for _, h in METRICS) + " |"
    sep = "|---|" + "---|" * len(METRICS)
    body = ["| " + r["planner"] + " | " + " | ".join(_fmt(r.get(k), k) for k, _ in METRICS) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _markdown(public: dict) -> str:
    lines = [
        "# Planner comparison",
        "",
        f"Structure: `{public['structure_name']}` — {public['n_landmarks']} landmarks, "
        f"{public['n_agents']} UAVs, perception model `{public['perception']}`, a landmark counts as "
        f"covered when its cumulated coverage reaches C* = {public['C_star']:g}.",
        "",
        "Every plan is scored with the same perception model (occlusion included), not by the "
        "planner's own bookkeeping.",
        "",
        markdown_table(public["planners"]),
        "",
        "![metrics](metrics.png)",
        "",
        "Landmarks each planner missed (red) and covered (green):",
        "",
        "![missed landmarks](missed.png)",
    ]
    failed = [r for r in public["planners"] if not r.get("safe", True)]
    if failed:
        lines += ["", "Safety failures (measured on the planner's own samples):", ""]
        lines += [
            f"- `{r['planner']}`: "
            + "; ".join(f"{v['rule']}: {v['detail']} (limit {v['limit']:g})" for v in r["violations"][:6])
            for r in failed
        ]
    if public["skipped"]:
        lines += ["", "Skipped:", ""] + [f"- `{k}`: {v}" for k, v in public["skipped"].items()]
    return "\n".join(lines) + "\n"


def _charts(comparison: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = comparison["planners"]
    if not rows:
        return []
    names = [r["planner"] for r in rows]
    keys = [
        ("coverage_fraction", "coverage"),
        ("mission_time_s", "mission time (s)"),
        ("total_path_length_m", "total path (m)"),
        ("photos", "photos"),
    ]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2))
    for ax, (key, label) in zip(axes, keys):
        values = [r.get(key) or 0.0 for r in rows]
        ax.bar(names, values, color=["#888888", "#2a7fff", "#ff9f1a", "#2ca02c"][: len(names)])
        ax.set_title(label)
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(out / "metrics.png", dpi=110)
    plt.close(fig)

    q = comparison["_q"]
    n = len(rows)
    # One scatter per view with per-point colours, so matplotlib depth-sorts covered and
    # missed landmarks together; two opposite views show both sides of the structure.
    views = ((20, -60, "front"), (20, 120, "back"))
    fig = plt.figure(figsize=(4.2 * n, 4.4 * len(views)))
    for k, name in enumerate(names):
        miss = comparison["_missed"][name]
        colours = np.where(miss[:, None], [[0.84, 0.15, 0.16]], [[0.17, 0.63, 0.17]])
        for v, (elev, azim, label) in enumerate(views):
            ax = fig.add_subplot(len(views), n, v * n + k + 1, projection="3d")
            ax.scatter(*q.T, s=2, c=colours, depthshade=False)
            ax.view_init(elev=elev, azim=azim)
            ax.set_title(f"{name}: {100 * (1 - miss.mean()):.1f} % covered ({label}; red = missed)", fontsize=9)
            ax.set_box_aspect(np.ptp(q, axis=0) + 1e-9)
            ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(out / "missed.png", dpi=110)
    plt.close(fig)
    return [out / "metrics.png", out / "missed.png"]
