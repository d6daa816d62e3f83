"""Mission exports and pre-flight summaries in a child process under memory, CPU and time budgets.

An export rebuilds the missions of a plan (planner.export): mission overrides such as a tiny
leg length can make that arbitrarily large, so it never runs in the API process.
:func:`run_in_sandbox` starts ``python -m app.export_worker REQUEST.json OUT.json``; the
child imports the export stack, limits itself (:func:`app.sandbox.limit_self`: address
space, CPU time, file size) and writes an outcome ``{"ok", "status", "detail", ...}``. The
API waits at most ``export_timeout_s`` (then kills it) and turns every way the child can end
into an :class:`ExportOutcome` with an HTTP status and one sentence.

The API side (:class:`ExportCache`) keeps finished exports by content hash (the plan's
result file, its structure file, format, firmware, home, overrides) in ``data/exports``
under an LRU size cap, and remembers failures for ``export_failure_ttl_s``.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import shutil
import signal
import sys
import tempfile
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from app.disk import disk_full_detail, is_disk_full
from app.sandbox import child_environment, limit_self
from app.settings import Settings
from app.strict_json import dumps

__all__ = ["ExportOutcome", "ExportCache", "run_in_sandbox"]


@dataclass
class ExportOutcome:
    """``status`` 200 with ``files`` (export) or ``summary``; else an HTTP error and its sentence."""

    status: int
    detail: str | None = None
    files: list[str] = field(default_factory=list)
    summary: dict | None = None

    @property
    def ok(self) -> bool:
        return self.status == 200


def _budget_sentence(settings: Settings) -> str:
    return (
        f"the export exceeded this server's budget ({settings.export_memory_mb} MB memory, "
        f"{settings.export_cpu_s} s CPU, {settings.export_timeout_s:g} s); relax the mission overrides "
        "(e.g. a longer max_leg_length) or export a smaller plan"
    )


async def run_in_sandbox(settings: Settings, request: dict) -> ExportOutcome:
    """Run one export (``request["kind"] == "export"``, written to ``request["out"]``) or summary
    in a child process; never raises for what the child does."""
    fd, req_name = tempfile.mkstemp(prefix="export-req-", suffix=".json")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(dumps(request))
    out = Path(req_name).with_suffix(".out.json")
    argv = [
        sys.executable,
        "-m",
        "app.export_worker",
        req_name,
        str(out),
        "--memory-mb",
        str(settings.export_memory_mb),
        "--cpu-s",
        str(settings.export_cpu_s),
        "--file-mb",
        str(settings.export_cache_mb),
    ]
    try:
        proc = await asyncio.create_subprocess_exec(
            *argv,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.PIPE,
            env=child_environment(),
            start_new_session=True,
        )
        try:
            _, stderr = await asyncio.wait_for(proc.communicate(), timeout=settings.export_timeout_s)
        except asyncio.TimeoutError:
            proc.kill()
            await proc.wait()
            return ExportOutcome(409, _budget_sentence(settings))
        except asyncio.CancelledError:  # the client left: the child must not keep a core busy
            proc.kill()
            raise
        try:
            payload = json.loads(out.read_text(encoding="utf-8")) if out.stat().st_size else None
        except (OSError, ValueError):
            payload = None
        if isinstance(payload, dict) and "status" in payload:
            return ExportOutcome(
                int(payload["status"]), payload.get("detail"), payload.get("files") or [], payload.get("summary")
            )
        if stderr:
            tail = stderr.decode("utf-8", "replace").strip().splitlines()[-3:]
            print("export_worker:", *tail, sep="\n  ", file=sys.stderr)
        if proc.returncode in (-signal.SIGXCPU, -signal.SIGKILL, -signal.SIGXFSZ, -signal.SIGABRT):
            return ExportOutcome(409, _budget_sentence(settings))  # SIGABRT: a C++ bad_alloc under RLIMIT_AS
        return ExportOutcome(409, f"the export failed (exit code {proc.returncode}); see the server log")
    finally:
        Path(req_name).unlink(missing_ok=True)
        out.unlink(missing_ok=True)


class ExportCache:
    """Finished exports by content hash under ``settings.exports_dir``, LRU-capped, with failures
    remembered briefly, one computation per key at a time and at most
    ``export_concurrency`` children at once."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.root = settings.exports_dir
        self._slots = asyncio.Semaphore(settings.export_concurrency)
        self._inflight: dict[str, asyncio.Future] = {}
        self._digests: dict[tuple, str] = {}

    def key(self, files: list[Path | None], params: dict) -> str:
        """Content hash of the input files (digests remembered per path, size and mtime) and
        the export parameters."""
        h = hashlib.sha256(json.dumps(params, sort_keys=True).encode())
        for path in files:
            h.update(self._file_digest(path).encode())
        return h.hexdigest()[:24]

    def _file_digest(self, path: Path | None) -> str:
        if path is None or not path.is_file():
            return "-"
        st = path.stat()
        ident = (str(path), st.st_size, st.st_mtime_ns)
        digest = self._digests.get(ident)
        if digest is None:
            h = hashlib.sha256()
            with open(path, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            digest = self._digests[ident] = h.hexdigest()
            if len(self._digests) > 4096:
                self._digests.pop(next(iter(self._digests)))
        return digest

    async def get(self, key: str, request: dict) -> tuple[ExportOutcome, Path | None]:
        """The export folder of ``key`` (computed once), or the (possibly remembered) failure."""
        folder = self.root / key
        if folder.is_dir():
            _touch(folder)
            return ExportOutcome(200), folder
        failed = self._failure(key)
        if failed is not None:
            return failed, None
        task = self._inflight.get(key)
        if task is None:
            task = asyncio.ensure_future(self._compute(key, request))
            self._inflight[key] = task
            task.add_done_callback(lambda _: self._inflight.pop(key, None))
        outcome = await asyncio.shield(task)  # a client that leaves does not cancel the others' export
        return outcome, (folder if outcome.ok else None)

    async def summary(self, request: dict) -> ExportOutcome:
        async with self._slots:
            return await run_in_sandbox(self.settings, {**request, "kind": "summary"})

    async def _compute(self, key: str, request: dict) -> ExportOutcome:
        folder = self.root / key
        tmp = self.root / f".tmp-{key}-{uuid.uuid4().hex[:8]}"
        try:
            tmp.mkdir(parents=True)
            async with self._slots:
                outcome = await run_in_sandbox(self.settings, {**request, "kind": "export", "out": str(tmp)})
            if outcome.ok:
                if not any(p.is_file() for p in tmp.iterdir()):
                    outcome = ExportOutcome(409, "the export produced no file")
                else:
                    os.rename(tmp, folder)
                    await asyncio.to_thread(self.evict, keep=key)
        except OSError as exc:
            if not is_disk_full(exc):
                raise
            outcome = ExportOutcome(507, disk_full_detail(self.root, "the export could not be written"))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if not outcome.ok and outcome.status != 507:
            self._remember_failure(key, outcome)
        return outcome

    def _failure(self, key: str) -> ExportOutcome | None:
        path = self.root / f"{key}.failed.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if time.time() - data.get("at", 0) > self.settings.export_failure_ttl_s:
            path.unlink(missing_ok=True)
            return None
        return ExportOutcome(int(data["status"]), data["detail"])

    def _remember_failure(self, key: str, outcome: ExportOutcome) -> None:
        if self.settings.export_failure_ttl_s <= 0:
            return
        path = self.root / f"{key}.failed.json"
        try:
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps({"status": outcome.status, "detail": outcome.detail, "at": time.time()}))
            os.replace(tmp, path)
        except OSError:
            pass  # remembering is an optimisation

    def evict(self, *, keep: str | None = None) -> int:
        """Remove least recently used exports until the cache is under ``export_cache_mb``
        (and expired failure records); returns how many folders went."""
        cap = self.settings.export_cache_mb * 1024 * 1024
        entries, total = [], 0
        now = time.time()
        for path in self.root.iterdir():
            if path.name.endswith(".failed.json"):
                if now - path.stat().st_mtime > self.settings.export_failure_ttl_s:
                    path.unlink(missing_ok=True)
                continue
            if not path.is_dir() or path.name.startswith(".tmp-"):
                continue
            size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
            entries.append((path.stat().st_mtime, path, size))
            total += size
        removed = 0
        for _, path, size in sorted(entries, key=lambda e: e[0]):
            if total <= cap:
                break
            if path.name == keep:
                continue
            shutil.rmtree(path, ignore_errors=True)
            total -= size
            removed += 1
        return removed


