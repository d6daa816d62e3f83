"""Motion blur of a photo taken in passing, and the highest speed that keeps it within a limit.

During an exposure of ``t_e`` seconds a structure point at distance ``d`` moves across the image
by at most ``t_e (v / d + omega)`` radians: ``v / d`` from the translation (the component of the
velocity across the viewing ray, bounded by the speed ``v``) and ``omega`` from the camera's own
turn rate. Divided by the angle of one pixel (``pixel_angle = 2 tan(hfov / 2) / image_width``,
so that the GSD at ``d`` is ``d * pixel_angle``) that is the blur in pixels::

    blur_px = t_e (v / d + omega) / pixel_angle          v_max = d (blur_max pixel_angle / t_e - omega)

``d`` is the distance to the *nearest* structure point, not the standoff: the nearest point
blurs most, so the bound holds over the whole image. ``omega`` is the mean turn rate of the
camera axis (and of the heading: a yaw turns the image about the axis) on the legs next to the
photo waypoint, the rate the time parametrisation spreads a turn at (a stop's photo is taken
standing, turn done: ``omega = 0``).
"""

from __future__ import annotations

import numpy as np

from planner.mission.angles import _angle_between, _wrap, camera_heading


def blur_pixels(speed, distance, *, pixel_angle: float, exposure_time: float, turn_rate=0.0) -> np.ndarray:
    """Motion blur (pixels) of photos taken at ``speed`` (m/s) with the nearest structure point at
    ``distance`` (m) while the camera turns at ``turn_rate`` (rad/s)."""
    d = np.maximum(np.asarray(distance, dtype=np.float64), 1e-6)
    return exposure_time * (np.asarray(speed, dtype=np.float64) / d + np.asarray(turn_rate)) / pixel_angle


def blur_speed_limit(distance, *, pixel_angle: float, exposure_time: float, max_blur_px: float, turn_rate=0.0):
    """Highest speed (m/s) at which :func:`blur_pixels` stays within ``max_blur_px``; 0 where the
    turn alone blurs more (the photo must then be taken standing)."""
    budget = max_blur_px * pixel_angle / exposure_time - np.asarray(turn_rate, dtype=np.float64)
    return np.maximum(np.asarray(distance, dtype=np.float64) * budget, 0.0)


def turn_rates(n: np.ndarray, t: np.ndarray, hold: np.ndarray) -> np.ndarray:
    """``(W,)`` the camera's turn rate (rad/s) when passing each waypoint: the larger mean rate of
    the legs arriving and leaving (camera-axis angle or heading change over the leg's flying time,
    ``t[k] - t[k-1] - hold[k-1]``); 0 at the ends."""
    W = len(t)
    out = np.zeros(W)
    if W < 2:
        return out
    yaw = camera_heading(n)
    angle = np.maximum(_angle_between(n[:-1], n[1:]), np.abs(_wrap(np.diff(yaw))))
    fly = np.maximum(np.diff(t) - hold[:-1], 1e-9)
    rate = np.where(angle > 1e-9, angle / fly, 0.0)
    out[1:] = rate
    out[:-1] = np.maximum(out[:-1], rate)
    return out
