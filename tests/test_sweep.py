"""pcnmpc sweep: grid, failures recorded without stopping the others, resume, tables, bad files."""

import json

import pytest
import yaml

from pcnmpc.apps.cli import main
from pcnmpc.errors import ConfigError
from pcnmpc.experiments.sweep import (
    LocalProcessExecutor,
    SerialExecutor,
    aggregate,
    format_table,
    load_sweep,
    run_sweep,
)

from conftest import EXAMPLES


def write_sweep(tmp_path, **fields):
    sc = yaml.safe_load((EXAMPLES / "fig2_upper.yaml").read_text())
    sc["duration"] = 0.6
    sc["platform"] = str((EXAMPLES / sc["platform"]).resolve())
    (tmp_path / "short.yaml").write_text(yaml.safe_dump(sc))
    d = {"name": "t", "scenario": "short.yaml", **fields}
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_grid_runs_in_processes_and_aggregates(tmp_path):
    p = write_sweep(tmp_path, seeds=[0, 1], grid={"controller.weights.vision": [1.0, 5.0]})
    cfg = load_sweep(p)
    assert len(cfg.tasks(tmp_path)) == 4
    agg = run_sweep(cfg, out=tmp_path / "out", executor=LocalProcessExecutor(2))
    assert agg["runs"] == 4 and agg["ok"] == 4
    rows = (tmp_path / "out" / "table.csv").read_text().strip().splitlines()
    assert len(rows) == 5 and "controller.weights.vision" in rows[0]
    # Statistics per variant, each over its own runs only (read back from the run folders).
    variants = json.loads((tmp_path / "out" / "sweep.json").read_text())["variants"]
    assert [v["overrides"] for v in variants] == [
        {"controller.weights.vision": 1.0},
        {"controller.weights.vision": 5.0},
    ]
    for v in variants:
        runs = [
            json.loads(f.read_text())
            for f in sorted((tmp_path / "out").glob("run*/summary.json"))
            if json.loads(f.read_text())["overrides"] == v["overrides"]
        ]
        assert v["runs"] == v["ok"] == len(runs) == 2
        rmse = sorted(r["tracking_rmse_m"] for r in runs)
        assert v["fields"]["tracking_rmse_m"]["median"] == pytest.approx(sum(rmse) / 2)
        assert v["fields"]["tracking_rmse_m"]["worst"] == pytest.approx(rmse[-1])
    assert "variant 1 (controller.weights.vision=5.0): 2 runs, 2 ok" in format_table(agg)


def test_aggregate_never_mixes_variants():
    def rec(i, vision, rmse, status="ok"):
        return {
            "run_id": f"run{i:04d}",
            "status": status,
            "overrides": {"controller.weights.vision": vision},
            "tracking_rmse_m": rmse,
            "min_visible": 2,
        }

    recs = [rec(0, 0.5, 0.10), rec(1, 0.5, 0.30), rec(2, 0.5, 0.20), rec(3, 2.0, 1.0)]
    recs += [rec(4, 2.0, 3.0), rec(5, 2.0, 9.0, status="failed")]
    agg = aggregate(recs)
    assert (agg["runs"], agg["ok"], agg["failed"]) == (6, 5, 1)
    a, b = agg["variants"]
    assert a["label"] == "controller.weights.vision=0.5" and (a["runs"], a["ok"]) == (3, 3)
    assert a["fields"]["tracking_rmse_m"] == {"median": 0.2, "worst": 0.3, "best": 0.1, "n": 3}
    # The failed run's numbers are not part of its variant's statistics.
    assert (b["runs"], b["ok"], b["failed"]) == (3, 2, 1)
    assert b["fields"]["tracking_rmse_m"]["median"] == pytest.approx(2.0)
    assert b["fields"]["tracking_rmse_m"]["worst"] == 3.0
    assert "tracking_rmse_m [m]" in format_table(agg)