def _touch(folder: Path) -> None:
    try:
        os.utime(folder)  # recency for the LRU
    except OSError:
        pass


# ----------------------------------------------------------------------------- child side


def _outcome_of(exc: BaseException, memory_mb: int) -> dict:
    # Child side only: the API process imports this module without the export stack.
    from planner.errors import InputError

    try:
        from planner.mission import MissionError  # child side only (see above)
    except ImportError:  # pragma: no cover - export stack without missions
        MissionError = ()  # noqa: N806
    if isinstance(exc, MissionError):
        return {"status": 409, "detail": f"the plan cannot be exported safely: {exc}"}
    if isinstance(exc, InputError) or type(exc) is ValueError:
        return {"status": 422, "detail": str(exc)}
    if isinstance(exc, MemoryError) or (isinstance(exc, RuntimeError) and "pthread_create" in str(exc)):
        return {
            "status": 409,
            "detail": f"the export needs more than the {memory_mb} MB this server allows; relax the mission "
            "overrides (e.g. a longer max_leg_length) or export a smaller plan",
        }
    if is_disk_full(exc):
        return {"status": 507, "detail": disk_full_detail(tempfile.gettempdir(), "the export could not be written")}
    traceback.print_exc(file=sys.stderr)
    return {"status": 409, "detail": f"the export failed: {type(exc).__name__}; see the server log"}


