"""The example scripts run (smoke tests, short durations), as gym-pybullet-drones and crocoddyl do."""

import importlib.util
import json
import sys

import numpy as np
import pytest

from conftest import EXAMPLES


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_live_tuning_descends_when_n_min_is_relaxed(tmp_path):
    r = load("live_tuning").run(relax_at=6.0, vision_at=3.0, duration=10.0, out=tmp_path, plot=True)
    assert [what for _, what in r["changes"]] == ["vision", "n_min"]
    assert r["z_before_relax"] > 1.25  # held above the goal with n_min = 2
    assert r["z_after_relax"] < r["z_before_relax"] - 0.15  # descends once n_min = 1
    assert (tmp_path / "trajectory.png").is_file()
    # The summary judges against the n_min in force at each step, consistently with the log.
    with np.load(tmp_path / "log.npz") as z:
        log = dict(z)
    s = json.loads((tmp_path / "summary.json").read_text())
    t_relax = next(t for t, what in r["changes"] if what == "n_min")
    t_vision = next(t for t, what in r["changes"] if what == "vision")
    t = log["t"]
    assert (log["n_min"][t < t_relax - 1e-9] == 2).all() and (log["n_min"][t >= t_relax] == 1).all()
    assert s["n_min"] == 2 and s["n_min_changes"] == [[pytest.approx(t_relax), 1]]
    assert s["settings_changes"]["weight_vision"] == [[pytest.approx(t_vision), 2.0]]
    dt = float(np.median(np.diff(t)))
    vis = log["visible_count"]
    assert s["visible_time_below_min_s"] == pytest.approx(np.sum(vis < log["n_min"]) * dt)
    assert s["min_visible"] == int(vis.min())
    # It descends to where one marker is in view: below the initial n_min, not below the one in
    # force (the old summary said 2.26 s "below n_min" here).
    assert np.sum(vis < 2) * dt > 1.0
    assert s["visible_time_below_min_s"] < 0.5 * np.sum(vis < 2) * dt


def test_paper_figures_script_runs(tmp_path):
    results = load("paper_figures").run(["fig2_upper"], out=tmp_path, duration=1.0)
    assert set(results["fig2_upper"]) == {"on", "off"}
    assert (tmp_path / "fig2_upper.png").stat().st_size > 1000
    assert "| fig2_upper |" in (tmp_path / "results.md").read_text()


def test_camera_figures_script_runs(tmp_path):
    res = load("camera_figures").run(tmp_path, frames=3, decimations=((2.0, True),))
    assert res["rendered"][0]["accuracy"]["detection_rate"] > 0.5
    assert (tmp_path / "camera_figures.json").is_file()


def test_gym_rollout_script_runs(tmp_path):
    pytest.importorskip("gymnasium")
    res = load("gym_rollout").run(seeds=1, duration=0.5, out=tmp_path, plot=True, vector=False)
    assert set(res["policies"]) == {"mpc", "mpc_baseline", "random"}
    assert res["policies"]["mpc"]["crashes"] == 0
    assert (tmp_path / "gym_rollout.png").stat().st_size > 1000
