"""One declarative schema for every configuration section.

A section (``vehicle``, ``landmarks``, a perception model, a planner's parameters, mission
overrides, ...) is a dataclass declared once with :func:`section`; each field says its type,
default, unit and range with :func:`param`, and its one-line help is the attribute docstring
written under it::

    @section
    class VehicleLimits:
        v_max: float = param(3.0, unit="m/s", gt=0, le=30)
        \"\"\"Maximum speed.\"\"\"

Everything else is derived from that declaration, never written twice:

- validation (:func:`parse`): unknown fields, wrong types, non-finite numbers and values out of
  range raise :class:`~planner.errors.ScenarioError` naming the field
  (``vehicle.v_max: must be <= 30, got 1e+308``); a section's ``validate()`` method then checks
  what involves several fields;
- the JSON schema (:func:`json_schema`), which the API puts in its OpenAPI document and the
  viewer reads to build its forms (labels, units, bounds);
- :func:`field_specs` for CLI help (``inspection-planner params``) and the README's parameter
  table (:func:`markdown_table`).

Sections are pydantic dataclasses in strict mode: JSON numbers only (no ``"3"`` for 3), integers
stay integers, arrays become tuples where a tuple is declared.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import math
import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from typing import Annotated, Any, TypeVar, dataclass_transform

from pydantic import ConfigDict, Field, TypeAdapter, ValidationError
from pydantic.fields import FieldInfo
from pydantic import dataclasses as pydantic_dataclasses

from planner.errors import ScenarioError

__all__ = [
    "SECTION_CONFIG",
    "section",
    "param",
    "Coordinate",
    "UnitComponent",
    "parse",
    "to_dict",
    "json_schema",
    "FieldSpec",
    "field_specs",
    "specs_from_json_schema",
    "markdown_table",
    "error_message",
    "UNBOUNDED_OK",
]

SECTION_CONFIG = ConfigDict(extra="forbid", use_attribute_docstrings=True, allow_inf_nan=False, strict=True)
_DOCUMENTED_CONFIG = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
""":data:`SECTION_CONFIG` for a class whose attribute docstrings :func:`section` has put in
its fields already."""

T = TypeVar("T")

UNBOUNDED_OK = "unbounded"
"""Value of ``param(..., unit=...)``'s ``bounds`` marker for numbers that are legitimately
unbounded (a coordinate, a seed): the schema test accepts them without a range."""


def param(
    *,
    default: Any = dataclasses.MISSING,
    unit: str | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    unbounded: bool = False,
    label: str | None = None,
) -> Any:
    """A section field with its unit and range; the help is the attribute docstring under it.

    ``default`` is a keyword (type checkers read a dataclass field's default only from a keyword).

    ``unit``: SI unit shown next to the field (``"m"``, ``"m/s"``, ``"rad/s"``, ``"deg"``, ``"s"``);
    ``None`` for counts, flags and names. ``ge``/``gt``/``le``/``lt``: inclusive/exclusive bounds
    (applied to every number of a tuple field). ``unbounded=True`` declares on purpose that a
    number has no range (coordinates, seeds). ``label``: the engineer's name for the field in
    forms and tables (defaults to the field name).
    """
    extra: dict[str, Any] = {}
    if unit is not None:
        extra["unit"] = unit
    if unbounded:
        extra["bounds"] = UNBOUNDED_OK
    if label is not None:
        extra["label"] = label
    kwargs: dict[str, Any] = {"ge": ge, "gt": gt, "le": le, "lt": lt}
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    if default is dataclasses.MISSING:
        return Field(json_schema_extra=extra or None, **kwargs)
    return Field(default, json_schema_extra=extra or None, **kwargs)


@dataclass_transform(field_specifiers=(param, Field))
def section(cls: type[T]) -> type[T]:
    """Declare a configuration section (a strict pydantic dataclass, unknown fields forbidden,
    attribute docstrings as field descriptions). Building one in code with a bad value raises
    :class:`ScenarioError` naming the field, as parsing a scenario does."""
    documented = _describe_fields(cls)
    out = pydantic_dataclasses.dataclass(config=_DOCUMENTED_CONFIG if documented else SECTION_CONFIG)(cls)
    validated_init = out.__init__

    @functools.wraps(validated_init)
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        try:
            validated_init(self, *args, **kwargs)
        except ValidationError as exc:
            raise ScenarioError(error_message(exc.errors()[0], out)) from None

    out.__init__ = __init__  # type: ignore[method-assign]
    return out  # type: ignore[return-value]


@lru_cache(maxsize=None)
def _class_docstrings(filename: str) -> dict[str, dict[str, str] | None]:
    """Attribute docstrings of every class in a source file, by class name (None: two classes
    of that name), kept beside the file's bytecode like it (``__pycache__/<name>.docs.json``,
    valid for the source's size and modification time): parsing the sections' sources was
    ~17 ms of every process's start-up."""
    import importlib.util  # deferred: only here

    stat = os.stat(filename)
    stamp = [stat.st_size, stat.st_mtime_ns]
    cache = importlib.util.cache_from_source(filename).rsplit(".", 2)[0] + ".docs.json"
    try:
        with open(cache, encoding="utf-8") as f:
            kept = json.load(f)
        if kept.get("source") == stamp:
            return kept["classes"]
    except (OSError, ValueError, AttributeError):
        pass
    out = _parse_class_docstrings(filename)
    if sys.dont_write_bytecode:  # PYTHONDONTWRITEBYTECODE: no caches beside the sources
        return out
    try:
        os.makedirs(os.path.dirname(cache), exist_ok=True)
        temporary = f"{cache}.{os.getpid()}.tmp"
        with open(temporary, "w", encoding="utf-8") as f:
            json.dump({"source": stamp, "classes": out}, f)
        os.replace(temporary, cache)  # atomic: a reader sees the old cache or the new one
    except OSError:
        pass  # a read-only install parses every time
    return out


def _parse_class_docstrings(filename: str) -> dict[str, dict[str, str] | None]:
    """:func:`_class_docstrings` from the source. The rule is pydantic's
    ``use_attribute_docstrings``: a string statement right after an annotated assignment in
    the class body documents that attribute."""
    with open(filename, encoding="utf-8") as f:
        tree = ast.parse(f.read(), filename)
    out: dict[str, dict[str, str] | None] = {}
    # Classes at module level and nested in classes (not in functions: those fall back).
    classes = [node for node in tree.body if isinstance(node, ast.ClassDef)]
    for node in classes:
        classes.extend(inner for inner in node.body if isinstance(inner, ast.ClassDef))
        docs: dict[str, str] = {}
        for before, statement in zip(node.body, node.body[1:]):
            if (
                isinstance(before, ast.AnnAssign)
                and isinstance(before.target, ast.Name)
                and isinstance(statement, ast.Expr)
                and isinstance(statement.value, ast.Constant)
                and isinstance(statement.value.value, str)
            ):
                docs[before.target.id] = inspect.cleandoc(statement.value.value)
        out[node.name] = None if node.name in out else docs
    return out


def _describe_fields(cls: type) -> bool:
    """Put ``cls``'s attribute docstrings into its fields' descriptions, as pydantic's
    ``use_attribute_docstrings`` does, from one parse of its source file (pydantic looks for
    the class's source through the import's stack frames: ~20 ms a section, most of a
    ``plan`` process's start-up). False when that cannot be done here (no source file, a
    class name used twice in it or a class in a function, a documented field without a ``param``/plain default):
    pydantic then extracts them itself."""
    if "<locals>" in cls.__qualname__:  # defined in a function: not among the parsed classes
        return False
    module = sys.modules.get(cls.__module__)
    filename = getattr(module, "__file__", None)
    if not filename or not filename.endswith(".py"):
        return False
    try:
        docs = _class_docstrings(filename).get(cls.__name__)
    except (OSError, SyntaxError):
        return False
    if docs is None:
        return False
    own = vars(cls)
    if any(
        not isinstance(own.get(name), FieldInfo) and (name not in own or isinstance(own[name], dataclasses.Field))
        for name in docs
    ):
        return False
    for name, doc in docs.items():
        value = own[name]
        if isinstance(value, FieldInfo):
            if value.description is None:  # a new FieldInfo: pydantic rebuilds fields from the set attributes
                setattr(cls, name, FieldInfo.merge_field_infos(value, description=doc))
        else:
            setattr(cls, name, Field(value, description=doc))
    return True


Coordinate = Annotated[float, Field(ge=-1e5, le=1e5)]
"""A coordinate of the local ENU frame, m (a site is far smaller than 100 km)."""
UnitComponent = Annotated[float, Field(ge=-1.0, le=1.0)]
"""A component of a unit vector."""


@lru_cache(maxsize=None)
def _adapter(cls: type) -> TypeAdapter:
    return TypeAdapter(cls)


_MESSAGES = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "int_type": "must be an integer",
    "int_parsing": "must be an integer",
    "int_from_float": "must be an integer",
    "bool_type": "must be true or false",
    "bool_parsing": "must be true or false",
    "string_type": "must be a string",
    "finite_number": "must be a finite number",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "dataclass_type": "must be an object",
    "dict_type": "must be an object",
    "too_short": "must have {min_length} items",
    "too_long": "must have at most {max_length} items",
}


