"""The compiled ordinary step of the chapter 7 team (planner.planners.inspection.fused_step)
against the team's methods it stands for: the same trajectories, modes, accesses and
coverage, bit for bit (the same compiled kernels called with the same arguments, so the
tolerance is 0), on the thesis §7.6 scenario and on a gradient-flow agent held up by a
stationary UAV next to a landed team member; and the ellipsoid's line search without the
terms that are exactly 0 against the full sums."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner._jit import jit_enabled
from planner.perception import make_perception
from planner.perception.ellipsoid import Ellipsoid, EllipsoidConfig
from planner.perception.pairs import PAIR_ELLIPSOID, pair_value
from planner.plan import build_problem
from planner.planners.inspection import DONE, GRADIENT, TRANSIT, InspectionConfig, InspectionTeam
from planner.planners.inspection.kernels import ellipsoid_line_search, turn_axis
from planner.scenario import VehicleLimits, config_from_dict, load_scenario
from tests.planner.planners.inspection_fixtures import sinusoid_sheet

SCENARIOS = Path(__file__).resolve().parents[3] / "assets" / "scenarios"


def _thesis():
    data = json.loads((SCENARIOS / "thesis_ch7_sinusoid.json").read_text())
    scenario = load_scenario(data, base_dir=str(SCENARIOS))
    problem = build_problem(scenario)
    cfg = config_from_dict(InspectionConfig, scenario.section("inspection"), "inspection")
    model = make_perception(scenario.perception, surface=problem.surface)
    args = (problem.q, problem.m, model, cfg, scenario.vehicle)
    kw = dict(starts=problem.starts, dirs=problem.start_directions, surface=problem.surface, floor=0.0)
    return args, kw, None, None


def _blocked():
    """Agent 0 climbs the gradient flow towards a sinusoid sheet past a UAV hovering on its
    way (outside the team) and next to team member 1, landed (its estimates say done):
    the gradient flow presses it against the blocker's separation shell on the fused
    steps; it finishes there and flies home on the event path."""
    surface, q, m = sinusoid_sheet(length=6.0, width=3.0, nx=8, ny=3)
    cfg = InspectionConfig(C_star=1.5, dt=0.1, varsigma_prime=0.2, epsilon=0.1, epsilon_prime=0.5, t_max=120.0)
    veh = VehicleLimits(v_max=1.0, omega_max=1.0, min_clearance=0.3, min_separation=0.6)
    args = (q, m, Ellipsoid(EllipsoidConfig(r=1.0, R=3.0)), cfg, veh)
    kw = dict(starts=np.array([[-2.0, 1.5, 3.0], [-1.0, 0.2, 3.0]]), dirs=np.array([[0.6, 0.0, -1.0], [0, 0, -1.0]]))
    kw.update(surface=surface, floor=0.0)
    others = np.array([[-0.9, 1.5, 2.9]])  # hovering between agent 0 and the sheet

    def land(team):
        team.mode[1] = DONE

    return args, kw, others, land


def _fly(case, fused: bool, steps: int):
    args, kw, others, setup = case()
    team = InspectionTeam(*args, **kw)
    team.fused = fused
    if setup is not None:
        setup(team)
    track, axes, modes, events = [team.p.copy()], [team.n.copy()], [], []
    for _ in range(steps):
        events += [(e.t, e.agent, e.reason, e.uploaded, e.remaining) for e in team.step(others)]
        track.append(team.p.copy())
        axes.append(team.n.copy())
        modes.append(team.step_mode.copy())
        if team.all_landed:
            break
    return team, np.asarray(track), np.asarray(axes), np.asarray(modes), events, others


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
@pytest.mark.parametrize("case", ["thesis", "blocked"])
def test_fused_and_event_paths_fly_the_same_trajectories(case):
    """Tolerance 0: every sample, mode, access (time, reason, upload, estimate) and the
    true coverage equal; the fused step made most steps and the event path the others
    (mode switches, pose mode), and the thesis run completes as the methods alone do."""
    build, steps = {"thesis": (_thesis, 400), "blocked": (_blocked, 600)}[case]
    fused, track, axes, modes, events, others = _fly(build, True, steps)
    ref, track_ref, axes_ref, modes_ref, events_ref, _ = _fly(build, False, steps)
    assert ref.fused_steps == 0 and ref._fused_step() is None
    assert track.shape == track_ref.shape
    assert np.array_equal(track, track_ref) and np.array_equal(axes, axes_ref)
    assert np.array_equal(modes, modes_ref)
    assert events == events_ref and len(events) >= 3
    assert np.array_equal(fused.gamma, ref.gamma) and np.array_equal(fused.e_hat, ref.e_hat)
    assert np.array_equal(fused.velocity, ref.velocity) and np.array_equal(fused.acceleration, ref.acceleration)
    made = len(modes)
    if case == "thesis":
        # The thesis run never leaves the gradient flow (it lands agents as they finish):
        # every step is fused, accesses and finished landmarks handled after the kernel.
        assert fused.fused_steps == made and set(modes.ravel().tolist()) == {GRADIENT, DONE}
        assert fused.finished().all() and len(events) >= 30
    else:
        assert 0 < fused.fused_steps < made
        # Agent 0 finishes in the gradient flow (fused), then flies home (the event path).
        assert modes[0, 0] == GRADIENT and TRANSIT in modes[:, 0] and fused.homing[0]
        gap = np.linalg.norm(track[:, 0] - others[0], axis=1)
        assert gap.min() >= 0.6 + 0.1  # the blocker's separation (with the step's buffer) on every sample
        assert gap[: fused.fused_steps].min() < 0.6 + 0.1 + 0.1  # pressed against it: the filter acted


def _line_search_reference(prm, p, n, q, m, cand_v, cand_w, cand_o, r0, tol, dt, gp, gn):
    """The choice of kernels.line_search_kernel with every term of the sums (pair_value
    over all landmarks, in order, Python floats: IEEE double like the kernel)."""

    def choose(cands, values, grad):
        best, pick = -1.0, np.zeros(3)
        for c, total in zip(cands, values):
            thr = r0 + 0.5 * dt * (c[0] * grad[0] + c[1] * grad[1] + c[2] * grad[2]) - tol
            if total >= thr:
                return c
            if total > best:
                best, pick = total, c
        return pick

    def total(pp, nn):
        s = 0.0
        for j in range(len(q)):
            s += pair_value(PAIR_ELLIPSOID, prm, *pp, *nn, *q[j], *m[j])
        return s

    pos = [total((p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt), n) for v in cand_v]
    axis = [total(p, o) for o in cand_o]
    return choose(cand_v, pos, gp), choose(cand_w, axis, gn)


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
@pytest.mark.parametrize("seed", range(6))
def test_ellipsoid_line_search_skips_only_zero_terms(seed):
    """Landmarks all around (about half facing away from the axis, some only a wide turn
    faces): the kernel's choices equal those of the full sums bit for bit, and it does
    leave terms out (landmarks facing away from every candidate axis)."""
    rng = np.random.default_rng(seed)
    r, R = 1.0, 3.0
    prm = np.array([r, R, 1.0 / r**2 - 1.0 / R**2])
    p = rng.normal(0, 0.5, 3)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    q = p + r * n + rng.normal(0, 1.5, (60, 3))
    m = rng.normal(size=(60, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    fractions = np.array([1.0, 0.5, 0.25, 0.125, 0.0625, 0.0])
    dt = 0.2
    v, w = rng.normal(0, 1.0, 3), rng.normal(0, 1.5, 3)
    cand_v, cand_w = fractions[:, None] * v, fractions[:, None] * w
    cand_o = np.array([turn_axis(*n, *c, dt, False, -1.0, 1.0, False, -1.0) for c in cand_w])
    cos_turn = float(min(cand_o @ n))
    total0 = sum(pair_value(PAIR_ELLIPSOID, prm, *p, *n, *q[j], *m[j]) for j in range(len(q)))
    gp, gn = rng.normal(0, 1.0, 3), rng.normal(0, 1.0, 3)
    lm = np.arange(len(q), dtype=np.int64)
    v_out, w_out = np.zeros(3), np.zeros(3)
    ellipsoid_line_search(
        prm, *p, *n, q, m, lm, 0, len(q), cos_turn, total0, 1e-12 * abs(total0), dt, gp, gn, cand_v, cand_w, cand_o,
        v_out, w_out,
    )  # fmt: skip
    v_ref, w_ref = _line_search_reference(
        prm, p, n, q, m, cand_v, cand_w, cand_o, total0, 1e-12 * abs(total0), dt, gp, gn
    )
    assert np.array_equal(v_out, v_ref) and np.array_equal(w_out, w_ref)
    turn = math.sqrt(max(2.0 - 2.0 * cos_turn, 0.0))
    facing = -(m @ n)
    assert (facing + turn < 0).sum() >= 5  # the axis sums do skip landmarks
    assert (facing <= 0).sum() >= 20  # and the position sums about half


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
def test_fused_step_is_not_built_on_the_numpy_path(monkeypatch):
    """``PLANNER_JIT=0``: every step is the team's methods (the reference path)."""
    monkeypatch.setenv("PLANNER_JIT", "0")
    args, kw, _, _ = _thesis()
    team = InspectionTeam(*args, **kw)
    for _ in range(5):
        team.step()
    assert team._fused_step() is None and team.fused_steps == 0
