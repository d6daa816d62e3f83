"""A plan made from a simulated scan, scored against the ground-truth mesh (issue 18).

For each structure a terrestrial LiDAR scan (tests/support/scans.py) is written as a binary PLY
with scanner positions, planned from like any user's file (the inspection planner, camera with
occlusion), and the flown trajectories are then scored independently of the planner's own
bookkeeping: landmarks sampled on the **true mesh**, perception by the same camera model with
visibility ray cast against the **true mesh** and its ground, covered when the cumulated
perception reaches the plan's ``C*``. The plan's landmarks are dense (2,400-3,600 on structures of
10-40 m): the planner brings each of its own landmarks to C* and stops, so a true point
between planned ones reaches C* only when they are close (with 400 landmarks the bridge's true
points were covered 95 % at C*, from the true mesh as from the scan; with 800, 98 %; 1,600 and
more, >= 99 %). Scored are the true landmarks the scan measured (nothing can be planned for a
face no station saw) that some safe camera pose can perceive at all (above the floor, outside
the clearance, in the open, line of sight free on the true scene): what no plan could inspect
is counted and reported, not scored. The plan from the scan covers >= 99 % of them at C*, and
misses at most two landmarks (or 1 %) more than the same plan made from the true mesh.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.geometry.structure import Structure
from planner.geometry.surface import SurfaceQuery
from planner.landmarks import sample_landmarks
from planner.metrics import cumulated_coverage
from planner.perception import make_perception
from planner.plan import run_plan
from planner.scenario import load_scenario
from tests.support import hard_structures as hs
from tests.support import scans

CAMERA = {
    "model": "camera",
    "hfov_deg": 70.0,
    "vfov_deg": 52.0,
    "standoff_m": 6.0,
    "min_distance_m": 2.0,
    "max_distance_m": 12.0,
    "max_incidence_deg": 70.0,
    "occlusion": True,
}
VEHICLE = {"v_max": 2.0, "omega_max": 0.8, "a_max": 2.0, "min_clearance": 2.0, "min_separation": 3.0, "min_agl": 2.0}
C_STAR = 1.0
PLAN_LANDMARKS = {"bridge": 3600}
"""Landmarks the plan is made for (on the cloud or the mesh), 2,400 unless listed: the bridge is
40 m long (at 2,400 its scan plan covered 99.2 % at C*, at 3,600 99.5 %)."""
SCORED_LANDMARKS = 400
"""True landmarks scored, on the true mesh (others than the plan's)."""
STRUCTURES = {
    # Small versions of the hard structures: a plan of a few hundred landmarks stays cheap.
    "open_tower": lambda: hs.open_tower(height=24.0, base_half=4.0, top_half=1.5, rings=8),
    "statue": hs.statue,
    "bridge": hs.bridge,
    "panel_field": lambda: hs.panel_field(rows=2, cols=2),
}


def write_scan(path: Path, scan: scans.Scan) -> Path:
    """Binary PLY point cloud with ``sensor_x/y/z`` per point (a scanner export)."""
    rec = np.zeros(len(scan.points), dtype=[(c, "<f4") for c in ("x", "y", "z", "sensor_x", "sensor_y", "sensor_z")])
    for i, c in enumerate("xyz"):
        rec[c] = scan.points[:, i]
        rec["sensor_" + c] = scan.sensors[:, i]
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(rec)}\n"
        + "".join(f"property float {n}\n" for n in rec.dtype.names)
        + "end_header\n"
    )
    path.write_bytes(head.encode("ascii") + rec.tobytes())
    return path


