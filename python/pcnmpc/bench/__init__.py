"""``pcnmpc bench``: timings of the C++ pieces and of the closed loop (formats.md).

Every timing is taken over many repetitions after a warm-up and reported in microseconds as
``median``, ``p99`` and ``min``. Benchmarks of pieces that fail to run report ``{"error": ...}``
instead of stopping the others.
"""

from __future__ import annotations

import os
import platform as _platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .common import time_calls, timing_stats
from .platform import bench_platform

__all__ = ["register", "run_benchmarks", "time_calls", "timing_stats"]


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return _platform.processor() or _platform.machine()


# name -> (function(quick) -> dict of entries). Later pieces register theirs here.
_BENCHES: dict[str, Callable[[bool], dict[str, Any]]] = {
    "platform": bench_platform,
}


def register(name: str, fn: Callable[[bool], dict[str, Any]]) -> None:
    _BENCHES[name] = fn


def _load_optional_benches() -> None:
    """The benchmarks of the controller, filter, camera and closed loop, one module each."""
    import importlib

    for mod in ("controller", "estimator", "camera", "loop"):
        try:
            m = importlib.import_module(f".{mod}", __package__)
        except ImportError:
            continue
        reg = getattr(m, "BENCHMARKS", {})
        for k, v in reg.items():
            _BENCHES.setdefault(k, v)


def run_benchmarks(quick: bool = False, only: list[str] | None = None) -> dict[str, Any]:
    """Run every benchmark (or those whose group name starts with one of ``only``)."""
    _load_optional_benches()
    result: dict[str, Any] = {}
    for name, fn in _BENCHES.items():
        if only and not any(name.startswith(o) for o in only):
            continue
        try:
            result.update(fn(quick))
        except Exception as exc:  # one failing benchmark never hides the others
            result[name] = {"error": f"{type(exc).__name__}: {exc}"}
    result["machine"] = {
        "cpu": _cpu_name(),
        "cores": os.cpu_count() or 1,
        "python": _platform.python_version(),
    }
    return result
