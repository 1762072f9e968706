"""``pcnmpc sweep``: a scenario times a grid or list of seeds, weights and fault levels.

Runs go to worker processes on this machine (one renderer per process, Mesa limited to one thread);
each run writes its own folder with ``summary.json`` and ``log.npz``. A run that raises or whose
process dies is recorded as failed with its error and never stops the others; a sweep started again
on the same output folder skips the runs that already have a finished record (resume). The table of
all runs is written as ``table.csv``, the statistics per variant (median, worst and best of every
field) as ``sweep.json``, and printed.

The executor is one small interface (:class:`Executor`): a distributed engine only has to implement
``run(tasks, on_done)``. The file format is documented in ``docs/sweep.md``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import io
import itertools
import json
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing.connection import wait as wait_any
from pathlib import Path
from typing import Any, Protocol

from pydantic import ValidationError

from ..config import ScenesSpec, SweepSpec, load_scenario, resolve_file
from ..config._spec import config_error, kind
from ..config.files import read_yaml
from ..errors import ConfigError
from ..io import atomic_write_json, atomic_write_text, jsonable
from ..loop.folders import make_folder

__all__ = [
    "Executor",
    "LocalProcessExecutor",
    "SerialExecutor",
    "SweepConfig",
    "SweepTask",
    "aggregate",
    "load_sweep",
    "make_executor",
    "monte_carlo_figures",
    "run_sweep",
    "run_sweep_cli",
]

# ------------------------------------------------------------------------------------ the file


@dataclass(frozen=True)
class SweepTask:
    """One run of a sweep: the scenario mapping with its overrides applied, and where it goes.

    ``scene`` names the platform of a generated scene (``scenes:`` sweeps), else None."""

    run_id: str
    seed: int
    overrides: dict[str, Any]
    scenario: dict[str, Any]
    out_dir: str
    scene: str | None = None


@dataclass(frozen=True)
class SceneBase:
    """One generated scene of a ``scenes:`` sweep: its platform's name, seed and scenario."""

    platform: str
    seed: int
    scenario: dict[str, Any]


@dataclass(frozen=True, eq=False)
class SweepConfig:
    """A validated sweep file: one scenario times seeds, or generated scenes; times variants."""

    name: str
    scenario_path: Path | None
    scenario_data: dict[str, Any] | None
    seeds: tuple[int, ...]
    variants: tuple[dict[str, Any], ...]
    workers: int | None
    source: str
    scenes: tuple[SceneBase, ...] = ()

    def _bases(self) -> list[tuple[str | None, int, dict[str, Any]]]:
        if self.scenes:
            return [(b.platform, b.seed, b.scenario) for b in self.scenes]
        assert self.scenario_data is not None
        return [(None, int(seed), self.scenario_data) for seed in self.seeds]

    def tasks(self, out_dir: Path) -> list[SweepTask]:
        tasks = []
        k = 0
        for vi, variant in enumerate(self.variants):
            for scene, seed, base in self._bases():
                data = copy.deepcopy(base)
                for key, value in variant.items():
                    _set_dotted(data, key, value)
                data["seed"] = int(seed)
                tag = f"_{scene}" if scene else ""
                run_id = f"run{k:04d}_v{vi:02d}{tag}_seed{seed}"
                tasks.append(
                    SweepTask(run_id, int(seed), dict(variant), data, str(out_dir / run_id), scene)
                )
                k += 1
        return tasks

    def describe(self) -> str:
        n = len(self._bases())
        if self.scenes:
            plats = sorted({b.platform for b in self.scenes})
            what = f"{n} generated scenes ({', '.join(plats)})"
        else:
            assert self.scenario_data is not None
            what = f"scenario {self.scenario_data.get('name')}, {n} seeds"
        return (
            f"sweep {self.name}: {what} x {len(self.variants)} variants = "
            f"{n * len(self.variants)} runs"
        )


