"""The one declarative schema: every section field has a type, help and (numbers) a physically
sensible range, and every out-of-range value of every field is refused naming that field."""

from __future__ import annotations

import math

import pytest

from planner.errors import ScenarioError
from planner.schema import FieldSpec, field_specs, markdown_table, parse
from planner.sections import all_sections

SECTIONS = all_sections()
NUMERIC = ("number", "integer")

# Required fields without which a section does not parse at all (so a bad value is the only fault).
BASE = {"structure": {"id": "demo"}}


def _numeric_leaf(spec: FieldSpec) -> bool:
    return spec.minimum is not None or spec.maximum is not None or spec.type in NUMERIC or spec.unbounded


def _fields():
    for section, cls in SECTIONS.items():
        for spec in field_specs(cls):
            yield section, cls, spec


def _value_for(spec: FieldSpec, x: float):
    """``x`` in the field's shape (a scalar, or the first item of a list/tuple field)."""
    if spec.type != "array":
        return int(x) if spec.type == "integer" else x
    default = spec.default
    depth = 0
    while isinstance(default, list) and default:
        default, depth = default[0], depth + 1
    value = x
    for _ in range(max(depth, 1)):
        value = [value, value, value]
    return value


@pytest.mark.parametrize("section, spec", [(s, spec) for s, _, spec in _fields()], ids=lambda v: getattr(v, "name", v))
def test_every_field_has_help_and_numbers_have_ranges(section, spec):
    assert spec.help, f"{section}.{spec.name} has no one-line help"
    if spec.type in NUMERIC and not spec.unbounded:
        assert spec.minimum is not None and spec.maximum is not None, f"{section}.{spec.name} has no range"
        assert math.isfinite(spec.minimum) and math.isfinite(spec.maximum)
        assert spec.maximum < 1e10 and spec.minimum > -1e10, f"{section}.{spec.name}: range not physical"


def _out_of_range_cases():
    for section, cls, spec in _fields():
        if spec.maximum is not None:
            yield section, cls, spec, spec.maximum * 10 + 1 if spec.maximum > 0 else spec.maximum + 1
        if spec.minimum is not None:
            yield section, cls, spec, spec.minimum - (abs(spec.minimum) * 10 + 1)


@pytest.mark.parametrize(
    "section, cls, spec, bad",
    list(_out_of_range_cases()),
    ids=lambda v: getattr(v, "name", None) or (f"{v:g}" if isinstance(v, float) else str(v)),
)
def test_an_out_of_range_value_of_any_field_is_refused_naming_it(section, cls, spec, bad):
    data = dict(BASE.get(section, {}))
    if spec.type == "integer":
        bad = int(math.floor(bad)) if bad < 0 else int(math.ceil(bad))
    data[spec.name] = _value_for(spec, bad)
    with pytest.raises(ScenarioError) as err:
        parse(cls, data, section)
    assert str(err.value).startswith(f"{section}.{spec.name}"), str(err.value)


def test_the_boundary_itself_follows_inclusive_and_exclusive_bounds():
    vehicle = SECTIONS["vehicle"]
    with pytest.raises(ScenarioError, match=r"^vehicle\.v_max: must be > 0, got 0"):
        parse(vehicle, {"v_max": 0}, "vehicle")
    assert parse(vehicle, {"v_max": 30}, "vehicle").v_max == 30.0
    assert parse(vehicle, {"min_clearance": 0}, "vehicle").min_clearance == 0.0


@pytest.mark.parametrize(
    "data, message",
    [
        ({"v_max": "3"}, r"^vehicle\.v_max: must be a number, got '3'"),
        ({"v_max": True}, r"^vehicle\.v_max: must be a number"),
        ({"v_max": float("nan")}, r"^vehicle\.v_max: must be a finite number"),
        ({"speed": 1}, r"^vehicle\.speed: unknown field \(known: a_max, "),
    ],
)
def test_types_and_unknown_fields(data, message):
    with pytest.raises(ScenarioError, match=message):
        parse(SECTIONS["vehicle"], data, "vehicle")


def test_integers_stay_integers_and_lists_become_tuples():
    agents = parse(SECTIONS["agents"], {"starts": [[0, 0, 1], [5, 0, 1]]}, "agents")
    assert agents.count == 2 and agents.starts == [(0.0, 0.0, 1.0), (5.0, 0.0, 1.0)]
    with pytest.raises(ScenarioError, match=r"^agents\.count: must be an integer"):
        parse(SECTIONS["agents"], {"count": 2.5}, "agents")


def test_markdown_table_lists_every_field_once_with_unit_and_range():
    table = markdown_table(SECTIONS)
    rows = [line for line in table.splitlines()[2:]]
    assert len(rows) == sum(len(field_specs(cls)) for cls in SECTIONS.values())
    v_max = next(r for r in rows if r.startswith("| `vehicle.v_max`"))
    assert "| m/s | (0, 30] | `3.0` |" in v_max


def test_attribute_docstrings_are_kept_beside_the_bytecode_and_reparsed_when_the_source_changes(tmp_path, monkeypatch):
    import sys

    from planner import schema

    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    source = tmp_path / "sections_demo.py"
    source.write_text(
        'class A:\n    x: int = 1\n    """The x."""\n\n\nclass A2:\n    y: float = 2.0\n    """The y."""\n'
    )
    first = schema._class_docstrings.__wrapped__(str(source))
    assert first == {"A": {"x": "The x."}, "A2": {"y": "The y."}}
    caches = list((tmp_path / "__pycache__").glob("sections_demo*.docs.json"))
    assert len(caches) == 1
    # Read back from the cache: the same, even when the cached copy says something else...
    caches[0].write_text(caches[0].read_text().replace("The x.", "cached x."))
    assert schema._class_docstrings.__wrapped__(str(source))["A"] == {"x": "cached x."}
    # ...until the source changes (its size or modification time).
    source.write_text('class A:\n    x: int = 1\n    """The new x, longer."""\n')
    assert schema._class_docstrings.__wrapped__(str(source)) == {"A": {"x": "The new x, longer."}}
    # A corrupt cache is parsed over.
    caches[0].write_text("{not json")
    assert schema._class_docstrings.__wrapped__(str(source)) == {"A": {"x": "The new x, longer."}}
    # PYTHONDONTWRITEBYTECODE: parsed, nothing written.
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    other = tmp_path / "other_sections.py"
    other.write_text('class B:\n    z: int = 0\n    """The z."""\n')
    assert schema._class_docstrings.__wrapped__(str(other)) == {"B": {"z": "The z."}}
    assert not list((tmp_path / "__pycache__").glob("other_sections*"))
