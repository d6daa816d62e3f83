"""The viewer without a browser: colours, SSE decoding and resumption, the plan state
(trails, accesses, replay), forms from the API's schema, mission review from exports, and
per-browser sessions (a minimal websocket client stands in for each browser) following
plans of a stub API and of the real app over HTTP.

The real app runs in a subprocess (tests.support.live_server): the viewer under test can
reach it only over HTTP, never its job store."""

from __future__ import annotations

import io
import json
import os
import time
import zipfile

import numpy as np
import pytest

from app.viewer.state import PlanState, camera_wxyz, coverage_colors, owner_colors, polyline_segments
from app.viewer.stream import ApiClient, SseEvent, is_terminal, parse_sse

GREEN = np.array([30, 170, 70])
RED = np.array([215, 38, 38])


def test_coverage_colors_ramp_red_yellow_green():
    c = coverage_colors(np.array([0.0, 0.25, 0.5, 0.75, 0.999, 1.0, np.nan, -1.0, 2.0]))
    assert c.dtype == np.uint8 and c.shape == (9, 3)
    np.testing.assert_array_equal(c[0], RED)
    np.testing.assert_array_equal(c[5], GREEN)
    np.testing.assert_array_equal(c[8], GREEN)  # clipped
    np.testing.assert_array_equal(c[6], RED)  # NaN = unseen
    np.testing.assert_array_equal(c[7], RED)
    assert c[2, 0] > 200 and c[2, 1] > 180  # yellow at one half
    # Done must be distinguishable from almost done.
    assert not np.array_equal(c[4], GREEN)
    # The red channel falls and green rises monotonically past one half.
    assert c[2, 0] > c[3, 0] > c[5, 0]


def test_owner_colors_distinct_per_agent_and_grey_for_nobody():
    c = owner_colors(np.array([0, 1, 2, -1, 0]), 3)
    assert len({tuple(x) for x in c[:3]}) == 3
    np.testing.assert_array_equal(c[0], c[4])
    np.testing.assert_array_equal(c[3], [160, 160, 160])


