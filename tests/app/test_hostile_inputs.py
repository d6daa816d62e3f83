"""Issue 8 corpus: hostile and broken inputs against the API (real server under uvicorn)
and the CLI. Each is answered with a clear JSON 4xx (CLI: non-zero exit, one line) while
the server keeps serving, and nothing stored before is lost or changed."""

from __future__ import annotations

import json
import math

import httpx
import pytest

from planner.cli import main as cli_main
from tests.app.conftest import LiveServer, small_scenario, upload, wait_state
from tests.app.hostile_corpus import CORPUS, _ascii_ply, _tetra

LIMIT = 256 * 1024  # upload limit of the test server
GOOD_PLY = _ascii_ply(*_tetra(4.0))
CASES = sorted(CORPUS)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("hostile") / "data", max_upload_bytes=str(LIMIT))
    srv.start()
    with srv.client() as c:
        sid = upload(c, name="good.ply", data=GOOD_PLY).json()["id"]
        plan = c.post("/api/plans", json=small_scenario(sid, landmarks=10, planner="orbit")).json()["id"]
        wait_state(c, plan, "succeeded")
        srv.baseline = _snapshot(c)
        srv.structure_id, srv.plan_id = sid, plan
    yield srv
    srv.stop()


def _snapshot(c: httpx.Client) -> dict:
    """What must not change: listings, the stored file, the result."""
    structures = c.get("/api/structures").json()["items"]
    plans = c.get("/api/plans").json()["items"]
    uploaded = [s for s in structures if not s["builtin"]]
    return {
        "structures": structures,
        "plans": [(p["id"], p["state"], p["summary"]) for p in plans],
        "files": [c.get(f"/api/structures/{s['id']}/file").content for s in uploaded],
        "results": [c.get(f"/api/plans/{p['id']}/result").content for p in plans if p["state"] == "succeeded"],
    }


def _assert_clear_error(r: httpx.Response, status: int) -> str:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/json")
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail and "\n" not in detail and "Traceback" not in detail
    return detail


@pytest.mark.parametrize("case", CASES)
def test_hostile_upload_is_refused(server, case):
    name, data, status = CORPUS[case]
    with server.client() as c:
        detail = _assert_clear_error(upload(c, name=name, data=data), status)
        assert "/data/" not in detail and "structure." not in detail.split(":")[0]  # no server paths
        assert c.get("/api/health").json()["status"] == "ok"


@pytest.mark.parametrize("case", CASES)
def test_hostile_file_cli_info_fails_with_one_line(tmp_path, capsys, case):
    name, data, _ = CORPUS[case]
    path = tmp_path / name.replace("/", "_").lstrip(".")
    path.write_bytes(data)
    code = cli_main(["info", str(path)])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and err.startswith("error:"), err


def test_body_over_the_limit_with_content_length(server):
    with server.client() as c:
        detail = _assert_clear_error(upload(c, name="big.ply", data=b"ply\n" + b"0" * (LIMIT + 100_000)), 413)
        assert str(LIMIT) in detail
        # A JSON body over the request limit (1 MiB) is refused before it is parsed.
        r = c.post(
            "/api/plans",
            content=b'{"planner": "' + b"x" * (2 << 20) + b'"}',
            headers={"content-type": "application/json"},
        )
        _assert_clear_error(r, 413)


