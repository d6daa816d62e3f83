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

Faults. Workers are ``rq worker --worker-class app.jobs.rq_engine.PlanWorker`` (see
docker-compose.yml):

- liveness: while a job runs, its work horse sets ``{prefix}{id}:alive`` every
  ``HEARTBEAT_S`` with a ``HEARTBEAT_TTL_S`` expiry. A job whose worker stops heartbeating
  (the whole worker SIGKILLed, its host or link gone) is failed by the dispatcher after
  ``HEARTBEAT_TIMEOUT_S`` of silence with a reason naming the worker -- not left "running"
  until RQ's own job timeout (~15 min);
- a Redis restart without persistence erases the workers' registrations and RQ's queue:
  :class:`PlanWorker` registers itself again at its next heartbeat, and the dispatcher
  enqueues again a job that RQ lost before any worker started it (jobs queued in the store
  were never in RQ: they run as soon as a worker is registered again);
- every client has explicit socket timeouts (:func:`planner.cloud.redis_repository.connect`);
- :meth:`RqDispatcher.queue_reason` says why queued jobs wait (no worker registered, all
  busy, Redis unreachable); ``GET /api/plans/{id}`` shows it as ``queued_reason``.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

from planner.cloud.redis_repository import CONNECT_TIMEOUT_S, HEALTH_CHECK_INTERVAL_S, Backoff, connect

from app.jobs.runner import run_job, store_result
from app.jobs.store import FINAL_STATES, JobStore, result_file_name, summary_of
from app.strict_json import dumps
from app.settings import Settings

# (and PlanWorker, made on first use)
__all__ = ["RqDispatcher", "execute_plan_job", "runs_of", "KEY_PREFIX"]

log = logging.getLogger("app.jobs.rq_engine")

KEY_PREFIX = "planjob:"
"""Redis keys of one job: ``planjob:{id}:events`` (stream), ``:cancel``, ``:lost``,
``:runs`` (how many times a worker started it), ``:workers`` (which ones), ``:alive``
(the running worker's heartbeat)."""

HEARTBEAT_S = 2.0
"""Seconds between two heartbeats of a running job's work horse."""
HEARTBEAT_TTL_S = 10
"""Expiry of one heartbeat (s): a few missed beats (a busy machine) are not a death."""
HEARTBEAT_TIMEOUT_S = 15.0
"""Silence (s) after the last heartbeat seen before the dispatcher fails the job: a dead
worker's job fails within about ``HEARTBEAT_TTL_S + HEARTBEAT_TIMEOUT_S`` + one poll."""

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
    return connect(url)


def _redis_errors() -> tuple[type[BaseException], ...]:
    import redis

    return (redis.RedisError, OSError)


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
    name = (current.worker_name if current is not None else None) or f"{socket.gethostname()}:{os.getpid()}"
    r.incr(key + "runs")
    r.rpush(key + "workers", name)
    stop_beating = _start_heartbeat(r, key + "alive", name)
    try:
        return _execute(r, job, settings)
    finally:
        stop_beating.set()


def _start_heartbeat(r, key: str, name: str) -> threading.Event:
    """Set ``key`` (expiring after HEARTBEAT_TTL_S) now and every HEARTBEAT_S in a thread,
    until the returned event is set. A beat that cannot reach Redis is skipped: the next
    one recreates the key (also after a restart that lost it)."""
    stop = threading.Event()
    r.set(key, name, ex=HEARTBEAT_TTL_S)

    def beat() -> None:
        while not stop.wait(HEARTBEAT_S):
            try:
                r.set(key, name, ex=HEARTBEAT_TTL_S)
            except _redis_errors():
                pass
        try:
            r.delete(key)
        except _redis_errors():
            pass

    threading.Thread(target=beat, name="job-heartbeat", daemon=True).start()
    return stop


def _execute(r, job: dict, settings: dict) -> dict:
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


