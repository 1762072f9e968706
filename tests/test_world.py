"""MuJoCo world against the C++ model; IMU; every generated scene steps without warnings."""

import mujoco
import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.config import load_platform
from pcnmpc.sim.world import World, WorldWarning

from conftest import PLATFORM_FILES


def quat_angle_deg(q1, q2):
    return np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2))))))


def thrust_sequence(plat, t):
    """Steps and ramps around hover, with a differential part that rotates the vehicle."""
    h = plat.hover_thrusts()
    n = len(h)
    diff = np.array([(-1) ** i for i in range(n)], dtype=float)
    lateral = np.cos(2 * np.pi * np.arange(n) / n)
    g = h * (1.0 + 0.15 * (t > 0.2) - 0.1 * (t > 0.6))
    g = g + 0.05 * min(t, 0.5) * diff + 0.04 * (0.3 < t < 0.5) * lateral
    return np.clip(g, plat.thrust.min, plat.thrust.max)


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_cpp_model_agrees_with_mujoco(path):
    plat = load_platform(path)
    world = World(plat, imu_noise=False)
    world.reset(position=[0.0, 0.0, 2.0], yaw_deg=30.0)
    m = plat.model()
    data = _core.PlatformData(m)
    x = world.state()
    dt = world.timestep
    for k in range(1000):
        x[13:] = world.thrusts()  # thrust acting during this step (piecewise constant in MuJoCo)
        x = m.rk4(data, x, np.zeros(m.nu), dt)[0]
        x[3:7] /= np.linalg.norm(x[3:7])
        world.step(thrust_sequence(plat, k * dt))
    s = world.state()
    moved = np.linalg.norm(s[:3] - [0.0, 0.0, 2.0])
    assert moved > 0.1, "the sequence must actually move the vehicle"
    assert np.linalg.norm(s[:3] - x[:3]) < 0.01
    assert quat_angle_deg(s[3:7], x[3:7]) < 0.5
    assert quat_angle_deg(s[3:7], [np.cos(np.radians(15)), 0, 0, np.sin(np.radians(15))]) > 0.5


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_accelerometer_reads_plus_g_at_hover(path):
    plat = load_platform(path)
    world = World(plat, imu_noise=False)
    world.step(plat.hover_thrusts(), n=200)
    samples = world.pop_imu()
    acc = np.array([s.accel for s in samples])
    gyro = np.array([s.gyro for s in samples])
    np.testing.assert_allclose(acc, np.tile([0.0, 0.0, 9.81], (len(samples), 1)), atol=1e-6)
    np.testing.assert_allclose(gyro, 0.0, atol=1e-9)


def test_imu_rate_timestamps_and_noise(quadrotor):
    world = World(quadrotor, seed=4)
    world.step(quadrotor.hover_thrusts(), n=2000)
    samples = world.pop_imu()
    t = np.array([s.t for s in samples])
    assert len(samples) == 1000  # 500 Hz over 2 s
    np.testing.assert_allclose(np.diff(t), 1.0 / quadrotor.imu.rate, atol=1e-9)
    assert t[0] == 0.0
    acc = np.array([s.accel for s in samples]) - [0.0, 0.0, 9.81]
    gyro = np.array([s.gyro for s in samples])
    assert acc.std() == pytest.approx(quadrotor.imu.accel_noise, rel=0.1)
    assert gyro.std() == pytest.approx(quadrotor.imu.gyro_noise, rel=0.1)


def test_imu_sample_belongs_to_the_state_before_the_step(quadrotor):
    """A sample stamped t must match the angular velocity at time t, not t + dt."""
    world = World(quadrotor, imu_noise=False)
    w0 = np.array([0.3, -0.2, 0.5])
    world.reset(angular_velocity=w0)
    world.step(quadrotor.hover_thrusts())
    (sample,) = world.pop_imu()
    assert sample.t == 0.0
    np.testing.assert_allclose(sample.gyro, w0, atol=1e-12)


@pytest.mark.parametrize("imu_rate", [500.0, 300.0, 1000.0, 70.0])
def test_steps_in_one_call_match_single_steps(quadrotor, imu_rate):
    """``step(cmd, n)`` runs the steps up to each IMU sample as one mj_step call: the state,
    the samples and their times are those of n single steps, bit for bit (rates that divide
    the physics rate and rates that do not)."""
    import dataclasses

    plat = dataclasses.replace(quadrotor, imu=dataclasses.replace(quadrotor.imu, rate=imu_rate))
    a, b = World(plat, seed=2), World(plat, seed=2)
    rng = np.random.default_rng(1)
    h = plat.hover_thrusts()
    for n in rng.integers(1, 12, size=40):
        cmd = h + rng.normal(0.0, 0.2, h.size)
        a.step(cmd, n=int(n))
        for _ in range(n):
            b.step(cmd)
    assert np.array_equal(a.state(), b.state()) and a.time == b.time
    ta, ga, aa = a.pop_imu_arrays()
    tb, gb, ab = b.pop_imu_arrays()
    assert len(ta) == len(tb) > 0
    assert np.array_equal(ta, tb) and np.array_equal(ga, gb) and np.array_equal(aa, ab)
    # On the physics grid: each gap within one step of the period, the mean rate the IMU's.
    assert np.all(np.abs(np.diff(ta) - 1.0 / imu_rate) < a.timestep + 1e-9)
    assert (ta[-1] - ta[0]) / (len(ta) - 1) == pytest.approx(1.0 / imu_rate, rel=0.02)


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_scene_steps_under_random_thrusts_without_warnings(path):
    plat = load_platform(path)
    world = World(plat, seed=0)
    rng = np.random.default_rng(0)
    h = plat.hover_thrusts()
    for _ in range(100):
        world.step(np.clip(h + rng.normal(0, 0.3, h.size), plat.thrust.min, plat.thrust.max), n=10)
    assert all(world.data.warning[i].number == 0 for i in range(len(world.data.warning)))
    assert np.isfinite(world.state()).all()


