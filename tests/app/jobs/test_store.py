"""The durable job store (SQLite WAL) on its own: exclusive claims, run-token fencing,
one final ``end`` event, and start-up recovery after a crash at every point of the
result write (temporary folder -> rename -> commit)."""

from __future__ import annotations

import json
import threading

import pytest

from app.jobs.store import TMP_PREFIX, JobConflict, JobStore, QueueFull


@pytest.fixture
def store(tmp_path):
    s = JobStore(tmp_path / "jobs.sqlite3")
    yield s
    s.close()


def _job(store, **kw):
    return store.create_job(scenario={"planner": "orbit"}, planner="orbit", structure_id="s", structure_path="/x", **kw)


def _kinds(store, job_id):
    return [k for _, k, _ in store.events_after(job_id, 0)]


def test_claims_are_exclusive_across_threads(store, tmp_path):
    ids = {_job(store)["id"] for _ in range(30)}
    claimed, lock = [], threading.Lock()

    def worker(pid):
        own = JobStore(tmp_path / "jobs.sqlite3")
        while (job := own.claim_next(pid)) is not None:
            with lock:
                claimed.append(job["id"])

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == sorted(ids)  # every job once, none twice


def test_a_worker_that_lost_its_job_cannot_write(store):
    job = _job(store)
    first = store.claim_next(1)
    assert store.fail_running(reason="worker died", worker_pid=1) == [job["id"]]
    # The old worker comes back: its progress and its outcome are ignored.
    assert store.record_progress(job["id"], first["run_token"], {"t": 1.0}, {"t": 1.0}) is False
    assert store.finish(job["id"], first["run_token"], "succeeded", summary={}) is False
    final = store.get_job(job["id"])
    assert final["state"] == "failed" and final["error"] == "worker died"
    assert _kinds(store, job["id"]) == ["state", "state", "end"]


def test_cancel_queued_and_running(store):
    a, b = _job(store), _job(store)
    running = store.claim_next(1)
    assert running["id"] == a["id"]
    assert store.request_cancel(b["id"]) == "cancelled"
    assert store.request_cancel(a["id"]) == "running"
    assert store.still_mine(a["id"], running["run_token"]) == (True, True)
    assert store.finish(a["id"], running["run_token"], "cancelled", error="cancelled while running")
    with pytest.raises(JobConflict):
        store.request_cancel(a["id"])
    with pytest.raises(KeyError):
        store.request_cancel("nope")
    for job_id in (a["id"], b["id"]):
        assert _kinds(store, job_id).count("end") == 1


def test_queue_limit(store):
    _job(store, max_queued=2)
    _job(store, max_queued=2)
    with pytest.raises(QueueFull):
        _job(store, max_queued=2)


def test_recovery_after_a_crash_at_each_step_of_the_result_write(store, tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    jobs = [_job(store) for _ in range(3)]
    claimed = [store.claim_next(1) for _ in range(3)]
    # Crash while writing: only a temporary folder exists.
    tmp = results / f"{TMP_PREFIX}{claimed[0]['id']}-{claimed[0]['run_token']}"
    tmp.mkdir()
    (tmp / "result.json").write_text('{"planner": "orb')  # half-written
    # Crash after the rename, before the commit: the complete result is in place.
    done = results / claimed[1]["id"]
    done.mkdir()
    (done / "result.json").write_text(
        json.dumps({"planner": "orbit", "completed": True, "n_landmarks": 5, "history": {"t": [0, 1]}})
    )
    # Crash with nothing written; a cancel was pending.
    store.request_cancel(claimed[2]["id"])
    queued = _job(store)

    recovered = store.recover(results)
    assert sorted(recovered) == sorted(j["id"] for j in jobs)
    states = {j["id"]: store.get_job(j["id"]) for j in jobs}
    assert states[jobs[0]["id"]]["state"] == "failed" and states[jobs[0]["id"]]["error"].startswith("interrupted")
    assert states[jobs[1]["id"]]["state"] == "succeeded"
    assert states[jobs[1]["id"]]["summary"] == {"planner": "orbit", "completed": True, "n_landmarks": 5}
    assert states[jobs[2]["id"]]["state"] == "cancelled"
    assert store.get_job(queued["id"])["state"] == "queued"  # runs after the restart
    assert sorted(p.name for p in results.iterdir()) == [jobs[1]["id"]]  # no temporary leftovers
    for j in jobs:
        assert _kinds(store, j["id"]).count("end") == 1
    assert store.recover(results) == []  # idempotent
