"""One UAV of a chapter 7 inspection as its own OS process, on its own clock.

The seed's point (ch. 7) is that the agents coordinate *only* through a shared repository
that each one accesses when its own trigger says so (C_i >= varsigma' (M_i + 1), or its
estimated error reached 0). :func:`run_agent` makes that literal: it steps the hybrid
controller of ONE agent (a one-agent :class:`planner.planners.inspection.InspectionTeam`) against a
networked repository (:class:`planner.cloud.redis_repository.RedisRepository`), paced by its own clock
(real time or a fixed speed-up), and publishes what it does so that an observer
(:mod:`planner.distributed.observer`) can reconstruct the true coverage.

What an agent publishes (all into the mission's Redis keys, see planner.cloud.redis_repository):

- pose batches on the mission's event stream: ``kind="poses"`` with ``data`` = JSON
  ``{"t": [..], "p": [[x, y, z], ..], "n": [..], "mode": [..], "dt": dt, "E_hat": float}``
  (the pose at the *start* of every control step: the controller integrates the coverage
  of the step at that pose, so the observer can integrate it the same way) and ``est`` =
  the agent's own per-landmark estimates after the batch (``M`` little-endian float64);
- a batch is flushed every ``publish_interval`` simulated seconds and always *just before*
  an access, so on the stream every access comes after the poses whose coverage it
  uploads (the access entry itself is written by the repository's access script);
- a status (``status`` hash): state (``waiting``, ``running``, ``done``, ``stopped``,
  ``failed``), mode, local time, position, pid, wall-clock heartbeat.

An agent that dies (killed, crashed, lost link) simply stops publishing. Its contributions
since its last access never reach the repository, so the landmarks it was working on keep
their last estimates there and stay "unfinished" for everyone; the other agents, which
only ignore landmarks whose estimate is 0, cover them in the course of their own mission
and the inspection still completes (with some coverage done twice). Its last position
stays in the status hash, and the observer reports it as ``lost`` once its heartbeat is
older than ``lost_after`` seconds.

Redis faults (restart with or without persistence, a black-holed link): the agent goes on
flying its own plan on its own estimates, keeps what it could not publish, and reconciles
when the server answers again -- see :class:`planner.distributed.link.AgentLink`. Its report
says how long the server was away (``redis_outages``). It gives up only when the server is
still away ``reconnect_timeout`` wall seconds after its work is done.

The controller itself is not changed: the runtime only wraps the repository (to queue the
poses before each access, and to absorb faults) and paces the steps.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from planner.cloud.repository import CloudError
from planner.distributed.link import AgentLink
from planner.planners.inspection import DEFAULT_PERCEPTION, InspectionConfig
from planner.planners.inspection.config import warm_started
from planner.perception import make_perception
from planner.plan import build_problem
from planner.scenario import ScenarioError, config_from_dict, load_scenario
from planner.plan import resolve_structure_path
from planner.planners.inspection import DONE, InspectionTeam
from planner.planners.viewpoints.routing import RoutingError
from planner.planners.viewpoints.warmstart import WarmStart, goals_for_problem
from planner.scenario import MODE_NAMES

__all__ = [
    "AgentOptions",
    "AgentReport",
    "load_problem",
    "landmark_fingerprint",
    "mission_scenario",
    "open_mission",
    "run_agent",
    "FINAL_STATES",
]

FINAL_STATES = frozenset({"done", "stopped", "failed"})
"""Agent states after which it publishes nothing more."""


@dataclass
class AgentOptions:
    """How one agent process runs (the controller's parameters come from the scenario)."""

    speedup: float = 1.0
    """Simulated seconds per wall-clock second (1 = real time; ``inf`` = as fast as the
    CPU allows). Each agent has its own, so the accesses are truly asynchronous."""
    start_delay: float = 0.0
    """Wall-clock seconds to wait before the first control step."""
    publish_interval: float = 0.5
    """Simulated seconds between two pose batches (a batch is also flushed before every
    cloud access)."""
    neighbour_interval: float = 0.25
    """Wall-clock seconds between two reads of the other agents' positions (separation)."""
    neighbour_stale_after: float = 5.0
    """Other agents whose heartbeat is older than this (wall s) are not avoided any more."""
    stop_poll_interval: float = 0.5
    """Wall-clock seconds between two checks of the mission's stop flag."""
    t_max: float | None = None
    """Local simulated time limit, s; default the scenario's ``inspection.t_max``."""
    home_timeout: float = 120.0
    """Once it knows the inspection is complete, the agent flies home (when the scenario
    says ``return_home``) for at most this many simulated seconds, then reports ``done``
    anyway (not landed): the mission's outcome no longer depends on it."""
    reconnect_timeout: float = 120.0
    """At the end, wall seconds to keep trying to deliver what is still unpublished (its
    last contributions, poses, final status) while Redis is away; then ``failed``."""

    def validate(self) -> None:
        if not (self.speedup > 0):
            raise CloudError(f"speedup: must be > 0, got {self.speedup}")
        for name in (
            "start_delay",
            "publish_interval",
            "neighbour_interval",
            "stop_poll_interval",
            "home_timeout",
            "neighbour_stale_after",
            "reconnect_timeout",
        ):
            if not (getattr(self, name) >= 0) or not math.isfinite(getattr(self, name)):
                raise CloudError(f"{name}: must be finite and >= 0, got {getattr(self, name)}")


@dataclass
class AgentReport:
    """What one agent process did."""

    agent: int
    state: str
    """Final state: ``done`` (knew the inspection complete and landed), ``stopped``
    (stop flag, signal or local time limit) or ``failed``."""
    t_local: float
    """The agent's simulated time at the end, s."""
    t_done: float | None
    """Local time at which it learned the inspection was complete, s."""
    wall_time_s: float
    """Wall-clock duration of the run (without the start delay), s."""
    accesses: list[dict] = field(default_factory=list)
    """Its cloud accesses (``t``, ``reason``, ``uploaded``, ``remaining``)."""
    steps: int = 0
    landed: bool = False
    """It reached home (or holds where it finished when the scenario does not return home)."""
    link: dict = field(default_factory=dict)
    """Redis faults it rode out: ``outages`` (``start`` epoch s, ``duration_s``,
    ``rolled_back``), ``redis_unavailable_s``, ``offline_accesses``."""
    warm_start_goals: int | None = None
    """Landmarks of its route in the global viewpoint plan (``inspection.warm_start``)."""

    def to_dict(self) -> dict:
        return {
            "agent": self.agent,
            "state": self.state,
            "t_local": self.t_local,
            "t_done": self.t_done,
            "wall_time_s": self.wall_time_s,
            "cloud_accesses": len(self.accesses),
            "warm_start_goals": self.warm_start_goals,
            "steps": self.steps,
            "landed": self.landed,
            "accesses": self.accesses,
            "redis_outages": self.link.get("outages", []),
            "redis_unavailable_s": self.link.get("redis_unavailable_s", 0.0),
            "offline_accesses": self.link.get("offline_accesses", 0),
        }


# ------------------------------------------------------------------------------ mission set-up


def load_problem(scenario_path):
    """The :class:`planner.plan.PlanningProblem` of an inspection scenario file, with the
    parsed ``InspectionConfig`` and perception model: ``(problem, config, model, floor)``."""

    scenario = load_scenario(scenario_path)
    if scenario.planner != "inspection":
        raise ScenarioError(f"planner: agents run the chapter 7 'inspection' planner, got {scenario.planner!r}")
    problem = build_problem(scenario)
    config = config_from_dict(InspectionConfig, scenario.section("inspection"), "inspection")
    model = make_perception(scenario.perception, surface=problem.surface, default_model=DEFAULT_PERCEPTION)
    floor = problem.scenario.safe_floor(problem.structure, config.z_min)  # declared ground + vehicle.min_agl
    return problem, config, model, floor


def landmark_fingerprint(q: np.ndarray, m: np.ndarray, C_star: float) -> str:
    """Short digest of the landmarks ``q, m: (M, 3)`` and C*: every process of a mission
    must have sampled the same ones."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(q, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(m, dtype="<f8").tobytes())
    h.update(repr(float(C_star)).encode())
    return h.hexdigest()[:16]


def mission_scenario(problem) -> dict:
    """The scenario of ``problem`` as JSON, with its structure file made absolute, as stored
    in the mission's meta (``scenario``) so that a viewer can rebuild the scene."""

    out = problem.scenario.to_dict()
    out["structure"] = dict(out["structure"], path=str(resolve_structure_path(problem.scenario).resolve()))
    out["structure"].pop("id", None)
    return out


def open_mission(
    url: str,
    mission: str,
    q: np.ndarray,
    m: np.ndarray,
    C_star: float,
    *,
    n_agents: int,
    dt: float,
    scenario: dict | None = None,
    wait: float = 30.0,
    client=None,
):
    """Open mission ``mission`` on ``url``, creating it (estimates ``C*`` per landmark) if
    nobody did yet. Safe when several processes start at once: the creation is one
    transaction that only writes what is absent. Raises :class:`CloudError` when the
    mission exists with other landmarks. ``scenario`` (JSON-able, see
    :func:`mission_scenario`) is kept in the meta for viewers. A server that does not answer
    is tried again (bounded backoff) for ``wait`` wall seconds, then
    :class:`planner.cloud.redis_repository.RepositoryUnavailable`. Also what an agent calls to
    create the mission again on a server that lost it (``client``: its own)."""
    # deferred: redis is the optional [distributed] extra
    from planner.cloud.redis_repository import (
        Backoff,
        RedisRepository,
        RepositoryUnavailable,
        connect,
        new_generation,
        unavailable_as,
    )

    if not str(url).startswith(("redis://", "rediss://", "unix://")):
        raise CloudError(f"repository: expected a redis:// URL, got {url!r}")
    fp = landmark_fingerprint(q, m, C_star)
    M = len(q)
    prefix = f"inspection:{mission}:"
    client = client or connect(url)
    backoff, deadline = Backoff(), time.monotonic() + wait
    while True:
        try:
            with unavailable_as(f"repository: cannot reach {url}"):
                pipe = client.pipeline(transaction=True)
                pipe.set(prefix + "est", np.full(M, float(C_star), dtype="<f8").tobytes(), nx=True)
                for key, value in (
                    ("n_landmarks", M),
                    ("created", time.time()),
                    ("generation", new_generation()),
                    ("fingerprint", fp),
                    ("C_star", repr(float(C_star))),
                    ("n_agents", n_agents),
                    ("dt", repr(float(dt))),
                    ("scenario", json.dumps(scenario) if scenario is not None else ""),
                ):
                    pipe.hsetnx(prefix + "meta", key, value)
                pipe.execute()
            break
        except RepositoryUnavailable:
            if time.monotonic() >= deadline:
                raise
            time.sleep(backoff.next())
    repo = RedisRepository(url, mission, client=client)
    meta = repo.meta()
    if meta.get("fingerprint") != fp or repo.n_landmarks != M:
        raise CloudError(
            f"mission {mission!r} on {url} holds other landmarks (fingerprint "
            f"{meta.get('fingerprint')}, {repo.n_landmarks} landmarks; this scenario: {fp}, {M})"
        )
    return repo


# ------------------------------------------------------------------------------ runtime


def _others(statuses: dict, agent: int, stale_after: float) -> np.ndarray | None:
    """``(K, 3)`` last published positions of the other agents still in the air: running
    (or about to start) with a heartbeat younger than ``stale_after`` wall seconds. An agent
    whose process ended has landed (home, or where it finished) and a silent one is down;
    neither is kept as an obstacle -- a finished UAV hovering for ever where it stopped
    could otherwise block another one's approach to its last landmarks."""
    now = time.time()
    pts = [
        s["p"]
        for a, s in statuses.items()
        if a != agent
        and s.get("p") is not None
        and s.get("state") in ("running", "waiting")
        and now - float(s.get("wall", 0.0)) <= stale_after
    ]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3) if pts else None


