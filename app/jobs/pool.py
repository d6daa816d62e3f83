"""Planning worker processes: each claims queued jobs from the store and runs them one at a time
(:func:`app.jobs.runner.run_job`); :class:`WorkerPool` in the API process starts them
(``python -m app.jobs.pool``), replaces the ones that die and kills the ones that ignore a cancel."""

from __future__ import annotations

import logging
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time

from app.disk import is_disk_full
from app.jobs.runner import run_job
from app.jobs.store import JobStore
from app.sandbox import child_environment, die_with_parent, yield_cpu_to_the_api
from app.settings import Settings

__all__ = ["WorkerPool", "worker_main"]

log = logging.getLogger("app.jobs.pool")


_WARM_MODULES = (
    "numpy",
    "scipy.linalg",
    "scipy.spatial",
    "trimesh",
    "open3d",
    "planner.geometry.structure",
    "planner.geometry.surface",
    "planner.landmarks",
    "planner.mission",
    "planner.compare",
    "planner.perception.ellipsoid",
    "planner.perception.footprint6",
    "planner.perception.camera",
)


def _warm_up() -> None:
    """Import the planning stack once per worker, not once per job -- and before a job's
    memory budget applies, so the budget measures planning, not loading shared libraries."""
    import importlib

    # deferred: the worker process loads the planners (warm-up), the API never does
    from planner.plan import PLANNERS

    for name in (*_WARM_MODULES, *PLANNERS.values()):
        try:
            importlib.import_module(name)
        except Exception as exc:  # a planner that does not import fails its own jobs later
            log.warning("worker %d: cannot import %s: %s", os.getpid(), name, exc)


def worker_main(settings: Settings, parent_pid: int) -> None:
    """Loop of one worker process: claim a queued job, plan it, repeat."""
    die_with_parent()
    yield_cpu_to_the_api()
    if os.getppid() != parent_pid:
        return
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    def exiting() -> bool:
        return stop.is_set() or os.getppid() != parent_pid

    _warm_up()
    store = JobStore(settings.db_path)
    backoff = settings.poll_interval_s
    while not exiting():
        try:
            job = store.claim_next(os.getpid())
        except sqlite3.OperationalError as exc:  # busy beyond busy_timeout, or a full disk: back off
            if backoff == settings.poll_interval_s:  # once per outage, not at every poll
                log.warning("worker %d: claim failed (%s); retrying with backoff", os.getpid(), exc)
            backoff = min(backoff * 2, 5.0)
            stop.wait(backoff)
            continue
        backoff = settings.poll_interval_s
        if job is None:
            stop.wait(settings.poll_interval_s)
            continue
        try:
            run_job(store, settings, job, exiting=exiting)
        except Exception as exc:  # the job's end could not be recorded (a full disk): keep the worker
            if not is_disk_full(exc):
                raise
            log.error("worker %d: job %s: the data disk is full: %s", os.getpid(), job["id"], exc)
            stop.wait(5.0)


class WorkerPool:
    """Starts ``settings.workers`` worker processes and keeps them alive (API process)."""

    def __init__(self, settings: Settings, store: JobStore):
        self.settings, self.store = settings, store
        self.procs: list[subprocess.Popen | None] = [None] * settings.workers
        self._stopping = False

    def _spawn(self) -> subprocess.Popen:
        env = child_environment(
            INSPECTION_PLANNER_WORKER_SETTINGS=self.settings.model_dump_json(),
            INSPECTION_PLANNER_WORKER_PARENT=str(os.getpid()),
        )
        return subprocess.Popen(
            [sys.executable, "-m", "app.jobs.pool"], env=env, stdin=subprocess.DEVNULL, close_fds=True
        )

    def start(self) -> None:
        for i in range(len(self.procs)):
            self.procs[i] = self._spawn()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs if p is not None and p.poll() is None]

    def queue_reason(self) -> str | None:
        """Why a queued job is not running yet, for the API (None: it is about to)."""
        alive = len(self.pids)
        if alive == 0:
            return "no planning worker is running (they are being restarted)"
        if len(self.store.running_jobs()) >= alive:
            return f"all {alive} planning workers are busy; the job runs when one is free"
        return None

    def check(self) -> None:
        """One supervision round: replace dead workers (failing their jobs) and kill workers
        whose job ignores a cancel or its time limit."""
        if self._stopping:
            return
        for i, proc in enumerate(self.procs):
            if proc is not None and proc.poll() is not None:
                code = proc.returncode
                how = f"signal {-code}" if code < 0 else f"exit code {code}"
                reason = f"the planning worker process died ({how})"
                if self.settings.job_memory_mb:  # native code aborts instead of raising MemoryError
                    reason += f"; the job may have exceeded its memory limit of {self.settings.job_memory_mb} MB"
                failed = self.store.fail_running(worker_pid=proc.pid, reason=reason)
                if failed:
                    log.warning("worker %d died (%s); failed jobs %s", proc.pid, how, failed)
                self.procs[i] = self._spawn()
        now = time.time()
        grace = self.settings.cancel_grace_s
        by_pid = {p.pid: p for p in self.procs if p is not None}
        for job in self.store.running_jobs():
            proc = by_pid.get(job["worker_pid"])
            if proc is None:
                continue
            cancel_at = job["cancel_requested_at"]
            overdue = now - (job["started_at"] or now) > self.settings.job_timeout_s + grace
            if (cancel_at is not None and now - cancel_at > grace) or overdue:
                state = "cancelled" if cancel_at is not None else "failed"
                error = (
                    "cancelled (the planner did not stop in time; its worker was restarted)"
                    if state == "cancelled"
                    else f"exceeded the time limit of {self.settings.job_timeout_s:g} s"
                )
                if self.store.finish(job["id"], job["run_token"], state, error=error):
                    proc.kill()

    def stop(self, *, timeout: float = 5.0) -> None:
        """Ask the workers to stop (SIGTERM), kill those that do not, fail leftover jobs."""
        self._stopping = True
        procs = [p for p in self.procs if p is not None]
        for p in procs:
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + timeout
        for p in procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            self.store.fail_running(
                worker_pid=p.pid,
                results_dir=self.settings.results_dir,
                reason="interrupted: the server was shut down while this job was running; resubmit it",
            )


def _main() -> None:
    settings = Settings.model_validate_json(os.environ["INSPECTION_PLANNER_WORKER_SETTINGS"])
    parent = int(os.environ["INSPECTION_PLANNER_WORKER_PARENT"])
    logging.basicConfig(level=logging.INFO, format="worker %(process)d: %(message)s")
    worker_main(settings, parent)


if __name__ == "__main__":
    _main()
