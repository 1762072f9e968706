"""The ``pcnmpc`` command line (formats.md): run, demo, validate, bench, sweep, scene, mjcf."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import PcnmpcError

__all__ = ["main"]

EXIT_USER_ERROR = 2


def _validate(args: argparse.Namespace) -> int:
    from ..config import load_platform, load_scenario, load_yaml

    path = Path(args.file)
    data = load_yaml(path)
    if isinstance(data, dict) and "propellers" in data:
        cfg = load_platform(path)
    elif (
        isinstance(data, dict)
        and "platform" not in data
        and {"scenario", "scenes", "seeds", "grid", "variants"} & set(data)
    ):
        from ..experiments.sweep import load_sweep

        cfg = load_sweep(path)
    else:
        cfg = load_scenario(path)
    print("ok")
    print(cfg.describe())
    return 0


def _run(args: argparse.Namespace) -> int:
    from .run import run_scenario_cli

    return run_scenario_cli(
        args.scenario,
        out=args.out,
        camera=args.camera,
        perception=False if args.no_perception else None,
        plot=args.plot,
        as_json=args.json,
        progress=not args.quiet,
    )


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(out=args.out, plot=args.plot, progress=not args.quiet)


def _bench(args: argparse.Namespace) -> int:
    from ..bench import run_benchmarks

    result: dict[str, Any] = run_benchmarks(quick=args.quick, only=args.only)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from ..experiments.sweep import run_sweep_cli

    return run_sweep_cli(args.file, out=args.out, workers=args.workers, progress=not args.quiet)


def _scene(args: argparse.Namespace) -> int:
    from ..sim.scenes import generate_scene, scene_yaml, write_scene

    scene = generate_scene(args.seed, args.platform, n_min=args.min_visible)
    if args.output:
        out = write_scene(Path(args.output), scene)
        print(
            f"{out}: {scene.n_markers} markers ({scene.kind}), "
            f"{scene.scenario['duration']:g} s, n_min {args.min_visible}"
        )
    else:
        sys.stdout.write(scene_yaml(scene))
    return 0


def _mjcf(args: argparse.Namespace) -> int:
    from ..config import load_platform
    from ..io import atomic_write_text
    from ..sim.mjcf import build_mjcf

    xml = build_mjcf(load_platform(args.platform))
    if args.output:
        atomic_write_text(Path(args.output), xml)
    else:
        sys.stdout.write(xml)
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pcnmpc",
        description="Perception-constrained N-MPC for multirotors that keep their markers in view.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one scenario file")
    r.add_argument("scenario", help="scenario YAML file")
    r.add_argument("--out", help="output folder (default runs/<name>/)")
    r.add_argument("--camera", choices=("rendered", "geometric"), help="override camera_mode")
    r.add_argument("--no-perception", action="store_true", help="baseline: perception terms off")
    r.add_argument("--plot", action="store_true", help="write the figures as PNG")
    r.add_argument("--json", action="store_true", help="print summary.json to standard output")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_run)

    d = sub.add_parser("demo", help="run the default scenario (a new user's first command)")
    d.add_argument("--out", help="output folder (default runs/demo/)")
    d.add_argument("--plot", action="store_true", default=True, help=argparse.SUPPRESS)
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_demo)

    v = sub.add_parser("validate", help="check a platform, scenario or sweep file")
    v.add_argument("file")
    v.set_defaults(func=_validate)

    b = sub.add_parser("bench", help="run the benchmarks")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument(
        "--only", action="append", help="run only benchmarks whose name starts with this"
    )
    b.set_defaults(func=_bench)

    s = sub.add_parser("sweep", help="run a scenario over a grid of seeds, weights and faults")
    s.add_argument("file", help="sweep YAML file")
    s.add_argument("--out", help="output folder (default runs/<sweep name>/)")
    s.add_argument("--workers", type=int, help="worker processes (default: number of cores)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_sweep)

    c = sub.add_parser("scene", help="write one generated random scenario (pcnmpc.scenes)")
    c.add_argument("seed", type=int, help="seed (an integer >= 0): the same seed, the same scene")
    c.add_argument("--platform", required=True, help="platform YAML file or bundled name")
    c.add_argument("-o", "--output", help="write to this file instead of standard output")
    c.add_argument("--min-visible", type=int, default=2, help="n_min to keep in view (default 2)")
    c.set_defaults(func=_scene)

    x = sub.add_parser("mjcf", help="print (or write) the MJCF generated from a platform file")
    x.add_argument("platform", help="platform YAML file")
    x.add_argument("-o", "--output", help="write to this file instead of standard output")
    x.set_defaults(func=_mjcf)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args))
    except PcnmpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
