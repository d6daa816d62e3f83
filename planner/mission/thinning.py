"""From dense samples to few waypoints: camera-axis smoothing, Douglas-Peucker thinning that keeps
the clearance, and photo selection."""

from __future__ import annotations

import math

import numpy as np

from planner.mission.angles import _angle_between, _unit


def thin_samples(
    p: np.ndarray,
    n: np.ndarray,
    *,
    position_tolerance: float | np.ndarray,
    direction_tolerance: float,
    keep: np.ndarray | None = None,
    surface=None,
    min_clearance: float = 0.0,
    clearance_step: float = 0.1,
    clearance_floor: float | None = None,
) -> np.ndarray:
    """Indices of the samples to keep as waypoints.

    ``p, n: (T, 3)`` positions and unit camera axes. Every dropped sample lies within
    ``position_tolerance`` (a number, or ``(T,)`` per sample) of the leg between the kept samples around it, and its camera
    axis within ``direction_tolerance`` of the axis interpolated linearly (by distance
    along the path, or by sample index on the spot) between theirs. Samples in ``keep``
    (indices) are always kept. With a ``surface`` (:class:`planner.geometry.surface.SurfaceQuery`),
    a leg is also split until it keeps ``min_clearance`` (or joins adjacent samples); with a
    ``clearance_floor`` below it, a leg whose own end samples are closer than ``min_clearance``
    needs only as much as they have, not less than the floor (a planner sample a few cm inside
    the limit does not force every leg around it to be split down to the samples).

    Douglas-Peucker on the combined normalised error, all open legs of one level at once;
    about ``log T`` vectorised passes over the samples. Returns sorted ``(W,) int``.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    n = _unit(np.asarray(n, dtype=np.float64).reshape(-1, 3))
    T = len(p)
    if T <= 2:
        return np.arange(T)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    pos_tol = np.broadcast_to(np.asarray(position_tolerance, dtype=np.float64), (T,))
    kept = np.zeros(T, dtype=bool)
    kept[[0, T - 1]] = True
    if keep is not None and len(keep):
        kept[np.asarray(keep, dtype=int)] = True
    end_clearance = np.full(T, np.nan)  # distances of the samples that end a checked leg
    marks = np.flatnonzero(kept)
    i, j = marks[:-1], marks[1:]
    open_ = j - i > 1
    i, j = i[open_], j[open_]
    while len(i):
        counts = j - i - 1
        chord = np.repeat(np.arange(len(i)), counts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        k = np.arange(counts.sum()) - np.repeat(starts, counts) + np.repeat(i + 1, counts)
        a, b = p[i][chord], p[j][chord]
        ab = b - a
        ab2 = np.sum(ab * ab, axis=1)
        u_pos = np.clip(np.sum((p[k] - a) * ab, axis=1) / np.maximum(ab2, 1e-24), 0.0, 1.0)
        d_pos = np.linalg.norm(p[k] - (a + u_pos[:, None] * ab), axis=1)
        span = (arc[j] - arc[i])[chord]
        u_dir = np.where(
            span > 1e-9, (arc[k] - arc[i][chord]) / np.maximum(span, 1e-12), (k - i[chord]) / (j - i)[chord]
        )
        interp = (1 - u_dir)[:, None] * n[i][chord] + u_dir[:, None] * n[j][chord]
        good = np.linalg.norm(interp, axis=1) > 1e-6
        d_dir = np.where(good, _angle_between(n[k], interp), np.pi)
        err = np.maximum(d_pos / pos_tol[k], d_dir / direction_tolerance)
        worst = np.maximum.reduceat(err, starts)
        # First sample of each chord that attains its maximum error.
        at_max = err >= worst[chord]
        first = np.full(len(i), -1)
        hit = np.flatnonzero(at_max)
        first_pos = np.unique(chord[hit], return_index=True)
        first[first_pos[0]] = k[hit[first_pos[1]]]
        split = worst > 1.0
        if surface is not None and min_clearance > 0:
            ok = ~split
            if ok.any():
                clear = surface.segment_min_distance(p[i[ok]], p[j[ok]], step=clearance_step)
                need = np.full(len(clear), float(min_clearance))
                if clearance_floor is not None and clearance_floor < min_clearance:
                    ends = np.concatenate([i[ok], j[ok]])
                    unknown = np.unique(ends[np.isnan(end_clearance[ends])])
                    if len(unknown):
                        end_clearance[unknown] = surface.distance(p[unknown])
                    least = np.minimum(end_clearance[i[ok]], end_clearance[j[ok]])
                    need = np.clip(least, clearance_floor, min_clearance)
                bad = np.zeros(len(i), dtype=bool)
                bad[np.flatnonzero(ok)] = clear < need
                # Split clearance-limited chords in the middle (their error may be ~0).
                first = np.where(bad & ~split, (i + j) // 2, first)
                split |= bad
        kept[first[split]] = True
        mid = first[split]
        ni = np.concatenate([i[split], mid])
        nj = np.concatenate([mid, j[split]])
        open_ = nj - ni > 1
        i, j = ni[open_], nj[open_]
    return np.flatnonzero(kept)


# --------------------------------------------------------------------------------------
# Photos
# --------------------------------------------------------------------------------------


def select_photos(
    p: np.ndarray, n: np.ndarray, contributing: np.ndarray, *, spacing: float, angle: float
) -> np.ndarray:
    """Indices of photo samples: contributing samples at least ``spacing`` metres along the
    path or ``angle`` radians of camera turn after the previous photo (one linear pass).

    ``p, n: (T, 3)``, ``contributing: (T,) bool``. Returns sorted ``(P,) int``.
    """
    p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    cand = np.flatnonzero(np.asarray(contributing, dtype=bool))
    out = []
    last_s, last_n = -np.inf, np.zeros(3)  # no photo yet: the spacing test decides
    cos_limit = math.cos(angle)
    for k in cand:
        if arc[k] - last_s >= spacing or float(np.dot(n[k], last_n)) <= cos_limit:
            out.append(k)
            last_s, last_n = arc[k], n[k]
    return np.asarray(out, dtype=int)


def smooth_directions(t: np.ndarray, n: np.ndarray, window: float) -> np.ndarray:
    """Centred moving average of unit axes ``n: (T, 3)`` sampled at times ``t: (T,)`` over
    ``window`` seconds, renormalised; ``(T, 3)``. Averages that nearly cancel (an axis
    reversing inside the window) keep the raw axis. One pass with cumulative sums."""
    n = _unit(np.asarray(n, dtype=np.float64).reshape(-1, 3))
    t = np.asarray(t, dtype=np.float64)
    if window <= 0 or len(n) < 3:
        return n
    lo = np.searchsorted(t, t - window / 2, side="left")
    hi = np.searchsorted(t, t + window / 2, side="right")
    csum = np.concatenate([np.zeros((1, 3)), np.cumsum(n, axis=0)])
    mean = (csum[hi] - csum[lo]) / (hi - lo)[:, None]
    good = np.linalg.norm(mean, axis=1) > 0.5
    return np.where(good[:, None], _unit(mean), n)
