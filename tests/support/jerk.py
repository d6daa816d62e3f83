"""Independent oracle of jerk-limited leg timing: ruckig's time-optimal 1-DOF profiles."""

from __future__ import annotations


def ruckig_time(L: float, v0: float, v1: float, v_max: float, a: float, j: float) -> float:
    """Time-optimal duration (s) of a straight leg of ``L`` m from ``v0`` to ``v1`` (zero
    acceleration at both ends) within ``v_max``, ``a`` and ``j``."""
    import ruckig

    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [float(v0)], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [float(L)], [float(v1)], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [float(v_max)], [float(a)], [float(j)]
    traj = ruckig.Trajectory(1)
    assert ruckig.Ruckig(1).calculate(inp, traj) == ruckig.Result.Working
    return traj.duration


def ruckig_leg_bound(L: float, v0: float, v1: float, cruise: float, a: float, j: float) -> float:
    """Shortest time (s) a leg flown from ``v0`` to ``v1`` at most at ``cruise`` can take.
    Time parametrisations put many exit speeds exactly at the edge of what the leg allows,
    where ruckig falls back to a longer profile: the leg is made 0.01 % longer (strictly
    feasible; the bound is lower by about that much) and the speed cap a touch above both ends."""
    return ruckig_time(L * (1 + 1e-4) + 1e-7, v0, v1, max(cruise, v0, v1) * (1 + 1e-6) + 1e-9, a, j)
