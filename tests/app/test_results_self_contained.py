"""A plan folder is self-contained: it carries its landmarks and names its structure by id;
result.json and compare.json hold no path of the server's file system, and exports still
find the structure (through the store)."""

from __future__ import annotations

import io
import json

import numpy as np

from tests.app.conftest import small_scenario, upload, wait_state


def _strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _strings(k)
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)


def _no_server_paths(doc: dict, data_dir) -> None:
    roots = {str(data_dir), str(data_dir.resolve()), "/work", "/tmp", "/root", "/home"}
    leaked = [s for s in _strings(doc) if s.startswith("/") or any(r in s for r in roots)]
    assert not leaked, leaked


def test_plan_result_names_the_structure_by_id_and_carries_landmarks(live_server, sinusoid_stl):
    server = live_server()
    with server.client() as c:
        sid = upload(c, sinusoid_stl).json()["id"]
        plan = c.post("/api/plans", json=small_scenario(sid, landmarks=12)).json()["id"]
        wait_state(c, plan, "succeeded")
        result = c.get(f"/api/plans/{plan}/result").json()
        _no_server_paths(result, server.data_dir)
        assert result["scenario"]["structure"]["id"] == sid and "structure_file" not in result
        assert result["landmarks_file"] == "landmarks.npz"
        folder = server.data_dir / "results" / plan
        with np.load(folder / "landmarks.npz") as z:
            assert z["q"].shape == (result["n_landmarks"], 3) and z["m"].shape == z["q"].shape
            assert np.allclose(np.linalg.norm(z["m"], axis=1), 1.0)
        # The export finds the structure through the store (clearance is checked against it).
        r = c.get(f"/api/plans/{plan}/export/json")
        assert r.status_code == 200, r.text
        missions = json.load(io.BytesIO(r.content)) if r.content[:1] == b"{" else None
        assert missions is None or missions
        # The pre-flight summary, per UAV and sortie, from the same stored structure.
        r = c.get(f"/api/plans/{plan}/missions/summary", params={"fmt": "plan", "firmware": "px4"})
        assert r.status_code == 200, r.text
        summary = r.json()
        _no_server_paths(summary, server.data_dir)
        sorties = [s for uav in summary["uavs"] for s in uav["sorties"]]
        assert sorties and all(s["flight_time_s"] > 0 and s["min_clearance_m"] >= 0.5 - 0.05 for s in sorties)

        cmp = c.post(
            "/api/compares",
            json={"scenario": small_scenario(sid, landmarks=12, planner="orbit"), "planners": ["orbit"]},
        ).json()["id"]
        wait_state(c, cmp, "succeeded")
        compare = c.get(f"/api/compares/{cmp}/result").json()
        _no_server_paths(compare, server.data_dir)
