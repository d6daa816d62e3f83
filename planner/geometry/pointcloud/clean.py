"""Cleaning a scanned point cloud before landmarks and a surface are made from it.

Steps (in this order, each reported in :class:`CleanReport`):

1. ground-plane detection by RANSAC (open3d ``segment_plane``): a near-horizontal plane at the
   bottom of the cloud holding a good share of it is the ground; its inliers (and the points
   below it) are removed unless ``keep_ground``, so the ground is neither a landmark nor
   "structure". The plane height is kept: it bounds the visibility votes from below;
2. voxel down-sampling of the rest at a stated resolution (centroid per occupied voxel;
   per-point normals and scanner positions are carried along: the mean normal, the first
   point's scanner);
3. statistical outlier removal on what is left (a point whose mean distance to its
   ``neighbours`` nearest neighbours exceeds the cloud's mean by ``std_ratio`` standard
   deviations, ``median_ratio`` times the cloud's median or ``local_ratio`` times what its
   neighbours have, is dropped; scipy KD-tree,
   several times faster than open3d's here).

Scale sanity is checked at load time (:func:`planner.geometry.structure.unit_warnings`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CleanOptions", "CleanReport", "CleanCloud", "clean_cloud", "voxel_down", "median_spacing"]


@dataclass
class CleanOptions:
    """How a scanned cloud is cleaned."""

    voxel: float | None = None
    """Voxel down-sampling resolution, m (0.001..10); None: chosen from the cloud (about
    ``target_points`` voxels, never finer than the median point spacing)."""
    target_points: int = 40_000
    """Points kept after automatic down-sampling, about (1000..5e6)."""
    neighbours: int = 16
    """Neighbours looked at by the statistical outlier test (4..100)."""
    std_ratio: float = 3.0
    """Outlier threshold in standard deviations of the mean neighbour distance (0.5..10)."""
    median_ratio: float = 3.0
    """Global robust outlier threshold: a point's mean neighbour distance over the cloud's
    median (1.5..20). Down-sampling packs a surface into few voxels but leaves every isolated
    outlier its own: in a 2 M point scan the 1 % outliers become a third of the voxels, too
    many for a threshold in standard deviations; measured on simulated scans, 3 drops 91-99 %
    of them and at most 6 surface points in 50 000."""
    local_ratio: float = 2.0
    """Local outlier threshold: a point's mean neighbour distance over the median of its
    neighbours' (1.2..10; measured on simulated scans: 2 drops every mixed pixel inside a body
    and at most 0.03 % of the surface points)."""
    keep_ground: bool = False
    """Keep the detected ground plane's points as structure (False: removed)."""
    ground_distance: float | None = None
    """RANSAC inlier distance of the ground plane, m (0.001..2); None: 3 point spacings, at
    least 6 cm (above a scanner's range noise)."""

    def check(self) -> None:
        if self.voxel is not None and not 1e-3 <= self.voxel <= 10:
            raise ValueError(f"voxel must be within 0.001..10 m, got {self.voxel}")
        if not 1000 <= self.target_points <= 5_000_000:
            raise ValueError(f"target_points must be within 1000..5e6, got {self.target_points}")
        if not 4 <= self.neighbours <= 100:
            raise ValueError(f"neighbours must be within 4..100, got {self.neighbours}")
        if not 0.5 <= self.std_ratio <= 10:
            raise ValueError(f"std_ratio must be within 0.5..10, got {self.std_ratio}")
        if not 1.5 <= self.median_ratio <= 20:
            raise ValueError(f"median_ratio must be within 1.5..20, got {self.median_ratio}")
        if not 1.2 <= self.local_ratio <= 10:
            raise ValueError(f"local_ratio must be within 1.2..10, got {self.local_ratio}")
        if self.ground_distance is not None and not 1e-3 <= self.ground_distance <= 2:
            raise ValueError(f"ground_distance must be within 0.001..2 m, got {self.ground_distance}")


