"""The panel of one browser session: the tabs and their controls, built from the API's
parameter schema (:mod:`app.viewer.panel`), and the scenario they describe (also saved to /
loaded from a scenario JSON file).

:class:`PanelLayout` is the GUI half of :class:`app.viewer.session.Session`; the actions
the controls trigger (run, follow, compare, export) are the session's.
"""

from __future__ import annotations

import json

import numpy as np

from app.viewer.missions import ROW_BOX_LABEL, exports_html, review_html
from app.viewer.panel import PRESETS, SectionForm, form_fields, parse_starts
from app.viewer.plots import PlotHandles
from app.viewer.state import agent_palette
from app.viewer.stream import ApiError

__all__ = ["PanelLayout", "EXPORT_FORMATS"]

EXPORT_FORMATS = ("plan", "waypoints", "kmz", "litchi", "csv", "json")
"""Mission formats offered as download buttons (``GET /api/plans/{id}/export/{fmt}``)."""

_LEGEND_HTML = (
    "<div style='font-size:0.8em;color:#444'>Landmarks: "
    "<span style='color:rgb(215,38,38)'>&#9679;</span> not seen "
    "<span style='color:rgb(245,200,30)'>&#9679;</span> partly "
    "<span style='color:rgb(30,170,70)'>&#9679;</span> done "
    "(coverage planner: owner colour) &middot; "
    "<span style='color:rgb(90,170,255)'>&#9473;</span> cloud access &middot; "
    "&#9670; start / waypoint</div>"
)


