"""pcnmpc sweep on Ray: the same table as the process pool, killed tasks recorded, resume."""

import csv
import io
import json
import os
import sys

import pytest
import yaml

from pcnmpc.apps.cli import main
from pcnmpc.experiments.ray_executor import RayExecutor, run_task_returning_files
from pcnmpc.experiments.sweep import LocalProcessExecutor, load_sweep, run_sweep

from conftest import EXAMPLES

ray = pytest.importorskip("ray")

TIMING_COLUMNS = {"mpc_solve_ms.median", "mpc_solve_ms.p99", "mpc_solve_ms.max", "real_time_factor"}


def write_sweep(tmp_path, seeds=(0, 1, 2), duration=0.5):
    sc = yaml.safe_load((EXAMPLES / "fig2_upper.yaml").read_text())
    sc["duration"] = duration
    sc["platform"] = str((EXAMPLES / sc["platform"]).resolve())
    (tmp_path / "short.yaml").write_text(yaml.safe_dump(sc))
    d = {"name": "t", "scenario": "short.yaml", "seeds": list(seeds)}
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def table(path):
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance with 2 CPUs for the module (starting one costs ~10 s here)."""
    # Test-local runners travel by value: the workers do not have tests/ on their path.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _dies_on_seed_1(task):
    if task.seed == 1:
        os._exit(9)  # the worker process dies, as if killed
    return run_task_returning_files(task)


@pytest.mark.slow
def test_ray_table_equals_process_pool_table(tmp_path, local_ray):
    cfg = load_sweep(write_sweep(tmp_path))
    agg_p = run_sweep(cfg, out=tmp_path / "pool", executor=LocalProcessExecutor(2))
    agg_r = run_sweep(cfg, out=tmp_path / "ray", executor=RayExecutor())
    assert agg_p["ok"] == agg_r["ok"] == 3
    assert table(tmp_path / "ray" / "table.csv") == table(tmp_path / "pool" / "table.csv")
    for run in ("run0000_v00_seed0", "run0002_v00_seed2"):
        assert (tmp_path / "ray" / run / "log.npz").is_file()
        s = json.loads((tmp_path / "ray" / run / "summary.json").read_text())
        assert s["status"] == "ok" and s["run_id"] == run
    assert not list((tmp_path / "ray").rglob("*.tmp"))


@pytest.mark.slow
def test_killed_ray_task_is_recorded_and_resume_redoes_nothing(tmp_path, local_ray):
    cfg = load_sweep(write_sweep(tmp_path))
    out = tmp_path / "o"
    agg = run_sweep(cfg, out=out, executor=RayExecutor(runner=_dies_on_seed_1))
    assert agg["runs"] == 3 and agg["ok"] == 2 and agg["failed"] == 1
    failure = agg["failures"][0]
    assert failure["run_id"] == "run0001_v00_seed1" and "ray task failed" in failure["error"]
    rec = json.loads((out / "run0001_v00_seed1" / "summary.json").read_text())
    assert rec["status"] == "failed"
    # Resume: every run has its record, nothing runs again (a runner that fails would show it).
    agg = run_sweep(cfg, out=out, executor=RayExecutor(runner=_dies_on_seed_1))
    assert agg["runs"] == 3 and agg["ok"] == 2
    # Remove the failed record: only that run goes again, and now it succeeds.
    (out / "run0001_v00_seed1" / "summary.json").unlink()
    agg = run_sweep(cfg, out=out, executor=RayExecutor())
    assert agg["ok"] == 3


def test_cli_refuses_an_address_without_ray(tmp_path, capsys):
    p = write_sweep(tmp_path, seeds=[0])
    assert main(["sweep", str(p), "--address", "auto", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--address" in err[0]
