"""The fleet on one clock: sorties cut at the same simulated time, synchronisation, staggered
take-offs and returns, and de-confliction with the validator's own separation check.

One module because every step re-times the same fleet sortie and the next step works on what
the previous one left (the de-confliction synchronises again after each wait)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from planner.mission.config import _EPS_LEG, HOME, INSPECT, LAND
from planner.mission.memo import BoundedMemo, array_key
from planner.mission.model import Mission
from planner.mission.profile import cruise_for_time, leg_time, leg_time_scalar, reachable_speed_scalar
from planner.mission.sorties import _assemble, _fit, _parametrise_sortie, _piece, _piece_mission, _Piece, _Route
from planner.mission.angles import _blend_axes
from planner.mission.validation import _first_encounter


def _fleet_missions(
    routes: list[_Route], *, take_turns: bool = True, max_hold: float | None = None, **ctx
) -> list["Mission"]:
    """Sorties of the whole fleet on one clock: every UAV cuts its work at the same simulated
    time, all take off together after the turnaround, and within a sortie no UAV runs ahead
    of the plan's schedule (:func:`_synchronise`), so the separations of the plan carry over.

    With a format's item cap, a fleet sortie whose re-timing added items (a slowed leg is a
    speed change, a wait can be one more item) beyond the cap is planned again with that
    UAV's cap lowered by the overshoot: the exporter never refuses a mission it could have
    split (issue 16)."""
    cfg = ctx["cfg"]
    entries = {r.uav: 0 for r in routes}
    active = [r for r in routes]
    done: dict[int, list] = {r.uav: [] for r in routes}
    clock, sortie = 0.0, 0
    cap = ctx["max_items"]
    while active:
        offsets = {r.uav: sum(len(x.p) for _, x in done[r.uav]) for r in active}
        caps = {r.uav: cap for r in active}
        limit = np.inf  # latest simulated time at which this fleet sortie may be cut
        start = min(float(r.sim[entries[r.uav]]) for r in active)
        first_try, moved = None, 0
        for attempt in range(12):
            pieces, synced, cut = _fleet_sortie(active, entries, sortie, offsets, caps, ctx, limit, max_hold)
            if not synced and cut > start + 1e-6:
                # The synchronisation waits break the battery: cut the fleet sortie earlier rather
                # than fly it unsynchronised (which loses the plan's separations).
                limit = start + 0.8 * (cut - start)
                continue
            over = (
                {}
                if cap is None or ctx["item_count"] is None
                else {
                    r.uav: n
                    for r in active
                    if (n := int(ctx["item_count"](_piece_mission(r, pieces[r.uav], ctx["ground_z"], cfg)))) > cap
                }
            )
            if over:
                for uav, n in over.items():
                    caps[uav] = max(1, caps[uav] - (n - cap) - 2 * (attempt + 1))
                continue
            if (
                len(active) > 1
                and cfg.min_separation
                and _first_encounter([_piece_mission(r, pieces[r.uav], ctx["ground_z"], cfg) for r in active], cfg)
                is not None
            ):
                # De-confliction could not clear this sortie's hand-over: cut it at another plan
                # time (up to 3 tries), else keep the first try (the validator has the last word).
                first_try = first_try or pieces
                if moved < 3 and cut - start > 1.0:  # a real step forward, not a sliver
                    moved += 1
                    limit = start + 0.85 * (cut - start)
                    continue
                # Last resort: the UAVs still in conflict take turns (ground waits), so the
                # exporter never refuses a fleet it re-timed itself (the bridge: 3.90 m) --
                # unless the plan itself broke the separation (build_missions decides).
                pieces = _take_turns(active, first_try, cfg, ctx["ground_z"]) if take_turns else first_try
            break
        for r in active:
            done[r.uav].append((clock, pieces[r.uav]))
        clock += max(pc.t[-1] for pc in pieces.values()) + cfg.sortie_turnaround
        entries = {r.uav: pieces[r.uav].exit for r in active}
        active = [r for r in active if pieces[r.uav].exit < len(r) - 1]
        sortie += 1
    return [_assemble(r, done[r.uav], cfg) for r in routes]


def _fleet_sortie(
    active: list[_Route],
    entries: dict,
    sortie: int,
    offsets: dict,
    caps: dict,
    ctx: dict,
    limit: float = np.inf,
    max_hold: float | None = None,
) -> tuple[dict[int, _Piece], bool, float]:
    """One fleet sortie: each UAV's longest sortie within the battery and its item cap
    ``caps[uav]``, all cut at the earliest simulated time one of them must stop (and not
    after ``limit``), then synchronised, staggered and de-conflicted. Returns ``({uav:
    piece}, whether the synchronised sortie fits the battery, the simulated cut time)``;
    when it does not fit, the pieces are the unsynchronised ones."""
    cfg = ctx["cfg"]
    own_ctx = {r.uav: {**ctx, "max_items": caps[r.uav]} for r in active}
    own = {r.uav: _fit(r, entries[r.uav], sortie, offsets[r.uav], **own_ctx[r.uav]) for r in active}
    cut = min((r.sim[own[r.uav].exit] for r in active if own[r.uav].exit < len(r) - 1), default=np.inf)
    cut = min(cut, limit)
    pieces = {}
    for r in active:
        pc = own[r.uav]
        if np.isfinite(cut) and r.sim[pc.exit] > cut:
            # End exactly at the cut (a point inserted on the leg that spans it), so that the
            # next sortie of every UAV resumes from where the plan had it at that time.
            exit_ = max(entries[r.uav] + 1, _split_route_at(r, cut))
            pc = _piece(r, entries[r.uav], exit_, sortie, offsets[r.uav], **own_ctx[r.uav])
        pieces[r.uav] = pc
    synced = _synchronise([pieces[r.uav] for r in active], cfg)
    for _ in range(3):  # staggering moves the clock, which can move the conflicts: a few rounds
        before = [pc.hold[0] for pc in synced]
        synced = _synchronise(_stagger_takeoffs(active, synced, cfg, ctx["ground_z"]), cfg)
        if np.allclose(before, [pc.hold[0] for pc in synced]):
            break
    reached = max(float(active[i].sim[pc.exit]) for i, pc in enumerate(synced))
    if max(pc.t[-1] - pc.hold[0] for pc in synced) > cfg.max_sortie_time + 1e-6:
        return pieces, False, reached
    synced = _stagger_returns(active, synced, cfg, ctx["ground_z"])

    def climb_first(i: int, pc: _Piece, way_in: bool) -> _Piece | None:
        r = active[i]
        out = _piece(
            r,
            pc.entry,
            pc.exit,
            sortie,
            offsets[r.uav],
            straight_go=pc.straight_go and not way_in,
            straight_return=pc.straight_return and way_in,
            **own_ctx[r.uav],
        )
        return None if caps[r.uav] is not None and out.count > caps[r.uav] else out

    def fits(ps: list[_Piece]) -> bool:  # the format's item cap (waits can add items) and longest wait
        if max_hold is not None and any(
            float(np.max(pc.hold[~np.isin(pc.kind, (HOME, LAND))], initial=0.0)) > max_hold for pc in ps
        ):
            return False
        return (
            ctx["max_items"] is None
            or ctx["item_count"] is None
            or all(
                ctx["item_count"](_piece_mission(r, pc, ctx["ground_z"], cfg)) <= ctx["max_items"]
                for r, pc in zip(active, ps)
            )
        )

    synced = _deconflict(active, synced, cfg, ctx["ground_z"], reroute=climb_first, fits=fits)
    return {r.uav: pc for r, pc in zip(active, synced)}, True, reached


def _split_route_at(r: _Route, cut: float) -> int:
    """Index of the waypoint of ``r`` at simulated time ``cut``, inserted (linearly between
    its neighbours, no photo) when ``cut`` falls inside a leg; modifies ``r``."""
    k = int(np.searchsorted(r.sim, cut, side="right")) - 1
    if k < 0 or k >= len(r) - 1 or r.sim[k] >= cut - 1e-9:
        return max(k, 0)
    f = (cut - r.sim[k]) / (r.sim[k + 1] - r.sim[k])
    r.p = np.insert(r.p, k + 1, r.p[k] + f * (r.p[k + 1] - r.p[k]), axis=0)
    r.n = np.insert(r.n, k + 1, _blend_axes(r.n[k], r.n[k + 1], f), axis=0)
    r.photo = np.insert(r.photo, k + 1, False)
    r.source = np.insert(r.source, k + 1, -1)
    r.sim = np.insert(r.sim, k + 1, cut)
    r.distance = np.insert(r.distance, k + 1, np.nan)
    if r.planned_pitch is not None:
        r.planned_pitch = np.insert(r.planned_pitch, k + 1, np.nan)  # not a photo
    if r.planned_heading is not None:
        r.planned_heading = np.insert(r.planned_heading, k + 1, np.nan)
    return k + 1


def _synchronise(pieces: list[_Piece], cfg, rounds: int = 12) -> list[_Piece]:
    """Copies of one fleet sortie's pieces with waits added so that no UAV reaches a waypoint
    of simulated time ``s`` before every other UAV has reached all its waypoints of time
    ``<= s`` (the slowest sets the pace). One sweep over all inspection waypoints in order of
    simulated time. A late leg is flown more slowly (as the plan flew it: a lower cruise
    between the same junction speeds, so the other legs keep their flying times), and what
    ``speed_min`` leaves over is a wait on the waypoint before. A wait needs a stop: where
    the waypoint before was passed in flight, the sortie is timed again with a stop there and
    swept again (each round re-times, which can move the waits: ``rounds`` times, then every
    inspection waypoint stops; 3 rounds left the open tower's and turbine's sorties in that
    fallback, 12 let them converge)."""
    stops = [None if pc.sync_stop is None else pc.sync_stop.copy() for pc in pieces]
    for attempt in range(rounds + 1):
        trial = [dataclasses.replace(pc, sync_stop=st) for pc, st in zip(pieces, stops)]
        result, need = _sweep(trial, cfg, stop_all=attempt == rounds)
        if not any(nd.any() for nd in need):
            return result
        stops = [nd if st is None else st | nd for st, nd in zip(stops, need)]
    return result


def _sweep(pieces: list[_Piece], cfg, stop_all: bool) -> tuple[list[_Piece], list[np.ndarray]]:
    """One :func:`_synchronise` sweep; also ``(W,) bool`` per piece: the waypoints passed in
    flight where a wait was needed (the caller times the sortie again with stops there)."""
    out, arrive, legs, holds, extra, need = [], [], [], [], [], []
    for pc in pieces:
        t, v_j, speed, hold = (a.copy() for a in _flown_timing(pc, cfg, stop_all))
        out.append(dataclasses.replace(pc, t=t, v_j=v_j, speed=speed.copy(), hold=hold))
        legs.append(t[1:] - (t[:-1] + hold[:-1]))
        holds.append(hold)
        extra.append(np.zeros(len(t)))
        need.append(np.zeros(len(t), dtype=bool))
        arrive.append(t.copy())
    events = sorted(
        (float(pc.sim[k]), i, int(k)) for i, pc in enumerate(out) for k in np.flatnonzero(np.isfinite(pc.sim))
    )
    last = [0] * len(out)  # index up to which arrive[i] is final
    clock = -np.inf  # the fleet's start (below): every first inspection waypoint at once
    # A waypoint of simulated time s waits for every waypoint of time <= s - window (no UAV
    # runs further ahead than that; with no window, the plan's clock exactly) and, of the
    # UAVs its plan passes near within the window, for their waypoints of time <= s: two UAVs
    # can then only meet where their plans come near, and there they keep the plan's order.
    window = float(cfg.sync_window)
    near = _near_in_plan(out, window, 2.0 * cfg.min_separation + 2.0) if window > 0 else None
    latest = np.full(len(out), -np.inf)  # each UAV's latest arrival so far
    timed: list[tuple[float, float]] = []  # (simulated time, arrival) in the order timed
    folded, lagged = 0, -np.inf  # timed[:folded] is due, its latest arrival ``lagged``
    # Every sortie starts where the plan had the UAVs at one time (the cut): all reach their
    # first inspection waypoint together, the early ones waiting on the ground rather than
    # hovering at their entry in the way of the others coming in.
    firsts = [int(np.flatnonzero(np.isfinite(pc.sim))[0]) for pc in out]
    lead = [pc.entry_lead for pc in out]
    together = len({round(float(pc.sim[k]), 6) for pc, k in zip(out, firsts)}) == 1
    if together:
        clock = max(float(arrive[i][k]) + lead[i] for i, k in enumerate(firsts))
    for sim, i, k in events:
        t = arrive[i]
        for j in range(last[i] + 1, k):  # non-inspection waypoints before (take-off, transit)
            t[j] = t[j - 1] + holds[i][j - 1] + extra[i][j - 1] + legs[i][j - 1]
        earliest = t[k - 1] + holds[i][k - 1] + extra[i][k - 1] + legs[i][k - 1]
        while folded < len(timed) and timed[folded][0] <= sim - window + 1e-9:
            lagged = max(lagged, timed[folded][1])
            folded += 1
        due = max(clock, lagged)
        if together and last[i] == 0:
            due -= lead[i]
        elif near is not None:
            due = max(due, float(np.max(latest[near[i][k]], initial=-np.inf)))
        if earliest < due:
            if last[i] == 0:  # the first inspection waypoint: wait on the ground, not in transit
                extra[i][0] += due - earliest
                for j in range(1, k):
                    t[j] += due - earliest
            elif not _stretch_leg(out[i], k, due - earliest, legs[i], extra[i], cfg):
                need[i][k - 1] = True
        t[k] = max(earliest, due)
        timed.append((sim, float(t[k])))
        latest[i] = max(latest[i], t[k])
        last[i] = k
    result = []
    for i, pc in enumerate(out):
        hold = holds[i] + extra[i]
        t = np.zeros(len(pc.t))
        t[1:] = np.cumsum(hold[:-1] + legs[i])
        result.append(dataclasses.replace(pc, t=t, hold=hold, sync_hold=extra[i]))
    return result, need


def _near_in_plan(pieces: list[_Piece], window: float, radius: float) -> list[np.ndarray]:
    """Per piece ``i``, ``(W_i, N) bool``: whether inspection waypoint ``k`` of ``i`` is within
    ``radius`` of an inspection waypoint of piece ``j`` planned within ``window`` s of it
    (False for ``j = i`` and for waypoints without a simulated time)."""
    from scipy.spatial import cKDTree  # noqa: PLC0415 - only with a sync window

    inspect = [np.flatnonzero(np.isfinite(pc.sim)) for pc in pieces]
    trees = [cKDTree(pc.p[ks]) if len(ks) else None for pc, ks in zip(pieces, inspect)]
    out = [np.zeros((len(pc.p), len(pieces)), dtype=bool) for pc in pieces]
    for i, (pc, ks) in enumerate(zip(pieces, inspect)):
        for j, other in enumerate(pieces):
            tree = trees[j]
            if j == i or tree is None or not len(ks):
                continue
            for row, hits in zip(ks, tree.query_ball_point(pc.p[ks], radius)):
                if hits and np.any(np.abs(other.sim[inspect[j][hits]] - pc.sim[row]) <= window):
                    out[i][row, j] = True
    return out


_FLOWN_TIMINGS = BoundedMemo(256)


def _flown_timing(pc: _Piece, cfg, stop_all: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_parametrise_sortie` of ``pc`` with its imposed waits and synchronisation stops
    (``stop_all``: stopping at every inspection waypoint); remembered: a de-confliction round
    changes one UAV's waits and re-times all."""
    key = (
        tuple(
            getattr(cfg, name)
            for name in (
                "v_max",
                "a_max",
                "j_max",
                "yaw_rate_max",
                "omega_max",
                "speed_min",
                "acceptance_radius",
                "stop_for_photos",
                "photo_min_interval",
                "exposure_time",
                "max_blur_px",
                "pixel_angle",
            )
        ),
        stop_all,
        array_key(pc.p, pc.n, pc.kind, pc.photo, pc.base_hold, pc.distance, pc.sync_stop),
    )
    return _FLOWN_TIMINGS.get(
        key,
        lambda: _parametrise_sortie(
            pc.p,
            pc.n,
            pc.kind,
            pc.photo,
            cfg,
            base_hold=pc.base_hold,
            stop_inspection=stop_all,
            distance=pc.distance,
            extra_stop=pc.sync_stop,
        ),
    )


