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
        Settings(data_dir=tmp_path_factory.mktemp("access"), viewer=False, api_token=TOKEN), start_workers=False
    )
    with TestClient(app) as c:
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
