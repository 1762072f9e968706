"""Runner outputs: files, atomic writes, Ctrl-C, SIGKILL, command line errors."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pcnmpc import run_scenario
from pcnmpc.apps.cli import main
from pcnmpc.config import load_scenario
from pcnmpc.loop import ClosedLoop

from conftest import EXAMPLES, short_file


def short(name="fig2_upper", duration=1.0, **changes):
    return load_scenario(EXAMPLES / f"{name}.yaml").with_changes(duration=duration, **changes)


def test_outputs_and_summary_fields(tmp_path):
    res = run_scenario(short(duration=1.5), out=tmp_path, plot=True)
    s = json.loads((tmp_path / "summary.json").read_text())
    for k in [
        "scenario",
        "platform",
        "camera_mode",
        "perception",
        "duration_s",
        "completed",
        "crashed",
        "min_visible",
        "visible_time_below_min_s",
        "tracking_rmse_m",
        "final_position_error_m",
        "estimation_position_rmse_m",
        "estimation_attitude_rmse_deg",
        "thrust_within_bounds",
        "mpc_solve_ms",
        "qp_failures",
        "real_time_factor",
    ]:
        assert k in s, k
    assert s["completed"] and s["duration_s"] == pytest.approx(1.5, abs=0.02)
    assert set(s["mpc_solve_ms"]) == {"median", "p99", "max"}
    with np.load(tmp_path / "log.npz") as z:
        log = dict(z)
    for k in [
        "t",
        "p_true",
        "q_true",
        "p_est",
        "q_est",
        "p_ref",
        "thrust_cmd",
        "thrust_true",
        "input",
        "visible_count",
        "marker_weights",
        "qp_ok",
        "solve_us",
    ]:
        assert k in log, k
    assert len(log["t"]) == 150
    for fig in ["trajectory", "thrusts", "attitude", "visibility", "estimation", "solver"]:
        assert (tmp_path / f"{fig}.png").stat().st_size > 1000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert res.summary["scenario"] == "fig2_upper"


def test_keyboard_interrupt_leaves_a_valid_partial_summary(tmp_path):
    def interrupt(loop, t):
        if t >= 0.5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scenario(short(duration=3.0), out=tmp_path, on_control=interrupt)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["completed"] is False and s["interrupted"] is True
    assert 0.4 < s["duration_s"] < 0.7
    with np.load(tmp_path / "log.npz") as z:
        assert len(z["t"]) > 10


def start_run_in_background(out, settle_s):
    """``pcnmpc run`` in a subprocess, returned once it has started writing into ``out``. The run
    lasts 120 s of flight (seconds of wall time even at 20x) so that a signal finds it flying."""
    scenario = short_file(out.parent, "long_fig2_upper.yaml", duration=120.0)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pcnmpc",
            "run",
            str(scenario),
            "--out",
            str(out),
            "--quiet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not (out / "summary.json").exists():
        time.sleep(0.05)
    time.sleep(settle_s)
    return proc


def test_sigkill_leaves_no_corrupt_file(tmp_path):
    out = tmp_path / "run"
    proc = start_run_in_background(out, 0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for p in out.iterdir():
        if p.name == "summary.json":
            s = json.loads(p.read_text())  # parses: never half-written
            assert s["completed"] is False
        elif p.suffix == ".npz":
            with np.load(p) as z:
                assert z.files  # parses: never half-written
        elif p.name == "scenario.yaml":
            assert load_scenario(p).name == "fig2_upper"  # complete: the record of what runs
        elif p.name in ("version", "revision"):
            assert p.read_text().endswith("\n")
        else:
            assert p.name.startswith("."), p  # only hidden temporaries may remain


def test_run_cli_malformed_scenario_exit_2(tmp_path, capsys):
    p = short_file(tmp_path, "bad.yaml", duration="long")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "duration" in err[0]


def test_run_cli_json_prints_summary(tmp_path, capsys):
    p = short_file(tmp_path, duration=0.5)
    assert (
        main(["run", str(p), "--out", str(tmp_path / "o"), "--json", "--quiet", "--no-perception"])
        == 0
    )
    s = json.loads(capsys.readouterr().out)
    assert s["perception"] is False and s["completed"] is True


def test_estimator_ground_truth_only_when_asked():
    loop = ClosedLoop(short())
    assert loop.estimator is not None
    loop = ClosedLoop(short(estimator="ground_truth"))
    assert loop.estimator is None


def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    out = tmp_path / "run"
    proc = start_run_in_background(out, 1.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 130
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False


def test_outputs_have_the_usual_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        run_scenario(short(duration=0.3), out=tmp_path)
    finally:
        os.umask(old)
    assert (tmp_path / "summary.json").stat().st_mode & 0o777 == 0o644
