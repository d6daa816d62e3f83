"""Running one job inside a worker process: plan or comparison under the job's CPU and memory
budgets (:mod:`app.sandbox`), its result written to a temporary folder and renamed into place in
the transaction that marks the job succeeded."""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

from app.disk import disk_full_detail, is_disk_full, release_reserve
from app.jobs.progress import ProgressRecorder
from app.jobs.store import COMPARE, TMP_PREFIX, JobStore, summary_of
from app.sandbox import CPULimitExceeded, JobLimitState, job_limits
from app.settings import Settings

__all__ = ["run_job", "store_result"]

log = logging.getLogger("app.jobs.runner")


def run_job(store: JobStore, settings: Settings, job: dict, *, exiting: Callable[[], bool] = lambda: False) -> str:
    """Plan (or compare) one claimed job to its final state; returns that state."""
    # deferred: the planning stack loads in the worker process, not in the API
    from planner.scenario import ScenarioError, load_scenario

    user_errors: tuple[type[BaseException], ...] = (ScenarioError,)
    try:
        # deferred: the planning stack loads in the worker process, not in the API
        from planner.geometry.structure import StructureError

        user_errors += (StructureError,)
    except ImportError:
        pass

    job_id, token = job["id"], job["run_token"]
    t0 = time.monotonic()
    recorder = ProgressRecorder(store, job_id, token, settings)
    flags = {"cancel": False, "lost": False, "timeout": False, "checked": -math.inf}

    def should_stop() -> bool:
        now = time.monotonic()
        if now - t0 > settings.job_timeout_s:
            flags["timeout"] = True
        if now - flags["checked"] > 0.25:
            flags["checked"] = now
            mine, cancel = store.still_mine(job_id, token)
            flags["lost"] = not mine or recorder.lost
            flags["cancel"] = cancel
        return exiting() or flags["timeout"] or flags["lost"] or flags["cancel"]

    error, write = None, None
    limits = JobLimitState()
    try:
        with job_limits(settings, limits):
            if job["planner"] == COMPARE:
                write = _run_compare(job, recorder)
            else:
                # deferred: the planning stack loads in the worker process, not in the API
                from planner.plan import run_plan

                result = run_plan(
                    load_scenario(job["scenario"]),
                    structure_path=Path(job["structure_path"]),
                    progress=recorder,
                    should_stop=should_stop,
                )
                write = _plan_writer(result)
    except user_errors as exc:
        error = str(exc) or type(exc).__name__
    except CPULimitExceeded:
        error = f"exceeded the CPU-time limit of {settings.job_cpu_s} s"
    except MemoryError:
        error = (
            f"exceeded the memory limit of {settings.job_memory_mb} MB"
            if settings.job_memory_mb
            else "the planner ran out of memory"
        ) + "; use fewer landmarks or UAVs"
    except Exception as exc:  # a planner bug must fail this job, not the worker
        traceback.print_exc(file=sys.stderr)
        if limits.cpu_exceeded:  # SIGXCPU's exception, re-raised as another
            error = f"exceeded the CPU-time limit of {settings.job_cpu_s} s"
        elif is_disk_full(exc):  # e.g. a progress event that SQLite could not append
            error = disk_full_detail(settings.data_dir, "the job's progress could not be stored")
        else:
            error = f"planner error: {type(exc).__name__}: {exc}"
    try:
        recorder.flush()
    except Exception as exc:  # the last progress is lost on a full disk; the job's end is not
        if not is_disk_full(exc):
            raise
        error = error or disk_full_detail(settings.data_dir, "the job's progress could not be stored")
    should_stop()  # refresh the flags once more after the planner returned
    if flags["lost"]:
        return store.job_state(job_id) or "failed"
    if exiting():
        state, error = "failed", "interrupted: the server was shut down while this job was running; resubmit it"
    elif error is not None:
        state = "failed"
    elif flags["cancel"]:
        state, error = "cancelled", "cancelled while running"
    elif flags["timeout"]:
        state, error = "failed", f"exceeded the time limit of {settings.job_timeout_s:g} s"
    else:
        return store_result(store, settings, job_id, token, write)
    finish_failed(store, settings, job_id, token, state, error)
    return state


def finish_failed(
    store: JobStore, settings: Settings, job_id: str, token: str, state: str, error: str, *, patience_s: float = 30.0
):
    """``store.finish`` that outlasts a full disk: SQLite needs a few pages to record the end,
    so the disk reserve is released (:mod:`app.disk`), then it is retried each second."""
    deadline = time.monotonic() + patience_s
    while True:
        try:
            return store.finish(job_id, token, state, error=error)
        except Exception as exc:
            if not is_disk_full(exc) or time.monotonic() > deadline:
                raise
            if release_reserve(settings.data_dir):
                log.error("job %s: the data disk is full; released the disk reserve to record its end", job_id)
                continue
            time.sleep(1.0)


def _plan_writer(result) -> Callable[[Path], dict]:
    """Writes a plan result into a folder and returns the job summary."""
    # deferred: the planning stack loads in the worker process, not in the API
    from planner.scenario import write_result

    def write(folder: Path) -> dict:
        write_result(result, folder)
        return summary_of(json.loads((folder / "result.json").read_text(encoding="utf-8")))

    return write


def _run_compare(job: dict, progress: Callable[[dict], None]) -> Callable[[Path], dict]:
    """Run a comparison job; returns the writer of its report (compare.json, report.md, charts)."""
    # deferred: the planning stack loads in the worker process, not in the API
    from planner.compare import DEFAULT_PLANNERS, compare_planners, write_report
    from planner.scenario import load_scenario

    options = job["scenario"]
    scenario = load_scenario(options["scenario"])
    comparison = compare_planners(
        scenario,
        planners=tuple(options.get("planners") or DEFAULT_PLANNERS),
        C_star=options.get("C_star"),
        structure_path=Path(job["structure_path"]),
        progress=progress,
    )

    def write(folder: Path) -> dict:
        write_report(comparison, folder)
        return summary_of(json.loads((folder / "compare.json").read_text(encoding="utf-8")), compare=True)

    return write


def store_result(store: JobStore, settings: Settings, job_id: str, token: str, write: Callable[[Path], dict]) -> str:
    """Write the result under a temporary name and rename it when the job is marked done."""
    results = settings.results_dir
    results.mkdir(parents=True, exist_ok=True)
    tmp = results / f"{TMP_PREFIX}{job_id}-{token}"
    final = results / job_id
    try:
        summary = write(tmp)
        _fsync_tree(tmp)
    except Exception as exc:
        traceback.print_exc(file=sys.stderr)
        shutil.rmtree(tmp, ignore_errors=True)
        if is_disk_full(exc):
            error = disk_full_detail(results, "the result could not be written")
        else:
            error = f"could not write the result: {type(exc).__name__}: {exc}"
        finish_failed(store, settings, job_id, token, "failed", error)
        return "failed"

    def rename() -> None:
        if final.exists():  # never two results for one job
            shutil.rmtree(final)
        os.rename(tmp, final)
        _fsync_dir(results)

    if store.finish(job_id, token, "succeeded", summary=summary, before_commit=rename):
        return "succeeded"
    shutil.rmtree(tmp, ignore_errors=True)
    return store.job_state(job_id) or "failed"


def _fsync_tree(folder: Path) -> None:
    """Flush every file of ``folder`` (and the folder) to disk before it is renamed into place."""
    for path in folder.iterdir():
        if path.is_file():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
    _fsync_dir(folder)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
