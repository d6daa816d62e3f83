"""Simulated scans of a ground-truth mesh, and independent checks against that mesh.

- :func:`lidar_scan`: a terrestrial LiDAR survey. 4-8 stations on a ring around the structure
  (alternately on a tripod and raised, e.g. on a lift or a neighbouring roof) ray cast a regular
  azimuth/elevation grid against the mesh plus a ground plane; 1-3 cm range noise per station,
  faces no station sees stay unscanned (shadows), density falls with range (fixed angular
  step), 1 % outliers (uniform in the box around the site, and mixed pixels along the rays),
  each point keeps its station position (what E57 poses give).
- :func:`photogrammetry_cloud`: a drone photogrammetry cloud: views on a hemisphere, more
  points on "textured" faces (a random texture factor per face), 1 cm noise and normals with
  ~15 deg noise (a few percent flipped, as MVS normals are).

The scoring helpers use trimesh only (not the planner's code): :func:`outward_fraction`
(ray votes from each landmark's closest point on the true mesh), :func:`through_rays`
(segments that cross the true mesh), :func:`seen_by_scan` (true-mesh landmarks the scan saw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass
class Scan:
    """A simulated scan and the truth behind it."""

    points: np.ndarray
    """(P, 3) measured points, m."""
    truth: trimesh.Trimesh
    """The structure mesh (without the ground)."""
    ground_z: float | None
    """Height of the ground plane in the scene (None: no ground)."""
    sensors: np.ndarray | None = None
    """(P, 3) station that measured each point (LiDAR)."""
    normals: np.ndarray | None = None
    """(P, 3) noisy normals (photogrammetry)."""
    outlier: np.ndarray | None = None
    """(P,) bool: the point is a simulated outlier."""


def _ground(truth: trimesh.Trimesh, z: float, margin: float) -> trimesh.Trimesh:
    lo, hi = truth.bounds
    x0, y0, x1, y1 = lo[0] - margin, lo[1] - margin, hi[0] + margin, hi[1] + margin
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def _scene(meshes):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        t = o3d.t.geometry.TriangleMesh()
        t.vertex.positions = o3d.core.Tensor(np.asarray(m.vertices, np.float32))
        t.triangle.indices = o3d.core.Tensor(np.asarray(m.faces, np.int32))
        scene.add_triangles(t)
    return scene


def _cast(scene, origins, dirs):
    import open3d as o3d

    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    return (
        ans["t_hit"].numpy().astype(np.float64),
        ans["geometry_ids"].numpy(),
        ans["primitive_ids"].numpy(),
        ans["primitive_normals"].numpy().astype(np.float64),
    )


def _directions_towards(station, lo, hi, step):
    """Unit directions of an azimuth/elevation grid with angular ``step`` (rad) covering the box."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    d = corners - station
    az = np.arctan2(d[:, 1], d[:, 0])
    centre_az = np.arctan2(*(0.5 * (lo + hi) - station)[[1, 0]])
    rel = np.angle(np.exp(1j * (az - centre_az)))
    el = np.arctan2(d[:, 2], np.linalg.norm(d[:, :2], axis=1))
    a = centre_az + np.arange(rel.min(), rel.max() + step, step)
    e = np.arange(max(el.min(), -1.45), min(el.max(), 1.45) + step, step)
    ga, ge = np.meshgrid(a, e, indexing="ij")
    ga, ge = ga.ravel(), ge.ravel()
    return np.stack([np.cos(ge) * np.cos(ga), np.cos(ge) * np.sin(ga), np.sin(ge)], axis=1)


