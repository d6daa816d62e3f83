"""Access (issue 8): with an API token configured, every API route except health answers
401 without it (checked over the whole OpenAPI schema, so a new route cannot forget it)."""

from __future__ import annotations

import re

import pytest
from starlette.testclient import TestClient

from app.main import create_app
from app.settings import Settings

TOKEN = "t0k3n-for-tests"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(
        # The throttle is tested on its own below; here every route is probed with wrong tokens.
        Settings(data_dir=tmp_path_factory.mktemp("access"), viewer=False, api_token=TOKEN, auth_failures_max=10**6),
        start_workers=False,
    )
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c


def _operations(client):
    for path, ops in client.app.openapi()["paths"].items():
        for method in ops:
            # Fill path parameters with values their patterns accept.
            url = re.sub(r"\{fmt\}", "json", path)
            url = re.sub(r"\{name\}", "result.json", url)
            url = re.sub(r"\{[a-z_]+\}", "thesis_sinusoid", url)
            yield method.upper(), path, url


def test_every_route_but_health_requires_the_token(client):
    ops = list(_operations(client))
    assert len(ops) >= 15
    for method, path, url in ops:
        r = client.request(method, url)
        if path == "/api/health":
            assert r.status_code == 200
            continue
        assert r.status_code == 401, (method, path, r.status_code, r.text)
        assert r.json() == {"detail": "missing or invalid API token"}
        assert r.headers["www-authenticate"] == "Bearer"
        wrong = client.request(method, url, headers={"Authorization": "Bearer " + TOKEN[:-1] + "X"})
        assert wrong.status_code == 401, (method, path)


def test_the_token_opens_the_routes(client):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert client.get("/api/structures", headers=auth).status_code == 200
    assert client.get("/api/plans", headers=auth).status_code == 200
    assert client.get("/api/plans/nope", headers=auth).status_code == 404
    assert client.get("/api/structures", headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401
    # The landing page and its config are public and reveal only whether a token is needed.
    assert client.get("/config.json").json()["token_required"] is True


def test_serving_beyond_loopback_warns_about_what_is_exposed(tmp_path):
    from app.main import exposure_warnings

    assert exposure_warnings(Settings(data_dir=tmp_path)) == []  # loopback: nothing exposed
    lines = exposure_warnings(Settings(data_dir=tmp_path, host="0.0.0.0"))
    assert len(lines) == 2 and "without a token" in lines[0] and "viewer" in lines[1]
    lines = exposure_warnings(Settings(data_dir=tmp_path, host="0.0.0.0", api_token="x", viewer=False))
    assert lines == []


def test_docs_and_schema_need_the_token_too(client):
    for url in ("/docs", "/openapi.json"):
        r = client.get(url)
        assert r.status_code == 401 and r.json() == {"detail": "missing or invalid API token"}, url
        assert client.get(url, params={"token": TOKEN[:-1] + "X"}).status_code == 401
    assert client.get("/openapi.json", headers={"Authorization": f"Bearer {TOKEN}"}).json()["paths"]
    page = client.get("/docs", params={"token": TOKEN})
    assert page.status_code == 200 and f"/openapi.json?token={TOKEN}" in page.text  # the UI fetches it so
    assert client.get("/openapi.json", params={"token": TOKEN}).status_code == 200


def test_docs_stay_public_when_configured(tmp_path):
    app = create_app(
        Settings(data_dir=tmp_path, viewer=False, api_token=TOKEN, protect_docs=False), start_workers=False
    )
    with TestClient(app, base_url="http://127.0.0.1") as c:
        assert c.get("/openapi.json").status_code == 200 and c.get("/docs").status_code == 200
        assert c.get("/api/plans").status_code == 401


def test_failed_tokens_are_throttled_per_address(tmp_path):
    app = create_app(
        Settings(data_dir=tmp_path, viewer=False, api_token=TOKEN, auth_failures_max=3, auth_window_s=60),
        start_workers=False,
    )
    wrong = {"Authorization": "Bearer guess"}
    with TestClient(app, base_url="http://127.0.0.1") as c:
        assert [c.get("/api/plans", headers=wrong).status_code for _ in range(3)] == [401, 401, 401]
        r = c.get("/api/plans", headers=wrong)
        assert r.status_code == 429 and 1 <= int(r.headers["retry-after"]) <= 61, r.text
        assert "too many failed token attempts" in r.json()["detail"]
        # During the lock-out the right token is not evaluated either (no oracle for guesses) ...
        assert c.get("/api/plans", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 429
        assert c.get("/docs", params={"token": TOKEN}).status_code == 429
        assert c.get("/api/health").status_code == 200  # ... and health never needs the token
