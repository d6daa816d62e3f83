"""The orbit baseline reproduces the structure-scan geometry."""

import math

import numpy as np
import pytest
import shapely
import trimesh

from planner.geometry.surface import SurfaceQuery
from planner.metrics import path_dynamics
from planner.planners.orbit import OrbitConfig, min_separation, orbit_geometry, orbit_trajectories, staggered_takeoffs
from planner.scenario import MODE_NAMES, AgentTrajectory, ScenarioError, config_from_dict

HFOV, VFOV = 70.0, 50.0


def _box(extent=(10.0, 6.0, 20.0)):
    box = trimesh.creation.box(extents=extent)
    box.apply_translation([0, 0, extent[2] / 2])
    return box


def _cylinder(radius=3.0, height=12.0):
    cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    cyl.apply_translation([0, 0, height / 2])
    return cyl


def _expected_layers(height, standoff, overlap):
    V = 2 * standoff * math.tan(math.radians(VFOV) / 2)
    h = V * (1 - overlap)
    L = math.ceil(height / h)
    return h, (np.arange(L) + 0.5) * h


@pytest.mark.parametrize("mesh_factory, height", [(_box, 20.0), (_cylinder, 12.0)])
@pytest.mark.parametrize("standoff, overlap", [(5.0, 0.7), (8.0, 0.5)])
def test_layer_count_and_altitudes(mesh_factory, height, standoff, overlap):
    mesh = mesh_factory()
    config = OrbitConfig(front_overlap=overlap, min_altitude_m=0.0)
    geom = orbit_geometry(mesh.vertices, config, standoff=standoff, hfov_deg=HFOV, vfov_deg=VFOV)
    h, altitudes = _expected_layers(height, standoff, overlap)
    assert geom.layer_spacing == pytest.approx(h)
    np.testing.assert_allclose(geom.altitudes, altitudes)
    # The image bands of the layers cover the whole height of the structure.
    V = geom.vertical_footprint
    assert geom.altitudes[0] - V / 2 <= 1e-9
    assert geom.altitudes[-1] + V / 2 >= height - 1e-9


@pytest.mark.parametrize("mesh_factory", [_box, _cylinder])
def test_ring_is_at_the_standoff_and_camera_faces_the_structure(mesh_factory):
    mesh = mesh_factory()
    standoff = 6.0
    config = OrbitConfig()
    geom = orbit_geometry(mesh.vertices, config, standoff=standoff, hfov_deg=HFOV, vfov_deg=VFOV)
    homes = np.array([[30.0, 0.0, 0.0], [-30.0, 0.0, 0.0]])
    trajs, _ = orbit_trajectories(geom, homes, config, speed=3.0, a_max=2.0)
    surface = SurfaceQuery.from_mesh(mesh.vertices, mesh.faces)
    for tr in trajs:
        scan = tr.mode == 0
        xy = tr.p[scan, :2]
        horizontal = shapely.distance(geom.hull, shapely.points(xy))
        # Round-joined buffer: within the polygonal approximation of the arcs.
        np.testing.assert_allclose(horizontal, standoff, atol=0.02 * standoff)
        # Camera axis horizontal (pitch 0) and pointing at the outline.
        assert np.allclose(tr.n[scan, 2], 0.0)
        to_outline = (
            shapely.get_coordinates(
                shapely.line_interpolate_point(
                    geom.hull.exterior, shapely.line_locate_point(geom.hull.exterior, shapely.points(xy))
                )
            )
            - xy
        )
        to_outline /= np.linalg.norm(to_outline, axis=1, keepdims=True)
        assert np.all(np.einsum("ij,ij->i", to_outline, tr.n[scan, :2]) > 0.999)
        # The whole flight stays clear of the structure by at least the standoff along
        # every segment (the climb at home is far away).
        # (segment_min_distance is conservative by up to half its 0.25 m sampling step.)
        assert surface.segment_min_distance(tr.p[:-1], tr.p[1:]).min() >= standoff - 0.15


def test_photo_spacing_matches_side_footprint():
    mesh = _cylinder()
    standoff = 5.0
    config = OrbitConfig(side_overlap=0.6)
    geom = orbit_geometry(mesh.vertices, config, standoff=standoff, hfov_deg=HFOV, vfov_deg=VFOV)
    H = 2 * standoff * math.tan(math.radians(HFOV) / 2)
    assert geom.photo_spacing == pytest.approx(H * 0.4)
    trajs, photos = orbit_trajectories(geom, np.array([[25.0, 0.0, 0.0]]), config, speed=2.0, a_max=2.0)
    tr = trajs[0]
    z0 = geom.altitudes[0]
    layer = tr.contributing & np.isclose(tr.p[:, 2], z0)
    pts = tr.p[layer]
    s = shapely.line_locate_point(geom.ring, shapely.points(pts[:, :2]))
    gaps = np.diff(np.sort(s))
    # Photos at the spacing, up to the ring sampling step.
    assert np.all(gaps <= geom.photo_spacing * 1.05)
    assert np.median(gaps) == pytest.approx(geom.photo_spacing, rel=0.05)
    assert photos[0] == int(tr.contributing.sum())
    expected_per_layer = math.floor(geom.ring.length / geom.photo_spacing) + 1
    assert abs(layer.sum() - expected_per_layer) <= 1


