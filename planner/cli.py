"""The ``inspection-planner`` command (the library's part of it).

Subcommands (each in its own ``_cmd_<name>`` function, registered in :func:`build_parser`):

- ``info FILE`` -- structure report;
- ``landmarks FILE --count N | --spacing S --out landmarks.ply|.npz``;
- ``plan SCENARIO.json --out DIR [--plots]`` -- run a planner, write result.json + trajectories;
- ``export DIR --format FMT [--home LAT,LON,ALT] [--out OUT] [--firmware px4|ardupilot] [--mission FILE]``;
- ``compare SCENARIO.json --out DIR`` -- orbit baseline vs the planners, report + charts;
- ``agent --repository redis://H:P/N --mission ID --agent I SCENARIO.json`` -- one UAV of a
  distributed chapter 7 inspection as its own process (planner.distributed.agent);
- ``params [SECTION] [--markdown]`` -- every scenario parameter with its unit, range, default
  and help (from the one schema, :mod:`planner.schema`);
- ``observe --repository redis://H:P/N --mission ID SCENARIO.json`` -- rebuild the true
  coverage of a distributed inspection from the published poses (planner.distributed.observer);

Bad input exits non-zero with one line on stderr (``error: ...``); never a traceback.

The installed console script is :func:`app.cli.main`, which adds ``serve`` (the web app)
through ``extra_commands``: this package never imports the web stack.

It is one module because the parser and the handlers of nine small subcommands read best side by
side (each handler is ~30 lines and imports its own modules only when run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

# One BLAS thread unless the user asks for more, set before numpy loads: OpenBLAS's pool of
# worker threads cost ~0.15 s of CPU at numpy's import on this 2-core machine (a third of a
# thesis plan process), and the planners' matrices are small or run one process per UAV or
# job (turbine 20k x 6: 7.4 s CPU either way).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from planner.errors import InputError  # noqa: E402 (after the BLAS setting)

__all__ = ["main", "build_parser", "UserError"]


class UserError(InputError):
    """A problem with the user's input, reported as one line."""


# Exceptions that are the user's fault (bad file, bad scenario, bad mission): one line, exit 2.
USER_ERRORS: tuple[type[BaseException], ...] = (InputError, FileNotFoundError, IsADirectoryError, PermissionError)


# ------------------------------------------------------------------------------ info


def _add_info(sub) -> None:
    p = sub.add_parser("info", help="print a structure report (kind, counts, bounds, area, warnings)")
    p.add_argument(
        "file",
        help="mesh (STL, OBJ, PLY, OFF, GLB, GLTF), point cloud (PLY, PCD, XYZ, PTS, LAS) "
        "or a demo structure id (e.g. wind_turbine)",
    )
    _add_structure_options(p)
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_info)


def _add_structure_options(p) -> None:
    p.add_argument("--scale", type=float, default=1.0, help="unit scale (e.g. 0.001 for a file in mm)")
    p.add_argument("--up-axis", choices=["z", "y"], default="z", help="the file's up axis (y: y-up file)")
    p.add_argument(
        "--recentre", action="store_true", help="move the footprint centre to x = y = 0 and the lowest point to z = 0"
    )


def _load_structure_arg(args):
    """The structure named by ``args.file`` (a path, or a demo id when no such file exists)."""
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.assets import find_structure
    from planner.geometry.structure import load_structure

    path = Path(args.file)
    if not path.exists():
        path = find_structure(args.file) or path
    return load_structure(path, scale=args.scale, up_axis=args.up_axis, recentre=args.recentre)


def _cmd_info(args) -> int:
    report = _load_structure_arg(args).report()
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        width = max(map(len, report))
        for key, value in report.items():
            print(f"{key:>{width}}: {value}")
    return 0


# ------------------------------------------------------------------------------ landmarks