@dataclass
class CleanReport:
    """What cleaning did."""

    points_in: int
    """Points in the file."""
    voxel: float
    """Down-sampling resolution used, m."""
    points_after_voxel: int
    """Points after down-sampling."""
    outliers: int
    """Points removed as statistical outliers."""
    ground_points: int
    """Points on (or below) the detected ground plane (removed unless ``keep_ground``)."""
    ground_plane: tuple[float, float, float, float] | None
    """Ground plane ``(a, b, c, d)`` with ``a x + b y + c z + d = 0``, unit normal up; None: none found."""
    ground_z: float | None
    """Height of the ground plane at the cloud's footprint centre, m."""
    points_out: int
    """Structure points left."""
    warnings: list[str] = field(default_factory=list)
    """Things worth telling the user."""


@dataclass
class CleanCloud:
    """A cleaned cloud: ``points (K, 3)`` with optional ``normals (K, 3)`` and ``sensors (K, 3)``,
    and the 24 nearest points of each (``neighbours (K, 24)`` int, itself first)."""

    points: np.ndarray
    normals: np.ndarray | None
    sensors: np.ndarray | None
    report: CleanReport
    neighbours: np.ndarray | None = None


def median_spacing(points: np.ndarray, *, sample: int = 40_000, seed: int = 0) -> float:
    """Median nearest-neighbour distance of ``points (P, 3)``, m. Big clouds are estimated from a
    random subset of ``sample`` points: on a surface the spacing scales with 1 / sqrt(density)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    sub = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    d, _ = cKDTree(sub).query(sub[: min(len(sub), 5000)], k=2)
    return float(np.median(d[:, 1]) * np.sqrt(len(sub) / len(points))) or 1e-3


def _inliers(p: np.ndarray, k: int, std_ratio: float, median_ratio: float, local_ratio: float, *, keep_k: int = 24):
    """``((P,) bool, neighbours (K, keep_k) int)``: not a statistical outlier, and the
    ``keep_k`` nearest kept points of each kept point (itself first, indices into the kept
    points: the normals reuse them instead of querying again).

    Tests on the mean distance to the ``k`` nearest neighbours: globally, within ``std_ratio``
    standard deviations of the cloud's mean and at most ``median_ratio`` times the cloud's
    median; locally, at most ``local_ratio`` times the median of the neighbours' own mean
    distances. The global test alone lets
    through mixed pixels a metre inside a body (1 % outliers inflate the standard deviation it
    is measured in), and the Poisson-disk landmark selection favours such isolated points;
    the local one keeps faces scanned sparsely from far away (their neighbours are as sparse)."""
    from scipy.spatial import cKDTree

    kk = min(max(k, keep_k - 1) + 1, len(p))
    tree = cKDTree(p)
    d, nb = tree.query(p, k=kk)
    d, nb = d.reshape(len(p), -1), nb.reshape(len(p), -1)
    if len(p) <= k + 1:
        keep = np.ones(len(p), dtype=bool)
    else:
        mean = d[:, 1 : k + 1].mean(axis=1)
        local = np.median(mean[nb[:, 1 : k + 1]], axis=1)
        keep = (
            (mean <= mean.mean() + std_ratio * mean.std())
            & (mean <= median_ratio * np.median(mean))
            & (mean <= local_ratio * local)
        )
    new_index = np.cumsum(keep) - 1
    nb = nb[keep][:, :keep_k]
    if keep.all():
        return keep, nb
    # Rows that lost a neighbour to the outlier test (a few %) are queried again.
    lost = ~keep[nb].all(axis=1)
    nb = new_index[nb]
    if lost.any():
        kept = p[keep]
        nb[lost] = cKDTree(kept).query(kept[lost], k=min(keep_k, len(kept)))[1].reshape(int(lost.sum()), -1)
    return keep, nb


def voxel_down(
    points: np.ndarray,
    size: float,
    *extra: np.ndarray | None,
    mean: tuple[bool, ...] | None = None,
    side: np.ndarray | None = None,
    origin: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Centroid of ``points (P, 3)`` per occupied voxel of side ``size``, in a deterministic order,
    and for each ``extra (P, 3)`` array (or None) its mean (normals: re-normalised) or, where
    ``mean[i]`` is False, the value of the voxel's first point (scanner positions).
    ``side (P,)`` int in 0..5: points of one voxel on different sides stay apart (the two
    faces of a part thinner than a voxel, such as a blade tip). ``origin (3,)``: the grid's
    corner, at or below every point (default: their minimum)."""
    low = points.min(axis=0) if origin is None else origin
    key = np.floor((points - low) / size).astype(np.int64)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    if side is not None:
        flat = flat * 6 + side
    _, first, inv, cnt = np.unique(flat, return_index=True, return_inverse=True, return_counts=True)
    inv = inv.ravel()

    def mean_of(a):
        return (
            np.stack([np.bincount(inv, weights=a[:, i], minlength=len(cnt)) for i in range(3)], axis=1) / cnt[:, None]
        )

    out = [mean_of(points)]
    for i, a in enumerate(extra):
        if a is None:
            out.append(None)
        elif mean is None or mean[i]:
            m = mean_of(a)
            out.append(m / np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300))
        else:
            out.append(a[first])
    return tuple(out)


