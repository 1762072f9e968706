"""The C++ fast paths of the closed loop (issue 16: the geometric camera's projection and gates, IPPE,
the whole per-frame pose path) against the Python and OpenCV paths they replace: the same results for
the same seed, up to floating-point rounding."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop
from pcnmpc.vision.geometric import GeometricCamera
from pcnmpc.vision.pose import PoseEstimator

from conftest import EXAMPLES


def _python_visible(cam: GeometricCamera, p_WB: np.ndarray, q_WB: np.ndarray):
    """The former Python projection and gates, marker by marker (the reference)."""
    p_CM, R_CM = cam.marker_poses_camera(p_WB, q_WB)
    est = cam.estimator
    idx, corners = [], []
    for i in range(len(cam.markers)):
        status, c, _ = cam._geom.project_marker(est.size, p_CM[i], R_CM[i])
        if status != _core.CameraStatus.ok:
            continue
        c = np.asarray(c).reshape(4, 2)
        if est.corner_gates(c) is not None:
            continue
        if est.view_cosine(p_CM[i], R_CM[i]) < est._cos_max:
            continue
        idx.append(i)
        corners.append(c.reshape(8))
    return np.array(idx, dtype=int), np.array(corners).reshape(-1, 8)


def test_visible_corners_match_the_python_gates(quadrotor) -> None:
    from pcnmpc.sim.markers import MarkerSpec

    rng = np.random.default_rng(11)
    markers = []
    for i in range(60):  # tags of any orientation around the origin, half of them facing up
        pos = tuple(rng.uniform([-3.0, -3.0, 0.0], [3.0, 3.0, 1.0]))
        rpy = tuple(rng.uniform(-180.0, 180.0, 3)) if i % 2 else tuple(rng.uniform(-40, 40, 3))
        markers.append(MarkerSpec(i, pos, rpy))
    cam = GeometricCamera(quadrotor.camera, markers, 0.2, np.random.default_rng(0))
    seen = 0
    for _ in range(300):
        p = rng.uniform([-1, -1, 0.5], [1, 1, 2.5])
        q = rng.normal(size=4) * [4.0, 1.0, 1.0, 1.0]  # mostly upright
        q /= np.linalg.norm(q)
        idx, c = cam._visible(p, q)
        ref_idx, ref_c = _python_visible(cam, p, q)
        np.testing.assert_array_equal(idx, ref_idx)
        np.testing.assert_allclose(c, ref_c, rtol=0, atol=1e-9)
        seen += len(idx)
    assert seen > 100  # the gates were exercised on visible tags, not only on empty frames


def _opencv_ippe_batch(K: _core.Intrinsics, size: float, corners: np.ndarray):
    """The former IPPE: OpenCV's SOLVEPNP_IPPE_SQUARE per tag, in the batch entry's layout."""
    import cv2

    from pcnmpc.sim import tags

    C = np.asarray(corners, dtype=float).reshape(-1, 4, 2)
    Km = np.array([[K.f, 0.0, K.cx], [0.0, K.f, K.cy], [0.0, 0.0, 1.0]])
    n = len(C)
    status, R, t = np.zeros(n, dtype=np.int32), np.zeros((n, 2, 3, 3)), np.zeros((n, 2, 3))
    for k, c in enumerate(C):
        m, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            tags.ippe_object_points(size),
            np.ascontiguousarray(c[list(tags.IPPE_ORDER)]),
            Km,
            None,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
        assert m == 2
        for i in range(2):
            R[k, i] = cv2.Rodrigues(rvecs[i])[0]
            t[k, i] = tvecs[i].reshape(3)
    return status, R, t, np.zeros((n, 2))


@pytest.fixture(scope="module")
def short_runs():
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=0.6, camera_mode="geometric"
    )
    fast = ClosedLoop(sc).run()
    mp = pytest.MonkeyPatch()
    mp.setattr(GeometricCamera, "_visible", _python_visible)
    mp.setattr(_core, "ippe_square_batch", _opencv_ippe_batch)
    init = PoseEstimator.__init__

    def python_pose_path(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        self.backend = "python"  # the per-tag Python path, its IPPE from OpenCV (above)

    mp.setattr(PoseEstimator, "__init__", python_pose_path)
    calls = []
    per_tag = PoseEstimator._estimate_python

    def counted(self, *args, **kwargs):
        calls.append(1)
        return per_tag(self, *args, **kwargs)

    mp.setattr(PoseEstimator, "_estimate_python", counted)
    try:
        slow = ClosedLoop(sc).run()
    finally:
        mp.undo()
    assert len(calls) >= slow.summary["detections"] > 0  # the reference ran the Python path
    return fast, slow


def test_short_run_identical_to_the_python_paths(short_runs) -> None:
    fast, slow = short_runs
    assert fast.summary["detections"] == slow.summary["detections"] > 0
    for key in ("marker_accepted", "marker_rejected"):
        assert fast.summary["estimator"][key] == slow.summary["estimator"][key], key
    for key in ("p_true", "p_est", "v_est", "marker_p_est"):
        np.testing.assert_allclose(fast.log[key], slow.log[key], rtol=0, atol=1e-9, err_msg=key)
    np.testing.assert_array_equal(fast.log["det_id"], slow.log["det_id"])
    np.testing.assert_allclose(fast.log["det_corners"], slow.log["det_corners"], atol=1e-9)


def test_log_columns_as_the_former_per_value_appends() -> None:
    """_Log keeps rows and builds the columns when asked: the same columns, in the same key order,
    as one setdefault-append per value (rows of different keys too, and asked for in between)."""
    from pcnmpc.loop.closed_loop import _Log

    rows = [
        {"t": 0.0, "p": np.zeros(3)},
        {"t": 0.1, "p": np.ones(3)},
        {"t": 0.2, "x": 5, "p": np.full(3, 2.0)},
        {"y": "a"},
        {"t": 0.3, "p": np.full(3, 3.0), "x": 6},
    ]
    log, ref = _Log(), {}
    for k, r in enumerate(rows):
        log.add(**r)
        for key, v in r.items():
            ref.setdefault(key, []).append(v)
        if k == 1:
            assert list(log.rows) == ["t", "p"] and len(log.rows["t"]) == 2
    got = log.rows
    assert list(got) == list(ref)
    for key in ref:
        assert len(got[key]) == len(ref[key]), key
        for a, b in zip(got[key], ref[key], strict=True):
            assert a is b, key
    assert log.arrays()["p"].shape == (4, 3)
