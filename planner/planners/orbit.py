"""The layered orbit baseline: what a ground station's "structure scan" flies.

The structure's footprint (the convex hull of its projection on the ground plane) is
offset outward by the standoff distance; the UAVs fly that ring at a stack of altitudes,
camera facing the structure horizontally (tilted by a fixed gimbal pitch), taking photos
at a fixed spacing. The geometry follows the usual structure-scan rules:

- vertical footprint of one image at the standoff ``V = 2 d tan(vfov / 2)``; layers are
  ``h = V (1 - front_overlap)`` apart; ``L = ceil((top - bottom) / h)`` layers at
  altitudes ``bottom + (k + 1/2) h``, ``k = 0 .. L-1`` (the first image band starts at the
  scan bottom, the last one reaches past the top);
- horizontal footprint ``H = 2 d tan(hfov / 2)``; photos every ``H (1 - side_overlap)``
  metres along the ring;
- the layers are split over the UAVs in contiguous blocks (``split="layers"``) or every
  layer is cut into N arcs (``split="arcs"``).

Nothing is assumed about what this covers: the trajectories are scored with the same
perception model as the other planners (occlusion included, see
:func:`planner.metrics.cumulated_coverage`), so a landmark under an overhang that no
layer sees is reported missed.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely

from planner.schema import param, section
from planner.metrics import cumulated_coverage, min_separation
from planner.scenario import AgentTrajectory, MODE_NAMES, PlanResult, ScenarioError, check, config_from_dict
from planner.perception import make_perception
from planner.planners.timed_path import timed_polyline

__all__ = ["OrbitConfig", "OrbitGeometry", "orbit_geometry", "orbit_trajectories", "plan", "staggered_takeoffs"]

_TRANSIT = MODE_NAMES.index("transit")
_GRADIENT = MODE_NAMES.index("gradient")  # "flying the scan" is shown like an active mode
_DONE = MODE_NAMES.index("done")
_HOLD = MODE_NAMES.index("hold")


@section
class OrbitConfig:
    """Parameters of the structure-scan baseline."""

    standoff_m: float | None = param(default=None, unit="m", gt=0, le=1000)
    """Horizontal distance of the flight ring from the footprint outline, m. Default: the
    camera model's standoff (``perception.standoff_m``), else 10 m."""
    hfov_deg: float | None = param(default=None, unit="deg", gt=0, lt=180)
    """Horizontal field of view, degrees. Default: the camera model's, else 70."""
    vfov_deg: float | None = param(default=None, unit="deg", gt=0, lt=180)
    """Vertical field of view, degrees. Default: the camera model's, else 50."""
    front_overlap: float = param(default=0.7, ge=0, lt=1)
    """Overlap between the image bands of consecutive layers (0 <= o < 1)."""
    side_overlap: float = param(default=0.7, ge=0, lt=1)
    """Overlap between consecutive photos along the ring (0 <= o < 1)."""
    gimbal_pitch_deg: float = param(default=0.0, unit="deg", ge=-90, le=90)
    """Camera pitch, degrees (negative looks down)."""
    scan_bottom_m: float | None = param(default=None, unit="m", ge=-1e4, le=1e4)
    """Lowest altitude of the scanned band (ENU z), m. Default: the structure's base."""
    scan_top_m: float | None = param(default=None, unit="m", ge=-1e4, le=1e4)
    """Highest altitude of the scanned band, m. Default: the structure's top."""
    min_altitude_m: float = param(default=2.0, unit="m", ge=0, le=1e4)
    """No layer is flown lower than this above the declared ground, m; the scenario's
    ``vehicle.min_agl`` raises it."""
    split: Literal["layers", "arcs"] = "layers"
    """How the scan is divided among UAVs: contiguous blocks of layers, or N arcs of every
    layer."""
    sample_dt_s: float = param(default=0.5, unit="s", ge=0.01, le=60)
    """Time between trajectory samples, s."""
    C_star: float | None = param(default=None, gt=0, le=1e6)
    """Cumulated coverage a landmark needs to count as done (same meaning as the
    inspection planner's). Default: the scenario's ``inspection.C_star``, else 2.0."""

    def validate(self) -> None:
        for name in ("front_overlap", "side_overlap"):
            v = getattr(self, name)
            check(0 <= v < 1, f"{name}: must be in [0, 1), got {v}")
        for name in ("standoff_m", "hfov_deg", "vfov_deg", "C_star"):
            v = getattr(self, name)
            check(v is None or v > 0, f"{name}: must be > 0, got {v}")
        for name in ("hfov_deg", "vfov_deg"):
            v = getattr(self, name)
            check(v is None or v < 179, f"{name}: must be < 179 degrees, got {v}")
        check(
            -90 <= self.gimbal_pitch_deg <= 90, f"gimbal_pitch_deg: must be in [-90, 90], got {self.gimbal_pitch_deg}"
        )
        check(self.sample_dt_s > 0, f"sample_dt_s: must be > 0, got {self.sample_dt_s}")
        if self.scan_bottom_m is not None and self.scan_top_m is not None:
            check(self.scan_bottom_m < self.scan_top_m, "scan_bottom_m: must be < scan_top_m")


