"""JSON Schemas of the files (``pcnmpc schema platform|scenario|sweep``), for editors and checks."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from .platform import PlatformSpec
from .scenario import ScenarioSpec
from .sweep import SweepSpec

__all__ = ["SCHEMAS", "json_schema"]

SCHEMAS: dict[str, type[BaseModel]] = {
    "platform": PlatformSpec,
    "scenario": ScenarioSpec,
    "sweep": SweepSpec,
}


def json_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a ``platform``, ``scenario`` or ``sweep`` file."""
    model = SCHEMAS[kind]
    schema = model.model_json_schema(mode="validation")
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **schema,
    }
