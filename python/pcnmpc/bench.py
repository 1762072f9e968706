"""``pcnmpc bench``: timings of the C++ pieces and of the closed loop (formats.md).

Every timing is taken over many repetitions after a warm-up and reported in microseconds as
``median``, ``p99`` and ``min``. Benchmarks of pieces that fail to run report ``{"error": ...}``
instead of stopping the others.
"""

from __future__ import annotations

import os
import platform as _platform
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from .resources import models_dir

__all__ = ["register", "run_benchmarks", "time_calls", "timing_stats"]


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


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return _platform.processor() or _platform.machine()


def _bench_platform(quick: bool) -> dict[str, Any]:
    from .config import load_platform

    out: dict[str, Any] = {}
    samples = 50 if quick else 300
    for name in ("quadrotor", "hexarotor_tilted"):
        model = load_platform(models_dir() / f"{name}.yaml").model()
        short = "quadrotor" if name == "quadrotor" else "hexarotor"
        for what in ("dynamics", "dynamics_jacobians", "rk4", "rk4_sensitivities"):
            out[f"{what}_{short}"] = timing_stats(model.benchmark(what, samples=samples))
    return out


# name -> (function(quick) -> dict of entries). Later pieces register theirs here.
_BENCHES: dict[str, Callable[[bool], dict[str, Any]]] = {
    "platform": _bench_platform,
}


def register(name: str, fn: Callable[[bool], dict[str, Any]]) -> None:
    _BENCHES[name] = fn


def _load_optional_benches() -> None:
    """Benchmarks of the controller, filter, camera and closed loop live next to their code."""
    import importlib

    for mod in ("bench_controller", "bench_qp", "bench_estimator", "bench_camera", "bench_loop"):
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
