"""Where every configuration section of a scenario is declared: the registry.

``planner/schema.py`` says how a section is declared; this module says which sections exist and
where their classes live, so that validation, the API's OpenAPI schema, the CLI's
``params`` help, the viewer's forms and the README's table all list the same ones. Classes are
named by ``"module:Class"`` and imported on first use, so knowing the planner names costs no
planner import (and a planner whose optional dependency is missing does not break the others).
"""

from __future__ import annotations

import importlib
from functools import lru_cache

__all__ = [
    "PLANNERS",
    "COMMON_SECTIONS",
    "PERCEPTION_SECTIONS",
    "MISSION_SECTION",
    "section_class",
    "planner_section",
    "perception_section",
    "all_sections",
]

PLANNERS: dict[str, str] = {
    "inspection": "planner.planners.inspection",
    "coverage": "planner.planners.coverage",
    "circumnavigation": "planner.planners.circumnavigation",
    "orbit": "planner.planners.orbit",
    "viewpoints": "planner.planners.viewpoints",
}
"""Planner name (the scenario's ``planner`` and section key) -> module exposing ``plan(problem, ...)``."""

_PLANNER_CONFIGS: dict[str, str] = {
    "inspection": "planner.planners.inspection:InspectionConfig",
    "coverage": "planner.planners.coverage:CoverageConfig",
    "circumnavigation": "planner.planners.circumnavigation:CircumnavigationConfig",
    "orbit": "planner.planners.orbit:OrbitConfig",
    "viewpoints": "planner.planners.viewpoints.config:ViewpointsConfig",
}

COMMON_SECTIONS: dict[str, str] = {
    "structure": "planner.scenario:StructureRef",
    "agents": "planner.scenario:AgentsSpec",
    "landmarks": "planner.scenario:LandmarkSpec",
    "vehicle": "planner.scenario:VehicleLimits",
}

PERCEPTION_SECTIONS: dict[str, str] = {
    "ellipsoid": "planner.perception.ellipsoid:EllipsoidConfig",
    "camera": "planner.perception.camera:CameraConfig",
    "footprint6": "planner.perception.footprint6:Footprint6Config",
}
"""Perception model name (``perception.model``) -> its parameters."""

MISSION_SECTION = "planner.mission.config:MissionConfig"
"""Mission / export overrides (``export --mission``, ``?mission=`` of the export route)."""


@lru_cache(maxsize=None)
def section_class(target: str) -> type:
    """Import ``"module:Class"``."""
    module_name, _, class_name = target.partition(":")
    return getattr(importlib.import_module(module_name), class_name)


def planner_section(name: str) -> type:
    """The config section of planner ``name`` (KeyError when unknown)."""
    return section_class(_PLANNER_CONFIGS[name])


def perception_section(name: str) -> type:
    """The parameters of perception model ``name`` (KeyError when unknown)."""
    return section_class(PERCEPTION_SECTIONS[name])


def all_sections() -> dict[str, type]:
    """Every section by its scenario path: ``vehicle``, ``perception[camera]``, ``inspection``,
    ``mission``, ... (imports every planner)."""
    out = {name: section_class(target) for name, target in COMMON_SECTIONS.items()}
    out.update({f"perception[{name}]": section_class(target) for name, target in PERCEPTION_SECTIONS.items()})
    out.update({name: section_class(target) for name, target in _PLANNER_CONFIGS.items()})
    out["mission"] = section_class(MISSION_SECTION)
    return out
