"""Issue 20, the API half: hostile requests against a real server under uvicorn.

Every case is answered with a JSON 4xx (or 507) at once, the API process's memory stays
bounded (its RSS is read from /proc before and after), and the server is healthy after:
bodies that used to be accepted and then fail in the worker, export overrides that asked
for hundreds of GiB, exports that run long (in their sandbox child, not in the API), foreign
Host and Origin headers, over-limit bodies with a declared length (drained: the client reads
the 413), server paths in answers, a corrupt job database, a full data disk.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.app.hostile_corpus import _ascii_ply, _tetra
from tests.app.conftest import ROOT, LiveServer, free_port, sinusoid_mesh_bytes, small_scenario, upload, wait_state

TINY_PLY = _ascii_ply(*_tetra(4.0))
RSS_GROWTH_MB = 150  # the API process may warm caches; an export in-process took GBs


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = LiveServer(tmp_path_factory.mktemp("hardening") / "data", max_upload_bytes=str(256 * 1024))
    srv.start()
    with srv.client() as c:
        srv.structure_id = upload(c, name="sinusoid.stl", data=sinusoid_mesh_bytes()).json()["id"]
        srv.plan_id = c.post("/api/plans", json=small_scenario(srv.structure_id, landmarks=10, planner="orbit")).json()[
            "id"
        ]
        wait_state(c, srv.plan_id, "succeeded")
    srv.rss_start = rss_mb(srv.proc.pid)
    yield srv
    srv.stop()


def _clear_error(r: httpx.Response, status: int) -> str:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/json")
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail and "\n" not in detail and "Traceback" not in detail
    return detail


def _healthy(c: httpx.Client) -> None:
    assert c.get("/api/health").json()["status"] == "ok"


def _with(base: dict, section: str, **fields) -> dict:
    body = json.loads(json.dumps(base))
    body.setdefault(section, {}).update(fields)
    return body


def test_bodies_that_used_to_fail_in_the_worker_are_422_at_submission(server):
    base = small_scenario(server.structure_id, landmarks=10)
    no_count = json.loads(json.dumps(base))
    no_count["landmarks"].pop("count")
    cases = {  # the six of the issue, the other planner's section, and derived sizes
        "landmarks.spacing": {**no_count, "landmarks": {"spacing": 1e-9}},
        "perception.model": {**base, "perception": {"r": 1.0, "focal": 3}},
        "structure.scale": _with(base, "structure", scale=1e300),
        "structure.scale ": _with(base, "structure", scale=1e-300),
        "vehicle.v_max": _with(base, "vehicle", v_max=1e308),
        "inspection.dt": _with(base, "inspection", dt=1e-300),
        "orbit": {**base, "orbit": {}},
        # 0.01 m spacing is in the schema's range, but 80 m^2 of surface x 1000^2 (scale) is far too many
        "landmarks.spacing  ": {**_with(no_count, "structure", scale=1000.0), "landmarks": {"spacing": 0.5}},
        "inspection.dt ": _with(base, "inspection", t_max=86_400.0, dt=0.001),
        # a built-in structure, never listed before: its area is known before the spacing cap
        "landmarks.spacing   ": {**no_count, "structure": {"id": "thesis_sinusoid"}, "landmarks": {"spacing": 0.01}},
    }
    with server.client() as c:
        before = c.get("/api/plans").json()["total"]
        for field, body in cases.items():
            t0 = time.monotonic()
            detail = _clear_error(c.post("/api/plans", json=body), 422)
            assert detail.startswith(field.strip()), (field, detail)
            assert time.monotonic() - t0 < 30, field  # at submission, not after a worker ran
        compare = {"scenario": {**no_count, "landmarks": {"spacing": 1e-9}}, "planners": ["inspection", "orbit"]}
        assert _clear_error(c.post("/api/compares", json=compare), 422).startswith("landmarks.spacing")
        assert c.get("/api/plans").json()["total"] == before  # nothing was queued
        _healthy(c)


def test_export_overrides_that_asked_for_gigabytes_are_422_at_once(server):
    with server.client() as c:
        for field, value in (("max_leg_length", 1e-6), ("clearance_step", 1e-9), ("separation_dt", 1e-9)):
            t0 = time.monotonic()
            r = c.get(f"/api/plans/{server.plan_id}/export/csv", params={"mission": json.dumps({field: value})})
            assert _clear_error(r, 422).startswith(f"mission.{field}")
            assert time.monotonic() - t0 < 5  # validated by the API, no export child started
            r = c.get(f"/api/plans/{server.plan_id}/missions/summary", params={"mission": json.dumps({field: value})})
            assert _clear_error(r, 422).startswith(f"mission.{field}")
        _healthy(c)
    assert rss_mb(server.proc.pid) - server.rss_start < RSS_GROWTH_MB


def test_exports_run_in_a_child_cached_by_content_and_health_stays_responsive(server):
    exports = server.data_dir / "exports"
    heavy = {"clearance_step": 0.01, "separation_dt": 0.01}
    variants = [{**heavy, "altitude_max": 60 + i} for i in range(4)]
    health_s, stop = [], time.monotonic() + 600

    def poll_health():
        with server.client(timeout=10) as c:
            while time.monotonic() < stop:
                t0 = time.monotonic()
                assert c.get("/api/health").status_code == 200
                health_s.append(time.monotonic() - t0)
                time.sleep(0.05)

    def export(mission):
        with server.client(timeout=300) as c:
            return c.get(f"/api/plans/{server.plan_id}/export/csv", params={"mission": json.dumps(mission)})

    with cf.ThreadPoolExecutor(6) as pool:
        poller = pool.submit(poll_health)
        answers = list(pool.map(export, variants))
        stop = time.monotonic()
        poller.result()
    assert [r.status_code for r in answers] == [200] * 4, [r.text[:200] for r in answers]
    assert len(health_s) >= 5 and max(health_s) < 2.0, max(health_s)  # the exports ran elsewhere
    assert rss_mb(server.proc.pid) - server.rss_start < RSS_GROWTH_MB
    folders = sorted(p.name for p in exports.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(folders) == 4
    # The same request again is served from the cache (no new folder, the same bytes).
    again = export(variants[0])
    assert again.content == answers[0].content
    assert sorted(p.name for p in exports.iterdir() if p.is_dir() and not p.name.startswith(".")) == folders


def test_export_over_its_budget_fails_with_the_reason_and_is_remembered(tmp_path):
    # 0.2 s: less than the export child needs to start and import the export stack, whatever
    # the export (the small orbit plan's CSV now takes less than the 1.5 s this test used).
    srv = LiveServer(tmp_path / "data", export_timeout_s="0.2", export_failure_ttl_s="60").start()
    try:
        with srv.client() as c:
            sid = upload(c, name="sinusoid.stl", data=sinusoid_mesh_bytes()).json()["id"]
            pid = c.post("/api/plans", json=small_scenario(sid, landmarks=10, planner="orbit")).json()["id"]
            wait_state(c, pid, "succeeded")
            first = _clear_error(c.get(f"/api/plans/{pid}/export/csv"), 409)
            assert first.startswith("the export exceeded this server's budget"), first
            _healthy(c)
            t0 = time.monotonic()
            assert _clear_error(c.get(f"/api/plans/{pid}/export/csv"), 409) == first
            assert time.monotonic() - t0 < 1.0  # remembered, not recomputed
            assert len(list((srv.data_dir / "exports").glob("*.failed.json"))) == 1
            assert _clear_error(c.get(f"/api/plans/{pid}/missions/summary"), 409).startswith("the export exceeded")
    finally:
        srv.stop()


def test_export_cache_evicts_the_least_recently_used_beyond_its_cap(tmp_path):
    from app.export_worker import ExportCache
    from app.settings import Settings

    cache = ExportCache(Settings(data_dir=tmp_path, export_cache_mb=1))
    cache.root.mkdir(parents=True)
    for i, name in enumerate(("old", "mid", "new")):
        folder = cache.root / name
        folder.mkdir()
        (folder / "a.csv").write_bytes(b"x" * 400_000)
        os.utime(folder, (1000 + i, 1000 + i))
    (cache.root / "stale.failed.json").write_text("{}")
    os.utime(cache.root / "stale.failed.json", (1, 1))
    assert cache.evict(keep="old") == 1  # 1.2 MB > 1 MiB: the oldest not in use goes
    assert sorted(p.name for p in cache.root.iterdir()) == ["new", "old"]


def test_foreign_host_and_origin_are_refused_and_headers_are_set(server):
    with server.client() as c:
        assert "not served here" in _clear_error(c.get("/api/health", headers={"Host": "rebound.example"}), 400)
        assert c.get("/api/health", headers={"Host": f"localhost:{server.port}"}).status_code == 200
        evil = {"Origin": "http://evil.example"}
        detail = _clear_error(c.post(f"/api/plans/{server.plan_id}/cancel", headers=evil), 403)
        assert detail.startswith("cross-site request refused")
        r = c.post("/api/structures", files={"file": ("x.stl", sinusoid_mesh_bytes())}, headers=evil)
        _clear_error(r, 403)
        r = c.post("/api/plans", json=small_scenario(server.structure_id), headers={"Sec-Fetch-Site": "cross-site"})
        _clear_error(r, 403)
        # Same origin (the landing page) is fine.
        r = c.post(f"/api/plans/{server.plan_id}/cancel", headers={"Origin": f"http://127.0.0.1:{server.port}"})
        assert r.status_code == 409  # it already ended: the request reached the route
        page, api = c.get("/"), c.get("/api/plans")
        for r in (page, api):
            assert r.headers["x-content-type-options"] == "nosniff" and r.headers["x-frame-options"] == "DENY"
            assert "frame-ancestors 'none'" in r.headers["content-security-policy"]
        assert api.headers["content-security-policy"].startswith("default-src 'none'")
        assert len([s for s in c.get("/api/structures").json()["items"] if not s["builtin"]]) == 1


def _raw_post(port: int, path: str, headers: dict, body: bytes) -> bytes:
    """Send the whole declared body first (as most clients do), then read the answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        head = f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: {len(body)}\r\n"
        head += "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
        s.sendall(head.encode() + body)
        s.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
        return data


