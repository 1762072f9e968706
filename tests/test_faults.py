"""Robustness of the closed loop (issue 8): camera dropout, false detections, IMU spikes,
unreachable markers, solver failures. Fig. 2 (upper) case, ESKF, geometric camera."""

import numpy as np
import pytest

from pcnmpc.config import FaultsConfig, load_scenario
from pcnmpc.runner import run_scenario

from conftest import EXAMPLES

pytestmark = pytest.mark.slow


def scenario(**faults):
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml")
    return sc.with_changes(faults=FaultsConfig(**faults))


@pytest.fixture(scope="module")
def nominal():
    return run_scenario(scenario())


def est_error(log):
    return np.linalg.norm(log["p_est"] - log["p_true"], axis=1)


def test_camera_dropout_degrades_then_recovers(nominal):
    res = run_scenario(scenario(camera_dropout=((3.0, 4.0),)))
    s, log = res.summary, res.log
    assert s["completed"] and not s["crashed"]
    assert s["camera_dropped_frames"] == pytest.approx(60, abs=2)
    t, err = log["t"], est_error(log)
    before = err[(t > 2.0) & (t < 3.0)].mean()
    during = err[(t > 3.5) & (t < 4.0)].max()
    after = err[t > 4.5]
    assert during > 2 * before  # no marker: the estimate drifts like IMU integration
    assert after.max() < max(3 * before, 0.03)  # recovered within 0.5 s of the markers coming back
    assert log["visible_count"][t > 4.5].min() >= 2


def test_false_detections_are_rejected(nominal):
    res = run_scenario(scenario(false_detections=0.1))
    s = res.summary
    assert s["completed"] and not s["crashed"]
    assert s["false_detections_injected"] > 30
    est = s["estimator"]
    assert (
        est["marker_rejected"] + est.get("markers_unconfirmed", 0)
        >= 0.8 * s["false_detections_injected"]
    )
    assert s["estimation_position_rmse_m"] <= 2 * nominal.summary["estimation_position_rmse_m"]
    assert s["min_visible"] >= 2


def test_imu_spikes_are_rejected():
    res = run_scenario(scenario(imu_spikes=0.01))
    s = res.summary
    assert s["completed"] and not s["crashed"]
    assert s["imu_spikes_injected"] > 20
    est = s["estimator"]
    assert est["gyro_rejected"] + est["accel_rejected"] >= 0.8 * s["imu_spikes_injected"]
    assert s["estimation_position_rmse_m"] < 0.05


def test_markers_too_far_keep_flying_and_report_violation():
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml")
    items = tuple(
        type(m)(
            m.id,
            m.position + np.array([0.0, 0.0, 0.0]) if i < 2 else m.position + [30.0, 30.0, 0.0],
            m.rpy_deg,
        )
        for i, m in enumerate(sc.markers.items)
    )
    sc = sc.with_changes(
        markers=type(sc.markers)(sc.markers.size, sc.markers.family, items), duration=6.0
    )
    sc = sc.with_controller(min_visible=3)
    res = run_scenario(sc)
    s = res.summary
    assert s["completed"] and not s["crashed"] and s["thrust_within_bounds"]
    assert s["min_visible"] < 3
    assert s["visible_time_below_min_s"] > 1.0
    assert np.isfinite(res.log["thrust_cmd"]).all()
    assert res.log["slack"].max() > 0.1  # the soft constraint says it is violated


def test_injected_solver_failure_uses_the_safe_command():
    saved = {}

    def break_solver(loop, t):
        qs = loop.controller.qp_settings
        if 3.0 <= t < 3.2 and "max_iter" not in saved:
            saved["max_iter"] = qs.max_iter
            qs.max_iter = 1
            loop.controller.qp_settings = qs
        elif t >= 3.2 and "max_iter" in saved and qs.max_iter == 1:
            qs.max_iter = saved["max_iter"]
            loop.controller.qp_settings = qs

    res = run_scenario(scenario(), on_control=break_solver)
    s, log = res.summary, res.log
    assert s["completed"] and not s["crashed"] and s["thrust_within_bounds"]
    failed = ~log["qp_ok"].astype(bool)
    assert 5 <= s["qp_failures"] <= 40
    assert np.all((log["t"][failed] >= 3.0) & (log["t"][failed] < 3.5))
    assert log["fallback"][failed].all()
    assert s["min_visible"] >= 2
