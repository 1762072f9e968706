"""Running a scenario into a folder: the closed loop, then ``log.npz`` and ``summary.json``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import ScenarioConfig, load_scenario
from ..io import atomic_write, atomic_write_json, jsonable
from .closed_loop import ClosedLoop, RunResult

__all__ = ["default_out_dir", "run_closed_loop", "write_outputs"]


def run_closed_loop(
    scenario: ScenarioConfig | str | Path,
    *,
    out: str | Path | None = None,
    camera: str | None = None,
    perception: bool | None = None,
    progress: bool = False,
    on_control: Callable[[ClosedLoop, float], None] | None = None,
    on_written: Callable[[RunResult, Path], None] | None = None,
) -> RunResult:
    """Run one scenario; with ``out``, write ``log.npz`` and ``summary.json`` there.

    ``on_written(result, out)`` is called once they are written (the apps draw their figures
    there). An interrupted run (Ctrl-C) still writes what it had, with ``completed: false``, then
    re-raises.
    """
    sc = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    loop = ClosedLoop(sc, camera_mode=camera, perception=perception, on_control=on_control)
    out_dir = Path(out) if out is not None else None
    if out_dir is not None:
        # A run killed before its end leaves this valid summary (completed: false), never a torn file.
        out_dir.mkdir(parents=True, exist_ok=True)
        started = {
            "scenario": sc.name,
            "platform": sc.platform.name,
            "completed": False,
            "running": True,
        }
        atomic_write_json(out_dir / "summary.json", started)
    try:
        result = loop.run(progress=progress)
    except KeyboardInterrupt:
        result = loop.result()
        result.summary["completed"] = False
        result.summary["interrupted"] = True
        if out_dir is not None:
            write_outputs(result, out_dir)
        raise
    result.out_dir = out_dir
    if out_dir is not None:
        write_outputs(result, out_dir)
        if on_written is not None:
            on_written(result, out_dir)
    return result


def write_outputs(result: RunResult, out_dir: Path) -> None:
    """``log.npz`` then ``summary.json``, each written atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    log = {k: v for k, v in result.log.items() if v.dtype != object}
    atomic_write(out_dir / "log.npz", lambda fh: np.savez_compressed(fh, **log))
    atomic_write_json(out_dir / "summary.json", jsonable(result.summary))


def default_out_dir(name: str) -> Path:
    return Path("runs") / name
