"""Platform model entries of ``pcnmpc bench``: dynamics, Jacobians, RK4 and its sensitivities."""

from __future__ import annotations

from typing import Any

from ..config import load_platform
from ..resources import models_dir
from .common import timing_stats


def bench_platform(quick: bool) -> dict[str, Any]:
    out: dict[str, Any] = {}
    samples = 50 if quick else 300
    for name in ("quadrotor", "hexarotor_tilted"):
        model = load_platform(models_dir() / f"{name}.yaml").model()
        short = "quadrotor" if name == "quadrotor" else "hexarotor"
        for what in ("dynamics", "dynamics_jacobians", "rk4", "rk4_sensitivities"):
            out[f"{what}_{short}"] = timing_stats(model.benchmark(what, samples=samples))
    return out
