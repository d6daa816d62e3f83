"""The compiled step kernels of the chapter 6 simulation, and :class:`PlainSteps`: runs of
whole steps in one compiled call while nothing but the flow happens.

:func:`planner.planners.coverage.run.simulate` is a Python loop over steps of 0.02 s (the
thesis' section 6.9 runs 6,000). Most steps only fly: controls, the Euler step, the UAV
distances and the owners' footprint sums -- four compiled calls and ~60 Python-level ones.
:func:`plain_steps_kernel` runs those steps back to back, with the same kernels in the same
order, and hands the loop back at the first step where anything else may happen (a record
instant that needs the convergence test, a progress instant, an agent ready to communicate,
the end), so the loop does those steps as before and the trajectories are the same to the bit
(``tests/planner/planners/test_coverage.py``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from planner._jit import compiled
from planner.perception.footprint6 import _owner_sums_kernel
from planner.planners.coverage.objective import _pair_distances_kernel

if TYPE_CHECKING:
    from planner.planners.coverage.objective import Ascent, CoverageObjective

__all__ = ["PlainSteps", "plain_steps_kernel"]


@compiled
def _controls_kernel(grad, perceived, gains, normalise, limits, step_room, cap, vn, rates):
    """Scalar version of :meth:`planner.planners.coverage.run._Controls.__call__` (compiled
    by numba): ``vn (N, 2, 3)`` and ``rates (N, 2)`` from ``grad (N, 2, 3)``. ``step_room``
    is inf without barriers, where ``min(v_max, inf)`` leaves the speed limit as it is."""
    for i in range(grad.shape[0]):
        divisor = max(perceived[i], 1) if normalise else 1
        for part in range(2):
            gain = gains[part] / divisor
            gx, gy, gz = grad[i, part, 0], grad[i, part, 1], grad[i, part, 2]
            norm = math.sqrt(gx * gx + gy * gy + gz * gz) * gain
            limit = limits[i, part]
            if part == 0:
                limit = min(limit, step_room[i] * cap)
            scale = min(limit / max(norm, 1e-300), 1.0)
            rates[i, part] = norm * scale
            factor = scale * gain
            vn[i, part, 0], vn[i, part, 1], vn[i, part, 2] = gx * factor, gy * factor, gz * factor


@compiled
def _advance_kernel(p, n, v, ndot, rates, dt, p_new, n_new):
    """Scalar version of :func:`planner.planners.coverage.run._advance` (compiled by numba)."""
    for i in range(p.shape[0]):
        rate = rates[i, 1]
        theta = rate * dt
        sin = math.sin(theta) / max(rate, 1e-300)
        cos = math.cos(theta)
        ox = n[i, 0] * cos + ndot[i, 0] * sin
        oy = n[i, 1] * cos + ndot[i, 1] * sin
        oz = n[i, 2] * cos + ndot[i, 2] * sin
        size = math.sqrt(ox * ox + oy * oy + oz * oz)
        n_new[i, 0], n_new[i, 1], n_new[i, 2] = ox / size, oy / size, oz / size
        for c in range(3):
            p_new[i, c] = p[i, c] + v[i, c] * dt


@compiled
def _gradients_within_kernel(grad, perceived, tol_position, tol_orientation):
    """Compiled :func:`planner.planners.coverage.run._gradients_within`."""
    for i in range(grad.shape[0]):
        divisor = max(perceived[i], 1)
        for part in range(2):
            gx, gy, gz = grad[i, part, 0], grad[i, part, 1], grad[i, part, 2]
            if math.sqrt(gx * gx + gy * gy + gz * gz) / divisor > (tol_position if part == 0 else tol_orientation):
                return False
    return True


@compiled
def plain_steps_kernel(
    p, n, sums, k, k_stop, record_every, visit_every, check_every, dt, first_comm, last_comm, eps_t,
    eps_v, eps_omega, tol_position, tol_orientation, gains, normalise, limits, cap, has_floor, floor, q, m,
    order, starts, D, alpha, beta, gamma, step_before, step_after, min_sep, rec_t, rec_gamma, rec_gi, rec_p,
    rec_n, recorded,
):  # fmt: skip  # pragma: no cover - compiled
    """Steps ``k, k + 1, ...`` of the flow while they are plain (see the module docstring):
    ``p, n (N, 3)`` the poses and ``sums (N, 8)`` the owners' footprint sums at them
    (updated in place), ``step_before,
    step_after`` the loop's per-step Gamma records (written), ``min_sep (1,)`` the smallest
    UAV distance so far (updated). A record instant (``k % record_every == 0``) is recorded
    into ``rec_t (R,)``, ``rec_gamma (R,)``, ``rec_gi (R, N)``, ``rec_p, rec_n (R, N, 3)``
    from ``recorded[0]`` on (updated) when the loop would make no convergence test there:
    its gradients not within ``tol_position, tol_orientation`` (def. 6.1 a-b; the run is
    then not converged: ``recorded[1]`` set to 1), or the run converged at an earlier
    instant (``recorded[1]`` 0 on entry: the loop's ``converged_at`` set, no handover
    since, the run not to stop at convergence) and ``k`` no partition check instant (``k %
    check_every``). Stops before step ``k_stop``, a record instant needing the test, a
    visit of the loop (``k % visit_every == 0``: progress, the stop request; 0: none) and
    an agent ready to communicate (6.23-6.24). Returns the first step not run."""
    N = p.shape[0]
    step_room = np.full(N, np.inf)
    grad, perceived = np.empty((N, 2, 3)), np.empty(N, np.int64)
    vn, rates = np.empty((N, 2, 3)), np.empty((N, 2))
    p_new, n_new, pair = np.empty((N, 3)), np.empty((N, 3)), np.empty((N, N))
    while k < k_stop and (visit_every == 0 or k % visit_every != 0):
        for i in range(N):
            for c in range(3):
                grad[i, 0, c], grad[i, 1, c] = sums[i, 1 + c], sums[i, 4 + c]
            perceived[i] = np.int64(sums[i, 7])
        _controls_kernel(grad, perceived, gains, normalise, limits, step_room, cap, vn, rates)
        t = k * dt
        if t - first_comm > 0:
            ready = False
            for i in range(N):
                ready |= rates[i, 0] < eps_v and rates[i, 1] < eps_omega and t - last_comm[i] > eps_t - 1e-9
            if ready:
                break
        tick = k % record_every == 0
        if tick and _gradients_within_kernel(grad, perceived, tol_position, tol_orientation):
            if recorded[1] != 0 or k % check_every == 0:
                break  # the convergence test (def. 6.1 c) is the loop's
        elif tick:
            recorded[1] = 1  # not converged here: the loop's converged_at becomes None
        total = 0.0
        for i in range(N):
            total += sums[i, 0]
        step_before[k] = step_after[k] = total
        if tick:
            r = recorded[0]
            rec_t[r], rec_gamma[r] = t, total
            for i in range(N):
                rec_gi[r, i] = sums[i, 0]
                for c in range(3):
                    rec_p[r, i, c], rec_n[r, i, c] = p[i, c], n[i, c]
            recorded[0] = r + 1
        _advance_kernel(p, n, vn[:, 0], vn[:, 1], rates, dt, p_new, n_new)
        for i in range(N):
            if has_floor:
                p_new[i, 2] = max(p_new[i, 2], min(floor, p[i, 2]))
            for c in range(3):
                p[i, c], n[i, c] = p_new[i, c], n_new[i, c]
        k += 1
        if N > 1:
            min_sep[0] = min(min_sep[0], _pair_distances_kernel(p, pair))
        _owner_sums_kernel(p, n, q, m, order, starts, D, alpha, beta, gamma, True, sums)
    return k


class Controls(Protocol):
    """What the plain steps read of the run's controls (``run._Controls``)."""

    gains: np.ndarray
    normalise: bool
    limits: np.ndarray
    cap: float
    compiled: bool


