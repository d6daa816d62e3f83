"""Goals for warm-starting the chapter 7 inspection planner from a global viewpoint plan.

The inspection planner's pose mode picks one unfinished landmark as its next target (the
seed leaves the choice free). Warm-started, agent ``i`` takes the first landmark of its own
ordered goal list that it still believes unfinished: the landmarks of its viewpoints, in the
order the global plan flies them, and flies to the pose of the viewpoint that sees it
(rather than the landmark's own best pose): one stop there perceives every landmark of the
viewpoint at once, as the global plan counted on. The cloud scheme is unchanged: when the
list is used up (or an agent is lost, leaving its landmarks unfinished in the repository)
the planner's own rule -- the nearest unfinished landmark, at its own best pose -- takes
over, so the other agents pick up what is left.

Following the plan (``inspection.warm_start_follow``, the default), each agent also gets its
:class:`PlanTrack`: the viewpoint plan's own timed trajectory (its legs are the roadmap's
clear polylines, flown within v_max and a_max, the separation waits included) and, per stop,
the planned hold, the landmarks it sees there, those this stop is the plan's last view of
(``own``: views add up, so the others are finished by a later stop) and whether the cloud
should hear of it when it leaves (``handoff``: a later stop of another UAV finishes one of its
landmarks). The inspection planner flies those legs, holds each stop for its planned time and
keeps perceiving only what the stop was the last view of and its estimates still list
(:mod:`planner.planners.inspection.follow`).

:func:`goals_from_plan` builds the lists from a :class:`planner.planners.viewpoints.run.ViewpointPlan`
(each reachable landmark goes to the selected viewpoint that perceives it best, landmarks
of one viewpoint best-seen first), :func:`viewpoint_poses` the poses;
:func:`goals_for_problem` plans the viewpoints first and returns both.
"""

from __future__ import annotations

import dataclasses
import io
from typing import Any, NamedTuple

import numpy as np
from planner.perception import make_perception
from planner.planners.viewpoints.config import ViewpointsConfig
from planner.planners.viewpoints.run import plan_viewpoints
from planner.planners.viewpoints.schedule import build_trajectory
from planner.scenario import config_from_dict

__all__ = [
    "PlanTrack",
    "WarmStart",
    "goals_from_plan",
    "goals_for_problem",
    "insert_unplanned",
    "plan_tracks",
    "viewpoint_poses",
]


def _split(flat: np.ndarray, sizes: np.ndarray) -> list[np.ndarray]:
    return [np.asarray(g, dtype=np.int64) for g in np.split(flat, np.cumsum(sizes)[:-1])] if len(sizes) else []


