"""Files the package writes: atomic writes (a crash never leaves a half-written file) and JSON records."""

from __future__ import annotations

from .atomic import atomic_write, atomic_write_json, atomic_write_text, jsonable

__all__ = ["atomic_write", "atomic_write_json", "atomic_write_text", "jsonable"]
