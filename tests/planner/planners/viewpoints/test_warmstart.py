"""Warm start: the inspection planner takes the viewpoint plan's order as its pose goals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.plan import planner_module
from planner.planners.inspection import InspectionConfig, InspectionTeam
from planner.planners.inspection.config import GRADIENT, POSE, TRANSIT
from planner.planners.viewpoints.warmstart import WarmStart, goals_for_problem, goals_from_plan, insert_unplanned
from planner.scenario import config_from_dict
from planner.planners.viewpoints import plan_viewpoints
from planner.planners.viewpoints.config import ViewpointsConfig
from planner.perception import make_perception

from .conftest import make_problem, random_blocks


def test_goals_follow_the_routes_and_cover_the_reachable_landmarks(tmp_path):
    problem = make_problem(tmp_path, random_blocks(2), agents=3, landmarks=150)
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    vp = plan_viewpoints(problem, ViewpointsConfig(routing_time_s=120.0, routing_iterations=300), model, 1.0)
    goals = goals_from_plan(vp)
    assert len(goals) == 3
    flat = np.concatenate(goals)
    assert len(np.unique(flat)) == len(flat)  # each landmark one agent's goal
    assert set(flat.tolist()) == set(np.flatnonzero(vp.reachable).tolist())


def _flight_length(start: np.ndarray, points: np.ndarray) -> float:
    way = np.vstack([start[None], points, start[None]])
    return float(np.linalg.norm(np.diff(way, axis=0), axis=1).sum())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_landmarks_without_a_viewpoint_go_where_they_lengthen_a_flight_least(seed):
    """Each landmark the plan has no viewpoint of lands in exactly one list, the plan's order
    kept, at the place of least added length over every agent and every place (brute force
    on the straight-line flights start -> poses -> home, one landmark at a time)."""
    rng = np.random.default_rng(seed)
    M, N = 40, 3
    pose_p = rng.uniform(-20, 20, (M, 3))
    unplanned = rng.choice(M, 6, replace=False)
    approach = pose_p + rng.normal(0, 3, (M, 3))
    pose_p[unplanned] = np.nan
    planned = rng.permutation(np.setdiff1d(np.arange(M), unplanned))
    goals = np.array_split(planned, N)
    starts = rng.uniform(-25, 25, (N, 3))
    out = insert_unplanned(goals, pose_p, approach, starts)
    flat = np.concatenate(out)
    assert sorted(flat.tolist()) == list(range(M))  # every landmark once
    for i in range(N):
        kept = out[i][np.isin(out[i], goals[i])]
        assert np.array_equal(kept, goals[i])  # the plan's order
    for j in unplanned:
        owner = next(i for i in range(N) if j in out[i])
        best = np.inf
        for i in range(N):
            poses = pose_p[goals[i]]
            for k in range(len(poses) + 1):
                way = np.vstack([poses[:k], approach[j][None], poses[k:]])
                best = min(best, _flight_length(starts[i], way) - _flight_length(starts[i], poses))
        mine = out[owner][np.isin(out[owner], np.append(goals[owner], j))]  # j alone among the plan's
        pts = np.where(np.isfinite(pose_p[mine][:, :1]), pose_p[mine], approach[mine])
        added = _flight_length(starts[owner], pts) - _flight_length(starts[owner], pose_p[goals[owner]])
        assert added == pytest.approx(best, abs=1e-9)


def test_warm_started_inspection_completes_within_1_3_of_the_viewpoint_plan(tmp_path):
    """Issue 17's target on random blocks (routing bounded by iterations: deterministic).
    Without the sync before each target past the list, the landmarks of no viewpoint
    inserted into the lists and the resync while flying: 108.5 s against 1.3 x 79.6 s."""
    problem = make_problem(tmp_path, random_blocks(2), agents=3, landmarks=150)
    spans = {}
    for name, warm in (("inspection", True), ("viewpoints", None)):
        sections = dict(problem.scenario.sections)
        if warm is not None:
            sections["inspection"] = {**sections["inspection"], "warm_start": warm}
        sub = dataclasses.replace(
            problem, scenario=dataclasses.replace(problem.scenario, planner=name, sections=sections)
        )
        result = planner_module(name).plan(sub)
        assert result.completed, name
        spans[name] = max(a["flight_time_s"] for a in result.agents)
    assert spans["inspection"] <= 1.3 * spans["viewpoints"]


def test_warm_started_agents_fly_the_plans_viewpoints_from_the_start(tmp_path):
    """Each landmark's warm-start pose is a selected viewpoint that perceives it (checked with
    the perception model itself); the agents take their plan's first goal at once and fly to
    that viewpoint's pose, not to the landmark's own best pose as unwarmed agents do."""
    problem = make_problem(tmp_path, random_blocks(3), agents=3, landmarks=150, planner="inspection")
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    warm = goals_for_problem(problem, C_star=1.0, section={"routing_time_s": 60.0, "routing_iterations": 300})
    has = np.isfinite(warm.pose_p[:, 0])
    assert has.sum() >= 0.9 * len(has)
    seen = np.diag(model.value(warm.pose_p[has], warm.pose_n[has], problem.q[has], problem.m[has]))
    assert np.all(seen > 0)
    config = config_from_dict(InspectionConfig, {"C_star": 1.0, "warm_start": True}, "inspection")

    def team(**warm_start):
        return InspectionTeam(
            problem.q, problem.m, model, config, problem.scenario.vehicle, starts=problem.starts,
            dirs=problem.start_directions, surface=problem.surface, **warm_start,
        )  # fmt: skip

    warmed = team(goals=warm.goals, goal_poses=(warm.pose_p, warm.pose_n))
    warmed.step()
    for i, goals in enumerate(warm.goals):
        first = int(goals[0])
        assert warmed.mode[i] in (POSE, TRANSIT) and warmed.target[i] == first
        assert np.allclose(warmed.goal_p[i], warm.pose_p[first]) and np.allclose(warmed.goal_n[i], warm.pose_n[first])
    unwarmed = team()
    unwarmed.step()  # the thesis' rule: the nearest open landmark, at its own best pose
    firsts = [int(g[0]) for g in warm.goals]
    assert unwarmed.target.tolist() != firsts
    posed = np.flatnonzero(unwarmed.mode != GRADIENT)
    assert np.allclose(unwarmed.goal_p[posed], unwarmed.p_star[unwarmed.target[posed]])


def test_past_its_list_an_agent_asks_the_cloud_before_each_target(tmp_path):
    """Lists cut to three landmarks each, so most of the mission is the end game: every
    target an agent takes past its list comes after an access made since its previous
    choice, and was open in the repository when the step of that access began (the choice
    comes the step after the access: an upload later in the access's own step, by an agent
    served after it, is the one staleness the protocol allows); the team still completes."""
    problem = make_problem(tmp_path, random_blocks(3), agents=3, landmarks=150, planner="inspection")
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    warm = goals_for_problem(problem, C_star=1.0, section={"routing_time_s": 60.0, "routing_iterations": 300})
    config = config_from_dict(InspectionConfig, {"C_star": 1.0, "warm_start": True}, "inspection")
    team = InspectionTeam(
        problem.q, problem.m, model, config, problem.scenario.vehicle, starts=problem.starts,
        dirs=problem.start_directions, surface=problem.surface,
        goals=[g[:3] for g in warm.goals], goal_poses=(warm.pose_p, warm.pose_n),
    )  # fmt: skip
    last_choice = np.full(team.N, -np.inf)
    choices = 0
    open_at = {}  # step start time -> repository's open landmarks then
    while not team.all_landed and team.t < 600:
        before = team.target.copy()
        open_at[round(team.t, 6)] = team.repository.estimates() > 0
        team.step()
        for i in np.flatnonzero((team.target != before) & (team.target >= 0)):
            if team._goal_next[i] < 3:  # still on its list
                continue
            accessed = [t for t in team.access_times[i] if t > last_choice[i]]
            assert accessed, f"agent {i} chose landmark {team.target[i]} at t={team.t:.1f} without asking"
            asked_in = round(accessed[-1] - config.dt, 6)  # the step that ended with the access
            assert open_at[asked_in][team.target[i]], f"landmark {team.target[i]} was finished already"
            last_choice[i] = team.t
            choices += 1
    assert choices >= 3
    assert team.all_landed and not team.gave_up.any()


def test_a_warm_start_survives_its_bytes_exactly():
    rng = np.random.default_rng(3)
    pose_p, pose_n = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    pose_p[2] = np.nan
    warm = WarmStart([np.array([4, 0, 6]), np.zeros(0, dtype=np.int64), np.array([1, 3, 5])], pose_p, pose_n)
    back = WarmStart.from_bytes(warm.to_bytes())
    assert [g.tolist() for g in back.goals] == [[4, 0, 6], [], [1, 3, 5]]
    assert all(g.dtype == np.int64 for g in back.goals)
    np.testing.assert_array_equal(back.pose_p, pose_p)  # NaN rows included
    np.testing.assert_array_equal(back.pose_n, pose_n)


# ---------------------------------------------------------------------- following the plan


def _followed(tmp_path, blocks=3, c_star=1.0):
    """A problem, its warm start with tracks (plan at C* = 1) and a team following them at
    ``c_star``."""
    problem = make_problem(tmp_path, random_blocks(blocks), agents=3, landmarks=150, planner="inspection")
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    warm = goals_for_problem(
        problem, C_star=1.0, section={"routing_time_s": 60.0, "routing_iterations": 300}, follow=True
    )
    config = config_from_dict(InspectionConfig, {"C_star": c_star, "warm_start": True}, "inspection")

    def team():
        return InspectionTeam(
            problem.q, problem.m, model, config, problem.scenario.vehicle, starts=problem.starts,
            dirs=problem.start_directions, surface=problem.surface,
            goals=warm.goals, goal_poses=(warm.pose_p, warm.pose_n), tracks=warm.tracks,
        )  # fmt: skip

    return problem, warm, team


def test_each_landmark_a_track_sees_is_owned_by_its_last_view(tmp_path):
    """Brute force over every UAV's stops: a landmark seen at some stop is in the ``own`` list
    of exactly one, the stop that leaves last among those seeing it; ``handoff`` marks the
    stops with a landmark owned by another UAV; a track holds still at each stop's pose from
    its arrival to its departure, and takes off from and lands at the UAV's start."""
    problem, warm, _ = _followed(tmp_path)
    tracks = warm.tracks
    assert tracks is not None and len(tracks) == 3
    views = {}  # landmark -> [(leave, uav, stop)]
    for i, tr in enumerate(tracks):
        assert len(tr.landmarks) == len(tr.own) == len(tr.arrive) == len(tr.leave) == len(tr.handoff)
        assert np.allclose(tr.stop_p[0], problem.starts[i]) and np.allclose(tr.stop_p[-1], problem.starts[i])
        for k, lm in enumerate(tr.landmarks):
            assert set(tr.own[k].tolist()) <= set(lm.tolist())
            for j in lm.tolist():
                views.setdefault(j, []).append((tr.leave[k], i, k))
            inside = (tr.t >= tr.arrive[k] + 1e-9) & (tr.t <= tr.leave[k] - 1e-9)
            assert np.allclose(tr.p[inside], tr.stop_p[k], atol=1e-6)
    assert len(views) >= 0.9 * len(problem.q)
    owners = {}
    for i, tr in enumerate(tracks):
        for k, own in enumerate(tr.own):
            for j in own.tolist():
                assert j not in owners, f"landmark {j} owned twice"
                owners[j] = (i, k)
    for j, seen in views.items():
        latest = max(leave for leave, _, _ in seen)
        i, k = owners[j]
        assert tracks[i].leave[k] == latest
    for i, tr in enumerate(tracks):
        for k, lm in enumerate(tr.landmarks):
            assert bool(tr.handoff[k]) == any(owners[j][0] != i for j in lm.tolist())