class PlainSteps:
    """:func:`plain_steps_kernel` for one run, or None from :meth:`for_run` when the run's
    steps are never plain: no compiled kernels, a model without compiled owner sums, a
    barrier, or a model that occludes (its visibility refreshes between steps). A model
    with compiled owner sums has an unbounded range, so no agent is ever idle (steered by
    ``run._Seek``) in these runs."""

    def __init__(self, objective: CoverageObjective, controls: Controls, floor: float | None):
        sums = objective._owner_sums
        assert sums is not None
        self._sums: Any = sums
        self._kernel = plain_steps_kernel.get()
        self._controls = (controls.gains, bool(controls.normalise), np.ascontiguousarray(controls.limits), controls.cap)
        self._floor = (floor is not None, 0.0 if floor is None else float(floor))

    @classmethod
    def for_run(cls, objective: CoverageObjective, controls: Controls, floor: float | None) -> PlainSteps | None:
        sums = objective._owner_sums
        if not (plain_steps_kernel.enabled and controls.compiled and getattr(sums, "compiled", False)):
            return None
        if objective.landmark_radius is not None or objective.surface is not None or objective.agent_radius is not None:
            return None
        if objective.occludes or objective.culled:
            return None
        return cls(objective, controls, floor)

    def run(
        self,
        p: np.ndarray,
        n: np.ndarray,
        asc: Ascent,
        k: int,
        k_stop: int,
        record_every: int,
        visit_every: int,
        check_every: int,
        converged: bool,
        dt: float,
        first_comm: float,
        last_comm: np.ndarray,
        eps: tuple[float, float, float],
        tol: np.ndarray,
        step_before: np.ndarray,
        step_after: np.ndarray,
        min_sep: float,
    ) -> tuple[int, np.ndarray, np.ndarray, float, list[tuple], bool]:
        """The plain steps from step ``k`` at poses ``p, n (N, 3)`` with ``asc`` their ascent
        (``eps``: the communication's ``eps_t, eps_v, eps_omega``; ``tol``: the gradient
        tolerances; ``check_every``: the partition test's instants; ``converged``: the run
        converged at an earlier record instant, no handover since, and goes on after
        convergence). Returns the first step not run, the poses then (new arrays), the
        smallest UAV distance so far, the records made, ``(t, Gamma, Gamma_i (N,), p (N,
        3), n (N, 3))`` each, and whether the run is still converged."""
        sums = self._sums
        q, m, order, starts = sums._q_rows, sums._m_rows, sums._order, sums._starts
        N = len(p)
        p, n = p.copy(), n.copy()
        out_sums = np.empty((N, 8))
        out_sums[:, 0] = asc.coverage_i
        out_sums[:, 1:7] = asc.grad.reshape(N, 6)
        out_sums[:, 7] = asc.perceived
        smallest = np.array([min_sep])
        size = (k_stop - k) // record_every + 1
        rec_t, rec_gamma, rec_gi = np.empty(size), np.empty(size), np.empty((size, N))
        rec_p, rec_n = np.empty((size, N, 3)), np.empty((size, N, 3))
        recorded = np.array([0, 0 if converged else 1], dtype=np.int64)
        k = self._kernel(
            p, n, out_sums, k, k_stop, record_every, visit_every, check_every, dt, first_comm,
            last_comm, *eps, float(tol[0]), float(tol[1]), *self._controls, *self._floor, q, m, order, starts,
            *sums._params, step_before, step_after, smallest, rec_t, rec_gamma, rec_gi, rec_p, rec_n, recorded,
        )  # fmt: skip
        records = [(rec_t[r], rec_gamma[r], rec_gi[r], rec_p[r], rec_n[r]) for r in range(int(recorded[0]))]
        return k, p, n, float(smallest[0]), records, bool(converged and recorded[1] == 0)
