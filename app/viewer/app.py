"""The live 3D viewer: a viser server beside the REST API, fed by the API's event stream.

:class:`InspectionViewer` runs in the API process (started and stopped by the app's
lifespan, see :func:`start_viewer`) but talks to the API only over HTTP
(:class:`app.viewer.stream.ApiClient`), so it shows exactly what ``GET
/api/plans/{id}/events`` carries and works the same against a remote API.

What it draws (one scene shared by every browser tab; viser replays the current state to a
tab that connects mid-plan):

- the structure (mesh or point cloud), in float32 relative to a local origin;
- the landmarks as one point cloud coloured by cumulated coverage (red unseen, yellow
  partly, green done) or, for the coverage planner, by owner;
- the UAVs as batched frames plus one camera frustum each, their trails, a flash (a line to
  the cloud node above the structure) at every cloud access, the start positions, and the
  final missions (paths and photo points) once the plan has finished.

The GUI panel chooses the structure (demo, uploaded, or upload one), the planner, the team
and the key parameters (generated from the planners' config dataclasses, with their
docstrings as hints), runs/cancels plans, shows live metrics and thesis-style plots, replays
finished plans with a timeline slider and downloads every export format.

Rendering is throttled: a single render thread wakes at ``render_hz`` and sends only the
properties whose state version changed (colours of the landmark cloud, poses of the UAV
batch, ...), so the cost per frame does not grow with the number of events.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import logging
import re
import textwrap
import threading
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import httpx
import numpy as np

from app.viewer.state import PlanState, agent_palette, camera_wxyz, polyline_segments
from app.viewer.stream import ApiClient, ApiError, SseEvent, is_terminal

__all__ = ["InspectionViewer", "SceneProblem", "start_viewer", "config_fields", "EXPORT_FORMATS"]

log = logging.getLogger("inspection_planner.viewer")

EXPORT_FORMATS = ("plan", "waypoints", "kmz", "litchi", "csv", "json")
"""Mission formats offered as download buttons (``GET /api/plans/{id}/export/{fmt}``)."""

_STRUCTURE_RGB = (178, 184, 192)
_LEGEND_HTML = (
    "<div style='font-size:0.8em;color:#444'>Landmarks: "
    "<span style='color:rgb(215,38,38)'>&#9679;</span> not seen "
    "<span style='color:rgb(245,200,30)'>&#9679;</span> partly "
    "<span style='color:rgb(30,170,70)'>&#9679;</span> done "
    "(coverage planner: owner colour) &middot; "
    "<span style='color:rgb(90,170,255)'>&#9473;</span> cloud access &middot; "
    "&#9670; start / waypoint</div>")
_CLOUD_RGB = (90, 170, 255)


# ----------------------------------------------------------------------------- problem data


@dataclass
class SceneProblem:
    """Geometry the scene needs for one scenario (structure frame, float64)."""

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

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) [lo, hi] of the structure."""
        xyz = self.vertices if self.kind == "mesh" else self.points
        return np.stack([xyz.min(axis=0), xyz.max(axis=0)])


def default_problem_provider(structure_dirs: list[Path], *,
                             resolve_structure: Callable[[str], Path | None] | None = None,
                             ) -> Callable[[dict, bool], SceneProblem]:
    """Build a :class:`SceneProblem` from a scenario dict the way the planner does
    (:func:`planner.plan.build_problem`: same structure file, same landmark seed, so the
    landmarks are exactly those the job's events refer to). With ``landmarks=False`` only
    the structure is loaded (preview of a structure choice).

    ``resolve_structure(id)`` maps a structure id to its file (the API's store); ids it
    does not know are looked up among the demo assets and ``structure_dirs``."""

    cache: dict[str, SceneProblem] = {}
    lock = threading.Lock()

    def provide(scenario: dict, landmarks: bool = True) -> SceneProblem:
        from planner.plan import build_problem, resolve_structure_path
        from planner.scenario import load_scenario
        from planner.geometry.structure import load_structure

        key_src = {k: scenario.get(k) for k in ("structure", "landmarks", "agents", "vehicle")}
        key = json.dumps(key_src, sort_keys=True, default=str) + str(landmarks)
        with lock:
            if key in cache:
                return cache[key]
        sc = load_scenario(scenario)
        path = None
        if resolve_structure is not None and sc.structure.id is not None:
            path = resolve_structure(sc.structure.id)
        if path is None:
            path = resolve_structure_path(sc, structure_dirs=list(structure_dirs))
        if landmarks:
            prob = build_problem(sc, structure_path=path)
            st = prob.structure
            out = SceneProblem(st.kind, st.vertices, st.faces, st.points, prob.q, prob.m, prob.starts)
        else:
            ref = sc.structure
            st = load_structure(path, scale=ref.scale, up_axis=ref.up_axis, recentre=ref.recentre)
            out = SceneProblem(st.kind, st.vertices, st.faces, st.points, None, None, None)
        with lock:
            if len(cache) > 16:
                cache.clear()
            cache[key] = out
        return out

    return provide


# ----------------------------------------------------------------------------- config fields


@dataclass
class ConfigField:
    """One editable scalar parameter of a config dataclass."""

    name: str
    default: Any
    kind: type
    """float, int or bool"""
    doc: str
    optional: bool = False
    """The field accepts None ("automatic"); the GUI shows a text box left empty for it."""


def config_fields(cls: type) -> list[ConfigField]:
    """Scalar (float/int/bool) fields of a dataclass with their defaults and attribute
    docstrings (the string literal right after each field), in declaration order. Fields
    typed ``float | None`` / ``int | None`` with a None default come out ``optional``."""
    docs: dict[str, str] = {}
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
        body = tree.body[0].body
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and \
                    isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str):
                docs[a.target.id] = " ".join(b.value.value.split())
    except (OSError, TypeError, SyntaxError, IndexError):
        pass
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init or f.default is dataclasses.MISSING:
            continue
        tp = hints.get(f.name)
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        optional = f.default is None and len(args) == 1 and len(typing.get_args(tp)) == 2
        base = args[0] if optional else tp
        kind = next((k for k in (bool, int, float) if base is k), None)
        if kind is None or (f.default is None and not optional) or (optional and kind is bool):
            continue
        out.append(ConfigField(f.name, f.default, kind, docs.get(f.name, ""), optional))
    return out


def planner_config_class(planner_name: str) -> type | None:
    """The config dataclass of a planner module (``<Name>Config`` defined there), or None."""
    try:
        from planner.plan import planner_module

        module = planner_module(planner_name)
    except Exception:  # noqa: BLE001 - an unavailable planner simply has no parameter panel
        return None
    for name, obj in vars(module).items():
        if name.endswith("Config") and dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__:
            return obj
    return None


_UNIT_SUFFIXES = {"_m": "m", "_s": "s", "_deg": "deg", "_mm": "mm", "_px": "px", "_hz": "Hz"}


def _unit_of(doc: str, name: str = "") -> str:
    """The unit of a field: from its name's suffix (``standoff_m``), else what its docstring
    states after the last comma of the first sentence (``"Maximum speed, m/s."``)."""
    for suffix, unit in _UNIT_SUFFIXES.items():
        if name.endswith(suffix):
            return unit
    first = doc.split(". ")[0].rstrip(".").split(" (")[0]
    if "," in first:
        tail = first.rsplit(",", 1)[1].strip()
        if 0 < len(tail) <= 8 and " " not in tail:
            return tail
    return ""


# ----------------------------------------------------------------------------- the viewer


