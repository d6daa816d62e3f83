"""Property-based run of schemathesis over the API's own OpenAPI schema, in-process (ASGI),
token off and token on.

Every operation is called with generated valid and invalid inputs; the checks: no 5xx,
every status code returned is documented for that operation, the content type and the
body match the documented response. Workers are not started (jobs stay queued), so the
run is fast and exercises the HTTP layer only. The token-on server is called with its
token (its schema is itself behind the token) and, for every operation, once without it
(401, documented)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)
from starlette.testclient import TestClient

from app.main import create_app
from app.settings import Settings

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


# The schema is loaded at collection time (schemathesis' pytest fixture loader does not
# support this pytest version), so the app is built here and its lifespan entered by the
# module fixture below.
_DATA = Path(tempfile.mkdtemp(prefix="schemathesis-data-"))
TOKEN = "schemathesis-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# schemathesis' ASGI client names the host "testserver": allow it like a configured name.
_COMMON = dict(viewer=False, max_upload_bytes=64 * 1024, parse_timeout_s=20, allowed_hosts=("testserver",))
APP = create_app(Settings(data_dir=_DATA / "open", **_COMMON), start_workers=False)
APP_TOKEN = create_app(
    Settings(data_dir=_DATA / "token", api_token=TOKEN, auth_failures_max=10**6, **_COMMON), start_workers=False
)
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
schema_token = schemathesis.openapi.from_asgi("/openapi.json", APP_TOKEN, headers=AUTH)


@pytest.fixture(scope="module", autouse=True)
def api_app():
    with TestClient(APP), TestClient(APP_TOKEN):  # runs the lifespans: stores, built-in structures
        yield APP
    shutil.rmtree(_DATA, ignore_errors=True)


@schema.parametrize()
@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_every_operation_conforms_to_its_schema(case):
    case.call_and_validate(checks=CHECKS)


@schema_token.parametrize()
@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_every_operation_conforms_with_the_token_on(case):
    case.call_and_validate(headers=AUTH, checks=CHECKS)
    if case.path != "/api/health" and case.method.upper() == case.operation.method.upper():
        refused = case.call(headers={"Authorization": "Bearer wrong"})
        assert refused.status_code == 401, (case.method, case.path, refused.status_code)


def test_schema_documents_errors_of_every_operation(api_app):
    """Each operation documents 401 and 422 (its inputs are validated) with the error model."""
    doc = api_app.openapi()
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            codes = set(op["responses"])
            if path != "/api/health":
                assert "401" in codes, (method, path)
            if op.get("parameters") or op.get("requestBody"):
                assert "422" in codes, (method, path)
            for code in codes - {"200", "201", "202", "204"}:
                content = op["responses"][code]["content"]["application/json"]["schema"]
                assert content == {"$ref": "#/components/schemas/ErrorResponse"}, (method, path, code)