@dataclass
class OrbitGeometry:
    """The scan layout: ring, layers, photo spacing."""

    hull: shapely.Polygon
    """Footprint outline (convex hull of the structure's ground projection)."""
    ring: shapely.LinearRing
    """Flight ring: the outline offset by the standoff."""
    standoff: float
    layer_spacing: float
    altitudes: np.ndarray
    """(L,) layer altitudes, ascending."""
    photo_spacing: float
    vertical_footprint: float
    horizontal_footprint: float


def orbit_geometry(
    points_xyz: np.ndarray,
    config: OrbitConfig,
    *,
    standoff: float,
    hfov_deg: float,
    vfov_deg: float,
    base_z: float | None = None,
) -> OrbitGeometry:
    """Scan layout around the structure sampled by ``points_xyz: (P, 3)`` (vertices or points)."""
    pts = np.asarray(points_xyz, dtype=np.float64)
    hull = shapely.MultiPoint(pts[:, :2]).convex_hull
    if hull.geom_type != "Polygon":
        hull = hull.buffer(1e-3)  # a degenerate (line/point) footprint: a thin polygon
    # Round joins keep the ring exactly `standoff` from the outline everywhere.
    offset = hull.buffer(standoff, quad_segs=16)
    ring = offset.exterior
    if ring.is_ccw is False:
        ring = shapely.LinearRing(list(ring.coords)[::-1])
    z_lo = float(pts[:, 2].min()) if base_z is None else base_z
    z_hi = float(pts[:, 2].max())
    bottom = config.scan_bottom_m if config.scan_bottom_m is not None else z_lo
    top = config.scan_top_m if config.scan_top_m is not None else z_hi
    V = 2 * standoff * math.tan(math.radians(vfov_deg) / 2)
    H = 2 * standoff * math.tan(math.radians(hfov_deg) / 2)
    h = V * (1 - config.front_overlap)
    n_layers = max(1, math.ceil((top - bottom) / h - 1e-9))
    altitudes = bottom + (np.arange(n_layers) + 0.5) * h
    altitudes = np.maximum(altitudes, z_lo + config.min_altitude_m)
    altitudes = np.unique(altitudes)
    return OrbitGeometry(
        hull=hull,
        ring=ring,
        standoff=standoff,
        layer_spacing=h,
        altitudes=altitudes,
        photo_spacing=H * (1 - config.side_overlap),
        vertical_footprint=V,
        horizontal_footprint=H,
    )


def _ring_samples(geom: OrbitGeometry, s0: float, s1: float, spacing: float) -> np.ndarray:
    """(S, 2) points along the ring from arc length s0 to s1 (s1 may exceed the length: wraps),
    every ``spacing`` and at each of the ring's own vertices (a sample beside a vertex would
    cut its corner into two kinks a few millimetres apart, which only a crawl turns within
    the acceleration limit)."""
    n = max(2, int(math.ceil((s1 - s0) / spacing)) + 1)
    length = geom.ring.length
    corners = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(shapely.get_coordinates(geom.ring), axis=0), axis=1))]
    )
    corners = np.concatenate(
        [corners + k * length for k in range(int(math.floor(s0 / length)), int(math.ceil(s1 / length)) + 1)]
    )
    corners = corners[(corners > s0) & (corners < s1)]
    s = np.linspace(s0, s1, n)
    if len(corners):
        # A sample a hair beside a corner would leave a segment too short to round it.
        gap = np.abs(s[:, None] - corners[None, :]).min(axis=1)
        s = s[(gap > 0.25 * spacing) | (np.arange(n) == 0) | (np.arange(n) == n - 1)]
    s = np.unique(np.concatenate([s, corners])) % length
    pts = shapely.line_interpolate_point(geom.ring, s)
    return shapely.get_coordinates(pts)


