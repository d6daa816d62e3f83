"""Chapter 6 coverage planner: gradients, handover (lemma 6.2), monotone flow, trigger rule,
barriers, Voronoi residuals (def. 6.1), the thesis scenarios and the result contract."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from planner._jit import jit_enabled
from planner.planners.coverage import step_kernels
from planner.planners.coverage import (
    CoverageConfig,
    CoverageObjective,
    barrier,
    handover,
    simulate,
    voronoi_residuals,
)
from planner.geometry.surface import SurfaceQuery
from planner.perception import make_perception
from planner.perception.footprint6 import Footprint6
from planner.plan import run_plan
from planner.scenario import MODE_NAMES, ScenarioError, VehicleLimits, load_scenario, read_result, write_result

REPO = Path(__file__).resolve().parents[3]
SCENARIOS = REPO / "assets" / "scenarios"
HOLD = MODE_NAMES.index("hold")
TRANSIT = MODE_NAMES.index("transit")


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _box_surface(half=0.5):
    box = trimesh.creation.box(extents=(2 * half,) * 3)
    return SurfaceQuery.from_mesh(box.vertices, box.faces)


def _face_landmarks(nx=5, half=0.5, span=0.8):
    """A grid of landmarks on the +x face of the box [-half, half]^3, normals +x."""
    s = np.linspace(-span * half, span * half, nx)
    gy, gz = np.meshgrid(s, s, indexing="ij")
    q = np.column_stack([np.full(gy.size, half), gy.ravel(), gz.ravel()])
    m = np.tile([1.0, 0.0, 0.0], (len(q), 1))
    return q, m


def _grid(n=8, side=2.0):
    s = (np.arange(n) + 0.5) * side / n - side / 2
    gx, gy = np.meshgrid(s, s, indexing="ij")
    q = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    return q, np.tile([0.0, 0.0, 1.0], (len(q), 1))


def _small_planar_run(**overrides):
    """The thesis planar set-up, shrunk: 3 agents, 8 x 8 landmarks on a 2 m square, all
    landmarks with agent 0 at the start."""
    q, m = _grid()
    starts = np.array([[0.0, 0.3, 0.0], [0.0, 0.1, 0.0], [0.0, -0.1, 0.0]])
    dirs = np.tile([1.0, 0.0, 0.0], (3, 1))
    params = dict(
        t_final=60.0,
        dt=0.02,
        initial_assignment="single",
        eps_t=0.5,
        surface_barrier=False,
        agent_barrier=False,
        landmark_barrier=False,
        record_every_s=0.02,
        gain_position=3.0,
        gain_orientation=3.0,
    )
    params.update(overrides)
    model = Footprint6(D=0.5, gamma=0.0)
    vehicle = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.0, min_separation=0.0)
    run = simulate(q, m, starts, dirs, model, CoverageConfig(**params), vehicle=vehicle)
    return run, (q, m, model, vehicle)


@pytest.fixture(scope="module")
def planar_small():
    return _small_planar_run()


# --------------------------------------------------------------------------- gradients


def _objective_setup(with_surface: bool):
    rng = np.random.default_rng(7)
    q, m = _face_landmarks(4)
    model = Footprint6(D=0.6, gamma=0.7)
    # Agent 0 near a landmark (landmark barrier active), agent 1 close to the surface
    # (surface barrier active), agents 0 and 2 close to each other (pair barrier active).
    p = np.array([[0.8, 0.05, 0.1], [0.5, 0.75, -0.2], [0.95, -0.2, 0.35]])
    n = _unit(np.array([[-1.0, 0.1, 0.0], [-0.3, -1.0, 0.2], [-1.0, 0.0, -0.4]]))
    owner = rng.integers(0, 3, len(q))
    kw = dict(landmark_radius=0.5, separation=0.2, agent_radius=0.4, weight=0.3)
    if with_surface:
        kw.update(surface=_box_surface(), clearance=0.1, surface_radius=0.4)
    return CoverageObjective(q, m, model, **kw), p, n, owner


def _gamma(obj, p, n, owner):
    return obj.ascent(p, n, owner, obj.barriers(p)).gamma


def _fd(obj, p, n, owner, h):
    gp, gn = np.zeros_like(p), np.zeros_like(n)
    for i in range(len(p)):
        for c in range(3):
            e = np.zeros_like(p)
            e[i, c] = h
            gp[i, c] = (_gamma(obj, p + e, n, owner) - _gamma(obj, p - e, n, owner)) / (2 * h)
            gn[i, c] = (_gamma(obj, p, n + e, owner) - _gamma(obj, p, n - e, owner)) / (2 * h)
    gn -= np.einsum("ij,ij->i", gn, n)[:, None] * n  # tangent part, as the flow uses it
    return gp, gn


@pytest.mark.parametrize("with_surface, h, rtol", [(False, 1e-6, 1e-6), (True, 1e-4, 2e-3)])
def test_objective_gradient_matches_finite_differences(with_surface, h, rtol):
    obj, p, n, owner = _objective_setup(with_surface)
    bars = obj.barriers(p)
    assert np.isfinite(bars.step_room).all()  # every agent has an active barrier
    assert bars.pair_phi < 0 and np.all(bars.static_phi[:1] < 0)
    if with_surface:
        assert bars.static_phi[1] < 0
    asc = obj.ascent(p, n, owner, bars)
    gp, gn = _fd(obj, p, n, owner, h)
    # Surface distances come from float32 ray casting: looser tolerance there.
    scale = np.linalg.norm(gp, axis=1, keepdims=True)
    assert np.all(np.abs(asc.grad_p - gp) <= rtol * scale + 1e-9)
    assert np.all(np.abs(asc.grad_n - gn) <= rtol * np.linalg.norm(gn, axis=1, keepdims=True) + 1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", asc.grad_n, n), 0.0, atol=1e-9)


def test_barrier_shape():
    rho = 0.5
    d = np.array([0.1, 0.25, 0.5, 0.7])
    phi, slope = barrier(d, rho)
    # The seed's (6.32): slope jumps from 0 to 2/rho^3 at the radius.
    phi, slope = barrier(d, rho, smooth=False)
    np.testing.assert_allclose(phi, [1 / rho**2 - 1 / 0.01, 1 / rho**2 - 1 / 0.0625, 0.0, 0.0])
    np.testing.assert_allclose(slope, [2 / 0.1**3, 2 / 0.25**3, 2 / rho**3, 0.0])
    # The C^1 default: same singularity, zero value and slope at the radius.
    phi, slope = barrier(d, rho)
    np.testing.assert_allclose(phi[:2], 1 / rho**2 - 1 / d[:2] ** 2 + 2 * (rho - d[:2]) / rho**3)
    assert phi[2] == 0 and slope[2] == 0 and phi[3] == 0 and slope[3] == 0
    assert np.all(phi[:2] < 0) and phi[0] < phi[1] and np.all(slope[:2] > 0)
    assert barrier(np.array([1e-6]), rho)[0][0] < -1e11  # -> -inf at contact
    x = np.linspace(0.05, 0.7, 200)
    for smooth in (True, False):
        h = 1e-7
        fd = (barrier(x + h, rho, smooth=smooth)[0] - barrier(x - h, rho, smooth=smooth)[0]) / (2 * h)
        away = np.abs(x - rho) > 1e-3
        np.testing.assert_allclose(fd[away], barrier(x, rho, smooth=smooth)[1][away], rtol=1e-5, atol=1e-6)


def test_owner_sums_fast_path_matches_the_generic_pair_path():
    obj, p, n, owner = _objective_setup(True)
    generic, _, _, _ = _objective_setup(True)
    generic._owner_sums = None  # per-landmark pairs, summed by the ownership matrix
    assert obj._owner_sums is not None
    a, b = obj.ascent(p, n, owner, obj.barriers(p)), generic.ascent(p, n, owner, generic.barriers(p))
    np.testing.assert_allclose(a.grad, b.grad, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.gamma_i, b.gamma_i, rtol=1e-12)
    assert np.array_equal(a.perceived, b.perceived) and np.array_equal(a.counts, b.counts)


@pytest.mark.parametrize("jit", ["0", "1"])
def test_barriers_with_cached_bounds_match_a_fresh_objective_along_a_walk(jit, monkeypatch):
    """Distance lower bounds and the landmark candidates reused within a motion margin
    give exactly the terms of an objective that has never seen the agents before, for
    small steps, jumps and back-and-forth moves; the compiled terms equal the numpy ones."""
    rng = np.random.default_rng(3)
    monkeypatch.setenv("PLANNER_JIT", jit)
    obj, p0, n, owner = _objective_setup(True)
    offset = np.zeros_like(p0)
    engaged = 0
    for k in range(60):
        # A walk around the start (where every barrier is engaged), with some jumps.
        offset = 0.8 * offset + rng.normal(size=p0.shape) * (0.4 if k % 10 == 0 else 0.03)
        p = p0 + offset
        monkeypatch.setenv("PLANNER_JIT", "0")  # the reference: numpy, no cached bounds
        fresh, _, _, _ = _objective_setup(True)
        monkeypatch.setenv("PLANNER_JIT", jit)
        a, b = obj.barriers(p), fresh.barriers(p)
        engaged += bool(b.static_phi.any())
        for name in ("static_phi", "static_grad", "pair_grad", "step_room"):
            # Summation order differs between the paths: rounding relative to the largest term.
            scale = float(np.max(np.abs(getattr(b, name)), where=np.isfinite(getattr(b, name)), initial=1.0))
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-14 * scale, err_msg=name)
        assert a.pair_phi == pytest.approx(b.pair_phi, rel=1e-12)
        assert a.active or not (b.static_phi.any() or b.pair_phi or np.isfinite(b.step_room).any())
    assert engaged >= 30  # most steps near a body


# --------------------------------------------------------------------------- handover


def test_handover_never_decreases_gamma():
    rng = np.random.default_rng(11)
    model = Footprint6(D=1.0, gamma=1.0)
    q = rng.normal(size=(60, 3))
    m = _unit(rng.normal(size=(60, 3)))
    obj = CoverageObjective(q, m, model)
    total_moved = 0
    for trial in range(20):
        p = rng.normal(size=(4, 3)) * 2
        n = _unit(rng.normal(size=(4, 3)))
        owner = rng.integers(0, 4, len(q))
        cols, F = obj.dense(p, n)
        for i in range(4):
            for j in range(4):
                if i == j:
                    continue
                before = _gamma(obj, p, n, owner)
                new, moved, gain = handover(owner, F, cols, i, j)
                after = _gamma(obj, p, n, new)
                # Lemma 6.2: the jump equals the gain and is >= 0 (> 0 when something moved).
                assert after - before == pytest.approx(gain, rel=1e-9, abs=1e-9)
                assert gain >= 0 and (gain > 0) == (len(moved) > 0)
                # Exactly the landmarks of i that j perceives strictly better moved to j.
                expect = np.flatnonzero((owner == i) & (F[j] > F[i]))
                np.testing.assert_array_equal(np.sort(moved), expect)
                assert np.all(new[moved] == j)
                untouched = np.setdiff1d(np.arange(len(q)), moved)
                np.testing.assert_array_equal(new[untouched], owner[untouched])
                # A second handover between the same pair moves nothing.
                assert len(handover(new, F, cols, i, j)[1]) == 0
                total_moved += len(moved)
                owner = new
    assert total_moved > 50  # the test exercised real transfers


@pytest.mark.parametrize("with_surface", [False, True])
def test_objective_handover_equals_the_dense_handover(with_surface):
    """The pairwise handover (only the giver's landmarks, seen by giver and recipient)
    moves the same landmarks with the same gain as the one on the full perception."""
    obj, p, n, owner = _objective_setup(with_surface)
    cols, F = obj.dense(p, n)
    moved = 0
    for giver, recipient in [(0, 1), (1, 2), (2, 0), (0, 2), (1, 0)]:
        expected = handover(owner, F, cols, giver, recipient)
        got = obj.handover(p, n, owner, giver, recipient)
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])
        assert got[2] == expected[2] >= 0
        moved += len(got[1])
        owner = got[0]
    assert moved > 0


# --------------------------------------------------------------------------- flow and trigger


def test_gamma_nondecreasing_along_flow_and_jumps(planar_small):
    run, _ = planar_small
    assert len(run.handovers) >= 2
    # Integration error: largest drop of Gamma over one Euler step, relative to |Gamma|.
    assert run.max_flow_drop <= 1e-9
    # Jumps (lemma 6.2) are never negative and the recorded series is nondecreasing.
    assert run.min_jump >= 0
    assert all(h["gain"] > 0 for h in run.handovers)
    assert np.all(np.diff(run.gamma) >= -1e-9 * np.abs(run.gamma[1:]))
    assert run.gamma[-1] > 0.1 * run.gamma[0]  # negative values: a real improvement
    # Gamma is the sum of the per-agent shares (no barriers here).
    np.testing.assert_allclose(run.gamma, run.gamma_per_agent.sum(axis=1), rtol=1e-12)


def test_communication_instants_respect_eps_t_and_cycle_recipients(planar_small):
    run, _ = planar_small
    eps_t = 0.5
    n_agents = run.p.shape[1]
    assert len(run.communications) > 10
    for i in range(n_agents):
        mine = [c for c in run.communications if c["from"] == i]
        times = np.array([c["t"] for c in mine])
        if len(times) == 0:
            continue
        assert times[0] >= eps_t - 1e-9
        assert np.all(np.diff(times) >= eps_t - 1e-9)
        # Recipients go round the other agents in cyclic order.
        expected = [(i + 1 + k % (n_agents - 1)) % n_agents for k in range(len(mine))]
        assert [c["to"] for c in mine] == expected
    # Instants are distinct for the whole network (assumption 6.2 (i)): serialised events
    # within one step are ordered, never simultaneous for the same pair.
    keys = [(c["t"], c["from"]) for c in run.communications]
    assert len(keys) == len(set(keys))


def test_vehicle_limits_hold(planar_small):
    run, (_, _, _, vehicle) = planar_small
    dt = np.diff(run.t)
    speed = np.linalg.norm(np.diff(run.p, axis=0), axis=2) / dt[:, None]
    assert speed.max() <= vehicle.v_max * (1 + 1e-9)
    cosang = np.clip(np.einsum("tik,tik->ti", run.n[1:], run.n[:-1]), -1, 1)
    assert (np.arccos(cosang) / dt[:, None]).max() <= vehicle.omega_max * (1 + 1e-6)
    np.testing.assert_allclose(np.linalg.norm(run.n, axis=2), 1.0, atol=1e-12)


def test_small_planar_run_ends_at_a_tessellation(planar_small):
    run, (q, m, model, _) = planar_small
    assert run.converged and run.t_converged is not None
    assert run.residuals.misassigned == 0
    assert run.residuals.grad_position_per_landmark <= 1e-3
    assert run.residuals.grad_orientation_per_landmark <= 1e-3
    # Every agent ends up owning landmarks (starting from one owner for all).
    assert np.all(np.bincount(run.owner, minlength=3) > 0)
    assert np.all(run.owner_initial == 0)


# --------------------------------------------------------------------------- Voronoi residuals


def test_voronoi_measure_is_zero_on_a_tessellation_and_not_on_perturbed_ones():
    # Three landmarks on three faces of a box, each owned by an agent at its optimal pose.
    model = Footprint6(D=1.0, gamma=1.0)
    q = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.5]])
    m = np.eye(3)
    p, n = model.optimal_pose(q, m)
    owner = np.arange(3)
    res = voronoi_residuals(p, n, q, m, owner, model)
    assert res.misassigned == 0
    assert res.grad_position.max() < 1e-12 and res.grad_orientation.max() < 1e-12
    assert res.is_tessellation(tol_position=1e-9, tol_orientation=1e-9)

    moved = p.copy()
    moved[0] += [0.2, 0.1, 0.0]
    r = voronoi_residuals(moved, n, q, m, owner, model)
    assert r.grad_position[0] > 0.1 and not r.is_tessellation(tol_position=1e-3, tol_orientation=1e-3)

    turned = n.copy()
    turned[1] = _unit(n[1] + [0.2, 0.0, 0.1])
    r = voronoi_residuals(p, turned, q, m, owner, model)
    assert r.grad_orientation[1] > 0.1 and r.grad_position[0] < 1e-12

    swapped = owner.copy()
    swapped[[0, 1]] = [1, 0]
    r = voronoi_residuals(p, n, q, m, swapped, model)
    assert r.misassigned == 2


def test_voronoi_measure_on_a_simulated_tessellation(planar_small):
    run, (q, m, model, _) = planar_small
    p, n = run.p[-1], run.n[-1]
    res = voronoi_residuals(p, n, q, m, run.owner, model)
    assert res.misassigned == 0 and res.grad_position_per_landmark <= 1e-3
    rng = np.random.default_rng(0)
    p2 = p + 0.3 * _unit(rng.normal(size=p.shape))
    res2 = voronoi_residuals(p2, n, q, m, run.owner, model)
    # Clearly away from one: orders of magnitude above the tolerance.
    assert res2.grad_position_per_landmark > 0.1
    owner2 = run.owner.copy()
    owner2[: len(q) // 2] = (owner2[: len(q) // 2] + 1) % 3
    assert voronoi_residuals(p, n, q, m, owner2, model).misassigned > 0


# --------------------------------------------------------------------------- barriers


def _approach_face(span=0.2, **config):
    """One agent climbing towards a patch of landmarks on the +x face of a unit box; the
    footprint's optimal standoff D = 0.15 m is closer than the clearance."""
    q, m = _face_landmarks(5, span=span)
    surface = _box_surface()
    model = Footprint6(D=0.15, gamma=1.0)
    vehicle = VehicleLimits(v_max=1.0, omega_max=1.0, min_clearance=0.6, min_separation=0.0)
    params = dict(t_final=15.0, dt=0.02, agent_barrier=False, stop_when_converged=False)
    params.update(config)
    run = simulate(
        q,
        m,
        np.array([[2.5, 0.2, 0.1]]),
        np.array([[-1.0, 0.0, 0.0]]),
        model,
        CoverageConfig(**params),
        vehicle=vehicle,
        surface=surface,
    )
    return run, surface, vehicle


def test_surface_barrier_keeps_the_clearance():
    free, surface, vehicle = _approach_face(surface_barrier=False)
    d_free = surface.distance(free.p[:, 0]).min()
    assert d_free < 0.5 * vehicle.min_clearance  # without the barrier it goes in
    safe, surface, vehicle = _approach_face(surface_barrier=True, surface_barrier_radius=0.5)
    d_safe = surface.distance(safe.p[:, 0]).min()
    assert d_safe >= vehicle.min_clearance - 1e-6
    assert safe.min_surface_distance >= vehicle.min_clearance - 1e-6
    assert safe.max_flow_drop <= 1e-9  # still a monotone climb


def test_landmark_bodies_keep_the_agent_off_the_structure():
    free, surface, _ = _approach_face(surface_barrier=False)
    assert free.min_landmark_distance < 0.3
    run, surface, _ = _approach_face(surface_barrier=False, landmark_barrier=True, landmark_barrier_radius=0.8)
    assert run.min_landmark_distance > 0.6
    assert not surface.inside(run.p[:, 0]).any() and surface.distance(run.p[:, 0]).min() > 0.3
    assert run.max_flow_drop <= 1e-9


def _two_agents_one_spot(agent_barrier: bool, shape: str = "c1"):
    """Two agents without communication (eps_t beyond the horizon) each owning half of a
    landmark cluster: their optimal poses coincide."""
    q, m = _face_landmarks(4, span=0.2)
    model = Footprint6(D=1.0, gamma=1.0)
    vehicle = VehicleLimits(v_max=1.0, omega_max=1.0, min_clearance=0.0, min_separation=0.5)
    owner = np.arange(len(q)) % 2
    config = CoverageConfig(
        t_final=12.0,
        dt=0.02,
        eps_t=100.0,
        surface_barrier=False,
        agent_barrier=agent_barrier,
        agent_barrier_radius=0.5,
        barrier_shape=shape,
        stop_when_converged=False,
    )
    starts = np.array([[2.0, 1.5, 0.0], [2.0, -1.5, 0.0]])
    return simulate(q, m, starts, np.tile([-1.0, 0, 0], (2, 1)), model, config, vehicle=vehicle, owner=owner), vehicle


def test_agent_barrier_keeps_uavs_apart():
    free, vehicle = _two_agents_one_spot(False)
    assert free.min_separation < 0.1  # they would meet
    run, vehicle = _two_agents_one_spot(True)
    assert run.min_separation >= vehicle.min_separation - 1e-9
    d = np.linalg.norm(run.p[:, 0] - run.p[:, 1], axis=1)
    assert d.min() >= vehicle.min_separation - 1e-9
    # Gamma of (6.36), pair barrier included, is still nondecreasing along the flow.
    assert run.max_flow_drop <= 1e-9


@pytest.mark.parametrize("case", ["planar", "surface", "pairs"])
def test_compiled_kernels_give_the_numpy_run(case, monkeypatch):
    """With numba the footprint sums, controls and flow step are compiled kernels; they
    compute the same run as the numpy path (same communications and partition, Gamma
    history to rounding), also with every barrier engaged."""

    def run(jit):
        monkeypatch.setenv("PLANNER_JIT", jit)
        if case == "planar":
            return _small_planar_run(t_final=20.0)[0]
        if case == "surface":
            return _approach_face(
                surface_barrier=True, surface_barrier_radius=0.5, landmark_barrier=True, landmark_barrier_radius=0.8
            )[0]
        return _two_agents_one_spot(True)[0]

    numpy_run, compiled_run = run("0"), run("1")
    assert [(c["t"], c["from"], c["to"], c["count"]) for c in compiled_run.communications] == [
        (c["t"], c["from"], c["to"], c["count"]) for c in numpy_run.communications
    ]
    assert np.array_equal(compiled_run.owner, numpy_run.owner)
    np.testing.assert_allclose(compiled_run.gamma, numpy_run.gamma, rtol=1e-12)
    # Summation order differs (rounding ~1e-16); the stiff inter-UAV barrier amplifies it
    # to ~1e-9 m over the run: 10 nm is far below any tolerance of the planner.
    np.testing.assert_allclose(compiled_run.p, numpy_run.p, rtol=0, atol=1e-8)
    np.testing.assert_allclose(compiled_run.n, numpy_run.n, rtol=0, atol=1e-8)
    if case == "planar":
        assert len(numpy_run.handovers) > 0  # the comparison covers handovers


@pytest.mark.skipif(not jit_enabled(), reason="numba not installed")
@pytest.mark.parametrize("case", ["thesis", "records", "floor"])
def test_plain_steps_in_one_call_give_the_loops_run_to_the_bit(case, monkeypatch):
    """The steps where only the flow happens run in one compiled call
    (step_kernels.PlainSteps); the run is the loop's bit for bit: records, per-step Gamma,
    communications, partition, separation. "thesis" is section 6.9's scenario (6,000
    steps), "records" the small planar set-up recording every 0.1 s with a progress
    listener and a stop request, "floor" agents flying down onto a floor they may not
    cross."""
    monkeypatch.setenv("PLANNER_JIT", "1")
    q, m = _grid(10, side=6.0)
    vehicle = VehicleLimits(v_max=2.0, omega_max=1.0, min_clearance=0.0, min_separation=0.0)

    def run(plain: bool):
        calls = []
        real = step_kernels.PlainSteps.run

        def counted(self, *args):
            calls.append(1)
            return real(self, *args)

        with monkeypatch.context() as patch:
            patch.setattr(step_kernels.PlainSteps, "run", counted)
            if not plain:
                patch.setattr(step_kernels.PlainSteps, "for_run", classmethod(lambda cls, *a: None))
            if case == "thesis":
                result = run_plan(load_scenario(SCENARIOS / "thesis_ch6_planar.json"))
                return result, bool(calls)
            if case == "records":
                q8, m8 = _grid()
                starts = np.array([[0.0, 0.3, 0.0], [0.0, 0.1, 0.0], [0.0, -0.1, 0.0]])
                config = CoverageConfig(
                    t_final=20.0, dt=0.02, initial_assignment="single", eps_t=0.5, surface_barrier=False,
                    agent_barrier=False, landmark_barrier=False, record_every_s=0.1, progress_every_s=0.5,
                    gain_position=3.0, gain_orientation=3.0,
                )  # fmt: skip
                events: list = []
                out = simulate(
                    q8, m8, starts, np.tile([1.0, 0.0, 0.0], (3, 1)), Footprint6(D=0.5, gamma=0.0), config,
                    vehicle=vehicle, progress=events.append, should_stop=lambda: False,
                )  # fmt: skip
                out.progress_t = [e["t"] for e in events]
                return out, bool(calls)
            starts = np.array([[0.0, 0.5, 1.0], [0.0, -0.5, 1.0], [0.5, 0.0, 1.2]])
            dirs = np.tile([0.0, 0.0, -1.0], (3, 1))
            config = CoverageConfig(
                t_final=15.0, dt=0.02, initial_assignment="single", eps_t=0.5, surface_barrier=False,
                agent_barrier=False, landmark_barrier=False, record_every_s=0.1,
            )  # fmt: skip
            out = simulate(q, m, starts, dirs, Footprint6(D=0.5, gamma=0.0), config, vehicle=vehicle, floor=0.9)
            return out, bool(calls)

    (plain, used), (loop, unused) = run(True), run(False)
    assert used and not unused
    if case == "thesis":
        assert len(plain.trajectories) == len(loop.trajectories) == 4
        for a, b in zip(plain.trajectories, loop.trajectories):
            assert np.array_equal(a.p, b.p) and np.array_equal(a.n, b.n) and np.array_equal(a.t, b.t)
        assert plain.extra["handovers"] == loop.extra["handovers"] and len(plain.extra["handovers"]) > 0
        assert plain.t_complete == loop.t_complete
        return
    for name in ("t", "gamma", "gamma_per_agent", "gamma_coverage", "p", "n", "owner"):
        assert np.array_equal(getattr(plain, name), getattr(loop, name)), name
    assert np.array_equal(plain.step_gamma_before, loop.step_gamma_before)
    assert np.array_equal(plain.step_gamma_after, loop.step_gamma_after)
    assert plain.communications == loop.communications and plain.handovers == loop.handovers
    assert plain.min_separation == loop.min_separation and plain.t_converged == loop.t_converged
    assert len(plain.communications) > 0
    if case == "records":
        assert plain.progress_t == loop.progress_t and len(plain.progress_t) == 42  # every 0.5 s, and the end
    if case == "floor":
        assert plain.p[:, :, 2].min() >= 0.9 - 1e-12 and plain.p[0, :, 2].min() > 0.95  # it flew down to it


def test_seed_barrier_kink_gives_a_bounded_integration_error():
    # The seed's barrier (6.32) has a slope jump 2/rho^3 at the radius: a step entering the
    # zone can lower Gamma by at most weight * 2/rho^3 * (the distance the pair closes in
    # one step, <= 2 v_max dt). The C^1 default has no such drop.
    seed, vehicle = _two_agents_one_spot(True, shape="seed")
    drop = np.max(seed.step_gamma_after[:-1] - seed.step_gamma_before[1:])
    rho, dt = 0.5, 0.02
    assert 0 < drop <= 2 / rho**3 * 2 * vehicle.v_max * dt
    assert seed.min_separation >= vehicle.min_separation - 1e-9
    smooth, _ = _two_agents_one_spot(True)
    assert np.max(smooth.step_gamma_after[:-1] - smooth.step_gamma_before[1:]) <= 1e-12 * abs(smooth.gamma[-1])


def test_agent_inside_a_zone_can_leave_it():
    # Starts closer than min_separation: the projection must not freeze them forever.
    q, m = _face_landmarks(3)
    model = Footprint6(D=1.0, gamma=1.0)
    vehicle = VehicleLimits(v_max=1.0, min_clearance=0.0, min_separation=1.0)
    config = CoverageConfig(
        t_final=3.0, eps_t=100.0, surface_barrier=False, agent_barrier_radius=0.5, stop_when_converged=False
    )
    starts = np.array([[2.0, 0.1, 0.0], [2.0, -0.1, 0.0]])
    run = simulate(
        q, m, starts, np.tile([-1.0, 0, 0], (2, 1)), model, config, vehicle=vehicle, owner=np.arange(len(q)) % 2
    )
    d = np.linalg.norm(run.p[:, 0] - run.p[:, 1], axis=1)
    assert d[-1] >= vehicle.min_separation


# --------------------------------------------------------------------------- other models, bad input


def test_runs_with_the_camera_model_and_culling():
    q, m = _face_landmarks(6, half=2.0)
    surface = SurfaceQuery.from_mesh(*(lambda b: (b.vertices, b.faces))(trimesh.creation.box(extents=(4, 4, 4))))
    model = make_perception({"model": "camera", "standoff_m": 3.0, "occlusion": False}, surface=surface)
    vehicle = VehicleLimits(v_max=1.0, min_clearance=1.0, min_separation=1.0)
    starts = np.array([[6.0, 1.5, 0.0], [6.0, -1.5, 0.0]])
    config = CoverageConfig(t_final=10.0, eps_t=1.0, eps_v=0.2, eps_omega=0.2, stop_when_converged=False)
    run = simulate(q, m, starts, np.tile([-1.0, 0, 0], (2, 1)), model, config, vehicle=vehicle, surface=surface)
    assert run.gamma_coverage[-1] > run.gamma_coverage[0] > 0
    assert run.max_flow_drop <= 1e-9 and run.min_jump >= 0
    assert run.min_surface_distance >= vehicle.min_clearance - 1e-6


def test_bad_inputs_raise_clear_errors():
    q, m = _grid(3)
    model = Footprint6()
    with pytest.raises(ValueError, match="starts"):
        simulate(q, m, np.zeros((2, 2)), np.zeros((2, 3)), model)
    with pytest.raises(ValueError, match="directions"):
        simulate(q, m, np.ones((2, 3)), np.zeros((2, 3)), model)
    with pytest.raises(ValueError, match="owner"):
        simulate(q, m, np.ones((2, 3)), np.ones((2, 3)), model, owner=np.full(len(q), 5))
    with pytest.raises(ScenarioError, match="initial_agent"):
        simulate(
            q, m, np.ones((2, 3)), np.ones((2, 3)), model, CoverageConfig(initial_assignment="single", initial_agent=2)
        )
    with pytest.raises(ScenarioError, match="dt"):
        CoverageConfig(dt=0.0).validate()


# --------------------------------------------------------------------------- thesis scenarios


@pytest.fixture(scope="module")
def scenario_results():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run_plan(load_scenario(SCENARIOS / f"thesis_ch6_{name}.json"))
        return cache[name]

    return get


def test_planar_scenario_ends_at_a_generalized_voronoi_tessellation(scenario_results):
    r = scenario_results("planar")
    assert r.n_landmarks == 625 and len(r.agents) == 4
    assert r.extra["initial_partition_counts"] == [625, 0, 0, 0]
    res = r.extra["voronoi_residuals"]
    tol = r.extra["voronoi_tolerances"]
    assert r.completed and r.extra["converged"]
    assert res["misassigned"] == 0
    assert res["grad_position_per_landmark"] <= tol["grad_position_per_landmark"] == 1e-3
    assert res["grad_orientation_per_landmark"] <= tol["grad_orientation_per_landmark"] == 1e-3
    g = np.asarray(r.history["gamma"])
    assert np.all(np.diff(g) >= -1e-9 * np.abs(g[1:]))
    assert r.extra["max_flow_drop_relative"] <= 1e-9
    assert r.extra["min_handover_gain"] > 0
    assert all(np.bincount(r.extra["partition"], minlength=4) > 0)


def test_cylinder_scenario_converges_without_collisions(scenario_results):
    r = scenario_results("cylinder")
    sc = load_scenario(SCENARIOS / "thesis_ch6_cylinder.json")
    assert r.extra["converged"] and r.extra["voronoi_residuals"]["misassigned"] == 0
    assert r.min_separation_m >= sc.vehicle.min_separation
    assert min(a["min_clearance_m"] for a in r.agents) >= sc.vehicle.min_clearance
    # The landmark bodies (B_i = all landmarks) were engaged on the way and kept it off.
    rho = sc.section("coverage")["landmark_barrier_radius"]
    assert sc.vehicle.min_clearance < r.extra["min_landmark_distance_m"] < rho
    g = np.asarray(r.history["gamma"])
    assert np.all(np.diff(g) >= -1e-9 * np.abs(g[1:]))
    assert r.extra["max_flow_drop_relative"] <= 1e-9
    # The thesis' final snapshot: agents spread around the structure, one above it.
    stations = np.array([s["p"] for s in r.extra["stations"]])
    assert len(stations) == 4
    assert np.linalg.norm(stations[:, None] - stations[None], axis=2)[np.triu_indices(4, 1)].min() > 1.0


def test_experiment_scenario_gives_two_stations(scenario_results, tmp_path):
    r = scenario_results("experiment")
    assert r.completed and len(r.extra["stations"]) == 2
    p = np.array([s["p"] for s in r.extra["stations"]])
    n = np.array([s["n"] for s in r.extra["stations"]])
    # Opposite sides of the cylinder, about D = 1.3 m from its axis, looking at it, at
    # landmark height (seed: (0, 1.3, 0.68) and (0.5, -1.7, 0.8)).
    radial = np.linalg.norm(p[:, :2], axis=1)
    assert np.all((radial > 1.0) & (radial < 1.8))
    assert np.all((p[:, 2] > 0.5) & (p[:, 2] < 1.1))
    assert np.dot(p[0, :2], p[1, :2]) < 0
    assert np.all(np.einsum("ij,ij->i", n[:, :2], -p[:, :2] / radial[:, None]) > 0.9)


def test_result_contract_round_trip_and_missions(scenario_results, tmp_path):
    from planner.geometry.structure import load_structure
    from planner.mission import WAYPOINT_KINDS, build_missions, mission_config_for, validate_missions

    r = scenario_results("experiment")
    write_result(r, tmp_path)
    summary, trajectories = read_result(tmp_path)
    assert summary["planner"] == "coverage"
    h = summary["history"]
    assert len(h["t"]) == len(h["gamma"]) == len(h["gamma_per_agent"]) and len(h["gamma_per_agent"][0]) == 2
    assert {"handovers", "partition", "voronoi_residuals", "stations"} <= set(summary)
    assert len(summary["partition"]) == summary["n_landmarks"]
    for a in summary["agents"]:
        assert {"id", "cloud_accesses", "path_length_m", "flight_time_s", "min_clearance_m"} <= set(a)
    # One surveillance mission per UAV: to the station (transit), hold, back (transit).
    assert len(trajectories) == 2
    for i, tr in enumerate(trajectories):
        station = np.array(summary["stations"][i]["p"])
        hold = np.flatnonzero(tr.mode == HOLD)
        assert len(hold) == 2 and np.allclose(tr.p[hold], station)
        assert tr.t[hold[1]] - tr.t[hold[0]] == pytest.approx(60.0)
        assert np.all(tr.mode[: hold[0]] == TRANSIT) and np.all(tr.mode[hold[1] + 1 :] == TRANSIT)
        np.testing.assert_allclose(tr.p[0], tr.p[-1])  # back where it started
        assert np.all(np.diff(tr.t) > 0)
        assert tr.contributing[hold].all() and tr.contributing.sum() == 2
    # The export pipeline turns them into complete, valid flights.
    surface = load_structure(summary["structure_file"]).surface_query()
    missions = build_missions(summary, trajectories, surface)
    validate_missions(missions, surface, mission_config_for(summary["scenario"]))
    for i, mission in enumerate(missions):
        kinds = [WAYPOINT_KINDS[k] for k in mission.kind]
        assert kinds[:2] == ["home", "takeoff"] and kinds[-1] == "land"
        station = np.array(summary["stations"][i]["p"])
        assert np.linalg.norm(mission.p - station, axis=1).min() < 1e-6
        assert mission.photo.sum() >= 1


def test_cli_plan_runs_a_scenario_and_rejects_bad_input(tmp_path):
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "planner.cli",
        "plan",
        str(SCENARIOS / "thesis_ch6_experiment.json"),
        "--out",
        str(out),
        "--quiet",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "result.json").read_text())
    assert summary["planner"] == "coverage" and summary["completed"] is True
    assert (out / "agent_0.csv").is_file() and (out / "agent_1.npz").is_file()

    data = json.loads((SCENARIOS / "thesis_ch6_experiment.json").read_text())
    data["structure"]["path"] = str(SCENARIOS.parent / "thesis_cylinder_experiment.stl")
    data["coverage"] = {"dt": -1.0}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    done = subprocess.run(
        [sys.executable, "-m", "planner.cli", "plan", str(path), "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "coverage.dt" in lines[0] and "Traceback" not in done.stderr


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"speed": 1}, "coverage.speed"),
        ({"initial_assignment": "random"}, "coverage.initial_assignment"),
        ({"initial_assignment": "single", "initial_agent": 5}, "coverage.initial_agent"),
        ({"eps_t": 0}, "coverage.eps_t"),
    ],
)
def test_bad_coverage_sections_name_the_field(bad, field):
    data = json.loads((SCENARIOS / "thesis_ch6_experiment.json").read_text())
    data["structure"]["path"] = str(SCENARIOS.parent / "thesis_cylinder_experiment.stl")
    data["coverage"] = bad
    data["landmarks"] = {"count": 20}
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        run_plan(load_scenario(data))


