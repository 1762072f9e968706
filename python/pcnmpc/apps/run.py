"""Running scenarios for people: :func:`run_scenario` (the closed loop, its files and its figures), the
``pcnmpc run`` command and the one-line result."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config import ScenarioConfig, load_scenario
from ..io import jsonable
from ..loop.closed_loop import ClosedLoop, RunResult
from ..loop.run import default_out_dir, run_closed_loop
from .plots import plot_run

__all__ = ["run_scenario", "run_scenario_cli"]


def run_scenario(
    scenario: ScenarioConfig | str | Path,
    *,
    out: str | Path | None = None,
    overwrite: bool = False,
    camera: str | None = None,
    perception: bool | None = None,
    plot: bool = False,
    progress: bool = False,
    on_control: Callable[[ClosedLoop, float], None] | None = None,
    mcap: bool = False,
) -> RunResult:
    """Run one scenario (a :class:`ScenarioConfig`, a path or a bundled name such as
    ``"fig2_upper"``) and return its :class:`RunResult` (``summary``, ``log``).

    With ``out``, write ``log.npz``, ``summary.json``, ``scenario.yaml`` (the scenario as run),
    ``version`` (with ``plot`` the figures, with ``mcap`` the Foxglove-readable ``run.mcap``, images
    included in rendered mode) there. ``out`` must be missing or empty unless ``overwrite``, which
    clears the run folder first. ``camera`` (``"rendered"`` or ``"geometric"``) and ``perception``
    (False: the baseline) override the scenario. An interrupted run (Ctrl-C) still writes what it
    had, figures included, with ``completed: false``, then re-raises.
    """
    sc = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    images = None
    if mcap:
        from ..io.mcap import ImageRecorder

        images = ImageRecorder() if (camera or sc.camera_mode) == "rendered" else None

    def outputs(result: RunResult, out_dir: Path) -> None:
        if plot:
            plot_run(result.log, result.summary, out_dir)
        if mcap:
            from ..io.mcap import write_mcap

            frames = images.frames if images is not None else ()
            write_mcap(out_dir / "run.mcap", result.log, result.summary, images=frames)

    return run_closed_loop(
        sc,
        out=out,
        overwrite=overwrite,
        camera=camera,
        perception=perception,
        progress=progress,
        on_control=on_control,
        on_written=outputs if (plot or mcap) else None,
        on_camera=images,
    )


def run_scenario_cli(
    path: str,
    *,
    out: str | None,
    camera: str | None,
    perception: bool | None,
    plot: bool,
    as_json: bool,
    progress: bool,
    overwrite: bool = False,
    mcap: bool = False,
) -> int:
    import json

    sc = load_scenario(path)
    if perception is False:
        name = f"{sc.name}_baseline"
    else:
        name = sc.name
    if out:
        out_dir = Path(out)
    elif overwrite:
        out_dir = Path("runs") / name  # the default folder itself, cleared
    else:
        out_dir = default_out_dir(name)  # runs/<name>, or runs/<name>_2, ... if taken
    _sigterm_as_interrupt()
    try:
        res = run_scenario(
            sc,
            out=out_dir,
            overwrite=overwrite,
            camera=camera,
            perception=perception,
            plot=plot,
            progress=progress,
            mcap=mcap,
        )
    except KeyboardInterrupt:
        print(f"interrupted: partial results in {out_dir}", file=sys.stderr)
        return 130
    s = res.summary
    if as_json:
        print(json.dumps(jsonable(s), indent=2))
    else:
        print(_one_line(s, out_dir))
    return 0


def _one_line(s: dict[str, Any], out_dir: Path) -> str:
    def fmt(v: Any, spec: str) -> str:
        return "n/a" if v is None else format(v, spec)

    return (
        f"{s['scenario']} ({s['platform']}, {s['camera_mode']}, perception "
        f"{'on' if s['perception'] else 'off'}): completed={s['completed']} crashed={s['crashed']} "
        f"min_visible={s['min_visible']} below_min={s['visible_time_below_min_s']:.2f}s "
        f"tracking_rmse={fmt(s['tracking_rmse_m'], '.3f')}m final_err={fmt(s['final_position_error_m'], '.3f')}m "
        f"est_rmse={fmt(s['estimation_position_rmse_m'], '.3f')}m "
        f"mpc={fmt(s['mpc_solve_ms']['median'], '.2f')}ms rtf={fmt(s['real_time_factor'], '.1f')} -> {out_dir}"
    )


def _sigterm_as_interrupt() -> None:
    """SIGTERM ends a run like Ctrl-C: outputs are written with ``completed: false``."""

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not in the main thread
        pass
