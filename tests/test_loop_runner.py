"""The default closed loop's events in C++ (``_core.LoopRunner``, issue 16) against the Python loop
it replaces (``ClosedLoop._advance``'s general path, selected here by dropping the runner): the same
log, detections, frames, counters, camera counters, filter and map, bit for bit, for the same seed;
the same crashes; and the pixel noise's stream kept when a run moves between the two paths."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.config import FaultsConfig, PixelNoiseTable, load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

from conftest import EXAMPLES

TIMING = {"solve_us", "prepare_us", "feedback_us"}


def _scenario(case: str = "fig2_upper", duration: float = 3.0, **changes):
    return load_scenario(EXAMPLES / f"{case}.yaml").with_changes(
        duration=duration, camera_mode="geometric", **changes
    )


def _pair(sc, **kwargs) -> tuple[ClosedLoop, ClosedLoop]:
    fast, slow = ClosedLoop(sc, **kwargs), ClosedLoop(sc, **kwargs)
    assert fast._runner is not None
    slow._runner = None  # the Python loop
    return fast, slow


def _untimed(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if "wall" in k or k.endswith(("_ms", "_us")) or k == "real_time_factor":
            continue
        out[k] = _untimed(v) if isinstance(v, dict) else v
    return out


def _assert_same_arrays(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    for k, w in want.items():
        if k in TIMING:
            continue
        g = got[k]
        assert g.dtype == w.dtype and g.shape == w.shape, k
        if w.dtype == object:
            assert all(np.array_equal(a, b) for a, b in zip(g.ravel(), w.ravel(), strict=True)), k
        else:
            np.testing.assert_array_equal(g, w, err_msg=k)


def _assert_same_loop(fast: ClosedLoop, slow: ClosedLoop) -> None:
    rf, rs = fast.result(), slow.result()
    _assert_same_arrays(rf.log, rs.log)
    assert _untimed(rf.summary) == _untimed(rs.summary)
    _assert_same_arrays(fast.detections.arrays(), slow.detections.arrays())
    _assert_same_arrays(fast._frames.arrays(), slow._frames.arrays())
    assert fast.counters == slow.counters
    sf, ss = fast.camera.stats, slow.camera.stats
    for k in ("frames", "full_frames", "roi_pixels", "observations", "ambiguous", "rejected"):
        assert getattr(sf, k) == getattr(ss, k), k
    # The last sightings in the same order (first sighting first), the first-mapping errors.
    assert list(fast._last_seen.items()) == list(slow._last_seen.items())
    assert fast._mapped_error_deg == slow._mapped_error_deg
    assert fast._detected == slow._detected
    np.testing.assert_array_equal(fast._detected_mask, slow._detected_mask)
    assert (fast._steps, fast._next_cam, fast.last_frame_time) == (
        slow._steps,
        slow._next_cam,
        slow.last_frame_time,
    )
    assert (fast.crashed, fast.crash_reason) == (slow.crashed, slow.crash_reason)
    np.testing.assert_array_equal(fast.world.state(), slow.world.state())
    ef, es = fast.estimator.core, slow.estimator.core
    np.testing.assert_array_equal(ef.covariance(), es.covariance())
    np.testing.assert_array_equal(ef.controller_state(), es.controller_state())
    np.testing.assert_array_equal(ef.marker_ids(), es.marker_ids())
    of, os_ = fast.last_observations, slow.last_observations
    assert [o.id for o in of] == [o.id for o in os_]
    for a, b in zip(of, os_, strict=True):
        np.testing.assert_array_equal(a.cov, b.cov)
        np.testing.assert_array_equal(a.corners, b.corners)


@pytest.mark.parametrize(
    ("case", "faults"),
    [
        ("fig2_upper", None),
        ("fig3_hexarotor", None),
        ("fig4_hexarotor", None),  # 23 markers: mapped along the flight
        ("fig2_upper", FaultsConfig(camera_dropout=((0.8, 1.4), (2.0, 2.1)))),
    ],
)
def test_runner_flies_what_the_python_loop_flies(case: str, faults) -> None:
    changes = {} if faults is None else {"faults": faults}
    fast, slow = _pair(_scenario(case, **changes))
    fast.run()
    slow.run()
    assert fast.counters["camera_frames"] > 150 and fast.counters["detections"] > 150
    if faults is not None:
        assert fast.counters["camera_dropped_frames"] > 30
    _assert_same_loop(fast, slow)


def _table_camera(sc):
    """The scenario's platform with a calibrated pixel-noise table (sigma and misses by size)."""
    table = PixelNoiseTable((10.0, 40.0, 120.0), (1.6, 0.9, 0.5), (0.5, 0.9, 1.0))
    plat = sc.platform
    cam = dataclasses.replace(plat.camera, pixel_noise_table=table)
    return sc.with_changes(platform=dataclasses.replace(plat, camera=cam))


@pytest.mark.parametrize("kind", ["on_camera", "false_detections", "noise_table", "rendered"])
def test_runner_with_frames_in_python_flies_the_same(kind: str) -> None:
    """Cameras whose frames stay in Python (a callback, the false-detection fault, a calibrated
    noise table, rendered images): the runner stops at each frame and the loop takes it."""
    seen: list[int] = []
    kwargs, sc = {}, _scenario(duration=2.0)
    if kind == "on_camera":
        kwargs["on_camera"] = lambda loop, t, obs: seen.append(len(obs))
    elif kind == "false_detections":
        sc = sc.with_changes(faults=FaultsConfig(false_detections=0.2))
    elif kind == "noise_table":
        sc = _table_camera(sc)
    else:
        sc = sc.with_changes(duration=1.0, camera_mode="rendered")
    fast, slow = _pair(sc, **kwargs)
    assert fast._runner_frames == (kind == "on_camera")  # the callback: frames in Python too
    fast.run()
    slow.run()
    assert fast.counters["detections"] > 30
    if kind == "on_camera":
        assert len(seen) == 2 * fast.counters["camera_frames"]
    if kind == "false_detections":
        assert fast.counters["false_detections_injected"] > 5
    _assert_same_loop(fast, slow)


