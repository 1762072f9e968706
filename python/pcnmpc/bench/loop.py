"""Closed-loop benchmarks: real-time factor of the paper's Fig. 2 (upper) case, both camera modes.

Each mode flies the case several times (a shared machine's wall clock moves by up to 2x between
runs): ``closed_loop_rtf_*`` is the best run's wall-clock real-time factor, as the other entries
report their minimum time; ``closed_loop_runs`` has every run's, wall clock and CPU time (the
process's, Mesa's rendering threads included)."""

from __future__ import annotations

import time
from typing import Any

from ..resources import examples_dir


def _rtfs(camera: str, duration: float, runs: int) -> tuple[list[float], list[float]]:
    """(wall-clock, CPU-time) real-time factors of ``runs`` flights of ``duration`` s."""
    from ..config import load_scenario
    from ..loop.closed_loop import ClosedLoop

    sc = load_scenario(examples_dir() / "fig2_upper.yaml").with_changes(
        duration=duration, camera_mode=camera
    )
    wall, cpu = [], []
    for _ in range(runs):
        loop = ClosedLoop(sc)
        w0, c0 = time.perf_counter(), time.process_time()
        loop.run()
        wall.append(round(duration / (time.perf_counter() - w0), 3))
        cpu.append(round(duration / (time.process_time() - c0), 3))
        close = getattr(loop.camera, "close", None)
        if close is not None:
            close()  # the rendered camera's GL context
    return wall, cpu


def bench_loop(quick: bool) -> dict[str, Any]:
    runs = 1 if quick else 3
    g_wall, g_cpu = _rtfs("geometric", 3.0 if quick else 9.0, runs)
    r_wall, r_cpu = _rtfs("rendered", 1.0 if quick else 4.0, runs)
    return {
        "closed_loop_rtf_geometric": max(g_wall),
        "closed_loop_rtf_rendered": max(r_wall),
        "closed_loop_runs": {
            "run": list(range(1, runs + 1)),
            "rtf_geometric": g_wall,
            "cpu_rtf_geometric": g_cpu,
            "rtf_rendered": r_wall,
            "cpu_rtf_rendered": r_cpu,
        },
    }


BENCHMARKS = {"closed_loop": bench_loop}
