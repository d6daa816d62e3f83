"""The travel-aware refinement of routed viewpoints
(:func:`planner.planners.viewpoints.pruning.refine_stops`): moves whose gain is known by
construction, and on random instances coverage at C* kept and the team's time never longer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from planner.planners.viewpoints.pruning import refine_stops
from planner.planners.viewpoints.setcover import shortest_dwells


def _leg_time(positions: np.ndarray, homes: np.ndarray):
    """Straight-line time at 1 m/s; node < 0 is home -1 - node."""

    def leg(a: int, b: int) -> float:
        pa = homes[-1 - a] if a < 0 else positions[a]
        pb = homes[-1 - b] if b < 0 else positions[b]
        return float(np.linalg.norm(pa - pb))

    return leg


def _team_time(routes, dwell_of: dict[int, float], leg) -> float:
    total = sum(dwell_of.values())
    for i, r in enumerate(routes):
        seq = [-1 - i, *r, -1 - i]
        total += sum(leg(a, b) for a, b in zip(seq[:-1], seq[1:]))
    return total


def test_a_detour_is_replaced_and_a_redundant_far_stop_dropped():
    # A sees landmarks 0 and 1, B (10 m off the line) landmark 2, C landmark 3, D (far)
    # landmark 1 again; B' on the line sees landmark 2 at half of B's perception.
    positions = np.array([[10.0, 0, 0], [10.0, 10, 0], [20.0, 0, 0], [15.0, 0, 0], [30.0, 10, 0]])
    per = np.zeros((5, 4))
    per[0, [0, 1]] = 1.0
    per[1, 2] = 1.0
    per[2, 3] = 1.0
    per[3, 2] = 0.5
    per[4, 1] = 1.0
    homes = np.zeros((1, 3))
    leg = _leg_time(positions, homes)
    refined = refine_stops(
        [[0, 1, 2, 4]], leg, sparse.csr_matrix(per), np.arange(4), 1.0, 3.0, positions=positions, homes=homes
    )
    assert refined is not None
    assert refined.routes == [[0, 3, 2]]
    assert refined.moves["drop"] == 1 and refined.moves["replace"] == 1
    dwell = dict(zip(refined.poses.tolist(), refined.dwell.tolist()))
    assert dwell[3] == pytest.approx(2.0, rel=2e-3) and dwell[0] == pytest.approx(1.0, rel=2e-3)
    assert (per[refined.poses].T @ refined.dwell >= 1.0).all()
    before = _team_time([[0, 1, 2, 4]], {0: 1.0, 1: 1.0, 2: 1.0, 4: 0.0}, leg)
    after = _team_time(refined.routes, dwell, leg)
    assert after < before - 10.0
    assert refined.gain_s == pytest.approx(before - after, abs=0.05)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_refinement_keeps_every_landmark_at_c_star_and_never_lengthens_the_team(seed):
    rng = np.random.default_rng(seed)
    V, M, N = 40, 60, 2
    positions = rng.uniform(0, 30, (V, 3))
    homes = rng.uniform(0, 30, (N, 3))
    # Each pose sees the landmarks near it, at a perception that falls with distance.
    spots = rng.uniform(0, 30, (M, 3))
    dist = np.linalg.norm(positions[:, None] - spots[None], axis=2)
    # (at least 0.35: one view within the longest hover brings a landmark to C*, margin included)
    per = np.where(dist < 9.0, np.clip(1.2 - dist / 9.0, 0.35, 1.0), 0.0)
    # A cover of the landmarks, routed in a random order over the two UAVs.
    stops = []
    left = np.ones(M, dtype=bool)
    for v in rng.permutation(V):
        if (per[v, left] > 0).any():
            stops.append(int(v))
            left &= per[v] == 0
        if not left.any():
            break
    rows = np.flatnonzero(per[stops].max(axis=0) > 0)
    routes = [stops[::2], stops[1::2]]
    leg = _leg_time(positions, homes)
    d0 = shortest_dwells(sparse.csr_matrix(per[stops]), rows, 1.0, 1.0 / 0.3)
    assert d0 is not None
    before = _team_time(routes, dict(zip(stops, d0.tolist())), leg)
    refined = refine_stops(routes, leg, sparse.csr_matrix(per), rows, 1.0, 1.0 / 0.3, positions=positions, homes=homes)
    assert refined is not None and sum(refined.moves.values()) > 0  # a random cover leaves room
    kept = sorted(v for r in refined.routes for v in r)
    assert kept == sorted(refined.poses.tolist()) and len(set(kept)) == len(kept)
    assert (per[refined.poses][:, rows].T @ refined.dwell >= 1.0 - 1e-9).all()
    assert (refined.dwell <= 1.0 / 0.3 + 1e-9).all()
    after = _team_time(refined.routes, dict(zip(refined.poses.tolist(), refined.dwell.tolist())), leg)
    assert after <= before + 1e-6
