"""Vector, pitch-band and barrier helpers of the chapter 7 controllers (pure functions on
``(N, 3)`` arrays)."""

from __future__ import annotations

import math

import numpy as np

from planner.scenario import VehicleLimits


def _norm(v: np.ndarray) -> np.ndarray:
    """``(N,)`` Euclidean norms of ``v: (N, 3)``."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _saturate(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale the rows of ``v: (N, 3)`` down to norm <= ``limit`` (direction kept)."""
    nv2 = np.einsum("ij,ij->i", v, v)
    if not len(v) or nv2.max() <= limit * limit:  # the common case: nothing to scale
        return v
    nv = np.sqrt(nv2)
    scale = np.where(nv > limit, limit / np.maximum(nv, 1e-300), 1.0)
    return v * scale[:, None]


def _tangent(n: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Projection ``(I - n n^T) g`` of ``g: (N, 3)`` on the tangent planes at ``n: (N, 3)``."""
    return g - np.einsum("ij,ij->i", n, g)[:, None] * n


def _rotate(n: np.ndarray, ndot: np.ndarray, dt: float) -> np.ndarray:
    """Exact step on the sphere: rotate ``n`` towards the tangent ``ndot`` by |ndot| dt."""
    speed = _norm(ndot)
    moving = speed > 1e-12
    out = n.copy()
    if moving.any():
        u = ndot[moving] / speed[moving, None]
        ang = speed[moving] * dt
        out[moving] = n[moving] * np.cos(ang)[:, None] + u * np.sin(ang)[:, None]
    return out / _norm(out)[:, None]


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v: (N, 3)`` scaled to unit length."""
    return v / np.maximum(_norm(v), 1e-12)[:, None]


def _any_orthogonal(n: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to the unit vector ``n: (3,)``."""
    other = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    z = np.cross(n, other)
    return z / np.linalg.norm(z)


# The planned axes keep this far inside a gimbal limit below +90 / above -90 deg: a mission
# averages and interpolates axes (planner.mission: 0.5 s smoothing, chords between
# thinned waypoints), which lifts an axis that yaws along the upper edge of the band (the
# chord of a latitude circle bulges poleward); on the turbine at +30 deg that was 0.51 deg
# with a 0.5 deg margin (Litchi refused it), at most 0.14 deg with this one.
_PITCH_MARGIN_DEG = 1.0


def _pitch_band(vehicle: VehicleLimits) -> tuple[float, float] | None:
    """``(sin(min), sin(max))`` of the vehicle's gimbal pitch range (``_PITCH_MARGIN_DEG``
    inside each limit that is not straight down / up), or None when it spans the whole
    sphere (-90..+90 deg: no constraint on the camera axis)."""
    lo, hi = vehicle.gimbal_pitch_min_deg, vehicle.gimbal_pitch_max_deg
    if lo <= -90.0 and hi >= 90.0:
        return None
    lo = -90.0 if lo <= -90.0 else lo + _PITCH_MARGIN_DEG
    hi = 90.0 if hi >= 90.0 else hi - _PITCH_MARGIN_DEG
    if lo >= hi:  # a range narrower than the margins: its middle
        lo = hi = 0.5 * (vehicle.gimbal_pitch_min_deg + vehicle.gimbal_pitch_max_deg)
    return math.sin(math.radians(lo)), math.sin(math.radians(hi))


def _in_band(n: np.ndarray, band: tuple[float, float] | None, tol: float = 1e-9) -> np.ndarray:
    """``(K,)`` whether the unit axes ``n: (K, 3)`` have their pitch ``asin(n_z)`` in the band."""
    if band is None:
        return np.ones(len(n), dtype=bool)
    return (n[:, 2] >= band[0] - tol) & (n[:, 2] <= band[1] + tol)


def _clip_pitch(n: np.ndarray, band: tuple[float, float] | None, heading: np.ndarray | None = None) -> np.ndarray:
    """Nearest axes in the pitch band to the unit axes ``n: (K, 3)``: ``n_z`` clipped to
    the band, the horizontal part rescaled (same heading). Where ``n`` is (nearly)
    vertical, the heading of ``heading: (K, 3)`` is used (default +x)."""
    if band is None:
        return n
    z = np.clip(n[:, 2], band[0], band[1])
    out = n.copy()
    change = z != n[:, 2]
    if not change.any():
        return out
    h = n[change, :2]
    hn = np.linalg.norm(h, axis=1)
    flat = hn < 1e-9
    if flat.any():
        alt = np.tile([1.0, 0.0], (int(flat.sum()), 1)) if heading is None else heading[change][flat, :2]
        an = np.linalg.norm(alt, axis=1)
        alt = np.where(an[:, None] > 1e-9, alt / np.maximum(an, 1e-12)[:, None], [[1.0, 0.0]])
        h[flat], hn[flat] = alt, 1.0
    zc = z[change]
    out[change, :2] = h / hn[:, None] * np.sqrt(np.maximum(1.0 - zc * zc, 0.0))[:, None]
    out[change, 2] = zc
    return out


def _band_tangent(n: np.ndarray, ndot: np.ndarray, band: tuple[float, float] | None, tol: float = 1e-6) -> np.ndarray:
    """Remove from the turn rates ``ndot: (K, 3)`` (tangent at ``n: (K, 3)``) the pitch
    component that would take an axis on the edge of the band out of it (projection on
    the tangent cone: the ascent direction stays an ascent, ``g . P g >= 0``)."""
    if band is None or not len(n):
        return ndot
    up = np.array([0.0, 0.0, 1.0]) - n[:, 2:3] * n  # towards the zenith, tangent
    un = _norm(up)
    ok = un > 1e-9
    up = np.where(ok[:, None], up / np.maximum(un, 1e-12)[:, None], 0.0)
    c = np.einsum("ij,ij->i", ndot, up)
    out_ = ((n[:, 2] >= band[1] - tol) & (c > 0)) | ((n[:, 2] <= band[0] + tol) & (c < 0))
    if not out_.any():
        return ndot
    ndot = ndot.copy()
    ndot[out_] -= c[out_, None] * up[out_]
    return ndot


# Viewing directions tried around a landmark's normal for target poses (rings, nearest first).
_TILTS = np.radians([15.0, 30.0, 45.0, 60.0, 75.0])
_AZIMUTHS = np.arange(8) * np.pi / 4


def _ring_frame(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``u, w: (K, 3)`` completing each unit normal ``m: (K, 3)`` to an
    orthonormal frame."""
    u = _unit(np.cross(m, np.where(np.abs(m[:, 0:1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])))
    return u, np.cross(m, u)


def _tilted(m: np.ndarray, u: np.ndarray, w: np.ndarray, tilt: float, azim: np.ndarray) -> np.ndarray:
    """``(K, A, 3)`` unit directions ``cos(tilt) m + sin(tilt) (cos(a) u + sin(a) w)`` for
    every frame ``m, u, w: (K, 3)`` and azimuth ``a`` of ``azim: (A,)``."""
    return np.cos(tilt) * m[:, None, :] + np.sin(tilt) * (
        np.cos(azim)[None, :, None] * u[:, None, :] + np.sin(azim)[None, :, None] * w[:, None, :]
    )


def _barrier_speed(excess: np.ndarray, width: float, gain: float, v_max: float) -> np.ndarray:
    """Push speed of the collision barrier at ``excess`` metres beyond the safety distance.

    The gradient of the seed's 6.32 barrier grows like 1/e^3 near the body; shifted to
    vanish at the edge of its band: ``gain v_max ((w/e)^3 - 1)`` for 0 < e < w.
    """
    if width <= 0:
        return np.zeros_like(excess)
    e = np.maximum(excess, 1e-3 * width)
    return np.where(excess < width, gain * v_max * ((width / e) ** 3 - 1.0), 0.0)
