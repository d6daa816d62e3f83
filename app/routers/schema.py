"""The one parameter schema (:mod:`planner.schema`), served to clients such as the viewer: every
section's JSON schema with units, bounds, defaults and help."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from fastapi import APIRouter, Depends
from pydantic import BaseModel, Field

from app.deps import errors, require_token
from planner.schema import json_schema
from planner.sections import PLANNERS, all_sections

router = APIRouter(prefix="/schema", tags=["schema"], dependencies=[Depends(require_token)])


class SchemaResponse(BaseModel):
    sections: dict[str, dict[str, Any]] = Field(
        description="Section path (vehicle, landmarks, perception[camera], inspection, mission, ...) -> its JSON "
        "schema: properties with type, default, description, minimum/maximum, unit and label."
    )
    planners: list[str] = Field(description="Planner names (each has a section of its own name).")


@lru_cache(maxsize=1)
def _schema() -> SchemaResponse:

    return SchemaResponse(
        sections={name: json_schema(cls) for name, cls in all_sections().items()}, planners=list(PLANNERS)
    )


@router.get("", response_model=SchemaResponse, summary="Every scenario section's parameters", responses=errors())
def get_schema() -> SchemaResponse:
    return _schema()
