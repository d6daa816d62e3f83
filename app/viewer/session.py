"""One browser's session: its own form, structure choice, plan being followed, replay,
mission review and scene overlays (viser's per-client GUI and scene API).

A :class:`Session` talks to the API with its own :class:`~app.viewer.stream.ApiClient`
carrying the token this browser's user entered (never the server's). Work that waits on
the API runs in the viewer's task threads; a failure is shown in this browser's panel and
never leaves its controls disabled. The session follows plan jobs only (a comparison is
shown in the Compare tab).

It is one module because every control of the panel acts on the same per-browser state;
splitting it would pass that state through every call.
"""

from __future__ import annotations

import hashlib
import html
import io
import logging
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import PurePosixPath

import httpx
import numpy as np

from app.viewer.missions import (
    ExportCheck,
    exports_html,
    json_documents,
    mission_review,
    missions_from_export,
    review_html,
    row_at,
)
from app.viewer.layout import EXPORT_FORMATS, PanelLayout
from app.viewer.panel import SectionForm, nice
from app.viewer.plots import report_html, update_plots
from app.viewer.scene import SceneProblem, SceneView
from app.viewer.state import PlanState
from app.viewer.stream import ApiClient, ApiError, SseEvent
from app.wire import FINAL_STATES, EventKind, JobState, WireError, parse_event

__all__ = ["Session", "EXPORT_FORMATS", "COMPARE_JOB"]

log = logging.getLogger("inspection_planner.viewer")

COMPARE_JOB = "compare"
"""The ``planner`` of a comparison job in the plan list (never followed as a plan)."""
RUNNING = frozenset({JobState.queued.value, JobState.running.value, "loading"})


