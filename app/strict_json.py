"""Strict JSON for the job store, results and child processes: numpy values become plain
numbers and lists, non-finite floats become null (``allow_nan=False`` everywhere)."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["json_safe", "dumps"]


def json_safe(obj: Any) -> Any:
    """numpy arrays/scalars to lists/numbers, non-finite floats to None (strict JSON)."""
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def dumps(obj: Any) -> str:
    """Compact strict JSON of ``obj`` after :func:`json_safe`."""
    return json.dumps(json_safe(obj), separators=(",", ":"), allow_nan=False)
