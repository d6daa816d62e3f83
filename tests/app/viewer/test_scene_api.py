"""The API routes the viewer draws from (app/routers/scene.py) and the typed wire (app/wire.py)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from app.wire import (
    EndEvent,
    EventKind,
    JobState,
    LandmarkSet,
    ProgressEvent,
    StructureGeometry,
    WireError,
    decode_f32,
    encode_f32,
    parse_event,
    structure_warnings,
)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("scene"), viewer=False)
    with TestClient(create_app(settings, start_workers=False), base_url="http://127.0.0.1") as c:
        yield c


def _scenario(count=300, seed=3):
    return {
        "planner": "inspection",
        "structure": {"id": "thesis_sinusoid"},
        "agents": {"count": 2},
        "landmarks": {"count": count, "seed": seed},
    }


def test_plan_landmarks_are_the_planners_own_sampling(client):
    from planner.plan import build_problem
    from planner.scenario import load_scenario

    plan_id = client.post("/api/plans", json=_scenario()).json()["id"]
    assert client.get(f"/api/plans/{plan_id}/scenario").json()["landmarks"]["seed"] == 3
    body = LandmarkSet.model_validate(client.get(f"/api/plans/{plan_id}/landmarks").json())
    q, m, starts = body.arrays()
    # Independent check: the planner's own problem for the same scenario, computed here.
    store_path = client.app.state.store.get_structure("thesis_sinusoid")["path"]
    prob = build_problem(load_scenario(_scenario()), structure_path=store_path)
    assert body.count == 300 and np.allclose(q, prob.q, atol=1e-4) and np.allclose(m, prob.m, atol=1e-6)
    assert starts.shape == (2, 3)
    # A preview of the same scenario (not queued) gives the same landmarks.
    preview = LandmarkSet.model_validate(client.post("/api/scenarios/preview", json=_scenario()).json())
    assert np.array_equal(preview.arrays()[0], q)


def test_preview_refuses_bad_input_naming_the_field(client):
    r = client.post("/api/scenarios/preview", json=_scenario(count=60_000))
    assert r.status_code == 422 and r.json()["detail"].startswith("landmarks.count")
    r = client.post("/api/scenarios/preview", json={**_scenario(), "structure": {"id": "nope"}})
    assert r.status_code == 422 and "structure.id" in r.json()["detail"]
    assert client.get("/api/plans/unknown/landmarks").status_code == 404


def test_structure_geometry_follows_scale_and_warns_below_ground(client):
    plain = StructureGeometry.model_validate(client.get("/api/structures/thesis_sinusoid/geometry").json())
    scaled = StructureGeometry.model_validate(
        client.get("/api/structures/thesis_sinusoid/geometry", params={"scale": 2}).json()
    )
    verts, faces, _ = plain.arrays()
    assert plain.kind == "mesh" and faces.max() < len(verts)
    assert np.allclose(np.ptp(scaled.arrays()[0], axis=0), 2 * np.ptp(verts, axis=0), rtol=1e-5)
    assert client.get("/api/structures/thesis_sinusoid/geometry", params={"up_axis": "x"}).status_code == 422
    # Independent of the loader: a box half below z = 0, and a model in millimetres.
    assert any("below the ground" in w for w in structure_warnings([[0, 0, -5], [10, 10, 5]]))
    assert any("scale 0.001" in w for w in structure_warnings([[0, 0, 0], [5000, 300, 90]]))
    assert structure_warnings([[0, 0, 0], [20, 20, 99]]) == []


def test_wire_accepts_exactly_the_events_the_api_sends():
    assert isinstance(parse_event("end", {"state": "succeeded", "error": None, "summary": {}}), EndEvent)
    ev = parse_event("progress", {"t": 1.5, "agents": [{"id": 0, "p": [0, 0, 1], "n": [1, 0, 0]}], "planner_extra": 4})
    assert isinstance(ev, ProgressEvent) and ev.agents[0].p == [0, 0, 1]
    for kind in ("final", "done", "complete", "completed", "result", "finished", "message"):
        with pytest.raises(WireError):
            parse_event(kind, {"state": "succeeded"})
    with pytest.raises(WireError):
        parse_event("end", {"state": "done"})
    assert [k.value for k in EventKind] == ["state", "progress", "end"]
    assert JobState("cancelled") is JobState.cancelled
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    assert np.array_equal(decode_f32(encode_f32(xyz)), xyz)
    with pytest.raises(WireError):
        decode_f32(encode_f32(xyz)[:-4] + "AA==")


def test_map_tiles_url_is_a_setting_and_empty_means_the_offline_grid(client, tmp_path):
    from pydantic import ValidationError

    assert client.get("/map/config.json").json()["tiles_url"] == ""  # default: the plain grid
    template = "https://tiles.example.org/{z}/{x}/{y}.png"
    settings = Settings(data_dir=tmp_path, viewer=False, map_tiles_url=template)
    with TestClient(create_app(settings, start_workers=False), base_url="http://127.0.0.1") as c:
        assert c.get("/map/config.json").json() == {"tiles_url": template, "token_required": False}
    for bad in ("tiles.example.org/{z}/{x}/{y}.png", "https://tiles.example.org/tile.png", "javascript:{z}{x}{y}"):
        with pytest.raises(ValidationError, match="map_tiles_url"):
            Settings(data_dir=tmp_path, viewer=False, map_tiles_url=bad)
