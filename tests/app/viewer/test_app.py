"""The viewer without a browser: colours, SSE decoding and resumption, the plan state
(trails, accesses, replay), GUI parameter introspection, missions from exports, and the
whole viewer following a plan of a stub API over HTTP."""

from __future__ import annotations

import io
import json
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
    np.testing.assert_array_equal(c[8], GREEN)          # clipped
    np.testing.assert_array_equal(c[6], RED)            # NaN = unseen
    np.testing.assert_array_equal(c[7], RED)
    assert c[2, 0] > 200 and c[2, 1] > 180              # yellow at one half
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
    text = (": comment\nretry: 2000\n\n"
            "id: 1\nevent: progress\ndata: {\"t\": 1.0,\ndata:  \"x\": 2}\n\n"
            "data: plain text\n\n"
            "id: 3\nevent: end\ndata: {\"state\": \"succeeded\"}\n\n"
            "id: 4\ndata: {\"t\": 9}\n")  # no blank line: not dispatched
    events = list(parse_sse(text.splitlines()))
    assert [e.event for e in events] == ["progress", "message", "end"]
    assert events[0].id == "1" and events[0].data == {"t": 1.0, "x": 2}
    assert events[1].data == "plain text" and events[1].id == "1"  # id persists per spec
    assert is_terminal(events[2]) and not is_terminal(events[0])
    assert is_terminal(SseEvent(None, "progress", {"state": "failed"}))


def _event(t, p, n=(1.0, 0, 0), accesses=(), coverage=None):
    ev = {"t": t, "coverage_fraction": 0.0, "E_cloud": 10.0 - t, "E_true": 9.0 - t,
          "agents": [{"id": i, "mode": "gradient", "p": list(pi), "n": list(n)} for i, pi in enumerate(p)],
          "cloud_accesses": [{"t": t, "agent": a, "reason": "trigger"} for a in accesses]}
    if coverage is not None:
        ev["landmark_coverage"] = list(coverage)
    return ev


def test_plan_state_trails_path_accesses_and_replay():
    st = PlanState(origin=np.array([100.0, 200.0, 0.0]), trail_step=1.0)
    st.set_landmarks(np.array([[100.0, 200.0, 1.0], [101.0, 200.0, 1.0]]))
    np.testing.assert_allclose(st.q, [[0, 0, 1], [1, 0, 1]])   # local float32 frame
    v0 = dict(st.versions)
    st.apply(_event(0.0, [(100, 200, 5)], coverage=[0, 0]))
    st.apply(_event(1.0, [(100.4, 200, 5)]))                    # < trail_step: not a trail point
    st.apply(_event(2.0, [(102, 200, 5)], accesses=[0], coverage=[1.0, 0.5]))
    st.apply({"progress": _event(3.0, [(102, 203, 5)])})        # wrapped payloads are unwrapped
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
    segs, cols = polyline_segments([np.zeros((3, 3)), np.ones((1, 3)), np.ones((2, 3))],
                                   np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.uint8))
    assert segs.shape == (3, 2, 3) and cols.shape == (3, 2, 3)
    assert (cols[2] == [7, 8, 9]).all()


def test_config_fields_read_defaults_and_docstrings():
    from app.viewer.app import _unit_of, config_fields
    from planner.scenario import VehicleLimits

    fields = {f.name: f for f in config_fields(VehicleLimits)}
    assert fields["v_max"].default == 3.0 and fields["v_max"].kind is float
    assert "speed" in fields["v_max"].doc.lower()
    assert _unit_of(fields["v_max"].doc) == "m/s"
    assert _unit_of(fields["min_clearance"].doc) == "m"
    assert {"v_max", "omega_max", "a_max", "min_clearance", "min_separation"} <= set(fields)  # limits grow


def test_missions_from_export_json_and_zip():
    from app.viewer.app import _json_documents, missions_from_export

    doc = {"uav": 0, "frame": "ENU", "waypoints": [
        {"x": 0, "y": 0, "z": 5, "action": "takeoff"}, {"x": 1, "y": 0, "z": 5, "action": "photo"},
        {"x": 2, "y": 0, "z": 5, "actions": ["photo", "yaw"]}, {"x": 3, "y": 0, "z": 0}]}
    paths, photos = missions_from_export([doc])
    assert len(paths) == 1 and paths[0].shape == (4, 3)
    np.testing.assert_allclose(photos, [[1, 0, 5], [2, 0, 5]])
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("uav_0.json", json.dumps(doc))
        zf.writestr("uav_1.json", json.dumps(doc))
    paths, photos = missions_from_export(_json_documents(buf.getvalue()))
    assert len(paths) == 2 and len(photos) == 4


