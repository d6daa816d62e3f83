"""One browser's 3D scene: the structure, the landmark cloud coloured by coverage, the UAVs
with their frustums and trails, cloud-access flashes and the final missions.

:class:`SceneView` draws on one client's scene (viser's per-client API), so every browser
has its own overlays. Coordinates are float32 relative to a local origin (the centre of
the structure's footprint at its base): the browser works in float32. :meth:`render`
sends only the properties whose :class:`~app.viewer.state.PlanState` version changed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from app.viewer.panel import nice
from app.viewer.state import PlanState, agent_palette, camera_wxyz, polyline_segments

__all__ = ["LANDMARK_POINTS", "SceneProblem", "SceneView", "Toggles", "plain_lighting"]

STRUCTURE_RGB = (178, 184, 192)
CLOUD_RGB = (90, 170, 255)
LANDMARK_POINTS = dict(precision="float32", point_shape="circle", point_shading="flat")
"""How landmark points are drawn; the program keeper must draw the same (same shader)."""


def plain_lighting(scene) -> None:
    """The viewer's lights on a viser ``scene``.

    No image-based lighting and no shadow maps: with software WebGL (a browser without a
    GPU, as in bench/viewer.py) the environment map's reflections on the structure and the
    shadow passes cost ~350 of the ~600 ms CPU per drawn frame (1 frame/s); an inspection
    view gains nothing from them. Without the environment map the sides the default lights
    miss were near black: a sky/ground light (no shadows, a few operations per pixel) lights
    every side; its +y axis (three.js' sky direction) is turned to the scene's +z."""
    scene.configure_environment_map(hdri=None)
    scene.configure_default_lights(enabled=True, cast_shadow=False)
    half = np.sqrt(0.5)
    scene.add_light_hemisphere(
        "/sky_light", sky_color=(255, 255, 255), ground_color=(110, 110, 120), intensity=1.2, wxyz=(half, half, 0, 0)
    )


@dataclass
class SceneProblem:
    """Geometry the scene needs for one scenario (structure frame)."""

    kind: str
    """"mesh" or "points"."""
    vertices: np.ndarray | None
    """(V, 3) mesh vertices."""
    faces: np.ndarray | None
    """(F, 3) mesh faces."""
    points: np.ndarray | None
    """(P, 3) structure points (point-cloud structures)."""
    q: np.ndarray | None
    """(M, 3) landmark positions (None when only the structure is known)."""
    m: np.ndarray | None
    """(M, 3) outward landmark normals."""
    starts: np.ndarray | None
    """(N, 3) start (home) positions."""
    warnings: list[str] = field(default_factory=list)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) [lo, hi] of the structure."""
        xyz = self.vertices if self.kind == "mesh" else self.points
        return np.stack([xyz.min(axis=0), xyz.max(axis=0)])


@dataclass
class Toggles:
    """What this browser shows (Scene tab)."""

    landmarks: bool = True
    trails: bool = True
    frustums: bool = True
    waypoints: bool = False
    """Waypoint diamonds: hundreds of them clutter a replay, so off until asked for."""
    landmark_scale: float = 1.0
    """Multiplies the automatic landmark size (a fraction of the landmarks' spacing)."""


def landmark_point_size(q: np.ndarray, extent: float) -> float:
    """A point size that makes neighbouring landmarks nearly touch: 0.6 x the median
    nearest-neighbour distance, kept within [extent / 600, extent / 25]."""
    from scipy.spatial import cKDTree

    if len(q) < 2:
        return extent / 100
    sample = q[np.random.default_rng(0).choice(len(q), min(len(q), 2000), replace=False)]
    d, _ = cKDTree(q).query(sample, k=2)
    return float(np.clip(np.median(d[:, 1]) * 0.6, extent / 600, extent / 25))


def _same_geometry(a: SceneProblem, b: SceneProblem) -> bool:
    xa = a.vertices if a.kind == "mesh" else a.points
    xb = b.vertices if b.kind == "mesh" else b.points
    return xa is xb or (
        xa.shape == xb.shape and np.array_equal(xa[:: max(1, len(xa) // 64)], xb[:: max(1, len(xb) // 64)])
    )


class SceneView:
    """Draws on ``client.scene`` of one browser."""

    def __init__(self, client):
        self.client = client
        self.scene = client.scene
        self.toggles = Toggles()
        self.nodes: dict = {}
        self.sent: dict = {}
        self.colour_updates = 0
        """Landmark-colour updates sent to this browser (benches compare it with what arrives)."""
        self.problem: SceneProblem | None = None
        self.origin = np.zeros(3)
        self.extent = 10.0
        self.cloud_pos = np.zeros(3, np.float32)
        self.scene.set_up_direction("+z")
        plain_lighting(self.scene)

    # ------------------------------------------------------------------ structure

    def show_problem(self, prob: SceneProblem, *, reset_camera: bool) -> None:
        lo, hi = prob.bounds
        origin = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, min(lo[2], 0.0)])
        same = (
            self.problem is not None
            and np.allclose(origin, self.origin)
            and self.problem.kind == prob.kind
            and _same_geometry(self.problem, prob)
        )
        self.origin = origin
        self.extent = float(max(np.linalg.norm(hi - lo), 1e-3))
        scene = self.scene
        with self.client.atomic():
            if not same:
                if prob.kind == "mesh":
                    self.nodes["structure"] = scene.add_mesh_simple(
                        "/structure",
                        (prob.vertices - origin).astype(np.float32),
                        prob.faces,
                        color=STRUCTURE_RGB,
                        side="double",
                        flat_shading=False,
                        cast_shadow=False,
                        receive_shadow=False,
                    )
                else:
                    self.nodes["structure"] = scene.add_point_cloud(
                        "/structure",
                        (prob.points - origin).astype(np.float32),
                        np.array(STRUCTURE_RGB, np.uint8),
                        point_size=self.extent / 400,
                        precision="float32",
                        point_shading="flat",
                    )
                size = float(np.ceil(max(hi[0] - lo[0], hi[1] - lo[1], 1.0) * 2.0))
                # The ground plane z = 0 of the structure frame (a structure below it shows so).
                scene.add_grid(
                    "/ground",
                    width=size,
                    height=size,
                    cell_size=nice(size / 40),
                    section_size=nice(size / 8),
                    position=(0.0, 0.0, float(-origin[2]) - 1e-3),
                    shadow_opacity=0.0,
                )
                cloud_pos = np.array([0.0, 0.0, hi[2] - origin[2] + self.extent * 0.15])
                self.cloud_pos = cloud_pos.astype(np.float32)
                scene.add_icosphere(
                    "/cloud/node",
                    radius=self.extent * 0.02,
                    color=CLOUD_RGB,
                    position=tuple(cloud_pos),
                    opacity=0.8,
                    cast_shadow=False,
                    receive_shadow=False,
                )
                scene.add_label("/cloud/label", "cloud", position=tuple(cloud_pos), anchor="bottom-center")
                # viser's browser client builds a new point material for every colour update
                # and disposes the old one; three.js then frees the shader program (no other
                # material uses it) and compiles it again for the next frame -- one program link
                # per update, 0.5-0.7 s each in software WebGL (bench/viewer.py). Two tiny points
                # drawn like the landmarks (per-point colours, same shape/shading/precision) keep
                # that program in use, so colour updates reuse it. They sit at the structure's
                # centre: in view whenever the structure is (a culled object acquires no program).
                centre = ((lo + hi) / 2 - origin).astype(np.float32)
                scene.add_point_cloud(
                    "/structure_program_keeper",
                    np.stack([centre, centre]),
                    np.array([STRUCTURE_RGB, STRUCTURE_RGB], np.uint8),
                    point_size=self.extent * 1e-4,
                    **LANDMARK_POINTS,
                )
            self.clear_plan()
            if prob.starts is not None and len(prob.starts):
                self.nodes["starts"] = scene.add_point_cloud(
                    "/starts",
                    (np.asarray(prob.starts) - origin).astype(np.float32),
                    np.array([40, 40, 40], np.uint8),
                    point_size=self.extent / 80,
                    point_shape="diamond",
                    precision="float32",
                )
        self.problem = prob
        self.sent = {}
        if reset_camera or not same:
            self.frame()

    def clear_plan(self) -> None:
        """Remove everything that belongs to a plan (landmarks, UAVs, trails, missions)."""
        for key in [k for k in self.nodes if k != "structure"]:
            self.nodes.pop(key).remove()
        self.sent = {}

    # ------------------------------------------------------------------ camera

    def camera_pose(self, target: np.ndarray | None = None, distance: float | None = None):
        """An oblique view of the whole structure (or of ``target``, local frame), close
        enough that the structure fills the view."""
        lo, hi = self.problem.bounds - self.origin if self.problem is not None else (np.zeros(3), np.ones(3))
        look = (lo + hi) / 2 if target is None else np.asarray(target, dtype=np.float64)
        d = (self.extent * 0.8) if distance is None else distance
        offset = np.array([0.7, -0.9, 0.45])
        offset = offset / np.linalg.norm(offset) * d
        return look + offset, look

    def frame(self, target: np.ndarray | None = None, distance: float | None = None) -> None:
        """Point this browser's camera at the structure (or at ``target``)."""
        pos, look = self.camera_pose(target, distance)
        try:
            with self.client.atomic():
                self.client.camera.far = self.extent * 20
                self.client.camera.near = self.extent * 1e-3
                self.client.camera.position = pos
                self.client.camera.look_at = look
                self.client.camera.up_direction = (0.0, 0.0, 1.0)
        except Exception:  # noqa: BLE001 - a tab that just closed
            pass

    # ------------------------------------------------------------------ plan drawing

    def _replace_segments(
        self, key: str, name: str, segs: np.ndarray, cols: np.ndarray, thickness: float, visible: bool = True
    ) -> None:
        node = self.nodes.get(key)
        if len(segs) == 0:
            if node is not None:
                self.nodes.pop(key).remove()
            return
        if node is not None:
            node.points = segs
            node.colors = cols
        else:
            node = self.nodes[key] = self.scene.add_line_segments(name, segs, cols, thickness=thickness)
        node.visible = visible

    def _draw_uavs(self, p: np.ndarray, n: np.ndarray) -> None:
        count = len(p)
        wxyz = camera_wxyz(n).astype(np.float32)
        size = max(self.extent * 0.025, 0.15)
        axes = self.nodes.get("uav_axes")
        if axes is None or len(axes.batched_positions) != count:
            if axes is not None:
                axes.remove()
            for key in [k for k in self.nodes if k.startswith(("frustum", "label"))]:
                self.nodes.pop(key).remove()
            self.nodes["uav_axes"] = self.scene.add_batched_axes(
                "/uavs/axes", wxyz, p, axes_length=size * 0.8, axes_radius=size * 0.06
            )
            pal = agent_palette(count)
            for i in range(count):
                fr = self.nodes[f"frustum{i}"] = self.scene.add_camera_frustum(
                    f"/uavs/frustum{i}",
                    fov=np.deg2rad(60),
                    aspect=4 / 3,
                    scale=size * 1.5,
                    color=tuple(int(c) for c in pal[i]),
                    thickness=size * 0.05,
                    variant="filled",
                    cast_shadow=False,
                    receive_shadow=False,
                    wxyz=wxyz[i],
                    position=p[i],
                )
                fr.visible = self.toggles.frustums
                self.nodes[f"label{i}"] = self.scene.add_label(
                    f"/uavs/label{i}", f"UAV {i}", position=p[i], anchor="bottom-left", font_screen_scale=0.9
                )
            return
        axes.batched_positions = p
        axes.batched_wxyzs = wxyz
        for i in range(count):
            fr = self.nodes[f"frustum{i}"]
            fr.position, fr.wxyz = p[i], wxyz[i]
            self.nodes[f"label{i}"].position = p[i]

    def _draw_missions(self, st: PlanState) -> None:
        m = st.missions
        pal = agent_palette(max(st.n_agents, len(m["paths"]), 1))
        segs, cols = polyline_segments(m["paths"], (pal.astype(np.int32) * 0.6).astype(np.uint8))
        self._replace_segments("missions", "/missions/paths", segs, cols, self.extent / 500)
        for key, rgb, size in (("waypoints", (40, 40, 40), 300), ("photos", (0, 90, 220), 200)):
            node = self.nodes.pop(key, None)
            if node is not None:
                node.remove()
            if m.get(key) is not None:
                node = self.nodes[key] = self.scene.add_point_cloud(
                    f"/missions/{key}",
                    m[key],
                    np.array(rgb, np.uint8),
                    point_size=self.extent / size,
                    point_shape="diamond",
                    precision="float32",
                )
                node.visible = self.toggles.waypoints

    def apply_toggles(self) -> None:
        """Show or hide the toggled groups; a new landmark size redraws the landmarks."""
        t = self.toggles
        for key, node in self.nodes.items():
            if key == "landmarks":
                node.visible = t.landmarks
            elif key == "trails":
                node.visible = t.trails
            elif key.startswith("frustum"):
                node.visible = t.frustums
            elif key in ("waypoints", "photos"):
                node.visible = t.waypoints
        if self.sent.get("landmark_scale") != t.landmark_scale:
            self.sent.pop("landmarks", None)

    def render(self, st: PlanState, replay_t: float | None, now: float | None = None) -> bool:
        """Send what changed since the last call; True if anything was sent."""
        sent = self.sent
        changed = False
        now = time.monotonic() if now is None else now
        with self.client.atomic(), st.lock:
            v = st.versions
            key_t = ("replay", replay_t) if replay_t is not None else ("live",)
            if st.q is not None and sent.get("landmarks") != v["landmarks"]:
                node = self.nodes.pop("landmarks", None)
                if node is not None:
                    node.remove()
                colors = st.landmark_colors()
                node = self.nodes["landmarks"] = self.scene.add_point_cloud(
                    "/landmarks",
                    st.q,
                    colors,
                    point_size=landmark_point_size(st.q, self.extent) * self.toggles.landmark_scale,
                    **LANDMARK_POINTS,
                )
                node.visible = self.toggles.landmarks
                sent.update(landmarks=v["landmarks"], colors=colors, landmark_scale=self.toggles.landmark_scale)
                changed = True
            if "landmarks" in self.nodes and sent.get("cov_key") != (v["coverage"], key_t):
                colors = st.landmark_colors() if replay_t is None else st.colors_at(replay_t)
                if colors is not None and not np.array_equal(colors, sent.get("colors")):
                    self.nodes["landmarks"].colors = colors
                    sent["colors"] = colors
                    self.colour_updates += 1
                    changed = True
                sent["cov_key"] = (v["coverage"], key_t)
            if st.n_agents and sent.get("agents_key") != (v["agents"], key_t):
                pose = (st.p, st.n) if replay_t is None else st.frame_at(replay_t)
                if pose is not None:
                    self._draw_uavs(*pose)
                    changed = True
                sent["agents_key"] = (v["agents"], key_t)
            # Trails at most 4 Hz: they are the largest growing arrays.
            if (
                st.n_agents
                and sent.get("trails_key") != (v["trails"], key_t)
                and now - sent.get("trails_at", 0.0) > 0.25
            ):
                trails = st.trail_arrays() if replay_t is None else st.trails_until(replay_t)
                segs, cols = polyline_segments(trails, agent_palette(st.n_agents))
                self._replace_segments("trails", "/trails", segs, cols, self.extent / 600, self.toggles.trails)
                sent.update(trails_key=(v["trails"], key_t), trails_at=now)
                changed = True
            if st.n_agents:
                changed |= self._flash(st, replay_t, now)
            if st.missions is not None and sent.get("missions") != v["missions"]:
                self._draw_missions(st)
                sent["missions"] = v["missions"]
                changed = True
        return changed

    def _flash(self, st: PlanState, replay_t: float | None, now: float) -> bool:
        """A link from each UAV that just accessed the cloud to the cloud node."""
        if replay_t is None:
            active = np.flatnonzero(now - st.access_wall < 0.8)
            pos = st.p
        else:
            window = max(st.t_end / 100.0, 0.5)
            active = np.array(
                sorted({a[1] for a in st.accesses_between(replay_t - window, replay_t) if 0 <= a[1] < st.n_agents}),
                dtype=int,
            )
            pose = st.frame_at(replay_t)
            pos = None if pose is None else pose[0]
        key = tuple(active.tolist())
        if pos is None or (self.sent.get("links") == key and not (key and replay_t is not None)):
            return False
        if len(active):
            segs = np.stack([pos[active], np.broadcast_to(self.cloud_pos, (len(active), 3))], axis=1)
            self._replace_segments(
                "links",
                "/cloud/links",
                segs,
                np.broadcast_to(np.array(CLOUD_RGB, np.uint8), segs.shape).copy(),
                self.extent / 250,
            )
        else:
            node = self.nodes.pop("links", None)
            if node is not None:
                node.remove()
        self.sent["links"] = key
        return True
