"""Running a scenario into a folder: the closed loop, then ``log.npz``, ``summary.json`` and the
record of what ran (``scenario.yaml``, ``version``, ``revision``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import ScenarioConfig, load_scenario
from ..io import atomic_write, atomic_write_json, jsonable
from .closed_loop import ClosedLoop, RunResult
from .folders import prepare_run_dir
from .record import write_record

__all__ = ["default_out_dir", "run_closed_loop", "write_outputs"]


def run_closed_loop(
    scenario: ScenarioConfig | str | Path,
    *,
    out: str | Path | None = None,
    overwrite: bool = False,
    camera: str | None = None,
    perception: bool | None = None,
    progress: bool = False,
    on_control: Callable[[ClosedLoop, float], None] | None = None,
    on_written: Callable[[RunResult, Path], None] | None = None,
    on_camera: Callable[..., None] | None = None,
) -> RunResult:
    """Run one scenario; with ``out``, write ``log.npz``, ``summary.json``, ``scenario.yaml`` (the
    scenario as run, overrides applied), ``version`` and, from a source tree, ``revision`` there.

    ``out`` must be missing or empty, unless ``overwrite`` (then a run folder in it is cleared first;
    a folder holding anything else is refused: :class:`pcnmpc.loop.folders.OutputError`).
    ``on_written(result, out)`` is called once the files are written, also after Ctrl-C (the apps
    draw their figures there). An interrupted run (Ctrl-C) writes what it had, with
    ``completed: false``, then re-raises.
    """
    sc = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    out_dir = prepare_run_dir(out, overwrite=overwrite) if out is not None else None
    loop = ClosedLoop(
        sc, camera_mode=camera, perception=perception, on_control=on_control, on_camera=on_camera
    )
    if out_dir is not None:
        # A run killed before its end leaves this valid summary (completed: false), never a torn file.
        started = {
            "scenario": sc.name,
            "platform": sc.platform.name,
            "completed": False,
            "running": True,
        }
        atomic_write_json(out_dir / "summary.json", started)
        write_record(loop.scenario, out_dir)
    try:
        result = loop.run(progress=progress)
    except KeyboardInterrupt:
        result = loop.result()
        result.summary["completed"] = False
        result.summary["interrupted"] = True
        result.out_dir = out_dir
        if out_dir is not None:
            write_outputs(result, out_dir)
            if on_written is not None:
                on_written(result, out_dir)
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
    """``runs/<name>``, or ``runs/<name>_2``, ... when that one holds something already: default
    folders never collide silently."""
    from .folders import free_run_dir

    return free_run_dir(Path("runs") / name)