@pytest.mark.parametrize("callback", ["on_camera", "on_control"])
def test_the_noise_stream_survives_moving_between_the_paths(callback: str) -> None:
    """C++, then a callback (the Python path's frames, which take the normals the C++ loop drew
    ahead; on_control leaves the C++ cycle for good), then C++ again where it can, with
    last_observations read in between: the pure Python run's values."""
    seen: list[float] = []
    fast, slow = _pair(_scenario(duration=2.5))
    for lp in (fast, slow):
        lp.step(0.6)
        if callback == "on_camera":
            lp.on_camera = lambda loop, t, obs: seen.append(t)
        else:
            lp.on_control = lambda loop, t: seen.append(t)
        lp.step(0.7)
        _ = lp.last_observations
        lp.on_camera = None
        lp.run()
    assert seen
    assert (fast._cycle is None) == (callback == "on_control")
    _assert_same_loop(fast, slow)


def test_runner_with_a_progress_bar_flies_the_same() -> None:
    fast, slow = _pair(_scenario(duration=1.0))
    fast.run(progress=True)
    slow.run()
    _assert_same_loop(fast, slow)


def _tilt(deg: float):
    a = math.radians(deg) / 2.0
    return [2.0 * math.cos(a), 2.0 * math.sin(a), 0.0, 0.0]  # not unit: normalised


# What to break before a control cycle, and the check's verdict ("" : none at that cycle).
_FAULTS = {
    "far": (lambda d: d.qpos.__setitem__(0, 150.0), "left the envelope"),
    "nan_velocity": (lambda d: d.qvel.__setitem__(4, math.nan), "left the envelope"),
    "nan_thrust": (lambda d: d.act.__setitem__(0, math.nan), "left the envelope"),
    "tilted": (lambda d: d.qpos.__setitem__(slice(3, 7), _tilt(89.5)), "flipped over"),
    "upright": (lambda d: d.qpos.__setitem__(slice(3, 7), _tilt(88.5)), None),
    "underground": (lambda d: d.qpos.__setitem__(2, -1.0), "touched the ground"),
    "estimate_off": (lambda d: d.qpos.__setitem__(1, d.qpos[1] + 2.5), "estimate diverged"),
}


@pytest.mark.parametrize("fault", sorted(_FAULTS))
def test_runner_crash_checks_match_the_python_loop(fault: str) -> None:
    fast, slow = _pair(_scenario(duration=1.0))
    break_it, reason = _FAULTS[fault]
    for lp in (fast, slow):
        lp.step(0.2)
        break_it(lp.world.data)
        mujoco.mj_forward(lp.world.model, lp.world.data)
        lp.step(0.1)
    if reason is not None:
        assert fast.crashed and fast.crash_reason == reason
        assert fast.cycles == slow.cycles == 20  # stopped at the check, before the cycle
    _assert_same_loop(fast, slow)


def test_runner_checks_its_settings() -> None:
    lp = ClosedLoop(_scenario(duration=0.5))
    cam = lp.camera
    est = cam.estimator
    args = (
        lp.world._stepper,
        lp.estimator.core,
        lp._cycle,
        lp._fusion,
        est._core,
        cam._geom,
    )
    kwargs = dict(
        ctrl_every=lp.ctrl_every,
        timestep=lp.dt,
        cam_period=lp.cam_period,
        max_distance=100.0,
        max_tilt_deg=89.0,
        max_estimate_error=2.0,
        ground_geom=0,
        vehicle_body=1,
        pixel_noise=1.0,
        sigma_c=1.0,
        marker_size=est.size,
        gates=cam._gates,
        p_WM=cam._P,
        R_WM=cam._R9,
        ids=np.asarray(cam._ids, dtype=np.int32),
        mask_slot=np.arange(len(cam._ids), dtype=np.int32),
        dropouts=[],
        frames_hint=10,
        slots=len(cam._ids),
    )
    _core.LoopRunner(*args, **kwargs)  # consistent: builds
    with pytest.raises(ValueError, match="mask_slot"):
        _core.LoopRunner(*args, **{**kwargs, "mask_slot": np.zeros(1, np.int32)})
    with pytest.raises(ValueError, match="cam_period"):
        _core.LoopRunner(*args, **{**kwargs, "cam_period": 0.0})
    with pytest.raises(ValueError, match="slots"):
        _core.LoopRunner(*args, **{**kwargs, "slots": 1})
    with pytest.raises(ValueError, match="go together"):
        _core.LoopRunner(*args[:4], None, args[5], **kwargs)
    no_camera = _core.LoopRunner(*args[:3], None, None, None, **kwargs)
    assert not no_camera.frames_in_cpp
    with pytest.raises(ValueError, match="no camera objects"):
        no_camera.start(0, 0.0, 0, True)
    r = _core.LoopRunner(*args, **kwargs)
    with pytest.raises(ValueError, match="one entry per scenario marker"):
        r.detected = np.zeros(len(cam._ids) + 1, dtype=bool)