def _conflict(a: "Mission", b: "Mission", cfg, t0: float, t1: float) -> bool:
    """Whether ``a`` and ``b`` come closer than the separation limit during ``[t0, t1]``."""
    if t1 <= t0 or not cfg.min_separation:
        return False
    grid = np.arange(t0, t1 + cfg.separation_dt, cfg.separation_dt)
    pa, aa, _ = a.state_at(grid)
    pb, ab, _ = b.state_at(grid)
    close = np.linalg.norm(pa - pb, axis=1) < cfg.min_separation - cfg.separation_tolerance
    return bool(np.any(close & (aa | ab)))


def _ground_wait(pc: _Piece) -> np.ndarray:
    """``(W,)`` the piece's wait on the ground before take-off, as a base hold."""
    out = np.zeros(len(pc.t))
    out[0] = pc.hold[0]
    return out


def _stagger_takeoffs(
    routes: list[_Route], pieces: list[_Piece], cfg, ground_z: float, step: float = 3.0, max_delay: float = 600.0
) -> list[_Piece]:
    """Delay take-offs (on the ground, no battery spent), one UAV after the other, until no
    UAV's way out to its first inspection waypoint crosses another UAV."""
    if len(pieces) < 2 or not cfg.min_separation:
        return pieces
    pieces = [dataclasses.replace(pc, t=pc.t.copy(), hold=pc.hold.copy(), base_hold=_ground_wait(pc)) for pc in pieces]
    missions = [_piece_mission(r, pc, ground_z, cfg) for r, pc in zip(routes, pieces)]
    first = [int(np.flatnonzero(pc.kind == INSPECT)[0]) for pc in pieces]
    for i in sorted(range(len(pieces)), key=lambda i: pieces[i].t[first[i]]):
        pc = pieces[i]
        base = pc.base_hold
        assert base is not None  # set by _ground_wait above
        others = [m for j, m in enumerate(missions) if j != i]
        while base[0] < max_delay and any(_conflict(missions[i], m, cfg, pc.hold[0], pc.t[first[i]]) for m in others):
            base[0] += step
            pc.hold[0] += step
            pc.t[1:] += step
            missions[i] = _piece_mission(routes[i], pc, ground_z, cfg)
    return pieces