def _add_landmarks(sub) -> None:
    p = sub.add_parser("landmarks", help="sample oriented landmarks on a structure")
    p.add_argument("file", help="structure file or demo structure id")
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--count", type=int, help="number of landmarks")
    group.add_argument("--spacing", type=float, help="minimum distance between landmarks, m")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same landmarks)")
    _add_structure_options(p)
    p.add_argument(
        "--height-band", type=float, nargs=2, metavar=("LO", "HI"), help="keep landmarks with LO <= z <= HI (m)"
    )
    p.add_argument(
        "--drop-downward-below",
        type=float,
        metavar="H",
        help="drop downward-facing landmarks below height H (ground contact)",
    )
    p.add_argument(
        "--region",
        type=float,
        nargs=6,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="keep landmarks inside this box (m)",
    )
    p.add_argument("--out", required=True, help="landmarks.ply or landmarks.npz")
    p.set_defaults(func=_cmd_landmarks)


def _cmd_landmarks(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.landmarks import sample_landmarks, save_landmarks

    out = Path(args.out)
    if out.suffix.lower() not in (".ply", ".npz"):
        raise UserError(f"--out must end in .ply or .npz, got {out.name}")
    if args.count is not None and args.count < 1:
        raise UserError(f"--count must be >= 1, got {args.count}")
    if args.spacing is not None and not args.spacing > 0:
        raise UserError(f"--spacing must be > 0, got {args.spacing}")
    structure = _load_structure_arg(args)
    region = (args.region[:3], args.region[3:]) if args.region else None
    lm = sample_landmarks(
        structure,
        count=args.count,
        spacing=args.spacing,
        seed=args.seed,
        height_band=tuple(args.height_band) if args.height_band else None,
        drop_downward_below=args.drop_downward_below,
        region=region,
    )
    save_landmarks(lm, out)
    print(f"{len(lm.q)} landmarks -> {out}")
    return 0


# ------------------------------------------------------------------------------ plan


def _add_plan(sub) -> None:
    p = sub.add_parser("plan", help="run a planner on a scenario; writes DIR/result.json and trajectories")
    p.add_argument("scenario", help="scenario JSON file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--plots", action="store_true", help="also write the thesis-style figures as PNG")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_plan)


