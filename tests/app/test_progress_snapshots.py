"""Per-landmark coverage as a state: the compact encoding, one snapshot row per job
overwritten in place (never in the event log), the throttle's fixed clock, the event
stream attaching the latest snapshot, and the viewer decoding both forms."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from app.jobs.progress import ProgressRecorder, next_slot
from app.jobs.store import JobStore
from app.wire import COVERAGE_KEY, OWNER_KEY, decode_coverage, decode_owner, encode_coverage, encode_owner
from app.routers.plans import _events_with_snapshot
from app.settings import Settings
from app.viewer.state import PlanState
from tests.support.live_server import read_sse, small_scenario, upload, wait_state


@pytest.fixture
def store(tmp_path):
    s = JobStore(tmp_path / "jobs.sqlite3")
    yield s
    s.close()


def _running(store):
    store.create_job(scenario={"planner": "inspection"}, planner="inspection", structure_id="s", structure_path="/x")
    return store.claim_next(1)


def test_coverage_encoding_round_trip_keeps_done_exact():
    rng = np.random.default_rng(3)
    f = np.concatenate([rng.random(5000), [0.0, 1.0, 0.9999, 1.0 - 1e-7, 2.5, -0.3, np.nan]])
    text = encode_coverage(f)
    assert len(text) == 4 * ((len(f) + 2) // 3)  # one byte per landmark, base64
    back = decode_coverage(text)
    assert back.dtype == np.float32 and back.shape == f.shape
    clipped = np.clip(np.nan_to_num(f), 0, 1)
    assert np.all(back <= clipped + 1e-6) and np.all(clipped - back < 1 / 255 + 1e-6)
    # 1.0 (done) only for landmarks that are done; nearly done stays below.
    assert np.array_equal(back == 1.0, clipped >= 1.0)
    owner = rng.integers(-1, 300, 777)
    assert np.array_equal(decode_owner(encode_owner(owner)), owner)


def test_snapshot_row_is_overwritten_and_not_logged(store):
    job = _running(store)
    jid, tok = job["id"], job["run_token"]
    cov = [encode_coverage(np.full(1000, x)) for x in (0.1, 0.5)]
    own = encode_owner(np.arange(1000) % 4)
    assert store.record_progress(jid, tok, {"t": 1.0, COVERAGE_KEY: cov[0], OWNER_KEY: own}, {"t": 1.0})
    assert store.record_progress(jid, tok, {"t": 2.0}, {"t": 2.0})
    assert store.record_progress(jid, tok, {"t": 3.0, COVERAGE_KEY: cov[1]}, {"t": 3.0})
    events = store.events_after(jid, 0)
    assert all(COVERAGE_KEY not in data and OWNER_KEY not in data for _, _, data in events)
    seq, parts = store.landmark_snapshot(jid)
    assert seq == events[-1][0] == store.landmark_snapshot_seq(jid)
    assert parts == {COVERAGE_KEY: cov[1], OWNER_KEY: own}  # owner kept when only coverage changed
    rows = store._conn().execute("SELECT COUNT(*) FROM landmark_snapshots").fetchone()[0]
    assert rows == 1
    assert store.landmark_snapshot("nope") == (0, {}) and store.landmark_snapshot_seq("nope") == 0


def test_recorder_stores_only_changed_coverage_and_flushes_the_latest(store):
    job = _running(store)
    settings = Settings(data_dir=store.path.parent, event_interval_s=0, coverage_interval_s=0)
    rec = ProgressRecorder(store, job["id"], job["run_token"], settings)
    m = 3000
    for k in range(20):
        level = min(k // 4, 3) / 3  # changes every 4th event, then stays
        rec(
            {
                "t": float(k),
                "coverage_fraction": level,
                "agents": [],
                "cloud_accesses": [],
                "landmark_coverage": np.full(m, level, dtype=np.float32).tolist(),
            }
        )
    rec.flush()
    events = store.events_after(job["id"], 0)
    assert max(len(d) for _, _, d in events) < 400  # no per-landmark data in the log
    assert not any("landmark_coverage" in d for _, _, d in events)
    seq, parts = store.landmark_snapshot(job["id"])
    assert np.all(decode_coverage(parts[COVERAGE_KEY]) == 1.0)
    first_full = [json.loads(d)["t"] for s, _, d in events if s == seq]
    assert first_full == [12.0]  # the level reached 1.0 at t = 12 and never changed afterwards

    # A coverage throttle longer than the plan: the last state still lands at flush.
    job2 = _running(store)
    slow = Settings(data_dir=store.path.parent, event_interval_s=0, coverage_interval_s=1e6)
    rec2 = ProgressRecorder(store, job2["id"], job2["run_token"], slow)
    for level in (0.0, 0.5, 1.0):
        rec2({"t": level, "landmark_coverage": [level] * 10, "landmark_owner": [2] * 10})
    rec2.flush()
    _, parts = store.landmark_snapshot(job2["id"])
    assert np.all(decode_coverage(parts[COVERAGE_KEY]) == 1.0) and np.all(decode_owner(parts[OWNER_KEY]) == 2)


@pytest.mark.parametrize("spacing", [0.03, 0.06, 0.079])
def test_throttle_keeps_its_rate_when_events_come_unevenly_spaced(spacing):
    """Events every ``spacing`` s under a 0.08 s throttle are stored at 1/0.08 per second
    on average (a naive "last = now" would store every 0.12 s at 0.06 s spacing)."""
    interval, last, stored = 0.08, -np.inf, 0
    for now in np.arange(0, 100, spacing):
        if now - last >= interval:
            last = next_slot(last, now, interval)
            stored += 1
    assert stored / 100 == pytest.approx(1 / interval, rel=0.03)


def test_stream_attaches_the_latest_snapshot_when_it_changed(store):
    job = _running(store)
    jid, tok = job["id"], job["run_token"]
    a, b = encode_coverage([0.2] * 50), encode_coverage([0.9] * 50)
    store.record_progress(jid, tok, {"t": 1.0, COVERAGE_KEY: a}, {})
    store.record_progress(jid, tok, {"t": 2.0}, {})

    def attached(rows):
        return [(s, json.loads(d).get(COVERAGE_KEY)) for s, _, d in rows if COVERAGE_KEY in d]

    # A new connection gets the snapshot once, on the last progress event of the batch.
    rows, sent = _events_with_snapshot(store, jid, 0, 0)
    assert attached(rows) == [(4, a)] and rows[-1][0] == 4 and sent == 3
    assert [json.loads(d)["t"] for _, k, d in rows if k == "progress"] == [1.0, 2.0]
    # Same connection, no change: the next events go without it.
    store.record_progress(jid, tok, {"t": 3.0}, {})
    rows, sent = _events_with_snapshot(store, jid, rows[-1][0], sent)
    assert attached(rows) == [] and sent == 3
    # A change: attached to the event it belongs to.
    store.record_progress(jid, tok, {"t": 4.0, COVERAGE_KEY: b}, {})
    rows, sent = _events_with_snapshot(store, jid, 5, sent)
    assert attached(rows) == [(6, b)] and sent == 6
    # A resumed connection (Last-Event-ID past the snapshot's event) gets it at once.
    store.record_progress(jid, tok, {"t": 5.0}, {})
    rows, _ = _events_with_snapshot(store, jid, 6, 0)
    assert attached(rows) == [(7, b)]
    # The plan ends: the newest progress event carries it, not the end event that closes
    # the stream (viewers fold landmark state from progress events) ...
    store.finish(jid, tok, "succeeded", summary={})
    rows, _ = _events_with_snapshot(store, jid, 6, 0)
    assert [k for _, k, _ in rows] == ["progress", "end"] and attached(rows) == [(7, b)]
    # ... and the end event only for a client that catches nothing but the end.
    rows, _ = _events_with_snapshot(store, jid, 7, 0)
    assert [k for _, k, _ in rows] == ["end"] and attached(rows) == [(8, b)]
    assert json.loads(rows[0][2])["state"] == "succeeded"


def test_viewer_decodes_compact_and_list_forms():
    q = np.zeros((40, 3))
    cov = np.linspace(0, 1, 40)
    for form in ({"landmark_coverage": cov.tolist()}, {COVERAGE_KEY: encode_coverage(cov)}):
        st = PlanState(plan_id="x", origin=np.zeros(3))
        st.set_landmarks(q)
        st.apply({"t": 1.0, "agents": [], **form})
        assert st.coverage is not None and np.allclose(st.coverage, cov, atol=1 / 255)
        assert st.coverage[-1] == 1.0
    st = PlanState(plan_id="x", origin=np.zeros(3))
    st.set_landmarks(q)
    st.apply({"t": 1.0, "agents": [], OWNER_KEY: encode_owner(np.arange(40) % 3)})
    assert np.array_equal(st.owner, np.arange(40) % 3)
    st.apply({"t": 2.0, "agents": [], COVERAGE_KEY: "not base64!"})  # ignored, no crash
    st.apply({"t": 3.0, "agents": [], COVERAGE_KEY: encode_coverage(cov[:10])})  # wrong length: ignored
    assert st.coverage is None


def test_real_api_streams_snapshots_and_keeps_the_log_small(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        scenario = small_scenario(sid, landmarks=300)
        scenario["inspection"].update(progress_interval=1.0, landmark_coverage_every=1)
        plan_id = c.post("/api/plans", json=scenario).json()["id"]
        with c.stream("GET", f"/api/plans/{plan_id}/events", timeout=120) as resp:
            events = list(read_sse(resp))
        assert wait_state(c, plan_id, "succeeded")["state"] == "succeeded"
        carrying = [(i, d) for i, k, d in events if COVERAGE_KEY in d]
        assert carrying and all(len(decode_coverage(d[COVERAGE_KEY])) == 300 for _, d in carrying)
        levels = [decode_coverage(d[COVERAGE_KEY]).mean() for _, d in carrying]
        assert levels == sorted(levels)  # cumulated coverage never falls
        last_progress = [d for _, k, d in events if k == "progress"][-1]
        final = decode_coverage(carrying[-1][1][COVERAGE_KEY])
        assert abs(np.mean(final == 1.0) - last_progress["coverage_fraction"]) <= 1 / 300 + 1e-9

        # Resuming mid-plan: the current snapshot comes at once, with the newest event of the
        # first batch (here the whole rest of the finished plan) -- once, as it does not change.
        k = events[len(events) // 2][0]
        with c.stream("GET", f"/api/plans/{plan_id}/events", headers={"Last-Event-ID": str(k)}) as resp:
            resumed = list(read_sse(resp))
        with_snapshot = [d for _, _, d in resumed if COVERAGE_KEY in d]
        last_progress = [d for _, kind, d in resumed if kind == "progress"][-1]
        assert len(with_snapshot) == 1 and last_progress is with_snapshot[0]
        assert np.array_equal(decode_coverage(with_snapshot[0][COVERAGE_KEY]), final)
        strip = [(i, kind, {x: v for x, v in d.items() if x != COVERAGE_KEY}) for i, kind, d in resumed]
        assert strip == [(i, kind, {x: v for x, v in d.items() if x != COVERAGE_KEY}) for i, kind, d in events if i > k]

    db = sqlite3.connect(server.data_dir / "jobs.sqlite3")
    try:
        assert db.execute("SELECT COUNT(*) FROM events WHERE data LIKE '%landmark_coverage%'").fetchone()[0] == 0
        assert db.execute("SELECT COUNT(*) FROM landmark_snapshots WHERE job_id = ?", (plan_id,)).fetchone()[0] == 1
    finally:
        db.close()