def test_following_agents_fly_the_plans_first_leg_to_its_first_stop(tmp_path):
    """Each agent tracks its plan's timed trajectory from the start (within 1.5 m on the way:
    the plan's legs change acceleration at once, the team's jerk limit lags them by ~1 m while
    speeding up) and is at its first viewpoint when the plan arrives there."""
    _, warm, make = _followed(tmp_path)
    team = make()
    worst = np.zeros(team.N)
    arrived = np.full(team.N, np.nan)
    while team.t < max(tr.arrive[1] for tr in warm.tracks) + 1.0:
        team.step()
        for i, tr in enumerate(warm.tracks):
            if team.t <= tr.arrive[1] and team.follow_k[i] == 1:
                ref, _ = team._reference(i, team.t)
                worst[i] = max(worst[i], float(np.linalg.norm(team.p[i] - ref)))
            if np.isnan(arrived[i]) and team.t >= tr.arrive[1]:
                arrived[i] = float(np.linalg.norm(team.p[i] - tr.stop_p[1]))
    assert np.all(worst < 1.5), worst
    assert np.all(arrived < 0.5), arrived


def _first_stop(team, warm, i: int, stop: int) -> float:
    """Steps ``team`` until agent ``i`` holds stop ``stop`` of its track; returns the time."""
    while not (team.follow_phase[i] == 2 and team.follow_k[i] == stop):
        assert team.t < warm.tracks[i].arrive[stop] + 30.0, "the agent never reached the stop"
        team.step()
    return team.t


