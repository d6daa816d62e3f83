"""Agents as separate OS processes (the ``agent`` CLI) sharing a real redis-server."""

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import numpy as np

from planner.distributed.agent import load_problem
from planner.distributed.observer import MissionObserver
from tests.planner.distributed.agent_fixtures import ASSETS, loaded, scenario_path, write_scenario  # noqa: F401 (fixtures)

THESIS_CH7 = ASSETS / "scenarios" / "thesis_ch7_sinusoid.json"


def _spawn(url, mission, scenario, agent, speedup, delay, folder):
    cmd = [
        sys.executable,
        "-m",
        "planner.cli",
        "agent",
        str(scenario),
        "--repository",
        url,
        "--mission",
        mission,
        "--agent",
        str(agent),
        "--speedup",
        repr(float(speedup)),
        "--start-delay",
        repr(float(delay)),
        "--report",
        str(folder / f"agent{agent}.json"),
    ]
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )


def _observer(url, mission, loaded, **kw):
    from planner.distributed.agent import open_mission

    problem, config, model, _ = loaded
    repo = open_mission(url, mission, problem.q, problem.m, config.C_star, n_agents=len(problem.starts), dt=config.dt)
    return repo, MissionObserver(repo, problem.q, problem.m, model, config.C_star, n_agents=len(problem.starts), **kw)


def _finish(procs, timeout=60):
    out = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, stderr = p.communicate()
        out.append((p.returncode, stdout, stderr))
    return out


def test_four_agent_processes_with_own_clocks_complete_the_thesis_ch7_scenario(redis_url, tmp_path):
    """Seed sec. 7.6 (N = 4, M = 100, C* = 100), each agent its own process and clock."""
    mission = f"d-{uuid.uuid4().hex[:8]}"
    rng = np.random.default_rng(7)
    speedups = [10.0, 15.0, 20.0, 30.0]
    delays = rng.uniform(0.0, 2.0, size=4)
    loaded = load_problem(THESIS_CH7)
    assert len(loaded[0].q) == 100 and loaded[1].C_star == 100.0
    repo, obs = _observer(redis_url, mission, loaded)
    procs = [_spawn(redis_url, mission, THESIS_CH7, i, speedups[i], delays[i], tmp_path) for i in range(4)]
    try:
        events = []
        summary = obs.follow(timeout=120, on_event=events.append, event_interval=0.25)
    finally:
        results = _finish(procs)
    for code, _, stderr in results:
        assert code == 0, stderr
    reports = [json.loads((tmp_path / f"agent{i}.json").read_text()) for i in range(4)]
    assert [r["state"] for r in reports] == ["done"] * 4

    # Completed, final cloud estimate 0, true coverage complete.
    assert summary["completed"] and summary["E_cloud_final"] == 0.0
    assert not repo.estimates().any()
    assert summary["coverage_fraction"] == 1.0 and summary["E_true_final"] == 0.0
    # "true error <= every estimate" held at every pose batch and every access.
    n_batches = sum(a["pose_samples"] > 0 for a in summary["agents"])
    assert summary["invariant_holds"] and summary["invariant_checks"] >= len(obs.access_log) + n_batches
    assert summary["invariant_min_slack"] >= -obs.tol
    # Every agent decided its own accesses; the repository served them all, in one order.
    assert [a["cloud_accesses"] for a in summary["agents"]] == [r["cloud_accesses"] for r in reports]
    assert len(repo.access_log) == sum(r["cloud_accesses"] for r in reports) == len(obs.access_log)
    # Own clocks: local access times are not in service order (the clocks differ).
    service_t = [a.t for a in repo.access_log]
    assert service_t != sorted(service_t)
    # The progress events carry what the API's SSE carries, ending complete.
    assert events and events[-1]["coverage_fraction"] == 1.0 and events[-1]["E_cloud"] == 0.0
    assert sum(len(e["cloud_accesses"]) for e in events) == len(obs.access_log)


def test_killing_one_agent_mid_mission_leaves_the_others_to_finish(redis_url, scenario_path, loaded, tmp_path):
    """Agent 0 is killed (SIGKILL) soon after its first access. Its coverage since then
    never reaches the repository; the landmarks it left unfinished stay > 0 in the cloud
    until the survivors cover them; the mission still completes, agent 0 reported lost."""
    _kill_agent_0_and_finish(redis_url, scenario_path, loaded, tmp_path)


def test_killing_one_agent_of_a_warm_started_mission_leaves_its_viewpoints_to_the_others(redis_url, tmp_path):
    """The same with every agent flying the global viewpoint plan's order as its goals
    (``inspection.warm_start``, issue 17): the killed UAV's remaining viewpoints stay open
    in the repository and the survivors take them."""
    path = write_scenario(tmp_path, "warm.json", warm_start=True)
    _kill_agent_0_and_finish(redis_url, path, load_problem(path), tmp_path)
    for agent in (1, 2, 3):  # the survivors flew their routes of the global plan first
        report = json.loads((tmp_path / f"agent{agent}.json").read_text())
        assert report["warm_start_goals"] > 0 and report["state"] == "done"


def _kill_agent_0_and_finish(redis_url, scenario_path, loaded, tmp_path):
    mission = f"k-{uuid.uuid4().hex[:8]}"
    speedups = [8.0, 4.0, 4.0, 4.0]
    delays = [0.0, 0.5, 1.0, 1.5]
    repo, obs = _observer(redis_url, mission, loaded, lost_after=1.5)
    procs = [_spawn(redis_url, mission, scenario_path, i, speedups[i], delays[i], tmp_path) for i in range(4)]
    try:
        deadline = time.monotonic() + 60
        # After its first access, and once it has seen something the cloud does not know yet.
        while (
            obs.agents[0].cloud_accesses == 0 or obs.agents[0].coverage_since_access <= 0
        ) and time.monotonic() < deadline:
            obs.poll(block_ms=50)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(10)
        assert obs.agents[0].cloud_accesses >= 1, "agent 0 never accessed the cloud"
        assert not obs.complete, "the mission finished before the kill; slow the survivors down"
        obs.poll()
        kill_id = obs.last_id
        left = np.flatnonzero(obs.cloud > 0)
        assert len(left) > 0
        summary = obs.follow(timeout=120)
    finally:
        results = _finish(procs)
    assert results[0][0] == -signal.SIGKILL
    for code, stdout, stderr in results[1:]:
        assert code == 0, stdout + stderr
    assert summary["completed"] and summary["invariant_holds"] and summary["coverage_fraction"] == 1.0
    states = {a["id"]: a["state"] for a in summary["agents"]}
    assert states == {0: "lost", 1: "done", 2: "done", 3: "done"}
    # After the kill only the survivors accessed, and they brought every open landmark to 0.
    after = [e for e in repo.read_events(after=kill_id, count=100_000) if e[1]["kind"] == b"access"]
    assert after and {int(f["agent"]) for _, f in after} <= {1, 2, 3}
    assert summary["unfinished_in_cloud"] == []
    # The lost agent's last known pose is still reported (where it went down).
    lost = next(a for a in summary["agents"] if a["id"] == 0)
    assert lost["p"] is not None and lost["cloud_accesses"] >= 1
    # What it saw after its last access never reached the repository (redone by others).
    assert lost["coverage_since_access"] >= 0.0 and lost["coverage"] > lost["coverage_since_access"]
    print(
        f"killed agent: {lost['cloud_accesses']} accesses, coverage {lost['coverage']:.2f}, "
        f"lost with it {lost['coverage_since_access']:.2f}; {len(left)} landmarks open at the kill"
    )
