"""A polyline flown within the vehicle's speed and acceleration: corners rounded, then timed.

A polyline's samples flown at a constant speed turn the velocity instantly at every
vertex, which no vehicle can (the orbit baseline's climb to a layer, a viewpoint plan's
roadmap corner: 20-100 m/s^2 measured at 3 m/s). :func:`timed_polyline` flies it as a real
one would:

- every vertex of turn ``theta`` is rounded by a circular arc tangent to both segments,
  of radius ``rho`` at most what cuts the corner by ``max_cut`` (``rho (1 / cos(theta / 2)
  - 1)``; every point of the arc is then within ``max_cut`` of the polyline, so its
  clearance is the polyline's less ``max_cut``) and at most what fits in half of each
  segment (a finely sampled curve becomes its own arcs);
- the along-track speed is capped on each arc by the lateral acceleration
  (``v^2 / rho <= LATERAL_SHARE a_max``) and follows a trapezoid on each piece: the
  along-track acceleration is ``a_max`` on straights and, on an arc, what the arc's
  largest lateral acceleration leaves (``sqrt(a_max^2 - (cap^2 / rho)^2)``, at least
  ``0.6 a_max``), so ``|a| <= a_max`` everywhere;
- the speeds at the pieces' ends come from one forward and one backward pass (rest at
  both ends of the polyline).

A sharp corner gets an arc of a few centimetres passed at a crawl, which is a stop for any
purpose but keeps a single rule. Samples are taken at ``dt`` plus every arc's ends and
middle (chords then stay within ``max_cut`` of the path), so finite differences of the
samples -- weighted means of the true acceleration -- stay within ``a_max`` too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LATERAL_SHARE", "TimedPath", "timed_polyline"]

LATERAL_SHARE = 0.8
"""Most of ``a_max`` an arc spends on turning (leaving at least 0.6 of it along the track)."""
_MARGIN = 0.98
"""Every acceleration is planned at this share of its limit (rounding of the samples)."""


@dataclass
class TimedPath:
    """Samples of a timed polyline."""

    t: np.ndarray
    """``(T,)`` times from 0, increasing."""
    p: np.ndarray
    """``(T, 3)`` positions."""
    progress: np.ndarray
    """``(T,)`` distance flown, m."""
    t_vertex: np.ndarray
    """``(W,)`` when the path passes each polyline vertex (an arc's middle; the ends at 0 and
    ``duration``); every one is a sample time."""
    duration: float
    """Time from rest at the first vertex to rest at the last, s."""


def _pieces(points: np.ndarray, v_max: float, a_max: float, max_cut: float):
    """Straight and arc pieces of the rounded polyline: per piece its kind (0 straight, 1
    arc), length, speed cap, along-track acceleration and geometry (``(start, unit)``, or
    ``(centre, start radius vector, end radius vector, radius, angle)``); the boundaries
    that are stops (a turn without an arc: turning back); per vertex ``(W,)`` how far its
    arc reaches along both segments and the arc's length (0 without an arc)."""
    seg = np.diff(points, axis=0)
    length = np.linalg.norm(seg, axis=1)
    unit = seg / np.maximum(length, 1e-300)[:, None]
    W = len(points)
    tangent = np.zeros(W)  # how far each vertex's arc reaches along both segments
    arcs: dict[int, tuple] = {}
    stops: list[int] = []  # turning vertices without an arc
    for k in range(1, W - 1):
        cos_theta = float(np.clip(unit[k - 1] @ unit[k], -1.0, 1.0))
        theta = math.acos(cos_theta)
        if theta < 1e-6:
            continue  # straight up to rounding (a kink of 1e-6 rad at 3 m/s: 3e-6 m/s)
        if theta > math.pi - 1e-3:
            stops.append(k)  # turning back: no arc, a stop
            continue
        half_tan = math.tan(0.5 * theta)
        cut = 1.0 / math.cos(0.5 * theta) - 1.0
        rho = min(max_cut / cut if cut > 0 else math.inf, 0.5 * min(length[k - 1], length[k]) / half_tan)
        if rho <= 1e-9:
            stops.append(k)
            continue
        tangent[k] = rho * half_tan
        start = points[k] - unit[k - 1] * tangent[k]
        end = points[k] + unit[k] * tangent[k]
        # The centre lies along the bisector of the inner angle, rho / cos(theta/2) away.
        bisector = unit[k] - unit[k - 1]
        bisector /= np.linalg.norm(bisector)
        centre = points[k] + bisector * (rho / math.cos(0.5 * theta))
        arcs[k] = (centre, start - centre, end - centre, rho, theta)
    kind, piece_length, cap, accel, geometry = [], [], [], [], []
    arc_length = np.zeros(W)
    stop_boundaries = []
    for k in range(W - 1):
        a = points[k] + unit[k] * tangent[k]
        straight = length[k] - tangent[k] - tangent[k + 1]
        if straight > 1e-12:
            kind.append(0)
            piece_length.append(straight)
            cap.append(v_max)
            accel.append(_MARGIN * a_max)
            geometry.append((a, unit[k]))
        if k + 1 in arcs:
            centre, r0, r1, rho, theta = arcs[k + 1]
            arc_length[k + 1] = rho * theta
            kind.append(1)
            piece_length.append(rho * theta)
            top = min(v_max, math.sqrt(LATERAL_SHARE * _MARGIN * a_max * rho))
            lateral = top * top / rho  # the most the arc needs, at its cap
            cap.append(top)
            accel.append(math.sqrt(max((_MARGIN * a_max) ** 2 - lateral * lateral, 0.0)))
            geometry.append(arcs[k + 1])
        elif k + 1 in stops:
            stop_boundaries.append(len(kind))
    return kind, np.array(piece_length), np.array(cap), np.array(accel), geometry, stop_boundaries, tangent, arc_length


