"""The building blocks of the file models: a strict base, field types, and the one-line errors.

A file is first validated by a pydantic model (``*Spec``: what a file may say, and its JSON
Schema), then turned into the immutable values the package uses (``*Config``). Pydantic's
:class:`~pydantic.ValidationError` becomes the project's :class:`~pcnmpc.errors.ConfigError`
``file: field.path: problem`` (the first error only), phrased as formats.md promises.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, NoReturn

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Tag,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError

from ..errors import ConfigError

# ---------------------------------------------------------------------------------------- errors


def fail(problem: str, *at: str | int) -> NoReturn:
    """Reject a value with ``problem``; ``at`` names a field below the one being validated."""
    raise PydanticCustomError("config", "{problem}", {"problem": problem, "at": at})


_TAGS: set[str] = set()


def tag(name: str) -> Tag:
    """The tag of one member of a union chosen by a function (not a field: left out of paths)."""
    _TAGS.add(name)
    return Tag(name)


def kind(value: Any) -> str:
    """What a YAML value is, in words (``a string``, ``a list``, ...)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, Mapping):
        return "a mapping"
    return type(value).__name__


def field_path(loc: tuple[str | int, ...] | list[str | int]) -> str:
    """``("propellers", 3, "direction")`` -> ``propellers[3].direction``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out = f"{out}.{part}" if out else part
    return out


def _got(err: Mapping[str, Any]) -> str:
    return f", got {err['input']!r}" if "input" in err else ""


def _phrase(err: Mapping[str, Any]) -> str:
    """The project's words for a pydantic error."""
    t, ctx, value = err["type"], err.get("ctx") or {}, err.get("input")
    if t == "missing":
        return "missing required field"
    if t in ("model_type", "dict_type", "model_attributes_type"):
        return f"expected a mapping, got {kind(value)}"
    if t in ("float_type", "float_parsing", "int_type", "int_parsing"):
        return f"expected a number, got {kind(value)}"
    if t == "finite_number":
        return "must be finite"
    if t == "bool_type":
        return f"expected true or false, got {kind(value)}"
    if t == "string_type":
        return f"expected a non-empty string, got {kind(value)}"
    if t in ("list_type", "tuple_type"):
        return f"expected a list, got {kind(value)}"
    if t in ("too_short", "string_too_short"):
        n = ctx.get("min_length", 1)
        return (
            "must not be empty"
            if n == 1
            else f"need at least {n} entries, got {ctx.get('actual_length')}"
        )
    if t in ("too_long", "string_too_long"):
        return f"at most {ctx.get('max_length')} entries, got {ctx.get('actual_length')}"
    bounds = {
        "greater_than": (">", "gt"),
        "greater_than_equal": (">=", "ge"),
        "less_than": ("<", "lt"),
        "less_than_equal": ("<=", "le"),
    }
    if t in bounds:
        op, key = bounds[t]
        return f"must be {op} {ctx.get(key)}{_got(err)}"
    if t == "literal_error":
        choices = str(ctx.get("expected", "")).replace("'", "").replace(" or ", ", ")
        return f"must be one of {choices}{_got(err)}"
    if t == "invalid_key":
        return "field names must be strings"
    return str(err.get("msg", t))


def config_error(
    exc: ValidationError, source: str | None, prefix: tuple[str | int, ...] = ()
) -> ConfigError:
    """The first error of ``exc`` as ``ConfigError(source, field.path, problem)``."""
    err = exc.errors(include_url=False)[0]
    loc: list[str | int] = [*prefix] + [p for p in err["loc"] if p not in _TAGS]
    if err["type"] == "config":
        ctx = err.get("ctx") or {}
        loc += list(ctx.get("at", ()))
        problem = str(ctx.get("problem", err["msg"]))
    else:
        problem = _phrase(err)
    return ConfigError(source, field_path(loc) or "<root>", problem)


# ------------------------------------------------------------------------------------ the base


class Spec(BaseModel):
    """A section of a file: strict types, unknown fields rejected (with the allowed ones named)."""

    # defer_build: the validators are built on first use, not when pcnmpc is imported.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, defer_build=True)

    @model_validator(mode="before")
    @classmethod
    def _known_fields(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data  # pydantic says "expected a mapping"
        allowed = cls.model_fields
        for key in data:
            if not isinstance(key, str):
                fail(f"field names must be strings, got {key!r}")
            if key not in allowed:
                fail(f"unknown field (allowed: {', '.join(sorted(allowed))})", key)
        return data


# ------------------------------------------------------------------------------------ the types


def _integer(value: Any) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(f"expected a number, got {kind(value)}")
    if isinstance(value, float):
        if not math.isfinite(value):
            fail("must be finite")
        if not value.is_integer():
            fail(f"expected an integer, got {value!r}")
        return int(value)
    return value


Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite number (an integer is a number; a boolean is not)."""


def integer(**bounds: int) -> Any:
    """An integer (``25`` or ``25.0``; not ``2.5``, not a boolean) within ``ge``/``le`` bounds."""
    # The bounds sit on the int itself (before the coercion), so that the JSON Schema shows them.
    return Annotated[int, Field(strict=True, **bounds), BeforeValidator(_integer)]


Int = integer()

Name = Annotated[str, Field(strict=True, min_length=1)]
"""A non-empty string."""


def vector(n: int, item: Any = Number, *, what: str | None = None, check: Any = None) -> Any:
    """A list of exactly ``n`` values of type ``item`` (``what`` words the shape error)."""

    def shape(value: Any) -> Any:
        if not isinstance(value, (list, tuple)):
            fail(what or f"expected a list of {n} numbers, got {kind(value)}")
        if len(value) != n:
            fail(what or f"expected {n} numbers, got {len(value)}")
        return list(value)

    extra = (AfterValidator(check),) if check is not None else ()
    return Annotated[
        (list[item], BeforeValidator(shape), Field(min_length=n, max_length=n), *extra)
    ]


Vec3 = vector(3)
