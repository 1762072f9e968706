"""What people run: :func:`run_scenario` with its figures, the demo, and the ``pcnmpc`` command."""

from __future__ import annotations

from .run import run_scenario

__all__ = ["run_scenario"]
