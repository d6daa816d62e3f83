"""Point clouds from real scans: cleaning, oriented normals, a surface.

:func:`prepare_cloud` runs, once per structure (cached):

1. :func:`.clean.clean_cloud`: ground plane (RANSAC), voxel down-sampling, statistical outliers;
   the structure's points then are the cleaned ones (its bounds, agent starts and the raw-point
   clearance check no longer reach the ground or stray returns);
2. PCA normals (:func:`.normals.estimate_normals`) oriented by :func:`.normals.orient`: file
   normals, then scanner positions, then visibility votes ray cast against a splat surface of
   the points (:func:`.reconstruct.splat_surface`), then tangent-plane propagation; points no
   source decides are reported and are never landmarks.

:func:`ensure_surface` then reconstructs a surface (:func:`.reconstruct.reconstruct_surface`:
screened Poisson, trimmed, holes reported, splats where Poisson loses thin parts) and gives it to
the structure (``Structure.surface``), whose ``surface_query()`` then ray casts against it for
occlusion and measures clearance to it and to the raw points.

:func:`cloud_report` gathers what every step did, for users.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from planner.geometry.pointcloud.clean import CleanOptions, CleanReport, clean_cloud, median_spacing
from planner.geometry.pointcloud.normals import estimate_normals, orient
from planner.geometry.pointcloud.reconstruct import RayCaster, SurfaceReport, reconstruct_surface, splat_surface

__all__ = ["CloudOptions", "PreparedCloud", "prepare_cloud", "ensure_surface", "cloud_report", "CleanOptions"]


@dataclass
class CloudOptions:
    """How a scanned cloud becomes landmarks and a surface."""

    clean: CleanOptions = field(default_factory=CleanOptions)
    """Cleaning (voxel resolution, outliers, ground)."""
    rays: int = 8
    """Visibility rays per side of each point (2..64)."""
    splat_radius: float = 1.25
    """Smallest half-width of a splat in voxels (0.5..4): above ~1 neighbouring splats overlap
    (where the points are sparser, splats reach 3/4 of the way to the 16th neighbour)."""
    ray_offset: float = 1.5
    """Start of a visibility ray off the surface, in voxels (0.5..5): above the range noise."""

    def check(self) -> None:
        self.clean.check()
        if not 2 <= self.rays <= 64:
            raise ValueError(f"rays must be within 2..64, got {self.rays}")
        if not 0.5 <= self.splat_radius <= 4:
            raise ValueError(f"splat_radius must be within 0.5..4 voxels, got {self.splat_radius}")
        if not 0.5 <= self.ray_offset <= 5:
            raise ValueError(f"ray_offset must be within 0.5..5 voxels, got {self.ray_offset}")


@dataclass
class PreparedCloud:
    """A cleaned cloud with oriented normals."""

    points: np.ndarray
    """(K, 3) structure points after cleaning, m."""
    normals: np.ndarray
    """(K, 3) unit normals, oriented outward where ``confident``."""
    confident: np.ndarray
    """(K,) bool: the orientation is trusted (only these become landmarks)."""
    spacing: float
    """Point spacing after down-sampling (the voxel), m."""
    clean: CleanReport
    """What cleaning did."""
    orientation: dict
    """Points decided by each source (file, sensor, visibility, propagation) and undecided."""
    splat_radius: np.ndarray | None = None
    """(K,) half-width of each point's splat, m."""
    surface: SurfaceReport | None = None
    """How the surface was reconstructed (after :func:`ensure_surface`)."""

    @property
    def unoriented_fraction(self) -> float:
        """Share of the cleaned points whose normal could not be oriented confidently."""
        return float(1.0 - self.confident.mean()) if len(self.confident) else 0.0