def _stagger_returns(
    routes: list[_Route], pieces: list[_Piece], cfg, ground_z: float, step: float = 3.0, max_waits: int = 120
) -> list[_Piece]:
    """Delay the flights home of a synchronised fleet sortie, one UAV after the other, until
    no return crosses another UAV: the UAV hovers at its last inspection waypoint (a stop)
    ``step`` s at a time, as long as the battery allows. Returns start together after a
    synchronised sortie, and their paths often cross. UAVs go in order of their return;
    one that cannot wait long enough (it hovers in the way of an earlier one) is moved to
    the front and the staggering starts again. At most ``max_waits`` waits in all: a fleet
    whose returns cannot be untangled by waiting is left to the validator (which refuses it)
    instead of being searched for minutes."""
    if len(pieces) < 2 or not cfg.min_separation:
        return pieces
    last = [int(np.flatnonzero(pc.kind == INSPECT)[-1]) for pc in pieces]
    order = sorted(range(len(pieces)), key=lambda i: pieces[i].t[last[i]])
    waits_left = max_waits
    for _ in range(len(pieces)):
        out = [_copy_timing(pc) for pc in pieces]
        missions = [_piece_mission(r, pc, ground_z, cfg) for r, pc in zip(routes, out)]
        stuck = None
        for rank, i in enumerate(order):
            pc, k = out[i], last[i]
            start = pc.t[k]
            fixed, later = order[:rank], order[rank + 1 :]

            def conflicts() -> bool:
                # The UAVs already scheduled home in full, the others until they leave.
                return any(_conflict(missions[i], missions[j], cfg, start, pc.t[-1]) for j in fixed) or any(
                    _conflict(missions[i], missions[j], cfg, start, min(pc.t[-1], out[j].t[last[j]])) for j in later
                )

            while conflicts():
                waits_left -= 1
                if waits_left < 0:
                    return pieces
                if pc.t[-1] - pc.hold[0] + step > cfg.max_sortie_time:
                    stuck = i
                    break
                pc.hold[k] += step
                assert pc.base_hold is not None  # every piece has one here (_ground_wait)
                pc.base_hold[k] += step  # kept when the sortie is synchronised again
                pc.t[k + 1 :] += step
                missions[i] = _piece_mission(routes[i], pc, ground_z, cfg)
            if stuck is not None:
                break
        if stuck is None or order[0] == stuck:
            return out if stuck is None else pieces  # no order found: the validator decides
        order = [stuck] + [j for j in order if j != stuck]
    return pieces


