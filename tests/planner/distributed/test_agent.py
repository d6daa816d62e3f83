"""The agent runtime and the observer, in this process, against a real redis-server."""

import dataclasses
import json
import math
import subprocess
import sys
import uuid

import numpy as np
import pytest

from planner.distributed.agent import AgentOptions, landmark_fingerprint, open_mission, run_agent
from planner.cloud.repository import CloudError, InMemoryRepository
from planner.planners.inspection import InspectionTeam
from planner.planners.viewpoints.warmstart import WarmStart, goals_for_problem
from planner.distributed.observer import MissionObserver
from tests.planner.distributed.agent_fixtures import loaded, scenario_path  # noqa: F401 (fixtures)


def _open(redis_url, loaded, mission=None):
    problem, config, _, _ = loaded
    return open_mission(
        redis_url,
        mission or f"t-{uuid.uuid4().hex[:8]}",
        problem.q,
        problem.m,
        config.C_star,
        n_agents=len(problem.starts),
        dt=config.dt,
    )


class FakeClock:
    """Wall clock that only advances when the runtime sleeps."""

    def __init__(self):
        self.now = 0.0
        self.sleeps = []

    def clock(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s


def test_open_mission_is_idempotent_and_refuses_other_landmarks(redis_url, loaded):
    problem, config, _, _ = loaded
    repo = _open(redis_url, loaded)
    again = _open(redis_url, loaded, repo.mission)
    np.testing.assert_array_equal(again.estimates(), np.full(len(problem.q), config.C_star))
    assert again.meta()["fingerprint"] == landmark_fingerprint(problem.q, problem.m, config.C_star)
    with pytest.raises(CloudError, match="other landmarks"):
        open_mission(redis_url, repo.mission, problem.q[:-1], problem.m[:-1], config.C_star, n_agents=4, dt=0.1)
    with pytest.raises(CloudError, match="other landmarks"):
        open_mission(redis_url, repo.mission, problem.q, problem.m, 2 * config.C_star, n_agents=4, dt=0.1)


def test_single_agent_matches_the_in_process_controller_and_its_observer(redis_url, loaded):
    """Same controller, same accesses (the repository is bit-for-bit the in-memory one);
    the observer rebuilds at least the coverage the controller counted, and the invariant
    C* - gamma <= every estimate holds at every entry."""
    problem, config, model, floor = loaded
    repo = _open(redis_url, loaded)
    report = run_agent(problem, config, model, repo, 2, AgentOptions(speedup=math.inf), floor=floor)
    assert report.state == "done" and report.landed and report.t_done is not None

    local = InMemoryRepository(np.full(len(problem.q), config.C_star))
    team = InspectionTeam(
        problem.q,
        problem.m,
        model,
        config,
        problem.scenario.vehicle,
        starts=problem.starts[2:3],
        dirs=problem.start_directions[2:3],
        surface=problem.surface,
        repository=local,
        agent_ids=[2],
        floor=floor,
    )
    for _ in range(report.steps):
        team.step()
    assert [a.t for a in local.access_log] == [a["t"] for a in report.accesses]
    np.testing.assert_array_equal(repo.estimates(), local.estimates())
    assert not repo.estimates().any()

    obs = MissionObserver(repo, problem.q, problem.m, model, config.C_star, n_agents=1)
    obs.poll()
    assert obs.complete and obs.invariant_holds and obs.checks >= len(report.accesses)
    assert obs.min_slack >= -obs.tol
    assert np.all(obs.gamma >= team.gamma - 1e-9)
    assert obs.finished().all() and obs.true_error() == 0.0
    assert obs.agents[2].state == "done"
    assert obs.agents[2].cloud_accesses == len(report.accesses)
    assert obs.agents[2].pose_samples == report.steps
    # Progress payloads have the planner.plan shape.
    ev = obs.progress_event()
    assert {"t", "coverage_fraction", "E_true", "E_cloud", "agents", "cloud_accesses", "landmark_coverage"} <= set(ev)
    assert len(ev["cloud_accesses"]) == len(report.accesses) and ev["coverage_fraction"] == 1.0
    assert obs.progress_event()["cloud_accesses"] == []


def test_poses_are_published_before_the_access_that_uploads_their_coverage(redis_url, loaded):
    problem, config, model, floor = loaded
    repo = _open(redis_url, loaded)
    run_agent(problem, config, model, repo, 0, AgentOptions(speedup=math.inf, publish_interval=2.0), floor=floor)
    last_sample, n_access = None, 0
    for _, fields in repo.read_events(count=100_000):
        if fields["kind"] == b"poses":
            last_sample = json.loads(fields["data"])["t"][-1]
        else:
            n_access += 1
            # The access at the end of step [t - dt, t] comes right after that step's pose.
            assert last_sample == pytest.approx(float(fields["t"]) - config.dt, abs=1e-9)
    assert n_access == len(repo.access_log) >= 2


def test_own_clock_paces_steps_by_the_speedup_after_the_start_delay(redis_url, loaded):
    problem, config, model, floor = loaded
    repo = _open(redis_url, loaded)
    fake = FakeClock()
    report = run_agent(
        problem,
        config,
        model,
        repo,
        1,
        AgentOptions(speedup=4.0, start_delay=1.5, t_max=5.0),
        floor=floor,
        clock=fake.clock,
        sleep=fake.sleep,
    )
    assert report.state == "stopped" and report.t_local == pytest.approx(5.0)
    assert fake.sleeps[:2] == [1.0, 0.5]  # the start delay, with a heartbeat each second
    assert fake.now == pytest.approx(1.5 + 5.0 / 4.0)
    assert report.wall_time_s == pytest.approx(5.0 / 4.0)
    assert repo.statuses()[1]["state"] == "stopped"


def test_stop_flag_stops_the_agent(redis_url, loaded):
    problem, config, model, floor = loaded
    repo = _open(redis_url, loaded)
    repo.request_stop()
    report = run_agent(problem, config, model, repo, 3, AgentOptions(speedup=math.inf), floor=floor)
    assert report.state == "stopped" and report.steps == 0
    assert repo.estimates().min() == config.C_star


def test_observer_flags_an_underestimate_and_a_lost_agent(redis_url, loaded):
    """The invariant check can fail: a published estimate below the true error is caught;
    an agent whose heartbeat stopped is reported lost."""
    problem, config, model, _ = loaded
    repo = _open(redis_url, loaded)
    p = (problem.q[0] + problem.m[0] * model.config.r).tolist()
    n = (-problem.m[0]).tolist()
    data = {"t": [0.0], "p": [p], "n": [n], "mode": ["gradient"], "dt": 0.1, "E_hat": 0.0}
    lying = np.zeros(len(problem.q))  # claims everything is finished after 0.1 s of work
    repo.publish_event("poses", 0, {"data": json.dumps(data), "est": lying.astype("<f8").tobytes()})
    repo.set_status(0, {"state": "running", "wall": 1000.0, "p": p})
    obs = MissionObserver(repo, problem.q, problem.m, model, config.C_star, n_agents=1, wall_clock=lambda: 1010.0)
    obs.poll()
    assert not obs.invariant_holds and obs.violations[0]["who"] == "agent 0"
    assert obs.gamma[0] == pytest.approx(0.1)  # one step at the optimal pose: per = 1
    assert obs.agents[0].state == "lost"


def test_bad_agent_index_is_rejected(redis_url, loaded):
    problem, config, model, floor = loaded
    with pytest.raises(CloudError, match="out of range"):
        run_agent(problem, config, model, _open(redis_url, loaded), 4, floor=floor)
    with pytest.raises(CloudError, match="speedup"):
        AgentOptions(speedup=0).validate()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--repository", "redis://127.0.0.1:1/0"], "cannot reach"),
        (["--repository", "http://x", "--speedup", "2"], "redis://"),
        (["--repository", "redis://127.0.0.1:1/0", "--speedup", "-1"], "speedup"),
    ],
)
def test_agent_cli_bad_input_is_one_line(scenario_path, extra, message):
    cmd = [sys.executable, "-m", "planner.cli", "agent", str(scenario_path), "--mission", "x", "--agent", "0"] + extra
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]


