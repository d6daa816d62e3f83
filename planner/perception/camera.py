"""A real camera as a perception model ("camera", DESIGN.md §4.3).

What an inspection engineer specifies: field of view, image width, the standoff distance
(or the ground sampling distance it must achieve), the usable distance range, the largest
acceptable incidence angle, and whether the structure hides parts of itself. For an agent
at ``p`` with camera axis ``n`` and a landmark at ``q`` with outward normal ``m``, with
``w = q - p``, ``rho = |w|`` and ``u = w / rho``::

    per = b(x_depth) * b(x_axis) * b(x_incidence) * visible

    b(x)        = (1 - x^2)^2 for |x| < 1, else 0          (C^1: value and slope 0 at +-1)
    x_depth     = (rho - D) / (D - min_distance)  below the standoff D,
                  (rho - D) / (max_distance - D)  above it  (0 within +-standoff_tolerance)
    x_axis      = (1 - n.u)  / (1 - cos(half_fov))          (off-axis angle of the landmark)
    x_incidence = (1 - (-u.m)) / (1 - cos(max_incidence))   (viewing ray vs surface normal)
    visible     = 0/1, the segment p -> q does not cross the structure (ray casting)

Choices, and why:

- The field of view is the cone inscribed in the image, half-angle ``min(hfov, vfov)/2``:
  the pose ``(p, n)`` does not fix the roll of the image about the axis, so only this cone
  is guaranteed to be in the picture whatever the gimbal does. It is conservative (image
  corners are not counted) and the perception fades smoothly towards the cone's edge.
- The incidence angle is the one between the viewing ray ``-u`` and the surface normal
  (what governs image quality and whether the landmark's front face is seen at all), not
  between the camera axis and the normal.
- Depth, off-axis and incidence variables are normalised so each bump is 1 at its ideal
  (standoff, on-axis, frontal) with zero slope, and 0 at its limit with zero slope.

Properties (seed §7.2): P1 -- C^1 in (p, n) away from occlusion changes (``visible`` is
piecewise constant; the gradient treats it as constant, as DESIGN §4.3 prescribes); P2 --
``per = 0`` for ``rho >= max_distance`` (``sensing_radius``); P3 -- ``per = 1`` with both
Euclidean gradients exactly zero at ``p* = q + D m``, ``n* = -m`` (when nothing blocks the
line of sight there). Values are in [0, 1].

Occlusion is the expensive part (one ray per pair). ``evaluate`` casts rays only for the
pairs whose unoccluded perception is non-zero; a simulation can instead call
:meth:`Camera.visibility` at a coarser rate and pass the cached result as ``visible=``.
"""

from __future__ import annotations

import math

import numpy as np

from planner.schema import param, section
from planner.perception._common import as_points, as_pose_arrays, bump, bump_and_slope, pair_vectors
from planner.scenario import ScenarioError, check

__all__ = ["CameraConfig", "Camera", "DEFAULT_STANDOFF_M"]

DEFAULT_STANDOFF_M = 8.0
"""Standoff used when neither ``standoff_m`` nor ``target_gsd_mm`` is given."""

# Below this fraction of candidate pairs the gradients are assembled on those pairs only.
_SPARSE_FRACTION = 0.2


