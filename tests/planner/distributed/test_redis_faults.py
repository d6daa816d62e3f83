"""Redis faults in the middle of a distributed mission: a real redis-server restarted (with
and without persistence) and a real TCP link black-holed for 10 s. Four agent processes and
an observer process (the CLI); the mission completes, nobody hangs, and the observer's
summary says how long Redis was away."""

import json
import subprocess
import sys
import time
import uuid

import pytest
import redis

from tests.planner.distributed.agent_fixtures import write_scenario
from tests.planner.distributed.test_distributed import _finish, _spawn
from tests.support.redis_faults import BlackHoleProxy, restartable_redis


@pytest.fixture(scope="module")
def scenario_path(tmp_path_factory):
    """The small four-agent scenario with a lower C* (a shorter mission: the faults are what
    is tested here)."""
    return write_scenario(tmp_path_factory.mktemp("scenario"), C_star=2.0)


def _spawn_observer(url, mission, scenario, out):
    cmd = [sys.executable, "-m", "planner.cli", "observe", str(scenario), "--repository", url, "--mission", mission]
    cmd += ["--out", str(out), "--timeout", "150", "--lost-after", "5", "--interval", "0.25"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _accesses(url, mission) -> int:
    """Accesses the server holds now (a separate client: what an operator would look at)."""
    try:
        return redis.Redis.from_url(url, socket_timeout=1).llen(f"inspection:{mission}:accesses")
    except redis.RedisError:
        return -1


def _wait_accesses(url, mission, n, procs, timeout=150):
    deadline = time.monotonic() + timeout
    while _accesses(url, mission) < n:
        assert time.monotonic() < deadline, "the mission did not get going"
        assert all(p.poll() is None for p in procs), [p.communicate() for p in procs if p.poll() is not None]
        time.sleep(0.05)


def _run_mission(url, tmp_path, scenario, fault):
    """Four agents and an observer on ``url``; ``fault()`` once the mission has made a few
    accesses, returning the seconds Redis was away. Returns (away, summary, reports)."""
    mission = f"f-{uuid.uuid4().hex[:8]}"
    observer = _spawn_observer(url, mission, scenario, tmp_path / "summary.json")
    time.sleep(1.0)  # the observer creates the mission first (as in the compose profile)
    agents = [_spawn(url, mission, scenario, i, 6.0, 0.3 * i, tmp_path) for i in range(4)]
    try:
        _wait_accesses(url, mission, 3, agents + [observer])
        away = fault()
        results = _finish(agents + [observer], timeout=150)
    finally:
        for p in agents + [observer]:
            if p.poll() is None:
                p.kill()
    for code, stdout, stderr in results:
        assert code == 0, stdout + stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    reports = [json.loads((tmp_path / f"agent{i}.json").read_text()) for i in range(4)]
    return away, summary, reports


@pytest.mark.parametrize("persistence", [False, True], ids=["no-persistence", "aof"])
def test_a_redis_restart_mid_mission_is_survived_and_reported(persistence, scenario_path, tmp_path):
    with restartable_redis(persistence=persistence) as server:

        def restart():
            t0 = time.monotonic()
            server.stop()
            time.sleep(2.0)
            server.start()
            return time.monotonic() - t0

        away, summary, reports = _run_mission(server.url, tmp_path, scenario_path, restart)
    # The mission completed, with the true coverage rebuilt from the poses, and the
    # published estimates never under the true error (no contribution counted twice).
    assert summary["completed"] and summary["coverage_fraction"] == 1.0
    assert summary["invariant_holds"], summary["violations"]
    assert [r["state"] for r in reports] == ["done"] * 4
    # How long Redis was away, as the observer saw it: one outage, about as long as it was.
    outages = summary["redis_outages"]
    assert len(outages) == 1, outages
    assert away - 0.6 <= outages[0]["duration_s"] <= away + 1.6, (away, outages)
    assert outages[0]["data_lost"] is (not persistence)
    # The agents rode it out: each lost the server and reported it; without persistence
    # those that had accesses acknowledged found them gone and sent them again.
    for r in reports:
        assert r["redis_outages"], r
    rolled_back = [o["rolled_back"] for r in reports for o in r["redis_outages"]]
    assert any(rolled_back) if not persistence else not any(rolled_back), rolled_back
    print(f"restart (persistence={persistence}): away {away:.2f} s, observer says {outages[0]['duration_s']:.2f} s")


def test_a_black_holed_link_for_10_s_hangs_nobody(scenario_path, tmp_path):
    with restartable_redis() as server:
        proxy = BlackHoleProxy(server.port)
        try:

            def black_hole():
                t0 = time.monotonic()
                proxy.black_hole()
                time.sleep(10.0)
                proxy.restore()
                return time.monotonic() - t0

            t_start = time.monotonic()
            away, summary, reports = _run_mission(proxy.url, tmp_path, scenario_path, black_hole)
            t_all = time.monotonic() - t_start
        finally:
            proxy.close()
    assert summary["completed"] and summary["coverage_fraction"] == 1.0 and summary["invariant_holds"]
    assert [r["state"] for r in reports] == ["done"] * 4
    outages = summary["redis_outages"]
    assert outages and all(o["returned"] for o in outages)
    # (within a poll, a socket timeout and the capped backoff of the true figure)
    assert away - 1.0 <= summary["redis_unavailable_s"] <= away + 3.0, (away, outages)
    assert all(o["data_lost"] is False for o in outages)
    assert any(r["redis_outages"] for r in reports)
    print(f"black hole {away:.1f} s: observer says {summary['redis_unavailable_s']:.2f} s; mission {t_all:.1f} s")
