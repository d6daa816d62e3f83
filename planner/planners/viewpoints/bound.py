"""Lower bounds on the mission makespan (the time until the last UAV is home).

Two bounds, for two problems:

``lower_bound_s`` -- valid for **any** planner that brings every landmark of ``q`` to C*
with ``N`` UAVs starting and ending at their homes, whatever its poses and motion (the
same speed and acceleration limits). It is the larger of

- *reach*: the landmark that is hardest to reach. A UAV perceives landmark j only within
  ``d_max`` (the model's sensing radius) of it; the UAV that gives j the most coverage
  (at least C*/N) spends that long within reach and must fly out at least
  ``L = |home - q_j| - d_max`` and back. Projected on the line to j, out-and-back from rest
  with ``|a| <= a_max`` takes at least ``2 t_free(L)``, ``t_free`` the time from rest over
  ``L`` with any final speed. Bound: ``max_j (min_i 2 t_free(L_ij) + C*/N)``;
- *work*: perception is at most 1 per landmark and zero beyond the camera's reach, so a
  pose perceives at most ``k_max`` landmarks at once, ``k_max`` the most landmarks in a
  ball of the diameter of the region a pose can perceive (the camera's cone of half-angle
  ``h`` up to ``d_max``: diameter ``d_max max(1, 2 sin h)``; a ball of ``2 d_max``
  otherwise) around any landmark (bounded above by a cell count, :func:`most_within`). The team needs ``M C*`` of coverage in total:
  ``N T k_max >= M C*``.

``stop_and_shoot_bound_s`` -- valid for the problem the ``viewpoints`` planner solves
(coverage counted only while hovering at candidate viewpoints, one option's hover bringing
what it sees to C*; every leg from rest to rest, at least the rest-to-rest time of the
straight distance and at least the camera's turn at ``omega_max``). With
``viewpoints.summed_views`` (the default) a landmark's views add up instead (perception x
hover summed over the stops, views below the lowest level not counted, each stop hovering
at most the longest level's time): the cover part is then :func:`summed_hover_bound` and
the tour LP takes ``summed`` (see :func:`tour_cover_bound`). The largest of the
reach bound and two LP bounds (combined in :mod:`planner.planners.viewpoints.run`):

- *cover*: every cover costs at least the set-cover LP value, where each viewpoint costs
  its dwell plus the shortest rest-to-rest hop that can reach it (from its nearest other
  candidate or home); spread over ``N`` UAVs, plus the shortest rest-to-rest flight home
  from any useful candidate (every UAV that works ends its mission with one, which no
  viewpoint's cost contains);
- *tour and cover* (:func:`tour_cover_bound`): one LP holds the cover and the tours'
  degrees. Take any plan, ``n`` of its UAVs working. Map it to 0/1 values: ``x`` its
  options (of two levels at one pose only the longest hover, which sees all the shorter one
  sees: at most one option per pose, ``X_v = sum_l x_vl <= 1``), ``f_uv = 1`` for each leg
  ``u -> v`` between poses where ``u`` is among the ``k`` nearest poses of ``v`` or ``v``
  among those of ``u``, ``h_v`` / ``g_v`` for a leg from / to a home, ``s_in_v`` /
  ``s_out_v`` for the head / tail of any other leg between poses. Each stop is entered and
  left once: in- and out-degree of ``v`` equal ``X_v``. No route goes ``u -> v -> u``
  (each pose is one stop): ``f_uv + f_vu <= X_u, X_v``. Each working UAV takes off and lands
  at least once: ``sum h >= n``, ``sum g >= n``. The plan's hover and flight add up to at
  least ``hover x + t f + t_home (h + g) + far (s_in + s_out)`` with ``t_uv`` the lower bound
  of the leg's time above, ``t_home`` that from the nearest home (the climb included), and
  ``far_v`` half the rest-to-rest time to the (k+1)-th nearest pose: a leg with neither end
  among the other's ``k`` nearest is at least as long as both ends' (k+1)-th nearest, so its
  two halves cover it. So the team's total time is at least the LP optimum ``W(n)``; the
  busiest of the ``n`` working UAVs at least ``W(n) / n``; ``n`` is unknown, so the
  bound is ``min_n W(n) / n``. ``W(n)`` is certified from the LP's duals (weak duality,
  every column bounded), whatever the solver's tolerances or time limit. Waits for
  separation, battery turnarounds and roadmap detours only lengthen the plan.

Two tightenings keep every plan feasible (or map it to a feasible one no longer): a pose's
hover is capped at what brings its weakest landmark to C* from there alone
(:func:`hover_caps`: a longer hover there sees nothing more to C*), and cuts that every
route meets -- it leaves each set of poses holding all the poses that see some landmark at
least once (landmark cuts, :func:`tour_cover_bound`). Without them the LP spreads its stops
in shares over close poses and circles among them on legs of ~1.4 s, where the plans' legs
take 2.6--3.4 s: the travel, not the hover, is most of the gap between plan and bound.

One module because the bounds share their pieces (the rest-to-rest hop, the far slack, the
Lagrangian certificate) and their validity argument, which reads best in one place.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from planner.planners.viewpoints.routing import pair_turn_angles, rest_to_rest_time
from planner.planners.viewpoints.setcover import run_within

__all__ = [
    "free_end_time",
    "reach_bound",
    "work_bound",
    "most_within",
    "makespan_lower_bound",
    "perceivable_diameter",
    "tour_cover_bound",
    "TourCoverBound",
    "summed_hover_bound",
    "summed_stop_bound",
    "hover_caps",
]


def free_end_time(length, v_max: float, a_max: float) -> np.ndarray:
    """Shortest time to fly ``length`` m from rest, any final speed."""
    L = np.maximum(np.asarray(length, dtype=np.float64), 0.0)
    return np.where(L >= v_max**2 / (2 * a_max), L / v_max + v_max / (2 * a_max), np.sqrt(2 * L / a_max))


def perceivable_diameter(model) -> float:
    """Diameter of the region one pose can perceive, m (see the module docstring)."""
    d_max = float(model.sensing_radius)
    half = getattr(model, "half_fov", None)
    if half is not None and half < math.pi / 2:
        return d_max * max(1.0, 2.0 * math.sin(half))
    return 2.0 * d_max


def reach_bound(q: np.ndarray, homes: np.ndarray, d_max: float, C_star: float, *, v_max: float, a_max: float) -> float:
    """``max_j (min_i 2 t_free(|h_i - q_j| - d_max)) + C*/N`` over landmarks ``q: (M, 3)``."""
    if len(q) == 0:
        return 0.0
    dist = np.linalg.norm(q[:, None, :] - homes[None, :, :], axis=2).min(axis=1)
    return float(2.0 * free_end_time(dist - d_max, v_max, a_max).max() + C_star / len(homes))


def most_within(q: np.ndarray, radius: float) -> int:
    """An upper bound on the most points of ``q: (M, 3)`` within ``radius`` of one of them:
    the largest count in a 3x3x3 block of cells of side ``radius`` (every such ball lies in
    the block around its centre's cell). Linear in M, unlike counting every ball."""
    cell = np.floor((q - q.min(axis=0)) / max(radius, 1e-9)).astype(np.int64)
    keys, counts = np.unique(cell, axis=0, return_counts=True)
    lookup = {tuple(k): c for k, c in zip(keys.tolist(), counts.tolist())}
    offsets = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)]
    best = 0
    for key in lookup:
        best = max(best, sum(lookup.get((key[0] + a, key[1] + b, key[2] + c), 0) for a, b, c in offsets))
    return best