def test_over_limit_bodies_with_a_declared_length_are_drained_so_the_client_reads_413(server):
    answer = _raw_post(server.port, "/api/plans", {"Content-Type": "application/json"}, b" " * (8 * 1024 * 1024))
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    assert b"the limit is" in answer
    boundary = "b0undary"
    body = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.stl"\r\n\r\n'.encode()
        + b"0" * (8 * 1024 * 1024)
        + f"\r\n--{boundary}--\r\n".encode()
    )
    answer = _raw_post(
        server.port, "/api/structures", {"Content-Type": f"multipart/form-data; boundary={boundary}"}, body
    )
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    with server.client() as c:
        _healthy(c)


def test_no_answer_carries_a_server_path(server):
    with server.client() as c:
        pid, sid = server.plan_id, server.structure_id
        urls = [
            "/api/plans",
            f"/api/plans/{pid}",
            f"/api/plans/{pid}/result",
            f"/api/plans/{pid}/missions/summary",
            f"/api/plans/{pid}/waypoints",
            f"/api/plans/{pid}/scenario",
            f"/api/plans/{pid}/landmarks",
            f"/api/plans/{pid}/export/json",
            "/api/structures",
            f"/api/structures/{sid}",
            "/api/structures/thesis_sinusoid",
            "/api/health",
            "/api/schema",
            "/config.json",
            "/api/plans/nope",
        ]
        texts = [c.get(u).text for u in urls]
    for url, text in zip(urls, texts):
        for secret in (str(server.data_dir), str(ROOT), "/tmp/"):
            assert secret not in text, (url, secret)


