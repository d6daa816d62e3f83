"""Durable planning jobs: a SQLite (WAL) store and planning worker processes.

Life of a job::

    queued --claim--> running --> succeeded | failed | cancelled
       \\--cancel--> cancelled

- The store (``DATA_DIR/jobs.sqlite3``, WAL journal, ``synchronous=FULL``) is the queue: a
  worker claims the oldest queued job in one write transaction, so two workers never run
  the same job. Every claim gets a fresh ``run_token``; a worker's later writes (progress,
  final state) are applied only while the job is still ``running`` with that token, so a
  worker that lost its job (cancelled, timed out, recovered after a restart) can never
  overwrite the outcome or leave a second result.
- Every state change and every progress report is also appended to the job's event log
  (table ``events``, sequence numbers 1, 2, ... per job); ``GET /plans/{id}/events`` streams
  it and resumes from ``Last-Event-ID``. The final transition always appends one ``end``
  event in the same transaction, so a stream always terminates.
- Per-landmark coverage (and owners) is a state, not an event: table ``landmark_snapshots``
  holds one row per job, overwritten in place in the transaction of the progress event it
  belongs to (``seq``), compactly encoded (:mod:`app.wire`); the event stream
  attaches it to outgoing events. The event log stays small however often coverage changes.
- Results are written by :func:`planner.scenario.write_result` into
  ``DATA_DIR/results/.tmp-<id>-<token>`` and renamed to ``DATA_DIR/results/<id>`` inside the
  transaction that marks the job succeeded: a result directory exists if and only if the
  job succeeded (a crash between rename and commit is repaired at the next start-up).
- Restart policy (:meth:`JobStore.recover`, run at start-up before any worker): queued jobs
  stay queued and run; a job that was ``running`` when the server died ends ``failed`` with
  the reason "interrupted: ..." (or ``cancelled`` when a cancel was pending, or
  ``succeeded`` when its result had already been renamed into place). Jobs are not re-run
  automatically -- a plan may take long and the user decides whether to resubmit. A
  graceful shutdown (SIGTERM) treats running jobs the same way.

Workers are separate OS processes (``python -m app.jobs.pool``, :mod:`app.jobs.pool`), each running one job at a time,
started and supervised by :class:`WorkerPool` in the API process: a worker that dies fails
its job ("worker process died") and is replaced; a job that does not honour a cancel or
its time limit within ``cancel_grace_s`` has its worker killed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Iterator

from app.strict_json import dumps as _dumps
from app.wire import COVERAGE_KEY, FINAL_STATES, OWNER_KEY, SNAPSHOT_KEYS, EventKind, JobState

__all__ = [
    "JobStore",
    "QueueFull",
    "JobConflict",
    "DatabaseCorrupt",
    "FINAL_STATES",
    "STATES",
    "COMPARE",
    "TMP_PREFIX",
    "summary_of",
    "result_file_name",
]

log = logging.getLogger("app.jobs.store")

STATES = tuple(s.value for s in JobState)
# FINAL_STATES comes from app.wire (re-exported here for the routers and engines).
TMP_PREFIX = ".tmp-"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    state TEXT NOT NULL,
    planner TEXT NOT NULL,
    structure_id TEXT NOT NULL,
    structure_path TEXT NOT NULL,
    scenario TEXT NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    progress TEXT,
    summary TEXT,
    error TEXT,
    cancel_requested_at REAL,
    worker_pid INTEGER,
    run_token TEXT,
    attempts INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state);
CREATE TABLE IF NOT EXISTS events (
    job_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (job_id, seq)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS structures (
    id TEXT PRIMARY KEY,
    builtin INTEGER NOT NULL,
    filename TEXT,
    name TEXT,
    path TEXT NOT NULL,
    size_bytes INTEGER,
    sha256 TEXT,
    created_at REAL,
    report TEXT
);
CREATE INDEX IF NOT EXISTS structures_by_sha256 ON structures (sha256);
CREATE TABLE IF NOT EXISTS landmark_snapshots (
    job_id TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,
    coverage TEXT,
    owner TEXT,
    updated_at REAL NOT NULL
);
"""

COMPARE = "compare"
"""Planner column of a comparison job (:func:`planner.compare.compare_planners`); its
scenario column holds ``{"scenario": {...}, "planners": [...] | None, "C_star": float | None}``
and its result folder ``compare.json``, ``report.md`` and charts instead of ``result.json``."""

