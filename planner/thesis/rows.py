"""Rows of the thesis report and the per-chapter ``summary.json``.

A row compares one number printed in the seed with the project's value for the same
quantity: ``{"chapter", "quantity", "thesis", "project", "rel_diff", "explanation"}``.
``rel_diff = (project - thesis) / |thesis|`` (None when either side is missing or the
thesis value is 0); ``within_10pct`` says whether ``|rel_diff| <= 0.10``. ``kind``:
"value" (default), "upper_bound" (the thesis says "fewer than X": met when project <= X),
"zero" (the thesis says a residual vanishes: met when |project| <= ZERO_TOLERANCE) or
"qualitative" (the thesis states a trend, no number: ``within_10pct`` is None and the
explanation carries the measurement).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["row", "write_json", "TOLERANCE"]

TOLERANCE = 0.10
"""Relative difference under which a reproduced number counts as matching (issue 22)."""


ZERO_TOLERANCE = 1e-3
"""Absolute bound under which a residual the thesis reports as 0 counts as 0 (the coverage
planner's own tessellation tolerance on the gradients, 1e-3)."""


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(float(x))


def row(
    chapter: str, quantity: str, thesis, project, explanation: str = "", *, kind: str = "value", unit: str = ""
) -> dict:
    """One report row; ``kind`` is "value" (compare within TOLERANCE) or "upper_bound"."""
    rel = None
    if _finite(thesis) and _finite(project) and float(thesis) != 0.0:
        rel = (float(project) - float(thesis)) / abs(float(thesis))
    if kind == "upper_bound":
        ok = _finite(project) and _finite(thesis) and float(project) <= float(thesis)
    elif kind == "zero":  # thesis says 0: met when the project's residual is tiny
        ok = _finite(project) and abs(float(project)) <= ZERO_TOLERANCE
    elif kind == "qualitative":
        ok = None
    else:
        ok = rel is not None and abs(rel) <= TOLERANCE
    return {
        "chapter": chapter,
        "quantity": quantity,
        "unit": unit,
        "kind": kind,
        "thesis": None if not _finite(thesis) else float(thesis),
        "project": None if not _finite(project) else float(project),
        "rel_diff": rel,
        "within_10pct": None if ok is None else bool(ok),
        "explanation": explanation,
    }


def _safe(obj):
    if isinstance(obj, dict):
        return {str(k): _safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_safe(v) for v in obj]
    if hasattr(obj, "tolist"):
        return _safe(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, data) -> Path:
    """Write ``data`` as indented JSON (NaN/inf -> null, numpy -> lists)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_safe(data), indent=2) + "\n")
    return path
