"""The installed ``inspection-planner`` command: the library's subcommands
(:mod:`planner.cli`) plus ``serve``, which starts the web app (REST API + live viewer)."""

from __future__ import annotations

import argparse
import sys

from planner import cli as planner_cli

__all__ = ["main", "build_parser"]


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="start the web app (REST API + live viewer)")
    p.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="API port (default 8000)")
    p.add_argument("--viewer-port", type=int, default=None, help="viewer port (default 8080)")
    p.add_argument("--data-dir", default=None, help="data folder (or INSPECTION_PLANNER_DATA_DIR)")
    p.add_argument(
        "--recover",
        action="store_true",
        help="move a corrupt job database aside (jobs.sqlite3.corrupt-<time>) and start with a fresh one",
    )
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args) -> int:
    try:
        # deferred: the web stack loads only for serve
        from app.main import serve
    except ImportError as exc:  # a core install (`pip install .`) has no web stack
        raise planner_cli.UserError(
            f"the web app needs the web extra ({exc.name} is missing): pip install 'inspection-planner[web]'"
        ) from None

    # deferred: the web stack loads only for serve
    from app.jobs.store import DatabaseCorrupt

    try:
        serve(
            host=args.host, port=args.port, viewer_port=args.viewer_port, data_dir=args.data_dir, recover=args.recover
        )
    except DatabaseCorrupt as exc:
        raise planner_cli.UserError(str(exc)) from None
    return 0


COMMANDS = (_add_serve,)


def build_parser() -> argparse.ArgumentParser:
    return planner_cli.build_parser(COMMANDS)


def main(argv: list[str] | None = None) -> int:
    return planner_cli.main(argv, extra_commands=COMMANDS)


if __name__ == "__main__":
    sys.exit(main())