def test_parse_starts_errors_name_the_entry():
    from app.viewer.app import _parse_starts
    from app.viewer.stream import ApiError

    assert _parse_starts("") is None
    assert _parse_starts("1,2,3; 4 5 6") == [[1, 2, 3], [4, 5, 6]]
    with pytest.raises(ApiError, match=r"starts\[1\]"):
        _parse_starts("1,2,3; 4,5")


# ----------------------------------------------------------------------------- with a stub API


@pytest.fixture
def stub_api():
    from tests.browser.stub_api import ServerThread, create_stub_app

    server = ServerThread(create_stub_app(event_dt=0.01, steps=40, drop_every=7))
    yield server
    server.stop()


def test_follow_resumes_with_last_event_id_without_loss_or_duplicates(stub_api):
    client = ApiClient(stub_api.url)
    plan_id = client.create_plan({"planner": "inspection", "structure": {"id": "stub_cylinder"},
                                  "agents": {"count": 2}, "landmarks": {"count": 50}})
    seen = []
    final = client.follow(plan_id, lambda ev: seen.append(ev))
    client.close()
    assert final == "succeeded"
    ids = [int(e.id) for e in seen if e.event == "progress"]
    assert ids == list(range(40))           # every event once, in order, across 6 reconnects
    assert seen[-1].event == "end"


def test_viewer_follows_a_plan_end_to_end(stub_api):
    from app.viewer.app import InspectionViewer
    from tests.browser.stub_api import stub_problem_provider

    viewer = InspectionViewer(stub_api.url, port=0, problem_provider=stub_problem_provider, render_hz=30).start()
    try:
        deadline = time.monotonic() + 20
        while viewer._structure_id() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert viewer._structure_id() == "stub_cylinder"
        viewer._n_agents.value = 2
        viewer._n_landmarks.value = 300
        sc = viewer.scenario_from_gui()
        assert sc["agents"] == {"count": 2} and sc["landmarks"] == {"count": 300}
        assert "vehicle" not in sc                       # unchanged defaults are not sent
        viewer._vehicle_inputs["v_max"][0].value = 5.0
        assert viewer.scenario_from_gui()["vehicle"] == {"v_max": 5.0}
        viewer._run_from_gui()
        while not viewer.state.finished and time.monotonic() < deadline:
            time.sleep(0.05)
        while viewer.state.missions is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        st = viewer.state
        assert st.status == "succeeded" and st.n_agents == 2 and len(st.q) == 300
        viewer.render_once()
        colors = viewer._sent["colors"]
        assert np.mean(np.all(colors == GREEN, axis=1)) > 0.99   # all landmarks done
        assert viewer._nodes["uav_axes"] is not None and "frustum1" in viewer._nodes
        assert st.missions["photos"] is not None and len(st.missions["paths"]) == 2
        assert not viewer._replay.disabled and viewer._replay.max >= st.t_end
        assert not any(b.disabled for b in viewer._export_btns)
        # Replay early in the plan: the cloud turns mostly red again.
        viewer._replay.value = 1.0
        viewer._on_replay_slider()
        viewer.render_once()
        early = viewer._sent["colors"]
        assert np.mean(np.all(early == RED, axis=1)) > 0.5
        p_early, _ = st.frame_at(1.0)
        np.testing.assert_allclose(viewer._nodes["uav_axes"].batched_positions, p_early, atol=1e-4)
        viewer._end_replay()
        viewer.render_once()
        assert np.mean(np.all(viewer._sent["colors"] == GREEN, axis=1)) > 0.99
    finally:
        viewer.stop()


def test_start_viewer_reads_the_app_settings():
    from app.settings import Settings
    from app.viewer.app import start_viewer

    viewer = start_viewer(settings=Settings(port=1, viewer_port=0, host="0.0.0.0"))
    try:
        assert viewer.api.base_url == "http://127.0.0.1:1"
        assert viewer.port > 0
    finally:
        viewer.stop()