@section
class CameraConfig:
    """A gimballed inspection camera. Give ``standoff_m`` or ``target_gsd_mm`` (or neither:
    8 m); the distance limits default to half and twice the standoff."""

    hfov_deg: float = param(default=70.0, unit="deg", gt=0, lt=180, label="horizontal FOV")
    """Horizontal field of view, degrees (0 < hfov < 180)."""
    vfov_deg: float = param(default=52.0, unit="deg", gt=0, lt=180, label="vertical FOV")
    """Vertical field of view, degrees (0 < vfov < 180). The model uses the cone of
    half-angle min(hfov, vfov)/2 inscribed in the image."""
    image_width_px: int = param(default=4000, unit="px", ge=16, le=100_000, label="image width")
    """Image width in pixels, across the horizontal field of view; sets the GSD."""
    standoff_m: float | None = param(default=None, unit="m", gt=0, le=1000, label="standoff")
    """Ideal distance from the camera to the landmark, m (perception peaks there)."""
    target_gsd_mm: float | None = param(default=None, unit="mm/px", gt=0, le=1000, label="target GSD")
    """Ground sampling distance to achieve at the standoff, mm per pixel; the standoff is
    then ``gsd * image_width / (2 tan(hfov/2))``. Exclusive with ``standoff_m``."""
    min_distance_m: float | None = param(default=None, unit="m", gt=0, le=1000, label="min distance")
    """Closest usable distance, m (focus, safety); perception is 0 at and below it.
    Default: half the standoff."""
    max_distance_m: float | None = param(default=None, unit="m", gt=0, le=5000, label="max distance")
    """Farthest usable distance, m (GSD too coarse beyond); perception is 0 at and beyond
    it, which is also the sensing radius. Default: twice the standoff."""
    standoff_tolerance_m: float = param(default=0.0, unit="m", ge=0, le=1000)
    """Half-width of a band around the standoff where the depth factor stays 1, m."""
    max_incidence_deg: float = param(default=60.0, unit="deg", gt=0, lt=90, label="max incidence")
    """Largest angle between the viewing ray and the surface normal, degrees (0 < . < 90);
    perception is 0 at and beyond it."""
    occlusion: bool = True
    """Landmarks hidden by the structure (ray casting) are not perceived. Needs the
    structure surface."""
    occlusion_refresh_s: float = param(default=1.0, unit="s", ge=0.01, le=3600)
    """How often a simulation should recompute the visibility it caches, simulated s."""
    occlusion_margin_m: float = param(default=0.05, unit="m", ge=0, le=10)
    """Surface hits closer than this to the landmark do not block (the landmark's own
    surface and its tessellation), m."""

    def resolved_standoff_m(self) -> float:
        """The standoff, m: given, derived from the target GSD, or the default."""
        if self.standoff_m is not None:
            return float(self.standoff_m)
        if self.target_gsd_mm is not None:
            half = math.radians(self.hfov_deg) / 2
            return self.target_gsd_mm * 1e-3 * self.image_width_px / (2.0 * math.tan(half))
        return DEFAULT_STANDOFF_M

    def resolved_distance_limits_m(self) -> tuple[float, float]:
        """``(min_distance, max_distance)``, m, with the defaults applied."""
        standoff = self.resolved_standoff_m()
        lo = self.min_distance_m if self.min_distance_m is not None else 0.5 * standoff
        hi = self.max_distance_m if self.max_distance_m is not None else 2.0 * standoff
        return float(lo), float(hi)

    def validate(self) -> None:
        check(
            self.standoff_m is None or self.target_gsd_mm is None,
            "target_gsd_mm: give either standoff_m or target_gsd_mm, not both",
        )
        standoff = self.resolved_standoff_m()
        lo, hi = self.resolved_distance_limits_m()
        band_lo, band_hi = standoff - self.standoff_tolerance_m, standoff + self.standoff_tolerance_m
        check(lo > 0, f"min_distance_m: must be > 0, got {lo}")
        check(lo < band_lo, f"min_distance_m: must be < standoff - standoff_tolerance_m = {band_lo:g}, got {lo:g}")
        check(hi > band_hi, f"max_distance_m: must be > standoff + standoff_tolerance_m = {band_hi:g}, got {hi:g}")