def test_body_over_the_limit_chunked(server):
    boundary = "hostileboundary"

    def body():
        yield (
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.stl"\r\n'
            f"Content-Type: application/octet-stream\r\n\r\n"
        ).encode()
        for _ in range(2 * LIMIT // 65536 + 2):
            yield b"\0" * 65536
        yield f"\r\n--{boundary}--\r\n".encode()

    with server.client() as c:
        r = c.post(
            "/api/structures", content=body(), headers={"content-type": f"multipart/form-data; boundary={boundary}"}
        )
        assert "content-length" not in {k.lower() for k in r.request.headers}  # really chunked
        _assert_clear_error(r, 413)

        def json_body():
            yield b'{"planner": "'
            for _ in range(40):
                yield b"x" * 65536
            yield b'"}'

        r = c.post("/api/plans", content=json_body(), headers={"content-type": "application/json"})
        _assert_clear_error(r, 413)


@pytest.mark.parametrize(
    "filename",
    ["../../etc/passwd.ply", "/etc/passwd.ply", "evil\x00name.ply", "C:\\Windows\\system32\\x.ply", "a" * 300 + ".ply"],
)
def test_path_tricks_in_the_filename_stay_metadata(server, filename):
    with server.client() as c:
        r = upload(c, name=filename, data=GOOD_PLY)
        assert r.status_code == 201, r.text
        info = r.json()
        assert info["id"].startswith("s-")
        shown = info["filename"]
        assert shown.endswith(".ply") and len(shown) <= 128
        assert not set("/\\\x00") & set(shown) and not shown.startswith(".")
        stored = list((server.data_dir / "structures" / info["id"]).iterdir())
        assert [p.name for p in stored] == ["structure.ply"]  # stored under the server's name only
        assert c.delete(f"/api/structures/{info['id']}").status_code == 204


def _scenario_cases(sid: str) -> dict[str, tuple[object, str]]:
    base = small_scenario(sid, landmarks=10, planner="orbit")
    return {
        "wrong type (agents.count a string)": ({**base, "agents": {"count": "three"}}, "agents.count"),
        "wrong type (landmarks a list)": ({**base, "landmarks": [1, 2]}, "landmarks"),
        "missing planner": ({k: v for k, v in base.items() if k != "planner"}, "planner"),
        "missing structure": ({k: v for k, v in base.items() if k != "structure"}, "structure"),
        "NaN coordinate": ({**base, "agents": {"starts": [[math.nan, 0, 0]]}}, "agents.starts"),
        "Infinity parameter": ({**base, "vehicle": {"v_max": math.inf}}, "vehicle.v_max"),
        "negative count": ({**base, "agents": {"count": -2}}, "agents.count"),
        "negative landmarks": ({**base, "landmarks": {"count": -5}}, "landmarks.count"),
        "10^6 UAVs": ({**base, "agents": {"count": 10**6}}, "agents.count"),
        "unknown field": ({**base, "teleport": True}, "teleport"),
        "not an object": ([1, 2, 3], "body"),
    }


def test_hostile_scenarios_are_refused_by_the_api(server):
    with server.client() as c:
        for case, (body, field) in _scenario_cases(server.structure_id).items():
            raw = json.dumps(body, allow_nan=True)  # NaN / Infinity tokens as a careless client sends them
            r = c.post("/api/plans", content=raw, headers={"content-type": "application/json"})
            detail = _assert_clear_error(r, 422)
            assert detail.startswith(field), (case, detail)


def test_hostile_scenarios_are_refused_by_the_cli(tmp_path, capsys):
    path = tmp_path / "good.ply"
    path.write_bytes(GOOD_PLY)
    for case, (body, field) in _scenario_cases("x").items():
        if isinstance(body, dict) and "structure" in body:
            body = {**body, "structure": {"path": str(path)}}
        scenario = tmp_path / "scenario.json"
        scenario.write_text(json.dumps(body, allow_nan=True))
        code = cli_main(["plan", str(scenario), "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err.strip()
        assert code != 0, case
        assert len(err.splitlines()) == 1 and err.startswith("error:"), (case, err)
        # The CLI's JSON reader already refuses NaN / Infinity tokens (it names them).
        named = field.split(".")[0] in err or (
            case in ("NaN coordinate", "Infinity parameter") and ("NaN" in err or "Infinity" in err)
        )
        assert named or case == "not an object", (case, err)
        assert not (tmp_path / "out" / "result.json").exists()


def test_export_that_violates_a_safety_rule_is_refused(server):
    with server.client() as c:
        r = c.get(
            f"/api/plans/{server.plan_id}/export/plan",
            params={"home": "59.35,18.07,20", "mission": json.dumps({"altitude_min": 0.5, "altitude_max": 1.5})},
        )
        detail = _assert_clear_error(r, 409)
        assert detail.startswith("the plan cannot be exported safely") and "altitude" in detail
        r = c.get(f"/api/plans/{server.plan_id}/export/json", params={"mission": "{not json"})
        assert _assert_clear_error(r, 422).startswith("mission")
        r = c.get(f"/api/plans/{server.plan_id}/export/json", params={"mission": json.dumps({"warp": 9})})
        assert _assert_clear_error(r, 422).startswith("mission.warp")
        assert not any((server.data_dir / "exports").rglob("*.plan"))  # nothing half-written


def test_zz_nothing_stored_was_lost_or_changed(server):
    """Runs last in this module: the corpus left every earlier structure, plan and result as it was."""
    with server.client() as c:
        now, before = _snapshot(c), server.baseline
        assert now["plans"] == before["plans"] and now["results"] == before["results"]
        # Every earlier structure is still there, unchanged (an accepted parser gap may add one).
        assert [s for s in now["structures"] if s in before["structures"]] == before["structures"]
        assert now["files"][: len(before["files"])] == before["files"]
        assert c.get("/api/health").json()["status"] == "ok"