def test_camera_wxyz_points_the_frustum_axis_along_n():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    n = rng.normal(size=(50, 3))
    n = np.vstack([n, [[0, 0, -1.0], [0, 0, 1.0], [1.0, 0, 0]]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    wxyz = camera_wxyz(n)
    rot = Rotation.from_quat(wxyz[:, [1, 2, 3, 0]])
    np.testing.assert_allclose(rot.apply([0, 0, 1.0]), n, atol=1e-9)
    # Horizon level: the camera's x axis (right) stays horizontal for non-vertical views.
    right = rot.apply([1.0, 0, 0])[:-3]
    np.testing.assert_allclose(right[:, 2], 0, atol=1e-9)


def test_parse_sse_framing():
    text = (
        ": comment\nretry: 2000\n\n"
        'id: 1\nevent: progress\ndata: {"t": 1.0,\ndata:  "x": 2}\n\n'
        "data: plain text\n\n"
        'id: 3\nevent: end\ndata: {"state": "succeeded"}\n\n'
        'id: 4\ndata: {"t": 9}\n'
    )  # no blank line: not dispatched
    events = list(parse_sse(text.splitlines()))
    assert [e.event for e in events] == ["progress", "message", "end"]
    assert events[0].id == "1" and events[0].data == {"t": 1.0, "x": 2}
    assert events[1].data == "plain text" and events[1].id == "1"  # id persists per spec
    assert is_terminal(events[2]) and not is_terminal(events[0])
    for synonym in ("final", "done", "complete", "completed", "result", "finished"):  # the API never sends them
        assert not is_terminal(SseEvent(None, synonym, {"state": "failed"}))


def _event(t, p, n=(1.0, 0, 0), accesses=(), coverage=None):
    ev = {
        "t": t,
        "coverage_fraction": 0.0,
        "E_cloud": 10.0 - t,
        "E_true": 9.0 - t,
        "agents": [{"id": i, "mode": "gradient", "p": list(pi), "n": list(n)} for i, pi in enumerate(p)],
        "cloud_accesses": [{"t": t, "agent": a, "reason": "trigger"} for a in accesses],
    }
    if coverage is not None:
        ev["landmark_coverage"] = list(coverage)
    return ev


def test_plan_state_trails_path_accesses_and_replay():
    st = PlanState(origin=np.array([100.0, 200.0, 0.0]), trail_step=1.0)
    st.set_landmarks(np.array([[100.0, 200.0, 1.0], [101.0, 200.0, 1.0]]))
    np.testing.assert_allclose(st.q, [[0, 0, 1], [1, 0, 1]])  # local float32 frame
    v0 = dict(st.versions)
    st.apply(_event(0.0, [(100, 200, 5)], coverage=[0, 0]))
    st.apply(_event(1.0, [(100.4, 200, 5)]))  # < trail_step: not a trail point
    st.apply(_event(2.0, [(102, 200, 5)], accesses=[0], coverage=[1.0, 0.5]))
    st.apply(_event(3.0, [(102, 203, 5)]))
    assert st.versions["agents"] == v0["agents"] + 4
    assert len(st.trails[0]) == 3
    np.testing.assert_allclose(st.path_length[0], 2.0 + 3.0, atol=1e-5)
    assert list(st.access_counts()) == [1]
    # Replay: interpolated pose, coverage snapshot at or before t, trails up to t.
    p, _ = st.frame_at(1.5)
    np.testing.assert_allclose(p[0], [1.2, 0, 5], atol=1e-5)
    np.testing.assert_array_equal(st.colors_at(1.0), coverage_colors(np.zeros(2)))
    # Snapshots are quantised to 1/255 of C*: colours within one step.
    np.testing.assert_allclose(st.colors_at(2.5), coverage_colors(np.array([1.0, 0.5])), atol=2)
    assert len(st.trails_until(1.0)[0]) == 2
    assert st.accesses_between(1.5, 2.0) == [(2.0, 0, "trigger")]
    # Coverage of the wrong length (another landmark set) is ignored, not drawn.
    st.apply(_event(4.0, [(102, 203, 5)], coverage=[0.0, 0.0, 0.0]))
    assert len(st.coverage) == 2 and st.coverage[0] == 1.0
    st.finish("succeeded", {"agents": [{"path_length_m": 7.5}], "coverage_fraction": 1.0})
    assert st.finished and st.path_length[0] == 7.5 and st.coverage_fraction == 1.0


def test_plan_state_owner_colours_take_precedence():
    st = PlanState()
    st.set_landmarks(np.zeros((3, 3)))
    st.apply({"t": 1.0, "agents": [{"p": [0, 0, 0], "n": [1, 0, 0]}] * 2, "landmark_owner": [0, 1, 1]})
    np.testing.assert_array_equal(st.landmark_colors(), owner_colors(np.array([0, 1, 1]), 2))


def test_polyline_segments():
    segs, cols = polyline_segments(
        [np.zeros((3, 3)), np.ones((1, 3)), np.ones((2, 3))], np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8)
    )
    assert segs.shape == (3, 2, 3) and cols.shape == (3, 2, 3)
    assert (cols[2] == [7, 8, 9]).all()


def test_form_fields_show_the_schemas_label_unit_and_bounds():
    from app.routers.schema import get_schema
    from app.viewer.panel import form_fields
    from planner.schema import field_specs
    from planner.sections import all_sections

    sections = get_schema().model_dump()["sections"]
    for name, cls in all_sections().items():
        declared = {s.name: s for s in field_specs(cls)}  # the declarations, not the JSON
        for f in form_fields(sections[name]):
            spec = declared[f.name]
            assert (f.unit, f.minimum, f.maximum, f.label) == (spec.unit, spec.minimum, spec.maximum, spec.label), (
                f"{name}.{f.name}"
            )
            assert (f.unit is None) or f.text.endswith(f"({f.unit})")
    vehicle = {f.name: f for f in form_fields(sections["vehicle"])}
    v_max = vehicle["v_max"]
    assert v_max.text == "max speed (m/s)" and "Range: > 0, <= 30 m/s." in v_max.hint and v_max.step > 0
    camera = {f.name: f for f in form_fields(sections["perception[camera]"])}
    assert camera["standoff_m"].nullable and camera["image_width_px"].kind == "integer"


def test_section_form_sends_only_changed_values_and_names_bad_text():
    from app.routers.schema import get_schema
    from app.viewer.panel import SectionForm, form_fields
    from app.viewer.stream import ApiError

    class Box:
        def __init__(self, value):
            self.value = value

        def remove(self):
            pass

    class Gui:
        def __getattr__(self, name):  # add_number / add_text / add_checkbox / add_dropdown
            return lambda label, value=None, *a, **kw: Box(kw.get("initial_value", value))

    form = SectionForm(Gui(), "perception", form_fields(get_schema().model_dump()["sections"]["perception[camera]"]))
    assert form.values() == {}
    form.set("standoff_m", 6.5)
    form.set("vfov_deg", 40.0)
    assert form.values() == {"standoff_m": 6.5, "vfov_deg": 40.0}
    form.inputs["standoff_m"].value = "six"
    with pytest.raises(ApiError, match=r"perception\.standoff_m"):
        form.values()
    form.load({"hfov_deg": 80.0})
    assert form.values() == {"hfov_deg": 80.0}


def _local_json_doc(uav: int) -> dict:
    """A mission in the local JSON export layout: two sorties, the second 100 m long."""
    wps = []
    for k, (s, x, t, photo) in enumerate(
        [
            (0, 0, 0, False),
            (0, 10, 5, True),
            (0, 20, 10, True),
            (1, 0, 400, False),
            (1, 50, 425, True),
            (1, 100, 450, False),
        ]
    ):
        wps.append(
            {
                "index": k,
                "sortie": s,
                "kind": "inspect",
                "x": float(x),
                "y": 0.0,
                "z": 12.0,
                "altitude": 10.0,
                "nx": 1.0,
                "ny": 0.0,
                "nz": 0.0,
                "heading_deg": 90.0,
                "pitch_deg": -10.0,
                "t": float(t),
                "hold": 0.0,
                "speed": 2.0,
                "v_junction": 0.0,
                "photo": photo,
            }
        )
    return {"format": "inspection-planner-mission", "uav": uav, "ground_z": 2.0, "waypoints": wps}


def test_mission_review_per_uav_and_sortie():
    from app.viewer.missions import (
        ExportCheck,
        exports_html,
        json_documents,
        mission_review,
        missions_from_export,
        review_html,
    )

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for i in range(2):
            zf.writestr(f"uav_{i}.json", json.dumps(_local_json_doc(i)))
    docs = json_documents(buf.getvalue())
    result = {"agents": [{"id": 0, "min_clearance_m": 1.2}, {"id": 1, "min_clearance_m": 3.0}], "min_separation_m": 4.5}
    reviews = mission_review(docs, result, max_sortie_time=55.0, clearance_warn_m=2.0)
    assert [(r.uav, r.sortie) for r in reviews] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    second = reviews[1]
    assert second.flight_time_s == 50.0 and second.distance_m == 100.0 and second.photos == 1
    assert second.rows[0]["agl"] == 10.0 and second.min_separation_m == 4.5
    assert second.peak_accel_mps2 == pytest.approx(0.0, abs=1e-9)  # constant 2 m/s
    assert any("battery" in w for w in second.warnings)  # 50 of 55 s
    assert any("clearance" in w for w in reviews[0].warnings) and not any("clearance" in w for w in reviews[2].warnings)
    page = review_html(reviews)
    assert page.count("<table") == 4 and "UAV 1 &middot; sortie 2" in page
    paths, photos = missions_from_export(docs)
    assert len(paths) == 2 and len(photos) == 6
    listed = exports_html([ExportCheck("json", True), ExportCheck("litchi", False, "lower the item count")])
    assert "refused: lower the item count" in listed and ".json</b> can be exported" in listed


def test_mission_table_rows_are_numbered_across_sorties_for_the_row_click():
    import re

    from app.viewer.missions import ROW_BOX_LABEL, mission_review, review_html, row_at

    reviews = mission_review([_local_json_doc(0), _local_json_doc(1)])
    shown = [min(len(r.rows), 2) for r in reviews]
    page = review_html(reviews, max_rows=2)
    numbers = [int(g) for g in re.findall(r"<tr data-g='(\d+)'", page)]
    assert numbers == list(range(sum(shown)))  # one running # over every shown row
    assert page.count(f"textContent==='{ROW_BOX_LABEL}'") == len(reviews)  # each table's click handler
    for g in numbers:
        review, k = row_at(reviews, g, max_rows=2)
        row = re.search(rf"<tr data-g='{g}' data-uav='(\d+)' data-sortie='(\d+)' data-k='(\d+)'>", page)
        assert (review.uav, review.sortie, k) == tuple(int(v) for v in row.groups())
    assert row_at(reviews, -1) is None and row_at(reviews, sum(shown), max_rows=2) is None


def test_parse_starts_errors_name_the_entry():
    from app.viewer.panel import parse_starts
    from app.viewer.stream import ApiError

    assert parse_starts("") is None
    assert parse_starts("1,2,3; 4 5 6") == [[1, 2, 3], [4, 5, 6]]
    with pytest.raises(ApiError, match=r"starts\[1\]"):
        parse_starts("1,2,3; 4,5")


# ----------------------------------------------------------------------------- sessions


@pytest.fixture
def stub_api():
    from tests.browser.stub_api import ServerThread, create_stub_app

    server = ServerThread(create_stub_app(event_dt=0.01, steps=40, drop_every=7))
    yield server
    server.stop()


def _wait(predicate, timeout: float, what: str, detail=None) -> None:
    """Poll ``predicate`` until ``timeout``; ``detail()`` says, on a time-out, where things stood."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}" + (f"; {detail()}" if detail else ""))
        time.sleep(0.05)


def _open_session(viewer, timeout: float = 30.0):
    """Connect one fake browser; its session once the panel is built and lists are read."""
    from tests.app.viewer.fake_browser import FakeBrowser

    before = set(viewer.sessions)
    browser = FakeBrowser(viewer.port)
    _wait(lambda: set(viewer.sessions) - before, timeout, "the session")
    session = viewer.sessions[(set(viewer.sessions) - before).pop()]
    _wait(lambda: session.ready and session.structure_id() is not None, timeout, "the panel")
    return browser, session


def test_follow_resumes_with_last_event_id_without_loss_or_duplicates(stub_api):
    client = ApiClient(stub_api.url)
    plan_id = client.create_plan(
        {
            "planner": "inspection",
            "structure": {"id": "stub_cylinder"},
            "agents": {"count": 2},
            "landmarks": {"count": 50},
        }
    )
    seen = []
    final = client.follow(plan_id, lambda ev: seen.append(ev))
    client.close()
    assert final == "succeeded"
    ids = [int(e.id) for e in seen if e.event == "progress"]
    assert ids == list(range(40))  # every event once, in order, across 6 reconnects
    assert seen[-1].event == "end"


def test_two_browsers_have_independent_sessions(stub_api):
    """Forms, plan followed and replay belong to one browser; a new browser opens clean."""
    from app.viewer.app import InspectionViewer

    viewer = InspectionViewer(stub_api.url, port=0, render_hz=30, watch_period_s=0.2).start()
    browsers = []
    try:
        a_browser, a = _open_session(viewer)
        b_browser, b = _open_session(viewer)
        browsers += [a_browser, b_browser]
        a.n_agents.value = 2
        a.n_landmarks.value = 300
        a.forms["vehicle"].set("v_max", 5.0)
        assert a.scenario_from_gui()["vehicle"] == {"v_max": 5.0}
        assert b.scenario_from_gui() == {
            "planner": "inspection",
            "structure": {"id": "stub_cylinder"},
            "landmarks": {"count": 2000},
            "agents": {"count": 3},
        }
        a.run_from_gui()
        _wait(lambda: a.state.finished and a.state.missions is not None, 30, "A's plan")
        time.sleep(0.5)  # B's watcher had its chances
        assert b.state.plan_id == "" and b.state.status == "idle"  # B did not ask to follow others
        st = a.state
        assert st.status == "succeeded" and st.n_agents == 2 and len(st.q) == 300
        a.tick(time.monotonic(), 0.0)
        assert np.mean(np.all(a.view.sent["colors"] == GREEN, axis=1)) > 0.99
        assert "frustum1" in a.view.nodes and "frustum0" not in b.view.nodes
        assert not a.replay.disabled and b.replay.disabled
        # Replay in A early in the plan: mostly red again, B untouched.
        a.replay.value = 1.0
        a._on_replay_slider()
        a.tick(time.monotonic(), 0.0)
        assert np.mean(np.all(a.view.sent["colors"] == RED, axis=1)) > 0.5
        a.end_replay()
        # B opts in to other clients' plans: it picks up the next one; A keeps its own.
        b.auto_follow.value = True
        other = ApiClient(stub_api.url)
        second = other.create_plan(
            {
                "planner": "inspection",
                "structure": {"id": "stub_cylinder"},
                "agents": {"count": 3},
                "landmarks": {"count": 120},
            }
        )
        _wait(lambda: b.state.plan_id == second and b.state.finished, 30, "B following the other client's plan")
        assert a.state.plan_id == st.plan_id and len(b.state.q) == 120
        other.close()
        # A new browser opens clean: default form, nothing followed.
        c_browser, c = _open_session(viewer)
        browsers.append(c_browser)
        assert c.state.plan_id == "" and int(c.n_agents.value) == 3 and c.forms["vehicle"].values() == {}
    finally:
        for br in browsers:
            br.close()
        viewer.stop()


def test_an_older_slower_preview_never_overwrites_the_newer_one():
    """Two edits in a row: the first preview (many landmarks, slow) finishes after the second
    (few, fast); the scene and status line keep the second (the form's values)."""
    from app.viewer.app import InspectionViewer
    from tests.browser.stub_api import ServerThread, create_stub_app

    api = ServerThread(create_stub_app(preview_s_per_landmark=1e-3))
    viewer = InspectionViewer(api.url, port=0, render_hz=30).start()
    browser = None
    try:
        browser, s = _open_session(viewer)
        _wait(lambda: s.state.q is not None, 20, "the first preview")
        s.n_landmarks.value = 3000  # a 3 s preview
        _wait(lambda: s.status_md.content.startswith("Loading"), 10, "the slow preview to start")
        s.n_landmarks.value = 40
        _wait(lambda: "**40** landmarks" in s.status_md.content, 10, "the fast preview")
        time.sleep(4.0)  # the slow one has answered by now
        assert "**40** landmarks" in s.status_md.content and len(s.state.q) == 40
    finally:
        if browser is not None:
            browser.close()
        viewer.stop()
        api.stop()


def test_a_failed_follow_leaves_the_controls_usable(stub_api):
    from app.viewer.app import InspectionViewer

    viewer = InspectionViewer(stub_api.url, port=0, render_hz=30).start()
    browser = None
    try:
        browser, s = _open_session(viewer)
        s.follow("no-such-plan").join(timeout=10)
        assert not s.busy() and "404" in s.status_md.content
        s.tick(time.monotonic(), 0.0)
        assert not s.run_btn.disabled
    finally:
        if browser is not None:
            browser.close()
        viewer.stop()


def test_a_table_row_flies_the_camera_to_its_waypoint(stub_api):
    """What a click on a Missions row does (the page types the row's # into the row box):
    that sortie and waypoint are selected and the camera looks at the waypoint from close by."""
    from app.viewer.app import InspectionViewer
    from app.viewer.missions import mission_review

    viewer = InspectionViewer(stub_api.url, port=0, render_hz=1e-3).start()
    browser = None
    try:
        browser, s = _open_session(viewer)
        _wait(lambda: s.state.q is not None, 20, "the preview")
        s.reviews = mission_review([_local_json_doc(0), _local_json_doc(1)])
        s.fly_dd.options = tuple(f"UAV {r.uav} sortie {r.sortie + 1}" for r in s.reviews)
        flights = []  # the fake browser reports no camera, so record where the view is sent
        s.view.frame = lambda target=None, distance=None: flights.append((target, distance))
        s.fly_row.value = 7  # UAV 1 sortie 1 (rows 6..8), its waypoint 1
        assert s.fly_dd.value == "UAV 1 sortie 1" and s.fly_k.value == 1
        assert s.status_md.content.startswith("UAV 1 sortie 1 waypoint 1")
        target, distance = flights[-1]
        np.testing.assert_allclose(target, np.array([10.0, 0.0, 12.0]) - s.view.origin)
        assert 0 < distance <= max(0.15 * s.view.extent, 5.0)
        flown = len(flights)
        s.fly_row.value = -1  # the page's "same row again" step: nothing happens
        assert s.fly_k.value == 1 and len(flights) == flown
        s.fly_row.value = 7  # the same row again: flown to again
        assert len(flights) == flown + 1
        s.fly_row.value = 999  # beyond the table
        assert s.fly_dd.value == "UAV 1 sortie 1"
    finally:
        if browser is not None:
            browser.close()
        viewer.stop()


def test_render_sends_only_what_changed_and_flashes_cloud_accesses(stub_api):
    """Throttling contract: a render tick with nothing new sends nothing; a new pose moves
    the UAV batch without touching the landmark colours; an access draws a link to the
    cloud node that disappears after the flash."""
    from app.viewer.app import InspectionViewer
    from app.viewer.scene import SceneProblem
    from tests.browser.stub_api import cylinder_problem

    v, f, q, m, starts = cylinder_problem(200, 2)
    viewer = InspectionViewer(stub_api.url, port=0, render_hz=1e-3).start()  # ticks driven by the test
    browser = None
    try:
        browser, s = _open_session(viewer)
        _wait(lambda: s.state.q is not None, 20, "the preview")
        view = s.view
        view.show_problem(SceneProblem("mesh", v, f, None, q, m, starts), reset_camera=True)
        st = PlanState(plan_id="x", origin=view.origin.copy(), trail_step=0.1)
        st.set_landmarks(q)
        s.state = st
        assert view.render(st, None)  # first tick: landmarks drawn
        assert not view.render(st, None)  # nothing new: nothing sent
        colours = view.nodes["landmarks"].colors.copy()
        st.apply(_event(1.0, starts + [0, 0, 1.0]))
        assert view.render(st, None)
        np.testing.assert_allclose(view.nodes["uav_axes"].batched_positions, st.p, atol=1e-5)
        np.testing.assert_array_equal(view.nodes["landmarks"].colors, colours)  # untouched
        st.apply(_event(2.0, starts + [0, 0, 2.0], accesses=[1], coverage=np.ones(200)))
        view.render(st, None)
        assert np.all(view.nodes["landmarks"].colors == GREEN)
        link = view.nodes["links"].points  # (1, 2, 3): UAV 1 -> cloud
        assert link.shape == (1, 2, 3)
        np.testing.assert_allclose(link[0, 0], st.p[1], atol=1e-5)
        np.testing.assert_allclose(link[0, 1], view.cloud_pos, atol=1e-5)
        st.access_wall[:] -= 10.0  # the flash is over
        view.render(st, None)
        assert "links" not in view.nodes
        s._toggle("landmarks", False)
        assert view.nodes["landmarks"].visible is False
    finally:
        if browser is not None:
            browser.close()
        viewer.stop()


def test_start_viewer_reads_the_app_settings():
    from app.settings import Settings
    from app.viewer.app import start_viewer

    viewer = start_viewer(settings=Settings(port=1, viewer_port=0, host="0.0.0.0", api_token="t"))
    try:
        assert viewer.api_url == "http://127.0.0.1:1" and viewer.token_required
        assert viewer.port > 0
    finally:
        viewer.stop()


# ----------------------------------------------------------------------------- with the real API


def test_session_on_the_real_api_uploads_plans_reviews_and_downloads(live_server, sinusoid_stl):
    """A browser session against the real app (in another process): upload a structure
    (twice: the second is recognised by its hash), run a small plan, review its missions,
    download every export format, and compare planners without leaving the plan."""
    from app.viewer.app import InspectionViewer
    from app.viewer.layout import EXPORT_FORMATS

    server = live_server(api_token="s3cret")
    viewer = InspectionViewer(server.url, port=0, render_hz=10, token_required=True).start()
    from tests.app.viewer.fake_browser import FakeBrowser

    browser = FakeBrowser(viewer.port)
    try:
        _wait(lambda: viewer.sessions, 20, "the session")
        s = next(iter(viewer.sessions.values()))
        _wait(lambda: hasattr(s, "token_txt"), 20, "the token box")
        assert not s.ready  # nothing without the user's token
        s.api.set_token("s3cret")
        s._load()
        assert any(label.endswith("(demo)") for label in s.structures)

        class Upload:
            name = "my_sinusoid.stl"
            content = sinusoid_stl.read_bytes()

        s.do_upload(Upload())
        assert s.structure_dd.value.startswith("my_sinusoid.stl")
        n_structures = len(s.structures)
        s.do_upload(Upload())
        assert len(s.structures) == n_structures and "Already uploaded" in s.status_md.content
        _wait(
            lambda: s.view.problem is not None and abs(s.view.problem.bounds[1, 0] - 10.0) < 1e-6,
            60,
            "the preview of the upload",
        )
        s.structure_dd.value = "thesis_sinusoid (demo)"
        sid = s.structure_id()
        s.n_agents.value = 2
        s.n_landmarks.value = 20
        s.perception_dd.value = "ellipsoid"
        s._rebuild_perception()
        for name, value in (("min_clearance", 0.5), ("min_separation", 0.5)):
            s.forms["vehicle"].set(name, value)
        s.forms["planner"].set("C_star", 3.0)
        s.forms["planner"].set("t_max", 60.0)
        sc = s.scenario_from_gui()
        assert sc["structure"] == {"id": sid} and sc["perception"] == {"model": "ellipsoid"}
        s.run_from_gui()
        # A multi-process pipeline (worker plan, then six export children two at a time): ~30 s
        # under a load of 3; the time-out says which stage it stood in (once seen in a full run).
        _wait(
            lambda: s.state.finished and s.state.missions is not None and s.reviews,
            240,
            "the plan to finish",
            lambda: (
                f"status {s.state.status!r}, finished {s.state.finished}, missions {s.state.missions is not None}, "
                f"reviews {len(s.reviews or [])}, exports: {s.exports_md.content[:300]!r}; load {os.getloadavg()}; "
                f"server log: {server.log()[-1500:]}"
            ),
        )
        st = s.state
        assert st.status == "succeeded", server.log()
        assert st.n_agents == 2 and len(st.q) == 20 and st.coverage_fraction == 1.0
        assert np.all(st.landmark_colors() == GREEN)
        assert {r.uav for r in s.reviews} == {0, 1} and all(r.rows for r in s.reviews)
        assert "<table" in s.missions_md.content and "can be exported" in s.exports_md.content
        files = []
        s.client = type(
            "Tab",
            (),
            {
                "send_file_download": lambda self, n, c, save_immediately=False: files.append((n, c)),
                "add_notification": lambda self, *a, **k: None,
            },
        )()
        for fmt in EXPORT_FORMATS:
            s.download(fmt)
        assert len(files) == len(EXPORT_FORMATS), s.status_md.content
        assert s.compare_from_gui(poll_s=0.2, timeout_s=300) == "succeeded", server.log()
        assert "<td style='padding:2px 6px'>orbit</td>" in s.compare_md.content and s.state.plan_id == st.plan_id
        s.refresh_plans()
        assert all("compare" not in label for label in s.plans)  # comparisons are not plans here
    finally:
        browser.close()
        viewer.stop()