def test_a_following_agent_leaves_a_stop_at_once_when_the_cloud_has_its_landmarks_done(tmp_path):
    """Another team finishes agent 0's first stop's landmarks in the repository; told at one
    access on the way, the agent leaves that stop in the step after it arrives, where it
    otherwise holds for the planned time."""
    _, warm, make = _followed(tmp_path)
    track = warm.tracks[0]
    lm = track.landmarks[1]
    assert len(lm)
    hold = track.leave[1] - track.arrive[1]
    assert hold > 0.5

    plain = make()
    arrived = _first_stop(plain, warm, 0, 1)
    while plain.follow_k[0] == 1:
        plain.step()
    assert plain.t - arrived >= hold - 1e-6

    team = make()
    done = np.zeros(team.M)
    done[lm] = 2.0 * team.config.C_star
    team.repository.access(99, done, 0.0)  # the other team's upload
    team.step()
    team.sync_request[0] = True  # agent 0 accesses the cloud at the end of this step
    team.step()
    assert np.all(team.e_hat[0, lm] <= 0)
    arrived = _first_stop(team, warm, 0, 1)
    team.step()
    assert team.follow_k[0] == 2 and team.follow_phase[0] == 1  # on its way to the next stop
    assert team.t - arrived <= team.config.dt + 1e-9