def error_message(error: Any, cls: type | None = None, prefix: str = "") -> str:
    """One pydantic error as ``"vehicle.v_max: must be <= 30, got 1e+308"`` (``cls``: the
    section, to list its known fields when the error is an unknown one)."""
    loc = "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in error["loc"]).lstrip(".")
    kind = error["type"]
    where = f"{prefix}{loc}" if loc else (prefix.rstrip(".") or "scenario")
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        if cls is None:
            return f"{where}: unknown field"
        known = ", ".join(sorted(f.name for f in dataclasses.fields(cls) if f.init))
        return f"{where}: unknown field (known: {known})"
    if kind in ("missing", "missing_argument"):
        return f"{where}: missing required field"
    if kind == "literal_error":
        return f"{where}: must be one of {error.get('ctx', {}).get('expected', '')}, got {error.get('input')!r}"
    template = _MESSAGES.get(kind)
    ctx = {k: _number(v) if isinstance(v, (int, float)) else v for k, v in error.get("ctx", {}).items()}
    text = template.format(**ctx) if template else error["msg"]
    if "input" in error and not isinstance(error["input"], (dict, list)):
        text += f", got {error['input']!r}"
    return f"{where}: {text}"


def parse(cls: type[T], data: Any, where: str = "") -> T:
    """Build section ``cls`` from a decoded JSON object (``None`` = all defaults).

    Raises :class:`ScenarioError` naming the first bad field (prefixed with ``where``). After
    construction a ``validate()`` method of ``cls``, if any, checks what involves several fields."""
    prefix = f"{where}." if where else ""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(f"{where or 'scenario'}: must be an object, got {type(data).__name__}")
    bad = _first_non_finite(data)
    if bad is not None:
        path, value = bad
        raise ScenarioError(f"{prefix}{path}: must be a finite number, got {value!r}")
    try:
        text = json.dumps(data, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(f"{where or 'scenario'}: not a JSON object of numbers, strings and lists ({exc})") from None
    try:
        obj = _adapter(cls).validate_json(text)  # type: ignore[arg-type]
    except ValidationError as exc:
        raise ScenarioError(error_message(exc.errors()[0], cls, prefix)) from None
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ScenarioError as exc:
            raise ScenarioError(f"{prefix}{exc}") from None
    return obj


def _first_non_finite(value: Any, path: str = "") -> tuple[str, float] | None:
    """``(field path, value)`` of the first NaN or infinity in a decoded JSON value."""
    if isinstance(value, float) and not math.isfinite(value):
        return path, value
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, (list, tuple)) else ()
    for key, item in items:
        found = _first_non_finite(item, f"{path}[{key}]" if isinstance(key, int) else f"{path}.{key}".lstrip("."))
        if found is not None:
            return found
    return None


