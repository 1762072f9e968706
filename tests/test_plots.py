"""Figures: the files are real images, and the data behind the panels is what the log says."""

import math

import numpy as np
import pytest

from pcnmpc.apps import plots
from pcnmpc.config import load_scenario
from pcnmpc.loop import ClosedLoop
from pcnmpc.loop.metrics import settings_changes as summarize_changes
from pcnmpc.loop.metrics import summarize, true_visible
from pcnmpc.rotations import matrix_to_quat, quat_angle_deg, rpy_deg_to_matrix

from conftest import EXAMPLES

RUN_FIGURES = [
    "trajectory",
    "position",
    "attitude",
    "thrusts",
    "visibility",
    "estimation",
    "solver",
    "overview",
]


@pytest.fixture(scope="module")
def hexa():
    """Fig. 3 for 2 s: the ESKF in the loop, six propellers, markers entering and leaving."""
    loop = ClosedLoop(load_scenario(EXAMPLES / "fig3_hexarotor.yaml").with_changes(duration=2.0))
    return loop, loop.run()


def _png(path):
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        a = np.asarray(im.convert("L"), dtype=float)
    return a


def test_plot_run_writes_every_figure_as_a_real_image(hexa, tmp_path):
    _, res = hexa
    paths = plots.plot_run(res.log, res.summary, tmp_path)
    assert sorted(p.stem for p in paths) == sorted(RUN_FIGURES)
    for name in RUN_FIGURES:
        a = _png(tmp_path / f"{name}.png")
        assert a.shape[0] > 300 and a.shape[1] > 600, name
        # Not blank: a good share of the pixels are ink (lines, text), not background.
        assert a.std() > 10 and np.mean(a < 200) > 0.01, name
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # atomic writes


def test_comparison_in_the_fig3_layout_is_a_real_image(hexa, tmp_path):
    _, res = hexa
    off = ClosedLoop(
        load_scenario(EXAMPLES / "fig3_hexarotor.yaml").with_changes(duration=1.0),
        perception=False,
    ).run()
    p = plots.plot_comparison(
        res.log, off.log, tmp_path / "cmp.png", title="t", attitude=True, thrust_bounds=(0.0, 8.0)
    )
    a = _png(p)
    assert a.shape[1] > 1200 and a.std() > 10


def test_visibility_raster_is_the_true_visible_mask_and_the_detections(hexa):
    loop, res = hexa
    log = res.log
    r = plots.visibility_raster(log)
    assert r["ids"].tolist() == loop.scenario.markers.ids
    assert r["in_view"].shape == (len(r["ids"]), len(log["t"]))
    cam = loop.platform.camera
    for k in range(0, len(log["t"]), 37):  # recomputed from the true pose, one sample at a time
        mask = true_visible(
            log["p_true"][k],
            log["q_true"][k],
            cam.position,
            cam.R_BC,
            cam.tan_half_h,
            cam.tan_half_v,
            loop.marker_positions_true,
        )
        assert (r["in_view"][:, k] == mask).all()
    assert (r["in_view"].sum(axis=0) == log["visible_count"]).all()
    assert (r["detected"] == log["detected_mask"].T).all()
    # The detector saw markers (the geometric camera sees the ones in view, not all of them).
    assert r["detected"].any() and (r["detected"] & r["in_view"]).sum() > 0.8 * r["detected"].sum()


def test_three_sigma_bands_are_three_times_the_logged_std(hexa):
    _, res = hexa
    log = res.log
    b = plots.estimation_bands(log)
    np.testing.assert_allclose(b["p_3sigma"], 3.0 * log["p_est_std_xyz"])
    np.testing.assert_allclose(b["theta_3sigma"], 3.0 * log["theta_est_std_deg"])
    # The per-axis std and the RMS std of the log agree.
    np.testing.assert_allclose(
        np.sqrt(np.mean(log["p_est_std_xyz"] ** 2, axis=1)), log["p_est_std"]
    )
    np.testing.assert_allclose(b["p_err"], log["p_est"] - log["p_true"])
    # The per-axis attitude error is a rotation vector whose norm is the angle between estimate
    # and truth (computed independently).
    np.testing.assert_allclose(
        np.linalg.norm(b["theta_err"], axis=1),
        quat_angle_deg(log["q_est"], log["q_true"]),
        atol=1e-6,
    )
    # A consistent filter: nearly every sample inside its own 3 sigma.
    assert np.mean(np.abs(b["p_err"]) <= b["p_3sigma"]) > 0.95
    assert np.mean(np.abs(b["theta_err"]) <= b["theta_3sigma"]) > 0.95