def work_bound(q: np.ndarray, diameter: float, C_star: float, n_agents: int) -> float:
    """``M C* / (N k_max)``, ``k_max`` an upper bound on the landmarks within ``diameter``
    of a landmark (:func:`most_within`)."""
    if len(q) == 0:
        return 0.0
    return float(len(q) * C_star / (n_agents * max(most_within(q, diameter), 1)))


def makespan_lower_bound(q: np.ndarray, homes: np.ndarray, model, C_star: float, *, v_max: float, a_max: float) -> dict:
    """The any-planner bound for covering ``q`` (the reachable landmarks) with UAVs at
    ``homes: (N, 3)``: ``{"lower_bound_s", "reach_bound_s", "work_bound_s"}``."""
    reach = reach_bound(q, homes, float(model.sensing_radius), C_star, v_max=v_max, a_max=a_max)
    work = work_bound(q, perceivable_diameter(model), C_star, len(homes))
    return {"lower_bound_s": max(reach, work), "reach_bound_s": reach, "work_bound_s": work}


@dataclass
class TourCoverBound:
    """What :func:`tour_cover_bound` found."""

    value_s: float
    """``min_n W(n) / n``: a lower bound on the stop-and-shoot makespan, s."""
    work_s: list[float]
    """``W(n)`` for ``n = 1..N`` working UAVs: certified lower bounds on the team's total
    hover plus flight, s."""
    hover_s: float
    """Hover in the last solve's LP solution (with ``fixed``: the fixed options' hover), s."""
    exact: bool
    """Every solve ended optimal (else ``work_s`` holds weaker dual bounds, still valid)."""
    columns: int
    cuts: int
    """Connectivity cuts added (``cut_rounds``)."""
    wall_time_s: float
    stops: float = 0.0
    """Stops in the last solve's LP solution (``sum_v X_v``, fractional)."""
    time_limited: bool = False
    """The wall-clock cap cut a solve or a round of cuts short (only then does the value
    depend on the machine's speed and load)."""
    iterations: int = 0
    """Simplex (or interior-point) iterations of all solves."""