def test_interrupted_run_is_run_again_on_resume(tmp_path, monkeypatch):
    p = write_sweep(tmp_path, seeds=[0, 1])
    cfg = load_sweep(p)
    out = tmp_path / "o"
    run_sweep(cfg, out=out, executor=SerialExecutor())
    # What a Ctrl-C midway leaves: a summary without a status, next to a partial log.
    stopped = out / "run0001_v00_seed1" / "summary.json"
    stopped.write_text(json.dumps({"completed": False, "interrupted": True}))
    import pcnmpc.loop.run as runner

    real = runner.run_closed_loop
    calls = []
    monkeypatch.setattr(
        runner, "run_closed_loop", lambda sc, **kw: calls.append(sc.seed) or real(sc, **kw)
    )
    agg = run_sweep(cfg, out=out, executor=SerialExecutor())
    assert calls == [1] and agg["ok"] == 2
    assert json.loads(stopped.read_text())["status"] == "ok"


def test_failed_run_is_recorded_and_others_go_on_then_resume(tmp_path, monkeypatch):
    p = write_sweep(tmp_path, seeds=[0, 1, 2])
    cfg = load_sweep(p)
    import pcnmpc.loop.run as runner

    real = runner.run_closed_loop

    def flaky(sc, **kw):
        if sc.seed == 1:
            raise RuntimeError("boom")
        return real(sc, **kw)

    monkeypatch.setattr(runner, "run_closed_loop", flaky)
    agg = run_sweep(cfg, out=tmp_path / "o", executor=SerialExecutor())
    assert agg["ok"] == 2 and agg["failed"] == 1
    assert "RuntimeError: boom" in agg["failures"][0]["error"]
    # Resume: finished runs are skipped (the failed one too: it has its record).
    calls = []
    monkeypatch.setattr(
        runner, "run_closed_loop", lambda sc, **kw: calls.append(sc.seed) or real(sc, **kw)
    )
    agg = run_sweep(cfg, out=tmp_path / "o", executor=SerialExecutor())
    assert calls == [] and agg["runs"] == 3
    # Remove one record: only that run is done again.
    (tmp_path / "o" / "run0002_v00_seed2" / "summary.json").unlink()
    agg = run_sweep(cfg, out=tmp_path / "o", executor=SerialExecutor())
    assert calls == [2] and agg["ok"] == 2
    # A run killed while running left its "running" summary (no status): it is done again too.
    path = tmp_path / "o" / "run0000_v00_seed0" / "summary.json"
    path.write_text(json.dumps({"scenario": "x", "completed": False, "running": True}))
    agg = run_sweep(cfg, out=tmp_path / "o", executor=SerialExecutor())
    assert calls == [2, 0] and agg["ok"] == 2 and agg["runs"] == 3


@pytest.mark.parametrize("workers", [2, 1])
def test_worker_crash_is_a_failed_run(tmp_path, workers):
    """One worker: the run after the crash gets a fresh one."""
    p = write_sweep(tmp_path, seeds=[0, 1], variants=[{"duration": 0.4}])
    cfg = load_sweep(p)
    tasks = cfg.tasks(tmp_path / "o")
    # Its output folder cannot be created (a file is in the way): the worker dies without a record.
    (tmp_path / "blocker").write_text("")
    bad = tasks[0].__class__(
        tasks[0].run_id, 0, {}, tasks[0].scenario, str(tmp_path / "blocker" / "x")
    )
    done = {}
    ex = LocalProcessExecutor(workers, tasks_per_worker=4)
    ex.run([bad, tasks[1]], lambda t, s: done.__setitem__(t.run_id, s))
    assert done[tasks[1].run_id]["status"] == "ok"
    assert done[bad.run_id]["status"] == "failed"
    assert "exit code" in done[bad.run_id]["error"]


def _without_timings(d):
    """A summary without what the clock measured (solver and filter timings, wall time, RTF)."""
    timed = ("_us", "_ms", "wall_time_s", "real_time_factor")
    return {
        k: _without_timings(v) if isinstance(v, dict) else v
        for k, v in d.items()
        if not any(k.endswith(t) for t in timed)
    }


