"""The closed loop (world, camera, filter, controller) and the ground-truth metrics of a run."""

from __future__ import annotations

from .closed_loop import ClosedLoop, RunResult
from .run import run_closed_loop

__all__ = ["ClosedLoop", "RunResult", "run_closed_loop"]
