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
from planner.planners.inspection import DONE, GRADIENT, POSE, TRANSIT, InspectionConfig, InspectionTeam
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.scenario import VehicleLimits, config_from_dict, load_scenario
from tests.planner.planners.inspection_fixtures import box_structure, sinusoid_sheet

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


def _equality_case(case: str):
    """``(team args, team keywords, steps, others, whether the compiled motion step runs)``
    of one case of :func:`test_compiled_and_numpy_paths_fly_the_same_trajectories`."""
    scenarios = Path(__file__).resolve().parents[3] / "assets" / "scenarios"
    if case in ("thesis", "thesis_barrier", "turbine", "turbine_open3d"):
        if case.startswith("turbine"):
            data = json.loads((scenarios / "wind_turbine_inspection.json").read_text())
            data["landmarks"]["count"] = 1500
        else:
            data = json.loads((scenarios / "thesis_ch7_sinusoid.json").read_text())
            if case == "thesis_barrier":
                data["inspection"]["safety_filter"] = "barrier"  # the radial barrier terms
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
        if case == "turbine_open3d":
            # The turbine's closest points from open3d's scene (its rays come from there in
            # both cases): the motion step's phase kernels with the closest points queried
            # in between, as for any surface queried outside the kernels (a point cloud).
            problem.surface._closest_mesh = None
        # "turbine": its 11,916 faces cast rays on open3d and get their closest points from
        # the compiled hierarchy: the whole motion step in one kernel.
        return args, kw, (120 if case.startswith("turbine") else 150), None, True
    if case == "box":
        # A small mesh (compiled closest points), the floor, agents that start looking away
        # (pose mode, transits around the box) and fly home: every safety step works.
        _, surface, q, m = box_structure(extents=(3.0, 3.0, 4.0), count=60, seed=3)
        cfg = InspectionConfig(C_star=2.0, dt=0.1, varsigma_prime=0.5, return_home=True, t_max=300.0)
        veh = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=1.0, min_separation=1.5)
        starts = np.array([[5.0, 0.0, 1.0], [5.0, 2.5, 1.0], [-5.0, 0.5, 3.0]])
        dirs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
        args = (q, m, Ellipsoid(EllipsoidConfig(r=1.5, R=3.0)), cfg, veh)
        return args, dict(starts=starts, dirs=dirs, surface=surface, floor=0.0), 600, None, True
    # Blocking: agent 0 flies at a UAV hovering on its way (outside the team) while team
    # member 1 has finished and holds by the target pose (one-agent teams keep numpy: the
    # team has two for the compiled step).
    q, m = np.array([[8.0, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]])
    cfg = InspectionConfig(C_star=3.0, dt=0.1, varsigma_prime=1.0, t_max=200.0)
    veh = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.0, min_separation=0.5)
    args = (q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=2.0)), cfg, veh)
    kw = dict(starts=np.array([[0.0, 0.0, 0.0], [6.5, 0.3, 0.0]]), dirs=np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    return args, kw, 300, np.array([[4.0, 0.05, 0.0]]), True


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
@pytest.mark.parametrize("case", ["thesis", "thesis_barrier", "turbine", "turbine_open3d", "box", "blocking"])
def test_compiled_and_numpy_paths_fly_the_same_trajectories(case, monkeypatch):
    """The compiled kernels (planner._jit: the whole motion step, separation filter,
    perception pairs, line search) and their numpy references give the same positions
    and camera axes to 1e-9 (summation order only) on the thesis scenario (4 UAVs pressed
    together by the gradient flow: the separation filter works every step; also with the
    radial barrier), on the wind turbine (camera with occlusion, 6 UAVs, gradient and pose
    modes), on a box with a floor (pose mode, transits, slides along the shell, homing)
    and on a UAV held up by a stationary one next to a finished team member."""
    args, kw, steps, others, compiled_move = _equality_case(case)
    tracks, axes = {}, {}
    for jit in ("1", "0"):
        monkeypatch.setenv("PLANNER_JIT", jit)
        team = InspectionTeam(*args, **kw)
        if case == "blocking":
            team.mode[1] = DONE  # finished, holding where it is
        assert (team._pair_kernels is not None) == (jit == "1" and team.N > 1)
        track, axis, modes = [], [], set()
        for _ in range(steps):
            team.step(others)
            track.append(team.p.copy())
            axis.append(team.n.copy())
            modes |= set(team.step_mode.tolist())
            if team.all_landed:
                break
        assert (team._move_args() is not None) == (jit == "1" and compiled_move)
        tracks[jit], axes[jit] = np.asarray(track), np.asarray(axis)
        if case == "box":
            assert {GRADIENT, POSE, TRANSIT} <= modes and team.all_landed  # every mode flew, all landed home
    if case.startswith("turbine"):
        assert {GRADIENT, POSE} <= modes  # both the line search and the pose controller flew
        whole = team._move_args() is not None and team._move_args().whole
        assert whole == (jit == "1" and case == "turbine")
    assert tracks["1"].shape == tracks["0"].shape
    # The radial barrier's push grows like 1/e^3 at the shell: rounding differences of one
    # step (<= 1e-15 m, test_compiled_motion_step_equals_the_numpy_one) grow to ~1e-5 m
    # over 150 steps of the thesis agents pressed together.
    tol = 1e-4 if case == "thesis_barrier" else 1e-9
    assert np.abs(tracks["1"] - tracks["0"]).max() <= tol
    assert np.abs(axes["1"] - axes["0"]).max() <= tol
    assert np.abs(np.diff(tracks["1"], axis=0)).max() > 0  # they flew


class _BothMoves(InspectionTeam):
    """A team that flies the compiled motion step and, at every step, also runs the numpy
    one from the same state, recording the largest difference of the results."""

    # Every step through _move: the fused step calls move_kernel itself (its steps equal the
    # methods' bit for bit: tests/planner/planners/test_inspection_fused.py).
    fused = False

    def _move(self, v, ndot, others):
        names = ("p", "n", "velocity", "acceleration", "_d_lb", "mode", "landed_t")
        before = {k: getattr(self, k).copy() for k in names}
        compiled_move = self._move_cache
        self._move_cache = None  # the numpy method
        super()._move(v, ndot, others)
        reference = {k: getattr(self, k).copy() for k in names}
        for k in names:
            setattr(self, k, before[k].copy())
        self._move_cache = compiled_move
        super()._move(v, ndot, others)
        for k in ("p", "n", "velocity"):
            self.worst = max(self.worst, float(np.abs(getattr(self, k) - reference[k]).max()))
        d_lb = self._d_lb
        assert np.array_equal(np.isfinite(d_lb), np.isfinite(reference["_d_lb"]))
        assert np.allclose(d_lb[np.isfinite(d_lb)], reference["_d_lb"][np.isfinite(d_lb)], rtol=0, atol=1e-12)
        assert (self.mode == reference["mode"]).all()
        self.moves += 1


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
@pytest.mark.parametrize("case", ["thesis", "thesis_barrier", "turbine", "turbine_open3d", "box", "blocking"])
def test_compiled_motion_step_equals_the_numpy_one(case, monkeypatch):
    """From the same state, the compiled motion step (move_kernel, or its phase kernels
    around open3d's closest points on the turbine_open3d case) and the numpy ``_move`` give the same
    positions, axes and velocities to 1e-12 at every step of each case, and the same
    surface bounds and modes."""
    monkeypatch.setenv("PLANNER_JIT", "1")
    args, kw, steps, others, _ = _equality_case(case)
    team = _BothMoves(*args, **kw)
    team.worst, team.moves = 0.0, 0
    if case == "blocking":
        team.mode[1] = DONE
    team._move_args()
    assert team._move_cache is not None
    for _ in range(steps):
        team.step(others)
        if team.all_landed:
            break
    assert team.moves > 100
    assert team.worst <= 1e-12