def clean_cloud(
    points: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    sensors: np.ndarray | None = None,
    options: CleanOptions | None = None,
) -> CleanCloud:
    """Down-sample, remove the ground plane and outliers (see the module doc)."""
    opt = options or CleanOptions()
    opt.check()
    warnings: list[str] = []
    n_in = len(points)
    spacing = median_spacing(points)
    lo, hi = points.min(axis=0), points.max(axis=0)
    origin = 0.5 * (lo + hi)
    # Ground first, on the raw cloud: it is most of a terrestrial scan, and the voxel size is
    # then chosen for the structure alone (points below the ground plane go with it).
    plane, ground_z, ground = _ground_plane(points, spacing, opt, origin)
    n_ground = int(ground.sum())
    if plane is not None and not opt.keep_ground:
        keep = ~ground
        points = points[keep]
        normals = None if normals is None else normals[keep]
        sensors = None if sensors is None else sensors[keep]
    if len(points) < 10:
        raise ValueError(f"only {len(points)} points are left after removing the ground; nothing to inspect")
    if opt.voxel is not None:
        voxel = float(opt.voxel)
    else:
        # About target_points voxels on a surface: area ~ P * spacing^2 -> side = sqrt(area / N).
        voxel = max(spacing, spacing * np.sqrt(len(points) / opt.target_points))
    side = _facing_side(points, normals, sensors)
    low = points.min(axis=0)
    p, n, s = voxel_down(points, voxel, normals, sensors, mean=(True, False), side=side, origin=low)
    tried: list[tuple[float, int]] = [(voxel, len(p))]
    for _ in range(3 if opt.voxel is None else 0):
        # Scans are far denser near the scanners than the median spacing says: more voxels
        # than asked means a coarser voxel. Occupied voxels scale with 1 / side^2 on a densely
        # sampled surface, less where one point fills a voxel: the exponent is measured from
        # the last two tries once there are two (a secant step on log count vs log side).
        if len(p) <= 1.15 * opt.target_points and (len(tried) == 1 or len(p) >= 0.85 * opt.target_points):
            break
        slope = 2.0
        if len(tried) > 1 and tried[-1][1] > 0.95 * tried[-2][1]:
            break  # one point per voxel already: coarser voxels would only drop data
        if len(tried) > 1:
            (v0, c0), (v1, c1) = tried[-2], tried[-1]
            if c0 != c1 and v0 != v1:
                slope = float(np.clip(np.log(c0 / c1) / np.log(v1 / v0), 0.8, 2.0))
        # At most 3x the spacing-based voxel: where the scan is sparse (a 96 m tower from
        # 120 k returns) one point already fills most voxels, and coarser voxels only lose
        # its corners (rays then slip through the rounded edges).
        voxel = min(voxel * float((len(p) / opt.target_points) ** (1.0 / slope)), 3.0 * tried[0][0])
        if voxel <= tried[-1][0] * 1.0001:
            break
        p, n, s = voxel_down(points, voxel, normals, sensors, mean=(True, False), side=side, origin=low)
        tried.append((voxel, len(p)))
    n_voxel = len(p)
    keep, neighbours = _inliers(p, opt.neighbours, opt.std_ratio, opt.median_ratio, opt.local_ratio)
    n_out = int((~keep).sum())
    p, n, s = p[keep], None if n is None else n[keep], None if s is None else s[keep]
    if len(p) < 10:
        raise ValueError(
            f"only {len(p)} structure points are left after cleaning (outliers "
            f"{n_out}, ground {n_ground}); nothing to inspect"
        )
    if n_out > 0.1 * n_voxel:
        warnings.append(f"{n_out} of {n_voxel} points ({100 * n_out / n_voxel:.1f} %) were outliers")
    report = CleanReport(n_in, voxel, n_voxel, n_out, n_ground, plane, ground_z, len(p), warnings)
    return CleanCloud(p, n, s, report, neighbours)


