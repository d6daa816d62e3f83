"""The viewpoint plan and its bounds do not depend on the machine's speed or load: every
solver stage ends on a deterministic limit (VRP iterations, ILP nodes, LP iterations), the
wall-clock caps being safety nets that a small instance never reaches."""

from __future__ import annotations

import threading
import time

import numpy as np

from planner.planners.viewpoints import plan

from .conftest import make_problem, two_blocks

# The defaults of the solver limits (conftest's instances raise the wall-clock caps).
_DEFAULT_LIMITS = {"routing_time_s": 60.0, "routing_iterations": 400, "ilp_time_limit_s": 30.0}


def _fingerprint(result) -> dict:
    vp = result.extra["viewpoints"]
    return {
        "order": vp["agent_order"],
        "poses": np.round(np.asarray(vp["poses"]["p"]), 9).tolist(),
        "hover": np.round(np.asarray(vp["poses"]["hover_s"]), 9).tolist(),
        "makespan": round(result.extra["mission_time_s"], 9),
        "stop_and_shoot": round(result.extra["lower_bounds"]["stop_and_shoot_bound_s"], 9),
        "lower": round(result.extra["lower_bound_s"], 9),
    }


def _busy(stop: threading.Event) -> None:
    """Contend for the interpreter (the VRP search and the planner's own loops are Python)
    about half the time: every stage runs markedly slower, none starves."""
    x = 0
    while not stop.is_set():
        for _ in range(20_000):
            x = (x * 31 + 7) % 1_000_003
        time.sleep(0.002)


def test_the_plan_is_the_same_with_and_without_a_busy_thread(tmp_path):
    problem = make_problem(tmp_path, two_blocks(), agents=2, landmarks=80, section=_DEFAULT_LIMITS)
    quiet = plan(problem)
    stop = threading.Event()
    hogs = [threading.Thread(target=_busy, args=(stop,), daemon=True)]
    for t in hogs:
        t.start()
    try:
        loaded = plan(problem)
    finally:
        stop.set()
        for t in hogs:
            t.join()
    assert _fingerprint(loaded) == _fingerprint(quiet)
    # The limits that decided are the deterministic ones: had a wall-clock cap ended a
    # stage, its result would depend on how fast it ran (and the fingerprints could differ).
    for result in (quiet, loaded):
        vp = result.extra["viewpoints"]
        cover = vp["cover"]
        assert vp["routing_time_stopped"] == 0
        assert vp["routing_iterations"] and len(set(vp["routing_iterations"])) == 1
        assert cover["lp_stopped_by"] != "time"
        assert "Time limit reached" not in cover.get("ilp_status", [])
        assert cover.get("tour_bound_time_limited") is False
