"""Closed-loop benchmarks: real-time factor of the paper's Fig. 2 (upper) case, both camera modes."""

from __future__ import annotations

import time
from typing import Any

from ..resources import examples_dir


def _rtf(camera: str, duration: float) -> float:
    from ..config import load_scenario
    from ..loop.closed_loop import ClosedLoop

    sc = load_scenario(examples_dir() / "fig2_upper.yaml").with_changes(
        duration=duration, camera_mode=camera
    )
    loop = ClosedLoop(sc)
    t0 = time.perf_counter()
    loop.run()
    return duration / (time.perf_counter() - t0)


def bench_loop(quick: bool) -> dict[str, Any]:
    return {
        "closed_loop_rtf_geometric": round(_rtf("geometric", 3.0 if quick else 9.0), 3),
        "closed_loop_rtf_rendered": round(_rtf("rendered", 1.0 if quick else 4.0), 3),
    }


BENCHMARKS = {"closed_loop": bench_loop}