class Camera:
    """Real-camera perception (see the module docstring).

    ``surface``: a :class:`planner.geometry.surface.SurfaceQuery` of the structure, required when
    ``config.occlusion`` is true.
    """

    name = "camera"

    def __init__(self, config: CameraConfig | None = None, *, surface=None):
        self.config = config if config is not None else CameraConfig()
        self.config.validate()
        cfg = self.config
        self.standoff = cfg.resolved_standoff_m()
        self.min_distance, self.max_distance = cfg.resolved_distance_limits_m()
        self.sensing_radius = self.max_distance
        self.half_fov = math.radians(min(cfg.hfov_deg, cfg.vfov_deg)) / 2
        self.max_incidence = math.radians(cfg.max_incidence_deg)
        self.occludes = bool(cfg.occlusion)
        self.occlusion_refresh_s = float(cfg.occlusion_refresh_s)
        if self.occludes and surface is None:
            raise ScenarioError("occlusion: needs the structure surface (pass surface=) or set occlusion to false")
        self.surface = surface
        # Depth bump: plateau [band_lo, band_hi], zero at min/max distance.
        self._band_lo = self.standoff - cfg.standoff_tolerance_m
        self._band_hi = self.standoff + cfg.standoff_tolerance_m
        self._k_near = 1.0 / (self._band_lo - self.min_distance)
        self._k_far = 1.0 / (self.max_distance - self._band_hi)
        self._cos_fov = math.cos(self.half_fov)
        self._k_fov = 1.0 / (1.0 - self._cos_fov)
        self._cos_inc = math.cos(self.max_incidence)
        self._k_inc = 1.0 / (1.0 - self._cos_inc)

    def __repr__(self) -> str:
        return (
            f"Camera(standoff={self.standoff:g} m, range=[{self.min_distance:g}, {self.max_distance:g}] m, "
            f"half_fov={math.degrees(self.half_fov):g} deg, max_incidence={math.degrees(self.max_incidence):g} deg, "
            f"occlusion={self.occludes})"
        )

    def gsd_mm(self, distance) -> np.ndarray:
        """Ground sampling distance, mm per pixel, of a frontal view at ``distance`` m."""
        half = math.radians(self.config.hfov_deg) / 2
        return np.asarray(distance, dtype=np.float64) * 2.0 * math.tan(half) / self.config.image_width_px * 1e3

    # ------------------------------------------------------------------ geometry

    def _candidates(self, p, n, q, m):
        """Pairs strictly inside all three supports, as flat indices, with their ``rho``,
        ``cos_axis = n.u`` and ``cos_inc = -u.m``; also ``p, q`` in a local frame."""
        origin = p.mean(axis=0) if len(p) else np.zeros(3)
        p = p - origin
        q = q - origin
        rho2 = p @ q.T
        rho2 *= -2.0
        rho2 += np.einsum("ij,ij->i", q, q)[None, :]
        rho2 += np.einsum("ij,ij->i", p, p)[:, None]
        along = n @ q.T
        along -= np.einsum("ij,ij->i", p, n)[:, None]  # (q - p).n = rho cos_axis
        facing = p @ m.T
        facing -= np.einsum("ij,ij->i", q, m)[None, :]  # (p - q).m = rho cos_inc
        # The cosine limits are positive, so "cos > limit" is "x > 0 and x^2 > limit^2 rho^2".
        inside = (rho2 > self.min_distance**2) & (rho2 < self.max_distance**2)
        inside &= along > 0.0
        inside &= along * along > self._cos_fov**2 * rho2
        inside &= facing > 0.0
        inside &= facing * facing > self._cos_inc**2 * rho2
        idx = np.flatnonzero(inside)
        rho = np.sqrt(rho2.ravel()[idx])
        return p, q, idx, rho, along.ravel()[idx] / rho, facing.ravel()[idx] / rho

    def _depth_variable(self, rho):
        """``x_depth`` and ``d x_depth / d rho`` for distances ``rho: (A,)``."""
        near = rho < self._band_lo
        far = rho > self._band_hi
        slope = np.where(near, self._k_near, np.where(far, self._k_far, 0.0))
        x = np.where(near, rho - self._band_lo, np.where(far, rho - self._band_hi, 0.0)) * slope
        return x, slope

    def _pair_visibility(self, p, q, idx, visible):
        """``(A,) bool`` visibility of the listed pairs: from ``visible`` when given, else
        by ray casting (only occluding models)."""
        if visible is not None:
            return np.asarray(visible, dtype=bool).ravel()[idx]
        if not self.occludes:
            return None
        i, k = np.divmod(idx, len(q))
        return self.surface.visible(p[i], q[k], target_margin=self.config.occlusion_margin_m)

    # ------------------------------------------------------------------ interface

    def value(self, p, n, q, m, *, visible=None) -> np.ndarray:
        """Perception ``(N, K)`` of landmarks ``q, m: (K, 3)`` from poses ``p, n: (N, 3)``.

        ``visible: (N, K) bool`` replaces ray casting (e.g. a cached :meth:`visibility`).
        """
        p, n, q, m = as_pose_arrays(p, n, q, m)
        _, _, idx, rho, cos_axis, cos_inc = self._candidates(p, n, q, m)
        per_a = bump(self._depth_variable(rho)[0])
        per_a *= bump((1.0 - cos_axis) * self._k_fov)
        per_a *= bump((1.0 - cos_inc) * self._k_inc)
        vis = self._pair_visibility(p, q, idx, visible)
        if vis is not None:
            per_a *= vis
        per = np.zeros(len(p) * len(q))
        per[idx] = per_a
        return per.reshape(len(p), len(q))

    def evaluate(self, p, n, q, m, *, visible=None):
        """Perception ``(N, K)`` and its Euclidean gradients ``dper_dp, dper_dn: (N, K, 3)``.

        Occlusion is piecewise constant and contributes no gradient. ``visible: (N, K)
        bool`` replaces ray casting (e.g. a cached :meth:`visibility`).
        """
        p, n, q, m = as_pose_arrays(p, n, q, m)
        shape = (len(p), len(q))
        p_loc, q_loc, idx, rho, cos_axis, cos_inc = self._candidates(p, n, q, m)
        x_d, k_d = self._depth_variable(rho)
        b_d, s_d = bump_and_slope(x_d)
        b_a, s_a = bump_and_slope((1.0 - cos_axis) * self._k_fov)
        b_i, s_i = bump_and_slope((1.0 - cos_inc) * self._k_inc)
        vis = self._pair_visibility(p, q, idx, visible)
        if vis is not None:
            b_d = b_d * vis  # zeroes value and every gradient term
            s_d = s_d * vis
        per_a = b_d * b_a * b_i
        # Derivatives of per along rho, cos_axis and cos_inc:
        g_rho = (s_d * k_d) * b_a * b_i
        g_axis = -(s_a * self._k_fov) * b_d * b_i
        g_inc = -(s_i * self._k_inc) * b_d * b_a
        # With w = q - p, u = w/rho: d rho/dp = -u, d cos_axis/dp = (-n + cos_axis u)/rho,
        # d cos_inc/dp = (m + cos_inc u)/rho, d cos_axis/dn = u, d cos_inc/dn = 0.
        inv_rho = 1.0 / rho
        coef_w = (-g_rho + (g_axis * cos_axis + g_inc * cos_inc) * inv_rho) * inv_rho
        coef_n = -g_axis * inv_rho
        coef_m = g_inc * inv_rho
        coef_wn = g_axis * inv_rho
        per = np.zeros(shape[0] * shape[1])
        per[idx] = per_a
        if len(idx) < _SPARSE_FRACTION * per.size:
            at = idx
        else:
            # Dense assembly: scatter the coefficients to (N, K) fields.
            at = None
            coef_w, coef_n, coef_m, coef_wn = (_scatter(c, idx, shape) for c in (coef_w, coef_n, coef_m, coef_wn))
        dper_dp = pair_vectors(
            [(coef_w, q_loc, False), (-coef_w, p_loc, True), (coef_n, n, True), (coef_m, m, False)], shape, at
        )
        dper_dn = pair_vectors([(coef_wn, q_loc, False), (-coef_wn, p_loc, True)], shape, at)
        return per.reshape(shape), dper_dp, dper_dn

    def visibility(self, p, q, *, max_range: float | None = None) -> np.ndarray:
        """``(N, K) bool``: nothing on the structure blocks the segment ``p[i] -> q[k]``.

        ``max_range``: cast rays only for pairs closer than this (m); the others are
        reported hidden (False), which can only under-count coverage. A simulation caching
        this between refreshes should pass ``sensing_radius`` plus the distance an agent
        can travel before the next refresh. A model without occlusion returns all True.
        """
        p = as_points(p, "p")
        q = as_points(q, "q")
        shape = (len(p), len(q))
        if not self.occludes:
            return np.ones(shape, dtype=bool)
        if max_range is None:
            idx = np.arange(shape[0] * shape[1])
        else:
            dist2 = np.sum((p[:, None, :] - q[None, :, :]) ** 2, axis=-1)
            idx = np.flatnonzero(dist2 < max_range**2)
        out = np.zeros(shape[0] * shape[1], dtype=bool)
        if len(idx):
            i, k = np.divmod(idx, shape[1])
            out[idx] = self.surface.visible(p[i], q[k], target_margin=self.config.occlusion_margin_m)
        return out.reshape(shape)

    def optimal_pose(self, q, m) -> tuple[np.ndarray, np.ndarray]:
        """Best pose for each landmark: ``p* = q + standoff m``, ``n* = -m`` (both ``(K, 3)``).

        The line of sight from ``p*`` may still be blocked by another part of the structure.
        """
        q = as_points(q, "q")
        m = as_points(m, "m")
        return q + self.standoff * m, -m


def _scatter(values: np.ndarray, idx: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape[0] * shape[1])
    out[idx] = values
    return out.reshape(shape)
