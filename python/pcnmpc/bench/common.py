"""Timing helpers shared by the benchmarks: wall-clock samples and their statistics."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

__all__ = ["time_calls", "timing_stats"]


def timing_stats(samples_us: Iterable[float]) -> dict[str, float]:
    a = np.asarray(list(samples_us), dtype=float)
    return {
        "median": round(float(np.median(a)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "min": round(float(a.min()), 3),
        "samples": int(a.size),
    }


def time_calls(fn: Callable[[], Any], reps: int, warmup: int = 10) -> list[float]:
    """Wall-clock time of each call of ``fn`` in microseconds, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e6)
    return out
