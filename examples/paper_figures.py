"""Reproduce the paper's figures: every case with perception and its baseline, side by side.

For each of Fig. 2 (upper, lower), Fig. 3 and Fig. 4 (quadrotor, hexarotor) this runs the scenario
with the perception terms and without them (the baseline: the same controller), writes both runs'
outputs under ``--out``, one comparison figure per case (for Fig. 3 in the paper's layout: also
roll/pitch and the six thrusts with their bounds), every figure of ``plot_run`` for the perception
runs of ``--details`` (default: Fig. 3), and a markdown table of the summaries.

    python examples/paper_figures.py --out docs/figures          # geometric camera
    python examples/paper_figures.py --cases fig2_upper --camera rendered
    python examples/paper_figures.py --out docs/figures --replot  # figures again, from the logs
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pcnmpc import run_scenario
from pcnmpc.apps.plots import plot_comparison

HERE = Path(__file__).resolve().parent
CASES = ["fig2_upper", "fig2_lower", "fig3_hexarotor", "fig4_quadrotor", "fig4_hexarotor"]
TITLES = {
    "fig2_upper": "Fig. 2 (upper): quadrotor, 2 m forward at z = 1 m",
    "fig2_lower": "Fig. 2 (lower): one marker visible from the goal, n_min = 2",
    "fig3_hexarotor": "Fig. 3: tilted hexarotor, 4 m forward at z = 1.5 m",
    "fig4_quadrotor": "Fig. 4 (top): quadrotor, 16 m path, markers aside",
    "fig4_hexarotor": "Fig. 4 (bottom): tilted hexarotor, same path and weights",
}
COLUMNS = [
    ("perception", "perception"),
    ("min_visible", "min visible"),
    ("visible_time_below_min_s", "time below n_min [s]"),
    ("tracking_rmse_m", "tracking RMSE [m]"),
    ("final_position_error_m", "final error [m]"),
    ("estimation_position_rmse_m", "estimation RMSE [m]"),
    ("crashed", "crashed"),
    ("solve_ms", "solve median / max [ms]"),
    ("qp_failures", "QP failures"),
]


def run(
    cases: list[str] | None = None,
    *,
    out: str | Path = "runs/paper",
    camera: str | None = None,
    duration: float | None = None,
    plot: bool = False,
    details: list[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run each case and its baseline; returns ``{case: {"on": summary, "off": summary}}``.

    ``plot``: every run's own figures; ``details``: those of the perception runs of these cases.
    """
    out = Path(out)
    results: dict[str, dict[str, Any]] = {}
    for name in cases or CASES:
        pair = {}
        logs = {}
        for key, perception in (("on", True), ("off", False)):
            from pcnmpc.config import load_scenario

            sc = load_scenario(HERE / f"{name}.yaml")
            if duration is not None:
                sc = sc.with_changes(duration=duration)
            own = plot or (perception and name in (details or ()))
            res = run_scenario(
                sc,
                perception=perception,
                camera=camera,
                out=out / f"{name}_{key}",
                overwrite=True,  # this script regenerates its own folders
                plot=own,
            )
            pair[key], logs[key] = res.summary, res.log
        _compare(name, logs, pair, out)
        results[name] = pair
    from pcnmpc.io import atomic_write_text

    atomic_write_text(out / "results.md", markdown_table(results) + machine_note())
    return results


def replot(
    cases: list[str] | None = None,
    *,
    out: str | Path = "runs/paper",
    plot: bool = False,
    details: list[str] | None = None,
) -> None:
    """Draw the figures again from the logs a previous :func:`run` left in ``out`` (no flight;
    ``results.md`` is left as it was)."""
    import json

    import numpy as np

    from pcnmpc.apps.plots import plot_run

    out = Path(out)
    for name in cases or CASES:
        pair, logs = {}, {}
        for key in ("on", "off"):
            d = out / f"{name}_{key}"
            with np.load(d / "log.npz") as f:
                logs[key] = dict(f)
            pair[key] = json.loads((d / "summary.json").read_text())
            if plot or (key == "on" and name in (details or ())):
                plot_run(logs[key], pair[key], d)
        _compare(name, logs, pair, out)


def _compare(name: str, logs: dict[str, Any], pair: dict[str, Any], out: Path) -> None:
    for s in pair.values():
        ms = s["mpc_solve_ms"]
        s["solve_ms"] = f"{ms['median']:.2f} / {ms['max']:.1f}"
    plot_comparison(
        logs["on"],
        logs["off"],
        out / f"{name}.png",
        title=TITLES.get(name, name),
        n_min=pair["on"]["n_min"],
        attitude=name.startswith("fig3"),
        thrust_bounds=tuple(pair["on"]["thrust_bounds"]),
    )


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}"
    return "n/a" if v is None else str(v)


def machine_note() -> str:
    """Solver times are wall-clock: say on what machine, under what load, they were taken."""
    import os

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"\nSolve times are wall-clock prepare + feedback on {os.cpu_count()} cores with a load "
        f"average of {load:.1f} when the runs ended. On a loaded machine a maximum far above the "
        "median while the QP takes its usual iterations (see a run's solver.png) is the process "
        "being preempted, not the solver.\n"
    )


def markdown_table(results: dict[str, dict[str, Any]]) -> str:
    head = "| case | " + " | ".join(label for _, label in COLUMNS) + " |"
    sep = "|---" * (len(COLUMNS) + 1) + "|"
    rows = [head, sep]
    for name, pair in results.items():
        for key in ("on", "off"):
            s = pair[key]
            rows.append(f"| {name} | " + " | ".join(_fmt(s.get(k)) for k, _ in COLUMNS) + " |")
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--cases", nargs="*", default=CASES, choices=CASES)
    ap.add_argument("--out", default="runs/paper")
    ap.add_argument("--camera", choices=("geometric", "rendered"))
    ap.add_argument("--plot", action="store_true", help="also every run's own figures")
    ap.add_argument(
        "--details",
        nargs="*",
        default=["fig3_hexarotor"],
        choices=CASES,
        help="cases whose perception run gets all its own figures (default: fig3_hexarotor)",
    )
    ap.add_argument(
        "--replot",
        action="store_true",
        help="only draw the figures again from the logs of an earlier run in --out",
    )
    a = ap.parse_args()
    if a.replot:
        replot(a.cases, out=a.out, plot=a.plot, details=a.details)
        print(f"figures in {a.out}")
        return
    results = run(a.cases, out=a.out, camera=a.camera, plot=a.plot, details=a.details)
    print(markdown_table(results))
    print(f"figures in {a.out}")


if __name__ == "__main__":
    main()