def _generate_scenes(spec: ScenesSpec, src: str, base: Path) -> tuple[SceneBase, ...]:
    """The scenes of ``scenes: {platform: FILE or [FILES], seeds: ..., settings: {...}}``."""
    from dataclasses import fields

    from ..sim.scenes import SceneSettings, generate_scene

    allowed = {f.name for f in fields(SceneSettings)}
    unknown = sorted(set(spec.settings) - allowed)
    if unknown:
        raise ConfigError(
            src,
            f"scenes.settings.{unknown[0]}",
            f"unknown field (allowed: {', '.join(sorted(allowed))})",
        )
    try:
        settings = SceneSettings(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in spec.settings.items()}
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(src, "scenes.settings", str(exc)) from None
    many = not isinstance(spec.platform, str)
    out: list[SceneBase] = []
    for i, name in enumerate(spec.platforms()):
        at = f"scenes.platform[{i}]" if many else "scenes.platform"
        path, _ = resolve_file(
            name, base=base, kinds=("models",), source=src, field=at, what="platform"
        )
        for seed in spec.seed_list():
            try:
                g = generate_scene(seed, path, settings)
            except ConfigError as exc:
                raise ConfigError(src, at, f"{exc}") from None
            out.append(SceneBase(path.stem, int(seed), g.scenario))
    return tuple(out)


def load_sweep(source: str | Path | Mapping[str, Any]) -> SweepConfig:
    """Load and validate a sweep file (a path or a bundled name such as ``sweep_fig2_mc``);
    every variant's scenario is validated up front."""
    if isinstance(source, Mapping):
        data, src, base = source, "<sweep>", Path.cwd()
    else:
        path, src = resolve_file(source, kinds=("examples",))
        data, base = read_yaml(path, src), path.resolve().parent
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc, src) from None
    scenes: tuple[SceneBase, ...] = ()
    sc_path: Path | None = None
    sc_data: dict[str, Any] | None = None
    if spec.scenes is not None:
        scenes = _generate_scenes(spec.scenes, src, base)
        seeds = sorted({b.seed for b in scenes})
        bases = [(f"{b.platform} seed {b.seed}", b.scenario) for b in scenes]
    else:
        assert spec.scenario is not None
        sc_path, sc_shown = resolve_file(
            spec.scenario,
            base=base,
            kinds=("examples",),
            source=src,
            field="scenario",
            what="scenario",
        )
        loaded = read_yaml(sc_path, sc_shown)
        if not isinstance(loaded, Mapping):
            raise ConfigError(sc_shown, "<root>", f"expected a mapping, got {kind(loaded)}")
        sc_data = dict(loaded)
        # The platform is named relative to the scenario file: make it absolute for the workers.
        if isinstance(sc_data.get("platform"), str) and sc_data["platform"]:
            ppath, _ = resolve_file(
                sc_data["platform"],
                base=sc_path.resolve().parent,
                kinds=("models",),
                source=sc_shown,
                field="platform",
                what="platform",
            )
            sc_data["platform"] = str(ppath.resolve())
        seed0 = sc_data.get("seed", 0)
        seeds = spec.seed_list(
            seed0 if isinstance(seed0, int) and not isinstance(seed0, bool) else 0
        )
        bases = [(sc_shown, sc_data)]
    variants: list[dict[str, Any]]
    if spec.grid is not None:
        keys = list(spec.grid)
        variants = [
            dict(zip(keys, combo, strict=True))
            for combo in itertools.product(*(spec.grid[k] for k in keys))
        ] or [{}]
    elif spec.variants is not None:
        variants = [dict(v) for v in spec.variants]
    else:
        variants = [{}]
    # Validate every variant now (of every scene): a typo fails before any run starts.
    for label, base_data in bases:
        for i, v in enumerate(variants):
            data = copy.deepcopy(base_data)
            for key, value in v.items():
                try:
                    _set_dotted(data, key, value)
                except (KeyError, TypeError, IndexError, ValueError):
                    raise ConfigError(
                        src, f"variant {i}: {key}", "not a field of the scenario"
                    ) from None
            load_scenario(data, name=f"{label} (sweep variant {i}: {_short(v)})")
    return SweepConfig(
        spec.name, sc_path, sc_data, tuple(seeds), tuple(variants), spec.workers, src, scenes
    )


def _short(v: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={val}" for k, val in v.items()) or "base"


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``a.b.c`` in nested mappings, creating optional sections (``faults``, ``controller``)."""
    parts = key.split(".")
    node: Any = data
    for p in parts[:-1]:
        if isinstance(node, list):
            node = node[int(p)]
            continue
        if p not in node:
            node[p] = {}
        node = node[p]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


# ------------------------------------------------------------------------------------ executors


class Executor(Protocol):
    """Runs tasks somewhere and reports each finished one; must never raise for a task's failure."""

    def run(
        self, tasks: Sequence[SweepTask], on_done: Callable[[SweepTask, dict[str, Any]], None]
    ) -> None: ...


def run_task(task: SweepTask) -> dict[str, Any]:
    """Run one task in this process; returns its summary (``status`` ok or failed), never raises."""
    from ..loop.run import run_closed_loop

    out = Path(task.out_dir)
    t0 = time.perf_counter()
    try:
        sc = load_scenario(task.scenario, name=f"{task.run_id}")
        # The task's folder belongs to the sweep: what an interrupted attempt left is replaced.
        res = run_closed_loop(sc, out=out, overwrite=True)
        summary = dict(res.summary)
        summary["status"] = "ok"
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001  (a failed run is data, not a reason to stop)
        summary = {
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=8),
        }
    if task.scene is not None:
        summary["scene"] = task.scene
    summary.update(
        run_id=task.run_id,
        seed=task.seed,
        overrides=task.overrides,
        wall_time_s=round(time.perf_counter() - t0, 3),
    )
    _write_record(out, summary)
    return summary