def _facing_side(points: np.ndarray, normals: np.ndarray | None, sensors: np.ndarray | None) -> np.ndarray | None:
    """``(P,)`` int 0..5: the signed axis closest to where each point was seen from (its scanner)
    or, without scanners, to its file normal; None without either. Down-sampling keeps the
    sides apart: the front and back of a blade thinner than a voxel are scanned from opposite
    sides, and one centroid between them would get one normal for both."""
    if sensors is not None and np.isfinite(sensors).all():
        d = sensors - points
    elif normals is not None:
        d = normals
    else:
        return None
    axis = np.argmax(np.abs(d), axis=1)
    return 2 * axis + (d[np.arange(len(d)), axis] < 0)


def _ground_plane(
    p: np.ndarray, spacing: float, opt: CleanOptions, origin: np.ndarray, *, sample: int = 60_000, seed: int = 0
):
    """``(plane or None, ground z or None, (P,) bool on-or-below-ground mask)``; the plane is
    fitted on at most ``sample`` random points of the bottom of the cloud."""
    import open3d as o3d

    none = (None, None, np.zeros(len(p), dtype=bool))
    if len(p) < 100:
        return none
    # Only the bottom of the cloud can be ground: fitting there keeps RANSAC off big
    # horizontal faces of the structure (a deck, a roof) and makes it cheap. Percentiles, as
    # outliers reach below the ground.
    z_lo, z_hi = np.percentile(p[:, 2], [1, 99])
    band = max(0.15 * (z_hi - z_lo), 25 * spacing)
    low = np.flatnonzero(np.abs(p[:, 2] - z_lo) <= band)
    if len(low) < 0.03 * len(p):
        return none
    rng = np.random.default_rng(seed)
    fit = low if len(low) <= sample else rng.choice(low, sample, replace=False)
    # Inlier distance: above the range noise of a scanner (a few cm) and the sampling.
    dist = opt.ground_distance or max(3.0 * spacing, 0.06)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(p[fit] - origin)
    model, inliers = pc.segment_plane(distance_threshold=dist, ransac_n=3, num_iterations=300, probability=0.99999)
    a, b, c, d = (float(x) for x in model)
    if c < 0:
        a, b, c, d = -a, -b, -c, -d
    share = len(inliers) / len(fit) * len(low) / len(p)
    if c < np.cos(np.radians(10)) or share < 0.03:
        return none
    d = d - (a * origin[0] + b * origin[1] + c * origin[2])  # back to the cloud's frame
    # The plane must span the site (a ground reaches beyond the structure; the flat bottom of
    # a body, a deck or a sphere's lowest cap does not).
    inl = p[fit][np.asarray(inliers)]
    span = np.diff(np.percentile(inl[:, :2], [2, 98], axis=0), axis=0)[0]
    site = np.diff(np.percentile(p[fit][:, :2], [2, 98], axis=0), axis=0)[0]
    if np.any(span < 0.8 * site):
        return none
    # ... and fills it (a slice through a round body is a ring, not a ground).
    lo2 = np.percentile(inl[:, :2], 2, axis=0)
    cells = np.floor((inl[:, :2] - lo2) / np.maximum(span, 1e-9) * 16).astype(int)
    ok = np.all((cells >= 0) & (cells < 16), axis=1)
    if len(np.unique(cells[ok, 0] * 16 + cells[ok, 1])) < 0.6 * 256:
        return none
    ground = p @ np.array([a, b, c]) + d < dist
    centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
    ground_z = float(-(a * centre[0] + b * centre[1] + d) / c)
    return (a, b, c, d), ground_z, ground
