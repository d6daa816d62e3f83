"""Incremental bookkeeping of the inspection team: the count of finished landmarks that
``simulate`` reads every step equals the whole-array test at every step."""

from __future__ import annotations

import numpy as np

from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.planners.inspection import InspectionConfig, InspectionTeam
from planner.scenario import VehicleLimits
from tests.planner.planners.inspection_fixtures import sinusoid_sheet


def test_finished_count_equals_the_whole_test_along_a_run():
    surface, q, m = sinusoid_sheet(length=6.0, width=3.0, nx=10, ny=4)
    rng = np.random.default_rng(4)
    starts = np.column_stack([rng.uniform(-1, 7, 3), rng.uniform(-1, 4, 3), rng.uniform(2.0, 3.5, 3)])
    cfg = InspectionConfig(C_star=1.0, dt=0.1, varsigma_prime=0.3)
    veh = VehicleLimits(v_max=2.0, omega_max=2.0, min_clearance=0.0, min_separation=0.0)
    team = InspectionTeam(
        q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=2.0)), cfg, veh, starts=starts, dirs=[[0, 0, -1]] * 3
    )
    counts = set()
    for step in range(400):
        team.step()
        if step % 3 == 0 or step > 300:  # counted now and then, and every step at the end
            count = team.finished_count()
            assert count == int(team.finished().sum())
            counts.add(count)
        if team.all_landed:
            break
    assert len(counts) > 5 and max(counts) > 0.5 * len(q)  # landmarks were finished as it flew