def _write_record(out: Path, summary: dict[str, Any]) -> None:
    atomic_write_json(out / "summary.json", jsonable(summary))


# A worker's environment, unless the user's sets them: one Mesa thread per renderer process, one
# OpenBLAS/OpenMP thread (the workers are the parallelism), off-screen GL.
_WORKER_ENV = {"LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def _worker_setup() -> None:
    # Ctrl-C reaches the whole process group: the parent stops the workers (SIGTERM), so a worker
    # ignores SIGINT instead of printing its own KeyboardInterrupt traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _worker_environment() -> Any:
    """The parent's environment with :data:`_WORKER_ENV`'s defaults while a worker is started: a
    spawned child has them from its first instruction on. Set in the child itself they would come
    too late for OpenBLAS, which reads its thread count when numpy is imported (the child imports
    numpy before it runs any of our code)."""
    added = {k: v for k, v in _WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _worker_loop(conn: Any) -> None:
    """A pool worker: runs the tasks it is sent, one after the other, and answers each with its
    run id; ``None`` ends it. It pays the imports once, not once per run."""
    _worker_setup()
    while True:
        task = conn.recv()
        if task is None:
            return
        run_task(task)
        conn.send(task.run_id)


@contextlib.contextmanager
def _sigint_ignored() -> Any:
    """SIGINT ignored while a worker is started: a spawned child inherits the disposition, so it
    ignores Ctrl-C from its first instruction on (its imports included)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class SerialExecutor:
    """Runs tasks one after the other in this process (debugging, tests)."""

    def run(
        self, tasks: Sequence[SweepTask], on_done: Callable[[SweepTask, dict[str, Any]], None]
    ) -> None:
        for t in tasks:
            on_done(t, run_task(t))


@dataclass
class _Worker:
    process: Any
    conn: Any
    task: SweepTask | None = None
    done: int = 0


class LocalProcessExecutor:
    """``workers`` worker processes, each flying runs one after the other: a crash (even a
    segfault) kills one run only, and a fresh worker takes its place.

    Args:
        workers: processes at a time (default: the CPU count).
        tasks_per_worker: runs a worker flies before a fresh process replaces it (1: a fresh
            process per run; more pays Python's and MuJoCo's start-up once for several runs, and
            the replacement bounds whatever a run leaves behind, such as GL contexts).
    """

    def __init__(
        self, workers: int | None = None, *, poll_s: float = 0.05, tasks_per_worker: int = 8
    ) -> None:
        if tasks_per_worker < 1:
            raise ValueError("tasks_per_worker must be at least 1")
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.poll_s = poll_s
        self.tasks_per_worker = tasks_per_worker
        self._ctx = mp.get_context("spawn")

    def _start(self) -> _Worker:
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker_loop, args=(child,), daemon=True)
        with _sigint_ignored(), _worker_environment():  # both from the child's first instruction
            p.start()
        child.close()
        return _Worker(p, parent)

    @staticmethod
    def _stop(w: _Worker, *, kill: bool = False) -> None:
        if kill:
            if w.process.is_alive():
                w.process.terminate()
        else:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        w.process.join(5)
        if w.process.is_alive():
            w.process.kill()
            w.process.join()
        w.conn.close()

    def run(
        self, tasks: Sequence[SweepTask], on_done: Callable[[SweepTask, dict[str, Any]], None]
    ) -> None:
        pending = list(tasks)
        pool: list[_Worker] = []
        try:
            while pending or any(w.task is not None for w in pool):
                # Idle workers get the next tasks; new ones start while there is work for them.
                for w in pool:
                    if w.task is None and pending:
                        w.task = pending.pop(0)
                        w.conn.send(w.task)
                while pending and len(pool) < self.workers:
                    w = self._start()
                    w.task = pending.pop(0)
                    w.conn.send(w.task)
                    pool.append(w)
                busy = [w for w in pool if w.task is not None]
                wait_any(
                    [w.conn for w in busy] + [w.process.sentinel for w in busy],
                    timeout=max(self.poll_s, 1.0),
                )
                for w in busy:
                    t = w.task
                    assert t is not None
                    answered = False
                    with contextlib.suppress(EOFError, OSError):
                        answered = w.conn.poll() and w.conn.recv() == t.run_id
                    if answered:
                        w.task, w.done = None, w.done + 1
                        on_done(t, self._collect(t, None))
                        if w.done >= self.tasks_per_worker or not pending:
                            self._stop(w)
                            pool.remove(w)
                    elif not w.process.is_alive():  # died in the run: that run only failed
                        w.process.join()
                        on_done(t, self._collect(t, w.process.exitcode))
                        w.conn.close()
                        pool.remove(w)
        finally:
            for w in pool:
                self._stop(w, kill=w.task is not None)

    @staticmethod
    def _collect(task: SweepTask, exitcode: int | None) -> dict[str, Any]:
        path = Path(task.out_dir) / "summary.json"
        if path.is_file():
            try:
                return json.loads(path.read_text())
            except json.JSONDecodeError:
                pass
        summary = {
            "status": "failed",
            "error": f"worker process died (exit code {exitcode})",
            "run_id": task.run_id,
            "seed": task.seed,
            "overrides": task.overrides,
        }
        if task.scene is not None:
            summary["scene"] = task.scene
        try:
            _write_record(Path(task.out_dir), summary)
        except OSError:  # the folder itself may be what failed: keep the record in the table
            pass
        return summary


# ------------------------------------------------------------------------------------ table

# Field, direction of "worse" (+1: larger is worse, -1: smaller is worse).
TABLE_FIELDS: list[tuple[str, int]] = [
    ("completed", -1),
    ("crashed", +1),
    ("min_visible", -1),
    ("visible_time_below_min_s", +1),
    ("tracking_rmse_m", +1),
    ("final_position_error_m", +1),
    ("estimation_position_rmse_m", +1),
    ("estimation_attitude_rmse_deg", +1),
    ("thrust_within_bounds", -1),
    ("mpc_solve_ms.median", +1),
    ("mpc_solve_ms.p99", +1),
    ("mpc_solve_ms.max", +1),
    ("qp_failures", +1),
    ("real_time_factor", -1),
    ("min_visible_frames", -1),
    ("visible_time_below_min_frames_s", +1),
    ("count_slack_max", +1),
    ("marker_rejection_rate", +1),
]


def _get(summary: Mapping[str, Any], dotted: str) -> Any:
    node: Any = summary
    for p in dotted.split("."):
        if not isinstance(node, Mapping) or p not in node:
            return None
        node = node[p]
    return node


def _field_stats(ok: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Median, worst and best of every table field over ``ok`` (the successful runs of one variant)."""
    fields: dict[str, Any] = {}
    for name, worse in TABLE_FIELDS:
        vals = [_get(r, name) for r in ok]
        nums = [
            float(v)
            for v in vals
            if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v))
        ]
        if not nums:
            continue
        nums.sort()
        med = (
            nums[len(nums) // 2]
            if len(nums) % 2
            else 0.5 * (nums[len(nums) // 2 - 1] + nums[len(nums) // 2])
        )
        fields[name] = {
            "median": med,
            "worst": max(nums) if worse > 0 else min(nums),
            "best": min(nums) if worse > 0 else max(nums),
            "n": len(nums),
        }
    return fields


def _variant_key(record: Mapping[str, Any]) -> str:
    return json.dumps(jsonable(record.get("overrides") or {}), sort_keys=True)


def aggregate(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Statistics per variant (never mixed across variants: ``vision: 0.5`` and ``2.0`` are two
    rows), each with the median, worst and best of every table field over its successful runs; the
    counts and the failures of the whole sweep.

    Variants are told apart by their overrides and listed in the order of their first run.
    """
    ordered = sorted(records, key=lambda r: str(r.get("run_id")))
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in ordered:
        groups.setdefault(_variant_key(r), []).append(r)
    variants = []
    for i, rs in enumerate(groups.values()):
        ok = [r for r in rs if r.get("status") == "ok"]
        overrides = dict(rs[0].get("overrides") or {})
        variants.append(
            {
                "variant": i,
                "label": _short(overrides),
                "overrides": jsonable(overrides),
                "runs": len(rs),
                "ok": len(ok),
                "failed": len(rs) - len(ok),
                "fields": _field_stats(ok),
            }
        )
    failed = [r for r in ordered if r.get("status") != "ok"]
    return {
        "runs": len(records),
        "ok": len(records) - len(failed),
        "failed": len(failed),
        "failures": [{"run_id": r.get("run_id"), "error": r.get("error")} for r in failed],
        "variants": variants,
    }


def _csv(records: Sequence[Mapping[str, Any]]) -> str:
    override_keys = sorted({k for r in records for k in (r.get("overrides") or {})})
    scene = ["scene"] if any(r.get("scene") for r in records) else []
    cols = ["run_id", *scene, "seed", "status", *override_keys]
    cols += [*[f for f, _ in TABLE_FIELDS], "error"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(cols)
    for r in sorted(records, key=lambda r: str(r.get("run_id"))):
        ov = r.get("overrides") or {}
        row = [r.get("run_id"), *[r.get("scene") for _ in scene], r.get("seed"), r.get("status")]
        row += [ov.get(k) for k in override_keys]
        row += [_get(r, f) for f, _ in TABLE_FIELDS]
        row.append(r.get("error"))
        w.writerow(row)
    return buf.getvalue()


_UNITS = {"_m": "m", "_s": "s", "_deg": "deg", "_ms.median": "ms", "_ms.p99": "ms", "_ms.max": "ms"}


def _label_with_unit(name: str) -> str:
    for suffix, unit in _UNITS.items():
        if name.endswith(suffix):
            return f"{name} [{unit}]"
    return name


def format_table(agg: Mapping[str, Any]) -> str:
    """The statistics as printed at the end of a sweep: one block per variant."""
    lines = [f"{agg['runs']} runs: {agg['ok']} ok, {agg['failed']} failed"]
    for v in agg["variants"]:
        lines.append("")
        lines.append(
            f"variant {v['variant']} ({v['label']}): {v['runs']} runs, {v['ok']} ok, "
            f"{v['failed']} failed"
        )
        lines.append(f"  {'field':40s} {'median':>10s} {'worst':>10s} {'best':>10s}")
        for name, f in v["fields"].items():
            lines.append(
                f"  {_label_with_unit(name):40s} {f['median']:10.4g} {f['worst']:10.4g} "
                f"{f['best']:10.4g}"
            )
    if agg["failures"]:
        lines.append("")
    for f in agg["failures"][:10]:
        lines.append(f"failed {f['run_id']}: {f['error']}")
    for group, m in (agg.get("monte_carlo") or {}).items():
        if len(agg.get("monte_carlo") or {}) < 2 and not m.get("runs"):
            continue

        def pct(v: float | None) -> str:
            return "n/a" if v is None else f"{100.0 * v:.1f}%"

        lines.append(
            f"{group}: {m['runs_below_n_min']}/{m['ok']} runs below n_min, "
            f"{m['runs_reaching_0']} reach 0, rejections median {pct(m['rejection_median'])} "
            f"worst {pct(m['rejection_worst'])}"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ driver


def run_sweep(
    sweep: SweepConfig | str | Path,
    *,
    out: str | Path | None = None,
    executor: Executor | None = None,
    workers: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run (or resume) a sweep; returns the aggregate and writes ``table.csv`` and ``sweep.json``."""
    cfg = sweep if isinstance(sweep, SweepConfig) else load_sweep(sweep)
    out_dir = make_folder(Path(out) if out is not None else Path("runs") / cfg.name)
    tasks = cfg.tasks(out_dir)
    records: dict[str, dict[str, Any]] = {}
    todo = []
    for t in tasks:
        path = Path(t.out_dir) / "summary.json"
        if path.is_file():
            try:
                rec = json.loads(path.read_text())
            except json.JSONDecodeError:
                rec = None
            # A run stopped midway (Ctrl-C) left its "running"/"interrupted" summary: run it again.
            if isinstance(rec, dict) and rec.get("status") in ("ok", "failed"):
                records[t.run_id] = rec
                continue
        todo.append(t)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(tasks),
            initial=len(tasks) - len(todo),
            desc=cfg.name,
            unit="run",
            file=sys.stderr,
        )

    def on_done(task: SweepTask, summary: dict[str, Any]) -> None:
        records[task.run_id] = summary
        _write_tables(out_dir, list(records.values()))
        if bar is not None:
            bar.update(1)

    ex = executor or LocalProcessExecutor(workers or cfg.workers)
    try:
        ex.run(todo, on_done)
    finally:
        if bar is not None:
            bar.close()
    agg = _write_tables(out_dir, list(records.values()))
    return agg


def _median(xs: list[float]) -> float | None:
    xs = sorted(xs)
    n = len(xs)
    if not n:
        return None
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def monte_carlo_figures(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts over runs of one group (issue 12's figures): runs below n_min (at the controller
    rate or at a camera frame), runs that reach 0 markers, the longest time below n_min, and
    median and worst marker-update rejection rate, estimation RMSE and count slack."""
    ok = [r for r in records if r.get("status") == "ok"]

    def num(r: Mapping[str, Any], key: str) -> float | None:
        v = r.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None

    def below(r: Mapping[str, Any]) -> bool:
        return (num(r, "visible_time_below_min_s") or 0.0) > 0.0 or (
            num(r, "visible_time_below_min_frames_s") or 0.0
        ) > 0.0

    def lowest(r: Mapping[str, Any]) -> float:
        vals = [num(r, k) for k in ("min_visible", "min_visible_frames")]
        return min(v for v in vals if v is not None) if any(v is not None for v in vals) else 1

    def series(key: str) -> list[float]:
        return [v for v in (num(r, key) for r in ok) if v is not None and math.isfinite(v)]

    out: dict[str, Any] = {
        "runs": len(records),
        "ok": len(ok),
        "crashed": sum(1 for r in ok if r.get("crashed")),
        "runs_below_n_min": sum(1 for r in ok if below(r)),
        "runs_reaching_0": sum(1 for r in ok if lowest(r) <= 0),
        "share_never_below_n_min": (sum(1 for r in ok if not below(r)) / len(ok)) if ok else None,
        "seeds_below_n_min": sorted(int(r.get("seed", -1)) for r in ok if below(r)),
    }
    for key, name in (
        ("visible_time_below_min_s", "time_below_n_min"),
        ("wrong_pose_rate_at_mapping", "wrong_pose_rate_at_mapping"),
        ("wrong_pose_rate_final", "wrong_pose_rate_final"),
        ("marker_rejection_rate", "rejection"),
        ("estimation_position_rmse_m", "estimation_rmse_m"),
        ("count_slack_max", "count_slack"),
    ):
        xs = series(key)
        out[f"{name}_median"] = _median(xs)
        out[f"{name}_worst"] = max(xs) if xs else None
    return out


def _group_key(r: Mapping[str, Any]) -> str:
    ov = r.get("overrides") or {}
    label = ", ".join(f"{k}={v}" for k, v in sorted(ov.items())) or "base"
    return f"{r['scene']}: {label}" if r.get("scene") else label


def _write_tables(out_dir: Path, records: list[dict[str, Any]]) -> dict[str, Any]:
    agg = aggregate(records)
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault(_group_key(r), []).append(r)
    agg["monte_carlo"] = {k: monte_carlo_figures(v) for k, v in sorted(groups.items())}
    atomic_write_text(out_dir / "table.csv", _csv(records))
    atomic_write_json(out_dir / "sweep.json", agg)
    return agg


def make_executor(kind: str, *, workers: int | None = None, address: str | None = None) -> Executor:
    """The executor named on the command line: ``process`` (this machine) or ``ray``."""
    if kind == "process":
        if address is not None:
            raise ConfigError(None, "--address", "only with --executor ray")
        return LocalProcessExecutor(workers)
    if kind == "ray":
        from .ray_executor import RayExecutor

        return RayExecutor(address, num_cpus=workers)
    raise ConfigError(None, "--executor", f"must be process or ray, got {kind!r}")


def run_sweep_cli(
    path: str,
    *,
    out: str | None,
    workers: int | None,
    progress: bool,
    executor: str = "process",
    address: str | None = None,
) -> int:
    if workers is not None and workers < 1:
        raise ConfigError(None, "--workers", f"must be at least 1, got {workers}")
    cfg = load_sweep(path)
    out_dir = Path(out) if out else Path("runs") / cfg.name
    ex = make_executor(executor, workers=workers or cfg.workers, address=address)
    try:
        agg = run_sweep(cfg, out=out_dir, executor=ex, progress=progress)
    except KeyboardInterrupt:
        print(
            f"interrupted: finished runs are kept in {out_dir}; run again to resume",
            file=sys.stderr,
        )
        return 130
    print(format_table(agg))
    print(f"table: {out_dir / 'table.csv'}")
    return 0
