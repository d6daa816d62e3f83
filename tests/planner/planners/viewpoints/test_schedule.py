"""The viewpoint plan's schedules: separation waits (planner/planners/viewpoints/schedule.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from planner.geometry.roadmap import Roadmap
from planner.geometry.surface import SurfaceQuery
from planner.planners.viewpoints.routing import travel_graph
from planner.planners.viewpoints.schedule import Stop, build_trajectory, deconflict

V_MAX, A_MAX, SEPARATION = 3.0, 2.0, 3.0


def _crossing_graph():
    """Two UAVs whose straight legs cross at the origin at the same moment (homes 12 m out on
    the x and y axes, views 12 m out on the other side); the structure, a box, stands far off."""
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    box.apply_translation((40.0, 40.0, 1.0))
    surface = SurfaceQuery.from_mesh(np.asarray(box.vertices), np.asarray(box.faces))
    roadmap = Roadmap.build(surface, clearance=1.0, bounds=(np.array([-15.0, -15, 0]), np.array([45.0, 45, 6])))
    points = np.array([[-12.0, 0, 3], [0, -12.0, 3], [12.0, 0, 3], [0, 12.0, 3]])
    dirs = np.tile([1.0, 0.0, 0.0], (4, 1))
    graph = travel_graph(points, dirs, roadmap, v_max=V_MAX, a_max=A_MAX, omega_max=0.8)
    schedules = [
        [Stop(0, 0.0, "home"), Stop(2, 4.0, "view"), Stop(0, 0.0, "home")],
        [Stop(1, 0.0, "home"), Stop(3, 4.0, "view"), Stop(1, 0.0, "home")],
    ]
    return graph, schedules


def _closest_approach(schedules, graph) -> float:
    """Closest approach of the two UAVs, sampled every 10 ms (independent of the planner's check)."""
    trajs = [build_trajectory(s, graph, v_max=V_MAX, a_max=A_MAX, dt=0.05)[0] for s in schedules]
    t = np.arange(0.0, max(tr.t[-1] for tr in trajs), 0.01)
    pos = [np.column_stack([np.interp(t, tr.t, tr.p[:, k]) for k in range(3)]) for tr in trajs]
    return float(np.linalg.norm(pos[0] - pos[1], axis=1).min())


def test_a_separation_wait_is_as_short_as_keeping_clear_allows():
    graph, schedules = _crossing_graph()
    assert _closest_approach(schedules, graph) < 0.5  # as planned they would collide
    trajectories, waits = deconflict(
        schedules, graph, v_max=V_MAX, a_max=A_MAX, dt=0.05, min_separation=SEPARATION, check_dt=0.05
    )
    assert waits >= 1
    added = [sum(stop.wait for stop in s) for s in schedules]
    assert sorted(added)[0] == 0.0  # one UAV keeps its schedule
    who = int(np.argmax(added))
    # Kept clear, checked on a finer grid than the planner's (up to one check step of flight
    # inside the bound: 0.05 s at 3 m/s).
    assert _closest_approach(schedules, graph) >= SEPARATION - 0.15
    # The shortest wait that keeps clear, scanned independently at the same stop.
    at = next(k for k, stop in enumerate(schedules[who]) if stop.wait > 0)

    def with_wait(w):
        trial = [[dataclasses.replace(stop) for stop in s] for s in schedules]
        for stop in trial[who]:
            stop.wait = 0.0
        trial[who][at].wait = w
        return trial

    scan = np.arange(0.0, added[who] + 1.0, 0.02)
    shortest = next(w for w in scan if _closest_approach(with_wait(w), graph) >= SEPARATION - 0.15)
    # The rule before the bisection waited the whole conflict plus 2 s more.
    assert shortest - 0.05 <= added[who] <= shortest + 0.4
    assert trajectories[who].t[-1] > trajectories[1 - who].t[-1]
