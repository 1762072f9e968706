"""Time stamps in the closed loop: what reaches the estimator is what the world sampled, when.

The filter is spied on (its imu() and markers() calls), and so are the world's IMU buffer and the
camera; nothing else of the loop is replaced. Fig. 2 (upper) case, geometric camera, 0.6 s. The loop
takes its Python paths, where these calls are made: the C++ ones (the world's stepper, the frame
fusion) give the same filter bit for bit (tests/test_world.py, tests/test_frame_fusion.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

from conftest import EXAMPLES

DURATION = 0.6


@pytest.fixture(scope="module")
def spied_run():
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(duration=DURATION)
    loop = ClosedLoop(sc)
    loop.world._stepper, loop._fusion = None, None  # the Python paths, which the spies see
    world, est, cam = loop.world, loop.estimator, loop.camera
    rec: dict[str, list] = {"popped": [], "imu": [], "imu_world": [], "frames": [], "markers": []}

    pop_imu, imu, markers, observe = world.pop_imu, est.imu, est.markers, cam.observe
    pop_arrays, imu_batch = world.pop_imu_arrays, est.imu_batch

    def spy_pop_imu():
        out = pop_imu()
        rec["popped"] += [(s.t, s.gyro.copy(), s.accel.copy()) for s in out]
        return out

    def spy_pop_arrays():  # the batched path (no IMU fault injection)
        t, gyro, accel = pop_arrays()
        rec["popped"] += [
            (float(ti), g.copy(), a.copy()) for ti, g, a in zip(t, gyro, accel, strict=True)
        ]
        return t, gyro, accel

    def spy_imu(t, gyro, accel):
        rec["imu"].append((t, np.array(gyro, float), np.array(accel, float)))
        rec["imu_world"].append(world.time)
        return imu(t, gyro, accel)

    def spy_imu_batch(t, gyro, accel):
        for ti, g, a in zip(t, gyro, accel, strict=True):
            rec["imu"].append((float(ti), np.array(g, float), np.array(a, float)))
            rec["imu_world"].append(world.time)
        return imu_batch(t, gyro, accel)

    def spy_observe(t, *args, **kwargs):
        rec["frames"].append((t, world.time))
        return observe(t, *args, **kwargs)

    def spy_markers(t, observations):
        obs = list(observations)
        rec["markers"].append((t, world.time, [o.t for o in obs]))
        return markers(t, obs)

    world.pop_imu, est.imu, est.markers, cam.observe = (
        spy_pop_imu,
        spy_imu,
        spy_markers,
        spy_observe,
    )
    world.pop_imu_arrays, est.imu_batch = spy_pop_arrays, spy_imu_batch
    res = loop.run()
    assert res.summary["completed"]
    return loop, rec


def test_imu_stamps_are_the_world_sample_times(spied_run):
    loop, rec = spied_run
    dt, period = loop.world.timestep, 1.0 / loop.platform.imu.rate
    t = np.array([r[0] for r in rec["imu"]])
    # Every sample the world produced reaches the filter once, in order, with its own stamp and
    # its own values (no spike faults in this case).
    assert len(rec["imu"]) == len(rec["popped"]) > 0
    np.testing.assert_array_equal(t, [p[0] for p in rec["popped"]])
    for (_, g, a), (_, g0, a0) in zip(rec["imu"], rec["popped"], strict=True):
        np.testing.assert_array_equal(g, g0)
        np.testing.assert_array_equal(a, a0)
    # Strictly increasing at the IMU rate, on the physics grid: sample k is taken at the start of
    # the first physics step at or after k / rate (the sensors are evaluated before integrating).
    assert np.all(np.diff(t) > 0)
    k = np.arange(len(t))
    off = t - k * period
    assert np.all(off > -1e-9) and np.all(off < dt - 1e-9), off.max()
    np.testing.assert_allclose(t / dt, np.round(t / dt), atol=1e-6)
    assert len(t) == pytest.approx(DURATION / period, abs=2)
    # A sample is never from the future of the world.
    assert np.all(t <= np.array(rec["imu_world"]) + 1e-12)


def test_camera_stamps_are_the_world_frame_times(spied_run):
    loop, rec = spied_run
    dt, period = loop.world.timestep, 1.0 / loop.platform.camera.rate
    frames = np.array(rec["frames"])
    t = frames[:, 0]
    # The frame is rendered at the world's time and stamped with it.
    np.testing.assert_array_equal(t, frames[:, 1])
    # Strictly increasing at the camera rate: frame k at the first physics step at or after
    # k / rate, no drift.
    assert np.all(np.diff(t) > 0)
    k = np.arange(len(t))
    off = t - k * period
    assert np.all(off > -1e-9) and np.all(off < dt + 1e-9), off.max()
    assert len(t) == pytest.approx(DURATION / period, abs=2)
    # The filter gets the frames with detections, at their frame time, each observation stamped
    # with the same time.
    assert len(rec["markers"]) > 0.8 * len(t)
    frame_times = set(t.tolist())
    for tm, tw, obs_t in rec["markers"]:
        assert tm == tw and tm in frame_times
        assert obs_t and all(o == tm for o in obs_t)
    tm = np.array([m[0] for m in rec["markers"]])
    assert np.all(np.diff(tm) > 0)


def test_filter_time_follows_the_stamps(spied_run):
    """No sample was dropped as stale: the filter accepted every stamp it got."""
    loop, rec = spied_run
    assert loop.estimator.stats.stale == 0
    assert loop.estimator.time == pytest.approx(max(rec["imu"][-1][0], rec["markers"][-1][0]))
