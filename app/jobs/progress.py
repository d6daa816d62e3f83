"""Progress of a running job: throttled progress events and landmark snapshots written to the
job store (what ``GET /plans/{id}/events`` streams)."""

from __future__ import annotations

import math
import time

from app.jobs.store import JobStore
from app.settings import Settings
from app.wire import COVERAGE_KEY, OWNER_KEY, SNAPSHOT_KEYS, encode_coverage, encode_owner

__all__ = ["ProgressRecorder", "next_slot"]


class ProgressRecorder:
    """The planner's ``progress`` callback: throttles events to the store.

    At most one event per ``event_interval_s`` (cloud accesses of skipped events are merged
    into the next stored one, so none is lost). Per-landmark coverage / owners are encoded
    (:mod:`app.wire`) at most once per ``coverage_interval_s`` and only when
    they changed; the store keeps them as the job's snapshot, not in the event log.
    :meth:`flush` stores the last pending event with the latest landmark state.
    """

    def __init__(self, store: JobStore, job_id: str, token: str, settings: Settings):
        self.store, self.job_id, self.token = store, job_id, token
        self.settings = settings
        self.t0 = time.monotonic()
        self._last_store = -math.inf
        self._last_coverage = -math.inf
        self._pending: dict | None = None
        self._accesses: list = []
        self._landmarks: dict = {}  # latest raw landmark state seen, by event key
        self._sent: dict[str, str] = {}  # encoded landmark state last stored
        self._last_event: dict = {}
        self.lost = False
        self.count = 0

    def __call__(self, event: dict) -> None:
        event = dict(event)
        self._accesses.extend(event.pop("cloud_accesses", None) or [])
        for key in ("landmark_coverage", "landmark_owner"):  # kept even when this event is skipped
            value = event.pop(key, None)
            if value is not None:
                self._landmarks[key] = value
        self._pending = event
        now = time.monotonic()
        if now - self._last_store >= self.settings.event_interval_s:
            self._store(now)

    def _store(self, now: float) -> None:
        if self._pending is None or self.lost:
            return
        event = self._pending
        event["cloud_accesses"] = self._accesses
        event["wall_time_s"] = round(now - self.t0, 3)
        if self._landmarks and now - self._last_coverage >= self.settings.coverage_interval_s:
            self._last_coverage = next_slot(self._last_coverage, now, self.settings.coverage_interval_s)
            event.update(self._encode_landmarks())
        snapshot = {k: v for k, v in event.items() if k not in ("cloud_accesses", *SNAPSHOT_KEYS)}
        snapshot["events"] = self.count + 1
        if not self.store.record_progress(self.job_id, self.token, event, snapshot):
            self.lost = True
        self._last_event = snapshot
        self.count += 1
        self._pending, self._accesses = None, []
        self._last_store = next_slot(self._last_store, now, self.settings.event_interval_s)

    def _encode_landmarks(self) -> dict[str, str]:
        """The pending landmark state, encoded; only the parts that changed since last stored."""
        encoders = {"landmark_coverage": (COVERAGE_KEY, encode_coverage), "landmark_owner": (OWNER_KEY, encode_owner)}
        out = {}
        for raw_key, value in self._landmarks.items():
            key, encode = encoders[raw_key]
            text = encode(value)
            if text != self._sent.get(key):
                out[key] = self._sent[key] = text
        self._landmarks = {}
        return out

    def flush(self) -> None:
        if self._pending is not None or self._accesses or self._landmarks:
            if self._pending is None:  # only accesses / landmark state left: repeat the last event
                self._pending = {k: v for k, v in self._last_event.items() if k not in ("events", "wall_time_s")}
            self._last_coverage = -math.inf
            self._store(time.monotonic())


def next_slot(last: float, now: float, interval: float) -> float:
    """Time stamp of a throttled write made at ``now``: on the fixed clock ``last + interval``
    while it keeps up, so the planner's own event spacing does not stretch every period
    (events every 0.06 s under a 0.08 s throttle would otherwise be stored every 0.12 s)."""
    return last + interval if now - last < 2 * interval else now
