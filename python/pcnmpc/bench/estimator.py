"""ESKF entries of ``pcnmpc bench``: predict and marker-update times against the number of markers."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .. import _core
from ..estimation.eskf import EskfSettings
from .common import timing_stats


def _bench_one(n: int, repetitions: int, seed: int) -> tuple[list[float], list[float]]:
    """Predict and marker-update times (us, measured inside C++) with n markers in the map."""
    rng = np.random.default_rng(seed)
    s = EskfSettings()
    s.marker_confirmations = 1
    f = _core.Eskf(n, s)
    f.reset(
        0.0, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3)
    )
    cov = np.diag([1e-4, 1e-4, 4e-4, 3e-4, 3e-4, 1e-4])
    q_down = np.array([0.0, 1.0, 0.0, 0.0])  # marker faces up, body looks down
    markers = [np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -1.0]) for _ in range(n)]
    t = 0.0
    for i, p in enumerate(markers):
        f.update_marker(t, i, p, q_down, cov)
    if f.num_markers != n:
        raise RuntimeError(f"benchmark: {f.num_markers} of {n} markers mapped")
    predict_us: list[float] = []
    update_us: list[float] = []
    dt = 0.002
    for k in range(repetitions):
        t += dt
        f.predict(t)
        predict_us.append(f.stats.last_predict_us)
        f.process_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        i = k % max(n, 1)
        if n:
            f.update_marker(t, i, markers[i] + 1e-3 * rng.standard_normal(3), q_down, cov)
            update_us.append(f.stats.last_update_us)
    return predict_us, update_us


def benchmark(
    markers: Sequence[int] = (4, 10, 16, 64), repetitions: int = 3000, seed: int = 0
) -> dict[str, Any]:
    """ESKF timings in the ``pcnmpc bench --json`` format (formats.md), in microseconds.

    Returns ``eskf_predict_m10``, ``eskf_marker_update_m10`` and ``eskf_scaling`` (with the marker
    update medians too). Timings come from the filter's own clock (``stats.last_*_us``), so the
    Python call overhead is not counted.
    """
    out: dict[str, Any] = {}
    sizes = sorted(set(markers) | {10})
    pred_med: list[float] = []
    upd_med: list[float] = []
    t0 = time.perf_counter()
    for n in sizes:
        _bench_one(n, 200, seed)  # warm-up
        p_us, u_us = _bench_one(n, repetitions, seed)
        if n == 10:
            out["eskf_predict_m10"] = timing_stats(p_us)
            out["eskf_marker_update_m10"] = timing_stats(u_us)
        if n in markers:
            pred_med.append(timing_stats(p_us)["median"])
            upd_med.append(timing_stats(u_us)["median"])
    out["eskf_scaling"] = {
        "markers": [n for n in sizes if n in markers],
        "predict_median_us": pred_med,
        "marker_update_median_us": upd_med,
    }
    out["eskf_bench_wall_s"] = time.perf_counter() - t0
    return out


def _bench_eskf(quick: bool) -> dict[str, Any]:
    out = benchmark(repetitions=300 if quick else 3000)
    out.pop("eskf_bench_wall_s", None)
    return out


BENCHMARKS = {"eskf": _bench_eskf}
