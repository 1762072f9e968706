"""``qp_recorded`` (formats.md ``pcnmpc bench``): the OCP-QP solver alone on QPs recorded from the
controller in the bench loop of ``rti_*`` (after 60, 100 and 150 cycles), cold start, with the
controller's QP settings but the tolerance ``TOL`` (issue 15's comparison with HPIPM was made at
1e-6; the controller itself solves to 3e-5), so that the QP can be compared with another solver on
the very QPs the controller solves. Also saves and loads recorded QPs (``.npz``) for profiling."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .controller import rti_timings

__all__ = ["BENCHMARKS", "load_qps", "record_qps", "save_qps", "solve_timings"]

CYCLES = (60, 100, 150)
TOL = 1e-6  # all four of the QP's tolerances in this bench
# name -> (platform file, perception on)
CASES = {
    "quadrotor_m10": ("quadrotor", True),
    "quadrotor_baseline": ("quadrotor", False),
    "hexarotor_m10": ("hexarotor_tilted", True),
}
_LISTS = (
    "A B b Q S R q r idxbx idxbu lbx ubx lbu ubu C D lg ug idxs Zl Zu zl zu".split()
)  # every per-node field of OcpQp
_DIMS = ("nx", "nu", "nbx", "nbu", "ng", "ns")


def record_qps(platform_name: str, perception: bool, cycles=CYCLES) -> tuple[list[Any], Any]:
    """The QPs the controller solved at the given cycles of the bench loop (10 markers, N = 25),
    and its QP settings."""
    qps: list[Any] = []
    settings: list[Any] = []

    def grab(i: int, ctl: Any) -> None:
        if i in cycles:
            qps.append(ctl.core.qp_copy())
            settings.append(ctl.core.settings.qp)

    warmup = 50
    rti_timings(
        platform_name, 25, 10, perception, max(cycles) + 1 - warmup, warmup=warmup, on_step=grab
    )
    return qps, settings[0]


def save_qps(path: str | Path, qps: list[Any]) -> None:
    """Write QPs to one ``.npz`` (``load_qps`` reads them back)."""
    arrays: dict[str, np.ndarray] = {"count": np.array(len(qps))}
    for i, qp in enumerate(qps):
        d = qp.dims
        arrays[f"{i}/N"] = np.array(d.N)
        for f in _DIMS:
            arrays[f"{i}/{f}"] = np.array(getattr(d, f))
        for f in _LISTS:
            for k, a in enumerate(getattr(qp, f)):
                arrays[f"{i}/{f}/{k}"] = np.array(a)
    np.savez(path, **arrays)


def load_qps(path: str | Path) -> list[Any]:
    from .. import _core

    out = []
    with np.load(path) as z:
        for i in range(int(z["count"])):
            dims = _core.OcpQpDims(
                int(z[f"{i}/N"]), *[list(map(int, z[f"{i}/{f}"])) for f in _DIMS]
            )
            qp = _core.OcpQp(dims)
            for f in _LISTS:
                for k in range(len(getattr(qp, f))):
                    getattr(qp, f"set_{f}")(k, z[f"{i}/{f}/{k}"])
            out.append(qp)
    return out


def solve_timings(
    qps: list[Any], settings: Any, reps: int, tol: float | None = None
) -> dict[str, Any]:
    """Cold-start solves of each QP, interleaved; the solver's own timing (us). ``tol``: all four
    tolerances (None: those of ``settings``)."""
    from .. import _core

    settings.warm_start = False
    if tol is not None:
        settings.tol_stat = settings.tol_eq = settings.tol_ineq = settings.tol_comp = tol
    solvers = [_core.OcpQpSolver(qp.dims, settings) for qp in qps]
    sols = [_core.OcpQpSolution(qp.dims) for qp in qps]
    samples: list[list[float]] = [[] for _ in qps]
    for rep in range(reps + 5):
        for j, qp in enumerate(qps):
            solvers[j].solve(qp, sols[j])
            if rep >= 5:  # warm-up of caches and branch predictors
                samples[j].append(solvers[j].stats.solve_time_us)
    per_qp = []
    for j, s in enumerate(samples):
        st = solvers[j].stats
        per_qp.append(
            {
                "min": round(float(np.min(s)), 3),
                "median": round(float(np.median(s)), 3),
                "iterations": int(st.iterations),
                "status": st.status.name,
                "objective": float(sols[j].objective),
            }
        )
    return {
        "min": round(float(np.mean([p["min"] for p in per_qp])), 3),
        "median": round(float(np.mean([p["median"] for p in per_qp])), 3),
        "iterations": max(p["iterations"] for p in per_qp),
        "per_qp": per_qp,
    }


def _bench_qp_recorded(quick: bool) -> dict[str, Any]:
    reps = 50 if quick else 300
    out: dict[str, Any] = {}
    for case, (plat, perception) in CASES.items():
        qps, settings = record_qps(plat, perception)
        out[case] = solve_timings(qps, settings, reps, TOL)
        out[case]["cycles"] = list(CYCLES)
        out[case]["tol"] = TOL
    return {"qp_recorded": out}


BENCHMARKS = {"qp_recorded": _bench_qp_recorded}
