"""Reproduce the paper's figures: every case with perception and its baseline, side by side.

For each of Fig. 2 (upper, lower), Fig. 3 and Fig. 4 (quadrotor, hexarotor) this runs the scenario
with the perception terms and without them (the baseline: the same controller), writes both runs'
outputs under ``--out``, one comparison figure per case and a markdown table of the summaries.

    python examples/paper_figures.py --out docs/figures          # geometric camera
    python examples/paper_figures.py --cases fig2_upper --camera rendered
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pcnmpc import run_scenario
from pcnmpc.apps.plots import plot_comparison

HERE = Path(__file__).resolve().parent
CASES = ["fig2_upper", "fig2_lower", "fig3_hexarotor", "fig4_quadrotor", "fig4_hexarotor"]
COLUMNS = [
    ("perception", "perception"),
    ("min_visible", "min visible"),
    ("visible_time_below_min_s", "time below n_min [s]"),
    ("tracking_rmse_m", "tracking RMSE [m]"),
    ("final_position_error_m", "final error [m]"),
    ("estimation_position_rmse_m", "estimation RMSE [m]"),
    ("crashed", "crashed"),
]


def run(
    cases: list[str] | None = None,
    *,
    out: str | Path = "runs/paper",
    camera: str | None = None,
    duration: float | None = None,
    plot: bool = False,
) -> dict[str, dict[str, Any]]:
    """Run each case and its baseline; returns ``{case: {"on": summary, "off": summary}}``."""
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
            res = run_scenario(
                sc, perception=perception, camera=camera, out=out / f"{name}_{key}", plot=plot
            )
            pair[key], logs[key] = res.summary, res.log
        plot_comparison(
            logs["on"], logs["off"], out / f"{name}.png", title=name, n_min=int(pair["on"]["n_min"])
        )
        results[name] = pair
    (out / "results.md").write_text(markdown_table(results))
    return results


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}"
    return "n/a" if v is None else str(v)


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
    a = ap.parse_args()
    results = run(a.cases, out=a.out, camera=a.camera, plot=a.plot)
    print(markdown_table(results))
    print(f"figures in {a.out}")


if __name__ == "__main__":
    main()