def run_agent(
    problem,
    config,
    model,
    repository,
    agent: int,
    options: AgentOptions | None = None,
    *,
    floor: float | None = None,
    should_stop: Callable[[], bool] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    recreate: Callable[[], None] | None = None,
) -> AgentReport:
    """Run agent ``agent`` (index into the scenario's starts) until it has learned that the
    inspection is complete and is back home, or until it is stopped.

    ``repository``: a :class:`planner.cloud.redis_repository.RedisRepository` (anything with its
    ``access``/``estimates``/``publish_event``/``set_status``/``statuses``/
    ``stop_requested`` methods). ``should_stop()`` is polled every step (signals).
    ``recreate()`` makes the mission again on a server that lost it (default: :func:`open_mission`
    with this problem, on the repository's own client).
    """

    options = options or AgentOptions()
    options.validate()
    N = len(problem.starts)
    if not 0 <= agent < N:
        raise CloudError(f"agent: index {agent} out of range 0..{N - 1} (the scenario has {N} agents)")
    t_max = options.t_max if options.t_max is not None else config.t_max
    dt = config.dt
    # Warm start: every agent plans the global viewpoint plan before its first message, the
    # mission keeps the first one written, and each flies its own route's landmarks of it
    # first; a lost agent's goals stay open in the repository for the others.
    goals = goal_poses = tracks = None
    try:
        warm = (
            goals_for_problem(problem, C_star=config.C_star, follow=config.warm_start_follow)
            if warm_started(config, model, problem.surface)
            else None
        )
    except RoutingError:  # no routes: this agent flies the thesis' own rule
        warm = None
    if warm is not None:
        share = getattr(repository, "share", None)
        if share is not None:
            # The first plan written to the mission is everybody's: each agent plans with
            # wall-clock limits (routing, LPs) under its own load, and two different plans
            # would leave landmarks in nobody's list and others in two.
            warm = WarmStart.from_bytes(share("warm_start", warm.to_bytes()))
        goals, goal_poses = [warm.goals[agent]], (warm.pose_p, warm.pose_n)
        tracks = None if warm.tracks is None else [warm.tracks[agent]]
    buffer: dict[str, list] = {"t": [], "p": [], "n": [], "mode": []}
    team_ref: list = []
    pid = os.getpid()
    if recreate is None:

        def recreate() -> None:
            open_mission(
                repository.url,
                repository.mission,
                problem.q,
                problem.m,
                config.C_star,
                n_agents=N,
                dt=dt,
                scenario=mission_scenario(problem),
                wait=0.0,
                client=repository.client,
            )

    def queue_poses() -> None:
        if not buffer["t"]:
            return
        team = team_ref[0]
        data = dict(buffer, dt=dt, E_hat=float(team.e_hat[0].sum()))
        link.send("poses", {"data": json.dumps(data), "est": team.e_hat[0].astype("<f8").tobytes()})
        for v in buffer.values():
            v.clear()

    link = AgentLink(repository, agent, recreate=recreate, before_access=queue_poses, clock=clock)

    def status(state: str) -> None:
        team = team_ref[0] if team_ref else None
        link.send(
            "status",
            {
                "state": state,
                "pid": pid,
                "wall": time.time(),
                "t": None if team is None else team.t,
                "mode": None if team is None else MODE_NAMES[int(team.mode[0])],
                "p": (problem.starts[agent] if team is None else team.p[0]).tolist(),
                "n": (problem.start_directions[agent] if team is None else team.n[0]).tolist(),
                "speedup": options.speedup,
                "target": None if team is None or team.target[0] < 0 else int(team.target[0]),
                "E_hat": None if team is None else float(team.e_hat[0].sum()),
                "C": None if team is None else float(team.C[0]),
                "n_unfinished": None if team is None else int(team.n_unfinished[0]),
            },
        )

    status("waiting")
    delay = options.start_delay
    while delay > 0:  # in steps of at most 1 s, with a heartbeat: waiting is not lost
        sleep(min(delay, 1.0))
        delay -= min(delay, 1.0)
        status("waiting")
    team = InspectionTeam(
        problem.q,
        problem.m,
        model,
        config,
        problem.scenario.vehicle,
        starts=problem.starts[agent : agent + 1],
        dirs=problem.start_directions[agent : agent + 1],
        surface=problem.surface,
        repository=link,
        agent_ids=[agent],
        floor=floor,
        track_truth=False,
        goals=goals,
        goal_poses=goal_poses,
        tracks=tracks,
    )
    team_ref.append(team)
    status("running")
    wall0 = clock()
    next_pub = options.publish_interval
    next_neighbours = next_stop = last_status = wall0
    others = None
    statuses: dict = {}
    accesses: list[dict] = []
    state = "stopped"
    steps = 0
    try:
        while True:
            if team.mode[0] == DONE or team.t >= team.done_t[0] + options.home_timeout - 1e-9:
                state = "done"
                break
            if team.t >= t_max - 1e-9 or (should_stop is not None and should_stop()):
                break
            now = clock()
            if now >= next_stop:
                if link.call(repository.stop_requested, default=False):
                    break
                next_stop = now + options.stop_poll_interval
            if now >= next_neighbours:  # while Redis is away: the last known, until stale
                statuses = link.call(repository.statuses, default=statuses)
                others = _others(statuses, agent, options.neighbour_stale_after)
                next_neighbours = now + options.neighbour_interval
            buffer["t"].append(team.t)
            buffer["p"].append(team.p[0].tolist())
            buffer["n"].append(team.n[0].tolist())
            buffer["mode"].append(MODE_NAMES[int(team.mode[0])])
            for ev in team.step(others):
                accesses.append({"t": ev.t, "reason": ev.reason, "uploaded": ev.uploaded, "remaining": ev.remaining})
            steps += 1
            if team.t >= next_pub - 1e-9:
                queue_poses()
                status("running")
                next_pub = team.t + options.publish_interval
                last_status = clock()
            elif clock() - last_status >= 1.0:  # heartbeat at slow speed-ups
                status("running")
                last_status = clock()
            if math.isfinite(options.speedup):
                wait = wall0 + team.t / options.speedup - clock()
                if wait > 0:
                    sleep(wait)
    except KeyboardInterrupt:
        state = "stopped"
        raise
    except BaseException:
        state = "failed"
        raise
    finally:
        queue_poses()
        status(state)
        # Deliver what Redis did not get yet (a fault near the end); give up after a while.
        if not link.reconcile(options.reconnect_timeout if state != "failed" else 2.0, sleep=sleep):
            state = "failed"
    t_done = float(team.done_t[0]) if np.isfinite(team.done_t[0]) else None
    return AgentReport(
        agent=agent,
        state=state,
        t_local=team.t,
        t_done=t_done,
        wall_time_s=clock() - wall0,
        accesses=accesses,
        steps=steps,
        landed=bool(team.mode[0] == DONE),
        link=link.report(),
        warm_start_goals=None if goals is None else len(goals[0]),
    )