def tour_cover_bound(
    A,
    hover: np.ndarray,
    need: np.ndarray,
    points: np.ndarray,
    dirs: np.ndarray,
    homes: np.ndarray,
    *,
    v_max: float,
    a_max: float,
    omega_max: float,
    neighbours: int = 8,
    rows: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    cut_rounds: int = 0,
    landmark_cuts: int = 0,
    time_limit_s: float | None = None,
    max_iterations: int | None = None,
    solver: str = "simplex",
    summed: sparse.csr_matrix | None = None,
    max_hover: float | np.ndarray = 0.0,
) -> TourCoverBound:
    """The set cover and the tours' degrees in one LP (see the module docstring).

    ``A: (L V, M)`` the options (row ``l V + v``: pose ``v`` hovering ``hover[l V + v]`` s)
    against the landmarks, ``need: (M,)``; poses at ``points: (V, 3)`` looking along
    ``dirs: (V, 3)``; UAVs take off from ``homes: (N, 3)``. ``neighbours``: the nearest
    poses each pose gets edges to (the rest is the far slack). ``rows``: the landmark rows to
    hold (default: every row with ``need > 0``; fewer rows, a weaker bound). ``fixed``:
    option indices fixed chosen (at one pose, the longest hover), all others fixed out; then
    ``W(n) - hover_s`` bounds the flight of any ``n`` tours through those poses, the cover
    rows being the caller's to meet (an infeasible LP gives no bound: -inf). ``cut_rounds``:
    rounds of connectivity cuts per solve -- a connected component ``S`` of the LP's edges,
    no home in it, must be left at least as much as its most chosen pose ``w`` is chosen:
    ``f(S -> out) + g(S) + s_out(S) >= X_w`` (a route through ``w`` leaves ``S`` by a
    modelled edge, a landing or a far leg). Off by default: on the statue +0.5 % of bound
    for twice the CPU. ``landmark_cuts``: per round (of ``cut_rounds``) at most that many
    landmark cuts -- ``S_j`` the poses that see landmark ``j`` (no home among them): every
    plan stops in ``S_j`` and its route, from a home and back, leaves ``S_j`` at least once,
    so ``f(S_j -> out) + g(S_j) + s_out(S_j) >= 1`` (the LP otherwise spreads its stops
    over close poses that see the same landmarks and circulates among them on short
    edges); the most violated first. ``max_iterations``: simplex (or interior-point)
    iterations over all solves and rounds (deterministic, unlike ``time_limit_s``); a solve it
    ends keeps its duals, whose Lagrangian is still a bound. ``solver``: ``"simplex"`` (HiGHS' dual simplex, warm-started between
    solves) or ``"ipm"`` (interior point without crossover: its duals are as good for the
    certified bound, and on large dense instances it is several times faster -- the quick
    wind turbine's 128k nonzeros: 11.6 s CPU against 39 s -- but slower on small ones: the
    open tower 11.5 s against 2.2 s).

    ``summed: (V, M)``: the problem where views *add up* (the planner's
    :func:`planner.planners.viewpoints.setcover.shortest_dwells`): ``summed[v, j]`` is the
    share of C* landmark ``j`` gets per second of hover at pose ``v`` (perception / C*), and
    a pose hovers at most ``max_hover`` s (one figure, or one per pose: see
    :func:`hover_caps`). Then ``A`` (``L = 1``) holds the visits,
    ``A[v, j] = min(1, summed[v, j] max_hover)``, at hover cost 0, and P more columns hold
    the hovers ``d_v`` (cost 1, ``d_v <= max_hover X_v``) with the rows
    ``sum_v summed[v, j] d_v >= 1``. Any plan maps to it: ``X_v = 1`` at its stops, ``d_v``
    their hovers (``sum_v min(1, summed d_v) >= min(1, sum_v summed d_v) = 1``, so the
    visit rows hold too)."""
    import highspy  # optional solver dependency, as in setcover

    t0 = time.perf_counter()
    A = sparse.csr_matrix(A, dtype=np.float64)
    hover = np.asarray(hover, dtype=np.float64)
    need = np.asarray(need, dtype=np.int64)
    V = len(points)
    N = len(homes)
    L = A.shape[0] // max(V, 1)
    if A.shape[0] != L * V or hover.shape != (A.shape[0],) or need.shape != (A.shape[1],) or N == 0:
        raise ValueError("tour bound: A must be (L V, M), hover (L V,), need (M,), homes (N >= 1, 3)")
    cap = np.broadcast_to(np.asarray(max_hover, dtype=np.float64), (V,)) if np.ndim(max_hover) else None
    if summed is not None and (
        fixed is not None
        or L != 1
        or summed.shape != A.shape
        or (cap is None and float(max_hover) <= 0)
        or (cap is not None and not (cap > 0).all())
    ):
        raise ValueError(
            "tour bound: summed views need A (V, M) of visits, max_hover > 0 (a figure or one per pose) "
            "and no fixed options"
        )
    if solver not in ("simplex", "ipm"):
        raise ValueError(f"tour bound: solver must be 'simplex' or 'ipm', not {solver!r}")
    rows = np.flatnonzero(need > 0) if rows is None else np.asarray(rows, dtype=np.int64)
    rows = rows[need[rows] > 0]
    if len(rows) == 0:
        return TourCoverBound(0.0, [0.0] * N, 0.0, True, 0, 0, time.perf_counter() - t0)
    # Poses with an option that sees something: a plan stops nowhere else.
    seen = np.diff(A.indptr) > 0
    if fixed is not None:
        # Of two levels of one pose only the longest hover (one stop, which sees all the
        # shorter one sees).
        fixed = np.asarray(fixed, dtype=np.int64)
        fixed = fixed[np.lexsort((-hover[fixed], fixed % V))]
        fixed = fixed[np.concatenate([[True], np.diff(fixed % V) != 0])] if len(fixed) else fixed
        seen = np.zeros(A.shape[0], dtype=bool)
        seen[fixed] = True
    poses = np.flatnonzero(seen.reshape(L, V).any(axis=0))
    P = len(poses)
    opt = (np.arange(L)[:, None] * V + poses[None, :]).ravel()  # column l P + p
    opt_pose = np.tile(np.arange(P), L)
    x_hi = np.ones(L * P)
    x_lo = np.zeros(L * P)
    if fixed is not None:
        x_lo = x_hi = seen[opt].astype(np.float64)

    def flight(length):
        return rest_to_rest_time(length, v_max, a_max)

    # Edges to the k nearest poses, both ways. A leg between two poses neither of which is
    # among the other's k nearest is at least as long as both ends' (k+1)-th nearest: half
    # of that on each end (the far slack).
    k = min(int(neighbours), P - 1)
    xyz, axes = points[poses], dirs[poses]
    far, far_hi = np.zeros(P), np.zeros(P)
    pairs = np.zeros((0, 2), dtype=np.int64)
    if P > 1:
        count = min(k + 2, P)
        dist, idx = cKDTree(xyz).query(xyz, k=count)
        # Self last (a pose at the same point as another may come before itself).
        order = np.argsort(idx == np.arange(P)[:, None], axis=1, kind="stable")
        dist, idx = np.take_along_axis(dist, order, axis=1), np.take_along_axis(idx, order, axis=1)
        if k > 0:
            pairs = np.unique(
                np.sort(np.column_stack([np.repeat(np.arange(P), k), idx[:, :k].ravel()]), axis=1), axis=0
            )
        if k < P - 1:
            far, far_hi = 0.5 * flight(dist[:, k]), np.ones(P)
    a, b = pairs[:, 0], pairs[:, 1]
    hop = np.maximum(flight(np.linalg.norm(xyz[a] - xyz[b], axis=1)), pair_turn_angles(axes[a], axes[b]) / omega_max)
    E = len(pairs)
    tail, head = np.concatenate([a, b]), np.concatenate([b, a])
    home_hop = flight(np.linalg.norm(xyz[:, None, :] - homes[None, :, :], axis=2).min(axis=1))
    # Columns: options | edges (a->b, then b->a) | home->v | v->home | far in | far out.
    o_e, o_h = L * P, L * P + 2 * E
    o_g, o_si, o_so = o_h + P, o_h + 2 * P, o_h + 3 * P
    o_d = o_h + 4 * P  # hovers of the summed views (none otherwise)
    D = P if summed is not None else 0
    hover_cap = np.full(D, float(max_hover)) if cap is None else np.asarray(cap[poses], dtype=np.float64)[:D]
    n_col = o_d + D
    cost = np.concatenate([hover[opt], hop, hop, home_hop, home_hop, far, far, np.ones(D)])
    col_lo = np.concatenate([x_lo, np.zeros(n_col - L * P)])
    col_hi = np.concatenate([x_hi, np.ones(2 * E + 2 * P), far_hi, far_hi, hover_cap])
    ar_P = np.arange(P)
    ar_E = np.arange(E)
    blocks, lo, hi = [], [], []
    # Cover: sum of the options seeing j >= need_j.
    cov = sparse.csr_matrix(A[opt][:, rows].T)
    blocks.append(sparse.hstack([cov, sparse.csr_matrix((len(rows), n_col - L * P))]).tocsr())
    lo.append(need[rows].astype(np.float64))
    hi.append(np.full(len(rows), np.inf))

    def rows_of(r, c, v, n):
        return sparse.csr_matrix((v, (r, c)), shape=(n, n_col))

    minus_x = (opt_pose, np.arange(L * P), -np.ones(L * P))
    # In-degree and out-degree of each pose equal its choice X_v = sum of its options.
    for ends, home_col, far_col in ((head, o_h, o_si), (tail, o_g, o_so)):
        r = np.concatenate([ends, ar_P, ar_P, minus_x[0]])
        c = np.concatenate([o_e + np.arange(2 * E), home_col + ar_P, far_col + ar_P, minus_x[1]])
        v = np.concatenate([np.ones(2 * E + 2 * P), minus_x[2]])
        blocks.append(rows_of(r, c, v, P))
        lo.append(np.zeros(P))
        hi.append(np.zeros(P))
    # One stop per pose (its longest hover sees what its shorter ones see).
    blocks.append(rows_of(opt_pose, np.arange(L * P), np.ones(L * P), P))
    lo.append(np.full(P, -np.inf))
    hi.append(np.ones(P))
    # No tour goes a -> b -> a: f_ab + f_ba <= X_a and <= X_b.
    for side in (a, b):
        r = np.concatenate([ar_E, ar_E] + [ar_E] * L)
        c = np.concatenate([o_e + ar_E, o_e + E + ar_E] + [level * P + side for level in range(L)])
        v = np.concatenate([np.ones(2 * E), -np.ones(L * E)])
        blocks.append(rows_of(r, c, v, E))
        lo.append(np.full(E, -np.inf))
        hi.append(np.zeros(E))
    if summed is not None:
        # Summed views: sum_v summed[v, j] d_v >= 1, and d_v <= max_hover X_v.
        rate = sparse.csr_matrix(sparse.csr_matrix(summed, dtype=np.float64)[poses][:, rows].T)
        blocks.append(sparse.hstack([sparse.csr_matrix((len(rows), o_d)), rate]).tocsr())
        lo.append(np.ones(len(rows)))
        hi.append(np.full(len(rows), np.inf))
        blocks.append(
            rows_of(
                np.concatenate([ar_P, ar_P]),
                np.concatenate([o_d + ar_P, ar_P]),
                np.concatenate([np.ones(P), -hover_cap]),
                P,
            )
        )
        lo.append(np.full(P, -np.inf))
        hi.append(np.zeros(P))
    # n working UAVs: n take-offs and n landings (updated per n below).
    home_rows = np.zeros((2, n_col))
    home_rows[0, o_h : o_h + P] = 1.0
    home_rows[1, o_g : o_g + P] = 1.0
    blocks.append(sparse.csr_matrix(home_rows))
    lo.append(np.ones(2))
    hi.append(np.full(2, np.inf))
    M = sparse.vstack(blocks).tocsc()
    row_lo, row_hi = np.concatenate(lo), np.concatenate(hi)
    n_row = M.shape[0]

    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n_col, n_row
    lp.col_cost_ = cost
    lp.col_lower_, lp.col_upper_ = col_lo, col_hi
    lp.row_lower_ = np.where(np.isfinite(row_lo), row_lo, -inf)
    lp.row_upper_ = np.where(np.isfinite(row_hi), row_hi, inf)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = M.indptr.astype(np.int32)
    lp.a_matrix_.index_ = M.indices.astype(np.int32)
    lp.a_matrix_.value_ = M.data
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n_col, n_row
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("random_seed", 0)  # HiGHS' default, fixed: the same bound on every run
    # Dual simplex: on the statue 9 s CPU against 21 s for IPM with crossover and minutes
    # for primal simplex.
    h.setOptionValue("solver", solver)
    if solver == "ipm":
        h.setOptionValue("run_crossover", "off")
    h.passModel(lp)
    home_idx = (n_row - 2, n_row - 1)
    cuts: list[sparse.csr_matrix] = []

    def separate(x: np.ndarray) -> tuple[sparse.csr_matrix, np.ndarray] | None:
        """Rows ``out(S) >= X_w`` for the connected components ``S`` of the LP's edges
        that the solution leaves too little (``w`` the most chosen pose of ``S``), and
        ``out(S) >= 1`` where ``S`` holds every pose that sees some landmark (with
        ``landmark_cuts``): the rows and their right-hand sides."""
        flow = x[o_e : o_e + E] + x[o_e + E : o_e + 2 * E]
        X = x[: L * P].reshape(L, P).sum(axis=0)
        on = flow > 1e-6
        _, comp = connected_components(
            sparse.coo_matrix((np.ones(on.sum()), (a[on], b[on])), shape=(P, P)), directed=False
        )
        leaving = np.bincount(comp, weights=x[o_g : o_g + P] + x[o_so : o_so + P], minlength=comp.max() + 1)
        cross = comp[tail] != comp[head]
        np.add.at(leaving, comp[tail[cross]], x[o_e : o_e + 2 * E][cross])
        top = np.full(len(leaving), -1)
        best = np.full(len(leaving), -np.inf)
        np.maximum.at(best, comp, X)
        top[comp[X >= best[comp]]] = np.flatnonzero(X >= best[comp])
        sizes = np.bincount(comp)
        # Components holding all the poses that see some landmark: every plan leaves them.
        whole = np.zeros(len(leaving), dtype=bool)
        if landmark_cuts > 0 and sees_c.nnz:
            filled = np.flatnonzero(np.diff(sees_c.indptr) > 0)
            of = comp[sees_c.indices]
            starts = sees_c.indptr[:-1][filled]
            lowest, highest = np.minimum.reduceat(of, starts), np.maximum.reduceat(of, starts)
            whole[lowest[lowest == highest]] = True
        target = np.where(whole, np.maximum(best, 1.0), best)
        bad = np.flatnonzero((target - leaving > 1e-4) & (sizes > 1))
        if len(bad) == 0:
            return None
        row_of = np.full(len(leaving), -1)
        row_of[bad] = np.arange(len(bad))
        edge = np.flatnonzero(cross & (row_of[comp[tail]] >= 0))
        member = np.flatnonzero(row_of[comp] >= 0)
        # The X_w term only where no landmark's poses all lie in S (else the right side 1).
        by_x = np.flatnonzero(~whole[bad])
        w = top[bad[by_x]]
        r = np.concatenate([row_of[comp[tail[edge]]], row_of[comp[member]], row_of[comp[member]]] + [by_x] * L)
        c = np.concatenate([o_e + edge, o_g + member, o_so + member] + [level * P + w for level in range(L)])
        v = np.concatenate([np.ones(len(edge) + 2 * len(member)), -np.ones(L * len(by_x))])
        return rows_of(r, c, v, len(bad)), whole[bad].astype(np.float64)

    # Landmark cuts: S_j the poses seeing landmark j (the cover rows' support).
    sees = sparse.csr_matrix((A[opt][:, rows] != 0).astype(np.float64))  # (L P, R)
    sees = sparse.csr_matrix(sparse.csr_matrix((np.ones(L * P), (opt_pose, np.arange(L * P))), shape=(P, L * P)) @ sees)
    sees.data[:] = 1.0
    sees_tail = sees[tail]
    exits_j = sees_tail - sees_tail.multiply(sees[head])  # (2E, R): edge e leaves S_j
    exits_j.eliminate_zeros()
    exits_j = sparse.csc_matrix(exits_j)
    sees_c = sparse.csc_matrix(sees)

    def separate_landmarks(x: np.ndarray) -> sparse.csr_matrix | None:
        """Rows ``out(S_j) >= 1`` for the landmarks whose poses the solution leaves too little."""
        if landmark_cuts <= 0:
            return None
        leaving = exits_j.T @ x[o_e : o_e + 2 * E] + sees_c.T @ (x[o_g : o_g + P] + x[o_so : o_so + P])
        bad = np.flatnonzero(leaving < 1.0 - 1e-4)
        if len(bad) == 0:
            return None
        bad = bad[np.argsort(leaving[bad], kind="stable")][: int(landmark_cuts)]
        ex = exits_j[:, bad].tocoo()
        me = sees_c[:, bad].tocoo()
        r = np.concatenate([ex.col, me.col, me.col])
        c = np.concatenate([o_e + ex.row, o_g + me.row, o_so + me.row])
        return rows_of(r, c, np.ones(len(r)), len(bad))

    # W(n) for n = 1..N from as few solves as possible: the duals of the solve at any n'
    # bound W(n) for every n (the Lagrangian with the take-off and landing rows at n, weak
    # duality), and W never falls as n grows (a plan of n + 1 take-offs has n). Solve n = N
    # first (on the turbine W grows ~21 s per UAV, so its duals alone settle the minimum),
    # then the n of the lowest W(n) / n while that n is not yet solved.
    work = np.zeros(N)
    solved: set[int] = set()
    exact, x = True, np.zeros(n_col)
    time_limited, iterations = False, 0

    def solve_at(n: int) -> np.ndarray | None:
        """Solve with ``n`` take-offs and landings (and ``cut_rounds`` of cuts); the last
        duals (None when none came)."""
        nonlocal row_lo, row_hi, x, exact, time_limited, iterations
        for r in home_idx:
            h.changeRowBounds(r, float(n), inf)
        y, settled = None, False
        for round_ in range(max(int(cut_rounds), 0) + 1):
            left = None if max_iterations is None else int(max_iterations) - iterations
            if left is not None:
                if left <= 0:
                    break
                # HiGHS counts a run's iterations afresh; the basis carries over (warm start).
                h.setOptionValue("simplex_iteration_limit", left)
                h.setOptionValue("ipm_iteration_limit", left)
            if not run_within(h, t0, time_limit_s):
                time_limited = True
                break
            info = h.getInfo()
            iterations += max(int(info.simplex_iteration_count), 0) + max(int(info.ipm_iteration_count), 0)
            time_limited |= h.getModelStatus() == highspy.HighsModelStatus.kTimeLimit
            solution = h.getSolution()
            duals = np.asarray(solution.row_dual, dtype=np.float64)
            if len(duals) != len(row_lo) or not np.isfinite(duals).all():
                break
            y, x = duals, np.asarray(solution.col_value, dtype=np.float64)
            settled = h.getModelStatus() == highspy.HighsModelStatus.kOptimal
            if not settled or round_ == cut_rounds:
                break
            # Both kinds are >= rows: the connectivity cuts' right-hand side 0 (or 1), the
            # landmark cuts' 1.
            found: list[tuple[sparse.csr_matrix, np.ndarray]] = []
            connectivity, landmark = separate(x), separate_landmarks(x)
            if connectivity is not None:
                found.append(connectivity)
            if landmark is not None:
                found.append((landmark, np.ones(landmark.shape[0])))
            if not found:
                break
            more = sparse.vstack([m for m, _ in found]).tocsr()
            more_lo = np.concatenate([rhs for _, rhs in found])
            # Cuts hold whatever n: they stay for the next solves.
            settled = False
            cuts.append(more)
            row_lo = np.concatenate([row_lo, more_lo])
            row_hi = np.concatenate([row_hi, np.full(more.shape[0], np.inf)])
            h.addRows(
                more.shape[0],
                more_lo,
                np.full(more.shape[0], inf),
                more.nnz,
                more.indptr[:-1].astype(np.int32),
                more.indices.astype(np.int32),
                more.data,
            )
        exact &= settled
        if y is None:
            return None
        # Duals of rows added after the last solve are 0: still a bound (weak duality).
        return np.concatenate([y, np.zeros(len(row_lo) - len(y))])

    n = N
    while True:
        solved.add(n)
        y = solve_at(n)
        if y is None:
            break
        MT = sparse.vstack([M, *cuts]).T.tocsr()
        for m in range(1, N + 1):
            row_lo[home_idx[0] : home_idx[1] + 1] = m
            work[m - 1] = max(work[m - 1], _lagrangian_bound(MT, cost, row_lo, row_hi, col_lo, col_hi, y))
        work = np.maximum.accumulate(work)
        n = int(np.argmin(work / np.arange(1, N + 1))) + 1
        if n in solved:
            break
    # The minimum sits at an n not solved to optimality when a solve was cut short.
    exact &= n in solved
    value = float(np.min(work / np.arange(1, N + 1)))
    return TourCoverBound(
        value_s=float(max(value, 0.0)),
        work_s=[float(w) for w in work],
        hover_s=float(cost[: L * P] @ np.clip(x[: L * P], 0.0, 1.0) + np.clip(x[o_d:], 0.0, None).sum()),
        exact=bool(exact),
        columns=int(n_col),
        cuts=int(sum(c.shape[0] for c in cuts)),
        wall_time_s=time.perf_counter() - t0,
        stops=float(np.clip(x[: L * P], 0.0, 1.0).sum()),
        time_limited=time_limited,
        iterations=iterations,
    )


