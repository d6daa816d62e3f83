"""Plan jobs on a distributed task engine: RQ workers on any host, sharing one Redis.

Selected with ``INSPECTION_PLANNER_TASK_ENGINE=rq`` and ``INSPECTION_PLANNER_REDIS_URL``;
the default (``embedded``) stays :class:`app.jobs.pool.WorkerPool` and needs no Redis.

Why RQ (among arq, RQ, Celery, Dramatiq and Ray):

- it needs nothing but Redis, which the distributed inspection already uses (the agents'
  repository), and it keeps every job's state (queued, started, finished, failed, which
  worker) in Redis where any host can read it;
- the planners are plain synchronous, CPU-bound functions: RQ runs such a function as it
  is, in a forked "work horse" per job, so a planner that crashes or leaks memory takes
  its job down, not the worker (arq is asyncio-first and would run them in threads;
  Celery brings a broker/result-backend/beat stack; Dramatiq needs a results middleware
  for return values; Ray is a cluster runtime of its own, far beyond a job queue);
- a job is taken by one worker with an atomic Redis list move, so it runs once; a worker
  that dies leaves its job in RQ's started registry, from which it is marked failed
  (abandoned) and reported as such, never silently run twice;
- ``rq worker`` is the worker, pure Python, small (depends on redis and click).

How it fits the job store. The API keeps its SQLite job store (the record, the event log
behind ``GET /plans/{id}/events``, the result folders); :class:`RqDispatcher` takes the
place of the embedded worker pool in the API process:

1. when an RQ worker is free, it claims the oldest queued job in the store (``running``,
   fresh run token) and enqueues :func:`execute_plan_job` with the job's row;
2. the worker runs the job with the same :func:`app.jobs.runner.run_job` as an embedded worker,
   against :class:`_RedisJobChannel` instead of the SQLite store: progress events go to a
   Redis stream ``{prefix}{id}:events``, the cancel / lost flags come from Redis keys, and
   the result folder is returned (as bytes) as the RQ job's return value;
3. the dispatcher (a thread of the API process, every ``poll_interval_s``) copies the
   stream's events into the store, forwards cancellations, and on completion writes the
   returned files as the job's result with the store's own atomic rename.

The structure file is read from ``structure_path`` of the job: API and workers must see
the data directory at the same path (one shared volume; see docker-compose.yml).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import tempfile
import threading
from pathlib import Path
from typing import Callable

from app.jobs.runner import run_job, store_result
from app.jobs.store import FINAL_STATES, JobStore, result_file_name, summary_of
from app.strict_json import dumps
from app.settings import Settings

__all__ = ["RqDispatcher", "execute_plan_job", "runs_of", "KEY_PREFIX"]

log = logging.getLogger("app.jobs.rq_engine")

KEY_PREFIX = "planjob:"
"""Redis keys of one job: ``planjob:{id}:events`` (stream), ``:cancel``, ``:lost``,
``:runs`` (how many times a worker started it), ``:workers`` (which ones)."""

# Settings that matter inside a worker (limits, event throttling); the rest stay in the API.
_WORKER_SETTINGS = (
    "job_timeout_s",
    "job_cpu_s",
    "job_memory_mb",
    "event_interval_s",
    "coverage_interval_s",
    "cancel_grace_s",
    "max_landmarks",
)


def _connect(url: str):
    import redis

    return redis.Redis.from_url(url)


# --------------------------------------------------------------------------------------
# Worker side
# --------------------------------------------------------------------------------------


class _RedisJobChannel:
    """The part of :class:`app.jobs.store.JobStore` that :func:`app.jobs.runner.run_job` uses, over Redis."""

    def __init__(self, redis_client, job_id: str):
        self.r = redis_client
        self.key = f"{KEY_PREFIX}{job_id}:"
        self.state: str | None = None
        self.error: str | None = None
        self.summary: dict | None = None

    def record_progress(self, job_id: str, token: str, event: dict, snapshot: dict) -> bool:

        if self.r.exists(self.key + "lost"):
            return False
        self.r.xadd(self.key + "events", {"event": dumps(event), "snapshot": dumps(snapshot)})
        return True

    def still_mine(self, job_id: str, token: str) -> tuple[bool, bool]:
        lost, cancel = self.r.exists(self.key + "lost"), self.r.exists(self.key + "cancel")
        return not lost, bool(cancel)

    def finish(
        self,
        job_id: str,
        token: str | None,
        state: str,
        *,
        error: str | None = None,
        summary: dict | None = None,
        before_commit: Callable[[], None] | None = None,
    ) -> bool:
        if before_commit is not None:
            before_commit()
        self.state, self.error, self.summary = state, error, summary
        return True

    def job_state(self, job_id: str) -> str | None:
        return self.state


def execute_plan_job(job: dict, settings: dict) -> dict:
    """The RQ task: run one claimed job (a row of the API's store) with
    :func:`app.jobs.runner.run_job`; return ``{"state", "error", "files": {relative path: bytes}}``."""
    from rq import get_current_job

    current = get_current_job()
    r = current.connection if current is not None else _connect(settings["redis_url"])
    key = f"{KEY_PREFIX}{job['id']}:"
    r.incr(key + "runs")
    r.rpush(
        key + "workers",
        (current.worker_name if current is not None else None) or f"{socket.gethostname()}:{os.getpid()}",
    )
    channel = _RedisJobChannel(r, job["id"])
    with tempfile.TemporaryDirectory(prefix="plan-") as tmp:
        worker_settings = Settings(**{k: settings[k] for k in _WORKER_SETTINGS if k in settings}, data_dir=tmp)
        state = run_job(channel, worker_settings, job)
        files: dict[str, bytes] = {}
        folder = worker_settings.results_dir / job["id"]
        if state == "succeeded" and folder.is_dir():
            for path in sorted(folder.rglob("*")):
                if path.is_file():
                    files[str(path.relative_to(folder))] = path.read_bytes()
    return {"state": state, "error": channel.error, "files": files}


# --------------------------------------------------------------------------------------
# API side
# --------------------------------------------------------------------------------------


class RqDispatcher:
    """Drop-in for :class:`app.jobs.pool.WorkerPool` (``start``, ``check``, ``stop``, ``pids``)
    that runs the store's jobs on RQ workers (``rq worker --url URL QUEUE``).

    Jobs are handed to RQ only while a listening worker is free, so a job waits in the
    store as ``queued`` (and can be cancelled there) rather than in RQ's queue."""

    def __init__(self, settings: Settings, store: JobStore):
        from rq import Queue

        if not settings.redis_url:
            raise ValueError("task_engine 'rq' needs redis_url (INSPECTION_PLANNER_REDIS_URL)")
        self.settings = settings
        self.store = store
        self.redis = _connect(settings.redis_url)
        self.queue = Queue(settings.rq_queue, connection=self.redis)
        self.in_flight: dict[str, dict] = {}
        """Store job id -> {"token", "rq_id", "last_event"} of the jobs handed to RQ."""
        self._workers: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def pids(self) -> list[str]:
        """Names of the RQ workers listening on the queue (health counts them)."""
        return self._workers

    def start(self) -> None:
        """Run the dispatch loop in a thread (Redis calls and result writes stay off the
        API's event loop)."""
        self._refresh_workers()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="rq-dispatcher", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        period = max(self.settings.poll_interval_s, 0.05)
        while not self._stop.wait(period):
            try:
                self.tick()
            except Exception:  # Redis briefly down, a store hiccup: retry next period
                log.exception("RQ dispatch failed")

    def check(self) -> None:
        """Supervisor hook (WorkerPool's interface): restart the loop if it died."""
        if self._thread is not None and not self._thread.is_alive() and not self._stop.is_set():
            self.start()

    def stop(self, *, timeout: float = 5.0) -> None:
        """Stop dispatching. Jobs in flight are left to their workers; the API's next
        start-up recovery marks them interrupted, and their late results are ignored (flag
        ``lost``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        for job_id in list(self.in_flight):
            self.redis.set(f"{KEY_PREFIX}{job_id}:lost", b"1", ex=86400)
        self.in_flight.clear()

    def _refresh_workers(self) -> None:
        from rq import Worker

        try:
            self._workers = sorted(w.name for w in Worker.all(queue=self.queue))
        except Exception:  # Redis down: health shows 0 workers
            log.exception("cannot list the RQ workers")
            self._workers = []

    def tick(self) -> None:
        """Dispatch queued jobs to free workers and collect progress and outcomes."""
        self._refresh_workers()
        for job_id in list(self.in_flight):
            self._collect(job_id)
        free = len(self._workers) - len(self.in_flight)
        for _ in range(max(0, free)):
            if not self._dispatch():
                break

    def _dispatch(self) -> bool:
        job = self.store.claim_next(os.getpid())
        if job is None:
            return False
        token = job["run_token"]
        rq_id = f"plan-{job['id']}-{token[:8]}"
        settings = self.settings.model_dump(mode="json")
        settings["redis_url"] = self.settings.redis_url
        self.queue.enqueue(
            execute_plan_job,
            args=(job, settings),
            job_id=rq_id,
            job_timeout=int(self.settings.job_timeout_s + 2 * self.settings.cancel_grace_s) + 1,
            result_ttl=3600,
            failure_ttl=86400,
        )
        self.in_flight[job["id"]] = {"token": token, "rq_id": rq_id, "last_event": "0-0", "planner": job["planner"]}
        return True

    def _collect(self, job_id: str) -> None:
        from rq.exceptions import NoSuchJobError
        from rq.job import Job, JobStatus

        info = self.in_flight[job_id]
        key = f"{KEY_PREFIX}{job_id}:"
        token = info["token"]
        mine, cancel = self.store.still_mine(job_id, token)
        if not mine:  # cancelled/failed by the API meanwhile: tell the worker, forget the job
            self.redis.set(key + "lost", b"1", ex=86400)
            del self.in_flight[job_id]
            return
        if cancel:
            self.redis.set(key + "cancel", b"1", ex=86400)
        for eid, fields in self.redis.xrange(
            key + "events", min=f"({info['last_event']}" if info["last_event"] != "0-0" else "-"
        ):
            self.store.record_progress(job_id, token, json.loads(fields[b"event"]), json.loads(fields[b"snapshot"]))
            info["last_event"] = eid.decode()
        try:
            rq_job = Job.fetch(info["rq_id"], connection=self.redis)
            status = rq_job.get_status()
        except NoSuchJobError:
            status = None
        if status == JobStatus.FINISHED:
            self._finish(job_id, token, info["planner"], rq_job.return_value() or {})
        elif status in (JobStatus.FAILED, JobStatus.STOPPED, JobStatus.CANCELED, None):
            reason = "the task engine lost the job" if status is None else f"worker failed ({status.value})"
            exc = (rq_job.exc_info or "").strip().splitlines() if status is not None else []
            if exc:
                reason += f": {exc[-1][:300]}"
            self.store.finish(job_id, token, "failed", error=reason)
        else:
            return
        del self.in_flight[job_id]
        self.redis.delete(key + "events", key + "cancel")

    def _finish(self, job_id: str, token: str, planner: str, outcome: dict) -> None:
        state = outcome.get("state")
        if state != "succeeded":
            if state in FINAL_STATES:
                self.store.finish(job_id, token, state, error=outcome.get("error"))
            else:  # the worker lost the job (it was ours a moment ago): nothing to record
                self.store.finish(job_id, token, "failed", error=outcome.get("error") or "worker lost the job")
            return
        files: dict[str, bytes] = outcome.get("files") or {}
        name = result_file_name(planner)

        def write(folder: Path) -> dict:
            for rel, content in files.items():
                path = folder / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(content)
            return summary_of(json.loads((folder / name).read_text(encoding="utf-8")), compare=name != "result.json")

        store_result(self.store, self.settings, job_id, token, write)


def runs_of(redis_client, job_id: str) -> tuple[int, list[str]]:
    """(how many times workers started job ``job_id``, their names) -- for tests and ops."""
    key = f"{KEY_PREFIX}{job_id}:"
    runs = redis_client.get(key + "runs")
    return int(runs or 0), [w.decode() for w in redis_client.lrange(key + "workers", 0, -1)]
