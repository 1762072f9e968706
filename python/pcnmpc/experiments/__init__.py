"""Studies of many runs: sweeps over seeds, settings and scenes, and the executors that run them."""

from __future__ import annotations

from .sweep import Executor, LocalProcessExecutor, SerialExecutor, load_sweep, run_sweep

__all__ = ["Executor", "LocalProcessExecutor", "SerialExecutor", "load_sweep", "run_sweep"]