def to_dict(obj: Any) -> Any:
    """Inverse of :func:`parse` (tuples become lists, numpy values plain numbers)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


@lru_cache(maxsize=None)
def json_schema(cls: type) -> dict:
    """JSON schema of section ``cls`` (descriptions, defaults, bounds, ``unit``, ``label``)."""
    return _adapter(cls).json_schema()


@dataclass(frozen=True)
class FieldSpec:
    """One field of a section as forms, help and tables show it."""

    name: str
    label: str
    type: str
    """"number", "integer", "boolean", "string", "array" or "enum"."""
    default: Any
    unit: str | None
    minimum: float | None
    maximum: float | None
    exclusive_minimum: bool
    exclusive_maximum: bool
    nullable: bool
    choices: tuple | None
    help: str
    unbounded: bool = False

    def range_text(self) -> str:
        """``(0, 30]``-style range, or ``""`` when the field has none."""
        if self.minimum is None and self.maximum is None:
            return ""
        lo = "-inf" if self.minimum is None else _number(self.minimum)
        hi = "inf" if self.maximum is None else _number(self.maximum)
        return (
            f"{'(' if self.exclusive_minimum or self.minimum is None else '['}{lo}, "
            f"{hi}{')' if self.exclusive_maximum or self.maximum is None else ']'}"
        )


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _leaf(schema: dict) -> tuple[dict, bool]:
    """The non-null branch of an ``anyOf`` (``X | None``) and whether null is allowed."""
    if "anyOf" in schema:
        branches = [b for b in schema["anyOf"] if b.get("type") != "null"]
        return (branches[0] if branches else {}), len(branches) < len(schema["anyOf"])
    return schema, False


def _bounds(schema: dict) -> tuple[float | None, float | None, bool, bool]:
    while schema.get("type") == "array":  # the range of a list/tuple field is its items'
        items = schema.get("prefixItems") or [schema.get("items", {})]
        schema = items[0] if items else {}
    lo, hi = schema.get("minimum"), schema.get("maximum")
    xlo, xhi = schema.get("exclusiveMinimum"), schema.get("exclusiveMaximum")
    return (xlo if xlo is not None else lo, xhi if xhi is not None else hi, xlo is not None, xhi is not None)


@lru_cache(maxsize=None)
def field_specs(cls: type) -> tuple[FieldSpec, ...]:
    """The fields of section ``cls`` in declaration order, read off its JSON schema."""
    return specs_from_json_schema(json_schema(cls))


def specs_from_json_schema(schema: dict) -> tuple[FieldSpec, ...]:
    """The fields of a section's JSON schema (as :func:`json_schema` or ``GET /api/schema``
    give it), so that a client reading the schema over HTTP shows what the CLI shows."""
    out = []
    for name, prop in schema.get("properties", {}).items():
        leaf, nullable = _leaf(prop)
        choices = tuple(leaf["enum"]) if "enum" in leaf else None
        kind = "enum" if choices else leaf.get("type", "string")
        lo, hi, xlo, xhi = _bounds(leaf)
        out.append(
            FieldSpec(
                name=name,
                label=prop.get("label", name),
                type=kind,
                default=prop.get("default"),
                unit=prop.get("unit"),
                minimum=lo,
                maximum=hi,
                exclusive_minimum=xlo,
                exclusive_maximum=xhi,
                nullable=nullable,
                choices=choices,
                help=" ".join((prop.get("description") or "").split()),
                unbounded=prop.get("bounds") == UNBOUNDED_OK,
            )
        )
    return tuple(out)


def markdown_table(sections: dict[str, type]) -> str:
    """A Markdown table of every field of ``sections`` (name -> section class)."""
    rows = ["| field | unit | range | default | help |", "|---|---|---|---|---|"]
    for name, cls in sections.items():
        for spec in field_specs(cls):
            default = (
                json.dumps(spec.default)
                if not isinstance(spec.default, float) or math.isfinite(spec.default)
                else str(spec.default)
            )
            help_text = spec.help.replace("|", "\\|")
            rows.append(
                f"| `{name}.{spec.name}` | {spec.unit or ''} | {spec.range_text()} | `{default}` | {help_text} |"
            )
    return "\n".join(rows) + "\n"