def test_progress_events_and_cancellation():
    q, m = _grid(4)
    model = Footprint6(D=0.5, gamma=0.0)
    events = []
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] > 20  # cancel after 20 record instants

    config = CoverageConfig(t_final=30.0, progress_every_s=0.5, stop_when_converged=False)
    run = simulate(
        q,
        m,
        np.array([[0.0, 0.2, 0.0], [0.0, -0.2, 0.0]]),
        np.tile([1.0, 0, 0], (2, 1)),
        model,
        config,
        vehicle=VehicleLimits(min_clearance=0.0, min_separation=0.0),
        progress=events.append,
        should_stop=stop,
    )
    assert run.stopped and run.t[-1] < 30.0
    assert len(events) >= 3
    e = events[-1]
    assert {"t", "coverage_fraction", "gamma", "gamma_per_agent", "agents", "cloud_accesses", "landmark_owner"} <= set(
        e
    )
    assert len(e["agents"]) == 2 and len(e["landmark_owner"]) == len(q)
    assert all(e1["t"] <= e2["t"] for e1, e2 in zip(events, events[1:]))
    json.dumps(events)  # plain JSON for the event stream


def test_bounded_model_out_of_range_is_not_reported_complete():
    scenario = load_scenario(
        {
            "planner": "coverage",
            "structure": {"path": str(REPO / "assets" / "thesis_cylinder.stl")},
            "agents": {"starts": [[10.0, 0.0, 0.5], [-10.0, 0.0, 0.5]]},
            "landmarks": {"count": 100},
            "vehicle": {"min_clearance": 0.3, "min_separation": 0.5},
            "perception": {"model": "camera", "standoff_m": 1.0, "occlusion": False},
            "coverage": {"t_final": 2.0},
        }
    )
    r = run_plan(scenario)
    assert r.completed is False and r.t_complete is None
    assert "within range" in r.extra["warnings"][0]