def prepare_cloud(structure, options: CloudOptions | None = None) -> PreparedCloud:
    """Clean ``structure`` (a point-cloud Structure) and orient its normals (cached on it).

    With the default options the structure's ``points`` (``normals``, ``sensors``) become the
    cleaned structure points (no ground, no outliers, down-sampled); the file's arrays are kept
    in its cache and are what any later ``prepare_cloud(structure, options)`` cleans."""
    cache = structure._cache
    if "cloud" in cache and options is None:
        return cache["cloud"]
    opt = options or CloudOptions()
    opt.check()
    raw_points, raw_normals, raw_sensors = cache.get(
        "raw_cloud", (structure.points, structure.normals, structure.sensors)
    )
    cleaned = clean_cloud(raw_points, normals=raw_normals, sensors=raw_sensors, options=opt.clean)
    p = cleaned.points
    if cleaned.neighbours is not None and cleaned.neighbours.shape[1] > 1:
        # Nearest-neighbour distances from the cleaning's own query (no second KD-tree).
        nearest = float(np.median(np.linalg.norm(p[cleaned.neighbours[:, 1]] - p, axis=1)))
    else:
        nearest = median_spacing(p)
    spacing = max(float(cleaned.report.voxel), nearest)
    pca, reliable, local, neighbours = estimate_normals(p, neighbours=cleaned.neighbours)
    # Splats as wide as the local sampling: sparse (grazing) faces must not be porous.
    radius = np.maximum(opt.splat_radius * spacing, 0.75 * local)
    lo, hi = p.min(axis=0), p.max(axis=0)
    reach = float(np.linalg.norm(hi - lo))
    n, confident, counts = orient(
        p,
        pca,
        reliable=reliable,
        file_normals=cleaned.normals,
        sensors=cleaned.sensors,
        first_hit=_LazyCaster(p, pca, radius),
        ground_z=cleaned.report.ground_z,
        reach=reach,
        offset=opt.ray_offset * spacing,
        rays=opt.rays,
        neighbours=neighbours,
    )
    prepared = PreparedCloud(p, n, confident, spacing, cleaned.report, counts, radius)
    if prepared.unoriented_fraction > 0.0:
        structure.warnings.append(
            f"{100 * prepared.unoriented_fraction:.1f} % of the cleaned points could not "
            "be oriented confidently; no landmark is placed on them"
        )
    structure.warnings.extend(cleaned.report.warnings)
    if options is None:
        cache["cloud"] = prepared
        # From now on the structure is what cleaning kept: its bounds (agent starts, the
        # declared ground, safe sets) and the raw-point clearance check must not reach the
        # ground plane or outliers floating in the air (a start below the ground, 0 m
        # "clearance" to a stray return). The file's points stay in the cache.
        cache["raw_cloud"] = (raw_points, raw_normals, raw_sensors)
        structure.points, structure.normals, structure.sensors = p, cleaned.normals, cleaned.sensors
        cache.pop("surface", None)
    return prepared


class _LazyCaster:
    """The visibility votes' ray caster over the splat surface of ``points``, built on the first
    call: with scanner positions or file normals most clouds never need it."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, radius: np.ndarray):
        self._args: tuple | None = (points, normals, radius)
        self._caster: RayCaster | None = None

    def __call__(self, origins: np.ndarray, dirs: np.ndarray, reach: float) -> np.ndarray:
        if self._caster is None:
            assert self._args is not None
            self._caster = RayCaster(*splat_surface(*self._args))
            self._args = None
        return self._caster(origins, dirs, reach)


def ensure_surface(structure) -> SurfaceReport:
    """Reconstruct the surface of a point-cloud structure once and give it to the structure
    (``structure.surface``); returns the report."""
    prepared = prepare_cloud(structure)
    if prepared.surface is None:
        v, f, report = reconstruct_surface(
            prepared.points,
            prepared.normals,
            spacing=prepared.spacing,
            oriented=prepared.confident,
            splat_radius=prepared.splat_radius,
        )
        structure.surface = (v, f)
        structure._cache.pop("surface", None)
        structure.warnings.extend(report.warnings)
        prepared.surface = report
    return prepared.surface


def cloud_report(structure) -> dict:
    """Cleaning, orientation and surface figures of a point-cloud structure (JSON-ready)."""
    prepared = prepare_cloud(structure)
    clean = asdict(prepared.clean)
    out = {
        "cleaning": {k: (float(v) if isinstance(v, (np.floating,)) else v) for k, v in clean.items()},
        "orientation": dict(prepared.orientation),
        "unoriented_fraction": round(prepared.unoriented_fraction, 6),
        "spacing_m": prepared.spacing,
    }
    if prepared.surface is not None:
        out["surface"] = asdict(prepared.surface)
    return out
