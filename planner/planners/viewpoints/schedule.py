"""From routes to timed trajectories, deconflicted for separation.

Each UAV's sorties become a list of stops (home, viewpoints, home, ...). A leg between two
stops follows the clear polyline of :class:`planner.planners.viewpoints.routing.TravelGraph`
from rest to rest within ``v_max`` and ``a_max``, its corners rounded by at most 2 cm
(:func:`planner.planners.timed_path.timed_polyline`), the camera's heading and
pitch turned at constant rates from one stop's view to the next (the pitch stays inside the
gimbal band; the leg lasts at least as long as that turn). At a viewpoint the UAV hovers for the dwell with its camera contributing (mode
``pose``); between sorties it waits at home (mode ``hold``).

Separation (:func:`deconflict`): prioritised waits. The longest mission flies as planned;
every other UAV in turn, checked against the ones already fixed on a common clock, waits
longer at the stop it last left (a hover at a safe pose or at home) wherever it would come
closer than ``min_separation``. Waiting only shifts a UAV's remaining schedule, so every
other rule (clearance, gimbal) still holds; a sortie is checked against the battery after
the waits (:mod:`.run`). :func:`orient_routes` flies some routes the other way round where
that shortens the waits.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.planners.timed_path import timed_polyline
from planner.planners.viewpoints.routing import RoutingResult
from planner.scenario import MODE_NAMES, AgentTrajectory

__all__ = ["Stop", "build_trajectory", "deconflict", "orient_routes", "reversed_route", "stops_from_sorties"]

_POSE, _TRANSIT, _HOLD, _DONE = (MODE_NAMES.index(k) for k in ("pose", "transit", "hold", "done"))


@dataclass
class Stop:
    """One stop of a UAV's schedule."""

    point: int
    """Index into the travel graph's points."""
    dwell: float
    """Planned hover, s (photos at a viewpoint, turnaround at home)."""
    kind: str
    """"home", "view" or "turnaround"."""
    wait: float = 0.0
    """Extra hover added by the deconfliction, s."""


def stops_from_sorties(home: int, sorties: list[list[int]], hover: np.ndarray, turnaround: float) -> list[Stop]:
    """The stop list of one UAV: home, the sorties' viewpoints (hovering ``hover[point]``
    s), home between sorties."""
    stops = [Stop(home, 0.0, "home")]
    for k, sortie in enumerate(sorties):
        stops += [Stop(v, float(hover[v]), "view") for v in sortie]
        last = k == len(sorties) - 1
        stops.append(Stop(home, 0.0 if last else turnaround, "home" if last else "turnaround"))
    return stops


def _turn(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Unit axes from ``a`` to ``b`` (both (3,)) at fractions ``s: (K,)``: heading (the
    shorter way) and pitch interpolated separately, so the pitch stays between the two
    ends' -- inside the gimbal band (a great-circle turn between two headings bulges
    towards the zenith or nadir)."""
    (ha, pa), (hb, pb) = heading_pitch(a), heading_pitch(b)
    dh = (hb - ha + np.pi) % (2 * np.pi) - np.pi
    h = ha + s * dh
    p = pa + s * (pb - pa)
    return np.column_stack([np.cos(p) * np.cos(h), np.cos(p) * np.sin(h), np.sin(p)])


def heading_pitch(n: np.ndarray) -> tuple[float, float]:
    """Heading and pitch of a unit axis ``n: (3,)`` (a vertical axis gets heading 0)."""
    pitch = float(np.arcsin(np.clip(n[2], -1.0, 1.0)))
    heading = float(np.arctan2(n[1], n[0])) if np.hypot(n[0], n[1]) > 1e-9 else 0.0
    return heading, pitch


def build_trajectory(
    stops: list[Stop], graph, *, v_max: float, a_max: float, dt: float
) -> tuple[AgentTrajectory, np.ndarray]:
    """Dense samples of one UAV's schedule and the start time of every stop ``(S,)``."""
    dirs = graph.dirs
    T, Pp, Nn, Mo, Co = [], [], [], [], []
    starts = np.zeros(len(stops))
    t = 0.0

    def hover(point, n, duration, mode, contributing):
        nonlocal t
        k = max(1, int(np.ceil(duration / dt)))
        ts = t + np.linspace(0.0, duration, k + 1)[1:] if duration > 0 else np.zeros(0)
        T.append(ts)
        Pp.append(np.repeat(point[None], len(ts), 0))
        Nn.append(np.repeat(n[None], len(ts), 0))
        Mo.append(np.full(len(ts), mode))
        Co.append(np.full(len(ts), contributing))
        t += duration

    first = stops[0]
    T.append(np.array([0.0]))
    Pp.append(graph.position(first.point)[None])
    Nn.append(dirs[first.point][None])
    Mo.append(np.array([_HOLD]))
    Co.append(np.array([False]))
    for k, stop in enumerate(stops):
        if k > 0:
            prev = stops[k - 1]
            poly = graph.path(prev.point, stop.point)
            # The planned time, unless flying the path within a_max takes longer (its corners).
            leg = timed_polyline(
                poly, v_max=v_max, a_max=a_max, dt=dt, duration=float(graph.time[prev.point, stop.point])
            )
            duration = leg.duration
            if duration > 0:
                tau, p = leg.t[1:], leg.p[1:]
                n = _turn(dirs[prev.point], dirs[stop.point], tau / duration)
                T.append(t + tau)
                Pp.append(p)
                Nn.append(n)
                Mo.append(np.full(len(tau), _TRANSIT))
                Co.append(np.zeros(len(tau), dtype=bool))
                t += duration
        starts[k] = t
        point, n = graph.position(stop.point), dirs[stop.point]
        if stop.kind == "view":
            hover(point, n, stop.wait, _HOLD, False)
            hover(point, n, stop.dwell, _POSE, True)
        else:
            hover(point, n, stop.wait + stop.dwell, _HOLD, False)
    mode = np.concatenate(Mo)
    mode[-1] = _DONE
    traj = AgentTrajectory(
        t=np.concatenate(T),
        p=np.concatenate(Pp),
        n=np.concatenate(Nn),
        mode=mode,
        contributing=np.concatenate(Co).astype(bool),
    )
    return traj, starts