def test_workers_start_with_one_blas_thread(monkeypatch):
    """The pool's workers get their thread settings before their first import (OpenBLAS reads
    its thread count when numpy is imported); a value the user set is kept, and the parent's
    environment is left as it was."""
    import concurrent.futures
    import multiprocessing as mp
    import os

    from pcnmpc.experiments.sweep import _worker_environment

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("LP_NUM_THREADS", "3")
    with (
        concurrent.futures.ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool,
        _worker_environment(),
    ):
        child = pool.submit(os.getenv, "OMP_NUM_THREADS").result()
        mesa = pool.submit(os.getenv, "LP_NUM_THREADS").result()
    assert (child, mesa) == ("1", "3")
    assert "OMP_NUM_THREADS" not in os.environ and os.environ["LP_NUM_THREADS"] == "3"


def test_a_worker_that_flies_several_runs_gives_what_fresh_processes_give(tmp_path):
    p = write_sweep(tmp_path, seeds=[0, 1, 2])
    cfg = load_sweep(p)
    tables = {}
    for per in (1, 3):
        agg = run_sweep(
            cfg, out=tmp_path / f"o{per}", executor=LocalProcessExecutor(1, tasks_per_worker=per)
        )
        assert agg["ok"] == 3
        tables[per] = [
            _without_timings(json.loads(f.read_text()))
            for f in sorted((tmp_path / f"o{per}").glob("run*/summary.json"))
        ]
    assert len(tables[1]) == 3 and tables[1] == tables[3]
    with pytest.raises(ValueError, match="tasks_per_worker"):
        LocalProcessExecutor(1, tasks_per_worker=0)


def test_generated_scenes_are_a_grid_axis(tmp_path):
    """``scenes:`` instead of ``scenario:``: platforms x seeds of pcnmpc.scenes, times the grid;
    every run gets its scene's mapping, the table names the scene, sweep.json has the
    Monte-Carlo figures of each (platform, variant) group."""
    from pcnmpc.scenes import scene_scenario

    fwd = (EXAMPLES.parent / "models" / "quadrotor_forward.yaml").resolve()
    p = tmp_path / "s.yaml"
    p.write_text(
        yaml.safe_dump(
            {
                "name": "sc",
                "scenes": {"platform": ["quadrotor", str(fwd)], "seeds": [3, 4]},
                "grid": {"controller.perception": [True, False], "duration": [0.3]},
            }
        )
    )
    cfg = load_sweep(p)
    assert "4 generated scenes" in cfg.describe()
    tasks = cfg.tasks(tmp_path / "o")
    assert len(tasks) == 8
    t = next(t for t in tasks if t.scene == "quadrotor_forward" and t.seed == 4)
    want = scene_scenario(4, fwd)
    assert t.scenario["markers"] == want["markers"]
    assert t.scenario["reference"] == want["reference"]
    assert t.scenario["duration"] == 0.3 and "quadrotor_forward_seed4" in t.run_id
    agg = run_sweep(cfg, out=tmp_path / "o", executor=SerialExecutor())
    assert agg["ok"] == 8, agg["failures"]
    groups = agg["monte_carlo"]
    assert len(groups) == 4 and all(g["runs"] == 2 for g in groups.values())
    assert any(k.startswith("quadrotor_forward: ") and "perception=False" in k for k in groups)
    header = (tmp_path / "o" / "table.csv").read_text().splitlines()[0].split(",")
    assert header[1] == "scene" and "count_slack_max" in header
    assert "runs below n_min" in format_table(agg)


