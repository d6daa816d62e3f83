"""The one base of every "bad input" error the library raises.

Each module keeps its own subclass (``ScenarioError``, ``StructureError``, ``LandmarkError``,
``MissionError``, ``RoadmapError``, ``CloudError``) so callers can tell the stage apart, and every
entry point (CLI, API, job worker) catches :class:`InputError` to turn any of them into one
clear line / a JSON 4xx instead of a traceback. A ``ValueError`` subclass, so code that
already catches ``ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = ["InputError", "ScenarioError"]


class InputError(ValueError):
    """The input (a file, a scenario, a mission override, a request) is invalid; the message
    says what and where."""


class ScenarioError(InputError):
    """A scenario is invalid; the message names the offending field."""
