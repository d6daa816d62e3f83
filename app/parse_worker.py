"""Parse and validate a structure file in a child process with resource limits.

An uploaded file is untrusted: a parser bug may crash the process (segfault, abort), loop,
or allocate without bound. :func:`parse_structure` therefore runs
``python -m app.parse_worker FILE OUT.json`` and waits at most ``timeout_s``; the child
imports its libraries first and only then limits itself (``RLIMIT_AS`` = what the
libraries already use + ``memory_mb``, ``RLIMIT_CPU`` = CPU used so far + ``cpu_s``, no core
dumps, bounded file writes), so the budgets apply to parsing, not to importing numpy.
Whatever happens, the API process gets a :class:`ParseOutcome` with a message a user
understands, and keeps serving.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path

from app.sandbox import child_environment, limit_self, yield_cpu_to_the_api
from app.strict_json import dumps

__all__ = ["ParseOutcome", "parse_structure", "describe_exit"]


@dataclass
class ParseOutcome:
    """Result of parsing one file: ``report`` (planner.geometry.structure report) or ``error``."""

    ok: bool
    report: dict | None = None
    error: str | None = None


def describe_exit(returncode: int, *, memory_mb: int, cpu_s: int) -> str:
    """A user-facing sentence for a child that ended without writing its outcome."""
    if returncode < 0:
        sig = -returncode
        if sig == signal.SIGXCPU or sig == signal.SIGKILL:
            return (
                f"the structure parser was stopped: it exceeded its limits "
                f"({cpu_s} s CPU, {memory_mb} MB memory); the file is too large or malformed"
            )
        if sig in (signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT, signal.SIGILL, signal.SIGFPE):
            name = signal.Signals(sig).name
            return f"the structure parser crashed on this file ({name}); the file is malformed or unsupported"
        return f"the structure parser was stopped by signal {signal.Signals(sig).name}"
    return f"the structure parser failed (exit code {returncode}); the file is malformed or unsupported"


async def parse_structure(
    path: str | os.PathLike, *, timeout_s: float, memory_mb: int, cpu_s: int, command: list[str] | None = None
) -> ParseOutcome:
    """Parse ``path`` in a child process; never raises for a bad file.

    ``command`` replaces the child's command line (tests use it to simulate a crashing
    parser); the child gets ``FILE OUT.json --memory-mb M --cpu-s C`` appended.
    """
    fd, out_name = tempfile.mkstemp(prefix="parse-", suffix=".json")
    os.close(fd)
    out = Path(out_name)
    argv = (command or [sys.executable, "-m", "app.parse_worker"]) + [
        str(path),
        str(out),
        "--memory-mb",
        str(memory_mb),
        "--cpu-s",
        str(cpu_s),
    ]
    env = child_environment()
    try:
        proc = await asyncio.create_subprocess_exec(
            *argv,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.PIPE,
            env=env,
        )
        try:
            _, stderr = await asyncio.wait_for(proc.communicate(), timeout=timeout_s)
        except asyncio.TimeoutError:
            proc.kill()
            await proc.wait()
            return ParseOutcome(
                False,
                error=f"parsing the structure took longer than {timeout_s:g} s; the file is too large or malformed",
            )
        except asyncio.CancelledError:
            proc.kill()
            raise
        try:
            outcome = json.loads(out.read_text(encoding="utf-8")) if out.stat().st_size else None
        except (OSError, ValueError):
            outcome = None
        if isinstance(outcome, dict) and "ok" in outcome:
            return ParseOutcome(bool(outcome["ok"]), report=outcome.get("report"), error=outcome.get("error"))
        if stderr:
            tail = stderr.decode("utf-8", "replace").strip().splitlines()[-3:]
            print("parse_worker:", *tail, sep="\n  ", file=sys.stderr)
        return ParseOutcome(False, error=describe_exit(proc.returncode, memory_mb=memory_mb, cpu_s=cpu_s))
    finally:
        out.unlink(missing_ok=True)


# ----------------------------------------------------------------------------- child side


def _write(out: Path, payload: dict) -> None:
    out.write_text(dumps(payload), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(description="parse one structure file with resource limits")
    p.add_argument("file")
    p.add_argument("out")
    p.add_argument("--memory-mb", type=int, default=4096)
    p.add_argument("--cpu-s", type=int, default=120)
    args = p.parse_args(argv)
    yield_cpu_to_the_api()
    out = Path(args.out)
    try:
        # deferred: imported in the sandboxed child, after its limits are set
        from planner.geometry.structure import StructureError, load_structure
    except ImportError as exc:
        _write(out, {"ok": False, "error": f"structure parsing is not available: {exc}"})
        return 0
    limit_self(args.memory_mb, args.cpu_s)
    try:
        structure = load_structure(args.file)
        report = structure.report()
    except StructureError as exc:
        _write(out, {"ok": False, "error": str(exc) or "invalid structure file"})
    except MemoryError:
        _write(
            out,
            {
                "ok": False,
                "error": f"the structure needs more than the {args.memory_mb} MB "
                "allowed for parsing; the file is too large or malformed",
            },
        )
    except Exception as exc:  # a library choking on a malformed file
        traceback.print_exc(file=sys.stderr)
        _write(out, {"ok": False, "error": f"cannot read the structure file: {type(exc).__name__}: {exc}"})
    else:
        _write(out, {"ok": True, "report": report})
    return 0


if __name__ == "__main__":
    sys.exit(main())