def test_idle_agents_out_of_camera_range_approach_and_then_climb():
    """Ground starts far from the structure: nothing in the camera's range, so no gradient.
    The agents seek a view pose of their nearest landmark, then the flow takes over; Γ never
    drops and clearance holds. With seeking off they stay put."""
    doc = {
        "planner": "coverage",
        "structure": {"path": str(REPO / "assets" / "thesis_cylinder.stl")},
        "agents": {"starts": [[6.0, 0.0, 0.5], [-6.0, 0.0, 0.5]]},
        "landmarks": {"count": 100, "seed": 0},
        "vehicle": {"v_max": 1.0, "min_clearance": 0.3, "min_separation": 0.5},
        "perception": {"model": "camera", "standoff_m": 1.0, "occlusion": False},
        "coverage": {"t_final": 30.0, "stop_when_converged": False},
    }
    seeking = run_plan(load_scenario(doc))
    still = run_plan(load_scenario({**doc, "coverage": {**doc["coverage"], "seek_when_idle": False}}))
    for r in (seeking, still):
        assert r.planner == "coverage"
    g_seek = np.asarray(seeking.history["gamma_per_agent"])
    g_still = np.asarray(still.history["gamma_per_agent"])
    assert np.all(g_still == 0.0) and "within range" in still.extra["warnings"][0]
    assert np.all(g_seek[-1] > 0.0)  # both UAVs now see their landmarks
    gamma = np.asarray(seeking.history["gamma"])
    assert np.all(np.diff(gamma) >= -1e-9 * max(1.0, np.abs(gamma).max()))
    start = np.array(doc["agents"]["starts"])
    end = np.array([tr.p[np.argmax(tr.mode == MODE_NAMES.index("hold"))] for tr in seeking.trajectories])
    assert np.all(np.linalg.norm(end[:, :2], axis=1) < 0.165 + 2.0)  # within the camera's range of the cylinder
    assert np.all(np.linalg.norm(end - start, axis=1) > 3.0)
    assert all(a["min_clearance_m"] >= 0.3 - 0.05 for a in seeking.agents)


def test_no_step_goes_below_the_floor():
    # Landmarks on the ground looking up pull the camera down towards its 0.5 m standoff; with
    # the floor of the safe set at 1 m (declared ground + min_agl) no sample goes lower.
    g = np.linspace(-0.5, 0.5, 5)
    q = np.array([[x, y, 0.0] for x in g for y in g])
    m = np.tile([0.0, 0.0, 1.0], (len(q), 1))
    model = Footprint6(D=0.5, gamma=0.0)
    vehicle = VehicleLimits(v_max=1.0, omega_max=1.0, min_clearance=0.0, min_separation=0.0)
    config = CoverageConfig(t_final=6.0, dt=0.02, surface_barrier=False, agent_barrier=False, stop_when_converged=False)
    start, axis = np.array([[0.3, 0.0, 1.5]]), np.array([[0.0, 0.0, -1.0]])
    free = simulate(q, m, start, axis, model, config, vehicle=vehicle)
    assert free.p[:, 0, 2].min() < 0.95  # the flow would go lower
    floored = simulate(q, m, start, axis, model, config, vehicle=vehicle, floor=1.0)
    assert floored.p[:, 0, 2].min() >= 1.0 - 1e-12