def _boundary_speeds(length: np.ndarray, cap: np.ndarray, accel: np.ndarray, stops: list[int]) -> np.ndarray:
    """``(P + 1,)`` speeds at the pieces' ends: at rest at both ends and at ``stops``,
    within both adjacent caps, reachable forward and backward under each piece's
    acceleration."""
    P = len(length)
    v = np.zeros(P + 1)
    v[1:P] = np.minimum(cap[:-1], cap[1:])
    v[stops] = 0.0
    for k in range(P):
        v[k + 1] = min(v[k + 1], math.sqrt(v[k] * v[k] + 2.0 * accel[k] * length[k]))
    for k in range(P - 1, -1, -1):
        v[k] = min(v[k], math.sqrt(v[k + 1] * v[k + 1] + 2.0 * accel[k] * length[k]))
    return v


def _piece_timing(length, v0, v1, cap, accel):
    """Per piece: peak speed, times speeding up, cruising and slowing down (trapezoid)."""
    peak = np.minimum(cap, np.sqrt(np.maximum(accel * length + 0.5 * (v0 * v0 + v1 * v1), 0.0)))
    peak = np.maximum(peak, np.maximum(v0, v1))
    t_up = (peak - v0) / accel
    t_down = (peak - v1) / accel
    cruise = np.maximum(length - (peak * peak - v0 * v0) / (2 * accel) - (peak * peak - v1 * v1) / (2 * accel), 0.0)
    t_cruise = np.where(peak > 1e-12, cruise / np.maximum(peak, 1e-12), 0.0)
    return peak, t_up, t_cruise, t_down


def _distance_in_piece(tau, v0, v1, peak, t_up, t_cruise, t_down, accel, length):
    """Distance flown ``tau`` s into a piece (arrays of one value per query)."""
    up = np.minimum(tau, t_up)
    s = v0 * up + 0.5 * accel * up * up
    cruise = np.clip(tau - t_up, 0.0, t_cruise)
    s += peak * cruise
    down = np.clip(tau - t_up - t_cruise, 0.0, t_down)
    s += peak * down - 0.5 * accel * down * down
    return np.minimum(s, length)


def _time_in_piece(s, v0, peak, t_up, t_cruise, accel, length):
    """When a piece's trapezoid has flown ``s`` (the inverse of :func:`_distance_in_piece`)."""
    s_up = v0 * t_up + 0.5 * accel * t_up * t_up
    s_cruise = peak * t_cruise
    up = s <= s_up
    cruise = ~up & (s <= s_up + s_cruise)
    down = ~up & ~cruise
    tau = np.zeros(len(s))
    tau[up] = (np.sqrt(np.maximum(v0[up] ** 2 + 2 * accel[up] * s[up], 0.0)) - v0[up]) / accel[up]
    tau[cruise] = t_up[cruise] + (s[cruise] - s_up[cruise]) / np.maximum(peak[cruise], 1e-12)
    rest = np.minimum(s[down], length[down]) - s_up[down] - s_cruise[down]
    root = np.sqrt(np.maximum(peak[down] ** 2 - 2 * accel[down] * rest, 0.0))
    tau[down] = t_up[down] + t_cruise[down] + (peak[down] - root) / accel[down]
    return tau


def _positions(kind, geometry, piece: np.ndarray, s: np.ndarray) -> np.ndarray:
    out = np.empty((len(piece), 3))
    for k in np.unique(piece).tolist():
        rows = piece == k
        if kind[k] == 0:
            a, u = geometry[k]
            out[rows] = a + s[rows, None] * u
        else:
            centre, r0, r1, rho, theta = geometry[k]
            phi = s[rows] / rho
            # Slerp between the radius vectors (both of length rho, theta apart).
            sin_theta = math.sin(theta)
            w0 = np.sin(theta - phi) / sin_theta
            w1 = np.sin(phi) / sin_theta
            out[rows] = centre + w0[:, None] * r0 + w1[:, None] * r1
    return out