def _cmd_plan(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.plan import run_plan
    from planner.scenario import load_scenario, write_result

    scenario = load_scenario(args.scenario)
    bar = _ProgressBar(enabled=not args.quiet and sys.stderr.isatty())
    # No listener, no progress events: building them costs the planner time.
    result = run_plan(scenario, progress=bar.update if bar.enabled else None)
    bar.close()
    path = write_result(result, args.out)
    if args.plots:
        # deferred: each subcommand loads only its own modules (fast start-up and --help)
        from planner.plots import write_plots

        write_plots(result, args.out)
    status = "completed" if result.completed else "NOT completed"
    t = "" if result.t_complete is None else f" at t = {result.t_complete:.1f} s"
    print(
        f"{scenario.planner}: {status}{t}, coverage {100 * result.coverage_fraction:.1f} % of "
        f"{result.n_landmarks} landmarks, wall time {result.wall_time_s:.2f} s -> {path}"
    )
    return 0


class _ProgressBar:
    """A one-line progress bar on stderr (simulated time and coverage)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._last = 0.0

    def update(self, event: dict) -> None:
        if not self.enabled:
            return
        import time

        now = time.monotonic()
        if now - self._last < 0.1:
            return
        self._last = now
        frac = float(event.get("coverage_fraction") or 0.0)
        width = 30
        filled = int(round(width * frac))
        sys.stderr.write(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {100 * frac:5.1f} %  t = {float(event.get('t', 0.0)):7.1f} s"
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


# ------------------------------------------------------------------------------ export


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="validate and write autopilot missions from a plan folder")
    p.add_argument("dir", help="folder written by `plan`")
    p.add_argument(
        "--format",
        required=True,
        choices=["plan", "waypoints", "kmz", "litchi", "csv", "json"],
        help="QGroundControl .plan | MAVLink .waypoints | DJI WPML .kmz | Litchi CSV | local csv | json",
    )
    p.add_argument("--home", help="LAT,LON,ALT of the local origin (degrees, metres; not needed for csv/json)")
    p.add_argument("--out", help="output file or folder (default: DIR/export); a zip when there are several files")
    p.add_argument("--firmware", choices=["px4", "ardupilot"], default="px4", help="target of .plan / .waypoints")
    p.add_argument(
        "--mission",
        help="JSON file with MissionConfig overrides (tolerances, altitudes, geofence, max_sortie_time, ...)",
    )
    p.set_defaults(func=_cmd_export)


def _cmd_export(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.export import export_plan_dir

    overrides = None
    if args.mission:
        try:
            overrides = json.loads(Path(args.mission).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise UserError(f"--mission {args.mission}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        if not isinstance(overrides, dict):
            raise UserError(f"--mission {args.mission}: must be a JSON object")
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.export.summary import summary_text

    report: dict = {}
    written = export_plan_dir(
        args.dir,
        fmt=args.format,
        home=_parse_home(args.home) if args.home else None,
        out=args.out,
        firmware=args.firmware,
        mission=overrides,
        report=report,
    )
    # The pre-flight summary: on stderr for the engineer, as JSON in the plan folder.
    sys.stderr.write(summary_text(report) + "\n")
    suffix = f"_{args.firmware}" if args.format in ("plan", "waypoints") else ""
    summary_path = Path(args.dir) / f"mission_summary_{args.format}{suffix}.json"
    summary_path.write_text(json.dumps(report, indent=1, allow_nan=False, default=lambda o: None))
    sys.stderr.write(f"summary: {summary_path}\n")
    for path in written:
        print(path)
    return 0


def _parse_home(text: str) -> tuple[float, float, float]:
    import math

    parts = text.split(",")
    if len(parts) != 3:
        raise UserError(f"--home must be LAT,LON,ALT, got {text!r}")
    try:
        lat, lon, alt = (float(v) for v in parts)
    except ValueError:
        raise UserError(f"--home must be three numbers LAT,LON,ALT, got {text!r}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or not -90 <= lat <= 90 or not -180 <= lon <= 180:
        raise UserError(f"--home latitude must be in [-90, 90] and longitude in [-180, 180], got {text!r}")
    return lat, lon, alt


# ------------------------------------------------------------------------------ compare


def _add_compare(sub) -> None:
    p = sub.add_parser("compare", help="run the orbit baseline and the planners on one scenario; write a report")
    p.add_argument("scenario", help="scenario JSON file (structure, UAVs, camera, planner sections)")
    p.add_argument("--out", required=True, help="output folder (compare.json, report.md, PNG charts)")
    p.add_argument(
        "--planners",
        default=None,
        help="comma-separated planners (default: orbit,inspection,coverage,circumnavigation)",
    )
    p.add_argument(
        "--c-star",
        type=float,
        default=None,
        help="required coverage C* every planner is scored against (default: inspection.C_star)",
    )
    p.set_defaults(func=_cmd_compare)


def _cmd_compare(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.compare import DEFAULT_PLANNERS, compare_planners, markdown_table, write_report
    from planner.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    planners = DEFAULT_PLANNERS if not args.planners else tuple(p.strip() for p in args.planners.split(","))
    if args.c_star is not None and not args.c_star > 0:
        raise UserError(f"--c-star: must be > 0, got {args.c_star}")
    comparison = compare_planners(scenario, planners=planners, C_star=args.c_star)
    write_report(comparison, args.out)
    print(markdown_table(comparison["planners"]))
    for name, reason in comparison["skipped"].items():
        print(f"skipped {name}: {reason}")
    return 0


# ------------------------------------------------------------------------------ agent / observe


def _add_thesis(sub) -> None:
    p = sub.add_parser("thesis", help="reproduce the seed's numerical sections: report.md, figures, thesis_report.json")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="test-size runs (about a minute) instead of the full ones")
    p.add_argument(
        "--chapters",
        default=",".join(("ch3", "ch4", "ch5", "ch6", "ch7")),
        help="comma-separated subset of ch3,ch4,ch5,ch6,ch7 (default: all)",
    )
    p.set_defaults(func=_cmd_thesis)


def _cmd_thesis(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.scenario import ScenarioError
    from planner.thesis import CHAPTERS, run_report

    chapters = [c.strip() for c in args.chapters.split(",") if c.strip()]
    unknown = [c for c in chapters if c not in CHAPTERS]
    if unknown or not chapters:
        raise ScenarioError(f"--chapters: unknown {', '.join(unknown) or '(empty)'}; choose from {', '.join(CHAPTERS)}")
    rows = run_report(args.out, quick=args.quick, chapters=chapters, log=lambda line: print(line, file=sys.stderr))
    matched = sum(1 for r in rows if r["within_10pct"])
    print(f"thesis: {len(rows)} rows, {matched} within tolerance -> {args.out}/report.md")
    return 0


def _add_distributed_args(p) -> None:
    p.add_argument("scenario", help="inspection scenario JSON file (every process of a mission uses the same)")
    p.add_argument("--repository", required=True, help="Redis URL of the shared repository, redis://HOST:PORT/DB")
    p.add_argument("--mission", required=True, help="mission id (several missions can share one server)")


def _add_agent(sub) -> None:
    p = sub.add_parser("agent", help="run one UAV of a distributed chapter 7 inspection as this process")
    _add_distributed_args(p)
    p.add_argument("--agent", type=int, required=True, help="index of the agent in the scenario's starts (0-based)")
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="simulated seconds per wall second (default 1 = real time; 'inf' = flat out)",
    )
    p.add_argument("--start-delay", type=float, default=0.0, help="wall seconds to wait before starting")
    p.add_argument("--publish-interval", type=float, default=0.5, help="simulated s between pose batches")
    p.add_argument("--report", default=None, help="write this agent's report (JSON) to this file")
    p.set_defaults(func=_cmd_agent)


def _distributed_errors():
    import redis

    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.cloud.repository import CloudError

    return (CloudError, redis.RedisError)


def _cmd_agent(args) -> int:
    import signal

    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.distributed.agent import AgentOptions, load_problem, run_agent

    problem, config, model, floor = load_problem(args.scenario)
    options = AgentOptions(speedup=args.speedup, start_delay=args.start_delay, publish_interval=args.publish_interval)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    try:
        options.validate()
        repo = _open_mission(args, problem, config)
        report = run_agent(
            problem, config, model, repo, args.agent, options, floor=floor, should_stop=lambda: bool(stop)
        )
    except _distributed_errors() as exc:
        raise UserError(str(exc)) from None
    if args.report:
        Path(args.report).write_text(json.dumps(report.to_dict(), indent=1))
    print(
        f"agent {report.agent}: {report.state} at local t = {report.t_local:.1f} s, "
        f"{len(report.accesses)} cloud accesses, wall {report.wall_time_s:.2f} s"
    )
    return 0 if report.state == "done" else 1


def _open_mission(args, problem, config):
    """The repository of the mission ``args.mission`` at ``args.repository`` for ``problem``."""
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.distributed.agent import mission_scenario, open_mission

    return open_mission(
        args.repository,
        args.mission,
        problem.q,
        problem.m,
        config.C_star,
        n_agents=len(problem.starts),
        dt=config.dt,
        scenario=mission_scenario(problem),
    )


def _add_observe(sub) -> None:
    p = sub.add_parser("observe", help="follow a distributed inspection: true coverage, invariant, progress events")
    _add_distributed_args(p)
    p.add_argument("--timeout", type=float, default=3600.0, help="give up after this many wall seconds")
    p.add_argument("--events", default=None, help="write the progress events as JSON lines to this file ('-' = stdout)")
    p.add_argument(
        "--publish",
        action="store_true",
        help="also append the progress events to the Redis stream inspection:{ID}:progress",
    )
    p.add_argument("--interval", type=float, default=0.5, help="wall seconds between progress events")
    p.add_argument("--lost-after", type=float, default=5.0, help="heartbeat age (s) after which an agent is lost")
    p.add_argument("--out", default=None, help="write the mission summary (JSON) to this file")
    p.set_defaults(func=_cmd_observe)


def _cmd_observe(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.distributed.agent import load_problem
    from planner.distributed.observer import MissionObserver

    problem, config, model, _ = load_problem(args.scenario)
    try:
        repo = _open_mission(args, problem, config)
        observer = MissionObserver(
            repo, problem.q, problem.m, model, config.C_star, n_agents=len(problem.starts), lost_after=args.lost_after
        )
        sink = None
        if args.events == "-":
            sink = sys.stdout
        elif args.events:
            sink = open(args.events, "w")

        def on_event(event: dict) -> None:
            line = json.dumps(event)
            if sink is not None:
                sink.write(line + "\n")
                sink.flush()
            if args.publish:
                repo.publish_progress(line)

        summary = observer.follow(timeout=args.timeout, on_event=on_event, event_interval=args.interval)
        if args.publish:
            outcome = {
                "state": "succeeded" if summary["completed"] else "failed",
                "summary": {
                    k: summary[k]
                    for k in (
                        "completed",
                        "t_complete",
                        "coverage_fraction",
                        "E_true_final",
                        "E_cloud_final",
                        "invariant_holds",
                        "invariant_checks",
                        "agents",
                    )
                },
            }
            repo.publish_progress(json.dumps(outcome), kind="end")
        if sink is not None and sink is not sys.stdout:
            sink.close()
    except _distributed_errors() as exc:
        raise UserError(str(exc)) from None
    if args.out:
        Path(args.out).write_text(json.dumps(summary, indent=1))
    accesses = ", ".join(f"{a['id']}:{a['cloud_accesses']}" for a in summary["agents"])
    t = "" if summary["t_complete"] is None else f" after {summary['t_complete']:.1f} s"
    print(
        f"mission {args.mission}: {'completed' if summary['completed'] else 'NOT completed'}{t}, "
        f"true coverage {100 * summary['coverage_fraction']:.1f} %, invariant "
        f"{'held' if summary['invariant_holds'] else 'VIOLATED'} over {summary['invariant_checks']} checks, "
        f"accesses per agent {accesses}",
        file=sys.stdout if args.events != "-" else sys.stderr,
    )
    return 0 if summary["completed"] and summary["invariant_holds"] else 1


# ------------------------------------------------------------------------------ main


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (the full usage stays in ``--help``)."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


def build_parser(extra_commands=()) -> argparse.ArgumentParser:
    """The argument parser; ``extra_commands`` are more ``add(subparsers)`` functions (the
    web app's ``serve``, see :mod:`app.cli`)."""
    parser = _Parser(
        prog="inspection-planner", description="Plan multi-UAV inspections of 3D structures (meshes or point clouds)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (
        _add_info,
        _add_landmarks,
        _add_plan,
        _add_export,
        _add_compare,
        _add_thesis,
        *extra_commands,
        _add_agent,
        _add_observe,
        _add_params,
    ):
        add(sub)
    return parser


# ------------------------------------------------------------------------------ params


def _add_params(sub) -> None:
    p = sub.add_parser("params", help="list scenario parameters: unit, range, default, help")
    p.add_argument(
        "section",
        nargs="?",
        help="one section (vehicle, landmarks, inspection, perception[camera], mission, ...); default: all",
    )
    p.add_argument("--markdown", action="store_true", help="print a Markdown table (the README's)")
    p.set_defaults(func=_cmd_params)


def _cmd_params(args) -> int:
    # deferred: each subcommand loads only its own modules (fast start-up and --help)
    from planner.schema import field_specs, markdown_table
    from planner.sections import all_sections

    sections = all_sections()
    if args.section is not None:
        if args.section not in sections:
            raise UserError(f"unknown section {args.section!r} (known: {', '.join(sections)})")
        sections = {args.section: sections[args.section]}
    if args.markdown:
        sys.stdout.write(markdown_table(sections))
        return 0
    for name, cls in sections.items():
        print(f"{name}:")
        for spec in field_specs(cls):
            unit = f" [{spec.unit}]" if spec.unit else ""
            bounds = f" in {spec.range_text()}" if spec.range_text() else ""
            print(f"  {spec.name}{unit}{bounds}, default {json.dumps(spec.default)}: {spec.help}")
    return 0


def main(argv: list[str] | None = None, *, extra_commands=()) -> int:
    parser = build_parser(extra_commands)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one-line usage error
        return int(exc.code or 0)
    user_errors = USER_ERRORS
    try:
        return int(args.func(args) or 0)
    except user_errors as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"error: {message}", file=sys.stderr)
        return 2
    except MemoryError:
        print("error: out of memory", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (``... | head``): stop quietly, as Unix tools do.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
