"""Monte-Carlo over generated scenes: the figures of issue 12 (runs below n_min, runs at 0, ...).

    python examples/random_scenes_mc.py --seeds 30 --workers 2 --out /tmp/scenes_mc --json out.json

Each platform gets ``--seeds`` generated scenes (pcnmpc.scenes, seeds 0..n-1), each run once in
closed loop (geometric camera, ESKF) in worker processes (the sweep's executor); ``--baseline``
also runs them without the perception terms. Prints and writes one JSON object of figures per
platform (see :func:`scene_figures`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

PLATFORMS = ("quadrotor", "hexarotor_tilted", "quadrotor_forward")


def _median(xs: list[float]) -> float | None:
    xs = sorted(xs)
    if not xs:
        return None
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def rejection_rate(summary: dict[str, Any]) -> float | None:
    est = summary.get("estimator") or {}
    a, r = est.get("marker_accepted"), est.get("marker_rejected")
    if a is None or r is None or a + r == 0:
        return None
    return r / (a + r)


def scene_figures(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of one Monte-Carlo: counts over runs and median/worst of the rates."""
    ok = [r for r in records if r.get("status") == "ok"]
    below = [r for r in ok if (r.get("visible_time_below_min_s") or 0.0) > 0.0]
    zero = [r for r in ok if r.get("min_visible", 1) == 0]
    rej = [x for x in (rejection_rate(r) for r in ok) if x is not None]
    rmse = [
        r["estimation_position_rmse_m"]
        for r in ok
        if isinstance(r.get("estimation_position_rmse_m"), (int, float))
    ]
    tb = [float(r.get("visible_time_below_min_s") or 0.0) for r in ok]
    slack = [float(r["count_slack_max"]) for r in ok if r.get("count_slack_max") is not None]
    wrong = [
        (r.get("estimator") or {}).get("markers_mapped_wrong_pose")
        for r in ok
        if (r.get("estimator") or {}).get("markers_mapped_wrong_pose") is not None
    ]
    out: dict[str, Any] = {
        "runs": len(records),
        "ok": len(ok),
        "failed": len(records) - len(ok),
        "crashed": sum(1 for r in ok if r.get("crashed")),
        "runs_below_n_min": len(below),
        "runs_reaching_0": len(zero),
        "share_never_below_n_min": (len(ok) - len(below)) / len(ok) if ok else None,
        "time_below_n_min_max_s": max(tb) if tb else None,
        "rejection_median": _median(rej),
        "rejection_worst": max(rej) if rej else None,
        "estimation_rmse_median_m": _median(rmse),
        "estimation_rmse_worst_m": max(rmse) if rmse else None,
        "seeds_below_n_min": sorted(int(r["seed"]) for r in below),
    }
    if slack:
        out["count_slack_max_worst"] = max(slack)
    if wrong:
        out["markers_mapped_wrong_pose_total"] = int(sum(wrong))
    for k, v in out.items():
        if isinstance(v, float) and math.isfinite(v):
            out[k] = round(v, 5)
    return out


def run_scenes(
    platform: str,
    seeds: range,
    out: Path,
    *,
    workers: int,
    perception: bool = True,
    duration: float | None = None,
) -> list[dict[str, Any]]:
    """Generate and run the scenes (resumes: runs with a summary.json are read, not run)."""
    from pcnmpc.scenes import scene_scenario

    try:
        from pcnmpc.experiments.sweep import LocalProcessExecutor, SweepTask
    except ImportError:  # before the package layout of issue 11
        from pcnmpc.sweep import LocalProcessExecutor, SweepTask

    tasks = []
    records: dict[str, dict[str, Any]] = {}
    for seed in seeds:
        sc = scene_scenario(seed, platform)
        sc["controller"]["perception"] = perception
        if duration is not None:
            sc["duration"] = min(float(sc["duration"]), duration)
        run_id = f"seed{seed:04d}"
        path = out / run_id / "summary.json"
        if path.is_file():
            try:
                rec = json.loads(path.read_text())
            except json.JSONDecodeError:
                rec = {}
            if rec.get("status"):  # a finished run (not one that was stopped while running)
                records[run_id] = rec
                continue
        tasks.append(SweepTask(run_id, seed, {}, sc, str(out / run_id)))

    def done(task: Any, summary: dict[str, Any]) -> None:
        records[task.run_id] = summary

    LocalProcessExecutor(workers).run(tasks, done)
    return [records[k] for k in sorted(records)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--platform", action="append", help="platforms (default: three bundled)")
    ap.add_argument("--baseline", action="store_true", help="also without the perception terms")
    ap.add_argument("--duration", type=float, default=None, help="cap the scene duration, s")
    ap.add_argument("--out", default="runs/random_scenes_mc")
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args(argv)
    figures = {}
    seeds = range(args.start, args.start + args.seeds)
    for plat in args.platform or PLATFORMS:
        for perception in (True, False) if args.baseline else (True,):
            key = plat + ("" if perception else "_baseline")
            records = run_scenes(
                plat,
                seeds,
                Path(args.out) / key,
                workers=args.workers,
                perception=perception,
                duration=args.duration,
            )
            figures[key] = scene_figures(records)
            print(key, json.dumps(figures[key]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