_WARM_MODULES = (
    "numpy",
    "scipy.spatial",
    "trimesh",
    "open3d",
    "planner.geometry.structure",
    "planner.geometry.surface",
    "planner.mission",
    "planner.export",
)


def _warm_up() -> None:
    """Import what an export loads lazily (shared libraries such as open3d's, which the clearance
    check's ray casting uses) before the memory budget applies: it then measures the export,
    and mapping a library cannot fail under it."""
    import importlib
    import pkgutil

    for name in _WARM_MODULES:
        try:
            importlib.import_module(name)
        except Exception:  # reported by the export itself when it needs the module
            pass
    import planner.export  # already imported above; here for its package path

    for info in pkgutil.iter_modules(planner.export.__path__, "planner.export."):
        try:
            importlib.import_module(info.name)
        except Exception:
            pass


def main(argv: list[str] | None = None) -> int:
    import argparse

    from app.sandbox import die_with_parent, yield_cpu_to_the_api  # child side only

    p = argparse.ArgumentParser(description="export one plan's missions with resource limits")
    p.add_argument("request")
    p.add_argument("out")
    p.add_argument("--memory-mb", type=int, default=2048)
    p.add_argument("--cpu-s", type=int, default=120)
    p.add_argument("--file-mb", type=int, default=512)
    args = p.parse_args(argv)
    die_with_parent()
    yield_cpu_to_the_api()
    out = Path(args.out)
    req = json.loads(Path(args.request).read_text(encoding="utf-8"))
    try:
        # Child side only: the export stack is never loaded into the API process.
        from planner.export import export_plan_dir
        from planner.export.pipeline import plan_summary
    except ImportError as exc:
        out.write_text(dumps({"status": 409, "detail": f"mission export is not available here: {exc}"}))
        return 0
    structure = Path(req["structure_path"]) if req.get("structure_path") else None
    _warm_up()
    common = {"fmt": req["fmt"], "firmware": req["firmware"], "mission": req.get("mission")}
    limit_self(args.memory_mb, args.cpu_s, file_mb=args.file_mb)
    try:
        if req["kind"] == "summary":
            payload = {"status": 200, "summary": plan_summary(req["result_dir"], structure_path=structure, **common)}
        else:
            home = tuple(req["home"]) if req.get("home") else None
            target = Path(req["out"])
            written = export_plan_dir(req["result_dir"], home=home, out=target, structure_path=structure, **common)
            for path in map(Path, written):  # the exporter may write elsewhere when out is a file name
                if path.is_file() and path.parent.resolve() != target.resolve():
                    shutil.copy2(path, target / path.name)
            payload = {"status": 200, "files": sorted(p.name for p in target.iterdir() if p.is_file())}
    except BaseException as exc:  # noqa: BLE001 - every way an export ends becomes an outcome
        payload = _outcome_of(exc, args.memory_mb)
    try:
        out.write_text(dumps(payload), encoding="utf-8")
    except MemoryError:
        out.write_text(json.dumps({"status": 409, "detail": "the export exceeded its memory budget"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
