"""The ``pcnmpc`` command line (formats.md): run, demo, examples, validate, sweep, bench, export-mcap,
tune, scene, calibrate-camera, schema, mjcf.

Every user mistake (a bad file or field, a bad ``--out``, ``--workers 0``, a GL back end that cannot
render) is one line on standard error and exit status 2; Ctrl-C is one line and exit status 130.
"""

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

    path = args.file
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
        overwrite=args.overwrite,
        camera=args.camera,
        perception=False if args.no_perception else None,
        plot=args.plot,
        as_json=args.json,
        progress=not args.quiet,
        mcap=args.mcap,
    )


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(out=args.out, overwrite=args.overwrite, plot=args.plot, progress=not args.quiet)


def _examples(args: argparse.Namespace) -> int:
    from .examples import copy_examples, format_examples

    if args.copy is None:
        print(format_examples())
        return 0
    copied = copy_examples(args.copy)
    dest = Path(args.copy)
    print(
        f"copied {len(copied)} files to {dest / 'examples'} and {dest / 'models'}; "
        f"try: pcnmpc run {dest / 'examples' / 'fig2_upper.yaml'} --plot"
    )
    return 0


def _bench(args: argparse.Namespace) -> int:
    from ..bench import run_benchmarks

    result: dict[str, Any] = run_benchmarks(quick=args.quick, only=args.only)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        from .tables import format_bench

        print(format_bench(result))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from ..experiments.sweep import run_sweep_cli

    if args.workers is not None and args.workers < 1:
        raise PcnmpcError(f"--workers: must be at least 1, got {args.workers}")
    return run_sweep_cli(
        args.file,
        out=args.out,
        workers=args.workers,
        progress=not args.quiet,
        executor=args.executor,
        address=args.address,
    )


def _export_mcap(args: argparse.Namespace) -> int:
    from ..io.mcap import export_run

    print(export_run(args.run_dir, args.output))
    return 0


def _calibrate_camera(args: argparse.Namespace) -> int:
    import yaml

    from ..config import load_platform, load_yaml
    from ..io import atomic_write_text
    from ..vision.calibration import CalibrationGrid, calibrate

    if not args.tag_size > 0.0:
        raise PcnmpcError(f"--tag-size: must be > 0, got {args.tag_size}")
    if args.views < 1:
        raise PcnmpcError(f"--views: must be >= 1, got {args.views}")
    plat = load_platform(args.platform)
    result = calibrate(
        plat.camera,
        plat.camera.sensor,
        tag_size=args.tag_size,
        grid=CalibrationGrid(views=args.views),
        seed=args.seed,
    )
    result["platform"] = plat.name
    if args.output:
        data = load_yaml(args.platform)
        data.setdefault("camera", {})["pixel_noise"] = result["pixel_noise"]
        atomic_write_text(Path(args.output), yaml.safe_dump(data, sort_keys=False))
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    t = result["pixel_noise"]
    print(f"{plat.name}: rendered camera under its sensor model, {result['views']} views")
    print(f"{'tag side [px]':>14s} {'sigma_c [px]':>13s} {'detected':>9s} {'views':>6s}")
    for side, sig, rate, n in zip(
        t["side_px"], t["sigma_px"], t["detection_rate"], result["views_per_bin"], strict=True
    ):
        print(f"{side:14.1f} {sig:13.3f} {rate:9.0%} {n:6d}")
    print(f"{'rate [rad/s]':>14s} {'corner rms [px]':>16s} {'detected':>9s}")
    for r in result["by_rate"]:
        rms = "n/a" if r["corner_rms_px"] is None else f"{r['corner_rms_px']:.3f}"
        print(f"{r['rate_rad_s']:14.1f} {rms:>16s} {r['detection_rate']:9.0%}")
    if args.output:
        print(f"platform with the calibrated pixel_noise: {args.output}")
    return 0


def _tune(args: argparse.Namespace) -> int:
    from .tune import tune_cli

    return tune_cli(
        args.scenario, port=args.port, host=args.host, camera=args.camera, speed=args.speed
    )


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
        out = Path(args.output)
        if out.is_dir():
            raise PcnmpcError(f"-o {out}: is a folder; give a file path")
        try:
            atomic_write_text(out, xml)
        except OSError as exc:
            raise PcnmpcError(f"-o {out}: cannot write ({exc.strerror})") from None
    else:
        sys.stdout.write(xml)
    return 0


