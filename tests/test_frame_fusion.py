"""The geometric camera's frames straight into the filter in one C++ call (``_core.FrameFusion``,
issue 16) against the Python path it replaces (``GeometricCamera.observe`` then
``Estimator.markers``), which an ``on_camera`` callback selects: the same logs, detections,
camera counters, filter and observations for the same seed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.config import PixelNoiseTable, load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

from conftest import EXAMPLES


def _pair(sc) -> tuple[ClosedLoop, ClosedLoop]:
    fused, slow = ClosedLoop(sc), ClosedLoop(sc, on_camera=lambda lp, t, obs: None)
    assert fused._fusion is not None
    return fused, slow


def _timing(name: str) -> bool:
    return name.endswith(("_us", "_ms"))


def _assert_same(fused: ClosedLoop, slow: ClosedLoop) -> None:
    a, b = fused.result(), slow.result()
    assert list(a.log) == list(b.log)
    for k, want in b.log.items():
        if not _timing(k):
            np.testing.assert_array_equal(a.log[k], want, err_msg=k)  # the same operations
    assert fused.counters == slow.counters
    da, db = fused.detections.arrays(), slow.detections.arrays()
    assert list(da) == list(db) and len(db["det_id"]) > 0
    for k in db:
        np.testing.assert_array_equal(da[k], db[k], err_msg=k)
    sa, sb = dataclasses.asdict(fused.camera.stats), dataclasses.asdict(slow.camera.stats)
    assert {k: v for k, v in sa.items() if not _timing(k)} == {
        k: v for k, v in sb.items() if not _timing(k)
    }
    fa, fb = fused.estimator.core, slow.estimator.core
    np.testing.assert_array_equal(fa.covariance(), fb.covariance())
    np.testing.assert_array_equal(fa.marker_ids(), fb.marker_ids())
    np.testing.assert_array_equal(fa.marker_quaternions(), fb.marker_quaternions())
    for k, v in b.summary.items():
        if not isinstance(v, dict) and not any(s in k for s in ("wall", "real_time", "_us")):
            assert a.summary[k] == v, k


@pytest.mark.parametrize(
    ("case", "duration"), [("fig2_upper", 2.0), ("fig2_lower", 2.0), ("fig4_hexarotor", 1.5)]
)
def test_fused_frames_give_what_the_python_path_gives(case: str, duration: float) -> None:
    sc = load_scenario(EXAMPLES / f"{case}.yaml").with_changes(duration=duration)
    fused, slow = _pair(sc)
    fused.run(), slow.run()
    assert fused.camera.stats.observations > 20  # the map was built and updated
    _assert_same(fused, slow)


def test_fused_frames_with_a_calibrated_noise_table() -> None:
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=1.5)
    table = PixelNoiseTable((10.0, 40.0, 120.0), (1.6, 0.9, 0.5), (0.5, 0.9, 1.0))
    plat = sc.platform
    plat = dataclasses.replace(
        plat, camera=dataclasses.replace(plat.camera, pixel_noise_table=table)
    )
    sc = sc.with_changes(platform=plat)
    fused, slow = _pair(sc)
    fused.run(), slow.run()
    assert fused.camera.stats.rejected["undetected"] > 0  # the table's misses were drawn
    _assert_same(fused, slow)


def test_last_observations_are_the_python_paths() -> None:
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=1.0)
    fused, slow = _pair(sc)
    for _ in range(12):
        fused.step(0.05), slow.step(0.05)
        got, want = fused.last_observations, slow.last_observations
        assert [o.id for o in got] == [o.id for o in want]
        for o, w in zip(got, want, strict=True):
            assert o.t == w.t and o.reprojection_error == w.reprojection_error
            for f in ("p_B", "q_B", "cov", "corners", "mode_cov", "alt_p_B", "alt_q_B", "alt_cov"):
                np.testing.assert_array_equal(getattr(o, f), getattr(w, f), err_msg=f)
        assert fused.last_observations is got  # built once per frame
    assert len(got) > 0


def test_callbacks_and_injected_faults_take_the_python_path() -> None:
    seen: list[int] = []
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=0.3)
    lp = ClosedLoop(sc)
    lp.step(0.1)
    assert lp._fused_frame is not None  # the default: frames go straight into the filter
    lp.on_camera = lambda loop, t, obs: seen.append(len(obs))
    lp.step(0.1)
    assert seen and lp._fused_frame is None
    faulty = ClosedLoop(
        sc.with_changes(faults=dataclasses.replace(sc.faults, false_detections=0.5))
    )
    faulty.run()
    assert faulty._fused_frame is None and faulty.counters["false_detections_injected"] > 0


def test_bad_calls_get_one_clear_error() -> None:
    with pytest.raises(ValueError, match="capacity"):
        _core.FrameFusion(0)
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=0.1)
    lp = ClosedLoop(sc)
    f, est, pose = _core.FrameFusion(2), lp.estimator.core, lp.camera.estimator._core
    ids = np.array([1, 2], dtype=np.int32)
    with pytest.raises(ValueError, match="corners"):
        f.run(0.0, est, pose, ids, np.zeros((2, 6)), np.ones(2))
    with pytest.raises(ValueError, match="capacity 2"):
        f.run(0.0, est, pose, np.arange(3, dtype=np.int32), np.zeros((3, 8)), np.ones(3))
    assert f.run(0.0, est, pose, ids[:0], np.zeros((0, 8)), np.ones(0))[0] == 0