def test_thrust_commands_are_clipped_and_nan_ignored(quadrotor):
    world = World(quadrotor)
    world.step([100.0, -5.0, np.nan, 3.0])
    cmd = world.command()
    assert cmd[0] == quadrotor.thrust.max and cmd[1] == quadrotor.thrust.min
    assert np.isfinite(cmd).all()


def test_mujoco_warning_raises_and_writes_no_log_file(quadrotor, tmp_path, monkeypatch, caplog):
    """An unstable state is a WorldWarning, and MuJoCo's message goes to the log, not to a
    MUJOCO_LOG.TXT in the working directory (a sweep of diverging runs would litter it)."""
    monkeypatch.chdir(tmp_path)
    world = World(quadrotor)
    world.data.qvel[0] = np.nan
    with caplog.at_level("WARNING", logger="pcnmpc.sim"), pytest.raises(WorldWarning, match="BAD"):
        world.step(None, n=5)
    assert "unstable" in caplog.text
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_hover_keyframe(quadrotor):
    world = World(quadrotor)
    key = world.model.key("hover").id
    mujoco.mj_resetDataKeyframe(world.model, world.data, key)
    np.testing.assert_allclose(world.thrusts(), quadrotor.hover_thrusts())
    world.step(None, n=500)
    assert np.linalg.norm(world.state()[7:13]) < 1e-6


def _python_world(platform, **kw) -> World:
    """A world that steps in Python (the reference of the C++ stepper)."""
    w = World(platform, **kw)
    w._stepper = None
    return w


def test_cpp_stepper_is_the_python_path(quadrotor):
    """The steps, the IMU samples with their noise, the clipping and the resets of the C++
    stepper (``_core.MujocoStepper``) are the Python path's, bit for bit."""
    fast, slow = World(quadrotor, seed=3), _python_world(quadrotor, seed=3)
    assert fast._stepper is not None
    rng = np.random.default_rng(0)
    hover = quadrotor.hover_thrusts()
    for i in range(300):
        cmd = hover + rng.normal(0.0, 1.0, size=len(hover))
        if i % 7 == 0:
            cmd[rng.integers(len(cmd))] = np.nan  # keeps the previous command
        if i % 11 == 0:
            cmd[0] = 1e3  # clipped
        n = int(rng.integers(1, 12)) if i != 150 else 3000  # 1500 samples: the buffer grows
        for w in (fast, slow):
            w.step(None if i % 5 == 0 else cmd, n)
        np.testing.assert_array_equal(fast.state(), slow.state())
        np.testing.assert_array_equal(fast.command(), slow.command())
        if i % 3 == 0:
            for a, b in zip(fast.pop_imu_arrays(), slow.pop_imu_arrays(), strict=True):
                np.testing.assert_array_equal(a, b)
        if i in (100, 200):
            seed = None if i == 100 else 9  # the generator goes on, or a new one
            for w in (fast, slow):
                w.reset(position=(0.5, 0.0, 1.2), yaw_deg=30.0, seed=seed)
    assert fast.time == slow.time


def test_step_into_feeds_the_filter_what_pop_imu_arrays_gives(quadrotor):
    from pcnmpc.estimation import Estimator

    filters = []
    for world in (World(quadrotor, seed=2), _python_world(quadrotor, seed=2)):
        est = Estimator.from_platform(quadrotor)
        s = world.state()
        est.reset(0.0, s[0:3], s[3:7])
        cmd = quadrotor.hover_thrusts() * 1.01
        for n in (1, 2, 5, 10, 700, 3):
            world.step_into(cmd, n, est.core)
        filters.append(est.core)
    assert filters[0].stats.gyro_accepted > 300
    np.testing.assert_array_equal(filters[0].covariance(), filters[1].covariance())
    np.testing.assert_array_equal(filters[0].controller_state(), filters[1].controller_state())


def test_cpp_stepper_errors(quadrotor):
    from pcnmpc.estimation import Estimator

    world = World(quadrotor)
    est = Estimator.from_platform(quadrotor)
    est.reset(0.0, world.state()[0:3], world.state()[3:7])
    with pytest.raises(ValueError, match="4 entries, got 3"):
        world.step_into(np.ones(3), 1, est.core)
    with pytest.raises(RuntimeError, match="cannot load"):
        _core.MujocoStepper(
            "/nonexistent/libmujoco.so",
            world.model._address,
            world.data._address,
            0,
            3,
            0.002,
            True,
            0.01,
            0.1,
            0.0,
            10.0,
        )
    world.data.qvel[0] = np.nan
    with pytest.raises(WorldWarning, match="BAD"):
        world.step_into(world.command(), 5, est.core)
