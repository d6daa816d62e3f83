"""Bounded load test (issue 8): 20 concurrent clients upload, submit, poll and stream
against the real server for a few seconds; no 5xx, no lost or duplicated job, one result
per succeeded job. The one-minute version with latency figures is ``bench/load.py``."""

from __future__ import annotations

import asyncio

from bench.load import run_load


def test_twenty_clients_no_5xx_no_lost_or_duplicated_job(live_server):
    server = live_server()
    report = asyncio.run(
        run_load(server.url, clients=20, duration_s=8.0, max_plans=1, data_dir=server.data_dir, settle_s=120.0)
    )
    assert report.server_errors == 0, report.table()
    assert report.errors == [], report.errors
    assert len(report.accepted) == 20  # each client got its plan in
    assert report.final_states["succeeded"] == 20, report.final_states
    for op in ("upload", "submit", "poll", "list", "events"):
        assert report.latencies[op], op  # every kind of request was exercised