def test_only_airborne_agents_are_avoided(redis_url, loaded):
    """Separation is kept from running agents with a fresh heartbeat; finished ones have
    landed and silent ones are down (a hovering finished UAV could block an approach)."""
    import time

    from planner.distributed.agent import _others

    repo = _open(redis_url, loaded)
    now = time.time()
    for agent, state, age in [
        (0, "running", 0.0),
        (1, "running", 0.5),
        (2, "done", 0.0),
        (3, "running", 60.0),
        (4, "waiting", 0.0),
        (5, "failed", 0.0),
    ]:
        repo.set_status(agent, {"state": state, "wall": now - age, "p": [float(agent), 0.0, 0.0]})
    assert sorted(_others(repo.statuses(), 0, 5.0)[:, 0]) == [1.0, 4.0]
    assert sorted(_others(repo.statuses(), 1, 0.1)[:, 0]) == [0.0, 4.0]


def test_a_warm_started_agent_flies_the_plan_the_mission_holds(redis_url, loaded):
    """The mission keeps the first viewpoint plan written to it: an agent whose own plan
    differs (here: the lists cut to two landmarks beforehand) flies the mission's."""
    problem, config, model, floor = loaded
    config = dataclasses.replace(config, warm_start="on")
    repo = _open(redis_url, loaded)
    own = goals_for_problem(problem, C_star=config.C_star)
    repo.share("warm_start", WarmStart([g[:2] for g in own.goals], own.pose_p, own.pose_n).to_bytes())
    report = run_agent(problem, config, model, repo, 2, AgentOptions(speedup=math.inf), floor=floor)
    assert len(own.goals[2]) > 2
    assert report.warm_start_goals == 2 and report.state == "done"