def _lagrangian_bound(MT, cost, row_lo, row_hi, col_lo, col_hi, y) -> float:
    """``min over lo <= x <= hi of c x - y (M x) + (y+ row_lo - y- row_hi)``, the rows' duals
    ``y`` first projected on their signs (a ``>=`` row's dual >= 0, a ``<=`` row's <= 0): a
    lower bound on the LP whatever the duals and the solver's tolerances (weak duality;
    every column is bounded, so the minimum is finite)."""
    y = np.where(np.isfinite(row_hi), y, np.maximum(y, 0.0))
    y = np.where(np.isfinite(row_lo), y, np.minimum(y, 0.0))
    reduced = cost - MT @ y
    rows_part = np.where(
        y > 0, y * np.where(np.isfinite(row_lo), row_lo, 0.0), y * np.where(np.isfinite(row_hi), row_hi, 0.0)
    )
    cols_part = np.where(reduced >= 0, reduced * col_lo, reduced * col_hi)
    return float(rows_part.sum() + cols_part.sum())


def summed_hover_bound(
    per: sparse.csr_matrix, rows: np.ndarray, C_star: float, max_hover: float | np.ndarray, prices
) -> float:
    """A lower bound on the least total hover bringing the landmarks ``rows`` to ``C_star``
    with views that add up (``per: (V, M)`` perception per second of hover, each pose at
    most ``max_hover`` s): weak duality of ``min sum d, per_R^T d >= C*, 0 <= d <= max_hover``
    with the row prices ``beta y`` for each ``y`` of ``prices`` (``(R,)`` arrays >= 0) and
    the best scale ``beta`` (the dual function is concave in ``beta``, greatest at a
    breakpoint ``1 / (per_R y)_v``). Valid whatever the prices; good ones are the cover LP's
    duals. ``max_hover`` one figure or one per pose (:func:`hover_caps`)."""
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) == 0:
        return 0.0
    P = sparse.csr_matrix(per, dtype=np.float64)[:, rows]
    caps = np.broadcast_to(np.asarray(max_hover, dtype=np.float64), (P.shape[0],))
    best = 0.0
    for y in prices:
        y = np.maximum(np.asarray(y, dtype=np.float64), 0.0)
        earn = np.asarray(P @ y).ravel()
        order = np.argsort(-earn, kind="stable")
        s, cap = earn[order], caps[order]
        cap = cap[s > 0]
        s = s[s > 0]
        if len(s) == 0 or y.sum() <= 0:
            continue
        # beta = 1 / s_k: C* beta sum(y) - sum_{i < k} cap_i (beta s_i - 1).
        beta = 1.0 / s
        above = np.concatenate([[0.0], np.cumsum(cap * s)[:-1]])
        count = np.concatenate([[0.0], np.cumsum(cap)[:-1]])
        value = beta * C_star * y.sum() - (beta * above - count)
        best = max(best, float(value.max()))
    return best


