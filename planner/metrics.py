"""One evaluation of every planner's output: camera coverage, clearance, separation, height
above the ground and the flown dynamics.

Every planner's trajectories (and the orbit baseline's) are scored the same way: the
cumulated coverage of landmark j is the time integral of its perception along every UAV's
trajectory, ``c_j = sum_i integral per(p_i(t), n_i(t), q_j, m_j) dt`` — the quantity the
chapter 7 inspection drives to ``C*``. Occlusion is included when the model has it.

The safety figures are measured here too, independently of the planners' own bookkeeping:
:func:`min_clearance` (along every segment, not only at samples), :func:`min_separation`
(interpolated on a common clock), :func:`path_dynamics` (peak speed, acceleration and jerk by
finite differences of the samples) and the height above the declared ground.
:func:`evaluate_plan` gathers them for one result and lists every violated limit;
:func:`apply_evaluation` writes them into the result (``planner.plan.run_plan`` does it for
every planner, ``planner.compare`` flags the violations).
"""

from __future__ import annotations

import math

import numpy as np

from planner.geometry.neighbours import PointIndex
from planner.geometry.surface import LIPSCHITZ_SLACK
from planner.perception import make_perception

__all__ = [
    "sample_weights",
    "cumulated_coverage",
    "min_clearance",
    "min_separation",
    "path_dynamics",
    "evaluate_plan",
    "apply_evaluation",
    "unreachable_mask",
    "CLEARANCE_TOLERANCE",
    "SEPARATION_TOLERANCE",
]

CLEARANCE_TOLERANCE = 0.05
"""Slack (m) below ``vehicle.min_clearance`` / ``min_agl`` before a sample counts as a violation
(the segment distance check is sampled; same slack as the mission validator)."""
SEPARATION_TOLERANCE = 0.05
"""Slack (m) below ``vehicle.min_separation`` before two UAVs count as too close."""
ACCEL_TOLERANCE = 0.05
"""Relative slack above ``vehicle.a_max`` before a finite-difference acceleration counts as
a violation (the difference of two sampled velocities is an estimate)."""


def sample_weights(t: np.ndarray) -> np.ndarray:
    """Time each sample stands for (trapezoidal rule): ``t: (T,)`` -> ``(T,)`` seconds."""
    t = np.asarray(t, dtype=np.float64)
    if len(t) < 2:
        return np.zeros(len(t))
    dt = np.diff(t)
    w = np.zeros(len(t))
    w[:-1] += 0.5 * dt
    w[1:] += 0.5 * dt
    return w


