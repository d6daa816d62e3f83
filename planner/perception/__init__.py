"""Perception models with one vectorised interface (see :mod:`planner.perception.base`).

``make_perception(spec, surface=None)`` builds a model from the scenario's ``perception``
section ``{"model": NAME, ...parameters}``.
"""

from __future__ import annotations

from planner.perception.base import PerceptionModel

__all__ = ["PerceptionModel", "make_perception", "MODELS"]

MODELS: dict[str, str] = {
    # name -> "module:ConfigClass,ModelClass" filled in as models land
}


def make_perception(spec: dict, *, surface=None) -> PerceptionModel:
    """Build the perception model named by ``spec["model"]``.

    ``surface`` is a :class:`planner.geometry.SurfaceQuery` used by models with occlusion.
    Raises :class:`planner.scenario.ScenarioError` naming the field on bad parameters.
    """
    raise NotImplementedError
