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

:func:`goals_from_plan` builds the lists from a :class:`planner.planners.viewpoints.run.ViewpointPlan`
(each reachable landmark goes to the selected viewpoint that perceives it best, landmarks
of one viewpoint best-seen first), :func:`viewpoint_poses` the poses;
:func:`goals_for_problem` plans the viewpoints first and returns both.
"""

from __future__ import annotations

import dataclasses
import io
from typing import NamedTuple

import numpy as np
from planner.perception import make_perception
from planner.planners.viewpoints.config import ViewpointsConfig
from planner.planners.viewpoints.run import plan_viewpoints
from planner.scenario import config_from_dict

__all__ = ["WarmStart", "goals_from_plan", "goals_for_problem", "insert_unplanned", "viewpoint_poses"]


class WarmStart(NamedTuple):
    """What the inspection planner takes from a viewpoint plan."""

    goals: list[np.ndarray]
    """Per agent, ``(K_i,) int`` landmark indices in flight order."""
    pose_p: np.ndarray
    """``(M, 3)`` position of the selected viewpoint that sees each landmark best (NaN: none)."""
    pose_n: np.ndarray
    """``(M, 3)`` its camera axis (NaN: none)."""

    def to_bytes(self) -> bytes:
        """The warm start as one ``.npz`` blob (exact: float64 and int64 arrays)."""
        out = io.BytesIO()
        sizes = np.array([len(g) for g in self.goals], dtype=np.int64)
        flat = np.concatenate(self.goals).astype(np.int64) if self.goals else np.zeros(0, dtype=np.int64)
        np.savez(out, sizes=sizes, goals=flat, pose_p=self.pose_p, pose_n=self.pose_n)
        return out.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> WarmStart:
        """The warm start :meth:`to_bytes` wrote."""
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            goals = np.split(z["goals"], np.cumsum(z["sizes"])[:-1]) if len(z["sizes"]) else []
            return cls([np.asarray(g, dtype=np.int64) for g in goals], z["pose_p"], z["pose_n"])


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


def goals_for_problem(problem, *, C_star: float | None = None, section: dict | None = None) -> WarmStart:
    """Plan the viewpoints of ``problem`` (its scenario's ``viewpoints`` section, or
    ``section``) and return the per-agent goal lists and the landmarks' viewpoint poses."""

    scenario = problem.scenario
    config = config_from_dict(
        ViewpointsConfig, section if section is not None else scenario.section("viewpoints"), "viewpoints"
    )
    if C_star is None:
        C_star = config.C_star or float(scenario.section("inspection").get("C_star", 2.0))
    # The inspection planner brings each target landmark to C* from its one viewpoint: the
    # routes of the per-option hovers are the ones it flies (not those of shared hovers).
    config = dataclasses.replace(config, summed_views=False)
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    vp = plan_viewpoints(problem, config, model, C_star)
    pose_p, pose_n = viewpoint_poses(vp)
    approach = np.asarray(model.optimal_pose(problem.q, problem.m)[0], dtype=np.float64)
    goals = insert_unplanned(goals_from_plan(vp), pose_p, approach, np.asarray(problem.starts, dtype=np.float64))
    return WarmStart(goals, pose_p, pose_n)