class Session(PanelLayout):
    """The GUI and scene of one connected browser (its panel: :class:`~app.viewer.layout.PanelLayout`)."""

    def __init__(self, viewer, client):
        """``viewer``: the :class:`app.viewer.app.InspectionViewer` (not imported: it imports this)."""
        self.viewer = viewer
        self.client = client
        self.api = ApiClient(viewer.api_url)
        self.view = SceneView(client)
        self.state = PlanState()
        self.schema: dict = {}
        self.structures: dict[str, dict] = {}
        self.plans: dict[str, str] = {}
        self.seen_plans: set[str] = set()
        self.scenarios: dict[str, dict] = {}
        self.replay_t: float | None = None
        self.playing = False
        self.reviews: list = []
        self.json_export: bytes | None = None
        """The plan's local JSON export of the last export check (the mission table's source)."""
        self.generation = 0
        """Bumped whenever a plan is opened; a preview that started before it is dropped."""
        self.follow_stop = threading.Event()
        self.preview_wanted = threading.Event()
        self.preview_number = 0
        """Bumped for each preview started; only the latest may draw or write the status
        (an older one finishing later would show the form's previous values)."""
        self.submitting = False
        self.lock = threading.RLock()
        self.closed = False
        self.ready = False
        """The panel is built (render ticks wait for it)."""
        self.frames = 0
        self.forms: dict[str, SectionForm] = {}
        self.gui = client.gui
        self.status_md = self.gui.add_markdown("Connecting to the planner API ...")

    # ------------------------------------------------------------------ set-up

    def start(self) -> None:
        """Read the schema and lists from the API and build the panel (in a task thread)."""
        if self.viewer.token_required:
            self._build_token_box()
            return
        self._load()

    def _build_token_box(self) -> None:
        self.status_md.content = "This server needs its **API token**: enter it to use the viewer."
        self.token_txt = self.gui.add_text("API token", "", hint="The INSPECTION_PLANNER_API_TOKEN of this server")
        btn = self.gui.add_button("Use token", icon="key")

        def use(_):
            self.api.set_token(self.token_txt.value.strip())
            self.viewer.spawn(self, self._load, name="token")

        btn.on_click(use)
        self._token_btn = btn

    def _load(self) -> None:
        self.schema = self.api.get_schema()
        if getattr(self, "_token_btn", None) is not None:
            self._token_btn.remove()
            self.token_txt.remove()
            self._token_btn = None
        self._build_gui()
        self.refresh_structures()
        self.refresh_plans()
        self.seen_plans = set(self.plans.values())
        self.status_md.content = "Choose a structure and a planner, then **Run plan**."
        self.ready = True  # after the lists: a ready form has a structure chosen
        self.preview_wanted.set()

    def close(self) -> None:
        self.closed = True
        self.follow_stop.set()
        self.api.close()

    def section(self, name: str) -> dict:
        return self.schema.get("sections", {}).get(name, {})

    def notify(self, title: str, body: str) -> None:
        """Tell this browser (status line and a notification)."""
        self.status_md.content = f"**{title}:** {body}"
        try:
            self.client.add_notification(title, body, auto_close_seconds=6.0)
        except Exception:  # noqa: BLE001 - a closing tab
            pass

    # ------------------------------------------------------------------ lists

    def refresh_structures(self) -> None:
        self.structures = {}
        for s in self.api.list_structures():
            sid = str(s.get("id"))
            label = (
                f"{sid} (demo)" if s.get("builtin") else f"{s.get('filename') or s.get('name') or 'upload'} ({sid[:8]})"
            )
            self.structures[label] = s
        options = tuple(self.structures) or ("(none)",)
        current = self.structure_dd.value
        self.structure_dd.options = options
        if current in options:
            self.structure_dd.value = current
        else:
            self.structure_dd.value = next((o for o in options if o.startswith("thesis_sinusoid")), options[0])

    def refresh_plans(self, items: list[dict] | None = None) -> None:
        items = self.api.list_plans() if items is None else items
        self.plans = {}
        for p in items[:50]:
            if p.get("planner") == COMPARE_JOB:
                continue  # comparisons are shown in the Compare tab, never followed
            pid = str(p.get("id"))
            self.plans[f"{pid[:8]} {p.get('planner', '')} on {p.get('structure_id', '?')} [{p.get('state', '')}]"] = pid
        if hasattr(self, "plans_dd"):
            self.plans_dd.options = tuple(self.plans) or ("(none)",)

    def watch_plans(self) -> None:
        """Called periodically: follow the newest plan another client submitted, when this
        browser asked for that and is idle."""
        if not self.ready:
            return
        items = self.api.list_plans(limit=5)
        for info in items:
            pid = str(info.get("id"))
            if pid in self.seen_plans or info.get("planner") == COMPARE_JOB:
                continue
            self.seen_plans.add(pid)
            if (
                self.auto_follow.value
                and not self.busy()
                and info.get("state") in (JobState.queued.value, JobState.running.value, JobState.succeeded.value)
            ):
                self.notify("New plan", f"showing plan {pid[:8]} submitted by another client")
                self.follow(pid)
                break

    def structure_id(self) -> str | None:
        s = self.structures.get(self.structure_dd.value)
        return None if s is None else str(s.get("id"))

    def do_upload(self, uploaded) -> None:
        if not uploaded or not uploaded.content:
            return
        digest = hashlib.sha256(uploaded.content).hexdigest()
        for label, s in self.structures.items():
            if s.get("sha256") == digest:  # the same bytes are already on the server: reuse them
                self.structure_dd.value = label
                self.notify("Already uploaded", f"{uploaded.name} is the same file as `{s.get('id')}`; using it")
                return
        self.status_md.content = f"Uploading {uploaded.name} ..."
        try:
            body = self.api.upload_structure(uploaded.name, uploaded.content)
        except ApiError as exc:
            self.notify("Upload refused", str(exc))
            return
        self.refresh_structures()
        sid = str(body.get("id"))
        for label, s in self.structures.items():
            if str(s.get("id")) == sid:
                self.structure_dd.value = label
        self.status_md.content = f"Uploaded **{uploaded.name}** as `{sid}`."

    # ------------------------------------------------------------------ preview

    def busy(self) -> bool:
        """A plan is being submitted or is shown while it runs: the scene is its."""
        return self.submitting or self.state.status in RUNNING

    def problem(self, structure: dict, landmarks) -> SceneProblem:
        """Geometry over HTTP: the structure (after scale / up axis / recentre) and, when
        given, a landmark set."""
        geo = self.api.structure_geometry(
            str(structure["id"]),
            scale=float(structure.get("scale", 1.0)),
            up_axis=str(structure.get("up_axis", "z")),
            recentre=bool(structure.get("recentre", False)),
        )
        verts, faces, points = geo.arrays()
        q, m, starts = (None, None, None) if landmarks is None else landmarks.arrays()
        return SceneProblem(geo.kind, verts, faces, points, q, m, starts, warnings=list(geo.warnings))

    def preview(self, generation: int | None = None) -> None:
        """Show the chosen structure (and its landmarks and starts) before any plan runs;
        dropped when a plan was opened since the request (``generation``) or a newer
        preview started."""
        generation = self.generation if generation is None else generation
        with self.lock:
            self.preview_number += 1
            number = self.preview_number

        def stale() -> bool:
            return (
                self.preview_wanted.is_set()
                or number != self.preview_number
                or generation != self.generation
                or self.busy()
            )

        if self.structure_id() is None or stale():
            return
        self.status_md.content = "Loading structure ..."
        scenario = self.scenario_from_gui()

        prob = self.problem(scenario["structure"], None)
        self._show_warnings(prob)
        with self.lock:
            if stale():
                return
            self.view.show_problem(prob, reset_camera=True)
        try:
            prob = self.problem(scenario["structure"], self.api.preview(scenario))
        except ApiError as exc:
            if not stale():
                self.status_md.content = f"**Preview:** {exc}"
            return
        with self.lock:
            if stale():
                return
            self.state = PlanState(origin=self.view.origin.copy(), trail_step=self.view.extent / 200)
            self.state.set_landmarks(prob.q)
            self.view.show_problem(prob, reset_camera=False)
            self.status_md.content = (
                f"**{len(prob.q)}** landmarks on the structure, {len(prob.starts)} UAV start(s). Press **Run plan**."
            )

    def _show_warnings(self, prob: SceneProblem) -> None:
        lo, hi = prob.bounds
        size = " x ".join(f"{v:.3g}" for v in hi - lo)
        text = f"Size {size} m, base at z = {lo[2]:.3g} m."
        if prob.warnings:
            text += "".join(f"\n\n&#9888; **{w}**" for w in prob.warnings)
        if hasattr(self, "structure_warn"):
            self.structure_warn.content = text

    # ------------------------------------------------------------------ plans

    def run_from_gui(self) -> None:
        scenario = self.scenario_from_gui()
        self.status_md.content = "Submitting plan ..."
        with self.lock:
            self.submitting = True  # busy: no preview or other plan may take the scene meanwhile
        try:
            plan_id = self.api.create_plan(scenario)
        except (ApiError, httpx.HTTPError) as exc:
            self.submitting = False
            self.notify("Plan refused", str(exc))
            return
        self.scenarios[plan_id] = scenario
        self.seen_plans.add(plan_id)
        self.follow(plan_id, scenario=scenario)

    def cancel(self) -> None:
        pid = self.state.plan_id
        if pid:
            self.api.cancel(pid)
            self.status_md.content = f"Cancelling plan `{pid[:8]}` ..."

    def open_selected(self) -> None:
        pid = self.plans.get(self.plans_dd.value)
        if pid:
            self.follow(pid)

    def follow(
        self, plan_id: str, *, scenario: dict | None = None, kind: str = "plans", n_landmarks: int | None = None
    ) -> threading.Thread:
        """Show plan ``plan_id`` (or the distributed mission of that id, ``kind="missions"``,
        with ``n_landmarks`` landmarks): load its geometry, then follow its event stream
        from the start."""
        self.follow_stop.set()
        self.follow_stop = threading.Event()
        with self.lock:
            self.generation += 1
            self.submitting = True
        return self.viewer.spawn(
            self, self._follow, plan_id, scenario, self.follow_stop, kind, n_landmarks, name=f"follow-{plan_id[:8]}"
        )

    def follow_mission_from_gui(self) -> None:
        mission_id = self.mission_txt.value.strip()
        if not mission_id:
            return
        try:
            status = self.api.get_mission(mission_id)
            scenario = status.get("scenario")
            if not isinstance(scenario, dict):
                raise ApiError(404, f"mission {mission_id!r} has no scenario yet")
            scenario = dict(scenario, structure=self.library_structure(scenario.get("structure") or {}))
        except (ApiError, httpx.HTTPError) as exc:
            self.notify("Mission not available", str(exc))
            return
        self.follow(mission_id, scenario=scenario, kind="missions", n_landmarks=status.get("n_landmarks"))

    def library_structure(self, structure: dict) -> dict:
        """``structure`` (a scenario's section) naming a structure of the API's library by
        ``id``. A distributed mission's scenario names its file by absolute path on the
        planning host (agents read files); the viewer reaches geometry by id only, so the
        path is matched to the library: an upload's folder (``structures/<id>/``) or a demo's
        file name."""
        if structure.get("id") or not structure.get("path"):
            return structure
        path = PurePosixPath(str(structure["path"]).replace("\\", "/"))
        if not self.structures:
            self.refresh_structures()
        library = list(self.structures.values())
        found = next((s for s in library if not s.get("builtin") and s.get("id") == path.parent.name), None)
        found = found or next((s for s in library if s.get("builtin") and s.get("filename") == path.name), None)
        if found is None:
            raise ApiError(
                404,
                f"its structure {path.name!r} is not in this server's library: upload it to see the mission",
            )
        out = {k: v for k, v in structure.items() if k != "path"}
        out["id"] = str(found["id"])
        return out

    def _follow(
        self,
        plan_id: str,
        scenario: dict | None,
        stop: threading.Event,
        kind: str = "plans",
        n_landmarks: int | None = None,
    ) -> None:
        try:
            if scenario is None:
                scenario = self.api.get_scenario(plan_id)
            state = PlanState(plan_id=plan_id, planner=str(scenario.get("planner", "")))
            state.status = "loading"
            with self.lock:
                self.end_replay_silent()
                self.state = state
                self.view.sent = {}
                self.submitting = False
            self.reviews = []
            self.missions_md.content = review_html([])
            self.exports_md.content = exports_html([])
            self.replay_md.content = f"Plan `{plan_id[:8]}` ({state.planner})"
            self.status_md.content = f"Plan `{plan_id[:8]}`: loading geometry ..."
            landmarks = self.api.get_landmarks(plan_id) if kind == "plans" else self.api.preview(scenario)
            prob = self.problem(scenario.get("structure") or {}, landmarks)
            if n_landmarks is not None and len(prob.q) != int(n_landmarks):
                raise ApiError(
                    409,
                    f"mission {plan_id!r} has {n_landmarks} landmarks, its scenario gives {len(prob.q)} here: "
                    "the structure in this server's library is not the file the agents fly",
                )
        except Exception:
            with self.lock:
                self.submitting = False
                self.state.status = "idle"
                self.state._bump("status")
            raise
        with self.lock:
            self.view.show_problem(prob, reset_camera=False)
            state.origin = self.view.origin.copy()
            state.trail_step = self.view.extent / 200
            state.set_landmarks(prob.q)
        self.status_md.content = f"Plan `{plan_id[:8]}` running ({state.planner}, {len(prob.q)} landmarks)."

        def on_event(ev: SseEvent) -> None:
            if stop.is_set():
                return
            try:
                typed = parse_event(ev.event, ev.data)
            except WireError as exc:
                log.warning("viewer: plan %s: %s", plan_id[:8], exc)
                return
            if ev.event == EventKind.progress.value:
                state.apply(ev.data)
            elif ev.event == EventKind.state.value:
                with state.lock:
                    state.status = typed.state.value
                    state._bump("status")

        final = self.api.follow(plan_id, on_event, stop=stop, kind=kind)
        if stop.is_set():
            return
        result = None
        if final == JobState.succeeded.value and kind == "plans":
            try:
                result = self.api.get_result(plan_id)
            except Exception as exc:  # noqa: BLE001 - the scene stays useful without it
                log.warning("viewer: no result for %s: %s", plan_id, exc)
        state.finish(final if final in FINAL_STATES else JobState.failed.value, result)
        msg = {"succeeded": "finished", "failed": "FAILED", "cancelled": "cancelled"}.get(final, final)
        summary = ""
        if result is not None:
            tc = result.get("t_complete")
            summary = f": coverage {100 * float(result.get('coverage_fraction') or 0):.1f} %" + (
                f", complete at t = {tc:.1f} s" if tc is not None else ""
            )
        # The controls first (the render tick would only catch up on its next run): a status
        # line that says "finished" comes with Run enabled again.
        self._update_controls(state)
        # Said at once: the mission review below waits for the exports (child processes).
        self.status_md.content = f"Plan `{plan_id[:8]}` {msg}{summary}."
        self._update_map_link()
        if result is not None:
            self._load_missions(plan_id, state, scenario, result)
        try:
            self.refresh_plans()
        except Exception:  # noqa: BLE001
            pass

    def _load_missions(self, plan_id: str, state: PlanState, scenario: dict, result: dict) -> None:
        """Final missions (dense flown paths, waypoints, photo points), the mission review
        and the list of export formats with each refusal's reason."""
        paths: list[np.ndarray] = []
        for i in range(state.n_agents):
            try:
                with np.load(io.BytesIO(self.api.get_file(plan_id, f"agent_{i}.npz"))) as z:
                    paths.append(np.asarray(z["p"], dtype=np.float64))
            except Exception as exc:  # noqa: BLE001 - older servers have no files route
                log.info("viewer: no trajectory %d for %s: %s", i, plan_id, exc)
                paths = []
                break
        waypoints, photos, docs = None, None, []
        self.missions_md.content = "<i>Building the missions (every export format is checked) ...</i>"
        checks = self.check_exports(plan_id)
        json_check = next(c for c in checks if c.fmt == "json")
        if json_check.ok and self.json_export is not None:
            try:
                docs = json_documents(self.json_export)
            except ValueError as exc:
                log.info("viewer: json export of %s: %s", plan_id, exc)
        if docs:
            wp_paths, photos = missions_from_export(docs)
            if wp_paths:
                waypoints = np.concatenate(wp_paths)
                paths = paths or wp_paths
        if not paths:
            paths = [tr.astype(np.float64) + state.origin for tr in state.trails_until(float("inf"))]
        state.set_missions(paths, photos=photos, waypoints=waypoints)
        mission_cfg = self.forms["mission"].values()
        limit = mission_cfg.get("max_sortie_time") or (
            self.section("mission").get("properties", {}).get("max_sortie_time", {}).get("default")
        )
        clearance = (scenario.get("vehicle") or {}).get("min_clearance") or self.section("vehicle").get(
            "properties", {}
        ).get("min_clearance", {}).get("default")
        self.reviews = mission_review(docs, result, max_sortie_time=limit, clearance_warn_m=clearance)
        self.missions_md.content = (
            review_html(self.reviews)
            if json_check.ok
            else f"<i>No mission table: the JSON export was refused: {html.escape(json_check.detail)}</i>"
        )
        labels = tuple(f"UAV {r.uav} sortie {r.sortie + 1}" for r in self.reviews) or ("(none)",)
        self.fly_dd.options = labels
        self.fly_dd.value = labels[0]
        self._on_fly_sortie()

    def check_exports(self, plan_id: str | None = None) -> list[ExportCheck]:
        """Try every export format with the current home, firmware and export settings; the
        list (with each refusal's reason and what to change) stays until the next check."""
        plan_id = plan_id or self.state.plan_id
        if not plan_id or self.state.status != JobState.succeeded.value:
            return []
        home = tuple(float(v) for v in self.home.value)
        firmware, mission = self.firmware.value, self.forms["mission"].values()
        self.exports_md.content = "<i>Checking every export format ...</i>"

        def check(fmt: str) -> tuple[ExportCheck, bytes | None]:
            try:
                content = self.api.export(plan_id, fmt, home=home, firmware=firmware, mission=mission)[1]
                return ExportCheck(fmt, True), content
            except ApiError as exc:
                return ExportCheck(fmt, False, re.sub(r"^\d{3}: ", "", str(exc))), None
            except httpx.HTTPError as exc:
                return ExportCheck(fmt, False, f"the API did not answer ({type(exc).__name__})"), None

        # All at once: each uncached export is a child process on the server (which runs
        # export_concurrency of them side by side); one after the other they took minutes.
        with ThreadPoolExecutor(len(EXPORT_FORMATS), thread_name_prefix="export-check") as pool:
            outcomes = list(pool.map(check, EXPORT_FORMATS))
        checks = [c for c, _ in outcomes]
        self.json_export = next((content for c, content in outcomes if c.fmt == "json"), None)
        self.exports_md.content = exports_html(checks)
        for b, check in zip(self.export_btns, checks):
            b.disabled = not check.ok
        return checks

    def _on_fly_sortie(self) -> None:
        review = self._selected_review()
        self.fly_k.max = max(len(review.rows) - 1, 1) if review else 1
        self.fly_k.value = 0

    def _selected_review(self):
        labels = list(self.fly_dd.options)
        if not self.reviews or self.fly_dd.value not in labels:
            return None
        return self.reviews[labels.index(self.fly_dd.value)]

    def _fly_to_row(self) -> None:
        """A click on a row of the table (its # typed into the row box): select that sortie
        and waypoint, which flies the camera there."""
        found = row_at(self.reviews, int(self.fly_row.value))
        if found is None:
            return
        review, k = found
        label = f"UAV {review.uav} sortie {review.sortie + 1}"
        if self.fly_dd.value != label and label in self.fly_dd.options:
            self.fly_dd.value = label  # resets the waypoint slider of that sortie
        if int(self.fly_k.value) != k:
            self.fly_k.value = k  # flies there
        else:
            self._fly_to_waypoint()

    def _fly_to_waypoint(self) -> None:
        review = self._selected_review()
        if review is None or not review.rows:
            return
        row = review.rows[min(int(self.fly_k.value), len(review.rows) - 1)]
        target = np.array([row["x"], row["y"], row["z"]]) - self.view.origin
        self.view.frame(target, distance=max(self.view.extent * 0.15, 5.0))
        self.status_md.content = (
            f"UAV {review.uav} sortie {review.sortie + 1} waypoint {int(self.fly_k.value)}: "
            f"t {row['t']:.1f} s, AGL {row['agl']:.1f} m, {row['speed']:.1f} m/s, "
            f"heading {row['heading_deg']:.0f} deg, pitch {row['pitch_deg']:.0f} deg"
            + (", photo" if row["photo"] else "")
        )

    def download(self, fmt: str) -> None:
        pid = self.state.plan_id
        if not pid or not self.state.finished:
            return
        home = tuple(float(v) for v in self.home.value)
        try:
            name, content = self.api.export(
                pid, fmt, home=home, firmware=self.firmware.value, mission=self.forms["mission"].values()
            )
        except ApiError as exc:
            self.notify(f"Export .{fmt} refused", str(exc))
            return
        self.client.send_file_download(name, content, save_immediately=True)

    # ------------------------------------------------------------------ compare

    def compare_from_gui(self, *, poll_s: float = 1.0, timeout_s: float = 3600.0) -> str:
        """Queue a comparison of the GUI's scenario, wait for it, then show its table and
        charts in the Compare tab (the plan being followed stays on screen)."""
        try:
            scenario = self.scenario_from_gui()
            compare_id = self.api.create_compare(scenario)
        except (ApiError, httpx.HTTPError) as exc:
            self.notify("Comparison refused", str(exc))
            return "refused"
        self.seen_plans.add(compare_id)
        self.compare_btn.disabled = True
        try:
            deadline = time.monotonic() + timeout_s
            status: dict = {}
            while time.monotonic() < deadline and not self.closed:
                status = self.api.get_compare(compare_id)
                if status.get("state") in FINAL_STATES:
                    break
                done = (status.get("progress") or {}).get("done")
                self.compare_md.content = (
                    f"Comparison <code>{compare_id[:8]}</code> {status.get('state', '...')}"
                    + (f": {done} planner(s) done" if done else "")
                    + " ..."
                )
                time.sleep(poll_s)
            state = str(status.get("state", "unknown"))
            if state != JobState.succeeded.value:
                self.compare_md.content = (
                    f"Comparison <code>{compare_id[:8]}</code> {state}: {html.escape(str(status.get('error') or ''))}"
                )
                return state
            self._show_comparison(compare_id)
            return state
        finally:
            self.compare_btn.disabled = False

    def _show_comparison(self, compare_id: str) -> None:
        import matplotlib.image

        report = self.api.get_compare_file(compare_id, "report.md").decode("utf-8", "replace")
        # The report's image links point at files next to it; the charts are shown below.
        # Its table is wide: let it scroll inside the panel instead of being cut off.
        self.compare_md.content = report_html(re.sub(r"!\[[^\]]*\]\([^)]*\)", "", report))
        for handle in self.compare_images:
            handle.remove()
        self.compare_images = []
        with self.compare_tab:
            for name in ("metrics.png", "missed.png"):
                image = matplotlib.image.imread(io.BytesIO(self.api.get_compare_file(compare_id, name)), format="png")
                rgb = (np.clip(image[..., :3], 0, 1) * 255).astype(np.uint8)
                self.compare_images.append(self.gui.add_image(rgb, label=name))

    # ------------------------------------------------------------------ replay

    def _on_replay_slider(self) -> None:
        if self.replay.disabled:
            return
        self.replay_t = float(self.replay.value)
        self.live_btn.disabled = False

    def toggle_play(self) -> None:
        # Under the session lock: the render thread ends a replay by itself (tick), and a
        # click racing it once left the button saying "Play" with the pause icon.
        with self.lock:
            playing = not self.playing
            if playing and (self.replay_t is None or self.replay_t >= self.state.t_end - 1e-6):
                self.replay_t = 0.0
            self.playing = playing
            self._show_play_button()

    def _show_play_button(self) -> None:
        if hasattr(self, "play_btn"):
            self.play_btn.label = "Pause" if self.playing else "Play"
            self.play_btn.icon = "player-pause" if self.playing else "player-play"

    def end_replay(self) -> None:
        self.end_replay_silent()
        self.view.sent = {}
        self.live_btn.disabled = True

    def end_replay_silent(self) -> None:
        with self.lock:
            self.replay_t = None
            self.playing = False
            self._show_play_button()

    # ------------------------------------------------------------------ render

    def tick(self, now: float, dt: float) -> bool:
        """One render tick: advance a playing replay, draw what changed; True if anything was sent."""
        if not self.ready:
            return False
        st = self.state
        with self.lock:
            if self.playing and self.replay_t is not None:
                t_end = st.t_end
                self.replay_t = min(t_end, self.replay_t + dt * max(t_end / 20.0, 1.0))
                self.replay.value = round(self.replay_t, 1)
                if self.replay_t >= t_end:
                    self.playing = False
                    self._show_play_button()
            changed = self.view.render(st, self.replay_t, now)
        sent = self.view.sent
        v = st.versions
        if sent.get("status") != v["status"]:
            self._update_controls(st)
            sent["status"] = v["status"]
        if now - sent.get("metrics_at", 0.0) > 0.25 and sent.get("metrics_v") != (v["history"], v["status"]):
            html = self._metrics_html()
            if html != sent.get("metrics_html"):
                self.metrics.content = html
                sent["metrics_html"] = html
            self.progress.value = float(np.clip(100 * st.coverage_fraction, 0, 100))
            sent.update(metrics_v=(v["history"], v["status"]), metrics_at=now)
        if now - sent.get("plots_at", 0.0) > 1.0 and sent.get("plots_v") != v["history"]:
            update_plots(self.plots, st)
            sent.update(plots_v=v["history"], plots_at=now)
        if changed:
            self.frames += 1
        return changed

    def _update_controls(self, st: PlanState) -> None:
        running = st.status in RUNNING
        self.run_btn.disabled = running
        self.cancel_btn.disabled = not running
        self.progress.animated = running
        done = st.finished and st.n_agents > 0
        self.replay.disabled = not done
        self.play_btn.disabled = not done
        if st.status != JobState.succeeded.value:
            for b in self.export_btns:
                b.disabled = True
        if done:
            t_end = max(st.t_end, 0.1)
            self.replay.max = float(np.ceil(t_end * 10) / 10)
            self.replay.step = nice(t_end / 200)
            self.replay.value = self.replay.max
