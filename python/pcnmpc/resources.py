"""Where the bundled platform files and scenarios are (installed package or source tree)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["examples_dir", "models_dir"]

_PKG = Path(__file__).resolve().parent


def _find(name: str) -> Path:
    installed = _PKG / "data" / name
    if installed.is_dir():
        return installed
    source = _PKG.parents[1] / name  # python/pcnmpc -> repository root
    if source.is_dir():
        return source
    raise FileNotFoundError(f"pcnmpc: bundled folder {name!r} not found")


def models_dir() -> Path:
    return _find("models")


def examples_dir() -> Path:
    return _find("examples")