def _facing_directions(geom: OrbitGeometry, xy: np.ndarray, pitch: float) -> np.ndarray:
    """(S, 3) camera axes: horizontally towards the closest outline point, then pitched."""
    boundary = geom.hull.exterior
    pts = shapely.points(xy)
    closest = shapely.get_coordinates(
        shapely.line_interpolate_point(boundary, shapely.line_locate_point(boundary, pts))
    )
    d = closest - xy
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.column_stack([math.cos(pitch) * d, np.full(len(d), math.sin(pitch))])


def orbit_trajectories(
    geom: OrbitGeometry, homes: np.ndarray, config: OrbitConfig, *, speed: float, a_max: float
) -> tuple[list[AgentTrajectory], list[int]]:
    """Trajectories of all UAVs and their photo counts.

    Each UAV climbs vertically from its home to its first layer, flies horizontally to the
    ring, flies its layers (or arcs) bottom-up with vertical steps between them, flies back
    above its home and descends: at ``speed`` where the path allows, within ``a_max``
    (:func:`planner.planners.timed_path.timed_polyline`: corners rounded by at most 2 cm,
    the climbs and steps begun and ended at rest).
    """
    n_agents = len(homes)
    L = len(geom.altitudes)
    pitch = math.radians(config.gimbal_pitch_deg)
    length = geom.ring.length
    # Sample the ring finely enough to follow its round corners and hit every photo point.
    step = min(geom.photo_spacing, speed * config.sample_dt_s, max(length / 400, 1e-3))
    trajectories, photos = [], []
    for i in range(n_agents):
        home = homes[i]
        if config.split == "layers":
            blocks = np.array_split(np.arange(L), n_agents)
            layers = blocks[i] if i < len(blocks) else np.array([], dtype=int)
            arc = (0.0, length)
        else:
            layers = np.arange(L)
            arc = (i * length / n_agents, (i + 1) * length / n_agents)
        if len(layers) == 0:
            t = np.array([0.0])
            trajectories.append(
                AgentTrajectory(
                    t=t,
                    p=home[None].copy(),
                    n=np.array([[1.0, 0, 0]]),
                    mode=np.array([_DONE]),
                    contributing=np.array([False]),
                )
            )
            photos.append(0)
            continue
        # Start of the scan: the ring point closest to home (layers split) or the arc start.
        if config.split == "layers":
            s_start = float(shapely.line_locate_point(geom.ring, shapely.Point(home[:2])))
            s_range = (s_start, s_start + length)
        else:
            s_range = arc
        ring_xy = _ring_samples(geom, s_range[0], s_range[1], step)
        pieces_p, pieces_mode, pieces_photo = [], [], []
        first = np.array([*ring_xy[0], geom.altitudes[layers[0]]])
        approach = np.array([home, [home[0], home[1], first[2]], first])
        pieces_p.append(approach)
        pieces_mode.append(np.full(len(approach), _TRANSIT))
        pieces_photo.append(np.zeros(len(approach), dtype=bool))
        for k_i, k in enumerate(layers):
            # Arcs are flown back and forth (boustrophedon) so that no layer ends far from
            # where the next one starts; full loops end where they began.
            xy = ring_xy[::-1] if config.split == "arcs" and k_i % 2 == 1 else ring_xy
            layer = np.column_stack([xy, np.full(len(xy), geom.altitudes[k])])
            pieces_p.append(layer)
            pieces_mode.append(np.full(len(layer), _GRADIENT))
            s_along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
            photo = np.zeros(len(xy), dtype=bool)
            if geom.photo_spacing > 0:
                marks = np.arange(0.0, s_along[-1] + 1e-9, geom.photo_spacing)
                photo[np.searchsorted(s_along, marks - 1e-9).clip(0, len(xy) - 1)] = True
            pieces_photo.append(photo)
        last = pieces_p[-1][-1]
        back = np.array([[home[0], home[1], last[2]], home])
        pieces_p.append(back)
        pieces_mode.append(np.full(len(back), _TRANSIT))
        pieces_photo.append(np.zeros(len(back), dtype=bool))
        waypoints = np.concatenate(pieces_p)
        mode_wp = np.concatenate(pieces_mode)
        photo_wp = np.concatenate(pieces_photo)
        # Drop repeated points (e.g. home already at the layer altitude), keeping the later
        # one so that a layer's first point keeps the scan mode.
        keep = np.concatenate([np.linalg.norm(np.diff(waypoints, axis=0), axis=1) > 1e-9, [True]])
        waypoints, mode_wp, photo_wp = waypoints[keep], mode_wp[keep], photo_wp[keep]
        path = timed_polyline(waypoints, v_max=speed, a_max=a_max, dt=config.sample_dt_s)
        t, p = path.t, path.p
        # Map samples back to the waypoint they sit on or follow (for mode and photos).
        wp_index = np.clip(np.searchsorted(path.t_vertex, t, side="right") - 1, 0, len(waypoints) - 1)
        on_node = np.isclose(t, path.t_vertex[wp_index], rtol=0.0, atol=1e-9)
        # A sample between two waypoints is scanning only if both ends are, on one layer
        # (climbs between layers are transit).
        next_index = np.minimum(wp_index + 1, len(waypoints) - 1)
        segment_transit = (
            (mode_wp[wp_index] == _TRANSIT)
            | (mode_wp[next_index] == _TRANSIT)
            | (np.abs(waypoints[wp_index, 2] - waypoints[next_index, 2]) > 1e-9)
        )
        mode = np.where(on_node, mode_wp[wp_index], np.where(segment_transit, _TRANSIT, _GRADIENT))
        contributing = photo_wp[wp_index] & on_node
        n = _facing_directions(geom, p[:, :2], pitch)
        trajectories.append(AgentTrajectory(t=t, p=p, n=n, mode=mode, contributing=contributing))
        photos.append(int(contributing.sum()))
    return trajectories, photos