def timed_polyline(
    points: np.ndarray, *, v_max: float, a_max: float, dt: float, max_cut: float = 0.02, duration: float | None = None
) -> TimedPath:
    """Fly ``points: (W, 3)`` from rest to rest within ``v_max`` and ``a_max`` (module
    docstring), sampled every ``dt`` s. ``duration``: when longer than the fastest flight,
    the same flight slowed down uniformly to last that long (its accelerations scale by the
    square of the ratio)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) >= 2:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-12])
        kept_index = np.cumsum(keep) - 1
        points_kept = points[keep]
    else:
        kept_index, points_kept = np.zeros(len(points), dtype=np.int64), points
    if len(points_kept) < 2:
        hold = float(duration or 0.0)
        t = np.array([0.0, hold]) if hold > 0 else np.zeros(1)
        return TimedPath(
            t=t,
            p=np.repeat(points[:1], len(t), axis=0),
            progress=np.zeros(len(t)),
            t_vertex=np.zeros(len(points)),
            duration=hold,
        )
    # Arcs round the turning vertices only: a straight run sampled finely stays one segment
    # (the half-segment limit would otherwise shrink the arcs of the corners between them).
    seg = np.diff(points_kept, axis=0)
    unit = seg / np.linalg.norm(seg, axis=1)[:, None]
    turning = np.arccos(np.clip(np.sum(unit[:-1] * unit[1:], axis=1), -1.0, 1.0)) >= 1e-6
    corner = np.flatnonzero(np.concatenate([[True], turning, [True]]))
    kind, length, cap, accel, geometry, stops, tangent, arc_length = _pieces(points_kept[corner], v_max, a_max, max_cut)
    v = _boundary_speeds(length, cap, accel, stops)
    v0, v1 = v[:-1], v[1:]
    peak, t_up, t_cruise, t_down = _piece_timing(length, v0, v1, cap, accel)
    t_piece = t_up + t_cruise + t_down
    t_start = np.concatenate([[0.0], np.cumsum(t_piece)])
    s_start = np.concatenate([[0.0], np.cumsum(length)])
    fastest = float(t_start[-1])
    scale = duration / fastest if duration is not None and duration > fastest > 0 else 1.0
    # Where the path passes each vertex: distance along the polyline mapped to distance
    # along the path (1:1 on straights; an arc's two tangent lengths onto the arc).
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    corner_along, has_arc = along[corner], arc_length > 0
    poly_marks = np.concatenate(
        [[0.0], np.column_stack([corner_along - tangent, corner_along + tangent])[has_arc].ravel(), [along[-1]]]
    )
    shrink = np.cumsum(np.where(has_arc, 2 * tangent - arc_length, 0.0))  # path shorter by this past each arc
    before = np.concatenate([[0.0], shrink[:-1]])
    path_marks = np.concatenate(
        [
            [0.0],
            np.column_stack([corner_along - tangent - before, corner_along - tangent - before + arc_length])[
                has_arc
            ].ravel(),
            [s_start[-1]],
        ]
    )
    s_vertex = np.interp(along, poly_marks, path_marks)
    vertex_piece = np.clip(np.searchsorted(s_start, s_vertex, side="right") - 1, 0, len(kind) - 1)
    j = vertex_piece
    t_kept = t_start[j] + _time_in_piece(
        s_vertex - s_start[j], v0[j], peak[j], t_up[j], t_cruise[j], accel[j], length[j]
    )
    t_kept[0], t_kept[-1] = 0.0, fastest
    # Sample times: every dt, each piece's ends, each arc's middle and every vertex.
    arc_mid = t_start[:-1][np.asarray(kind) == 1] + 0.5 * t_piece[np.asarray(kind) == 1]
    grid = np.arange(0.0, fastest, dt / scale) if dt > 0 else np.zeros(0)
    times = np.unique(np.concatenate([grid, t_start, arc_mid, t_kept]))
    times = times[np.concatenate([[True], np.diff(times) > 1e-9])]  # one sample per instant
    nearest = np.clip(np.searchsorted(times, t_kept - 1e-9), 0, len(times) - 1)
    t_kept = times[nearest]
    piece = np.clip(np.searchsorted(t_start, times, side="right") - 1, 0, len(kind) - 1)
    tau = times - t_start[piece]
    s = _distance_in_piece(
        tau, v0[piece], v1[piece], peak[piece], t_up[piece], t_cruise[piece], t_down[piece], accel[piece], length[piece]
    )
    p = _positions(kind, geometry, piece, s)
    p[0], p[-1] = points_kept[0], points_kept[-1]
    flown = s_start[piece] + s
    return TimedPath(
        t=times * scale,
        p=p,
        progress=flown,
        t_vertex=t_kept[kept_index] * scale,
        duration=fastest * scale,
    )