def _take_turns(active: list[_Route], pieces: dict[int, _Piece], cfg, ground_z: float, step: float = 5.0) -> dict:
    """Delay the take-off of UAVs of one fleet sortie (a wait on the ground: no battery spent)
    until no two come too close on the validator's own check, one UAV at a time in the order
    of their encounters: each waits in ``step`` s until it is clear of every UAV already
    scheduled (at the latest until they have all landed). Slow but always flyable when the
    pads are separated; used only when de-confliction and other cut times failed."""
    out = {uav: _copy_timing(pc) for uav, pc in pieces.items()}
    for pc in out.values():
        pc.base_hold = _ground_wait(pc)
    missions = {r.uav: _piece_mission(r, out[r.uav], ground_z, cfg) for r in active}
    route = {r.uav: r for r in active}
    order = [r.uav for r in active]
    encounter = _first_encounter([missions[u] for u in order], cfg)
    # The later UAV of each encounter waits: the first one's partner, then the rest.
    if encounter is not None:
        late = order[encounter.j]
        order = [u for u in order if u != late] + [late]
    scheduled: list[int] = []
    dt = cfg.separation_dt
    shift = int(round(step / dt))
    if not cfg.min_separation or abs(shift * dt - step) > 1e-9:
        shift = 0  # no whole number of grid steps: each wait is sampled again
    states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for uav in order:
        pc = out[uav]
        horizon = max((missions[u].t[-1] for u in scheduled), default=0.0)
        if shift and scheduled:
            # A wait on the ground shifts the whole sortie in time: its states on the common
            # grid are sampled once and shifted by whole grid steps (the others' are fixed).
            end = max(missions[uav].t[-1], horizon) + horizon + 2 * step
            grid = np.arange(0.0, end + dt, dt)
            for u in scheduled:
                if u not in states or len(states[u][0]) < len(grid):
                    pos, air, _ = missions[u].state_at(grid)
                    states[u] = (pos, air)
            own_pos, own_air, _ = missions[uav].state_at(grid)
            waited = 0
            while True:
                n = int(np.searchsorted(grid, max(missions[uav].t[-1] + waited * step, horizon) + 1e-9, side="right"))
                n = min(n, len(grid))
                k = np.arange(n) - waited * shift
                before = k < 0
                kk = np.clip(k, 0, None)
                pos = np.where(before[:, None], own_pos[0], own_pos[kk])
                air = np.where(before, False, own_air[kk])
                limit = cfg.min_separation - cfg.separation_tolerance
                if not any(
                    np.any((np.linalg.norm(pos - states[u][0][:n], axis=1) < limit) & (air | states[u][1][:n]))
                    for u in scheduled
                ):
                    break
                if pc.hold[0] + waited * step > horizon + step:
                    break  # clear of the air, still too close: a pad; the validator names it
                waited += 1
            if waited:
                pc.hold[0] += waited * step
                assert pc.base_hold is not None
                pc.base_hold[0] += waited * step
                pc.t[1:] += waited * step
                missions[uav] = _piece_mission(route[uav], pc, ground_z, cfg)
            scheduled.append(uav)
            continue
        while any(
            _conflict(missions[uav], missions[u], cfg, 0.0, max(missions[uav].t[-1], horizon)) for u in scheduled
        ):
            if pc.hold[0] > horizon + step:
                break  # clear of the air, still too close: a pad; the validator names it
            pc.hold[0] += step
            assert pc.base_hold is not None
            pc.base_hold[0] += step
            pc.t[1:] += step
            missions[uav] = _piece_mission(route[uav], pc, ground_z, cfg)
        scheduled.append(uav)
    return out