@functools.cache
def _plan_worker_class():
    from rq import Worker
    from rq import worker_registration

    class PlanWorker(Worker):
        """``rq worker --worker-class app.jobs.rq_engine.PlanWorker``: RQ's worker with explicit
        connection timeouts, that registers itself again when Redis lost its registration (a
        restart without persistence) -- RQ's own worker goes on listening unregistered, so
        nobody would hand it a job."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            # (rq sets socket_timeout itself, above its blocking dequeue timeout)
            self.connection.connection_pool.connection_kwargs.update(
                socket_connect_timeout=CONNECT_TIMEOUT_S, health_check_interval=HEALTH_CHECK_INTERVAL_S
            )

        def heartbeat(self, timeout=None, pipeline=None):
            if pipeline is None and not all(
                self.connection.sismember(worker_registration.WORKERS_BY_QUEUE_KEY % q, self.key)
                for q in self.queue_names()
            ):
                self.log.warning("Worker %s: registration gone from Redis (restarted?): registering again", self.name)
                with self.connection.pipeline() as pipe:
                    pipe.hset(self.key, mapping=self.serialize())
                    worker_registration.register(self, pipe)
                    pipe.expire(self.key, self.worker_ttl + 60)
                    pipe.execute()
            return super().heartbeat(timeout, pipeline)

    return PlanWorker


def __getattr__(name: str):
    # PlanWorker is made on first use: importing this module must not need rq.
    if name == "PlanWorker":
        return _plan_worker_class()
    raise AttributeError(name)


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
        self._redis_error: str | None = None
        """Why the last dispatch round could not talk to Redis (None: it could)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def pids(self) -> list[str]:
        """Names of the RQ workers listening on the queue (health counts them)."""
        return self._workers

    def start(self) -> None:
        """Run the dispatch loop in a thread (Redis calls and result writes stay off the
        API's event loop)."""
        try:
            self._refresh_workers()
        except _redis_errors() as exc:
            self._redis_error = f"{type(exc).__name__}: {exc}"[:200]
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="rq-dispatcher", daemon=True)
        self._thread.start()

    def queue_reason(self) -> str | None:
        """Why a queued job is not running yet, for the API (None: it is about to)."""
        if self._redis_error is not None:
            return f"the task engine's Redis is unreachable ({self._redis_error}); jobs run once it is back"
        if not self._workers:
            return (
                f"no RQ worker registered on queue {self.settings.rq_queue!r}: start one "
                "(rq worker --worker-class app.jobs.rq_engine.PlanWorker ...) or wait for one to re-register"
            )
        if len(self.in_flight) >= len(self._workers):
            return f"all {len(self._workers)} RQ workers are busy; the job runs when one is free"
        return None

    def _loop(self) -> None:
        period = max(self.settings.poll_interval_s, 0.05)
        backoff = Backoff(base=period, cap=5.0)
        wait = period
        while not self._stop.wait(wait):
            try:
                self.tick()
                self._redis_error = None
                backoff.reset()
                wait = period
            except _redis_errors() as exc:  # Redis away: say so, retry with a bounded backoff
                if self._redis_error is None:
                    log.warning("RQ dispatch: Redis unreachable: %s", exc)
                self._redis_error = f"{type(exc).__name__}: {exc}"[:200]
                wait = backoff.next()
            except Exception:  # a store hiccup: retry next period
                log.exception("RQ dispatch failed")
                wait = period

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
            try:
                self.redis.set(f"{KEY_PREFIX}{job_id}:lost", b"1", ex=86400)
            except _redis_errors():  # Redis away: the start-up recovery still marks them
                pass
        self.in_flight.clear()

    def _refresh_workers(self) -> None:
        from rq import Worker

        try:
            self._workers = sorted(w.name for w in Worker.all(queue=self.queue))
        except _redis_errors():  # Redis down: health shows 0 workers; tick() reports why
            self._workers = []
            raise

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
        info = {"token": token, "rq_id": rq_id, "last_event": "0-0", "planner": job["planner"], "args": (job, settings)}
        self.in_flight[job["id"]] = info
        self._enqueue(info)
        return True

    def _enqueue(self, info: dict) -> None:
        info["enqueued_at"], info["alive_at"] = time.monotonic(), None
        self.queue.enqueue(
            execute_plan_job,
            args=info["args"],
            job_id=info["rq_id"],
            job_timeout=int(self.settings.job_timeout_s + 2 * self.settings.cancel_grace_s) + 1,
            result_ttl=3600,
            failure_ttl=86400,
        )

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
        now = time.monotonic()
        if self.redis.exists(key + "alive"):
            info["alive_at"] = now
        if status == JobStatus.FINISHED:
            self._finish(job_id, token, info["planner"], rq_job.return_value() or {})
        elif status in (JobStatus.FAILED, JobStatus.STOPPED, JobStatus.CANCELED):
            reason = f"worker failed ({status.value})"
            exc = (rq_job.exc_info or "").strip().splitlines()
            if exc:
                reason += f": {exc[-1][:300]}"
            self.store.finish(job_id, token, "failed", error=reason)
        elif info["alive_at"] is not None and now - info["alive_at"] > HEARTBEAT_TIMEOUT_S:
            workers = runs_of(self.redis, job_id)[1]
            who = f"the RQ worker {workers[-1]!r}" if workers else "its RQ worker"
            silent = now - info["alive_at"] + HEARTBEAT_TTL_S
            reason = (
                f"{who} running this job stopped answering: no heartbeat for about {silent:.0f} s "
                "(killed, or cut off from Redis); resubmit the plan"
            )
            if status is None:
                reason += " (Redis also lost the job's record: restarted without persistence?)"
            self.redis.set(key + "lost", b"1", ex=86400)
            self.store.finish(job_id, token, "failed", error=reason)
            log.warning("job %s: %s", job_id, reason)
            if workers:  # no more jobs for it; a PlanWorker that was only cut off registers again
                self._unregister(workers[-1])
        elif status is None and info["alive_at"] is None and now - info["enqueued_at"] > HEARTBEAT_TTL_S:
            # RQ lost the job before any worker started it (Redis restarted without
            # persistence): hand it to RQ again -- it never ran, so it runs once.
            if not runs_of(self.redis, job_id)[0]:
                log.warning("job %s: the task engine lost it before it started; enqueued again", job_id)
                self._enqueue(info)
            else:  # started, but never seen beating: judged by the same silence from now on
                info["alive_at"] = info["enqueued_at"]
            return
        else:
            return
        del self.in_flight[job_id]
        self.redis.delete(key + "events", key + "cancel")

    def _unregister(self, name: str) -> None:
        """Remove worker ``name`` from RQ's registry (its key would only expire after its TTL)."""
        from rq import Worker
        from rq import worker_registration

        worker_key = Worker.redis_worker_namespace_prefix + name
        pipe = self.redis.pipeline()
        pipe.srem(worker_registration.REDIS_WORKER_KEYS, worker_key)
        pipe.srem(worker_registration.WORKERS_BY_QUEUE_KEY % self.queue.name, worker_key)
        pipe.delete(worker_key)
        pipe.execute()
        self._workers = [w for w in self._workers if w != name]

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


def worker_registered(url: str, queue: str, hostname: str | None = None) -> bool:
    """A live RQ worker of ``queue`` from ``hostname`` (default: this host) is registered on
    ``url`` -- the worker container's health check."""
    from rq import Queue, Worker

    hostname = hostname or socket.gethostname()
    r = _connect(url)
    return any(w.hostname == hostname for w in Worker.all(queue=Queue(queue, connection=r)))


def _main(argv: list[str]) -> int:
    """``python -m app.jobs.rq_engine healthcheck URL QUEUE``: exit 0 when this host's worker
    is registered, 1 (one line) when not or when Redis does not answer."""
    if len(argv) != 3 or argv[0] != "healthcheck":
        print("usage: python -m app.jobs.rq_engine healthcheck REDIS_URL QUEUE", file=sys.stderr)
        return 2
    try:
        ok = worker_registered(argv[1], argv[2])
    except _redis_errors() as exc:
        print(f"unhealthy: Redis {argv[1]} unreachable: {exc}", file=sys.stderr)
        return 1
    if not ok:
        print(f"unhealthy: no worker of {socket.gethostname()} registered on queue {argv[2]!r}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