class InspectionViewer:
    """The viser application. ``api_url``: base URL of the REST API (loopback).

    ``problem_provider(scenario_dict, landmarks: bool) -> SceneProblem`` supplies geometry
    (default: :func:`default_problem_provider` over ``structure_dirs``).
    """

    def __init__(self, api_url: str, *, host: str = "127.0.0.1", port: int = 8080,
                 token: str | None = None, structure_dirs: list[Path] | tuple = (),
                 problem_provider: Callable[[dict, bool], SceneProblem] | None = None,
                 store=None, render_hz: float = 15.0, verbose: bool = False):
        self.api = ApiClient(api_url, token=token)
        self.store = store
        """Optional app.jobs.store.JobStore of the same process: scenario and structure file of a
        job started elsewhere (the REST status does not carry the scenario)."""
        self.host, self.port = host, port
        self.render_hz = render_hz
        self.verbose = verbose
        self.problem_provider = problem_provider or default_problem_provider(
            [Path(p) for p in structure_dirs], resolve_structure=self._structure_file)
        self._scenarios: dict[str, dict] = {}
        self.state = PlanState()
        self.server = None
        self.frames_rendered = 0
        """Render ticks that sent at least one update (for the bench)."""
        self._stop = threading.Event()
        self._follow_stop = threading.Event()
        self._preview_wanted = threading.Event()
        self._plan_generation = 0
        self._submitting = False
        """Bumped whenever a plan is opened; a preview that started before it is dropped."""
        self._lock = threading.RLock()
        self._threads: list[threading.Thread] = []
        self._structures: dict[str, dict] = {}
        self._plans: dict[str, str] = {}
        self._sent: dict[str, Any] = {}
        self._nodes: dict[str, Any] = {}
        self._problem: SceneProblem | None = None
        self._origin = np.zeros(3)
        self._extent = 10.0
        self._replay_t: float | None = None
        self._playing = False
        self._param_inputs: dict[str, tuple[Any, ConfigField]] = {}
        self._vehicle_inputs: dict[str, tuple[Any, ConfigField]] = {}
        self._camera_set = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "InspectionViewer":
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, verbose=self.verbose,
                                        label="Inspection planner")
        self.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False,
                                        show_share_button=False)
        self.server.on_client_connect(self._on_connect)
        self._build_gui()
        for target, name in ((self._render_loop, "viewer-render"), (self._connect_loop, "viewer-connect"),
                             (self._preview_loop, "viewer-preview")):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._follow_stop.set()
        for th in self._threads:
            th.join(timeout=5)
        if self.server is not None:
            self.server.stop()
        self.api.close()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def _structure_file(self, structure_id: str) -> Path | None:
        if self.store is None:
            return None
        meta = self.store.get_structure(structure_id)
        return None if not meta or not meta.get("path") else Path(meta["path"])

    def _scenario_of(self, plan_id: str) -> dict:
        """The scenario of a plan: the one this viewer posted, the job store's, or the
        result's (finished plans)."""
        if plan_id in self._scenarios:
            return self._scenarios[plan_id]
        if self.store is not None:
            job = self.store.get_job(plan_id)
            if job and job.get("scenario"):
                return job["scenario"]
        info = self.api.get_plan(plan_id)
        if info.get("scenario"):
            return info["scenario"]
        if info.get("state") == "succeeded":
            sc = self.api.get_result(plan_id).get("scenario")
            if sc:
                return sc
        raise ApiError(409, f"plan {plan_id[:8]}: its scenario is not available to the viewer")

    def _spawn(self, target, *args, name="viewer-task") -> threading.Thread:
        def run():
            try:
                target(*args)
            except Exception as exc:  # noqa: BLE001 - report in the panel, keep serving
                log.exception("viewer task %s failed", name)
                self._notify("Error", str(exc))
        th = threading.Thread(target=run, name=name, daemon=True)
        th.start()
        return th

    def _notify(self, title: str, body: str) -> None:
        if self.server is None:
            return
        self._status_md.content = f"**{title}:** {body}"
        for client in self.server.get_clients().values():
            try:
                client.add_notification(title, body, auto_close_seconds=6.0)
            except Exception:  # noqa: BLE001 - a closing tab must not break the others
                pass

    def _on_connect(self, client) -> None:
        if self._problem is not None:
            self._aim_camera(client)

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.server.gui
        self._status_md = gui.add_markdown("Connecting to the planner API...")
        self._progress = gui.add_progress_bar(0.0, animated=False, color="green")
        self._metrics = gui.add_html(self._metrics_html())
        gui.add_html(_LEGEND_HTML)
        tabs = gui.add_tab_group()

        with tabs.add_tab("Plan", icon="rocket"):
            self._structure_dd = gui.add_dropdown("Structure", ("(loading)",),
                                                  hint="Demo structures and uploaded ones")
            self._structure_dd.on_update(lambda _: self._preview_wanted.set())
            self._upload = gui.add_upload_button(
                "Upload structure", icon="upload",
                hint="Mesh (STL, OBJ, PLY, OFF, GLB) or point cloud (PLY, PCD, XYZ, PTS)")
            self._upload.on_upload(lambda e: self._spawn(self._do_upload, e.target.value, name="upload"))
            from planner.plan import PLANNERS

            self._planner_dd = gui.add_dropdown("Planner", tuple(PLANNERS), initial_value="inspection",
                                                hint="inspection: cloud-supported effective coverage (ch. 7); "
                                                     "coverage: event-triggered anisotropic coverage (ch. 6)")
            self._planner_dd.on_update(lambda _: self._rebuild_params())
            self._n_agents = gui.add_number("UAVs", 3, min=1, max=64, step=1, hint="Number of UAVs")
            self._starts_txt = gui.add_text("Starts (x,y,z; ...)", "",
                                            hint="Optional explicit start positions in metres (ENU); "
                                                 "empty = automatic ring around the structure")
            self._n_landmarks = gui.add_number("Landmarks", 2000, min=10, max=500_000, step=10,
                                               hint="Number of oriented landmarks sampled on the surface")
            for handle in (self._n_agents, self._starts_txt, self._n_landmarks):
                handle.on_update(lambda _: self._preview_wanted.set())
            with gui.add_folder("Perception (camera model)", expand_by_default=False) as self._perception_folder:
                from planner.perception import MODELS

                self._perception_dd = gui.add_dropdown(
                    "Model", ("(planner default)", *MODELS), initial_value="(planner default)",
                    hint="ellipsoid: thesis ch. 7 model (focal distance r, range R); camera: FOV, standoff "
                         "and occlusion; footprint6: thesis ch. 6 anisotropic footprint")
                self._perception_dd.on_update(lambda _: self._rebuild_perception())
            self._perception_inputs: dict[str, tuple[Any, ConfigField]] = {}
            self._perception_group = None
            with gui.add_folder("Vehicle limits", expand_by_default=False):
                from planner.scenario import VehicleLimits

                for f in config_fields(VehicleLimits):
                    self._vehicle_inputs[f.name] = (self._add_field_input(f), f)
            self._params_folder = None
            self._rebuild_params()
            self._run_btn = gui.add_button("Run plan", icon="player-play", color="green")
            self._run_btn.on_click(lambda e: self._spawn(self._run_from_gui, name="run"))
            self._cancel_btn = gui.add_button("Cancel", icon="player-stop", color="red", disabled=True)
            self._cancel_btn.on_click(lambda e: self._spawn(self._cancel, name="cancel"))
            self._auto_follow = gui.add_checkbox(
                "Show plans from other clients", True,
                hint="When no plan is running here, switch to each new plan submitted through the "
                     "REST API or another tool, live while it runs")

        self._plots_tab = tabs.add_tab("Plots", icon="chart-line")
        with self._plots_tab:
            # Plotly, not uPlot: a uPlot created inside a hidden tab keeps a zero width.
            self._plot_error = gui.add_plotly(series_figure("Cloud-estimated total error", np.zeros(0), [], [], []),
                                              aspect=1.5)
            self._plot_gamma = gui.add_plotly(series_figure("Per-UAV coverage", np.zeros(0), [], [], []), aspect=1.5)
            self._plot_raster = gui.add_plotly(self._raster_figure([], 0), aspect=2.0)

        with tabs.add_tab("Replay", icon="history"):
            self._plans_dd = gui.add_dropdown("Plan", ("(none)",), hint="Recent plans on this server")
            refresh = gui.add_button("Refresh list", icon="refresh")
            refresh.on_click(lambda e: self._spawn(self._refresh_plans, name="plans"))
            open_btn = gui.add_button("Open plan", icon="folder-open")
            open_btn.on_click(lambda e: self._spawn(self._open_selected, name="open"))
            self._mission_txt = gui.add_text("Mission id", "", hint="A distributed inspection (inspection-planner "
                                             "agent/observe on a Redis repository) to watch live")
            mission_btn = gui.add_button("Follow mission", icon="broadcast")
            mission_btn.on_click(lambda e: self._spawn(self._follow_mission_from_gui, name="mission"))
            self._replay = gui.add_slider("Time (s)", 0.0, 1.0, 0.1, 0.0, disabled=True,
                                          hint="Simulated time; drag to replay a finished plan")
            self._replay.on_update(lambda _: self._on_replay_slider())
            self._play_btn = gui.add_button("Play", icon="player-play", disabled=True)
            self._play_btn.on_click(lambda e: self._toggle_play())
            self._live_btn = gui.add_button("Show final state", icon="player-skip-forward", disabled=True)
            self._live_btn.on_click(lambda e: self._end_replay())

        self._compare_tab = tabs.add_tab("Compare", icon="scale")
        with self._compare_tab:
            self._compare_btn = gui.add_button("Compare planners", icon="scale",
                                               hint="Run the orbit baseline and the thesis planners on the scenario "
                                                    "set up in the Plan tab; all scored with the same camera")
            self._compare_btn.on_click(lambda e: self._spawn(self._compare_from_gui, name="compare"))
            self._compare_md = gui.add_markdown("_No comparison yet._")
            self._compare_images: list = []

        with tabs.add_tab("Export", icon="download"):
            self._home = gui.add_vector3("Home lat, lon, alt", (59.3470, 18.0730, 20.0), step=1e-4,
                                         hint="Geographic position of the local origin (deg, deg, m AMSL)")
            self._firmware = gui.add_dropdown("Firmware", ("px4", "ardupilot"))
            self._export_btns = []
            for fmt in EXPORT_FORMATS:
                b = gui.add_button(f"Download .{fmt}", icon="download", disabled=True)
                b.on_click(lambda e, fmt=fmt: self._spawn(self._download, fmt, e.client, name="export"))
                self._export_btns.append(b)

    def _compare_from_gui(self, *, poll_s: float = 1.0, timeout_s: float = 3600.0) -> str:
        """Queue a comparison of the GUI's scenario, wait for it, then show its table and
        charts in the Compare tab. Returns the comparison's final state."""
        try:
            scenario = self.scenario_from_gui()
            compare_id = self.api.create_compare(scenario)
        except (ApiError, httpx.HTTPError) as exc:
            self._notify("Comparison refused", str(exc))
            return "refused"
        self._compare_btn.disabled = True
        try:
            deadline = time.monotonic() + timeout_s
            status: dict = {}
            while time.monotonic() < deadline:
                status = self.api.get_compare(compare_id)
                if status.get("state") in ("succeeded", "failed", "cancelled"):
                    break
                done = (status.get("progress") or {}).get("done")
                self._compare_md.content = (f"Comparison `{compare_id[:8]}` {status.get('state', '...')}"
                                            + (f": {done} planner(s) done" if done else "") + " ...")
                time.sleep(poll_s)
            state = str(status.get("state", "unknown"))
            if state != "succeeded":
                self._compare_md.content = f"Comparison `{compare_id[:8]}` {state}: {status.get('error') or ''}"
                return state
            self._show_comparison(compare_id)
            return state
        finally:
            self._compare_btn.disabled = False

    def _show_comparison(self, compare_id: str) -> None:
        import io

        import matplotlib.image

        report = self.api.get_compare_file(compare_id, "report.md").decode("utf-8", "replace")
        # The report's image links point at files next to it; the charts are shown below.
        self._compare_md.content = re.sub(r"!\[[^\]]*\]\([^)]*\)", "", report)
        for handle in self._compare_images:
            handle.remove()
        self._compare_images = []
        with self._compare_tab:  # the charts go below the report
            for name in ("metrics.png", "missed.png"):
                image = matplotlib.image.imread(io.BytesIO(self.api.get_compare_file(compare_id, name)), format="png")
                rgb = (np.clip(image[..., :3], 0, 1) * 255).astype(np.uint8)
                self._compare_images.append(self.server.gui.add_image(rgb, label=name))

    def _add_field_input(self, f: ConfigField):
        gui = self.server.gui
        unit = _unit_of(f.doc, f.name)
        label = f"{f.name} ({unit})" if unit else f.name
        if f.optional:
            return gui.add_text(label, "", hint=f"Empty = automatic. {f.doc}".strip())
        if f.kind is bool:
            return gui.add_checkbox(label, f.default, hint=f.doc or None)
        step = 1 if f.kind is int else _nice_step(f.default)
        return gui.add_number(label, f.default, step=step, hint=f.doc or None)

    def _rebuild_params(self) -> None:
        if self._params_folder is not None:
            self._params_folder.remove()
        self._param_inputs = {}
        name = self._planner_dd.value
        cls = planner_config_class(name)
        self._params_folder = self.server.gui.add_folder(f"{name} parameters", expand_by_default=False,
                                                         order=self._n_landmarks.order + 0.5)
        with self._params_folder:
            if cls is None:
                self.server.gui.add_markdown(f"_The {name} planner is not available in this installation._")
                return
            for f in config_fields(cls):
                self._param_inputs[f.name] = (self._add_field_input(f), f)

    def _rebuild_perception(self) -> None:
        """Parameter inputs of the chosen perception model (none for the planner default)."""
        if self._perception_group is not None:
            self._perception_group.remove()
            self._perception_group = None
        self._perception_inputs = {}
        name = self._perception_dd.value
        if name not in _perception_models():
            return
        cls = _perception_models()[name][0]
        with self._perception_folder:
            self._perception_group = self.server.gui.add_folder(f"{name} parameters", expand_by_default=True)
        with self._perception_group:
            for f in config_fields(cls):
                self._perception_inputs[f.name] = (self._add_field_input(f), f)

    @staticmethod
    def _raster_figure(accesses: list, n_agents: int):
        import plotly.graph_objects as go

        pal = agent_palette(max(n_agents, 1))
        fig = go.Figure()
        for i in range(n_agents):
            ts = [a[0] for a in accesses if a[1] == i]
            fig.add_trace(go.Scatter(x=ts, y=[i] * len(ts), mode="markers", name=f"UAV {i}",
                                     marker=dict(symbol="line-ns-open", size=14, line=dict(width=2),
                                                 color=f"rgb{tuple(int(c) for c in pal[i])}")))
        fig.update_layout(margin=dict(l=40, r=10, t=30, b=35), showlegend=False, title=dict(
                              text="Cloud accesses", font=dict(size=13), x=0.5),
                          xaxis_title="t (s)", yaxis=dict(title="UAV", dtick=1, range=[-0.6, max(n_agents, 1) - 0.4]),
                          plot_bgcolor="white")
        fig.update_xaxes(gridcolor="#ddd")
        return fig

    def _metrics_html(self) -> str:
        st = self.state
        with st.lock:
            n = st.n_agents
            counts = st.access_counts() if n else np.zeros(0, int)
            pal = agent_palette(max(n, 1))
            rows = "".join(
                f"<tr><td><span style='color:rgb{tuple(int(c) for c in pal[i])}'>&#9632;</span> UAV {i}</td>"
                f"<td>{st.modes[i] if i < len(st.modes) else ''}</td><td style='text-align:right'>{counts[i]}</td>"
                f"<td style='text-align:right'>{st.path_length[i]:.0f}</td></tr>" for i in range(n))
            head = (f"<div style='font-size:0.95em'><b>Coverage</b> {100 * st.coverage_fraction:.1f}% &nbsp; "
                    f"<b>t</b> {st.t:.1f} s &nbsp; <b>status</b> {st.status}</div>")
        if not n:
            return head
        return head + ("<table style='width:96%;font-size:0.8em;table-layout:fixed'><tr><th align=left>UAV</th>"
                       "<th align=left>mode</th><th align=right>cloud accesses</th><th align=right>path (m)</th></tr>"
                       + rows + "</table>")

    # ------------------------------------------------------------------ API interaction

    def _connect_loop(self) -> None:
        """Wait for the API (it starts after the lifespan hook), then fill the lists."""
        delay = 0.1
        while not self._stop.is_set():
            if self.api.health():
                try:
                    self._refresh_structures()
                    self._refresh_plans()
                    self._status_md.content = "Choose a structure and a planner, then **Run plan**."
                    self._preview_wanted.set()
                    break
                except Exception as exc:  # noqa: BLE001 - keep trying while the API warms up
                    log.warning("viewer: API not ready: %s", exc)
            self._stop.wait(delay)
            delay = min(delay * 1.5, 2.0)
        self._watch_plans()

    def _watch_plans(self, period_s: float = 1.5) -> None:
        """Show the newest plan another client submitted since this viewer started (live if
        it is still running) while this viewer is idle."""
        seen: set[str] = set(self._plans.values())
        while not self._stop.wait(period_s):
            try:
                plans = self.api.list_plans(limit=5)
            except Exception:  # noqa: BLE001 - the API may be restarting
                continue
            for info in plans[:5]:
                pid = str(info.get("id"))
                if pid in seen or info.get("state") not in ("queued", "running", "succeeded"):
                    continue
                seen.add(pid)
                if self._auto_follow.value and not self._busy() and pid not in self._scenarios:
                    try:
                        self._scenario_of(pid)
                    except Exception:  # noqa: BLE001 - its scenario is unknown here: leave it
                        continue
                    self._notify("New plan", f"showing plan {pid[:8]} submitted by another client")
                    self.follow(pid)
                break

    def _refresh_structures(self) -> None:
        items = self.api.list_structures()
        self._structures = {}
        for s in items:
            sid = str(s.get("id"))
            if s.get("builtin"):
                label = f"{sid} (demo)"
            else:
                label = f"{s.get('filename') or s.get('name') or 'upload'} ({sid[:8]})"
            self._structures[label] = s
        options = tuple(self._structures) or ("(none)",)
        current = self._structure_dd.value
        self._structure_dd.options = options
        if current in options:
            self._structure_dd.value = current
        else:
            preferred = next((o for o in options if o.startswith("thesis_sinusoid")), options[0])
            self._structure_dd.value = preferred

    def _refresh_plans(self) -> None:
        plans = self.api.list_plans()
        self._plans = {}
        for p in plans[:50]:
            pid = str(p.get("id"))
            label = (f"{pid[:8]} {p.get('planner', '')} on {p.get('structure_id', '?')} "
                     f"[{p.get('state', '')}]")
            self._plans[label] = pid
        self._plans_dd.options = tuple(self._plans) or ("(none)",)

    def _structure_id(self) -> str | None:
        s = self._structures.get(self._structure_dd.value)
        return None if s is None else str(s.get("id"))

    def _do_upload(self, uploaded) -> None:
        if not uploaded.content:
            return
        self._status_md.content = f"Uploading {uploaded.name} ..."
        body = self.api.upload_structure(uploaded.name, uploaded.content)
        self._refresh_structures()
        sid = str(body.get("id"))
        for label, s in self._structures.items():
            if str(s.get("id")) == sid:
                self._structure_dd.value = label
        self._status_md.content = f"Uploaded **{uploaded.name}** as `{sid}`."

    def scenario_from_gui(self) -> dict:
        """The scenario JSON the GUI describes (only parameters changed from defaults)."""
        sid = self._structure_id()
        if sid is None:
            raise ApiError(400, "choose a structure first")
        scenario: dict = {"planner": self._planner_dd.value, "structure": {"id": sid},
                          "landmarks": {"count": int(self._n_landmarks.value)}}
        starts = _parse_starts(self._starts_txt.value)
        scenario["agents"] = {"starts": starts} if starts else {"count": int(self._n_agents.value)}
        if self._perception_dd.value in _perception_models():
            scenario["perception"] = {"model": self._perception_dd.value,
                                      **changed_values(self._perception_inputs, "perception")}
        vehicle = changed_values(self._vehicle_inputs, "vehicle")
        if vehicle:
            scenario["vehicle"] = vehicle
        section = changed_values(self._param_inputs, scenario["planner"])
        if section:
            scenario[scenario["planner"]] = section
        return scenario

    def _busy(self) -> bool:
        """A plan is being submitted or is shown while it runs: the scene is its."""
        return self._submitting or self.state.status in ("running", "loading", "queued")

    def _preview_loop(self) -> None:
        """One preview at a time, always of the latest choice: GUI changes only raise a flag,
        so a burst of them (options replaced, then a value chosen) loads one structure."""
        while not self._stop.is_set():
            if not self._preview_wanted.wait(0.2):
                continue
            generation = self._plan_generation  # a plan opened after this request wins
            while self._preview_wanted.is_set():  # let a burst of edits settle first
                self._preview_wanted.clear()
                self._stop.wait(0.3)
            try:
                self._preview(generation)
            except Exception as exc:  # noqa: BLE001 - report in the panel, keep serving
                log.exception("viewer preview failed")
                self._notify("Preview failed", str(exc))

    def _preview(self, generation: int | None = None) -> None:
        """Show the chosen structure (and its landmarks and starts) before any plan runs;
        dropped when a plan was opened since the request (``generation``)."""
        generation = self._plan_generation if generation is None else generation
        if self._structure_id() is None or self._busy() or generation != self._plan_generation:
            return
        self._status_md.content = "Loading structure ..."
        scenario = self.scenario_from_gui()

        def stale() -> bool:  # another choice or a plan came in meanwhile
            return self._preview_wanted.is_set() or generation != self._plan_generation or self._busy()

        prob = self.problem_provider(scenario, False)
        with self._lock:
            if stale():
                return
            self._show_problem(prob, reset_camera=True)
        prob = self.problem_provider(scenario, True)
        with self._lock:
            if stale():
                return
            self.state = PlanState(origin=self._origin.copy(), trail_step=self._extent / 200)
            self.state.set_landmarks(prob.q)
            self._show_problem(prob, reset_camera=False)
        self._status_md.content = (f"**{len(prob.q)}** landmarks on the structure, "
                                   f"{len(prob.starts)} UAV start(s). Press **Run plan**.")

    def _run_from_gui(self) -> None:
        scenario = self.scenario_from_gui()
        self._status_md.content = "Submitting plan ..."
        with self._lock:
            self._submitting = True  # busy: no preview or other plan may take the scene meanwhile
        try:
            plan_id = self.api.create_plan(scenario)
        except ApiError as exc:
            self._submitting = False
            self._notify("Plan refused", str(exc))
            return
        self._scenarios[plan_id] = scenario
        self.follow(plan_id, scenario=scenario)

    def _cancel(self) -> None:
        pid = self.state.plan_id
        if pid:
            self.api.cancel(pid)
            self._status_md.content = f"Cancelling plan `{pid[:8]}` ..."

    def _open_selected(self) -> None:
        pid = self._plans.get(self._plans_dd.value)
        if pid:
            self.follow(pid)

    def follow(self, plan_id: str, *, scenario: dict | None = None, kind: str = "plans") -> threading.Thread:
        """Show plan ``plan_id`` (or the distributed mission of that id, ``kind="missions"``):
        load its geometry, then follow its event stream (from the beginning, so a plan opened
        mid-run or after it finished is caught up)."""
        self._follow_stop.set()
        self._follow_stop = threading.Event()
        with self._lock:
            self._plan_generation += 1
            self._submitting = True
        stop = self._follow_stop
        return self._spawn(self._follow, plan_id, scenario, stop, kind, name=f"follow-{plan_id[:8]}")

    def follow_mission(self, mission_id: str) -> threading.Thread:
        """Watch a distributed inspection live: the observer's events, shown like a plan's."""
        scenario = self.api.get_mission(mission_id).get("scenario")
        if not isinstance(scenario, dict):
            raise ApiError(404, f"mission {mission_id!r} has no scenario yet")
        return self.follow(mission_id, scenario=scenario, kind="missions")

    def _follow_mission_from_gui(self) -> None:
        mission_id = self._mission_txt.value.strip()
        if not mission_id:
            return
        try:
            self.follow_mission(mission_id)
        except (ApiError, httpx.HTTPError) as exc:
            self._notify("Mission not available", str(exc))

    def _follow(self, plan_id: str, scenario: dict | None, stop: threading.Event, kind: str = "plans") -> None:
        if scenario is None:
            try:
                scenario = self._scenario_of(plan_id)
            except Exception:
                self._submitting = False
                raise
        state = PlanState(plan_id=plan_id, planner=str(scenario.get("planner", "")))
        state.status = "loading"
        with self._lock:
            self._end_replay_silent()
            self.state = state
            self._sent = {}
            self._submitting = False
        self._status_md.content = f"Plan `{plan_id[:8]}`: loading geometry ..."
        prob = self.problem_provider(scenario, True)
        self._show_problem(prob, reset_camera=False)
        state.origin = self._origin.copy()
        state.trail_step = self._extent / 200
        state.set_landmarks(prob.q)
        self._status_md.content = f"Plan `{plan_id[:8]}` running ({state.planner}, {len(prob.q)} landmarks)."

        def on_event(ev: SseEvent) -> None:
            if stop.is_set():
                return
            if not isinstance(ev.data, dict) or is_terminal(ev):
                return
            if ev.event in ("progress", "message"):
                state.apply(ev.data)
            elif ev.event == "state" and ev.data.get("state"):
                with state.lock:
                    state.status = str(ev.data["state"])
                    state._bump("status")

        final = self.api.follow(plan_id, on_event, stop=stop, kind=kind)
        if stop.is_set():
            return
        result = None
        if final == "succeeded" and kind == "plans":  # a mission has no result files
            try:
                result = self.api.get_result(plan_id)
            except Exception as exc:  # noqa: BLE001 - the scene stays useful without it
                log.warning("viewer: no result for %s: %s", plan_id, exc)
        state.finish(final, result)
        if result is not None:
            self._load_missions(plan_id, state)
        msg = {"succeeded": "finished", "failed": "FAILED", "cancelled": "cancelled"}.get(final, final)
        summary = ""
        if result is not None:
            tc = result.get("t_complete")
            summary = (f": coverage {100 * float(result.get('coverage_fraction') or 0):.1f} %"
                       + (f", complete at t = {tc:.1f} s" if tc is not None else ""))
        self._status_md.content = f"Plan `{plan_id[:8]}` {msg}{summary}."
        try:
            self._refresh_plans()
        except Exception:  # noqa: BLE001
            pass

    def _load_missions(self, plan_id: str, state: PlanState) -> None:
        """Final missions: the dense flown paths (result files ``agent_<i>.npz``) and the
        waypoints / photo points of the local-frame JSON export; the event trails when
        neither is available."""
        import io

        paths: list[np.ndarray] = []
        for i in range(state.n_agents):
            try:
                with np.load(io.BytesIO(self.api.get_file(plan_id, f"agent_{i}.npz"))) as z:
                    paths.append(np.asarray(z["p"], dtype=np.float64))
            except Exception as exc:  # noqa: BLE001 - older servers have no files route
                log.info("viewer: no trajectory %d for %s: %s", i, plan_id, exc)
                paths = []
                break
        waypoints, photos = None, None
        try:
            _, content = self.api.export(plan_id, "json")
            wp_paths, photos = missions_from_export(_json_documents(content))
            if wp_paths:
                waypoints = np.concatenate(wp_paths)
                paths = paths or wp_paths
        except Exception as exc:  # noqa: BLE001 - export may be refused (409) or absent
            log.info("viewer: json export unavailable for %s: %s", plan_id, exc)
        if not paths:
            paths = [tr.astype(np.float64) + state.origin for tr in state.trails_until(float("inf"))]
        state.set_missions(paths, photos=photos, waypoints=waypoints)

    def _download(self, fmt: str, client) -> None:
        pid = self.state.plan_id
        if not pid or not self.state.finished:
            return
        home = tuple(float(v) for v in self._home.value)
        try:
            name, content = self.api.export(pid, fmt, home=home, firmware=self._firmware.value)
        except ApiError as exc:
            self._notify(f"Export .{fmt} failed", str(exc))
            return
        client.send_file_download(name, content, save_immediately=True)

    # ------------------------------------------------------------------ replay

    def _on_replay_slider(self) -> None:
        if self._replay.disabled:
            return
        self._replay_t = float(self._replay.value)
        self._live_btn.disabled = False

    def _toggle_play(self) -> None:
        self._playing = not self._playing
        self._play_btn.label = "Pause" if self._playing else "Play"
        if self._playing and (self._replay_t is None or self._replay_t >= self.state.t_end - 1e-6):
            self._replay_t = 0.0

    def _end_replay(self) -> None:
        self._end_replay_silent()
        self._sent.pop("replay_t", None)
        self._sent = {}
        self._live_btn.disabled = True

    def _end_replay_silent(self) -> None:
        self._replay_t = None
        self._playing = False
        if self.server is not None:
            self._play_btn.label = "Play"

    # ------------------------------------------------------------------ scene

    def _show_problem(self, prob: SceneProblem, *, reset_camera: bool) -> None:
        scene = self.server.scene
        lo, hi = prob.bounds
        origin = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        same = self._problem is not None and np.allclose(origin, self._origin) and \
            self._problem.kind == prob.kind and _same_geometry(self._problem, prob)
        self._origin = origin
        self._extent = float(max(np.linalg.norm(hi - lo), 1e-3))
        with self.server.atomic():
            if not same:
                if prob.kind == "mesh":
                    self._nodes["structure"] = scene.add_mesh_simple(
                        "/structure", (prob.vertices - origin).astype(np.float32), prob.faces,
                        color=_STRUCTURE_RGB, side="double", opacity=None, flat_shading=False)
                else:
                    self._nodes["structure"] = scene.add_point_cloud(
                        "/structure", (prob.points - origin).astype(np.float32),
                        np.array(_STRUCTURE_RGB, np.uint8), point_size=self._extent / 400,
                        precision="float32", point_shading="flat")
                size = float(np.ceil(max(hi[0] - lo[0], hi[1] - lo[1]) * 2.0))
                scene.add_grid("/ground", width=size, height=size, cell_size=_nice(size / 40),
                               section_size=_nice(size / 8), position=(0.0, 0.0, -1e-3))
                cloud_pos = np.array([0.0, 0.0, (hi[2] - lo[2]) * 1.25 + self._extent * 0.15])
                self._cloud_pos = cloud_pos.astype(np.float32)
                scene.add_icosphere("/cloud/node", radius=self._extent * 0.025, color=_CLOUD_RGB,
                                    position=tuple(cloud_pos), opacity=0.8)
                scene.add_label("/cloud/label", "cloud", position=tuple(cloud_pos), anchor="bottom-center")
            for key in ("landmarks", "uav_axes", "trails", "links", "missions", "photos", "waypoints", "starts"):
                node = self._nodes.pop(key, None)
                if node is not None:
                    node.remove()
            for key in [k for k in self._nodes if k.startswith(("frustum", "label"))]:
                self._nodes.pop(key).remove()
            if prob.starts is not None:
                self._nodes["starts"] = scene.add_point_cloud(
                    "/starts", (prob.starts - origin).astype(np.float32), np.array([40, 40, 40], np.uint8),
                    point_size=self._extent / 80, point_shape="diamond", precision="float32")
        self._problem = prob
        self._sent = {}
        if reset_camera or not self._camera_set:
            self._camera_set = True
            for client in self.server.get_clients().values():
                self._aim_camera(client)
            cam = self.server.initial_camera
            pos, look = self._camera_pose()
            cam.position, cam.look_at = pos, look
            cam.far = self._extent * 20
            cam.near = self._extent * 1e-3

    def _camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position and target: an oblique view of the whole structure, panned so
        that the structure sits left of centre, clear of the control panel on the right."""
        lo, hi = self._problem.bounds - self._origin
        centre = (lo + hi) / 2
        d = self._extent * 0.95
        offset = np.array([0.75 * d, -0.95 * d, 0.55 * d])
        right = np.cross(-offset, [0.0, 0.0, 1.0])
        right /= max(np.linalg.norm(right), 1e-9)
        look = centre + right * 0.22 * self._extent
        return look + offset, look

    def _aim_camera(self, client) -> None:
        pos, look = self._camera_pose()
        try:
            with client.atomic():
                client.camera.far = self._extent * 20
                client.camera.near = self._extent * 1e-3
                client.camera.position = pos
                client.camera.look_at = look
                client.camera.up_direction = (0.0, 0.0, 1.0)
        except Exception:  # noqa: BLE001 - a tab that just closed
            pass

    def _landmark_point_size(self, q: np.ndarray) -> float:
        from scipy.spatial import cKDTree

        sample = q[np.random.default_rng(0).choice(len(q), min(len(q), 2000), replace=False)]
        if len(q) < 2:
            return self._extent / 100
        d, _ = cKDTree(q).query(sample, k=2)
        return float(np.clip(np.median(d[:, 1]) * 0.4, self._extent / 800, self._extent / 30))

    def _render_loop(self) -> None:
        period = 1.0 / self.render_hz
        last_replay = next_tick = time.monotonic()
        # Ticks on a fixed clock: the time a render takes (or a late wake-up on a busy
        # machine) is not added to the period.
        while True:
            next_tick = max(next_tick + period, time.monotonic() - period)
            if self._stop.wait(max(0.0, next_tick - time.monotonic())):
                break
            try:
                now = time.monotonic()
                if self._playing and self._replay_t is not None:
                    t_end = self.state.t_end
                    self._replay_t = min(t_end, self._replay_t + (now - last_replay) * max(t_end / 20.0, 1.0))
                    self._replay.value = round(self._replay_t, 1)
                    if self._replay_t >= t_end:
                        self._toggle_play()
                last_replay = now
                if self.render_once():
                    self.frames_rendered += 1
            except Exception:  # noqa: BLE001 - never let drawing kill the viewer
                log.exception("viewer render failed")

    def render_once(self) -> bool:
        """Send what changed since the last call; True if anything was sent."""
        if self.server is None:
            return False
        st = self.state
        sent = self._sent
        changed = False
        now = time.monotonic()
        with self.server.atomic(), st.lock:
            v = st.versions
            replay_t = self._replay_t
            key_t = ("replay", replay_t) if replay_t is not None else ("live",)
            # --- landmarks
            if st.q is not None and sent.get("landmarks") != v["landmarks"]:
                node = self._nodes.pop("landmarks", None)
                if node is not None:
                    node.remove()
                colors = st.landmark_colors()
                self._nodes["landmarks"] = self.server.scene.add_point_cloud(
                    "/landmarks", st.q, colors, point_size=self._landmark_point_size(st.q),
                    precision="float32", point_shape="circle", point_shading="flat")
                sent["landmarks"] = v["landmarks"]
                sent["colors"] = colors
                changed = True
            if "landmarks" in self._nodes and sent.get("cov_key") != (v["coverage"], key_t):
                colors = st.landmark_colors() if replay_t is None else st.colors_at(replay_t)
                if colors is not None and not np.array_equal(colors, sent.get("colors")):
                    self._nodes["landmarks"].colors = colors
                    sent["colors"] = colors
                    changed = True
                sent["cov_key"] = (v["coverage"], key_t)
            # --- UAVs
            if st.n_agents and sent.get("agents_key") != (v["agents"], key_t):
                pose = (st.p, st.n) if replay_t is None else st.frame_at(replay_t)
                if pose is not None:
                    self._draw_uavs(*pose)
                    changed = True
                sent["agents_key"] = (v["agents"], key_t)
            # --- trails (at most 4 Hz: they are the largest growing arrays)
            if st.n_agents and sent.get("trails_key") != (v["trails"], key_t) and \
                    now - sent.get("trails_at", 0.0) > 0.25:
                trails = st.trail_arrays() if replay_t is None else st.trails_until(replay_t)
                segs, cols = polyline_segments(trails, agent_palette(st.n_agents))
                self._replace_segments("trails", "/trails", segs, cols, self._extent / 600)
                sent["trails_key"] = (v["trails"], key_t)
                sent["trails_at"] = now
                changed = True
            # --- cloud-access flash: a link from each UAV that just accessed to the cloud
            if st.n_agents:
                if replay_t is None:
                    active = np.flatnonzero(now - st.access_wall < 0.8)
                    pos = st.p
                else:
                    window = max(st.t_end / 100.0, 0.5)
                    active = np.array(sorted({a[1] for a in st.accesses_between(replay_t - window, replay_t)
                                              if 0 <= a[1] < st.n_agents}), dtype=int)
                    pose = st.frame_at(replay_t)
                    pos = None if pose is None else pose[0]
                key = tuple(active.tolist())
                if pos is not None and (sent.get("links") != key or (key and replay_t is not None)):
                    if len(active):
                        segs = np.stack([pos[active], np.broadcast_to(self._cloud_pos, (len(active), 3))], axis=1)
                        self._replace_segments("links", "/cloud/links", segs,
                                               np.broadcast_to(np.array(_CLOUD_RGB, np.uint8), segs.shape).copy(),
                                               self._extent / 250)
                    else:
                        node = self._nodes.pop("links", None)
                        if node is not None:
                            node.remove()
                    sent["links"] = key
                    changed = True
            # --- missions
            if st.missions is not None and sent.get("missions") != v["missions"]:
                self._draw_missions(st)
                sent["missions"] = v["missions"]
                changed = True
            # --- GUI (metrics 4 Hz, plots 2 Hz)
            if sent.get("status") != v["status"]:
                self._update_controls(st)
                sent["status"] = v["status"]
            if now - sent.get("metrics_at", 0.0) > 0.25 and sent.get("metrics_v") != (v["history"], v["status"]):
                html = self._metrics_html()
                if html != sent.get("metrics_html"):
                    self._metrics.content = html
                    sent["metrics_html"] = html
                self._progress.value = float(np.clip(100 * st.coverage_fraction, 0, 100))
                sent["metrics_v"] = (v["history"], v["status"])
                sent["metrics_at"] = now
            if now - sent.get("plots_at", 0.0) > 1.0 and sent.get("plots_v") != v["history"]:
                self._update_plots(st)
                sent["plots_v"] = v["history"]
                sent["plots_at"] = now
        return changed

    def _replace_segments(self, key: str, name: str, segs: np.ndarray, cols: np.ndarray, thickness: float) -> None:
        node = self._nodes.get(key)
        if len(segs) == 0:
            if node is not None:
                self._nodes.pop(key).remove()
            return
        if node is not None:
            node.points = segs
            node.colors = cols
        else:
            self._nodes[key] = self.server.scene.add_line_segments(name, segs, cols, thickness=thickness)

    def _draw_uavs(self, p: np.ndarray, n: np.ndarray) -> None:
        scene = self.server.scene
        count = len(p)
        wxyz = camera_wxyz(n).astype(np.float32)
        size = max(self._extent * 0.025, 0.15)
        axes = self._nodes.get("uav_axes")
        if axes is None or len(axes.batched_positions) != count:
            if axes is not None:
                axes.remove()
            self._nodes["uav_axes"] = scene.add_batched_axes(
                "/uavs/axes", wxyz, p, axes_length=size * 0.8, axes_radius=size * 0.06)
            pal = agent_palette(count)
            for i in range(count):
                self._nodes[f"frustum{i}"] = scene.add_camera_frustum(
                    f"/uavs/frustum{i}", fov=np.deg2rad(60), aspect=4 / 3, scale=size * 1.5,
                    color=tuple(int(c) for c in pal[i]), thickness=size * 0.05, variant="filled",
                    wxyz=wxyz[i], position=p[i])
                self._nodes[f"label{i}"] = scene.add_label(f"/uavs/label{i}", f"UAV {i}", position=p[i],
                                                           anchor="bottom-left", font_screen_scale=0.9)
            return
        axes.batched_positions = p
        axes.batched_wxyzs = wxyz
        for i in range(count):
            fr = self._nodes[f"frustum{i}"]
            fr.position, fr.wxyz = p[i], wxyz[i]
            self._nodes[f"label{i}"].position = p[i]

    def _draw_missions(self, st: PlanState) -> None:
        m = st.missions
        pal = agent_palette(max(st.n_agents, len(m["paths"]), 1))
        segs, cols = polyline_segments(m["paths"], (pal.astype(np.int32) * 0.6).astype(np.uint8))
        self._replace_segments("missions", "/missions/paths", segs, cols, self._extent / 500)
        for key, rgb, size in (("waypoints", (40, 40, 40), 300), ("photos", (0, 90, 220), 200)):
            node = self._nodes.pop(key, None)
            if node is not None:
                node.remove()
            if m.get(key) is not None:
                self._nodes[key] = self.server.scene.add_point_cloud(
                    f"/missions/{key}", m[key], np.array(rgb, np.uint8), point_size=self._extent / size,
                    point_shape="diamond", precision="float32")

    def _update_controls(self, st: PlanState) -> None:
        running = st.status in ("running", "loading", "queued")
        self._run_btn.disabled = running
        self._cancel_btn.disabled = not running
        self._progress.animated = running
        done = st.finished and st.n_agents > 0
        self._replay.disabled = not done
        self._play_btn.disabled = not done
        for b in self._export_btns:
            b.disabled = not (st.status == "succeeded")
        if done:
            t_end = max(st.t_end, 0.1)
            self._replay.max = float(np.ceil(t_end * 10) / 10)
            self._replay.step = _nice(t_end / 200)
            self._replay.value = self._replay.max

    def _update_plots(self, st: PlanState) -> None:
        """Thesis-style plots: total error (cloud estimate and truth), per-UAV coverage, and
        the cloud-access raster. Live from the events; from the result's history once the
        plan has finished (finer, and with the per-UAV coverage the events do not carry)."""
        with st.lock:
            s = st.series
            t = np.asarray(s["t"], dtype=np.float64)
            e_cloud = np.asarray(s["E_cloud"], dtype=np.float64)
            e_true = np.asarray(s["E_true"], dtype=np.float64)
            coverage = np.asarray(s["coverage"], dtype=np.float64)
            accesses = list(st.accesses)
            n = st.n_agents
            hist = (st.result or {}).get("history") or {}
            per_agent = [list(g) for g in st.gamma_per_agent]
        pal = [tuple(int(c) for c in rgb) for rgb in agent_palette(max(n, 1))]
        if hist.get("t") and (hist.get("E_cloud") or hist.get("E_true")):
            t_h = np.asarray(hist["t"], dtype=np.float64)
            ys = [np.asarray(hist[k], dtype=np.float64) for k in ("E_cloud", "E_true") if hist.get(k)]
            names = [k.replace("_", " ") for k in ("E_cloud", "E_true") if hist.get(k)]
            self._plot_error.figure = series_figure("Total error", t_h, ys, names,
                                                    [(31, 119, 180), (120, 120, 120)], dashed={1})
        elif len(t) >= 2:
            if np.all(np.isnan(e_cloud)):  # planners without a cloud error: uncovered share instead
                self._plot_error.figure = series_figure("Landmarks not done (share)", t, [1.0 - coverage],
                                                        ["not done"], [(31, 119, 180)])
            else:
                self._plot_error.figure = series_figure("Cloud-estimated total error", t, [e_cloud, e_true],
                                                        ["E cloud", "E true"], [(31, 119, 180), (120, 120, 120)],
                                                        dashed={1})
        if n:
            title, t_g, ys = per_uav_series(t, per_agent, accesses, n, hist)
            self._plot_gamma.figure = series_figure(title, t_g, ys, [f"UAV {i}" for i in range(len(ys))], pal,
                                                    step=title.startswith("Cloud accesses"))
        self._plot_raster.figure = self._raster_figure(accesses, n)


# ----------------------------------------------------------------------------- helpers


def series_figure(title: str, t: np.ndarray, ys: list[np.ndarray], names: list[str], colors: list[tuple],
                  *, dashed: frozenset | set = frozenset(), step: bool = False, max_points: int = 400):
    """A small plotly line chart of ``ys[k]: (T,)`` over ``t: (T,)`` (thinned to
    ``max_points`` samples; NaN samples are gaps)."""
    import plotly.graph_objects as go

    t = np.asarray(t, dtype=np.float64)
    keep = np.unique(np.linspace(0, len(t) - 1, min(len(t), max_points)).astype(int)) if len(t) else np.zeros(0, int)
    fig = go.Figure()
    for k, (y, name) in enumerate(zip(ys, names)):
        y = np.asarray(y, dtype=np.float64)
        if len(y) != len(t):
            continue
        fig.add_trace(go.Scatter(
            x=np.round(t[keep], 3).tolist(), y=[None if not np.isfinite(v) else round(float(v), 4) for v in y[keep]],
            mode="lines", name=name, line=dict(color=f"rgb{tuple(colors[k % len(colors)])}", width=2,
                                               dash="dash" if k in dashed else None,
                                               shape="hv" if step else "linear")))
    fig.update_layout(margin=dict(l=45, r=10, t=30, b=35), plot_bgcolor="white",
                      title=dict(text=title, font=dict(size=13), x=0.5), xaxis_title="t (s)",
                      legend=dict(orientation="h", y=-0.3, font=dict(size=10)), showlegend=len(ys) > 1)
    fig.update_xaxes(gridcolor="#ddd")
    fig.update_yaxes(gridcolor="#ddd", rangemode="tozero")
    return fig


def per_uav_series(t: np.ndarray, gamma_per_agent: list[list[float]], accesses: list, n: int,
                   history: dict) -> tuple[str, np.ndarray, list[np.ndarray]]:
    """What the per-UAV plot shows: the result history's per-agent coverage
    (``coverage_per_agent`` or ``gamma_per_agent``, (T, N)) once known; live, the events'
    per-agent Γ_i when they carry it, else each UAV's cumulative cloud accesses."""
    for key, title in (("gamma_per_agent", "Per-UAV coverage Γ_i"),
                       ("coverage_per_agent", "Per-UAV cumulated coverage")):
        values = history.get(key)
        if history.get("t") and values:
            arr = np.asarray(values, dtype=np.float64)
            th = np.asarray(history["t"], dtype=np.float64)
            if arr.ndim == 2 and len(arr) == len(th):
                return title, th, [arr[:, i] for i in range(arr.shape[1])]
    if gamma_per_agent and all(len(g) == len(t) and len(g) for g in gamma_per_agent):
        return "Per-UAV coverage Γ_i", t, [np.asarray(g, dtype=np.float64) for g in gamma_per_agent]
    acc = np.array([(a[0], a[1]) for a in accesses], dtype=np.float64).reshape(-1, 2)
    ys = [np.searchsorted(np.sort(acc[acc[:, 1] == i, 0]), t, side="right").astype(np.float64) for i in range(n)]
    return "Cloud accesses per UAV (cumulative)", t, ys