def _copy_timing(pc: _Piece) -> _Piece:
    """A copy of ``pc`` whose times and holds (and imposed waits) can be changed."""
    base = np.zeros(len(pc.t)) if pc.base_hold is None else pc.base_hold.copy()
    return dataclasses.replace(pc, t=pc.t.copy(), hold=pc.hold.copy(), base_hold=base)


def _deconflict(
    routes: list[_Route],
    pieces: list[_Piece],
    cfg,
    ground_z: float,
    max_rounds: int = 40,
    waits: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0),
    reroute=None,
    fits=None,
) -> list[_Piece]:
    """Re-time one synchronised fleet sortie until no two UAVs come too close.

    The plan's separation carries over only approximately: waypoint legs are flown on
    trapezoid profiles instead of the simulated motion, thinning moves the path by up to
    ``position_tolerance``, and the ways in and out (which meet at the ceiling when the
    transit layers run out) are not in the plan at all. So the flown sortie is checked
    (:func:`_first_encounter`) and the earliest encounter is resolved by a wait before the
    leg on which it happens (on the way in: an earlier arrival at the entry, see
    :attr:`_Piece.entry_lead`), for one of the two UAVs: the shortest of ``waits`` after which
    that encounter is gone (the first remaining one comes later than that wait alone would
    delay it), the UAV
    with the shorter wait; if no wait resolves it, the choice that pushes it furthest. The
    sortie is synchronised again after each wait, so the other UAVs wait for the delayed
    one at later plan times and the fleet stays on the plan's clock. On the ways in and out,
    when ``reroute(i, piece, way_in) -> piece | None`` is given, a UAV whose way is a
    straight leg may instead go up-over-down (tried before any wait): two UAVs that start
    or end a sortie close to each other can otherwise each pass the other's hover point. No wait may break the
    battery limit, nor (``fits(pieces) -> bool``) the format's item cap. Returns the best pieces found (the validator has the last word)."""
    if len(pieces) < 2 or not cfg.min_separation:
        return pieces

    def encounter(ps):
        return _first_encounter([_piece_mission(r, pc, ground_z, cfg) for r, pc in zip(routes, ps)], cfg)

    def key(e):  # larger is better
        return (math.inf, math.inf) if e is None else (e.t, e.dist)

    pieces = [_copy_timing(pc) for pc in pieces]
    current = encounter(pieces)
    for _ in range(max_rounds):
        if current is None:
            break
        resolved, pushed = None, None  # (wait, trial, encounter)
        for u, k in ((current.i, current.ki), (current.j, current.kj)):
            inspect = np.flatnonzero(pieces[u].kind == INSPECT)
            way_in, way_out = k <= int(inspect[0]), k > int(inspect[-1])
            can_reroute = reroute is not None and (
                (way_out and pieces[u].straight_return) or (way_in and pieces[u].straight_go)
            )
            for wait in ((0.0,) if can_reroute else ()) + tuple(waits):
                if resolved is not None and wait >= resolved[0]:
                    break
                trial = [_copy_timing(pc) for pc in pieces]
                if wait == 0.0:  # climb first on the way home, same waits up to there
                    new = reroute(u, pieces[u], way_in)
                    if new is None:
                        continue
                    if way_in:  # the ground wait and the holds from the first inspection waypoint on
                        shift = int(np.flatnonzero(new.kind == INSPECT)[0]) - int(inspect[0])
                        new.base_hold = np.zeros(len(new.p))
                        new.base_hold[0] = trial[u].base_hold[0]
                        new.base_hold[int(inspect[0]) + shift :] = trial[u].base_hold[int(inspect[0]) :]
                    else:
                        last = int(inspect[-1])
                        new.base_hold = np.concatenate(
                            [trial[u].base_hold[: last + 1], np.zeros(len(new.p) - last - 1)]
                        )
                    new.entry_lead = pieces[u].entry_lead
                    trial[u] = new
                elif way_in:  # all arrive together: only coming earlier separates the ways in
                    trial[u].entry_lead += wait
                else:
                    trial[u].base_hold[max(k - 1, 0)] += wait
                trial = _synchronise(trial, cfg)
                if max(pc.t[-1] - pc.hold[0] for pc in trial) > cfg.max_sortie_time + 1e-6:
                    break
                if fits is not None and not fits(trial):
                    continue
                e = encounter(trial)
                if e is None or e.t > current.t + wait + 1.0:  # gone, not just delayed with the UAV
                    resolved = (wait, trial, e)
                    break
                if pushed is None or key(e) > key(pushed[2]):
                    pushed = (wait, trial, e)
        best = resolved or pushed
        if best is None or key(best[2]) <= key(current):
            break
        pieces, current = best[1], best[2]
    return pieces


