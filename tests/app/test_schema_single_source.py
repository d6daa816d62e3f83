"""Every parameter is declared once (planner/schema.py): the OpenAPI document, the CLI's
``params`` help, ``GET /api/schema`` and the viewer's forms built from it show the same unit
and bounds for every field, and an out-of-range value of any field of a plan request is a 422
naming it -- at submission, before anything is queued."""

from __future__ import annotations

import contextlib
import io
import math
import re
import shutil
import tempfile
from pathlib import Path

import pytest
from starlette.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from app.viewer.panel import form_fields
from planner import cli
from planner.schema import FieldSpec, field_specs, specs_from_json_schema
from planner.sections import PERCEPTION_SECTIONS, PLANNERS, all_sections

SECTIONS = all_sections()
# Section path -> the component name of its request model in the OpenAPI document.
OPENAPI_NAMES = {
    "structure": "StructureRef",
    "agents": "Agents",
    "landmarks": "Landmarks",
    "vehicle": "VehicleLimits",
    **{f"perception[{m}]": f"{m.capitalize()}Perception" for m in PERCEPTION_SECTIONS},
    **{p: f"{p.capitalize()}Section" for p in PLANNERS},
}


@pytest.fixture(scope="module")
def client():
    data = Path(tempfile.mkdtemp(prefix="single-source-"))
    app = create_app(Settings(data_dir=data, viewer=False), start_workers=False)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c
    shutil.rmtree(data, ignore_errors=True)


def _key(spec: FieldSpec) -> tuple:
    return (spec.name, spec.unit, spec.minimum, spec.maximum, spec.exclusive_minimum, spec.exclusive_maximum)


def _openapi_specs(doc: dict, component: str) -> dict[str, FieldSpec]:
    schemas = doc["components"]["schemas"]
    schema = schemas[component]
    return {s.name: s for s in specs_from_json_schema(schema)}


def test_openapi_schema_endpoint_and_cli_help_agree_on_every_field(client):
    doc = client.get("/openapi.json").json()
    served = client.get("/api/schema").json()["sections"]
    assert set(served) == set(SECTIONS)
    for section, cls in SECTIONS.items():
        declared = {s.name: s for s in field_specs(cls)}
        over_http = {s.name: s for s in specs_from_json_schema(served[section])}
        assert {k: _key(v) for k, v in over_http.items()} == {k: _key(v) for k, v in declared.items()}, section
        if section in OPENAPI_NAMES:
            documented = _openapi_specs(doc, OPENAPI_NAMES[section])
            expected = {k: _key(v) for k, v in declared.items() if not (section == "structure" and k == "path")}
            assert {k: _key(v) for k, v in documented.items() if k != "model"} == expected, section
        # The viewer's form, built from the schema it read over HTTP.
        for field in form_fields(served[section]):
            spec = declared[field.name]
            assert (field.unit, field.minimum, field.maximum, field.exclusive_minimum, field.exclusive_maximum) == (
                spec.unit,
                spec.minimum,
                spec.maximum,
                spec.exclusive_minimum,
                spec.exclusive_maximum,
            ), (section, field)
            assert field.label == spec.label and field.help == spec.help
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert cli.main(["params", section]) == 0
        help_lines = {re.match(r"\s+(\w+)", line).group(1): line for line in out.getvalue().splitlines()[1:]}
        for name, spec in declared.items():
            line = help_lines[name]
            if spec.unit:
                assert f"[{spec.unit}]" in line, (section, name, line)
            if spec.range_text():
                assert spec.range_text() in line, (section, name, line)


LIST_OF_POINTS = ("starts", "start_directions")
PAIRS = ("height_band", "grid")


def _bad_value(spec: FieldSpec):
    """A value just outside the field's range, in the field's shape."""
    if spec.maximum is not None:
        x = spec.maximum * 10 + 1 if spec.maximum > 0 else spec.maximum + 1
    else:
        x = spec.minimum - (abs(spec.minimum) * 10 + 1)
    if spec.type == "integer" or spec.name == "grid":
        x = int(math.copysign(math.ceil(abs(x)), x))
    if spec.type != "array":
        return x
    if spec.name in LIST_OF_POINTS:
        return [[x, x, x]]
    return [x, x] if spec.name in PAIRS else [x, x, x]


def _request_cases():
    for section, cls in SECTIONS.items():
        if section == "mission":
            continue  # export overrides, not part of a plan request (see tests/app/test_hostile_inputs.py)
        for spec in field_specs(cls):
            if spec.minimum is None and spec.maximum is None:
                continue
            yield section, spec


@pytest.mark.parametrize("section, spec", list(_request_cases()), ids=lambda v: getattr(v, "name", v))
def test_an_out_of_range_field_is_a_422_naming_it(client, section, spec):
    body = {"planner": "inspection", "structure": {"id": "thesis_sinusoid"}}
    if section.startswith("perception["):
        model = section[len("perception[") : -1]
        body["perception"] = {"model": model, spec.name: _bad_value(spec)}
        where = f"perception.{spec.name}"
    elif section in PLANNERS:
        body["planner"] = section
        body[section] = {spec.name: _bad_value(spec)}
        where = f"{section}.{spec.name}"
    else:
        body[section] = {spec.name: _bad_value(spec), **({"id": "thesis_sinusoid"} if section == "structure" else {})}
        if section == "structure" and spec.name == "id":
            return
        where = f"{section}.{spec.name}"
    r = client.post("/api/plans", json=body)
    assert r.status_code == 422, (where, r.text)
    assert r.json()["detail"].startswith(where), (where, r.json())
    assert client.get("/api/plans").json()["total"] == 0  # nothing was queued
