"""``pcnmpc demo``: the default scenario and its baseline, with figures."""

from __future__ import annotations

import sys
from pathlib import Path

from ..config import load_scenario
from ..errors import ConfigError
from ..loop.run import default_out_dir
from ..resources import examples_dir
from .plots import plot_comparison
from .run import _one_line, _sigterm_as_interrupt, run_scenario

__all__ = ["run_demo"]


def run_demo(*, out: str | None = None, plot: bool = True, progress: bool = True) -> int:
    """The default scenario (``examples/demo.yaml``) and its baseline, with figures: a new user's
    first command. The comparison figure shows what the perception terms do."""
    path = examples_dir() / "demo.yaml"
    if not path.is_file():
        raise ConfigError(str(path), "", "the demo scenario is missing from this installation")
    out_dir = Path(out) if out else default_out_dir("demo")
    sc = load_scenario(path)
    _sigterm_as_interrupt()
    try:
        on = run_scenario(sc, out=out_dir, plot=plot, progress=progress)
        off = run_scenario(
            sc, out=out_dir / "baseline", perception=False, plot=plot, progress=progress
        )
    except KeyboardInterrupt:
        print(f"interrupted: partial results in {out_dir}", file=sys.stderr)
        return 130
    print(_one_line(on.summary, out_dir))
    print(_one_line(off.summary, out_dir / "baseline"))
    if plot:
        fig = plot_comparison(
            on.log,
            off.log,
            out_dir / "comparison.png",
            title=sc.name,
            n_min=sc.controller.min_visible,
        )
        print(f"perception on vs off: {fig}")
    return 0