def lidar_scan(
    truth: trimesh.Trimesh,
    *,
    stations: int = 6,
    points: int = 120_000,
    seed: int = 0,
    ground_z: float | None = 0.0,
    outliers: float = 0.01,
) -> Scan:
    """A terrestrial LiDAR survey of ``truth`` (about ``points`` points; see the module doc)."""
    if not 4 <= stations <= 8:
        raise ValueError("a survey here has 4 to 8 stations")
    rng = np.random.default_rng(seed)
    lo, hi = truth.bounds
    size = hi - lo
    radius = 0.5 * np.linalg.norm(size[:2]) + max(8.0, 0.6 * size[2], 0.5 * np.linalg.norm(size[:2]))
    base = 0.0 if ground_z is None else ground_z
    meshes = [truth] + ([_ground(truth, ground_z, 0.35 * radius)] if ground_z is not None else [])
    scene = _scene(meshes)
    box_lo = np.minimum(lo, meshes[-1].bounds[0])
    box_hi = np.maximum(hi, meshes[-1].bounds[1])
    centre = 0.5 * (lo + hi)
    angles = 2 * np.pi * (np.arange(stations) + 0.2 * rng.random(stations)) / stations
    heights = np.where(np.arange(stations) % 2 == 0, base + 1.6, base + min(1.2 * size[2] + 2.0, 60.0))
    pos = np.stack([centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles), heights], axis=1)
    # Angular step from a trial at a coarse step: hits scale with 1 / step^2.
    trial = 0.02
    n_trial = 0
    for s in pos:
        d = _directions_towards(s, box_lo, box_hi, trial)
        n_trial += int(np.isfinite(_cast(scene, np.broadcast_to(s, d.shape), d)[0]).sum())
    step = trial * np.sqrt(n_trial / points)
    out_p, out_s = [], []
    for s in pos:
        d = _directions_towards(s, box_lo, box_hi, step)
        d += rng.normal(scale=0.05 * step, size=d.shape)  # encoder jitter
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t, *_ = _cast(scene, np.broadcast_to(s, d.shape), d)
        ok = np.isfinite(t) & (t < 400.0)
        sigma = rng.uniform(0.01, 0.03)
        r = t[ok] + rng.normal(scale=sigma, size=ok.sum())
        out_p.append(s + r[:, None] * d[ok])
        out_s.append(np.broadcast_to(s, (ok.sum(), 3)))
    p = np.concatenate(out_p)
    sensors = np.concatenate(out_s)
    n_out = int(round(outliers * len(p)))
    # Half uniform in the site box, half mixed pixels (a return between two surfaces).
    uni = rng.uniform(box_lo - 0.1 * size, box_hi + 0.1 * size, size=(n_out // 2, 3))
    k = rng.choice(len(p), size=n_out - n_out // 2, replace=False)
    along = p[k] - sensors[k]
    mixed = sensors[k] + along * (1.0 + rng.choice([-1, 1], len(k)) * rng.uniform(0.05, 0.3, len(k)))[:, None]
    who = rng.choice(len(pos), size=len(uni))
    points_all = np.concatenate([p, uni, mixed])
    sensors_all = np.concatenate([sensors, pos[who], sensors[k]])
    is_out = np.r_[np.zeros(len(p), bool), np.ones(n_out, bool)]
    order = rng.permutation(len(points_all))
    return Scan(points_all[order], truth, ground_z, sensors=sensors_all[order], outlier=is_out[order])


def photogrammetry_cloud(
    truth: trimesh.Trimesh,
    *,
    views: int = 48,
    points: int = 120_000,
    seed: int = 0,
    ground_z: float | None = 0.0,
    normal_noise_deg: float = 15.0,
    flipped: float = 0.03,
) -> Scan:
    """A drone photogrammetry cloud of ``truth`` with noisy normals (see the module doc)."""
    rng = np.random.default_rng(seed)
    lo, hi = truth.bounds
    size = hi - lo
    centre = 0.5 * (lo + hi)
    meshes = [truth] + (
        [_ground(truth, ground_z, 0.1 * np.linalg.norm(size[:2]) + 2.0)] if ground_z is not None else []
    )
    scene = _scene(meshes)
    texture = rng.uniform(0.3, 1.0, len(truth.faces))  # rays on bland faces fail to match
    radius = 0.5 * np.linalg.norm(size) + 10.0
    golden = np.pi * (3 - np.sqrt(5))
    k = np.arange(views)
    z = 0.05 + 0.95 * (k + 0.5) / views  # upper hemisphere, some low oblique views
    views_xyz = centre + radius * np.stack(
        [np.sqrt(1 - z * z) * np.cos(golden * k), np.sqrt(1 - z * z) * np.sin(golden * k), z], axis=1
    )
    views_xyz[:, 2] = np.maximum(views_xyz[:, 2], (ground_z or lo[2]) + 2.0)
    per_view = int(3 * points / views)
    out_p, out_n = [], []
    for v in views_xyz:
        target = rng.uniform(lo, hi, size=(per_view, 3))
        d = target - v
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t, geo, prim, nrm = _cast(scene, np.broadcast_to(v, d.shape), d)
        ok = np.isfinite(t)
        on_truth = ok & (geo == 0)
        keep = ok & (~on_truth | (rng.random(len(t)) < texture[np.where(on_truth, prim, 0)]))
        nrm = np.where((np.einsum("ij,ij->i", nrm, d) > 0)[:, None], -nrm, nrm)  # facing the camera
        out_p.append(v + (t[keep] + rng.normal(scale=0.01, size=keep.sum()))[:, None] * d[keep])
        out_n.append(nrm[keep])
    p, n = np.concatenate(out_p), np.concatenate(out_n)
    take = rng.choice(len(p), size=min(points, len(p)), replace=False)
    p, n = p[take], n[take]
    n = n + rng.normal(scale=np.radians(normal_noise_deg), size=n.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flip = rng.random(len(n)) < flipped
    n[flip] *= -1
    return Scan(p, truth, ground_z, normals=n, outlier=np.zeros(len(p), bool))


# ------------------------------------------------------------------------------ scoring (trimesh only)


def _scoring_mesh(scan: Scan) -> trimesh.Trimesh:
    if scan.ground_z is None:
        return scan.truth
    lo, hi = scan.truth.bounds
    return trimesh.util.concatenate([scan.truth, _ground(scan.truth, scan.ground_z, 10 * np.linalg.norm(hi - lo))])


def _cone(n: np.ndarray, k: int, rng) -> np.ndarray:
    """``k`` unit directions per normal within 60 deg of ``n (M, 3)``: ``(M, k, 3)``."""
    a = np.cross(n, [0.0, 0.0, 1.0])
    a[np.linalg.norm(a, axis=1) < 1e-6] = [1.0, 0.0, 0.0]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    phi = rng.uniform(0, 2 * np.pi, (len(n), k))
    cos_t = rng.uniform(0.5, 1.0, (len(n), k))
    sin_t = np.sqrt(1 - cos_t**2)
    return (
        cos_t[..., None] * n[:, None]
        + (sin_t * np.cos(phi))[..., None] * a[:, None]
        + (sin_t * np.sin(phi))[..., None] * b[:, None]
    )


def outward_fraction(scan: Scan, q: np.ndarray, m: np.ndarray, *, rays: int = 8, seed: int = 0) -> float:
    """Fraction of landmarks ``(q, m)`` whose normal points outward, by trimesh ray votes: from the
    landmark's closest point on the true mesh, rays in a cone around ``+m`` must travel farther
    (escape, or hit something far away) than rays in a cone around ``-m``."""
    rng = np.random.default_rng(seed)
    mesh = _scoring_mesh(scan)
    closest, _, _ = trimesh.proximity.closest_point(scan.truth, q)
    diag = float(np.linalg.norm(scan.truth.extents))
    # Rays start just off the surface: farther than a blade tip is thick (a few cm), the start
    # is already past the other face and both cones see the same side.
    eps = min(2e-3 * diag, 0.005)

    def reach(sign):
        d = _cone(sign * m, rays, rng).reshape(-1, 3)
        o = np.repeat(closest + sign * eps * m, rays, axis=0)
        loc, idx, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
        t = np.full(len(o), diag)
        t[idx] = np.minimum(np.linalg.norm(loc - o[idx], axis=1), diag)
        return t.reshape(len(q), rays).mean(axis=1)

    return float(np.mean(reach(1.0) > reach(-1.0)))


def through_rays(
    truth: trimesh.Trimesh,
    n: int,
    *,
    seed: int = 0,
    z_range: tuple[float, float] | None = None,
    ground_z: float | None = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` segments ``(a (n, 3), b (n, 3))`` from outside the structure's box to outside it on the
    other side, each crossing the true mesh transversally (at least 30 deg off the surface) at a
    random surface point with height in ``z_range``, both ends above the ground."""
    rng = np.random.default_rng(seed)
    lo, hi = truth.bounds
    reach = 0.75 * np.linalg.norm(hi - lo) + 1.0
    zl, zh = z_range or (lo[2], hi[2])
    floor = -np.inf if ground_z is None else ground_z + 0.05
    out_a, out_b = [], []
    while sum(len(a) for a in out_a) < n:
        target, face = trimesh.sample.sample_surface(truth, 4 * n, seed=int(rng.integers(1 << 31)))
        d = rng.normal(size=(len(target), 3)) * [1, 1, 0.4]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        a, b = target - reach * d, target + reach * d
        ok = (
            (target[:, 2] >= zl)
            & (target[:, 2] <= zh)
            & (a[:, 2] > floor)
            & (b[:, 2] > floor)
            & (np.abs(np.einsum("ij,ij->i", d, truth.face_normals[face])) > 0.5)
        )
        out_a.append(a[ok])
        out_b.append(b[ok])
    return np.concatenate(out_a)[:n], np.concatenate(out_b)[:n]


def seen_by_scan(scan: Scan, q: np.ndarray, radius: float) -> np.ndarray:
    """``(M,) bool``: true-mesh points ``q`` with a (non-outlier) scan point within ``radius``."""
    from scipy.spatial import cKDTree

    pts = scan.points if scan.outlier is None else scan.points[~scan.outlier]
    d, _ = cKDTree(pts).query(q, distance_upper_bound=radius)
    return np.isfinite(d)


def write_ply(scan: Scan, path) -> None:
    """Write ``scan`` as a binary PLY point cloud (float32 x, y, z and, for a LiDAR scan, each
    point's station as sensor_x/y/z: what an E57 export with poses gives the planner)."""
    from pathlib import Path

    columns = [scan.points] + ([scan.sensors] if scan.sensors is not None else [])
    names = ("x", "y", "z") + (("sensor_x", "sensor_y", "sensor_z") if scan.sensors is not None else ())
    table = np.hstack(columns).astype("<f4")
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % len(table)
    header += "".join(f"property float {n}\n" for n in names) + "end_header\n"
    Path(path).write_bytes(header.encode("ascii") + table.tobytes())