def _stretch_leg(pc: _Piece, k: int, delay: float, legs: np.ndarray, extra: np.ndarray, cfg) -> bool:
    """Make leg ``k`` (waypoint ``k-1`` to ``k``) of ``pc`` arrive ``delay`` s later: lower its
    cruise speed between the same junction speeds (jerk-limited profile, not below
    ``speed_min``), and wait at ``k-1`` for the rest when the UAV stops there. Returns False
    when a wait is left over at a waypoint passed in flight (it is added all the same, for the
    sweep to go on; the caller times the sortie again with a stop there)."""
    T = legs[k - 1] + delay
    L = float(np.linalg.norm(pc.p[k] - pc.p[k - 1]))
    a, j = cfg.a_max, cfg.j_max
    v0, v1 = float(pc.v_j[k - 1]), float(pc.v_j[k])
    if L <= _EPS_LEG:
        extra[k - 1] += delay
        return v0 == 0
    if v0 == 0 and v1 == 0:
        vc = float(cruise_for_time(L, T, cfg.v_max, a, j))
        if vc < cfg.speed_min:
            vc = min(cfg.speed_min, cfg.v_max, reachable_speed_scalar(0.0, 0.5 * L, a, j))  # fastest stop-to-stop
        t_fly = float(leg_time(L, 0.0, 0.0, vc, a, j))
        if t_fly <= T + 1e-9:
            pc.speed[k] = vc
            legs[k - 1] = t_fly
            extra[k - 1] += T - t_fly
            return True
        extra[k - 1] += delay
        return True
    # Between junction speeds: the leg's time falls as its cruise rises from max(v0, v1).
    lo, hi = max(v0, v1, cfg.speed_min), max(float(pc.speed[k]), v0, v1)
    if leg_time_scalar(L, v0, v1, lo, a, j) >= T:
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if leg_time_scalar(L, v0, v1, mid, a, j) >= T:
                lo = mid
            else:
                hi = mid
        vc = lo
    else:
        vc = lo
    t_fly = leg_time_scalar(L, v0, v1, vc, a, j)
    pc.speed[k] = vc
    legs[k - 1] = t_fly
    left = T - t_fly
    if left > 1e-6:
        extra[k - 1] += left
        return v0 == 0
    return True