def _uvicorn(data_dir: Path, port: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory", "--port", str(port), *extra]


def _env(data_dir: Path, port: int) -> dict:
    return {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "INSPECTION_PLANNER_DATA_DIR": str(data_dir),
        "INSPECTION_PLANNER_PORT": str(port),
        "INSPECTION_PLANNER_VIEWER": "false",
    }


def test_corrupt_database_is_named_in_one_line_and_serve_recover_moves_it_aside(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "jobs.sqlite3").write_bytes(b"SQLite format 3\x00" + os.urandom(8192))
    port = free_port()
    served = subprocess.run(_uvicorn(data, port), env=_env(data, port), capture_output=True, text=True, timeout=60)
    assert served.returncode != 0
    assert "Traceback" not in served.stderr and "jobs.sqlite3 is corrupt" in served.stderr, served.stderr
    cli = [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--data-dir", str(data)]
    served = subprocess.run(cli, env=_env(data, port), capture_output=True, text=True, timeout=60)
    lines = served.stderr.strip().splitlines()
    assert served.returncode != 0 and len(lines) == 1 and lines[0].startswith("error: the job database"), lines
    assert "--recover" in lines[0] and str(data / "jobs.sqlite3") in lines[0]
    proc = subprocess.Popen([*cli, "--recover"], env=_env(data, port), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.3)
        else:
            raise AssertionError("serve --recover did not come up")
        assert len(list(data.glob("jobs.sqlite3.corrupt-*"))) == 1
        assert httpx.get(f"http://127.0.0.1:{port}/api/plans", timeout=5).json()["total"] == 0
    finally:
        proc.terminate()
        proc.wait(30)


def _unshare_available() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt"], capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _unshare_available(), reason="needs unprivileged user+mount namespaces (unshare -rm)")
def test_full_disk_is_507_with_a_clear_message_and_the_server_recovers(tmp_path):
    """The data directory is a 6 MB tmpfs (1 MB of it the disk reserve) in the server's own mount namespace: a real ENOSPC."""
    data = tmp_path / "data"
    data.mkdir()
    port = free_port()
    inner = " ".join(_uvicorn(data, port, "--host", "127.0.0.1", "--log-level", "warning"))
    env = {
        **_env(data, port),
        "INSPECTION_PLANNER_MAX_UPLOAD_BYTES": str(512 * 1024),
        "INSPECTION_PLANNER_WORKERS": "1",
        "INSPECTION_PLANNER_DISK_RESERVE_MB": "1",
    }
    log = open(tmp_path / "server.log", "wb")
    proc = subprocess.Popen(
        ["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=6m tmpfs {data} && exec {inner}"],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        cwd=ROOT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/api/health", timeout=2).json()["workers"] == 1:
                    break
            except httpx.HTTPError:
                time.sleep(0.3)
        with httpx.Client(base_url=url, timeout=60) as c:
            small = sinusoid_mesh_bytes()
            sid = upload(c, name="s.stl", data=small).json()["id"]
            # Identical bytes are stored again each time (parsed once): fill with 276 kB files; a
            # plan then finds too little room for its ~1 MB result; 36 kB and single-page files
            # then leave not one page for the next submission.
            big = ("big.stl", sinusoid_mesh_bytes(res=300))
            fills = (big, big, ("s.stl", small), ("t.ply", TINY_PLY))  # again after the reserve is released
            for step, (name, blob) in enumerate(fills):
                for _ in range(400):
                    r = upload(c, name=name, data=blob)
                    if r.status_code != 201:
                        break
                detail = _clear_error(r, 507)
                assert detail.startswith("disk full: the "), detail  # the upload, or its record
                assert "data disk" in detail and str(data) not in detail
                if step == 0:  # < 276 kB left: the job cannot store its result
                    r = c.post("/api/plans", json=small_scenario(sid, landmarks=20, t_max=300.0, C_star=1e6))
                    if r.status_code == 202:
                        job = wait_state(c, r.json()["id"], {"failed", "succeeded"}, timeout=120)
                        assert job["state"] == "failed" and job["error"].startswith("disk full: the "), job
                        assert "data disk" in job["error"]
                    else:
                        assert _clear_error(r, 507).startswith("disk full")
            r = c.post("/api/plans", json=small_scenario(sid, landmarks=10, planner="orbit"))
            assert _clear_error(r, 507).startswith("disk full")
            assert c.get("/api/health").json()["status"] == "ok"
            # Free the space (delete uploads through the API): the server works again.
            for s in c.get("/api/structures").json()["items"]:
                if not s["builtin"] and s["id"] != sid:
                    assert c.delete(f"/api/structures/{s['id']}").status_code == 204
            r = c.post("/api/plans", json=small_scenario(sid, landmarks=10, planner="orbit"))
            assert r.status_code == 202, r.text
            plan = r.json()["id"]
            assert wait_state(c, plan, {"failed", "succeeded"}, timeout=120)["state"] == "succeeded"
    finally:
        proc.terminate()
        proc.wait(30)
        log.close()


def test_viewer_websocket_refuses_foreign_origins_and_hosts(tmp_path):
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    port = free_port()
    srv = LiveServer(tmp_path / "data", viewer="true", viewer_port=str(port)).start()
    url = f"ws://127.0.0.1:{port}/"
    proto = [f"viser-v{viser.__version__}"]
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the viewer starts beside the API
            try:
                httpx.get(f"http://127.0.0.1:{port}/", timeout=2)
                break
            except httpx.HTTPError:
                time.sleep(0.3)
        for headers, status in (({"Origin": "http://evil.example"}, 403), ({"Host": "rebound.example"}, 400)):
            with pytest.raises(InvalidStatus) as refused:
                connect(url, additional_headers=headers, subprotocols=proto, open_timeout=10).close()
            assert refused.value.response.status_code == status
        assert httpx.get(f"http://127.0.0.1:{port}/", headers={"Host": "rebound.example"}).status_code == 400
        with connect(url, origin=f"http://127.0.0.1:{port}", subprotocols=proto, open_timeout=10) as ws:
            assert ws.recv(timeout=10)  # the viewer's own page is served the scene
    finally:
        srv.stop()