def test_old_logs_without_the_per_axis_std_use_the_rms_std(hexa):
    _, res = hexa
    log = {k: v for k, v in res.log.items() if k not in ("p_est_std_xyz", "theta_est_std_deg")}
    b = plots.estimation_bands(log)
    np.testing.assert_allclose(b["p_3sigma"], 3.0 * np.repeat(log["p_est_std"][:, None], 3, 1))
    assert np.isnan(b["theta_3sigma"]).all()


def test_roll_pitch_yaw_from_quaternions_with_unwrapped_yaw():
    rpy = [(10.0, -20.0, 170.0), (5.0, 15.0, -175.0), (-30.0, 40.0, -100.0), (0.0, 0.0, 0.0)]
    q = np.array([matrix_to_quat(rpy_deg_to_matrix(r)) for r in rpy])
    roll, pitch, yaw = plots.roll_pitch_yaw_deg(q)
    np.testing.assert_allclose(roll, [r[0] for r in rpy], atol=1e-9)
    np.testing.assert_allclose(pitch, [r[1] for r in rpy], atol=1e-9)
    # 170 -> -175 is a 15 degree turn, not a 345 degree one.
    np.testing.assert_allclose(yaw[:2], [170.0, 185.0], atol=1e-9)
    a = plots.attitude_series({"q_true": q[:2], "yaw_ref": np.radians([170.0, -175.0])})
    np.testing.assert_allclose(a["yaw_ref"], [170.0, 185.0], atol=1e-9)
    assert (a["roll_ref"] == 0).all() and (a["pitch_ref"] == 0).all()


def _solver_log(n=300, slow_at=123, slow_us=76_000.0):
    t = np.arange(n) * 0.01
    prepare = np.full(n, 200.0)
    feedback = np.full(n, 300.0)
    feedback[slow_at] = slow_us - 200.0
    ok = np.ones(n, bool)
    ok[40] = False
    fallback = np.zeros(n, bool)
    fallback[40] = True
    return {
        "t": t,
        "prepare_us": prepare,
        "feedback_us": feedback,
        "solve_us": prepare + feedback,
        "qp_iterations": np.full(n, 3),
        "qp_ok": ok,
        "fallback": fallback,
    }


def test_a_76_ms_solve_is_flagged_and_drawn_above_the_control_period():
    log = _solver_log()
    s = plots.solver_series(log)
    assert s["period_ms"] == pytest.approx(10.0)
    assert np.flatnonzero(s["overrun"]).tolist() == [123]
    assert np.flatnonzero(s["failed"]).tolist() == [40]
    assert np.flatnonzero(s["fallback"]).tolist() == [40]
    np.testing.assert_allclose(s["prepare_ms"] + s["feedback_ms"], s["total_ms"])
    fig = plots._solver_figure(log, "synthetic")
    ax = fig.axes[0]
    lo, hi = ax.get_ylim()
    assert lo < 0.2 and hi > 76.0  # the 0.2 ms prepare and the 76 ms solve both on the axis
    flagged = [ln for ln in ax.get_lines() if ln.get_marker() == "v"]
    assert len(flagged) == 1
    np.testing.assert_allclose(flagged[0].get_xydata(), [[1.23, 76.0]])
    assert any("76.00 ms" in t.get_text() for t in ax.texts)
    marks = {ln.get_label(): ln for ln in fig.axes[1].get_lines()}
    assert len(marks["QP not solved (1)"].get_xdata()) == 1
    assert len(marks["fallback command (1)"].get_xdata()) == 1
    plots._plt().close(fig)


def test_bound_time_counts_the_seconds_on_a_bound():
    thr = np.array([[0.0, 3.0], [0.01, 3.0], [0.5, 8.0], [0.0, 7.99]])
    np.testing.assert_allclose(plots.bound_time(thr, 0.0, 0.01), [0.03, 0.0])
    np.testing.assert_allclose(plots.bound_time(thr, 8.0, 0.01), [0.0, 0.02])


def test_the_baseline_is_drawn_above_the_reference_in_its_own_style():
    assert plots.BASE["zorder"] > plots.REF["zorder"]
    assert plots.BASE["ls"] != plots.REF["ls"] and plots.BASE["color"] != plots.REF["color"]
    assert plots.BASE["color"] != plots.RUN["color"]


