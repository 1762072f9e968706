"""The closed loop's per-cycle glue (issue 16): the crash checks, the cached log values and the
controller's reference fast path give what the general paths give."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pcnmpc.config import load_scenario
from pcnmpc.control.reference import WaypointTrajectory
from pcnmpc.loop.closed_loop import MAX_TILT_DEG, ClosedLoop

from conftest import EXAMPLES


@pytest.fixture(params=["cycle", "python"])
def loop(request: pytest.FixtureRequest) -> ClosedLoop:
    """0.2 s flown by the C++ control cycle (the default) or by the Python path (which any
    ``on_control`` callback selects)."""
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=1.0, camera_mode="geometric"
    )
    lp = ClosedLoop(sc, on_control=None if request.param == "cycle" else lambda lp, t: None)
    assert (lp._cycle is not None) == (request.param == "cycle")
    lp.step(0.2)
    return lp


def _crash_reason(lp: ClosedLoop) -> str:
    lp.crashed, lp.crash_reason = False, ""
    lp._check_crash()
    assert lp.crashed == bool(lp.crash_reason)
    return lp.crash_reason


def test_crash_checks_name_each_reason(loop: ClosedLoop) -> None:
    d = loop.world.data
    saved = (d.qpos.copy(), d.qvel.copy(), d.act.copy())
    assert _crash_reason(loop) == ""

    def restore() -> None:
        d.qpos[:], d.qvel[:], d.act[:] = saved
        mujoco.mj_forward(loop.world.model, d)

    d.qpos[0] = 150.0
    assert _crash_reason(loop) == "left the envelope"
    restore()
    for arr, k in ((d.qvel, 4), (d.act, 0), (d.qpos, 2)):
        arr[k] = math.nan
        assert _crash_reason(loop) == "left the envelope"
        restore()
    d.qvel[1] = d.qvel[2] = 1e308  # absurd but finite: not a reason by itself
    assert _crash_reason(loop) == ""
    restore()
    for deg, reason in ((MAX_TILT_DEG - 1.0, ""), (MAX_TILT_DEG + 1.0, "flipped over")):
        a = math.radians(deg) / 2.0
        d.qpos[3:7] = [2.0 * math.cos(a), 2.0 * math.sin(a), 0.0, 0.0]  # not unit: normalised
        assert _crash_reason(loop) == reason
        restore()
    d.qpos[2] = -1.0  # below the ground plane
    mujoco.mj_forward(loop.world.model, d)
    assert _crash_reason(loop) == "touched the ground"
    restore()
    d.qpos[1] += 2.5  # the truth moves away from the filter's estimate
    assert _crash_reason(loop) == "estimate diverged"
    restore()
    assert _crash_reason(loop) == ""


def test_logged_tunables_follow_every_write(loop: ClosedLoop) -> None:
    ctl = loop.controller
    rev = ctl.core.settings_revision
    _ = (ctl.weights.vision, ctl.min_visible, ctl.tunables(), ctl.core.settings)  # reads only
    assert ctl.core.settings_revision == rev
    loop.step()
    assert ctl.core.settings_revision == rev  # a control cycle does not write the settings
    ctl.weights.vision = 7.0
    assert ctl.core.settings_revision != rev
    loop.step()
    s = ctl.core.settings  # a write through the raw settings is seen too
    s.n_min = 1.0
    ctl.core.settings = s
    loop.step()
    rows = loop.log.rows
    assert [float(v) for v in rows["weight_vision"][-3:]] == [1.0, 7.0, 7.0]
    assert rows["n_min"][-3:] == [2.0, 2.0, 1.0]
    assert ctl.weights.vision == 7.0 and ctl.min_visible == 1.0  # the cached reads follow too
    before = float(rows["weight_position"][-1][0])
    if loop._cycle is None:
        with pytest.raises(ValueError):  # the rows share arrays until the next write: read-only
            rows["weight_position"][-1][0] = 0.0
    else:  # the C++ log's rows are copies
        rows["weight_position"][-1][0] = before + 1.0
    assert float(loop.log.rows["weight_position"][-1][0]) == before


def test_per_marker_columns_in_scenario_order(loop: ClosedLoop) -> None:
    ids = loop.marker_ids_true
    order = np.array([ids[2], 9999, ids[0]])  # an id the scenario does not have is left out
    out = loop._per_marker(np.array([0.5, 0.7, 0.25]), order)
    want = np.zeros(len(ids))
    want[2], want[0] = 0.5, 0.25
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(loop._per_marker(np.zeros(0), np.zeros(0, int)), 0.0)
    row = loop._map_and_plan(loop.estimator.snapshot())
    est = loop.estimator
    for k, i in enumerate(est.marker_ids()):
        r = int(np.flatnonzero(ids == i)[0])
        np.testing.assert_array_equal(row["marker_p_est"][r], est.marker_positions()[k])
    unmapped = ~np.isin(ids, est.marker_ids())
    assert np.isnan(row["marker_p_est"][unmapped]).all()


def test_waypoint_reference_fast_path_equals_the_general_one(loop: ClosedLoop) -> None:
    traj = loop.reference
    assert type(traj) is WaypointTrajectory
    ctl = loop.controller
    refs = []
    for f in (traj, lambda t: traj(t)):  # the fast path, then the checked general path
        ctl.set_reference_function(f)
        ctl._apply_reference_function(0.731)
        refs.append({k: np.array(v) for k, v in ctl.core.reference.items()})
    assert refs[0].keys() == refs[1].keys()
    for k in refs[0]:
        np.testing.assert_array_equal(refs[0][k], refs[1][k], err_msg=k)


def test_estimator_snapshot_equals_the_single_reads(loop: ClosedLoop) -> None:
    est = loop.estimator
    assert len(est.marker_ids()) > 0
    snap = est.snapshot()
    np.testing.assert_array_equal(snap.state, est.state())
    np.testing.assert_array_equal(snap.marker_ids, est.marker_ids())
    assert snap.marker_ids.dtype == est.marker_ids().dtype
    np.testing.assert_array_equal(snap.marker_positions, est.marker_positions())
    np.testing.assert_array_equal(snap.marker_quaternions, est.marker_quaternions())
    np.testing.assert_array_equal(snap.marker_traces, est.marker_traces())
    want = np.sqrt(np.maximum(np.diag(est.covariance_body()), 0.0))
    np.testing.assert_array_equal(snap.body_std, want)


def test_batch_predictions_equal_the_single_ones(loop: ClosedLoop) -> None:
    est = loop.estimator
    batch = est.predicted_markers()
    core = est.core
    want = {}
    for i in est.marker_ids():
        pr = core.predict_marker(int(i))
        if pr is not None:
            want[int(i)] = pr[:3]
    assert list(batch) == list(want) and len(want) > 0
    for i, (p, q, S) in want.items():
        for a, b in zip(batch[i], (p, q, S), strict=True):
            np.testing.assert_array_equal(a, b)
