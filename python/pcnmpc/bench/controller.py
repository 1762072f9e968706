"""Benchmarks of the RTI N-MPC (formats.md ``pcnmpc bench``): prepare + feedback per control step in
a closed loop on the C++ model (a slow circle over a field of markers), the scaling with N, and
the CasADi reference solver on the same OCP."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..resources import models_dir
from .common import timing_stats

__all__ = ["BENCHMARKS", "rti_timings"]


def _markers(m: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(m)))
    xs = (np.arange(side) - (side - 1) / 2) * 0.5
    grid = np.array([[x, y, 0.0] for x in xs for y in xs])[:m]
    return grid + np.column_stack([rng.uniform(-0.05, 0.05, (m, 2)), np.zeros(m)])


def rti_timings(
    platform_name: str,
    nodes: int = 25,
    markers: int = 10,
    perception: bool = True,
    steps: int = 400,
    warmup: int = 50,
    parts: dict[str, Any] | None = None,
    on_step: Callable[[int, Any], None] | None = None,
    threads: int = 1,
) -> dict[str, Any]:
    """Closed loop on the C++ model: per-step prepare + feedback time (us) and QP iterations.

    ``parts`` (if given) receives the ``prepare`` and ``feedback`` timings apart; ``on_step(i,
    controller)`` is called after every cycle ``i`` (warm-up included), e.g. to record its QP;
    ``threads``: the controller's ``prepare_threads``."""
    from .. import _core
    from ..config import load_platform
    from ..control.controller import Controller

    plat = load_platform(models_dir() / f"{platform_name}.yaml")
    model = plat.model()
    data = _core.PlatformData(model)
    ctl = Controller(
        plat,
        {"nodes": nodes, "perception": perception, "min_visible": 2},
        max_markers=max(16, markers),
    )
    ctl.set_markers(_markers(markers), traces=np.full(markers, 0.05))
    ctl.prepare_threads = threads

    def reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 0.4
        p = np.column_stack([0.4 * np.sin(w * t), 0.4 * (1 - np.cos(w * t)), 1.2 + 0 * t])
        v = np.column_stack([0.4 * w * np.cos(w * t), 0.4 * w * np.sin(w * t), 0 * t])
        return p, v, 0.0 * t

    ctl.set_reference_function(reference)
    x = np.concatenate([[0, 0, 1.2, 1, 0, 0, 0], np.zeros(6), plat.hover_thrusts()])
    dt = 1.0 / ctl.rate
    us, its, prep, feed = [], [], [], []
    for i in range(warmup + steps):
        cmd = ctl.step(i * dt, x)
        st = ctl.stats
        if on_step is not None:
            on_step(i, ctl)
        if i >= warmup:
            us.append(st.prepare_us + st.feedback_us)
            prep.append(st.prepare_us)
            feed.append(st.feedback_us)
            its.append(st.qp_iterations)
        u = (cmd - x[13:]) / dt
        x = np.asarray(model.rk4(data, x, u, dt)[0])
        x[3:7] /= np.linalg.norm(x[3:7])
        x[13:] = cmd
    out = timing_stats(us)
    out["qp_iterations_median"] = float(np.median(its))
    out["qp_iterations_max"] = int(np.max(its))
    if parts is not None:
        parts["prepare"] = timing_stats(prep)
        parts["feedback"] = timing_stats(feed)
    return out


def _bench_rti_vehicle(name: str, plat: str, quick: bool) -> dict[str, Any]:
    steps = 100 if quick else 400
    out: dict[str, Any] = {}
    parts: dict[str, Any] = {}
    out[f"rti_{name}_n25_m10"] = rti_timings(plat, 25, 10, True, steps, parts=parts)
    if name == "quadrotor":  # the split, to compare the QP and the rest with another solver
        out[f"rti_prepare_{name}_n25_m10"] = parts["prepare"]
        out[f"rti_feedback_{name}_n25_m10"] = parts["feedback"]
        # The same with prepare() on two threads (an option: it pays only with a free core).
        parts2: dict[str, Any] = {}
        out[f"rti_{name}_n25_m10_threads2"] = rti_timings(
            plat, 25, 10, True, steps, parts=parts2, threads=2
        )
        out[f"rti_prepare_{name}_n25_m10_threads2"] = parts2["prepare"]
    out[f"rti_{name}_n25_m64"] = rti_timings(plat, 25, 64, True, steps)
    out[f"rti_{name}_n25_baseline"] = rti_timings(plat, 25, 10, False, steps)
    return out


def _bench_rti_scaling(quick: bool) -> dict[str, Any]:
    steps = 100 if quick else 400
    out: dict[str, Any] = {}
    nodes = [10, 25, 50, 100]
    med = [rti_timings("quadrotor", n, 10, True, steps // 2)["median"] for n in nodes]
    out["rti_scaling"] = {"nodes": nodes, "median_us": med}
    return out


def _bench_reference_solver(quick: bool) -> dict[str, Any]:
    """Same OCP, same warm start: our SQP (RTI iterations at a fixed time) to convergence vs
    CasADi + fatrop, quadrotor, 10 markers, perception on."""
    from ..config import load_platform
    from ..control.controller import Controller
    from ..control.reference_solver import CasadiOcp, paper_ocp_settings

    plat = load_platform(models_dir() / "quadrotor.yaml")
    ctl = Controller(plat, {"perception": True, "min_visible": 2})
    ctl.set_markers(_markers(10))
    ctl.set_reference([0.8, 0.3, 1.2], yaw=0.3)
    core = ctl.core
    s = paper_ocp_settings(core.settings)  # the same OCP on both sides
    q = s.qp
    q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = 1e-9
    s.qp = q
    core.settings = s
    x0 = np.concatenate([[0, 0, 1.0, 1, 0, 0, 0], np.zeros(6), plat.hover_thrusts()])
    core.initialize(x0)
    X0, U0 = ctl.predicted_states(), ctl.predicted_inputs()
    t0 = time.perf_counter()
    iters = 0
    for iters in range(1, 101):
        core.prepare(0.0)
        if iters > 1 and core.stats.defect_max < 1e-9:
            break
        core.feedback(x0)
    ours_us = (time.perf_counter() - t0) * 1e6
    ocp = CasadiOcp(ctl)
    reps = 1 if quick else 3
    times, res = [], None
    for _ in range(reps):
        res = ocp.solve(x0, X0, U0)
        times.append(res.solve_time_s * 1e6)
    assert res is not None
    return {
        "reference_solver": {
            "name": f"casadi+{res.solver}",
            "ours_median_us": round(ours_us, 1),
            "ours_sqp_iterations": iters,
            "reference_median_us": round(float(np.median(times)), 1),
            "ratio": round(ours_us / float(np.median(times)), 5),
            "max_input_difference": float(np.abs(res.u0 - ctl.predicted_inputs()[0]).max()),
            "reference_success": bool(res.success),
        }
    }


BENCHMARKS = {
    "rti_quadrotor": lambda quick: _bench_rti_vehicle("quadrotor", "quadrotor", quick),
    "rti_hexarotor": lambda quick: _bench_rti_vehicle("hexarotor", "hexarotor_tilted", quick),
    "rti_scaling": _bench_rti_scaling,
    "reference_solver": _bench_reference_solver,
}
