"""Camera benchmarks for ``pcnmpc bench``: one rendered and one geometric frame (see camera.py)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def _bench_perception(quick: bool) -> dict[str, Any]:
    from .camera import benchmark_frames

    frames = 40 if quick else 200
    return {
        "perception_frame_rendered": benchmark_frames("rendered", frames=frames),
        "perception_frame_geometric": benchmark_frames("geometric", frames=5 * frames),
    }


BENCHMARKS: dict[str, Callable[[bool], dict[str, Any]]] = {"perception": _bench_perception}