def missions_from_export(doc: Any) -> tuple[list[np.ndarray], np.ndarray | None]:
    """Per-UAV local-frame paths and photo points from the plain JSON export, read
    tolerantly: any list of items with x/y/z (or a 3-list ``position``/``local``) under a
    per-UAV entry is a path; items whose action/type mentions a photo are photo points."""
    paths: list[np.ndarray] = []
    photos: list[np.ndarray] = []

    def xyz(item) -> np.ndarray | None:
        if isinstance(item, dict):
            if all(k in item for k in ("x", "y", "z")):
                return np.array([item["x"], item["y"], item["z"]], dtype=float)
            for key in ("position", "local", "p", "xyz", "enu"):
                v = item.get(key)
                if isinstance(v, (list, tuple)) and len(v) == 3:
                    return np.asarray(v, dtype=float)
        elif isinstance(item, (list, tuple)) and len(item) == 3 and all(isinstance(v, (int, float)) for v in item):
            return np.asarray(item, dtype=float)
        return None

    def is_photo(item) -> bool:
        if not isinstance(item, dict):
            return False
        text = " ".join(str(item.get(k, "")) for k in ("action", "type", "kind", "actions")).lower()
        return "photo" in text or bool(item.get("photo"))

    def walk(node) -> None:
        if isinstance(node, dict):
            for value in node.values():
                walk(value)
        elif isinstance(node, list) and node:
            pts = [xyz(it) for it in node]
            if len(node) >= 2 and all(p is not None for p in pts):
                paths.append(np.stack(pts))
                photos.extend(p for p, it in zip(pts, node) if is_photo(it))
            else:
                for value in node:
                    walk(value)

    walk(doc)
    return paths, (np.stack(photos) if photos else None)