def _delayed(tr: AgentTrajectory, delay: float) -> AgentTrajectory:
    """``tr`` taking off ``delay`` s later, held on the ground at its home until then."""
    if delay <= 0:
        return tr
    contributing = tr.contributing if tr.contributing is not None else np.zeros(len(tr.t), dtype=bool)
    return AgentTrajectory(
        t=np.concatenate([[0.0], tr.t + delay]),
        p=np.vstack([tr.p[:1], tr.p]),
        n=np.vstack([tr.n[:1], tr.n]),
        mode=np.concatenate([[_HOLD], tr.mode]),
        contributing=np.concatenate([[False], contributing]),
    )


def staggered_takeoffs(
    trajectories: list[AgentTrajectory], separation: float, *, step: float = 1.0, dt: float = 0.05
) -> tuple[list[AgentTrajectory], list[float]]:
    """The trajectories with take-offs delayed so that every two UAVs keep ``separation``
    (UAV 0 first, each next one the shortest whole number of ``step`` s after which it keeps
    it from those already placed): a ground station's layers are flown at once, and
    neighbouring layers of two UAVs (1.8 m apart on a plant at a 6 m standoff) or a climb
    through another's layer pass within a few decimetres. Returns the trajectories and the
    delays, s. Gives up at the point where every placed UAV has landed (homes closer than
    ``separation``: nothing helps), keeping the delay that came closest."""
    placed: list[AgentTrajectory] = []
    delays = []
    for tr in trajectories:
        give_up = max((float(p.t[-1]) for p in placed), default=0.0) + step
        best_delay, best = 0.0, -math.inf
        delay = 0.0
        while True:
            candidate = _delayed(tr, delay)
            gaps = [min_separation([candidate, other], dt=dt) for other in placed]
            gap = min((g for g in gaps if g is not None), default=math.inf)
            if gap > best:
                best_delay, best = delay, gap
            if gap >= separation or delay >= give_up:
                break
            delay += step
        placed.append(_delayed(tr, best_delay))
        delays.append(best_delay)
    return placed, delays


def _camera_defaults(scenario, model) -> tuple[float | None, float | None, float | None]:
    cfg = getattr(model, "config", None)
    standoff = getattr(model, "standoff", None) or getattr(cfg, "standoff_m", None)
    return standoff, getattr(cfg, "hfov_deg", None), getattr(cfg, "vfov_deg", None)