def summed_stop_bound(
    per: sparse.csr_matrix,
    rows: np.ndarray,
    C_star: float,
    max_hover: float | np.ndarray,
    hop: np.ndarray,
    hover_prices,
    visit_prices,
    *,
    scales: int = 40,
) -> float:
    """A lower bound on the least ``sum_v hop[v] X_v + sum_v d_v`` over plans whose views
    add up (``per: (V, M)`` perception per second of hover, hovers ``d_v <= max_hover X_v``,
    ``X_v`` 1 at a stop, ``hop[v]`` the shortest leg into pose ``v``): Lagrangian duality of
    the rows ``sum_v per_vj d_v >= C*`` (prices ``beta y``) and the visit rows
    ``sum_v min(1, per_vj max_hover / C*) X_v >= 1`` (prices ``alpha z``; every plan meets
    them, see :func:`tour_cover_bound`) with ``d <= max_hover X`` kept: per pose the inner
    minimum is ``min(0, hop_v - (A z)_v - max_hover ((per y)_v - 1)+)``. Valid for any
    prices and scales; ``y`` from ``hover_prices``, ``z`` from ``visit_prices`` (``(R,)``
    arrays), ``alpha`` and ``beta`` on small grids. ``max_hover`` one figure or one per pose
    (:func:`hover_caps`)."""
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) == 0:
        return 0.0
    P = sparse.csr_matrix(per, dtype=np.float64)[:, rows]
    caps = np.broadcast_to(np.asarray(max_hover, dtype=np.float64), (P.shape[0],))
    A = P.copy()
    A.data = np.minimum(1.0, A.data * np.repeat(caps, np.diff(A.indptr)) / C_star)
    hop = np.asarray(hop, dtype=np.float64)
    best = 0.0
    for y in hover_prices:
        y = np.maximum(np.asarray(y, dtype=np.float64), 0.0)
        r = np.asarray(P @ y).ravel()
        if r.max(initial=0.0) <= 0:
            continue
        # beta from 0 (no hover priced) up to where the best-earning pose earns 1 per second
        # at the least-earning pose's break-even.
        positive = r[r > 0]
        betas = np.concatenate([[0.0], np.geomspace(1.0 / positive.max(), 1.0 / positive.min(), scales)])
        for z in visit_prices:
            z = np.maximum(np.asarray(z, dtype=np.float64), 0.0)
            az = np.asarray(A @ z).ravel()
            for alpha in np.linspace(0.0, 1.0, 11):
                for beta in betas:
                    inner = np.minimum(0.0, hop - alpha * az - caps * np.maximum(beta * r - 1.0, 0.0))
                    value = beta * C_star * y.sum() + alpha * z.sum() + inner.sum()
                    best = max(best, float(value))
    return best


def hover_caps(rate: sparse.csr_matrix, max_hover: float) -> np.ndarray:
    """Per pose, the longest hover any plan needs there: ``min(max_hover, 1 / min_j
    rate[v, j])`` over the landmarks ``j`` pose ``v`` sees (``rate: (V, M)``, share of C*
    per second of hover); ``max_hover`` where it sees none. Valid as the hover bound of a
    pose in the summed-views LPs: hovering ``d_v`` longer than that brings every landmark
    the pose sees to C* from that pose alone already, so the plan with ``d_v`` cut to the
    cap meets every row and hovers less (an LP over the cut plans is still below every
    plan)."""
    R = sparse.csr_matrix(rate, dtype=np.float64)
    caps = np.full(R.shape[0], float(max_hover))
    has = np.diff(R.indptr) > 0
    if R.nnz:
        positive = R.data > 0
        if not positive.all():
            R = R.copy()
            R.data[~positive] = np.inf  # a zero entry sees nothing
        lowest = np.minimum.reduceat(R.data, R.indptr[:-1][has])
        caps[has] = np.minimum(caps[has], 1.0 / lowest)
    return caps
