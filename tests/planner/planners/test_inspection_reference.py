"""The vectorised controllers (planner.planners.inspection) against the straightforward per-agent,
per-landmark loop kept in tests/reference/inspection_reference.py: same trajectories, same modes,
same cloud accesses; and the compiled kernels against their numpy references."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner._jit import jit_enabled
from planner.perception import make_perception
from planner.plan import build_problem
from planner.planners.inspection import GRADIENT, POSE, InspectionConfig, InspectionTeam
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.scenario import VehicleLimits, config_from_dict, load_scenario
from tests.planner.planners.inspection_fixtures import sinusoid_sheet

from tests.reference import inspection_reference as reference


def test_vectorised_team_matches_the_loop_reference():
    surface, q, m = sinusoid_sheet(length=6.0, width=3.0, nx=8, ny=3)
    rng = np.random.default_rng(11)
    starts = np.column_stack([rng.uniform(-1, 7, 3), rng.uniform(-1, 4, 3), rng.uniform(2.0, 3.5, 3)])
    dirs = np.array([[0.3, 0.1, -1.0], [-0.2, 0.4, -1.0], [0.9, -0.8, 0.4]])  # the last one looks away: pose mode
    cfg = InspectionConfig(
        C_star=1.5, dt=0.1, varsigma_prime=0.2, epsilon=0.1, epsilon_prime=0.5, **reference.SEED_DYNAMICS
    )
    veh = VehicleLimits(v_max=1.0, omega_max=1.0, min_clearance=0.0, min_separation=0.0)
    team = InspectionTeam(q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=2.0)), cfg, veh, starts=starts, dirs=dirs)
    ref = reference.ReferenceInspection(q, m, starts, dirs, r=1.0, R=2.0, config=cfg, v_max=1.0, omega_max=1.0)
    events, modes_seen = [], set()
    for _ in range(1500):
        events += [(round(e.t, 9), e.agent, e.reason) for e in team.step()]
        ref.step()
        np.testing.assert_allclose(team.p, ref.p, atol=1e-7)
        np.testing.assert_allclose(team.n, ref.n, atol=1e-7)
        assert team.mode.tolist() == ref.mode
        modes_seen |= set(ref.mode)
        if team.all_landed:
            break
    assert team.all_landed and ref.all_done
    assert events == [(round(t, 9), a, r) for t, a, r in ref.events]
    assert len(events) >= 6 and {0, 1, 2, 3} <= modes_seen  # gradient, pose, done and homing all ran
    np.testing.assert_allclose(team.gamma, ref.gamma, atol=1e-7)


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
@pytest.mark.parametrize("case", ["thesis", "turbine", "blocking"])
def test_compiled_and_numpy_paths_fly_the_same_trajectories(case, monkeypatch):
    """The compiled kernels (planner._jit: separation filter, perception pairs, line
    search) and their numpy references give the same trajectories to 1e-9 m (summation
    order only) on the thesis scenario (4 UAVs pressed together by the gradient flow: the
    separation filter works every step), on the wind turbine (camera with occlusion,
    6 UAVs, gradient and pose modes) and on a UAV held up by a stationary one."""
    if case in ("thesis", "turbine"):
        scenarios = Path(__file__).resolve().parents[3] / "assets" / "scenarios"
        if case == "thesis":
            scenario = load_scenario(scenarios / "thesis_ch7_sinusoid.json")
        else:
            data = json.loads((scenarios / "wind_turbine_inspection.json").read_text())
            data["landmarks"]["count"] = 1500
            scenario = load_scenario(data, base_dir=str(scenarios))
        problem = build_problem(scenario)
        cfg = config_from_dict(InspectionConfig, scenario.section("inspection"), "inspection")
        args = (
            problem.q,
            problem.m,
            make_perception(scenario.perception, surface=problem.surface),
            cfg,
            scenario.vehicle,
        )
        kw = dict(starts=problem.starts, dirs=problem.start_directions, surface=problem.surface, floor=0.0)
        steps, others = (150 if case == "thesis" else 120), None
    else:
        q, m = np.array([[8.0, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]])
        cfg = InspectionConfig(C_star=3.0, dt=0.1, varsigma_prime=1.0, t_max=200.0)
        veh = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.0, min_separation=0.5)
        args = (q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=2.0)), cfg, veh)
        kw = dict(starts=np.zeros((1, 3)), dirs=np.array([[1.0, 0.0, 0.0]]))
        steps, others = 300, np.array([[4.0, 0.05, 0.0]])  # a UAV hovering on the way
    tracks = {}
    for jit in ("1", "0"):
        monkeypatch.setenv("PLANNER_JIT", jit)
        team = InspectionTeam(*args, **kw)
        assert (team._pair_kernels is not None) == (jit == "1" and team.N > 1)
        track, modes = [], set()
        for _ in range(steps):
            team.step(others)
            track.append(team.p.copy())
            modes |= set(team.step_mode.tolist())
        tracks[jit] = np.asarray(track)
    if case == "turbine":
        assert {GRADIENT, POSE} <= modes  # both the line search and the pose controller flew
    assert np.abs(tracks["1"] - tracks["0"]).max() <= 1e-9
    assert np.abs(np.diff(tracks["1"], axis=0)).max() > 0  # they flew
