"""Point clouds from simulated scans (tests/support/scans.py): cleaning, outward normals, a surface
that blocks rays through the structure, and a plan from the cloud, all scored against the
ground-truth mesh with trimesh (not the code under test)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planner.geometry.pointcloud import CleanOptions, CloudOptions, cloud_report, prepare_cloud
from planner.geometry.pointcloud.clean import clean_cloud
from planner.geometry.structure import Structure
from planner.landmarks import sample_landmarks
from tests.support import hard_structures, scans

_SCANS: dict = {}


def _scan(name: str, kind: str, points: int = 120_000) -> scans.Scan:
    key = (name, kind, points)
    if key not in _SCANS:
        mesh = hard_structures.BUILDERS[name]()
        make = scans.lidar_scan if kind == "lidar" else scans.photogrammetry_cloud
        _SCANS[key] = make(mesh, points=points, seed=1)
    return _SCANS[key]


def _structure(scan: scans.Scan) -> Structure:
    """The scan as the loader gives it: points, plus scanner positions or file normals."""
    return Structure(kind="points", points=scan.points, sensors=scan.sensors, normals=scan.normals)


_CLOUDS: dict = {}


def _cloud(name: str, kind: str, points: int = 120_000) -> tuple[scans.Scan, Structure]:
    key = (name, kind, points)
    if key not in _CLOUDS:
        scan = _scan(name, kind, points)
        _CLOUDS[key] = (scan, _structure(scan))
    return _CLOUDS[key]


# ------------------------------------------------------------------------------ cleaning


def test_cleaning_finds_the_ground_and_removes_outliers():
    scan, s = _cloud("statue", "lidar")
    prepared = prepare_cloud(s)
    rep = prepared.clean
    assert rep.ground_plane is not None and abs(rep.ground_z) < 0.05
    assert rep.ground_points > 0.3 * rep.points_in
    assert rep.voxel > 0 and rep.points_out == len(prepared.points)
    # What is left lies on the structure: outliers and ground are gone (trimesh distance).
    _, dist, _ = trimesh.proximity.closest_point(scan.truth, prepared.points[::10])
    assert np.mean(dist > 0.3) < 0.005  # the scan had 1 % outliers
    assert prepared.points[:, 2].min() > 0.05
    # Cleaning alone (no normals needed): kept, the ground is a good share of the down-sampled
    # points; removed, none is left.
    kept = clean_cloud(scan.points, sensors=scan.sensors, options=CleanOptions(keep_ground=True))
    assert kept.report.ground_plane is not None
    assert np.mean(np.abs(kept.points[:, 2]) < 0.1) > 0.3
    assert np.mean(np.abs(prepared.points[:, 2]) < 0.1) < 0.01
    report = cloud_report(s)
    assert report["cleaning"]["voxel"] == pytest.approx(rep.voxel)
    assert 0 <= report["unoriented_fraction"] < 0.05


def test_a_cloud_without_ground_keeps_its_bottom():
    """A floating sphere has a flat-ish bottom cap, which is not a ground plane."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=2.0)
    pts, _ = trimesh.sample.sample_surface_even(sphere, 8000, seed=0)
    prepared = prepare_cloud(Structure(kind="points", points=pts))
    assert prepared.clean.ground_plane is None
    assert prepared.points[:, 2].min() < -1.9


def test_clean_options_are_checked():
    with pytest.raises(ValueError, match="voxel"):
        CleanOptions(voxel=-1.0).check()
    with pytest.raises(ValueError, match="rays"):
        CloudOptions(rays=1).check()


# ------------------------------------------------------------------------------ orientation


@pytest.mark.parametrize(
    "name,kind,points",
    [
        ("statue", "lidar", 120_000),
        ("bridge", "lidar", 250_000),
        ("open_tower", "lidar", 120_000),
        ("statue", "photo", 120_000),
        ("bridge", "photo", 120_000),
        ("open_tower", "photo", 120_000),
        ("panel_field", "photo", 120_000),
        ("turbine", "lidar", 120_000),
        ("turbine", "photo", 120_000),
    ],
)
def test_scan_landmark_normals_point_outward(name, kind, points):
    scan, s = _cloud(name, kind, points)
    lm = sample_landmarks(s, count=1000, seed=0)
    assert len(lm) >= 950
    assert scans.outward_fraction(scan, lm.q, lm.m) >= 0.98
    # The turbine's blades are thinner than a sparse scan's neighbourhoods are wide: about 8 %
    # of its points have no surface patch of their own (dropped and reported, never landmarks).
    assert prepare_cloud(s).unoriented_fraction < (0.1 if name == "turbine" else 0.06)


def test_panel_field_without_sensor_or_normals_faces_up():
    """The ground-less-vote failure mode: disjoint thin panels seen from everywhere, no scanner
    positions, no normals; downward rays must not count as free."""
    scan = _scan("panel_field", "photo")
    s = Structure(kind="points", points=scan.points)
    lm = sample_landmarks(s, count=600, seed=0)
    assert (lm.m[:, 2] > 0).mean() >= 0.99


# ------------------------------------------------------------------------------ surface


@pytest.mark.parametrize("name", ["statue", "bridge", "open_tower", "turbine"])
def test_rays_through_the_structure_are_blocked(name):
    scan, s = _cloud(name, "lidar", 250_000 if name == "bridge" else 120_000)
    surface = s.surface_query()
    assert type(surface).__name__ == "CloudSurfaceQuery"
    lo, hi = scan.truth.bounds
    a, b = scans.through_rays(scan.truth, 1000, seed=2, z_range=(max(lo[2], 0.0) + 0.3, hi[2]))
    blocked = surface.segments_cross(a, b)
    assert blocked.mean() >= 0.995
    # Holes are reported (the unscanned base at least), clearance never exceeds the raw points'.
    report = cloud_report(s)["surface"]
    assert report["holes"] >= 1 and report["triangles"] > 0
    probe = scan.points[~scan.outlier][:500] + 0.5
    d_raw = np.linalg.norm(probe[:, None] - s.points[None, ::50], axis=2).min(axis=1)
    assert np.all(surface.distance(probe) <= d_raw + 1e-9)
