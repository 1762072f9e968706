"""Robustness of the closed loop (issue 8): camera dropout, false detections, IMU spikes,
unreachable markers, solver failures. Fig. 2 (upper) case, ESKF, geometric camera."""

import numpy as np
import pytest

from pcnmpc import run_scenario
from pcnmpc.config import FaultsConfig, load_scenario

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
    t, err, std = log["t"], est_error(log), log["p_est_std"]
    before = (t > 2.0) & (t < 3.0)
    # No marker: the estimate drifts like IMU integration and the filter knows it.
    blind = (t > 3.05) & (t < 4.0)
    assert np.all(np.diff(std[blind]) > 0)
    assert std[(t > 3.9) & (t < 4.0)].min() > 1.3 * std[before].max()
    assert err[(t > 3.0) & (t < 4.0)].max() > err[before].mean()
    # Recovered within 0.5 s of the markers coming back.
    assert std[t > 4.5].max() < 1.5 * std[before].max()
    assert err[t > 4.5].max() < max(3 * err[before].mean(), 0.03)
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
    """No motion can bring the markers into view: the soft constraint keeps the QP feasible, the
    vehicle flies its task on the IMU alone and the summary says for how long n_min was violated."""
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml")
    items = tuple(
        type(m)(m.id, m.position + [40.0, 40.0, 0.0], m.rpy_deg) for m in sc.markers.items
    )
    sc = sc.with_changes(
        markers=type(sc.markers)(sc.markers.size, sc.markers.family, items), duration=6.0
    )
    res = run_scenario(sc)
    s = res.summary
    assert s["completed"] and not s["crashed"] and s["thrust_within_bounds"], s.get("crash_reason")
    assert s["min_visible"] == 0
    assert s["visible_time_below_min_s"] == pytest.approx(6.0, abs=0.02)
    assert s["qp_failures"] == 0
    assert np.isfinite(res.log["thrust_cmd"]).all()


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