@pytest.mark.parametrize("split", ["layers", "arcs"])
def test_work_is_split_over_uavs(split):
    mesh = _box()
    config = OrbitConfig(split=split)
    geom = orbit_geometry(mesh.vertices, config, standoff=6.0, hfov_deg=HFOV, vfov_deg=VFOV)
    homes = np.array([[30.0, 0, 0], [0, 30.0, 0], [-30.0, 0, 0]])
    trajs, photos = orbit_trajectories(geom, homes, config, speed=3.0, a_max=2.0)
    # Scanning samples lie on a layer (up to the 2 cm of a rounded corner where a layer ends).
    flown = []
    for tr in trajs:
        z = tr.p[tr.mode == 0, 2]
        nearest = np.abs(z[:, None] - geom.altitudes[None, :]).argmin(axis=1)
        assert np.all(np.abs(z - geom.altitudes[nearest]) <= 0.021)
        flown.append(set(np.round(geom.altitudes[nearest], 6)))
    if split == "layers":
        # Each layer flown by exactly one UAV.
        all_layers = [z for f in flown for z in f]
        assert sorted(all_layers) == sorted(np.round(geom.altitudes, 6).tolist())
    else:
        for f in flown:
            assert f == set(np.round(geom.altitudes, 6))
        lengths = [tr.path_length for tr in trajs]
        assert max(lengths) - min(lengths) < 0.25 * max(lengths)
    # Everyone returns home.
    for tr, home in zip(trajs, homes):
        np.testing.assert_allclose(tr.p[-1], home)
        np.testing.assert_allclose(tr.p[0], home)
    assert min_separation(trajs) > 0


@pytest.mark.parametrize("split", ["layers", "arcs"])
def test_orbits_are_flown_within_the_vehicle_limits(split):
    # Constant speed through the climbs and steps turned the velocity at once: 71-104 m/s^2
    # measured on a lattice tower at 3 m/s, where the vehicle allows 2.
    mesh = _cylinder()
    config = OrbitConfig(split=split)
    geom = orbit_geometry(mesh.vertices, config, standoff=6.0, hfov_deg=HFOV, vfov_deg=VFOV)
    homes = np.array([[30.0, 0, 0], [0, 30.0, 0]])
    trajs, _ = orbit_trajectories(geom, homes, config, speed=3.0, a_max=2.0)
    for tr in trajs:
        speed, accel, _ = path_dynamics(tr.t, tr.p)
        assert speed <= 3.0 + 1e-9
        assert accel <= 2.0 + 1e-9
        # The ring itself at full speed: v^2 / r = 1 m/s^2 on its 9 m radius.
        scan = tr.mode == 0
        ring_speed = np.linalg.norm(np.diff(tr.p, axis=0), axis=1) / np.diff(tr.t)
        assert np.median(ring_speed[scan[1:] & scan[:-1]]) == pytest.approx(3.0, rel=1e-3)  # chords of arcs


def test_bad_config_names_the_field():
    with pytest.raises(ScenarioError, match="orbit.front_overlap"):
        config_from_dict(OrbitConfig, {"front_overlap": 1.0}, "orbit")
    with pytest.raises(ScenarioError, match="orbit.split"):
        config_from_dict(OrbitConfig, {"split": "spiral"}, "orbit")


def _straight_flight(a, b, speed=2.0, dt=0.5):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    duration = float(np.linalg.norm(b - a)) / speed
    t = np.arange(0.0, duration + 1e-9, dt)
    p = a + (t / duration)[:, None] * (b - a)
    return AgentTrajectory(t=t, p=p, n=np.tile([1.0, 0, 0], (len(t), 1)), mode=np.zeros(len(t), dtype=int))


def test_take_offs_are_staggered_until_every_two_uavs_keep_their_separation():
    # Two UAVs whose paths cross at the same instant, a third far away.
    trajs = [
        _straight_flight([-20, 0, 5], [20, 0, 5]),
        _straight_flight([0, -20, 5], [0, 20, 5]),
        _straight_flight([100, 0, 5], [140, 0, 5]),
    ]
    assert min_separation(trajs, dt=0.05) < 1.0
    staggered, delays = staggered_takeoffs(trajs, 5.0)
    assert delays[0] == 0.0 and delays[2] == 0.0 and delays[1] > 0
    # The smallest whole second that clears: at right angles, 2 m/s each, a delay d passes
    # sqrt(2) d apart (the closest approach of (2t, 0) and (0, 2(t - d)) about the crossing).
    assert delays[1] == math.ceil(5.0 / math.sqrt(2.0))
    assert min_separation(staggered, dt=0.01) >= 5.0 - 0.02
    # Held on the ground at home until the take-off, then the same flight.
    late = staggered[1]
    assert late.t[0] == 0.0 and late.mode[0] == MODE_NAMES.index("hold")
    np.testing.assert_allclose(late.p[0], trajs[1].p[0])
    np.testing.assert_allclose(late.t[1:], trajs[1].t + delays[1])