# Summary fields copied from result.json (compare.json) into the job row; the rest stays in the file.
_SUMMARY_KEYS = (
    "planner",
    "completed",
    "t_complete",
    "n_landmarks",
    "coverage_fraction",
    "wall_time_s",
    "min_separation_m",
    "agents",
)
_COMPARE_SUMMARY_KEYS = ("n_landmarks", "n_agents", "C_star", "perception", "planners", "skipped")


class DatabaseCorrupt(SystemExit):
    """The job database file is not a sound SQLite database.

    A :class:`SystemExit` on purpose: raised from the app factory at start-up (``uvicorn
    app.main:create_app --factory``), it ends the server with its one-line message (exit
    code 1) instead of uvicorn's traceback; ``inspection-planner serve`` catches it."""


class QueueFull(Exception):
    """Too many jobs are waiting."""


class JobConflict(Exception):
    """The job is not in a state that allows the operation."""


def summary_of(result_json: dict, *, compare: bool = False) -> dict:
    """The small summary kept in the job row: ``result.json`` without history and scenario
    (``compare=True``: the metrics table and skipped planners of ``compare.json``)."""
    keys = _COMPARE_SUMMARY_KEYS if compare else _SUMMARY_KEYS
    return {k: result_json.get(k) for k in keys if k in result_json}


def result_file_name(planner: str) -> str:
    """The file whose presence marks a finished result folder of a job of ``planner``."""
    return "compare.json" if planner == COMPARE else "result.json"


# --------------------------------------------------------------------------------------
# Store
# --------------------------------------------------------------------------------------