def _positions(trajs: list[AgentTrajectory], grid: np.ndarray) -> np.ndarray:
    return np.stack([np.column_stack([np.interp(grid, tr.t, tr.p[:, k]) for k in range(3)]) for tr in trajs])


def deconflict(
    schedules: list[list[Stop]],
    graph,
    *,
    v_max: float,
    a_max: float,
    dt: float,
    min_separation: float,
    max_waits: int = 200,
    check_dt: float = 0.2,
) -> tuple[list[AgentTrajectory], int]:
    """Trajectories of all UAVs with waits added so that no two come closer than
    ``min_separation``: prioritised, the first UAV of an order never delayed; each next
    UAV waits (at the stop it last left, or before the stop where it would hover in the way)
    until it keeps clear of every UAV already fixed, as short a wait as does
    (:func:`_shortest_wait`). A wait only shifts the rest of that
    UAV's schedule, so each conflict is resolved once. Three orders are tried (longest
    mission first, shortest first, by id) and the one with the earliest fleet end kept;
    ``schedules`` get its waits. Returns the trajectories and the number of waits added (at
    most ``max_waits`` per UAV; the result's separation is measured, not assumed)."""
    built = [build_trajectory(s, graph, v_max=v_max, a_max=a_max, dt=dt) for s in schedules]
    if len(schedules) < 2 or min_separation <= 0:
        return [b[0] for b in built], 0
    ends = np.array([float(b[0].t[-1]) for b in built])
    best = None
    # A few priority orders (longest first, shortest first, by id); the shortest fleet wins.
    for order in (np.argsort(-ends, kind="stable"), np.argsort(ends, kind="stable"), np.arange(len(ends))):
        trial = [[dataclasses.replace(stop) for stop in s] for s in schedules]
        trajs, waits = _prioritised(
            trial,
            list(built),
            order,
            graph,
            v_max=v_max,
            a_max=a_max,
            dt=dt,
            min_separation=min_separation,
            max_waits=max_waits,
            check_dt=check_dt,
        )
        span = max(float(tr.t[-1]) for tr in trajs)
        if best is None or span < best[0] - 1e-9:
            best = (span, trajs, waits, trial)
    assert best is not None  # three orders were tried
    for s, fixed in zip(schedules, best[3]):
        s[:] = fixed
    return best[1], best[2]


def _prioritised(schedules, built, order, graph, *, v_max, a_max, dt, min_separation, max_waits, check_dt):
    """One pass of :func:`deconflict` in priority ``order`` (modifies ``schedules``)."""
    waits = 0
    step = max(2.0 * min_separation / max(v_max, 1e-9), 1.0)
    fixed: list[AgentTrajectory] = [built[order[0]][0]]
    for who in order[1:]:
        for _ in range(max_waits):
            traj, starts = built[who]
            t_end = max(float(traj.t[-1]), max(float(f.t[-1]) for f in fixed))
            grid = np.arange(0.0, t_end + check_dt, check_dt)
            mine = _positions([traj], grid)[0]
            others = _positions(fixed, grid)
            close = (np.linalg.norm(others - mine[None], axis=2) < min_separation - 1e-6).any(axis=0)
            if not close.any():
                break
            g = int(np.argmax(close))
            run = close[g:]
            lasting = (int(np.argmin(run)) if not run.all() else len(run)) * check_dt
            k = _wait_stop(schedules[who], starts, float(grid[g]))
            if k is None:
                break  # still on the ground at home: nothing a wait can fix
            leaves = float(starts[k] + schedules[who][k].wait + schedules[who][k].dwell)
            schedules[who][k].wait += _shortest_wait(
                traj, fixed, leaves, float(grid[g]) + lasting, step + lasting, min_separation, check_dt
            )
            built[who] = build_trajectory(schedules[who], graph, v_max=v_max, a_max=a_max, dt=dt)
            waits += 1
        fixed.append(built[who][0])
    return [b[0] for b in built], waits