def cumulated_coverage(
    trajectories, q: np.ndarray, m: np.ndarray, model, *, tree: PointIndex | None = None, max_step: float | None = None
) -> np.ndarray:
    """Cumulated coverage ``(M,)`` of landmarks ``q, m: (M, 3)`` over ``trajectories``.

    ``trajectories``: iterable of objects with ``t (T,)``, ``p (T, 3)``, ``n (T, 3)``
    (:class:`planner.scenario.AgentTrajectory`). ``model``: a perception model
    (:mod:`planner.perception`). Samples are first resampled so that no step exceeds
    ``max_step`` seconds (default: no resampling). Landmarks beyond the model's sensing
    radius of a sample are culled (:class:`planner.geometry.neighbours.PointIndex`), so the cost is proportional to the
    landmarks actually in view.
    """
    q = np.asarray(q, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    coverage = np.zeros(len(q))
    if len(q) == 0:
        return coverage
    tree = tree or PointIndex(q)
    radius = float(model.sensing_radius)
    if not np.isfinite(radius):
        radius = float(np.linalg.norm(np.ptp(q, axis=0))) + 1.0
    for traj in trajectories:
        t, p, n = _resample(np.asarray(traj.t), np.asarray(traj.p), np.asarray(traj.n), max_step)
        w = sample_weights(t)
        keep = w > 0
        p, n, w = _merge_repeated_poses(p[keep], n[keep], w[keep])
        neighbours = tree.query_ball_point(p, r=radius)
        for pk, nk, wk, idx in zip(p, n, w, neighbours):
            if len(idx) == 0:
                continue
            idx = np.asarray(idx)
            per = model.value(pk[None], nk[None], q[idx], m[idx])[0]
            coverage[idx] += wk * np.clip(per, 0.0, None)
    return coverage


def _merge_repeated_poses(p: np.ndarray, n: np.ndarray, w: np.ndarray):
    """Runs of equal consecutive samples (a UAV hovering for a photo) as one sample with the
    run's summed weight: ``p, n: (T, 3)``, ``w: (T,)`` -> the same, ``(R, 3)``, ``(R,)``."""
    if len(p) < 2:
        return p, n, w
    starts = np.flatnonzero(np.concatenate([[True], np.any((p[1:] != p[:-1]) | (n[1:] != n[:-1]), axis=1)]))
    if len(starts) == len(p):
        return p, n, w
    return p[starts], n[starts], np.add.reduceat(w, starts)


def _resample(t, p, n, max_step):
    if max_step is None or len(t) < 2:
        return t, p, n
    dt = np.diff(t)
    sub = np.maximum(1, np.ceil(dt / max_step).astype(int))
    if (sub == 1).all():
        return t, p, n
    seg = np.repeat(np.arange(len(dt)), sub)
    frac = (np.arange(len(seg)) - np.repeat(np.cumsum(sub) - sub, sub)) / np.repeat(sub, sub)
    t_new = np.concatenate([t[seg] + frac * dt[seg], t[-1:]])
    p_new = np.concatenate([p[seg] + frac[:, None] * (p[seg + 1] - p[seg]), p[-1:]])
    n_new = n[seg] + frac[:, None] * (n[seg + 1] - n[seg])
    n_new /= np.maximum(np.linalg.norm(n_new, axis=1, keepdims=True), 1e-12)
    n_new = np.concatenate([n_new, n[-1:]])
    return t_new, p_new, n_new


_STRETCH = 16
"""Segments per stretch of :func:`min_clearance`'s culling."""


def min_clearance(p: np.ndarray, surface, step: float = 0.1) -> float | None:
    """Smallest distance (m) from the structure of the polyline through ``p: (T, 3)`` (every
    segment sampled ``step`` apart, conservative), None without a surface or samples."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    if surface is None or len(p) == 0:
        return None
    if len(p) == 1:
        return float(surface.distance(p).min())
    moved = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-12
    a, b = p[:-1][moved], p[1:][moved]
    if len(a) == 0:
        return float(surface.distance(p[:1]).min())
    if len(a) <= 2 * _STRETCH:
        return float(surface.segment_min_distance(a, b, step=step).min())
    # Stretches of _STRETCH segments: the distance is 1-Lipschitz, so a stretch of length L
    # between ends at distances d0, d1 comes no closer than (d0 + d1 - L) / 2, and every value
    # segment_min_distance gives for its segments is at least that. Stretches are evaluated
    # in order of that bound until the next one cannot go below the smallest value found: the
    # same minimum as evaluating every segment, from a fraction of the closest-point queries
    # (a hovering or slow UAV's samples are dense: ~1 query a sample before).
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(b - a, axis=1))])
    ends = np.append(np.arange(0, len(a), _STRETCH), len(a))  # increasing (np.unique would import numpy.ma)
    corners = np.vstack([a, b[-1:]])[ends]
    d_ends = surface.distance(corners)
    bound = 0.5 * (d_ends[:-1] + d_ends[1:] - np.diff(length[ends]))
    # A segment bounded below the ray-check reach may be answered 0 (it may cross a point
    # cloud between its points): such stretches are always evaluated. The slack covers the
    # float32 rounding of the distances, as in SurfaceQuery.segments_keep.
    best = np.inf
    for k in np.argsort(bound, kind="stable"):
        if bound[k] - LIPSCHITZ_SLACK >= max(best, surface.ray_check_below):
            break
        lo, hi = ends[k], ends[k + 1]
        best = min(best, float(surface.segment_min_distance(a[lo:hi], b[lo:hi], step=step).min()))
    return best


def min_separation(trajectories, dt: float = 0.1) -> float | None:
    """Smallest distance (m) between any two UAVs, their trajectories interpolated on a
    common time grid (a UAV that has landed stays at its last sample); None for one UAV."""
    trajectories = [tr for tr in trajectories if len(tr.t)]
    if len(trajectories) < 2:
        return None
    t_end = max(float(tr.t[-1]) for tr in trajectories)
    t_start = min(float(tr.t[0]) for tr in trajectories)
    grid = np.arange(t_start, t_end + dt, dt)
    pos = np.stack(
        [np.column_stack([np.interp(grid, tr.t, np.asarray(tr.p)[:, k]) for k in range(3)]) for tr in trajectories]
    )  # (N, G, 3)
    best = np.inf
    for i in range(len(trajectories) - 1):
        best = min(best, float(np.linalg.norm(pos[i + 1 :] - pos[i], axis=2).min()))
    return best


def path_dynamics(t: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
    """Peak speed (m/s), acceleration (m/s^2) and jerk (m/s^3) of samples ``p: (T, 3)`` at
    times ``t: (T,)``: finite differences (velocity per interval, acceleration between the
    mid-points of consecutive intervals, jerk between consecutive accelerations); repeated
    time stamps are merged. Zeros when there are too few samples."""
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    keep = np.concatenate([[True], np.diff(t) > 1e-9]) if len(t) else np.zeros(0, dtype=bool)
    t, p = t[keep], p[keep]
    if len(t) < 2:
        return 0.0, 0.0, 0.0
    dt = np.diff(t)
    v = np.diff(p, axis=0) / dt[:, None]
    speed = float(np.linalg.norm(v, axis=1).max())
    if len(v) < 2:
        return speed, 0.0, 0.0
    tm = 0.5 * (t[:-1] + t[1:])
    a = np.diff(v, axis=0) / np.diff(tm)[:, None]
    accel = float(np.linalg.norm(a, axis=1).max())
    if len(a) < 2:
        return speed, accel, 0.0
    ta = 0.5 * (tm[:-1] + tm[1:])
    jerk = float(np.linalg.norm(np.diff(a, axis=0) / np.diff(ta)[:, None], axis=1).max())
    return speed, accel, jerk


def evaluate_plan(result, problem, *, model=None, C_star: float | None = None, separation_dt: float = 0.1) -> dict:
    """The same figures for every planner's ``result`` (:class:`planner.scenario.PlanResult`)
    on ``problem`` (:class:`planner.plan.PlanningProblem`), measured here, not taken from
    the planner.

    Camera coverage: the fraction of landmarks whose cumulated coverage under the
    scenario's perception model (camera by default, occlusion included) reaches ``C*``
    (default the scenario's ``inspection.C_star``, else the planner's ``C_star``, else 2).
    The inspection planner integrates exactly that along its own samples
    (``landmark_final_coverage``), which is reused instead of integrating twice.

    Returns ``{"coverage_fraction", "C_star", "agents": [{"min_clearance_m", "min_agl_m",
    "peak_speed_mps", "peak_accel_mps2", "peak_jerk_mps3"}], "min_separation_m",
    "violations": [{"rule", "agent", "value", "limit", "detail"}]}``; rules ``clearance``,
    ``separation``, ``altitude`` (below ground + min_agl), ``speed``, ``acceleration``.
    """
    scenario = problem.scenario
    vehicle = scenario.vehicle
    if C_star is None:
        C_star = float(
            scenario.section("inspection").get("C_star") or scenario.section(result.planner).get("C_star") or 2.0
        )
    final = result.extra.get("landmark_final_coverage")
    if result.planner == "inspection" and final is not None and len(final) == len(problem.q):
        done = (
            np.asarray(final, dtype=np.float64) * float(scenario.section("inspection").get("C_star", C_star))
            >= C_star - 1e-9
        )
    else:
        if model is None:
            model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
        if getattr(model, "name", "") == "footprint6":
            # The chapter 6 footprint is a cost (f <= 0), not a perception rate: there is no
            # coverage to accumulate towards C*, so the planner's own figures stand.
            done = None
        else:
            coverage = cumulated_coverage(result.trajectories, problem.q, problem.m, model, max_step=0.5)
            done = coverage >= C_star
    low = float(np.asarray(problem.structure.bounds[0])[2]) if problem.structure is not None else 0.0
    ground = scenario.ground_z(low)
    agents, violations = [], []

    def flag(rule, agent, value, limit, detail):
        violations.append(
            {"rule": rule, "agent": agent, "value": round(float(value), 3), "limit": float(limit), "detail": detail}
        )

    for i, tr in enumerate(result.trajectories):
        clear = min_clearance(tr.p, problem.surface)
        agl = float(np.min(np.asarray(tr.p)[:, 2]) - ground) if len(tr.p) else None
        speed, accel, jerk = path_dynamics(tr.t, tr.p)
        agents.append(
            {
                "min_clearance_m": clear,
                "min_agl_m": agl,
                "peak_speed_mps": speed,
                "peak_accel_mps2": accel,
                "peak_jerk_mps3": jerk,
            }
        )
        if clear is not None and clear < vehicle.min_clearance - CLEARANCE_TOLERANCE:
            flag("clearance", i, clear, vehicle.min_clearance, f"UAV {i} flies {clear:.2f} m from the structure")
        if agl is not None and agl < vehicle.min_agl - CLEARANCE_TOLERANCE:
            flag("altitude", i, agl, vehicle.min_agl, f"UAV {i} flies {agl:.2f} m above the declared ground")
        if speed > vehicle.v_max * (1 + ACCEL_TOLERANCE):
            flag("speed", i, speed, vehicle.v_max, f"UAV {i} reaches {speed:.2f} m/s")
        if accel > vehicle.a_max * (1 + ACCEL_TOLERANCE):
            flag("acceleration", i, accel, vehicle.a_max, f"UAV {i} accelerates at {accel:.2f} m/s^2")
    sep = min_separation(result.trajectories, dt=separation_dt)
    if sep is not None and sep < vehicle.min_separation - SEPARATION_TOLERANCE:
        flag("separation", None, sep, vehicle.min_separation, f"two UAVs come {sep:.2f} m close")
    coverage_fraction = None if done is None else (float(done.mean()) if len(done) else 0.0)
    return {
        "coverage_fraction": coverage_fraction,
        "C_star": C_star,
        "agents": agents,
        "min_separation_m": sep,
        "violations": violations,
        "_done": done,
    }


def unreachable_mask(result, n_landmarks: int) -> np.ndarray:
    """``(M,)`` bool: the landmarks ``result`` lists as ``unreachable_landmarks`` (no safe
    view of them; they do not keep a plan from counting as complete)."""
    mask = np.zeros(n_landmarks, dtype=bool)
    mask[[k for k in result.extra.get("unreachable_landmarks") or [] if 0 <= k < n_landmarks]] = True
    return mask


def apply_evaluation(result, evaluation: dict) -> None:
    """Write :func:`evaluate_plan` figures into ``result`` (DESIGN.md section 8.1): the camera
    coverage as ``coverage_fraction`` (the planner's own figure kept as
    ``planner_coverage_fraction`` when it differs, the coverage planner's as
    ``voronoi_coverage_fraction``), ``completed`` only if every reachable landmark reached C*
    (the planner's ``unreachable_landmarks`` excepted), per agent ``min_clearance_m``,
    ``min_agl_m``, ``peak_speed_mps``, ``peak_accel_mps2``, ``peak_jerk_mps3``, the measured
    ``min_separation_m`` and ``safety_violations``."""
    done = evaluation["_done"]
    if done is not None:  # None: a cost model (footprint6) -- no camera coverage to report
        own = float(result.coverage_fraction)
        camera = float(evaluation["coverage_fraction"])
        if abs(own - camera) > 1e-9:
            key = "voronoi_coverage_fraction" if result.planner == "coverage" else "planner_coverage_fraction"
            result.extra[key] = own
        result.coverage_fraction = camera
        unreachable = unreachable_mask(result, len(done))
        if result.completed and not bool(np.all(done | unreachable)):
            result.completed = False
            result.extra["completed_by_planner"] = True
    for agent, figures in zip(result.agents, evaluation["agents"]):
        agent.update(figures)
    result.min_separation_m = evaluation["min_separation_m"]
    result.extra["coverage_C_star"] = evaluation["C_star"]
    result.extra["safety_violations"] = evaluation["violations"]


def trajectory_clearance(surface, p: np.ndarray, *, step: float = 0.25) -> float:
    """:func:`min_clearance` of the polyline ``p: (T, 3)``, ``inf`` without a surface."""
    value = min_clearance(p, surface, step)
    return math.inf if value is None else value