def test_a_following_agent_keeps_perceiving_what_its_stop_was_the_last_view_of(tmp_path):
    """At three times the plan's C*, the planned hold leaves the stop's own landmarks open:
    the agent accesses the cloud at the end of the hold, then perceives one of them past the
    planned time, at most the hold again (2 s at least), and flies on; the team completes."""
    _, warm, make = _followed(tmp_path, c_star=3.0)
    team = make()
    i = 0
    track = warm.tracks[i]
    stop = next(k for k in range(1, len(track.arrive) - 1) if len(track.own[k]))
    hold = track.leave[stop] - track.arrive[stop]
    arrived = _first_stop(team, warm, i, stop)
    accesses = len(team.access_times[i])
    extended = False
    while team.follow_k[i] == stop and team.follow_phase[i] == 2:
        team.step()
        if team.t - arrived > hold + 2 * team.config.dt and team.follow_k[i] == stop:
            extended = True
            assert team.target[i] in track.own[stop].tolist()
            assert team.e_hat[i, team.target[i]] > 0
    left = team.t
    assert extended
    assert any(arrived + hold - 1e-6 <= t <= left for t in team.access_times[i][accesses:])
    assert left - arrived <= hold + max(2.0, hold) + 4 * team.config.dt
    while not team.all_landed and team.t < 900:
        team.step()
    assert team.all_landed and team.finished().all()