class JobStore:
    """Jobs, their event logs and structure metadata in one SQLite database (WAL).

    Safe to use from several threads (one connection per thread) and several processes
    (SQLite locking; writes are short ``BEGIN IMMEDIATE`` transactions).
    """

    @staticmethod
    def check_file(db_path: str | os.PathLike) -> None:
        """Raise :class:`DatabaseCorrupt` (one line naming the file and the fix) when an existing
        database file cannot be read as SQLite or fails its integrity check."""
        path = Path(db_path)
        if not path.is_file() or path.stat().st_size == 0:
            return
        try:
            conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
            try:
                verdict = conn.execute("PRAGMA quick_check(1)").fetchone()[0]
            finally:
                conn.close()
        except sqlite3.DatabaseError as exc:
            if "locked" in str(exc) or "busy" in str(exc):
                return  # another process writes it: readable, not corrupt
            verdict = str(exc)
        if verdict != "ok":
            raise DatabaseCorrupt(
                f"the job database {path} is corrupt ({verdict}); move it aside, or start with "
                "`inspection-planner serve --recover` (results stay on disk, the job list starts empty)"
            )

    @staticmethod
    def move_aside_if_corrupt(db_path: str | os.PathLike) -> Path | None:
        """``serve --recover``: rename a corrupt database (and its WAL files) to
        ``<name>.corrupt-<unix time>``; returns the new path, or None when it was sound."""
        path = Path(db_path)
        try:
            JobStore.check_file(path)
            return None
        except DatabaseCorrupt:
            pass
        target = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
        for suffix in ("-wal", "-shm"):
            side = path.with_name(path.name + suffix)
            if side.exists():
                os.replace(side, target.with_name(target.name + suffix))
        os.replace(path, target)
        return target

    def __init__(self, db_path: str | os.PathLike):
        self.path = Path(db_path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._conn().executescript(_SCHEMA)

    # ---------------------------------------------------------------- connection

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None, check_same_thread=False)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA busy_timeout=30000")
            self._local.conn = conn
        return conn

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """A write transaction (``BEGIN IMMEDIATE``): committed on success, rolled back on error."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        try:
            conn.execute("COMMIT")
        except sqlite3.OperationalError:  # e.g. a full disk: leave no transaction open on this connection
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise

    def close(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    # ---------------------------------------------------------------- rows

    @staticmethod
    def _job_dict(row: sqlite3.Row | None) -> dict | None:
        if row is None:
            return None
        out = dict(row)
        for key in ("scenario", "progress", "summary"):
            out[key] = json.loads(out[key]) if out[key] else None
        return out

    @staticmethod
    def _append_event(conn: sqlite3.Connection, job_id: str, kind: str, data: dict) -> int:
        seq = conn.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE job_id = ?", (job_id,)).fetchone()[0]
        conn.execute(
            "INSERT INTO events (job_id, seq, kind, data, created_at) VALUES (?, ?, ?, ?, ?)",
            (job_id, seq, kind, _dumps(data), time.time()),
        )
        return seq

    def _finalise(
        self, conn: sqlite3.Connection, job: dict, state: str, *, error: str | None = None, summary: dict | None = None
    ) -> None:
        """Set a final state and append the ``end`` event (inside an open transaction)."""
        now = time.time()
        conn.execute(
            "UPDATE jobs SET state = ?, finished_at = ?, error = ?, summary = ?, run_token = NULL WHERE id = ?",
            (state, now, error, None if summary is None else _dumps(summary), job["id"]),
        )
        self._append_event(conn, job["id"], EventKind.end.value, {"state": state, "error": error, "summary": summary})

    # ---------------------------------------------------------------- jobs

    def create_job(
        self, *, scenario: dict, planner: str, structure_id: str, structure_path: str, max_queued: int | None = None
    ) -> dict:
        """Queue a new job; raise :class:`QueueFull` when ``max_queued`` jobs already wait."""
        job_id = uuid.uuid4().hex
        with self.transaction() as conn:
            if max_queued is not None:
                queued = conn.execute("SELECT COUNT(*) FROM jobs WHERE state = 'queued'").fetchone()[0]
                if queued >= max_queued:
                    raise QueueFull(f"{queued} jobs are already queued (limit {max_queued}); retry later")
            conn.execute(
                "INSERT INTO jobs (id, state, planner, structure_id, structure_path, scenario, created_at) "
                "VALUES (?, 'queued', ?, ?, ?, ?, ?)",
                (job_id, planner, structure_id, structure_path, _dumps(scenario), time.time()),
            )
            self._append_event(conn, job_id, EventKind.state.value, {"state": JobState.queued.value})
        return self.get_job(job_id)

    def get_job(self, job_id: str) -> dict | None:
        return self._job_dict(self._conn().execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())

    def list_jobs(self, *, state: str | None = None, limit: int = 50, offset: int = 0) -> tuple[list[dict], int]:
        """Jobs newest first, and the total count (for paging)."""
        conn = self._conn()
        where, args = ("WHERE state = ?", (state,)) if state else ("", ())
        total = conn.execute(f"SELECT COUNT(*) FROM jobs {where}", args).fetchone()[0]
        rows = conn.execute(
            f"SELECT * FROM jobs {where} ORDER BY created_at DESC, rowid DESC LIMIT ? OFFSET ?", (*args, limit, offset)
        ).fetchall()
        return [self._job_dict(r) for r in rows], total

    def counts(self) -> dict[str, int]:
        rows = self._conn().execute("SELECT state, COUNT(*) FROM jobs GROUP BY state").fetchall()
        out = {s: 0 for s in STATES}
        out.update({r[0]: r[1] for r in rows})
        return out

    def claim_next(self, worker_pid: int) -> dict | None:
        """Move the oldest queued job to ``running`` for this worker; None when none waits."""
        with self.transaction() as conn:
            row = conn.execute(
                "SELECT id FROM jobs WHERE state = 'queued' ORDER BY created_at, rowid LIMIT 1"
            ).fetchone()
            if row is None:
                return None
            token = uuid.uuid4().hex
            conn.execute(
                "UPDATE jobs SET state = 'running', started_at = ?, worker_pid = ?, run_token = ?, "
                "attempts = attempts + 1 WHERE id = ?",
                (time.time(), worker_pid, token, row[0]),
            )
            self._append_event(conn, row[0], EventKind.state.value, {"state": JobState.running.value})
        return self.get_job(row[0])

    def record_progress(self, job_id: str, token: str, event: dict, snapshot: dict) -> bool:
        """Append a progress event and update the job's latest progress; False when the job is
        no longer this worker's (the worker should then stop).

        The encoded landmark state in ``event`` (keys :data:`app.wire.SNAPSHOT_KEYS`)
        is not logged: it overwrites the job's one landmark snapshot, tagged with this event's
        sequence number."""
        event = dict(event)
        landmarks = {k: event.pop(k) for k in SNAPSHOT_KEYS if event.get(k) is not None}
        with self.transaction() as conn:
            row = conn.execute("SELECT state, run_token FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None or row[0] != "running" or row[1] != token:
                return False
            seq = self._append_event(conn, job_id, EventKind.progress.value, event)
            conn.execute("UPDATE jobs SET progress = ? WHERE id = ?", (_dumps(snapshot), job_id))
            if landmarks:
                conn.execute(
                    "INSERT INTO landmark_snapshots (job_id, seq, coverage, owner, updated_at) VALUES (?, ?, ?, ?, ?) "
                    "ON CONFLICT (job_id) DO UPDATE SET seq = excluded.seq, "
                    "coverage = COALESCE(excluded.coverage, coverage), owner = COALESCE(excluded.owner, owner), "
                    "updated_at = excluded.updated_at",
                    (job_id, seq, landmarks.get(COVERAGE_KEY), landmarks.get(OWNER_KEY), time.time()),
                )
        return True

    def landmark_snapshot_seq(self, job_id: str) -> int:
        """Sequence number of the event the job's landmark snapshot belongs to (0: none yet)."""
        row = self._conn().execute("SELECT seq FROM landmark_snapshots WHERE job_id = ?", (job_id,)).fetchone()
        return 0 if row is None else row[0]

    def landmark_snapshot(self, job_id: str) -> tuple[int, dict[str, str]]:
        """``(seq, {landmark_coverage_u8: base64, landmark_owner_i16: base64})`` (keys only when
        known); ``(0, {})`` when the job has none."""
        row = (
            self._conn()
            .execute("SELECT seq, coverage, owner FROM landmark_snapshots WHERE job_id = ?", (job_id,))
            .fetchone()
        )
        if row is None:
            return 0, {}
        return row[0], {k: v for k, v in ((COVERAGE_KEY, row[1]), (OWNER_KEY, row[2])) if v is not None}

    def still_mine(self, job_id: str, token: str) -> tuple[bool, bool]:
        """(job still running under this token, cancel requested)."""
        row = (
            self._conn()
            .execute("SELECT state, run_token, cancel_requested_at FROM jobs WHERE id = ?", (job_id,))
            .fetchone()
        )
        if row is None or row[0] != "running" or row[1] != token:
            return False, False
        return True, row[2] is not None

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
        """Final transition of a running job, applied only if it still runs under ``token``
        (any token when None). ``before_commit`` runs inside the transaction (the result
        rename), so the outcome and the files change together. Returns whether applied."""
        assert state in FINAL_STATES
        with self.transaction() as conn:
            job = self._job_dict(conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())
            if job is None or job["state"] != "running" or (token is not None and job["run_token"] != token):
                return False
            if before_commit is not None:
                before_commit()
            self._finalise(conn, job, state, error=error, summary=summary)
        return True

    def request_cancel(self, job_id: str) -> str:
        """Cancel a job: a queued job ends ``cancelled`` at once; a running job is flagged and
        its worker stops at the planner's next check. Returns the job's state afterwards.
        Raises KeyError (unknown) or :class:`JobConflict` (already finished)."""
        with self.transaction() as conn:
            job = self._job_dict(conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())
            if job is None:
                raise KeyError(job_id)
            if job["state"] in FINAL_STATES:
                raise JobConflict(f"job {job_id} already ended ({job['state']}); nothing to cancel")
            if job["state"] == "queued":
                self._finalise(conn, job, "cancelled", error="cancelled before it started")
                return "cancelled"
            if job["cancel_requested_at"] is None:
                conn.execute("UPDATE jobs SET cancel_requested_at = ? WHERE id = ?", (time.time(), job_id))
                self._append_event(
                    conn, job_id, EventKind.state.value, {"state": JobState.running.value, "cancel_requested": True}
                )
            return "running"

    def fail_running(
        self, *, reason: str, worker_pid: int | None = None, job_id: str | None = None, results_dir: Path | None = None
    ) -> list[str]:
        """End running jobs (all, one worker's, or one job) that lost their worker.

        A pending cancel makes the job ``cancelled``; a result directory already renamed into
        ``results_dir`` (crash between rename and commit) makes it ``succeeded``; otherwise it
        ends ``failed`` with ``reason``. Returns the affected job ids.
        """
        sql, args = "SELECT * FROM jobs WHERE state = 'running'", []
        if worker_pid is not None:
            sql, args = sql + " AND worker_pid = ?", [worker_pid]
        if job_id is not None:
            sql, args = sql + " AND id = ?", args + [job_id]
        done = []
        with self.transaction() as conn:
            for row in conn.execute(sql, args).fetchall():
                job = self._job_dict(row)
                name = result_file_name(job["planner"])
                result_file = None if results_dir is None else results_dir / job["id"] / name
                if result_file is not None and result_file.is_file():
                    try:
                        summary = summary_of(
                            json.loads(result_file.read_text(encoding="utf-8")), compare=job["planner"] == COMPARE
                        )
                    except (OSError, ValueError):
                        summary = None
                    if summary is not None:
                        self._finalise(conn, job, "succeeded", summary=summary)
                        done.append(job["id"])
                        continue
                    shutil.rmtree(result_file.parent, ignore_errors=True)
                if job["cancel_requested_at"] is not None:
                    self._finalise(conn, job, "cancelled", error="cancelled")
                else:
                    self._finalise(conn, job, "failed", error=reason)
                done.append(job["id"])
        return done

    def recover(self, results_dir: Path) -> list[str]:
        """Start-up repair after an unclean stop: see the module docstring."""
        results_dir.mkdir(parents=True, exist_ok=True)
        for tmp in results_dir.glob(f"{TMP_PREFIX}*"):
            shutil.rmtree(tmp, ignore_errors=True)
        return self.fail_running(
            reason="interrupted: the server stopped while this job was running; resubmit it to run it again",
            results_dir=results_dir,
        )

    def events_after(self, job_id: str, after: int, *, limit: int = 500) -> list[tuple[int, str, str]]:
        """Events of a job with ``seq > after`` in order: ``(seq, kind, data_json)``."""
        rows = (
            self._conn()
            .execute(
                "SELECT seq, kind, data FROM events WHERE job_id = ? AND seq > ? ORDER BY seq LIMIT ?",
                (job_id, after, limit),
            )
            .fetchall()
        )
        return [(r[0], r[1], r[2]) for r in rows]

    def job_state(self, job_id: str) -> str | None:
        row = self._conn().execute("SELECT state FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else row[0]

    def running_jobs(self) -> list[dict]:
        rows = self._conn().execute("SELECT * FROM jobs WHERE state = 'running'").fetchall()
        return [self._job_dict(r) for r in rows]

    def jobs_using_structure(self, structure_id: str) -> int:
        return self._conn().execute("SELECT COUNT(*) FROM jobs WHERE structure_id = ?", (structure_id,)).fetchone()[0]

    # ---------------------------------------------------------------- structures

    def add_structure(self, meta: dict) -> None:
        with self.transaction() as conn:
            conn.execute(
                "INSERT OR REPLACE INTO structures (id, builtin, filename, name, path, size_bytes, "
                "sha256, created_at, report) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    meta["id"],
                    int(meta.get("builtin", False)),
                    meta.get("filename"),
                    meta.get("name"),
                    meta["path"],
                    meta.get("size_bytes"),
                    meta.get("sha256"),
                    meta.get("created_at"),
                    None if meta.get("report") is None else _dumps(meta["report"]),
                ),
            )

    def get_structure(self, structure_id: str) -> dict | None:
        row = self._conn().execute("SELECT * FROM structures WHERE id = ?", (structure_id,)).fetchone()
        return None if row is None else self._structure_dict(row)

    def structure_by_sha256(self, sha256: str) -> dict | None:
        """An uploaded structure with these exact bytes that parsed (has a report), or None."""
        row = (
            self._conn()
            .execute(
                "SELECT * FROM structures WHERE sha256 = ? AND report IS NOT NULL ORDER BY created_at LIMIT 1",
                (sha256,),
            )
            .fetchone()
        )
        return None if row is None else self._structure_dict(row)

    def list_structures(self, *, builtin: bool | None = None) -> list[dict]:
        if builtin is None:
            rows = self._conn().execute("SELECT * FROM structures ORDER BY created_at, id").fetchall()
        else:
            rows = (
                self._conn()
                .execute("SELECT * FROM structures WHERE builtin = ? ORDER BY created_at, id", (int(builtin),))
                .fetchall()
            )
        return [self._structure_dict(r) for r in rows]

    def delete_structure(self, structure_id: str) -> bool:
        with self.transaction() as conn:
            return conn.execute("DELETE FROM structures WHERE id = ?", (structure_id,)).rowcount > 0

    @staticmethod
    def _structure_dict(row: sqlite3.Row) -> dict:
        out = dict(row)
        out["builtin"] = bool(out["builtin"])
        out["report"] = json.loads(out["report"]) if out["report"] else None
        return out