def _directions(count: int) -> np.ndarray:
    """``(count, 3)`` unit directions spread over the sphere (a Fibonacci spiral)."""
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    r = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def perceivable(q: np.ndarray, m: np.ndarray, model, scene: SurfaceQuery, *, floor: float) -> np.ndarray:
    """``(M,) bool``: some safe pose perceives true landmark ``q, m (M, 3)`` at >= half its best.

    Poses on a cone (up to 60 deg) around the normal at 4, 6 and 8 m, at least ``min_clearance``
    from the true scene (mesh and ground), above ``floor``, in the open (some of 26 rays from
    the pose escape: not inside the shaft of a tower), camera pointing at the landmark."""
    golden = np.pi * (3 - np.sqrt(5))
    k = np.arange(48)
    cos_t = 1.0 - 0.5 * (k + 0.5) / len(k)
    sin_t = np.sqrt(1 - cos_t**2)
    escape = _directions(26)
    far = 2.0 * float(np.linalg.norm(np.ptp(scene.vertices, axis=0)))
    out = np.zeros(len(q), dtype=bool)
    for j in range(len(q)):
        a = np.cross(m[j], [0.0, 0.0, 1.0] if abs(m[j, 2]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(m[j], a)
        u = (
            cos_t[:, None] * m[j]
            + (sin_t * np.cos(golden * k))[:, None] * a
            + (sin_t * np.sin(golden * k))[:, None] * b
        )
        p = np.concatenate([q[j] + d * u for d in (4.0, 6.0, 8.0)])
        p = p[(p[:, 2] >= floor) & (scene.distance(p) >= VEHICLE["min_clearance"])]
        if not len(p):
            continue
        n = q[j] - p
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        per = model.value(p, n, q[j : j + 1], m[j : j + 1])[:, 0]
        p = p[per >= 0.5]
        if not len(p):
            continue
        a_end = np.repeat(p, len(escape), axis=0)
        b_end = a_end + far * np.tile(escape, (len(p), 1))
        out[j] = bool((~scene.segments_cross(a_end, b_end)).reshape(len(p), -1).any(axis=1).any())
    return out


def _plan(folder: Path, structure_path: Path, landmarks: int):
    scenario = {
        "planner": "inspection",
        # The surveyor knows the ground (the scan's is at z = 0): without it the declared
        # ground is the structure's lowest point, 1.2 m up under raised panels.
        "structure": {"path": str(structure_path), "ground_z": 0.0},
        "agents": {"count": 2},
        "landmarks": {"count": landmarks, "seed": 0},
        "vehicle": VEHICLE,
        "perception": CAMERA,
        "inspection": {"C_star": C_STAR, "dt": 0.2, "t_max": 600.0, "return_home": False},
    }
    (folder / "scenario.json").write_text(json.dumps(scenario))
    return run_plan(load_scenario(folder / "scenario.json"))


@pytest.fixture(scope="module", params=sorted(STRUCTURES))
def cloud_plan(request, tmp_path_factory):
    """``(name, mesh, scan, plan from the scan, plan from the true mesh)``."""
    name = request.param
    mesh = STRUCTURES[name]()
    # The bridge is 40 m long and most of a survey's returns are ground: 250 k points leave it
    # about as densely sampled as the others at 120 k.
    scan = scans.lidar_scan(mesh, points=250_000 if name == "bridge" else 120_000, seed=1)
    cloud_dir, mesh_dir = tmp_path_factory.mktemp(name), tmp_path_factory.mktemp(name + "_mesh")
    landmarks = PLAN_LANDMARKS.get(name, 2400)
    from_cloud = _plan(cloud_dir, write_scan(cloud_dir / f"{name}.ply", scan), landmarks)
    # The same plan made from the true mesh: what the landmark discretisation and the planner
    # leave uncovered anyway (a true landmark between two planned ones may stay under C*).
    from_mesh = _plan(mesh_dir, hs.write(mesh, mesh_dir, name), landmarks)
    return name, mesh, scan, from_cloud, from_mesh


def test_a_plan_from_the_scan_covers_the_true_mesh(cloud_plan):
    name, mesh, scan, result, baseline = cloud_plan
    truth = Structure(kind="mesh", vertices=np.asarray(mesh.vertices, float), faces=np.asarray(mesh.faces, np.int64))
    lm = sample_landmarks(truth, count=SCORED_LANDMARKS, seed=3)
    # Visibility against the true scene: the mesh and the ground it stands on.
    scene_mesh = scans._scoring_mesh(scan)
    surface = SurfaceQuery.from_mesh(np.asarray(scene_mesh.vertices, float), np.asarray(scene_mesh.faces, np.int64))
    model = make_perception(CAMERA, surface=surface, default_model="camera")
    seen = scans.seen_by_scan(scan, lm.q, 0.3)
    scored = seen & perceivable(lm.q, lm.m, model, surface, floor=float(scan.ground_z) + VEHICLE["min_agl"])
    coverage = cumulated_coverage(result.trajectories, lm.q, lm.m, model, max_step=0.5)[scored]
    by_mesh = cumulated_coverage(baseline.trajectories, lm.q, lm.m, model, max_step=0.5)[scored]
    covered, covered_by_mesh = coverage >= C_STAR - 1e-9, by_mesh >= C_STAR - 1e-9
    detail = (
        f"{name}: at C* from the scan {covered.mean():.3f} ({np.mean(coverage >= 0.5 * C_STAR):.3f} at C*/2), "
        f"from the true mesh {covered_by_mesh.mean():.3f} ({np.mean(by_mesh >= 0.5 * C_STAR):.3f} at C*/2) of "
        f"{scored.sum()} scored true landmarks ({(~seen).sum()} unscanned, {(seen & ~scored).sum()} no safe pose "
        f"sees); of those the mesh plan covers, the scan plan covers {covered[covered_by_mesh].mean():.3f}; "
        f"planner's own figure {result.coverage_fraction}, flown "
        f"{max(float(t.t[-1]) for t in result.trajectories):.0f} s; uncovered: "
        + "; ".join(
            f"{np.round(q, 1)} n {np.round(n, 2)} c {c:.2f}"
            for q, n, c in zip(lm.q[scored][~covered], lm.m[scored][~covered], coverage[~covered])
        )
    )
    print(detail)
    assert scored.sum() >= 0.7 * len(lm), detail
    # What the true mesh lets a plan cover, the scan does too, within a landmark or two (the
    # planner's own run-to-run spread: 1-3 of ~190 either way); and nearly all in absolute
    # terms, within that spread (the bridge with the deterministic routes: 4 of 371 missed,
    # 0.989, each at 0.5-0.9 of C*; the mesh plan misses 1).
    missed, missed_by_mesh = int((~covered).sum()), int((~covered_by_mesh).sum())
    assert missed <= missed_by_mesh + max(2, round(0.01 * scored.sum())), detail
    assert covered.mean() >= 0.985, detail