def test_optional_fields_are_text_boxes_and_parse_to_numbers():
    from app.viewer.app import _unit_of, changed_values, config_fields
    from app.viewer.stream import ApiError
    from planner.perception.camera import CameraConfig

    fields = {f.name: f for f in config_fields(CameraConfig)}
    assert fields["standoff_m"].optional and fields["standoff_m"].kind is float
    assert not fields["hfov_deg"].optional and fields["image_width_px"].kind is int
    assert "occlusion" in fields and fields["occlusion"].kind is bool
    assert _unit_of(fields["standoff_m"].doc, "standoff_m") == "m"
    assert _unit_of(fields["hfov_deg"].doc, "hfov_deg") == "deg"

    class Box:
        def __init__(self, value):
            self.value = value

    inputs = {"standoff_m": (Box(" 6.5 "), fields["standoff_m"]), "min_distance_m": (Box(""), fields["min_distance_m"]),
              "hfov_deg": (Box(70.0), fields["hfov_deg"]), "vfov_deg": (Box(40.0), fields["vfov_deg"])}
    assert changed_values(inputs, "perception") == {"standoff_m": 6.5, "vfov_deg": 40.0}
    inputs["standoff_m"][0].value = "six"
    with pytest.raises(ApiError, match=r"perception\.standoff_m"):
        changed_values(inputs, "perception")


def test_viewer_shows_a_plan_submitted_by_another_client(stub_api):
    from app.viewer.app import InspectionViewer
    from tests.browser.stub_api import stub_problem_provider

    viewer = InspectionViewer(stub_api.url, port=0, problem_provider=stub_problem_provider, render_hz=30).start()
    other = ApiClient(stub_api.url)
    try:
        deadline = time.monotonic() + 20
        while viewer._structure_id() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        viewer._perception_dd.value = "ellipsoid"
        viewer._perception_inputs["R"][0].value = 3.0
        assert viewer.scenario_from_gui()["perception"] == {"model": "ellipsoid", "R": 3.0}
        plan_id = other.create_plan({"planner": "inspection", "structure": {"id": "stub_cylinder"},
                                     "agents": {"count": 3}, "landmarks": {"count": 120}})
        while not (viewer.state.plan_id == plan_id and viewer.state.finished) and time.monotonic() < deadline:
            time.sleep(0.05)
        st = viewer.state
        assert st.plan_id == plan_id and st.status == "succeeded"
        assert st.n_agents == 3 and len(st.q) == 120 and st.events_seen == 40
        # Unticked, a further plan of another client is left alone.
        viewer._auto_follow.value = False
        second = other.create_plan({"planner": "inspection", "structure": {"id": "stub_cylinder"},
                                    "agents": {"count": 2}, "landmarks": {"count": 50}})
        time.sleep(2.0)
        assert viewer.state.plan_id == plan_id
        other.follow(second, lambda ev: None)
    finally:
        other.close()
        viewer.stop()


