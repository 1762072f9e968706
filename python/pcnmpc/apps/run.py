"""Running scenarios for people: :func:`run_scenario` (the closed loop, its files and its figures), the
``pcnmpc run`` command and the one-line result."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config import ScenarioConfig, load_scenario
from ..errors import PcnmpcError
from ..io import jsonable
from ..loop.closed_loop import ClosedLoop, RunResult
from ..loop.run import default_out_dir, run_closed_loop
from .plots import plot_run

__all__ = ["run_scenario", "run_scenario_cli"]


def run_scenario(
    scenario: ScenarioConfig | str | Path,
    *,
    out: str | Path | None = None,
    camera: str | None = None,
    perception: bool | None = None,
    plot: bool = False,
    progress: bool = False,
    on_control: Callable[[ClosedLoop, float], None] | None = None,
) -> RunResult:
    """Run one scenario; with ``out``, write ``log.npz``, ``summary.json`` (and with ``plot`` the
    figures) there.

    An interrupted run (Ctrl-C) still writes what it had, with ``completed: false``, then re-raises.
    """

    def figures(result: RunResult, out_dir: Path) -> None:
        plot_run(result.log, result.summary, out_dir)

    return run_closed_loop(
        scenario,
        out=out,
        camera=camera,
        perception=perception,
        progress=progress,
        on_control=on_control,
        on_written=figures if plot else None,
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
) -> int:
    import json

    sc = load_scenario(path)
    if perception is False:
        name = f"{sc.name}_baseline"
    else:
        name = sc.name
    out_dir = Path(out) if out else default_out_dir(name)
    _sigterm_as_interrupt()
    try:
        res = run_scenario(
            sc, out=out_dir, camera=camera, perception=perception, plot=plot, progress=progress
        )
    except KeyboardInterrupt:
        print(f"interrupted: partial results in {out_dir}", file=sys.stderr)
        return 130
    except PcnmpcError:
        raise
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