BAD_SCENES = {
    "scenes_and_scenario": ({"scenes": {"platform": "quadrotor", "seeds": [0]}}, "scenes"),
    "scenes_with_top_seeds": (
        {"scenario": None, "scenes": {"platform": "quadrotor", "seeds": [0]}, "seeds": [1]},
        "seeds",
    ),
    "scenes_unknown_key": (
        {"scenario": None, "scenes": {"platform": "quadrotor", "seeds": [0], "colour": 1}},
        "scenes.colour",
    ),
    "scenes_platform_missing": (
        {"scenario": None, "scenes": {"platform": "nope.yaml", "seeds": [0]}},
        "scenes.platform",
    ),
    "scenes_bad_setting": (
        {"scenario": None, "scenes": {"platform": "quadrotor", "seeds": [0], "settings": {"x": 1}}},
        "scenes.settings.x",
    ),
    "scenes_bad_seed": (
        {"scenario": None, "scenes": {"platform": "quadrotor", "seeds": [-2]}},
        "scenes.seeds[0]",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_malformed_scenes_blocks(case, tmp_path, capsys):
    fields, field = BAD_SCENES[case]
    p = write_sweep(tmp_path, **{k: v for k, v in fields.items() if v is not None})
    d = yaml.safe_load(p.read_text())
    if fields.get("scenario", 1) is None:
        del d["scenario"]
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError) as exc:
        load_sweep(p)
    assert field in str(exc.value)
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]


BAD_SWEEPS = {
    "unknown_field": ({"colour": 1}, "colour"),
    "missing_scenario": ({"scenario": None, "seeds": [0]}, "scenario"),
    "scenario_not_found": ({"scenario": "nope.yaml"}, "scenario"),
    "seeds_not_list": ({"seeds": "many"}, "seeds"),
    "duplicate_seeds": ({"seeds": [1, 1]}, "seeds"),
    "negative_seed": ({"seeds": [-1]}, "seeds[0]"),
    "grid_and_variants": ({"grid": {"seed": [1]}, "variants": [{}]}, "grid"),
    "grid_value_not_list": (
        {"grid": {"controller.weights.vision": 3}},
        "grid.controller.weights.vision",
    ),
    "variant_bad_value": ({"variants": [{"controller.min_visible": 99}]}, "controller.min_visible"),
    "variant_bad_type": ({"variants": [{"duration": "x"}]}, "duration"),
    "workers_zero": ({"workers": 0}, "workers"),
    "name_with_slash": ({"name": "../evil"}, "name"),
}


@pytest.mark.parametrize("case", sorted(BAD_SWEEPS))
def test_malformed_sweep_files(case, tmp_path, capsys):
    fields, field = BAD_SWEEPS[case]
    p = write_sweep(tmp_path, **{k: v for k, v in fields.items() if v is not None})
    if fields.get("scenario", 1) is None:
        d = yaml.safe_load(p.read_text())
        del d["scenario"]
        p.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError) as exc:
        load_sweep(p)
    assert field in str(exc.value)
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]


@pytest.mark.slow
def test_monte_carlo_fig2_upper_50_seeds(tmp_path):
    """Issue 8: 50 seeds of Fig. 2 (upper), ESKF and geometric camera, in worker processes: no
    crash, no NaN, min_visible >= 2 in at least 48 runs."""
    p = tmp_path / "mc.yaml"
    p.write_text(
        yaml.safe_dump(
            {
                "name": "mc",
                "scenario": str(EXAMPLES / "fig2_upper.yaml"),
                "seeds": {"start": 0, "count": 50},
            }
        )
    )
    agg = run_sweep(load_sweep(p), out=tmp_path / "out", executor=LocalProcessExecutor(2))
    assert agg["runs"] == 50 and agg["ok"] == 50, agg["failures"]
    rows = [json.loads(f.read_text()) for f in sorted((tmp_path / "out").glob("run*/summary.json"))]
    assert len(rows) == 50
    assert not any(r["crashed"] for r in rows)
    assert all(
        r["thrust_within_bounds"] and r["estimation_position_rmse_m"] is not None for r in rows
    )
    assert sum(r["min_visible"] >= 2 for r in rows) >= 48
    print(format_table(agg))