def _schema(args: argparse.Namespace) -> int:
    from ..config import json_schema

    print(json.dumps(json_schema(args.kind), indent=2))
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pcnmpc",
        description="Perception-constrained N-MPC for multirotors that keep their markers in view.",
    )
    p.add_argument("--version", action="version", version=f"pcnmpc {_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one scenario file")
    r.add_argument("scenario", help="scenario YAML file or bundled name (pcnmpc examples)")
    r.add_argument(
        "--out",
        help="output folder, missing or empty (default runs/<name>/, else runs/<name>_2/...)",
    )
    r.add_argument(
        "--overwrite", action="store_true", help="clear the run folder first (only a run folder)"
    )
    r.add_argument("--camera", choices=("rendered", "geometric"), help="override camera_mode")
    r.add_argument("--no-perception", action="store_true", help="baseline: perception terms off")
    r.add_argument("--plot", action="store_true", help="write the figures as PNG")
    r.add_argument("--json", action="store_true", help="print summary.json to standard output")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--mcap", action="store_true", help="also write run.mcap (Foxglove schemas)")
    r.set_defaults(func=_run)

    d = sub.add_parser("demo", help="run the default scenario (a new user's first command)")
    d.add_argument("--out", help="output folder (default runs/demo/, else runs/demo_2/...)")
    d.add_argument("--overwrite", action="store_true", help="clear the run folder first")
    d.add_argument("--plot", action="store_true", default=True, help=argparse.SUPPRESS)
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_demo)

    e = sub.add_parser("examples", help="list the bundled scenarios, platforms and scripts")
    e.add_argument("--copy", metavar="DIR", help="copy them into DIR/examples and DIR/models")
    e.set_defaults(func=_examples)

    v = sub.add_parser("validate", help="check a platform, scenario or sweep file")
    v.add_argument("file", help="a file or a bundled name")
    v.set_defaults(func=_validate)

    b = sub.add_parser("bench", help="run the benchmarks")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument(
        "--only", action="append", help="run only benchmarks whose name starts with this"
    )
    b.set_defaults(func=_bench)

    s = sub.add_parser("sweep", help="run a scenario over a grid of seeds, weights and faults")
    s.add_argument("file", help="sweep YAML file or bundled name")
    s.add_argument("--out", help="output folder (default runs/<sweep name>/)")
    s.add_argument("--workers", type=int, help="worker processes (default: number of cores)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument(
        "--executor",
        choices=("process", "ray"),
        default="process",
        help="process: worker processes here (default); ray: one Ray task per run",
    )
    s.add_argument(
        "--address",
        help="with --executor ray: join this cluster (auto, HOST:PORT) instead of a local one",
    )
    s.set_defaults(func=_sweep)

    t = sub.add_parser("tune", help="fly a scenario and tune the controller from a browser page")
    t.add_argument("scenario", help="scenario YAML file (or the name of a bundled one)")
    t.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    t.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1: this machine only; use an SSH tunnel)",
    )
    t.add_argument("--camera", choices=("rendered", "geometric"), help="override camera_mode")
    t.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="times real time (default 1; 0 = as fast as it goes)",
    )
    t.set_defaults(func=_tune)

    e = sub.add_parser("export-mcap", help="convert a run folder's log into run.mcap (Foxglove)")
    e.add_argument("run_dir", help="a run folder (with log.npz and summary.json)")
    e.add_argument("-o", "--output", help="write here instead of RUN_DIR/run.mcap")
    e.set_defaults(func=_export_mcap)

    c = sub.add_parser(
        "calibrate-camera",
        help="corner noise and detection rate of the rendered camera under its sensor model",
    )
    c.add_argument("platform", help="platform YAML file or bundled name")
    c.add_argument("--json", action="store_true", help="print the result as JSON")
    c.add_argument("--tag-size", type=float, default=0.2, help="side of the black square, m")
    c.add_argument("--views", type=int, default=3, help="views per grid point")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument(
        "-o", "--output", help="write the platform file with the calibrated pixel_noise table here"
    )
    c.set_defaults(func=_calibrate_camera)

    g = sub.add_parser("scene", help="write one generated random scenario (pcnmpc.scenes)")
    g.add_argument("seed", type=int, help="seed (an integer >= 0): the same seed, the same scene")
    g.add_argument("--platform", required=True, help="platform YAML file or bundled name")
    g.add_argument("-o", "--output", help="write to this file instead of standard output")
    g.add_argument("--min-visible", type=int, default=2, help="n_min to keep in view (default 2)")
    g.set_defaults(func=_scene)

    x = sub.add_parser("mjcf", help="print (or write) the MJCF generated from a platform file")
    x.add_argument("platform", help="platform YAML file or bundled name")
    x.add_argument("-o", "--output", help="write to this file instead of standard output")
    x.set_defaults(func=_mjcf)

    j = sub.add_parser("schema", help="print the JSON Schema of a platform, scenario or sweep file")
    j.add_argument("kind", choices=("platform", "scenario", "sweep"))
    j.set_defaults(func=_schema)
    return p


def _version() -> str:
    from .. import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args))
    except PcnmpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except (PermissionError, IsADirectoryError, NotADirectoryError, FileExistsError) as exc:
        # A path the user gave that the system refuses (the commands check theirs first).
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