def _summary(log):
    """The summary of a 6-step synthetic log with n_min = 2 in the scenario."""
    return summarize(
        log,
        scenario="s",
        platform="p",
        camera_mode="geometric",
        perception=True,
        n_min=2,
        duration=0.06,
        completed=True,
        crashed=False,
        thrust_bounds=(0.0, 6.0),
        wall_time_s=1.0,
    )


def test_summary_judges_the_visible_count_against_the_n_min_in_force():
    n = 6
    log = {
        "t": np.arange(n) * 0.01,
        "visible_count": np.array([2, 1, 1, 1, 0, 1]),
        "n_min": np.array([2.0, 2.0, 1.0, 1.0, 1.0, 1.0]),
        "weight_vision": np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0]),
        "weight_position": np.tile([10.0, 10.0, 10.0], (n, 1)),
        "p_true": np.zeros((n, 3)),
        "p_ref": np.zeros((n, 3)),
        "p_est": np.zeros((n, 3)),
        "q_true": np.tile([1.0, 0, 0, 0], (n, 1)),
        "q_est": np.tile([1.0, 0, 0, 0], (n, 1)),
        "thrust_cmd": np.full((n, 4), 2.0),
        "solve_us": np.full(n, 500.0),
        "qp_ok": np.ones(n, bool),
    }
    s = _summary(log)
    # Below the n_min in force at t = 0.01 (1 < 2) and t = 0.04 (0 < 1); not at 0.02, 0.03, 0.05.
    assert s["visible_time_below_min_s"] == pytest.approx(0.02)
    assert s["min_visible"] == 0
    assert s["n_min"] == 2 and s["n_min_changes"] == [[0.02, 1]]
    assert s["settings_changes"] == {"n_min": [[0.02, 1]], "weight_vision": [[0.03, 2]]}
    # Without a per-step n_min the scenario's value holds for the whole run.
    del log["n_min"]
    s = _summary(log)
    assert s["visible_time_below_min_s"] == pytest.approx(0.05) and s["n_min_changes"] == []


def test_the_log_holds_the_settings_in_force_at_every_step():
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=0.3)

    def tune(loop, t):
        ctl = loop.controller
        if math.isclose(t, 0.1, abs_tol=1e-9):
            ctl.min_visible = 1
            ctl.max_visible = 4
            ctl.steepness = 50.0
            ctl.quality_decay = 0.5
            ctl.set_weight("position", [1.0, 2.0, 3.0])
        if math.isclose(t, 0.2, abs_tol=1e-9):
            ctl.perception = False
            ctl.count_model = "sigmoid"
            ctl.tilt_limit = (30.0, 2.0)

    log = ClosedLoop(sc, on_control=tune).run().log
    t = log["t"]
    before, after = t < 0.1 - 1e-9, t > 0.1 - 1e-9
    assert (log["n_min"][before] == 2).all() and (log["n_min"][after] == 1).all()
    assert np.isinf(log["n_max"][before]).all() and (log["n_max"][after] == 4).all()
    assert (log["nu"][after] == 50.0).all() and (log["mu"][after] == 0.5).all()
    np.testing.assert_allclose(
        log["weight_position"][after], np.tile([1.0, 2.0, 3.0], (after.sum(), 1))
    )
    assert (
        log["perception_on"][t < 0.2 - 1e-9].all()
        and not log["perception_on"][t > 0.2 - 1e-9].any()
    )
    assert (log["count_model"][t > 0.2 - 1e-9] == "sigmoid").all()
    assert (log["count_model"][t < 0.2 - 1e-9] == "margin").all()
    np.testing.assert_allclose(log["tilt_limit"][-1], [30.0, 2.0])
    # Every change is in the summary's list, at the step it took effect.
    ch = summarize_changes(log)
    assert ch["count_model"] == [[pytest.approx(0.2), "sigmoid"]]
    assert ch["n_min"] == [[pytest.approx(0.1), 1]]
    assert ch["perception_on"] == [[pytest.approx(0.2), False]]
    assert ch["weight_position"] == [[pytest.approx(0.1), [1, 2, 3]]]
    assert ch["tilt_limit"][0][1] == [pytest.approx(30.0), 2]
    assert "weight_vision" not in ch and "reach" not in ch
