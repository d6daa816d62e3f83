"""The viewer's forms, generated from the one parameter schema the API serves
(``GET /api/schema``), and the drone / camera presets.

:func:`form_fields` turns a section's JSON schema into :class:`FormField` rows (label, unit,
bounds, step, default, help) -- the same rows the CLI help and the OpenAPI schema show,
because all three read :func:`planner.schema.specs_from_json_schema`. :class:`SectionForm`
puts one section's fields into a browser's GUI (a label with the unit next to every field,
bounds on number inputs, help as the hover hint) and reads back what the user changed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from app.viewer.stream import ApiError
from planner.schema import specs_from_json_schema

__all__ = ["FormField", "form_fields", "SectionForm", "PRESETS", "Preset", "parse_starts", "nice", "nice_step"]


@dataclass(frozen=True)
class FormField:
    """One editable field of a section as the viewer's form shows it."""

    name: str
    label: str
    unit: str | None
    minimum: float | None
    maximum: float | None
    step: float
    default: Any
    help: str
    kind: str = "number"
    """"number", "integer", "boolean" or "enum"."""
    nullable: bool = False
    """None is allowed ("automatic"): the form shows a text box left empty for it."""
    exclusive_minimum: bool = False
    exclusive_maximum: bool = False
    choices: tuple | None = None

    @property
    def text(self) -> str:
        """The label shown in the form: the schema's label and the unit, ``max speed (m/s)``."""
        return f"{self.label} ({self.unit})" if self.unit else self.label

    @property
    def hint(self) -> str:
        """Help text with the allowed range, as the CLI help says it."""
        lo = "" if self.minimum is None else f"{'>' if self.exclusive_minimum else '>='} {self.minimum:g}"
        hi = "" if self.maximum is None else f"{'<' if self.exclusive_maximum else '<='} {self.maximum:g}"
        bounds = ", ".join(b for b in (lo, hi) if b)
        unit = f" {self.unit}" if self.unit and bounds else ""
        parts = [
            self.help.strip(),
            f"Range: {bounds}{unit}." if bounds else "",
            "Empty = automatic." if self.nullable else "",
            f"[{self.name}]",
        ]
        return " ".join(p for p in parts if p)


def form_fields(schema_section: dict) -> list[FormField]:
    """The editable fields of one section's JSON schema (``GET /api/schema`` ->
    ``sections[name]``), in declaration order: numbers, integers, booleans and enums (arrays
    and free strings are set elsewhere in the GUI or in a scenario file)."""

    out = []
    for spec in specs_from_json_schema(schema_section):
        if spec.type not in ("number", "integer", "boolean", "enum"):
            continue
        if spec.type == "integer":
            step = 1.0
        elif spec.type == "number":
            ref = spec.default if isinstance(spec.default, (int, float)) and spec.default else spec.maximum
            step = nice_step(float(ref)) if ref else 0.1
        else:
            step = 0.0
        out.append(
            FormField(
                name=spec.name,
                label=spec.label or spec.name,
                unit=spec.unit,
                minimum=spec.minimum,
                maximum=spec.maximum,
                step=step,
                default=spec.default,
                help=spec.help,
                kind=spec.type,
                nullable=spec.nullable and spec.type != "boolean",
                exclusive_minimum=spec.exclusive_minimum,
                exclusive_maximum=spec.exclusive_maximum,
                choices=spec.choices,
            )
        )
    return out


