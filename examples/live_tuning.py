"""Change the controller's weights and constraints while the vehicle flies (interactive tuning).

The paper's Fig. 2 (lower) case: the goal (2, 0, 1) sees a single marker, so with ``n_min = 2`` the
quadrotor holds above it, where two are in view. At ``--vision-at`` seconds the script changes the
perception weight ``w``, at ``--relax-at`` it sets ``n_min = 1``, from Python, between two control
cycles, and the vehicle descends towards the goal. With the defaults it holds z = 1.39 m before 7 s
and is at 1.16 m over the last second (11 s); with both changes at 6 s and 20 s of flight it settles
at 1.125 m, not on the goal: with one marker in view the perception cost still pulls the camera up. No rebuild, no restart: the same
controller object keeps running. The log records the settings in force at every step and the summary
judges the visible count against the ``n_min`` then in force (``n_min_changes``, ``settings_changes``).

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

    Returns the heights z (world, m) over the second before relaxing ``n_min`` and over the last
    second, the goal's height, the changes made and the run's summary.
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
    after = float(np.mean(z[t > t[-1] - 1.0]))
    if out is not None:
        write_outputs(result, Path(out))
        if plot:
            plot_run(result.log, result.summary, Path(out))
    return {
        "z_before_relax": before,
        "z_after_relax": after,
        "z_goal": float(log["goal"][2]),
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
    zg = r["z_goal"]
    zb, za = r["z_before_relax"], r["z_after_relax"]
    print(
        f"height z with n_min = 2 (the second before {a.relax_at:g} s): {zb:.3f} m, "
        f"{zb - zg:+.3f} m from the goal's z = {zg:.2f} m"
    )
    print(f"height z with n_min = 1 (the last second): {za:.3f} m, {za - zg:+.3f} m from the goal")
    s = r["summary"]
    print(
        f"summary: n_min {s['n_min']} then {s['n_min_changes']}, time below the n_min in force "
        f"{s['visible_time_below_min_s']:.2f} s, fewest markers truly in view {s['min_visible']}"
    )
    print(f"outputs in {a.out}")


if __name__ == "__main__":
    main()
