"""Sweep files (docs/sweep.md): the model of the file.

Loading (the scenario it names, every variant checked up front) and running are in
:mod:`pcnmpc.experiments.sweep`, which builds on :class:`SweepSpec`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import ConfigDict, Discriminator, Field, field_validator, model_validator

from ._spec import Int, Name, Spec, fail, integer, tag

__all__ = ["ScenesSpec", "SeedRange", "SweepSpec"]


class SeedRange(Spec):
    start: Int = Field(0, ge=0)
    count: Int = Field(ge=1, le=100000)


def _seeds_kind(value: Any) -> str | None:
    if isinstance(value, (list, tuple)):
        return "<list>"
    return "<range>" if isinstance(value, Mapping) else None


Seeds = Annotated[
    Annotated[list[integer(ge=0)], Field(min_length=1), tag("<list>")]
    | Annotated[SeedRange, tag("<range>")],
    Discriminator(
        _seeds_kind,
        custom_error_type="config",
        custom_error_message="expected a list of seeds or {start: S, count: N}",
    ),
]


def _names(value: Any) -> str | None:
    if isinstance(value, (list, tuple)):
        return "<list>"
    return "<name>" if isinstance(value, str) else None


class ScenesSpec(Spec):
    """Generated scenes (:mod:`pcnmpc.sim.scenes`) instead of one scenario file."""

    platform: Annotated[
        Annotated[Name, tag("<name>")] | Annotated[list[Name], Field(min_length=1), tag("<list>")],
        Discriminator(
            _names,
            custom_error_type="config",
            custom_error_message="expected a platform file or bundled name, or a list of them",
        ),
    ] = Field(description="platform file(s) (relative to this file) or bundled name(s)")
    seeds: Seeds = Field(description="one scene per seed and platform")
    settings: dict[str, Any] = Field(
        default_factory=dict, description="fields of pcnmpc.sim.scenes.SceneSettings"
    )

    def platforms(self) -> list[str]:
        return [self.platform] if isinstance(self.platform, str) else list(self.platform)

    def seed_list(self) -> list[int]:
        if isinstance(self.seeds, SeedRange):
            return list(range(self.seeds.start, self.seeds.start + self.seeds.count))
        return list(self.seeds)


class SweepSpec(Spec):
    """A pcnmpc sweep file: a scenario (or generated scenes) times seeds and a grid (or a list)
    of variants."""

    model_config = ConfigDict(
        json_schema_extra={
            "not": {"required": ["grid", "variants"]},
            "oneOf": [{"required": ["scenario"]}, {"required": ["scenes"]}],
        }
    )

    name: Name = Field(description="names the output folder runs/<name>/")
    scenario: Name | None = Field(
        None, description="a scenario file (relative to this file) or a bundled name"
    )
    scenes: ScenesSpec | None = Field(None, description="instead of scenario: generated scenes")
    seeds: Seeds | None = Field(None, description="default: the scenario's seed")
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] | None = Field(
        None, description="dotted scenario field -> values; every combination is a variant"
    )
    variants: Annotated[list[dict[str, Any]], Field(min_length=1)] | None = Field(
        None, description="instead of grid: a list of {dotted field: value}"
    )
    workers: integer(ge=1, le=256) | None = Field(
        None, description="worker processes (default: number of cores)"
    )

    @model_validator(mode="before")
    @classmethod
    def _grid_or_variants(cls, data: Any) -> Any:
        if isinstance(data, Mapping):
            if "grid" in data and "variants" in data:
                fail("give either grid or variants, not both", "grid")
            if "scenario" in data and "scenes" in data:
                fail("give either scenario (a file) or scenes, not both", "scenes")
            if "scenario" not in data and "scenes" not in data:
                fail("missing required field (or scenes: generated ones)", "scenario")
            if "scenes" in data and "seeds" in data:
                fail("with scenes, give the seeds in scenes.seeds", "seeds")
        return data

    @field_validator("name")
    @classmethod
    def _plain(cls, v: str) -> str:
        if any(c in v for c in "/\\") or v in (".", ".."):
            fail("must be a plain name (it names the output folder)")
        return v

    @field_validator("seeds")
    @classmethod
    def _unique(cls, v: Any) -> Any:
        if isinstance(v, list) and len(set(v)) != len(v):
            fail("duplicate seeds")
        return v

    @field_validator("grid")
    @classmethod
    def _no_seed(cls, v: dict[str, list[Any]] | None) -> dict[str, list[Any]] | None:
        if v is not None and "seed" in v:
            fail("use seeds: for seeds", "seed")
        return v

    def seed_list(self, default: int) -> list[int]:
        if self.seeds is None:
            return [default]
        if isinstance(self.seeds, SeedRange):
            return list(range(self.seeds.start, self.seeds.start + self.seeds.count))
        return list(self.seeds)