class SectionForm:
    """The inputs of one section in one browser's GUI (created inside the current folder)."""

    def __init__(self, gui, section: str, fields: list[FormField], *, skip: tuple[str, ...] = ()):
        self.section = section
        self.fields = [f for f in fields if f.name not in skip]
        self.inputs: dict[str, Any] = {}
        for f in self.fields:
            self.inputs[f.name] = self._add(gui, f)

    @staticmethod
    def _add(gui, f: FormField):
        if f.kind == "boolean":
            return gui.add_checkbox(f.text, bool(f.default), hint=f.hint)
        if f.kind == "enum":
            options = tuple(str(c) for c in f.choices or ())
            return gui.add_dropdown(
                f.text, options, initial_value=str(f.default) if f.default in f.choices else None, hint=f.hint
            )
        if f.nullable or f.default is None:
            return gui.add_text(f.text, "" if f.default is None else str(f.default), hint=f.hint)
        lo = None if f.minimum is None or not np.isfinite(f.minimum) else f.minimum
        hi = None if f.maximum is None or not np.isfinite(f.maximum) else f.maximum
        value = int(f.default) if f.kind == "integer" else float(f.default)
        return gui.add_number(f.text, value, min=lo, max=hi, step=f.step, hint=f.hint)

    def set(self, name: str, value) -> None:
        """Set a field (a preset, a loaded scenario); None empties an optional field."""
        handle = self.inputs.get(name)
        if handle is None:
            return
        f = next(x for x in self.fields if x.name == name)
        if f.nullable or f.default is None:
            handle.value = "" if value is None else f"{value:g}" if isinstance(value, float) else str(value)
        elif f.kind == "boolean":
            handle.value = bool(value)
        elif f.kind == "enum":
            handle.value = str(value)
        else:
            handle.value = int(value) if f.kind == "integer" else float(value)

    def values(self) -> dict:
        """``{name: value}`` of the inputs that differ from the field's default (optional
        fields: the non-empty ones, parsed). :class:`ApiError` (422) naming the field for a
        text that is not a number."""
        out = {}
        for f in self.fields:
            value = self.inputs[f.name].value
            if f.nullable or f.default is None:
                text = str(value).strip()
                if not text:
                    continue
                try:
                    number = float(text)
                except ValueError:
                    raise ApiError(
                        422, f"{self.section}.{f.name}: expected a number or nothing, got {text!r}"
                    ) from None
                value = int(number) if f.kind == "integer" else number
                if f.default is not None and value == f.default:
                    continue
            elif value == f.default or (f.kind == "enum" and str(value) == str(f.default)):
                continue
            out[f.name] = value
        return out

    def load(self, values: dict) -> None:
        """Set every field from ``values`` (a scenario section); the rest back to defaults."""
        for f in self.fields:
            self.set(f.name, values.get(f.name, f.default))

    def remove(self) -> None:
        for handle in self.inputs.values():
            handle.remove()
        self.inputs = {}


@dataclass(frozen=True)
class Preset:
    """A drone + camera class: the camera model fields, vehicle limits and sortie time."""

    name: str
    camera: dict
    vehicle: dict
    mission: dict
    note: str


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "DJI Matrice / Mavic 3 Enterprise class",
            camera={"hfov_deg": 84.0, "vfov_deg": 68.0, "image_width_px": 5280, "target_gsd_mm": 2.0},
            vehicle={"v_max": 12.0, "a_max": 4.0, "gimbal_pitch_min_deg": -90.0, "gimbal_pitch_max_deg": 35.0},
            mission={"max_sortie_time": 2100.0},
            note="20 MP 4/3 wide camera, 84 deg FOV; ~40 min flight, 35 min sorties with reserve",
        ),
        Preset(
            "Skydio X10 / 2+ class",
            camera={"hfov_deg": 75.0, "vfov_deg": 59.0, "image_width_px": 4056, "target_gsd_mm": 2.0},
            vehicle={"v_max": 10.0, "a_max": 4.0, "gimbal_pitch_min_deg": -90.0, "gimbal_pitch_max_deg": 90.0},
            mission={"max_sortie_time": 1500.0},
            note="12 MP camera with an upward-looking gimbal range; ~27 min flight",
        ),
        Preset(
            "Generic PX4 quad, 20 MP camera",
            camera={"hfov_deg": 73.7, "vfov_deg": 53.1, "image_width_px": 5472, "target_gsd_mm": 2.0},
            vehicle={"v_max": 8.0, "a_max": 3.0, "gimbal_pitch_min_deg": -90.0, "gimbal_pitch_max_deg": 30.0},
            mission={"max_sortie_time": 1080.0},
            note="1-inch 20 MP sensor, 8.8 mm lens; ~20 min flight",
        ),
    )
}
"""Presets offered in the Plan tab (they set the camera perception model)."""


def parse_starts(text: str) -> list[list[float]] | None:
    """``"x,y,z; x,y,z"`` (m) -> start positions, or None for an empty text; :class:`ApiError`
    (422) naming the entry otherwise."""
    text = (text or "").strip()
    if not text:
        return None
    out = []
    for i, chunk in enumerate(c for c in text.split(";") if c.strip()):
        vals = [p for p in chunk.replace(" ", ",").split(",") if p]
        try:
            xyz = [float(v) for v in vals]
        except ValueError:
            raise ApiError(422, f"starts[{i}]: expected x,y,z numbers, got {chunk.strip()!r}") from None
        if len(xyz) != 3:
            raise ApiError(422, f"starts[{i}]: expected 3 numbers x,y,z, got {len(xyz)}")
        out.append(xyz)
    return out


def nice(x: float) -> float:
    """The smallest 1-2-5 number >= ``|x|`` (0.1 for zero or non-finite input)."""
    x = abs(float(x))
    if x <= 0 or not np.isfinite(x):
        return 0.1
    e = 10 ** np.floor(np.log10(x))
    return float(next(m * e for m in (1, 2, 5, 10) if x <= m * e * (1 + 1e-9)))


def nice_step(x: float) -> float:
    """A 1-2-5 step about a tenth of ``x`` (number inputs, slider steps)."""
    return nice(x / 10) if x else 0.1