class PanelLayout:
    """GUI construction and the form's scenario (mixed into the session)."""

    def _build_gui(self) -> None:
        gui = self.gui
        self.progress = gui.add_progress_bar(0.0, animated=False, color="green")
        self.metrics = gui.add_html(self._metrics_html())
        gui.add_html(_LEGEND_HTML)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Plan", icon="rocket"):
            self._build_plan_tab(gui)
        with tabs.add_tab("Scene", icon="eye"):
            self._build_scene_tab(gui)
        with tabs.add_tab("Plots", icon="chart-line"):
            self.plots = PlotHandles.add(gui)
        with tabs.add_tab("Replay", icon="history"):
            self._build_replay_tab(gui)
        with tabs.add_tab("Missions", icon="route"):
            self.missions_md = gui.add_html(review_html([]))
            self.fly_row = gui.add_number(
                ROW_BOX_LABEL,
                0,
                step=1,
                hint="Click a row of the table above (or type its #): the camera flies to that waypoint",
            )
            self.fly_row.on_update(lambda _: self._fly_to_row())
            self.fly_dd = gui.add_dropdown("Sortie", ("(none)",), hint="UAV and sortie to fly the camera along")
            self.fly_k = gui.add_slider(
                "Waypoint", 0, 1, 1, 0, hint="Index in the table above: the camera flies to that waypoint"
            )
            self.fly_k.on_update(lambda _: self._fly_to_waypoint())
            self.fly_dd.on_update(lambda _: self._on_fly_sortie())
            gui.add_markdown("**Exports** (kept until checked again):")
            self.exports_md = gui.add_html(exports_html([]))
            recheck = gui.add_button(
                "Check exports again",
                icon="checklist",
                hint="With the Export tab's home and firmware and the mission export settings",
            )
            recheck.on_click(lambda e: self.viewer.spawn(self, self.check_exports, name="exports"))
        self.compare_tab = tabs.add_tab("Compare", icon="scale")
        with self.compare_tab:
            self.compare_btn = gui.add_button(
                "Compare planners",
                icon="scale",
                hint="Run the orbit baseline and the thesis planners on the scenario "
                "set up in the Plan tab; all scored with the same camera",
            )
            self.compare_btn.on_click(lambda e: self.viewer.spawn(self, self.compare_from_gui, name="compare"))
            self.compare_md = gui.add_html("<i>No comparison yet.</i>")
            self.compare_images: list = []
        with tabs.add_tab("Export", icon="download"):
            self.home = gui.add_vector3(
                "Home lat, lon, alt",
                (59.3470, 18.0730, 20.0),
                step=1e-4,
                hint="Geographic position of the local origin (deg, deg, m AMSL); choose it on the map page",
            )
            self.firmware = gui.add_dropdown("Firmware", ("px4", "ardupilot"))
            self.map_md = gui.add_markdown("")
            self.export_btns = []
            for fmt in EXPORT_FORMATS:
                b = gui.add_button(f"Download .{fmt}", icon="download", disabled=True)
                b.on_click(lambda e, fmt=fmt: self.viewer.spawn(self, self.download, fmt, name="export"))
                self.export_btns.append(b)
        self._update_map_link()

    def _build_plan_tab(self, gui) -> None:
        self.preset_dd = gui.add_dropdown(
            "Drone + camera preset",
            ("(none)", *PRESETS),
            initial_value="(none)",
            hint="Fills the camera model and the vehicle limits of a drone class",
        )
        self.preset_dd.on_update(lambda _: self._apply_preset())
        self.structure_dd = gui.add_dropdown("Structure", ("(loading)",), hint="Demo structures and uploaded ones")
        self.structure_dd.on_update(lambda _: self.preview_wanted.set())
        self.upload = gui.add_upload_button(
            "Upload structure", icon="upload", hint="Mesh (STL, OBJ, PLY, OFF, GLB) or point cloud (PLY, PCD, XYZ, PTS)"
        )
        self.upload.on_upload(lambda e: self.viewer.spawn(self, self.do_upload, self.upload.value, name="upload"))
        with gui.add_folder("Structure placement", expand_by_default=False):
            self.forms["structure"] = SectionForm(gui, "structure", form_fields(self.section("structure")))
            for handle in self.forms["structure"].inputs.values():
                handle.on_update(lambda _: self.preview_wanted.set())
            self.structure_warn = gui.add_markdown("")
        planners = tuple(self.schema.get("planners") or ("inspection",))
        self.planner_dd = gui.add_dropdown(
            "Planner",
            planners,
            initial_value="inspection" if "inspection" in planners else planners[0],
            hint="inspection: cloud-supported effective coverage (ch. 7); "
            "coverage: event-triggered anisotropic coverage (ch. 6)",
        )
        agents = {f.name: f for f in form_fields(self.section("agents"))}
        count = agents.get("count")
        self.n_agents = gui.add_number(
            count.text if count else "UAVs",
            3,
            min=1,
            max=count.maximum if count else 64,
            step=1,
            hint=count.hint if count else None,
        )
        self.starts_txt = gui.add_text(
            "start positions (m)",
            "",
            hint="Optional explicit start positions "
            "x,y,z; x,y,z ... (ENU, m); empty = automatic ring around the structure",
        )
        lm = {f.name: f for f in form_fields(self.section("landmarks"))}
        lm_count = lm.get("count")
        self.n_landmarks = gui.add_number(
            lm_count.text if lm_count else "landmarks",
            2000,
            min=10,
            max=lm_count.maximum if lm_count else 500_000,
            step=10,
            hint=lm_count.hint if lm_count else None,
        )
        for handle in (self.n_agents, self.starts_txt, self.n_landmarks):
            handle.on_update(lambda _: self.preview_wanted.set())
        self.params_folder = gui.add_folder("Planner parameters", expand_by_default=False)
        self.planner_dd.on_update(lambda _: self._rebuild_params())
        with gui.add_folder("Camera (perception model)", expand_by_default=False) as self.perception_folder:
            models = [
                n[len("perception[") : -1] for n in self.schema.get("sections", {}) if n.startswith("perception[")
            ]
            self.perception_dd = gui.add_dropdown(
                "Model",
                ("(planner default)", *models),
                initial_value="(planner default)",
                hint="ellipsoid: thesis ch. 7 (focal distance r, range R); camera: "
                "FOV, standoff / GSD and occlusion; footprint6: thesis ch. 6",
            )
            self.perception_dd.on_update(lambda _: self._rebuild_perception())
        self.perception_group = None
        with gui.add_folder("Vehicle limits", expand_by_default=False):
            self.forms["vehicle"] = SectionForm(gui, "vehicle", form_fields(self.section("vehicle")))
        with gui.add_folder("Mission export settings", expand_by_default=False):
            gui.add_markdown("Applied when the missions are exported (not part of the plan).")
            self.forms["mission"] = SectionForm(gui, "mission", form_fields(self.section("mission")))
        self.run_btn = gui.add_button("Run plan", icon="player-play", color="green")
        self.run_btn.on_click(lambda e: self.viewer.spawn(self, self.run_from_gui, name="run"))
        self.cancel_btn = gui.add_button("Cancel", icon="player-stop", color="red", disabled=True)
        self.cancel_btn.on_click(lambda e: self.viewer.spawn(self, self.cancel, name="cancel"))
        self.auto_follow = gui.add_checkbox(
            "Show plans from other clients",
            False,
            hint="When no plan is running here, switch to each new plan submitted "
            "through the REST API or another browser",
        )
        with gui.add_folder("Scenario file", expand_by_default=False):
            save = gui.add_button("Download scenario JSON", icon="file-download")
            save.on_click(lambda e: self.viewer.spawn(self, self.save_scenario, name="save"))
            self.load_btn = gui.add_upload_button(
                "Load scenario JSON", icon="file-upload", mime_type="application/json"
            )
            self.load_btn.on_upload(
                lambda e: self.viewer.spawn(self, self.load_scenario, self.load_btn.value, name="load")
            )
        self._rebuild_params()

    def _build_scene_tab(self, gui) -> None:
        t = self.view.toggles
        boxes = {
            name: gui.add_checkbox(label, getattr(t, name))
            for name, label in (
                ("landmarks", "Landmarks"),
                ("trails", "Trails"),
                ("frustums", "Camera frustums"),
                ("waypoints", "Waypoints and photo points"),
            )
        }
        size = gui.add_slider(
            "Landmark size (x auto)",
            0.25,
            4.0,
            0.25,
            1.0,
            hint="Relative to the automatic size (from the landmarks' spacing)",
        )
        for name, box in boxes.items():
            box.on_update(lambda _, name=name, box=box: self._toggle(name, box.value))
        size.on_update(lambda _: self._toggle("landmark_scale", float(size.value)))
        frame = gui.add_button("Frame the structure", icon="focus-2")
        frame.on_click(lambda _: self.view.frame())

    def _toggle(self, name: str, value) -> None:
        setattr(self.view.toggles, name, value)
        with self.lock:
            self.view.apply_toggles()

    def _build_replay_tab(self, gui) -> None:
        self.plans_dd = gui.add_dropdown("Plan", ("(none)",), hint="Recent plans on this server")
        refresh = gui.add_button("Refresh list", icon="refresh")
        refresh.on_click(lambda e: self.viewer.spawn(self, self.refresh_plans, name="plans"))
        open_btn = gui.add_button("Open plan", icon="folder-open")
        open_btn.on_click(lambda e: self.viewer.spawn(self, self.open_selected, name="open"))
        self.mission_txt = gui.add_text(
            "Mission id",
            "",
            hint="A distributed inspection (inspection-planner agent/observe on a Redis repository) to watch live",
        )
        mission_btn = gui.add_button("Follow mission", icon="broadcast")
        mission_btn.on_click(lambda e: self.viewer.spawn(self, self.follow_mission_from_gui, name="mission"))
        self.replay_md = gui.add_markdown("_No plan shown._")
        self.replay = gui.add_slider(
            "Time (s)", 0.0, 1.0, 0.1, 0.0, disabled=True, hint="Simulated time; drag to replay a finished plan"
        )
        self.replay.on_update(lambda _: self._on_replay_slider())
        self.play_btn = gui.add_button("Play", icon="player-play", disabled=True)
        self.play_btn.on_click(lambda e: self.toggle_play())
        self.live_btn = gui.add_button("Show final state", icon="player-skip-forward", disabled=True)
        self.live_btn.on_click(lambda e: self.end_replay())

    def _rebuild_params(self) -> None:
        """The planner's own section, always in the same place (its folder stays put)."""
        old = self.forms.pop("planner", None)
        if old is not None:
            old.remove()
        name = self.planner_dd.value
        self.params_folder.label = f"{name} parameters"
        with self.params_folder:
            self.forms["planner"] = SectionForm(self.gui, name, form_fields(self.section(name)))

    def _rebuild_perception(self) -> None:
        if self.perception_group is not None:
            self.forms.pop("perception", None)
            self.perception_group.remove()
            self.perception_group = None
        name = self.perception_dd.value
        section = self.section(f"perception[{name}]")
        if not section:
            return
        with self.perception_folder:
            self.perception_group = self.gui.add_folder(f"{name} parameters", expand_by_default=True)
        with self.perception_group:
            self.forms["perception"] = SectionForm(self.gui, "perception", form_fields(section))

    def _apply_preset(self) -> None:
        preset = PRESETS.get(self.preset_dd.value)
        if preset is None:
            return
        if self.perception_dd.value != "camera":
            self.perception_dd.value = "camera"
            self._rebuild_perception()
        for name, value in preset.camera.items():
            self.forms["perception"].set(name, value)
        for name, value in preset.vehicle.items():
            self.forms["vehicle"].set(name, value)
        for name, value in preset.mission.items():
            self.forms["mission"].set(name, value)
        self.status_md.content = f"Preset **{preset.name}**: {preset.note}."

    def _update_map_link(self) -> None:
        lat, lon, alt = (float(v) for v in self.home.value)
        pid = self.state.plan_id if self.state.finished and self.state.plan_id else ""
        url = f"{self.viewer.public_api_url}/map?lat={lat:.6f}&lon={lon:.6f}&alt={alt:g}" + (
            f"&plan={pid}" if pid else ""
        )
        self.map_md.content = f"[Open the map]({url}) to place home and see the missions over it."

    def _metrics_html(self) -> str:
        st = self.state
        with st.lock:
            n = st.n_agents
            counts = st.access_counts() if n else np.zeros(0, int)
            pal = agent_palette(max(n, 1))
            rows = "".join(
                f"<tr><td><span style='color:rgb{tuple(int(c) for c in pal[i])}'>&#9632;</span> UAV {i}</td>"
                f"<td>{st.modes[i] if i < len(st.modes) else ''}</td><td style='text-align:right'>{counts[i]}</td>"
                f"<td style='text-align:right'>{st.path_length[i]:.0f}</td></tr>"
                for i in range(n)
            )
            plan = f"<b>plan</b> {st.plan_id[:8]} &nbsp; " if st.plan_id else ""
            head = (
                f"<div style='font-size:0.95em'>{plan}<b>Coverage</b> {100 * st.coverage_fraction:.1f}% &nbsp; "
                f"<b>t</b> {st.t:.1f} s &nbsp; <b>status</b> {st.status}</div>"
            )
        if not n:
            return head
        return head + (
            "<table style='width:96%;font-size:0.8em;table-layout:fixed'><tr><th align=left>UAV</th>"
            "<th align=left>mode</th><th align=right>cloud accesses</th><th align=right>path (m)</th></tr>"
            + rows
            + "</table>"
        )

    def scenario_from_gui(self) -> dict:
        """The scenario JSON the GUI describes (only parameters changed from defaults)."""
        sid = self.structure_id()
        if sid is None:
            raise ApiError(400, "choose a structure first")
        planner = self.planner_dd.value
        scenario: dict = {
            "planner": planner,
            "structure": {"id": sid, **self.forms["structure"].values()},
            "landmarks": {"count": int(self.n_landmarks.value)},
        }
        starts = parse_starts(self.starts_txt.value)
        scenario["agents"] = {"starts": starts} if starts else {"count": int(self.n_agents.value)}
        if "perception" in self.forms:
            scenario["perception"] = {"model": self.perception_dd.value, **self.forms["perception"].values()}
        for key, form in (("vehicle", self.forms["vehicle"]), (planner, self.forms["planner"])):
            values = form.values()
            if values:
                scenario[key] = values
        return scenario

    def save_scenario(self) -> None:
        text = json.dumps(self.scenario_from_gui(), indent=2) + "\n"
        self.client.send_file_download("scenario.json", text.encode("utf-8"), save_immediately=True)

    def load_scenario(self, uploaded) -> None:
        """Fill the form from a scenario JSON file (the structure by id)."""
        try:
            sc = json.loads(uploaded.content)
            if not isinstance(sc, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            self.notify("Not a scenario", f"{uploaded.name}: {exc}")
            return
        sid = (sc.get("structure") or {}).get("id")
        label = next((lbl for lbl, s in self.structures.items() if str(s.get("id")) == sid), None)
        if label is None:
            self.notify("Scenario loaded without its structure", f"structure.id {sid!r} is not on this server")
        else:
            self.structure_dd.value = label
        self.forms["structure"].load(sc.get("structure") or {})
        planner = sc.get("planner", self.planner_dd.value)
        if planner in self.planner_dd.options:
            self.planner_dd.value = planner
            self._rebuild_params()
        agents = sc.get("agents") or {}
        if agents.get("count"):
            self.n_agents.value = int(agents["count"])
        self.starts_txt.value = "; ".join(",".join(f"{v:g}" for v in s) for s in agents.get("starts") or [])
        if (sc.get("landmarks") or {}).get("count"):
            self.n_landmarks.value = int(sc["landmarks"]["count"])
        perception = dict(sc.get("perception") or {})
        model = perception.pop("model", None)
        if model and model in self.perception_dd.options:
            self.perception_dd.value = model
            self._rebuild_perception()
            self.forms["perception"].load(perception)
        for key, form in (("vehicle", self.forms["vehicle"]), ("planner", self.forms["planner"])):
            form.load(sc.get(planner if key == "planner" else key) or {})
        self.status_md.content = f"Loaded **{uploaded.name}**."
        self.preview_wanted.set()