def _json_documents(content: bytes) -> list:
    """One JSON document, or every ``.json`` member of a zip (one file per UAV)."""
    import io
    import zipfile

    if content[:2] == b"PK":
        with zipfile.ZipFile(io.BytesIO(content)) as zf:
            return [json.loads(zf.read(n)) for n in sorted(zf.namelist()) if n.lower().endswith(".json")]
    return [json.loads(content)]


def changed_values(inputs: dict[str, tuple[Any, ConfigField]], section: str) -> dict:
    """``{name: value}`` of the GUI inputs that differ from their field's default (optional
    fields: the non-empty ones, parsed). Raises :class:`ApiError` (422) naming the field for
    text that is not a number."""
    out = {}
    for name, (handle, f) in inputs.items():
        value = handle.value
        if f.optional:
            text = str(value).strip()
            if not text:
                continue
            try:
                value = f.kind(float(text)) if f.kind is int else float(text)
            except ValueError:
                raise ApiError(422, f"{section}.{name}: expected a number or nothing, got {text!r}") from None
        elif value == f.default:
            continue
        out[name] = value
    return out


def _perception_models():
    from planner.perception import MODELS

    return MODELS


def _parse_starts(text: str) -> list[list[float]] | None:
    text = (text or "").strip()
    if not text:
        return None
    out = []
    for i, chunk in enumerate(c for c in text.split(";") if c.strip()):
        parts = chunk.replace(" ", ",").split(",")
        vals = [p for p in parts if p]
        try:
            xyz = [float(v) for v in vals]
        except ValueError:
            raise ApiError(422, f"starts[{i}]: expected x,y,z numbers, got {chunk.strip()!r}") from None
        if len(xyz) != 3:
            raise ApiError(422, f"starts[{i}]: expected 3 numbers x,y,z, got {len(xyz)}")
        out.append(xyz)
    return out