# ----------------------------------------------------------------------------- with the real API


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_viewer_on_the_real_api_uploads_plans_and_downloads_every_format(live_server, sinusoid_stl):
    """The GUI's handlers against the real app: upload a structure, run a small plan, show
    its missions, and the download buttons return every export format."""
    from app.viewer.app import EXPORT_FORMATS, InspectionViewer

    server = live_server()
    viewer = InspectionViewer(server.url, port=0, structure_dirs=[server.data_dir / "structures"],
                              render_hz=10).start()
    try:
        _wait(lambda: viewer._structure_id() is not None, 60, "the structure list")
        assert any(label.endswith("(demo)") for label in viewer._structures)

        class Upload:
            name = "my_sinusoid.stl"
            content = sinusoid_stl.read_bytes()

        viewer._do_upload(Upload())
        sid = viewer._structure_id()
        assert not viewer._structures[viewer._structure_dd.value]["builtin"]
        assert viewer._structure_dd.value.startswith("my_sinusoid.stl")
        _wait(lambda: viewer.state.q is not None and viewer._problem is not None
              and abs(viewer._problem.bounds[1, 0] - 10.0) < 1e-6, 60, "the preview of the upload")
        # The slab's underside cannot be photographed within the gimbal's limits: plan on
        # the open demo sheet, whose landmarks all face up.
        viewer._structure_dd.value = "thesis_sinusoid (demo)"
        sid = viewer._structure_id()
        viewer._n_agents.value = 2
        viewer._n_landmarks.value = 20
        viewer._perception_dd.value = "ellipsoid"
        viewer._vehicle_inputs["min_clearance"][0].value = 0.5
        viewer._vehicle_inputs["min_separation"][0].value = 0.5
        viewer._param_inputs["C_star"][0].value = 3.0
        viewer._param_inputs["t_max"][0].value = 60.0
        sc = viewer.scenario_from_gui()
        assert sc["structure"] == {"id": sid} and sc["perception"] == {"model": "ellipsoid"}
        viewer._run_from_gui()
        _wait(lambda: viewer.state.finished and viewer.state.missions is not None, 120, "the plan to finish")
        st = viewer.state
        assert st.status == "succeeded", server.log()
        assert st.n_agents == 2 and len(st.q) == 20 and st.coverage_fraction == 1.0
        assert np.all(st.landmark_colors() == GREEN)
        assert len(st.missions["paths"]) == 2 and st.result["history"]["t"]
        assert not any(b.disabled for b in viewer._export_btns)

        class Tab:
            def __init__(self):
                self.files = []

            def send_file_download(self, name, content, save_immediately=False):
                self.files.append((name, content))

        tab = Tab()
        for fmt in EXPORT_FORMATS:
            viewer._download(fmt, tab)
        assert len(tab.files) == len(EXPORT_FORMATS), viewer._status_md.content
        assert all(len(content) > 50 for _, content in tab.files)
        assert tab.files[EXPORT_FORMATS.index("plan")][0].endswith((".plan", ".zip"))
        # The Compare tab runs the comparison of the same scenario through the API and
        # shows its table and both charts.
        assert viewer._compare_from_gui(poll_s=0.2, timeout_s=300) == "succeeded", server.log()
        report = viewer._compare_md.content
        assert "| orbit |" in report and "| inspection |" in report
        assert [h.label for h in viewer._compare_images] == ["metrics.png", "missed.png"]
    finally:
        viewer.stop()


def test_render_sends_only_what_changed_and_flashes_cloud_accesses():
    """Throttling contract: a render tick with nothing new sends nothing; a new pose moves
    the UAV batch without touching the landmark colours; an access draws a link to the
    cloud node that disappears after the flash."""
    from app.viewer.app import InspectionViewer, SceneProblem
    from tests.browser.stub_api import cylinder_problem

    v, f, q, m, starts = cylinder_problem(200, 2)
    viewer = InspectionViewer("http://127.0.0.1:9", port=0, render_hz=1e-3).start()  # no API, no render thread work
    try:
        viewer._show_problem(SceneProblem("mesh", v, f, None, q, m, starts), reset_camera=True)
        st = PlanState(plan_id="x", origin=viewer._origin.copy(), trail_step=0.1)
        st.set_landmarks(q)
        viewer.state = st
        assert viewer.render_once()                      # first tick: landmarks drawn
        assert not viewer.render_once()                  # nothing new: nothing sent
        colours = viewer._nodes["landmarks"].colors.copy()
        st.apply(_event(1.0, starts + [0, 0, 1.0]))
        assert viewer.render_once()
        np.testing.assert_allclose(viewer._nodes["uav_axes"].batched_positions, st.p, atol=1e-5)
        np.testing.assert_array_equal(viewer._nodes["landmarks"].colors, colours)   # untouched
        st.apply(_event(2.0, starts + [0, 0, 2.0], accesses=[1], coverage=np.ones(200)))
        viewer.render_once()
        assert np.all(viewer._nodes["landmarks"].colors == GREEN)
        link = viewer._nodes["links"].points                  # (1, 2, 3): UAV 1 -> cloud
        assert link.shape == (1, 2, 3)
        np.testing.assert_allclose(link[0, 0], st.p[1], atol=1e-5)
        np.testing.assert_allclose(link[0, 1], viewer._cloud_pos, atol=1e-5)
        st.access_wall[:] -= 10.0                              # the flash is over
        viewer.render_once()
        assert "links" not in viewer._nodes
    finally:
        viewer.stop()