def test_a_warm_start_with_tracks_survives_its_bytes_exactly(tmp_path):
    _, warm, _ = _followed(tmp_path)
    back = WarmStart.from_bytes(warm.to_bytes())
    assert back.tracks is not None and len(back.tracks) == len(warm.tracks)
    for a, b in zip(warm.tracks, back.tracks):
        for field in ("t", "p", "n", "arrive", "leave", "stop_p", "stop_n", "handoff"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        for field in ("landmarks", "own"):
            assert [x.tolist() for x in getattr(a, field)] == [x.tolist() for x in getattr(b, field)]
    assert WarmStart.from_bytes(WarmStart(warm.goals, warm.pose_p, warm.pose_n).to_bytes()).tracks is None


def test_a_uav_lost_at_take_off_leaves_its_landmarks_to_the_others_once_they_are_due(tmp_path):
    """UAVs 1 and 2 of a three-UAV plan fly without UAV 0 (lost at take-off): past their lists
    they take none of the landmarks UAV 0's schedule was the last view of before the plan's
    time for it (plus the grace), then take them and complete the inspection."""
    from planner.planners.inspection.follow import FOLLOW_DUE_GRACE_S

    problem, warm, _ = _followed(tmp_path)
    model = make_perception(problem.scenario.perception, surface=problem.surface, default_model="camera")
    config = config_from_dict(InspectionConfig, {"C_star": 1.0, "warm_start": True}, "inspection")
    team = InspectionTeam(
        problem.q, problem.m, model, config, problem.scenario.vehicle, starts=problem.starts[1:],
        dirs=problem.start_directions[1:], surface=problem.surface,
        goals=warm.goals[1:], goal_poses=(warm.pose_p, warm.pose_n), tracks=warm.tracks[1:],
    )  # fmt: skip
    lost = np.unique(np.concatenate(warm.tracks[0].own))
    due = warm.tracks[1].due
    assert len(lost) and np.all(np.isfinite(due[lost]))
    taken = set()
    while not team.all_landed and team.t < 900:
        before = team.target.copy()
        team.step()
        for i in np.flatnonzero((team.target != before) & (team.target >= 0)):
            j = int(team.target[i])
            if j in lost:
                assert team.t >= due[j] + FOLLOW_DUE_GRACE_S - 1e-9, f"landmark {j} taken at {team.t:.1f} s"
                taken.add(j)
    assert taken
    assert team.all_landed
    assert team.finished()[lost].mean() >= 0.95
    assert (team.finished() | team.no_safe_pose()).all()


def test_a_followed_plan_keeps_every_limit_on_every_sample(tmp_path):
    """The whole warm-started mission, following the plan: every step keeps the clearance, the
    separation, v_max, a_max (the displacement keepers' tolerance), the turn rate and the
    gimbal band."""
    problem, _, make = _followed(tmp_path)
    team = make()
    veh, dt = problem.scenario.vehicle, team.config.dt
    lo, hi = np.sin(np.radians([veh.gimbal_pitch_min_deg, veh.gimbal_pitch_max_deg]))
    ps, ns = [team.p.copy()], [team.n.copy()]
    while not team.all_landed and team.t < 900:
        team.step()
        ps.append(team.p.copy())
        ns.append(team.n.copy())
    assert team.all_landed
    p, n = np.array(ps), np.array(ns)  # (T, N, 3)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=2) / dt
    assert speed.max() <= veh.v_max * (1 + 1e-6)
    accel = np.linalg.norm(np.diff(p, n=2, axis=0), axis=2) / dt**2
    assert accel.max() <= veh.a_max * 1.05
    turn = np.arccos(np.clip(np.einsum("tik,tik->ti", n[1:], n[:-1]), -1, 1)) / dt
    assert turn.max() <= veh.omega_max * (1 + 1e-6)
    assert n[..., 2].min() >= lo - 1e-9 and n[..., 2].max() <= hi + 1e-9
    d, _, _ = problem.surface.closest(p.reshape(-1, 3))
    assert d.min() >= veh.min_clearance - 1e-6
    gaps = [np.linalg.norm(p[:, a] - p[:, b], axis=1).min() for a in range(team.N) for b in range(a)]
    assert min(gaps) >= veh.min_separation - 1e-6


def test_past_its_list_an_agent_leaves_to_the_others_only_what_their_schedules_have_yet_to_do(tmp_path):
    """At the start every landmark is open: what another UAV's stops are the plan's last view
    of is left to it (until the plan's time for it, plus the grace); what the agent's own
    stops are, and what no stop sees, stays the agent's to take."""
    from planner.planners.inspection.follow import FOLLOW_DUE_GRACE_S

    _, warm, make = _followed(tmp_path)
    team = make()
    everything = np.ones(team.M, dtype=bool)
    owner = np.full(team.M, -1)
    for i, tr in enumerate(warm.tracks):
        for own in tr.own:
            owner[own] = i
    for i in range(team.N):
        left = team._left_to_plan(i, everything)
        assert np.array_equal(left, (owner == i) | (owner < 0))
    team.t = float(warm.tracks[0].due.max()) + FOLLOW_DUE_GRACE_S + 1.0  # every schedule overdue
    assert team._left_to_plan(1, everything).all()
