"""Change the controller's weights and constraints while the vehicle flies (interactive tuning).

The paper's Fig. 2 (lower) case: with ``n_min = 2`` the quadrotor hovers above its goal, where a single
marker is in view. At ``--relax-at`` seconds the script sets ``n_min = 1`` from Python, between two
control cycles, and the vehicle descends to the goal; at ``--vision-at`` it raises the perception weight
``w``. No rebuild, no restart: the same controller object keeps running.

    python examples/live_tuning.py --plot
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from pcnmpc.apps.plots import plot_run
from pcnmpc.config import load_scenario
from pcnmpc.loop import ClosedLoop
from pcnmpc.loop.run import write_outputs

HERE = Path(__file__).resolve().parent


def run(
    scenario: str | Path = HERE / "fig2_lower.yaml",
    *,
    relax_at: float = 7.0,
    vision_at: float = 4.0,
    vision: float = 2.0,
    duration: float = 11.0,
    out: str | Path | None = None,
    plot: bool = False,
) -> dict[str, Any]:
    """Fly the scenario, change ``w`` at ``vision_at`` and ``n_min`` to 1 at ``relax_at``.

    Returns the heights before and after relaxing ``n_min`` and the run's summary.
    """
    sc = load_scenario(scenario).with_changes(duration=duration)
    changes: list[tuple[float, str]] = []

    def tune(loop: ClosedLoop, t: float) -> None:
        ctl = loop.controller
        if t >= vision_at and not any(c == "vision" for _, c in changes):
            ctl.set_weight("vision", vision)
            changes.append((t, "vision"))
        if t >= relax_at and ctl.min_visible != 1:
            ctl.min_visible = 1
            changes.append((t, "n_min"))

    loop = ClosedLoop(sc, on_control=tune)
    result = loop.run()
    log = result.log
    t, z = log["t"], log["p_true"][:, 2]
    before = float(np.mean(z[(t > relax_at - 1.0) & (t <= relax_at)]))
    after = float(np.mean(z[t > duration - 1.0]))
    if out is not None:
        write_outputs(result, Path(out))
        if plot:
            plot_run(result.log, result.summary, Path(out))
    return {
        "z_before_relax": before,
        "z_after_relax": after,
        "changes": changes,
        "summary": result.summary,
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--scenario", default=str(HERE / "fig2_lower.yaml"))
    ap.add_argument("--relax-at", type=float, default=7.0, help="time to set n_min = 1, s")
    ap.add_argument("--vision-at", type=float, default=4.0, help="time to change w, s")
    ap.add_argument("--vision", type=float, default=2.0, help="new perception weight w")
    ap.add_argument("--duration", type=float, default=11.0)
    ap.add_argument("--out", default="runs/live_tuning")
    ap.add_argument("--plot", action="store_true")
    a = ap.parse_args()
    r = run(
        a.scenario,
        relax_at=a.relax_at,
        vision_at=a.vision_at,
        vision=a.vision,
        duration=a.duration,
        out=a.out,
        plot=a.plot,
    )
    for t, what in r["changes"]:
        print(f"t = {t:5.2f} s: changed {what}")
    print(
        f"height above the goal with n_min = 2: {r['z_before_relax']:.2f} m; with n_min = 1: {r['z_after_relax']:.2f} m"
    )
    print(f"outputs in {a.out}")


if __name__ == "__main__":
    main()
