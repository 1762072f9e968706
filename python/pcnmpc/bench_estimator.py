"""ESKF entries of ``pcnmpc bench`` (found by ``pcnmpc.bench``): see ``pcnmpc.estimator.benchmark``."""

from __future__ import annotations

from typing import Any

from .estimator import benchmark


def _bench_eskf(quick: bool) -> dict[str, Any]:
    out = benchmark(repetitions=300 if quick else 3000)
    out.pop("eskf_bench_wall_s", None)
    return out


BENCHMARKS = {"eskf": _bench_eskf}
