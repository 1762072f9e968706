"""The one error type for users' mistakes (bad files, bad arguments)."""

from __future__ import annotations


class PcnmpcError(Exception):
    """Base class of every error pcnmpc raises on purpose."""


class ConfigError(PcnmpcError, ValueError):
    """A platform, scenario or sweep file (or mapping) is invalid.

    The message names the file and the field: ``quadrotor.yaml: propellers[3].direction: zero vector``.
    """

    def __init__(self, source: str | None, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}" if field else f"{where}{problem}")