def plan(problem, *, progress=None, should_stop=None) -> PlanResult:
    """Plan the structure scan of ``problem`` (a :class:`planner.plan.PlanningProblem`)
    and score it with the scenario's perception model."""

    t0 = time.perf_counter()
    scenario = problem.scenario
    config = config_from_dict(OrbitConfig, scenario.section("orbit"), "orbit")
    model = make_perception(scenario.perception, surface=problem.surface, default_model="camera")
    standoff_c, hfov_c, vfov_c = _camera_defaults(scenario, model)
    standoff = config.standoff_m or standoff_c or 10.0
    hfov = config.hfov_deg or hfov_c or 70.0
    vfov = config.vfov_deg or vfov_c or 50.0
    if standoff < scenario.vehicle.min_clearance:
        raise ScenarioError(
            f"orbit.standoff_m: {standoff} m is below vehicle.min_clearance = {scenario.vehicle.min_clearance} m"
        )
    structure = problem.structure
    pts = structure.vertices if structure.kind == "mesh" else structure.points
    ground = scenario.ground_z(float(structure.bounds[0][2]))
    layout = (
        config
        if config.min_altitude_m >= scenario.vehicle.min_agl
        else dataclasses.replace(config, min_altitude_m=float(scenario.vehicle.min_agl))
    )
    geom = orbit_geometry(pts, layout, standoff=standoff, hfov_deg=hfov, vfov_deg=vfov, base_z=ground)
    trajectories, photos = orbit_trajectories(
        geom, problem.starts, config, speed=scenario.vehicle.v_max, a_max=scenario.vehicle.a_max
    )
    trajectories, delays = staggered_takeoffs(trajectories, scenario.vehicle.min_separation)
    warnings = []
    kept = min_separation(trajectories)
    if kept is not None and kept < scenario.vehicle.min_separation:
        warnings.append(
            f"two UAVs come {kept:.2f} m close (vehicle.min_separation {scenario.vehicle.min_separation:g} m) at every "
            "take-off delay: a home lies under another UAV's ring or transit; move the homes off the ring"
        )
    cancelled = should_stop is not None and should_stop()
    C_star = config.C_star or float(scenario.section("inspection").get("C_star", 2.0))
    coverage = cumulated_coverage(trajectories, problem.q, problem.m, model)
    done = coverage >= C_star
    agents, min_sep = _agent_summaries(trajectories, problem.surface, photos)
    t_complete = max(float(tr.t[-1]) for tr in trajectories)
    if progress is not None:
        progress(
            {
                "t": t_complete,
                "coverage_fraction": float(done.mean()),
                "E_true": None,
                "E_cloud": None,
                "agents": [
                    {"id": i, "mode": "done", "p": tr.p[-1].tolist(), "n": tr.n[-1].tolist()}
                    for i, tr in enumerate(trajectories)
                ],
                "cloud_accesses": [],
                "landmark_coverage": np.minimum(coverage / C_star, 1.0).tolist(),
            }
        )
    # Completed means every landmark reached C* (a scan that sees nothing is not "done").
    completed = bool(not cancelled and done.all())
    return PlanResult(
        planner="orbit",
        completed=completed,
        t_complete=t_complete if completed else None,
        n_landmarks=len(problem.q),
        coverage_fraction=float(done.mean()),
        wall_time_s=time.perf_counter() - t0,
        agents=agents,
        min_separation_m=min_sep,
        history={"t": [0.0, t_complete]},
        trajectories=trajectories,
        extra={
            "orbit": {
                "standoff_m": standoff,
                "layer_spacing_m": geom.layer_spacing,
                "altitudes_m": geom.altitudes.tolist(),
                "photo_spacing_m": geom.photo_spacing,
                "ring_length_m": geom.ring.length,
                "hfov_deg": hfov,
                "vfov_deg": vfov,
                "C_star": C_star,
                "takeoff_delays_s": delays,
            },
            "landmark_coverage": coverage.tolist(),
            "mission_time_s": t_complete,
            "layers_flown_fraction": 0.0 if cancelled else 1.0,
            "photos": int(sum(photos)),
            "warnings": warnings,
        },
    )


def _agent_summaries(trajectories, surface, photos) -> tuple[list[dict], float | None]:
    """Per-UAV figures and the minimum separation over time (common time grid)."""
    agents = []
    for i, tr in enumerate(trajectories):
        clear = (
            float(surface.segment_min_distance(tr.p[:-1], tr.p[1:]).min())
            if len(tr.p) > 1
            else float(surface.distance(tr.p).min())
        )
        agents.append(
            {
                "id": i,
                "cloud_accesses": 0,
                "path_length_m": tr.path_length,
                "flight_time_s": float(tr.t[-1] - tr.t[0]),
                "min_clearance_m": clear,
                "photos": photos[i],
            }
        )
    return agents, min_separation(trajectories)