def _nice(x: float) -> float:
    """The smallest 1-2-5 number >= ``|x|`` (0.1 for zero or non-finite input)."""
    x = abs(float(x))
    if x <= 0 or not np.isfinite(x):
        return 0.1
    e = 10 ** np.floor(np.log10(x))
    return float(next(m * e for m in (1, 2, 5, 10) if x <= m * e * (1 + 1e-9)))


def _nice_step(x: float) -> float:
    """A 1-2-5 step about a tenth of ``x`` (number inputs, slider steps)."""
    return _nice(x / 10) if x else 0.1


def _same_geometry(a: SceneProblem, b: SceneProblem) -> bool:
    xa = a.vertices if a.kind == "mesh" else a.points
    xb = b.vertices if b.kind == "mesh" else b.points
    return xa is xb or (xa.shape == xb.shape and np.array_equal(xa[:: max(1, len(xa) // 64)],
                                                                xb[:: max(1, len(xb) // 64)]))


def start_viewer(*, settings=None, store=None, api_url: str | None = None, host: str | None = None,
                 port: int | None = None, token: str | None = None, structure_dirs: list[Path] | tuple = (),
                 **kwargs) -> InspectionViewer:
    """Start the viewer; the app's lifespan calls ``start_viewer(settings=..., store=...)``
    and ``.stop()`` on shutdown. The viewer reaches the API at ``settings.host:port`` over
    loopback; explicit arguments override the settings."""
    if settings is not None:
        api_host = settings.host if settings.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
        api_url = api_url or f"http://{api_host}:{settings.port}"
        host = host or settings.host
        port = settings.viewer_port if port is None else port
        token = token or settings.api_token
        structure_dirs = tuple(structure_dirs) + (Path(settings.structures_dir),)
    if api_url is None:
        raise ValueError("start_viewer: api_url (or settings) is required")
    return InspectionViewer(api_url, host=host or "127.0.0.1", port=8080 if port is None else port, token=token,
                            structure_dirs=structure_dirs, store=store, **kwargs).start()
