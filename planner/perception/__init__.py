"""Perception models with one vectorised interface (see :mod:`planner.perception.base`).

``make_perception(spec, surface=None)`` builds a model from the scenario's ``perception``
section ``{"model": NAME, ...parameters}``::

    model = make_perception({"model": "ellipsoid", "r": 1.0, "R": 2.0})
    per, dper_dp, dper_dn = model.evaluate(p, n, q, m)

Models (``MODELS``, name -> (config dataclass, model class)):

- ``ellipsoid``  the thesis chapter 7 model (:mod:`planner.perception.ellipsoid`);
- ``camera``     a real camera with FOV, standoff/GSD, depth limits, incidence limit and
  occlusion (:mod:`planner.perception.camera`);
- ``footprint6`` the thesis chapter 6 footprint (:mod:`planner.perception.footprint6`),
  imported only when first used.

Parameters are parsed with :func:`planner.scenario.config_from_dict`, so unknown fields,
wrong types and out-of-range values raise :class:`planner.scenario.ScenarioError` naming
the field (``perception.r: must be < R, ...``).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from typing import Any

from planner.perception.base import PerceptionModel
from planner.scenario import ScenarioError, config_from_dict

__all__ = ["PerceptionModel", "make_perception", "MODELS"]


class _LazyModels(Mapping):
    """Registry ``name -> (ConfigClass, ModelClass)`` that imports a model's module on
    first access, so a model file can land (or fail to import) without breaking the
    others. ``name in MODELS`` and iteration never import anything."""

    def __init__(self, entries: dict[str, tuple[str, str, str]]):
        self._entries = dict(entries)  # name -> (module, config class, model class)
        self._resolved: dict[str, tuple[type, type]] = {}

    def __getitem__(self, name: str) -> tuple[type, type]:
        if name not in self._resolved:
            module_name, config_name, model_name = self._entries[name]
            module = importlib.import_module(module_name)
            self._resolved[name] = (getattr(module, config_name), getattr(module, model_name))
        return self._resolved[name]

    def __contains__(self, name) -> bool:
        return name in self._entries

    def __iter__(self):
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


MODELS: Mapping[str, tuple[type, type]] = _LazyModels(
    {
        "ellipsoid": ("planner.perception.ellipsoid", "EllipsoidConfig", "Ellipsoid"),
        "camera": ("planner.perception.camera", "CameraConfig", "Camera"),
        "footprint6": ("planner.perception.footprint6", "Footprint6Config", "Footprint6"),
    }
)


def make_perception(spec: dict | None, *, surface=None, default_model: str = "ellipsoid") -> PerceptionModel:
    """Build the perception model named by ``spec["model"]`` from the other keys of ``spec``.

    ``spec``: the scenario's ``perception`` object; ``None`` or a missing ``model`` selects
    ``default_model`` (the calling planner's natural choice) with default parameters.
    ``surface``: a :class:`planner.geometry.surface.SurfaceQuery`, needed by occluding models.
    The model class is built as ``ModelClass(config, surface=surface)`` when its
    constructor takes ``surface``, else ``ModelClass(config)``.

    Raises :class:`planner.scenario.ScenarioError` naming the field on bad input.
    """
    if spec is None:
        spec = {}
    if not isinstance(spec, dict):
        raise ScenarioError(f"perception: must be an object, got {type(spec).__name__}")
    params = dict(spec)
    name = params.pop("model", default_model)
    if not isinstance(name, str) or name not in MODELS:
        raise ScenarioError(f"perception.model: unknown model {name!r} (known: {', '.join(MODELS)})")
    try:
        config_cls, model_cls = MODELS[name]
    except (ImportError, AttributeError) as exc:
        raise ScenarioError(f"perception.model: model {name!r} is not available ({exc})") from None
    config: Any = config_from_dict(config_cls, params, "perception")
    try:
        takes_surface = "surface" in inspect.signature(model_cls).parameters
    except (TypeError, ValueError):
        takes_surface = False
    try:
        return model_cls(config, surface=surface) if takes_surface else model_cls(config)
    except ScenarioError as exc:
        message = str(exc)
        raise ScenarioError(message if message.startswith("perception") else f"perception.{message}") from None