def _shortest_wait(
    traj: AgentTrajectory,
    fixed: list[AgentTrajectory],
    leaves: float,
    clear_until: float,
    longest: float,
    min_separation: float,
    check_dt: float,
    halvings: int = 5,
) -> float:
    """The shortest wait, to ``longest / 2**halvings`` by bisection, that a UAV flying
    ``traj`` adds at the stop it leaves at ``leaves`` (s) so that it keeps clear of the
    ``fixed`` UAVs until what it flew until ``clear_until`` (s) has been flown: the whole
    conflict it met, and everything before it. ``longest`` (the conflict's length plus a
    margin) if no shorter one does (nor that one: the caller's next round sees to the
    rest). A wait is a hover where the UAV stands, so the trajectory with a wait ``w`` is
    ``traj`` held still from ``leaves`` for ``w`` s and then shifted by ``w``: it is checked
    without rebuilding the trajectory (the full wait took up to 12 s more than needed on the
    wind turbine)."""
    grid = np.arange(0.0, clear_until + longest + check_dt, check_dt)
    others = _positions(fixed, grid)

    def keeps_clear(wait: float) -> bool:
        window = grid <= clear_until + wait
        shifted = np.where(grid <= leaves, grid, np.maximum(grid - wait, leaves))[window]
        mine = np.column_stack([np.interp(shifted, traj.t, traj.p[:, k]) for k in range(3)])
        return not (np.linalg.norm(others[:, window] - mine[None], axis=2) < min_separation - 1e-6).any()

    lo, hi = 0.0, longest
    if not keeps_clear(hi):
        return longest
    for _ in range(halvings):
        mid = 0.5 * (lo + hi)
        if keeps_clear(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _wait_stop(stops: list[Stop], starts: np.ndarray, t_hit: float) -> int | None:
    """The stop at which a UAV should wait longer to be elsewhere at ``t_hit``: the one it
    left last when it is flying then, the one before when it is hovering then (arrive
    later), None when it has not left home yet."""
    k = int(np.searchsorted(starts, t_hit, side="right") - 1)
    if k < 0:
        return None
    leaves = starts[k] + stops[k].wait + stops[k].dwell
    if t_hit > leaves:
        return k
    return k - 1 if k >= 1 else None


def reversed_route(sorties: list[list[int]]) -> list[list[int]]:
    """The same sorties flown the other way round (last sortie first, each reversed)."""
    return [list(reversed(s)) for s in reversed(sorties)]


def orient_routes(routing: RoutingResult, fly, trials: int) -> dict[str, Any]:
    """Flip routes (:func:`reversed_route`) against separation waits, in place.

    ``fly(sorties) -> (schedules, trajectories, waits)`` de-conflicts one choice. Travel
    times are symmetric, so a reversed route has the same length and battery use; what
    changes is where the UAVs meet. Descent: try flipping each UAV's route on top of the best
    choice so far, keep the best flip of a round while it shortens the fleet's end, stop
    after ``trials`` runs of ``fly`` or when no flip helps. Skipped when the routes as solved
    need no wait. Returns what it did (for result.json)."""

    def span(sorties) -> tuple[float, int]:
        _, trajectories, waits = fly(sorties)
        return max(float(tr.t[-1]) for tr in trajectories), waits

    best, waits = span(routing.sorties)
    done: dict[str, Any] = {"runs": 1, "flipped": [], "before_s": best, "after_s": best}
    if trials <= 0 or waits == 0 or len(routing.sorties) < 2:
        return done
    current = [list(map(list, s)) for s in routing.sorties]
    flipped: set[int] = set()
    while done["runs"] < trials:
        round_best = None
        for i in range(len(current)):
            if done["runs"] >= trials:
                break
            trial = list(current)
            trial[i] = reversed_route(current[i])
            s = span(trial)[0]
            done["runs"] += 1
            if s < best - 1e-6 and (round_best is None or s < round_best[0]):
                round_best = (s, i, trial)
        if round_best is None:
            break
        best, i, current = round_best
        flipped ^= {i}
    routing.sorties = current
    routing.routes = [[v for s in sorties for v in s] for sorties in current]
    done.update(after_s=best, flipped=sorted(flipped))
    return done
