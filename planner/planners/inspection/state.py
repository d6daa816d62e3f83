"""The state every part of :class:`~planner.planners.inspection.team.InspectionTeam` shares,
declared once for the type checker (the team's ``__init__`` sets every attribute).

``N`` agents, ``M`` landmarks. The team is built in layers: :class:`TeamState` (this module)
← switching (modes, targets, goal poses) ← motion (controls, safety) ← the team (stepping,
estimation, accesses).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # annotations only: the types the team is built with
    from planner.cloud.repository import CloudRepository
    from planner.geometry.neighbours import PointIndex
    from planner.geometry.roadmap import Roadmap
    from planner.geometry.surface import SurfaceQuery
    from planner.planners.inspection.config import InspectionConfig
    from planner.scenario import VehicleLimits

__all__ = ["TeamState"]


class TeamState:
    """Attributes of the team (see ``InspectionTeam.__init__`` for their meaning)."""

    # Problem.
    q: np.ndarray
    """(M, 3) landmark positions."""
    m: np.ndarray
    """(M, 3) landmark outward normals."""
    model: Any
    """The perception model (planner.perception interface)."""
    config: InspectionConfig
    vehicle: VehicleLimits
    surface: SurfaceQuery | None
    N: int
    M: int
    agent_ids: list[int]
    homes: np.ndarray
    """(N, 3) where finished agents return."""
    repository: CloudRepository
    floor: float | None
    band: tuple[float, float] | None
    goals: list[np.ndarray] | None
    varsigma_prime: float
    buffer: float
    d_safe: float
    """Clearance every sample keeps from the surface (with a surface), m."""
    sep_safe: float
    warnings: list[str]

    # Continuous state.
    t: float
    p: np.ndarray
    """(N, 3) positions."""
    n: np.ndarray
    """(N, 3) camera axes."""
    velocity: np.ndarray
    acceleration: np.ndarray

    # Discrete and estimation state.
    mode: np.ndarray
    e_hat: np.ndarray
    contrib: np.ndarray
    C: np.ndarray
    n_unfinished: np.ndarray
    rate: np.ndarray
    target_rate: np.ndarray
    contributing: np.ndarray
    contributed_total: np.ndarray
    target: np.ndarray
    _goal_next: np.ndarray
    from_list: np.ndarray
    goal_poses: tuple[np.ndarray, np.ndarray] | None
    plan_view: np.ndarray | None
    rotating: np.ndarray
    rot_axis: np.ndarray
    routes: list[np.ndarray | None]
    route_k: np.ndarray
    homing: np.ndarray
    stuck: np.ndarray
    sync_request: np.ndarray
    gave_up: np.ndarray
    pose_since: np.ndarray
    pose_limit: np.ndarray
    excluded: list[set[int]]
    done_t: np.ndarray
    landed_t: np.ndarray
    access_times: list[list[float]]
    gamma: np.ndarray | None

    # Target poses, culling and progress caches.
    p_star: np.ndarray
    n_star: np.ndarray
    _standoff: np.ndarray
    star_value: np.ndarray
    pose_failures: np.ndarray
    _star_tree: PointIndex
    _tree: PointIndex
    _roadmap: Roadmap | None
    _d_lb: np.ndarray
    _heading: np.ndarray
    _move_cache: Any
    """The compiled motion step (``compiled_move.CompiledMove``; None: the numpy one), set at
    the first step (typed loosely: that module types the team as this class)."""
    _line_search_limits: tuple[np.ndarray, np.ndarray] | None
    """The line search kernel's ``(lim, band)`` arrays (None: not built yet)."""
    goal_p: np.ndarray
    goal_n: np.ndarray
    _ring_views: dict[int, list]
    """Per landmark, the other views :meth:`SwitchingMixin._avoid_occupied_goal` considers:
    ``[positions (K, 3), axes (K, 3), in the pitch band (K,), perception (K,) or None]``."""
    _retarget_t: np.ndarray
    _others: np.ndarray | None
    _watch_goal: np.ndarray
    _watch_best: np.ndarray
    _watch_since: np.ndarray
    replans: np.ndarray
    _pair_model: Any
    """``(kind, params)`` of the compiled pair kernels for the model, or None."""
    _pair_kernels: Any
    _turn_kernel: Any
    _front_kernel: Any
    _coverage_kernel: Any
    _watch_kernel: Any
    _limit_controls_kernel: Any
    _refresh_kernel: Any
    _controls_kernel: Any
    """Compiled :func:`~planner.planners.inspection.kernels.turn_kernel`, or None (numpy path)."""
    """``(evaluate, line search)`` compiled dispatchers, or None (numpy path)."""

    if TYPE_CHECKING:  # the team's own method that motion calls

        def _pair_rates(
            self, row: np.ndarray, lm: np.ndarray, p: np.ndarray, n: np.ndarray, K: int, n_blocks: int = 1
        ) -> np.ndarray: ...
