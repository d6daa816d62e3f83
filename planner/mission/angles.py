"""Camera-axis angles: ENU yaw, gimbal pitch, compass heading and small vector helpers."""

from __future__ import annotations

import numpy as np


def camera_heading(n: np.ndarray) -> np.ndarray:
    """ENU yaw ``atan2(n_y, n_x)`` of camera axes ``n: (W, 3)`` -> ``(W,)`` rad.

    Where the axis is (nearly) vertical the heading is undefined; it is carried over from
    the previous waypoint (or the next one at the start).
    """
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    horizontal = np.hypot(n[:, 0], n[:, 1])
    yaw = np.arctan2(n[:, 1], n[:, 0])
    ok = horizontal > 1e-3
    if not ok.any():
        return np.zeros(len(n))
    idx = np.where(ok, np.arange(len(n)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(ok))
    idx[idx < 0] = first
    return yaw[idx]


def gimbal_pitch(n: np.ndarray) -> np.ndarray:
    """Gimbal pitch ``asin(n_z)`` of unit axes ``n: (W, 3)`` -> ``(W,)`` rad."""
    n = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    return np.arcsin(np.clip(n[:, 2], -1.0, 1.0))


def compass_heading_deg(yaw_enu: np.ndarray) -> np.ndarray:
    """Compass heading in degrees [0, 360) (clockwise from north) of ENU yaws (rad)."""
    return np.mod(90.0 - np.degrees(np.asarray(yaw_enu, dtype=np.float64)), 360.0)


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(norm, 1e-12)


def _angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1.0, 1.0))


def _blend_axes(a: np.ndarray, b: np.ndarray, f: np.ndarray | float) -> np.ndarray:
    """Unit axes a fraction ``f`` of the way from ``a`` to ``b`` (``(..., 3)``, linear, then
    normalised), their gimbal pitch kept between the two ends': the normalised blend of two
    axes tilted up to opposite sides points higher than either (the great circle bulges to
    the pole), past a gimbal limit both ends respect."""
    v = _unit(a + f * (b - a))
    za, zb = np.broadcast_arrays(_unit(a)[..., 2:3], _unit(b)[..., 2:3])
    z = np.clip(v[..., 2:3], np.minimum(za, zb), np.maximum(za, zb))
    if np.array_equal(z, v[..., 2:3]):
        return v
    horizontal = v[..., :2]
    h = np.linalg.norm(horizontal, axis=-1, keepdims=True)
    # A blend pointing straight up or down keeps a's horizontal direction.
    fallback = np.broadcast_to(_unit(a)[..., :2], horizontal.shape)
    fb = np.linalg.norm(fallback, axis=-1, keepdims=True)
    direction = np.where(h > 1e-9, horizontal / np.maximum(h, 1e-12), fallback / np.maximum(fb, 1e-12))
    return np.concatenate([direction * np.sqrt(np.clip(1.0 - z * z, 0.0, None)), z], axis=-1)


def held_pitch(pitch: np.ndarray, photo: np.ndarray, tolerance: float) -> np.ndarray:
    """``(W,)`` gimbal pitch commanded along a route of planned pitches ``pitch: (W,)`` (rad)
    with photos at ``photo: (W,) bool``: the fewest pitch changes that keep every photo within
    ``tolerance`` of its planned pitch (:func:`_held`)."""
    return _held(pitch, photo, tolerance, circular=False)


def held_heading(yaw: np.ndarray, photo: np.ndarray, tolerance: float) -> np.ndarray:
    """As :func:`held_pitch` for the headings ``yaw: (W,)`` (rad, compared modulo 2 pi)."""
    return _held(yaw, photo, tolerance, circular=True)


def _held(values: np.ndarray, photo: np.ndarray, tolerance: float, *, circular: bool) -> np.ndarray:
    """Greedy runs of consecutive photos whose planned ``values`` span at most ``2 tolerance``
    (the fewest such runs: a run is only closed by a photo that cannot join it), each commanded
    at the middle of its span; waypoints between photos keep the run they are in (the value
    changes on the leg to the next run's first photo), those before the first photo take the
    first run's. ``circular``: angles, spans measured from the run's first photo modulo 2 pi.
    Without photos, or with ``tolerance = 0``, the planned values."""
    values = np.asarray(values, dtype=np.float64)
    shots = np.flatnonzero(np.asarray(photo, dtype=bool))
    if tolerance <= 0 or not len(shots):
        return values.copy()
    out = np.empty_like(values)
    start, ref = 0, values[shots[0]]
    lo = hi = 0.0
    for k in shots[1:]:
        d = float(_wrap(values[k] - ref)) if circular else float(values[k] - ref)
        if max(hi, d) - min(lo, d) <= 2 * tolerance:
            lo, hi = min(lo, d), max(hi, d)
            continue
        out[start:k] = ref + 0.5 * (lo + hi)
        start, ref, lo, hi = int(k), values[k], 0.0, 0.0
    out[start:] = ref + 0.5 * (lo + hi)
    return _wrap(out) if circular else out


def axes_from_angles(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """``(W, 3)`` unit axes of ENU headings ``yaw: (W,)`` and gimbal pitches ``pitch: (W,)`` (rad)."""
    c = np.cos(pitch)
    return np.column_stack([c * np.cos(yaw), c * np.sin(yaw), np.sin(pitch)])