def _flat(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    sizes = np.array([len(g) for g in lists], dtype=np.int64)
    flat = np.concatenate(lists).astype(np.int64) if lists else np.zeros(0, dtype=np.int64)
    return flat, sizes


class PlanTrack(NamedTuple):
    """One UAV's schedule of the viewpoint plan, as the inspection planner follows it.

    Stops ``0..S-1``: stop 0 is the take-off at home, stop ``S-1`` the landing; the ones
    between are viewpoints (or a battery turnaround at home, with no landmarks)."""

    t: np.ndarray
    """``(T,)`` plan time of the trajectory samples, s."""
    p: np.ndarray
    """``(T, 3)`` positions."""
    n: np.ndarray
    """``(T, 3)`` camera axes."""
    arrive: np.ndarray
    """``(S,)`` plan time at which the UAV reaches each stop, s."""
    leave: np.ndarray
    """``(S,)`` plan time at which it leaves it (separation wait and dwell done), s."""
    stop_p: np.ndarray
    """``(S, 3)`` where it holds at each stop."""
    stop_n: np.ndarray
    """``(S, 3)`` its camera axis there."""
    landmarks: list[np.ndarray]
    """Per stop, ``(K_s,) int`` the landmarks the plan's views there count for."""
    own: list[np.ndarray]
    """Per stop, ``(O_s,) int`` those of them this stop is the plan's last view of."""
    handoff: np.ndarray
    """``(S,)`` bool: a later stop of another UAV is the last view of one of its landmarks."""
    due: np.ndarray
    """``(M,)`` plan time at which the plan's last view of each landmark ends, any UAV's, s
    (-inf: no stop of the plan counts a view of it). The same in every UAV's track: past its
    own list an agent leaves a landmark to its plan's owner until then."""

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The track as named arrays (``prefix`` + field), for :meth:`WarmStart.to_bytes`."""
        lm, lm_sizes = _flat(self.landmarks)
        own, own_sizes = _flat(self.own)
        fields = {
            "t": self.t,
            "p": self.p,
            "n": self.n,
            "arrive": self.arrive,
            "leave": self.leave,
            "stop_p": self.stop_p,
            "stop_n": self.stop_n,
            "landmarks": lm,
            "landmark_sizes": lm_sizes,
            "own": own,
            "own_sizes": own_sizes,
            "handoff": self.handoff,
            "due": self.due,
        }
        return {prefix + k: np.asarray(v) for k, v in fields.items()}

    @classmethod
    def from_arrays(cls, z, prefix: str) -> PlanTrack:
        """The track :meth:`arrays` wrote (``z``: a mapping of arrays)."""

        def get(k):
            return np.asarray(z[prefix + k])

        return cls(
            get("t"),
            get("p"),
            get("n"),
            get("arrive"),
            get("leave"),
            get("stop_p"),
            get("stop_n"),
            _split(get("landmarks"), get("landmark_sizes")),
            _split(get("own"), get("own_sizes")),
            get("handoff").astype(bool),
            get("due"),
        )


class WarmStart(NamedTuple):
    """What the inspection planner takes from a viewpoint plan."""

    goals: list[np.ndarray]
    """Per agent, ``(K_i,) int`` landmark indices in flight order."""
    pose_p: np.ndarray
    """``(M, 3)`` position of the selected viewpoint that sees each landmark best (NaN: none)."""
    pose_n: np.ndarray
    """``(M, 3)`` its camera axis (NaN: none)."""
    tracks: list[PlanTrack] | None = None
    """Per agent, the plan's schedule to follow (None: the goal lists alone)."""

    def to_bytes(self) -> bytes:
        """The warm start as one ``.npz`` blob (exact: float64 and int64 arrays)."""
        out = io.BytesIO()
        flat, sizes = _flat(self.goals)
        arrays: dict[str, Any] = {
            "sizes": sizes,
            "goals": flat,
            "pose_p": self.pose_p,
            "pose_n": self.pose_n,
            "n_tracks": np.array(-1 if self.tracks is None else len(self.tracks), dtype=np.int64),
        }
        for i, track in enumerate(self.tracks or []):
            arrays.update(track.arrays(f"track{i}_"))
        np.savez(out, **arrays)
        return out.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> WarmStart:
        """The warm start :meth:`to_bytes` wrote."""
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            n_tracks = int(z["n_tracks"]) if "n_tracks" in z.files else -1
            tracks = None if n_tracks < 0 else [PlanTrack.from_arrays(z, f"track{i}_") for i in range(n_tracks)]
            return cls(_split(z["goals"], z["sizes"]), z["pose_p"], z["pose_n"], tracks)


def _best_selected_pose(vp) -> tuple[np.ndarray, np.ndarray]:
    """``(M,) int`` the selected pose (index into ``vp.chosen``) that perceives each landmark
    best (-1: none, or the landmark is unreachable) and ``(M,)`` that perception."""
    per = vp.candidates.per[vp.chosen].tocsc()  # (S, M) over the selected poses
    M = per.shape[1]
    best_pose = np.full(M, -1)
    best_value = np.zeros(M)
    dense = per.toarray() if per.shape[0] * M <= 20_000_000 else None
    if dense is not None:
        seen = dense.max(axis=0) > 0
        best_pose[seen] = np.argmax(dense[:, seen], axis=0)
        best_value[seen] = dense[best_pose[seen], np.flatnonzero(seen)]
    else:
        for j in range(M):
            col = per[:, j]
            if col.nnz:
                k = int(np.argmax(col.data))
                best_pose[j], best_value[j] = col.indices[k], col.data[k]
    best_pose[~vp.reachable] = -1  # left to the planner's own rule
    return best_pose, best_value


def viewpoint_poses(vp) -> tuple[np.ndarray, np.ndarray]:
    """``(M, 3)`` positions and ``(M, 3)`` camera axes of the selected viewpoint that sees
    each landmark best (NaN rows: none)."""
    best_pose, _ = _best_selected_pose(vp)
    M = len(best_pose)
    pose_p, pose_n = np.full((M, 3), np.nan), np.full((M, 3), np.nan)
    has = best_pose >= 0
    chosen = np.asarray(vp.chosen)[best_pose[has]]
    pose_p[has], pose_n[has] = vp.candidates.p[chosen], vp.candidates.n[chosen]
    return pose_p, pose_n


def goals_from_plan(vp) -> list[np.ndarray]:
    """Per agent, ``(K_i,) int`` landmark indices in flight order (see the module docstring)."""
    N = len(vp.routing.routes)
    best_pose, best_value = _best_selected_pose(vp)
    goals = []
    for route in vp.routing.routes:
        order = []
        for stop in route:
            pose = stop - N  # stops N.. are the selected poses
            mine = np.flatnonzero(best_pose == pose)
            order.append(mine[np.argsort(-best_value[mine], kind="stable")])
        goals.append(np.concatenate(order).astype(np.int64) if order else np.zeros(0, dtype=np.int64))
    return goals


def insert_unplanned(
    goals: list[np.ndarray], pose_p: np.ndarray, approach: np.ndarray, starts: np.ndarray
) -> list[np.ndarray]:
    """Per agent, ``goals[i]`` with every landmark that has no viewpoint of the plan
    (``pose_p: (M, 3)`` NaN rows) inserted where its ``approach: (M, 3)`` point (the
    landmark's own best pose) adds the least straight-line detour to any agent's flight
    ``starts[i]: (N, 3)`` -> its goals' viewpoints -> home (the start). The plan's cover
    left them out (no candidate at the standoff sees them), but the inspection planner's
    own pose search often finds a view; flown on the way they cost a short stop, left to
    the end the whole team chases them (statue: 10-40 s after the last list). Landmarks no
    safe pose sees are skipped when their turn comes (their pose search fails)."""
    unplanned = np.flatnonzero(~np.isfinite(pose_p[:, 0]))
    if not len(unplanned) or not len(goals):
        return goals
    x = approach[unplanned]  # (U, 3)
    best = np.full(len(unplanned), np.inf)
    where = np.zeros((len(unplanned), 3))  # (agent, segment, position along it)
    for i, g in enumerate(goals):
        pts = np.vstack([starts[i][None], pose_p[g], starts[i][None]])  # (K + 2, 3)
        a, b = pts[:-1], pts[1:]  # segment k runs from point k to point k + 1
        ab = np.linalg.norm(b - a, axis=1)
        detour = (
            np.linalg.norm(x[:, None] - a[None], axis=2) + np.linalg.norm(x[:, None] - b[None], axis=2) - ab[None]
        )  # (U, K + 1)
        k = np.argmin(detour, axis=1)
        d = detour[np.arange(len(x)), k]
        better = d < best
        along = np.einsum("uj,uj->u", x - a[k], b[k] - a[k]) / np.maximum(ab[k] ** 2, 1e-12)
        best[better] = d[better]
        where[better] = np.column_stack([np.full(len(x), i), k, along])[better]
    out = []
    for i, g in enumerate(goals):
        mine = np.flatnonzero(where[:, 0] == i)
        # Segment k ends at goal k: an insert there comes before goal k (after goal k - 1).
        keys = np.concatenate(
            [np.arange(len(g), dtype=np.float64), where[mine, 1] - 1 + 0.5 + 0.49 * np.clip(where[mine, 2], 0, 1)]
        )
        items = np.concatenate([g, unplanned[mine]]).astype(np.int64)
        out.append(items[np.argsort(keys, kind="stable")])
    return out


def plan_tracks(vp, *, v_max: float, a_max: float, dt: float) -> list[PlanTrack]:
    """Per UAV, the :class:`PlanTrack` of the viewpoint plan ``vp`` (its deconflicted schedules,
    flown as :func:`planner.planners.viewpoints.schedule.build_trajectory` flies them with the
    vehicle's ``v_max``, ``a_max`` and the plan's sample step ``dt``)."""
    N = len(vp.schedules)
    graph = vp.graph
    lowest = min(level for level, _ in vp.levels)
    per = vp.candidates.per[vp.chosen].tocsr()  # (S, M) over the selected poses
    built = [build_trajectory(stops, graph, v_max=v_max, a_max=a_max, dt=dt) for stops in vp.schedules]
    seen: list[list[np.ndarray]] = []
    leave: list[np.ndarray] = []
    for stops, (_, starts) in zip(vp.schedules, built):
        lists = []
        for stop in stops:
            if stop.kind != "view" or stop.point < N:
                lists.append(np.zeros(0, dtype=np.int64))
                continue
            row = per[stop.point - N]
            lists.append(np.sort(row.indices[row.data >= lowest]).astype(np.int64))
        seen.append(lists)
        leave.append(np.array([s0 + stop.wait + stop.dwell for s0, stop in zip(starts, stops)]))
    # The last view of each landmark (latest leave over every UAV's stops): its owner.
    M = per.shape[1]
    last_t = np.full(M, -np.inf)
    owner = np.full((M, 2), -1, dtype=np.int64)  # (UAV, stop)
    for i in range(N):
        for k, lm in enumerate(seen[i]):
            later = lm[leave[i][k] >= last_t[lm]]
            last_t[later] = leave[i][k]
            owner[later] = (i, k)
    due = np.where(np.isfinite(last_t), last_t, -np.inf)
    tracks = []
    for i, (traj, starts) in enumerate(built):
        own = [lm[(owner[lm, 0] == i) & (owner[lm, 1] == k)] for k, lm in enumerate(seen[i])]
        handoff = np.array([bool(np.any(owner[lm, 0] != i)) for lm in seen[i]], dtype=bool)
        stop_p = np.array([graph.position(stop.point) for stop in vp.schedules[i]])
        stop_n = np.array([graph.dirs[stop.point] for stop in vp.schedules[i]])
        tracks.append(
            PlanTrack(
                np.asarray(traj.t, dtype=np.float64),
                np.asarray(traj.p, dtype=np.float64),
                np.asarray(traj.n, dtype=np.float64),
                np.asarray(starts, dtype=np.float64),
                leave[i],
                stop_p,
                stop_n,
                seen[i],
                own,
                handoff,
                due,
            )
        )
    return tracks


def goals_for_problem(
    problem, *, C_star: float | None = None, section: dict | None = None, follow: bool = False
) -> WarmStart:
    """Plan the viewpoints of ``problem`` (its scenario's ``viewpoints`` section, or
    ``section``) and return the per-agent goal lists and the landmarks' viewpoint poses;
    ``follow``: also the plan's tracks (:class:`PlanTrack`), of the plan the viewpoint planner
    itself flies."""

    scenario = problem.scenario
    config = config_from_dict(
        ViewpointsConfig, section if section is not None else scenario.section("viewpoints"), "viewpoints"
    )
    if C_star is None:
        C_star = config.C_star or float(scenario.section("inspection").get("C_star", 2.0))
    if not follow:
        # Held until done, each target landmark is brought to C* from its one viewpoint: the
        # routes of the per-option hovers are the ones flown (not those of shared hovers).
        config = dataclasses.replace(config, summed_views=False)
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    vp = plan_viewpoints(problem, config, model, C_star)
    pose_p, pose_n = viewpoint_poses(vp)
    approach = np.asarray(model.optimal_pose(problem.q, problem.m)[0], dtype=np.float64)
    goals = insert_unplanned(goals_from_plan(vp), pose_p, approach, np.asarray(problem.starts, dtype=np.float64))
    tracks = None
    if follow:
        vehicle = scenario.vehicle
        tracks = plan_tracks(vp, v_max=vehicle.v_max, a_max=vehicle.a_max, dt=config.sample_dt_s)
    return WarmStart(goals, pose_p, pose_n, tracks)
