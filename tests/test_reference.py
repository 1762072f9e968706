"""Waypoint reference generator: passes the waypoints, C2 (position, velocity, acceleration
continuous), consistent derivatives, no overshoot, holds outside the waypoint times."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.control.reference import WaypointTrajectory


@pytest.fixture
def traj():
    return WaypointTrajectory(
        [0.0, 2.0, 3.5, 6.0],
        [[0, 0, 1], [1, 0.5, 1.2], [2, 0.5, 1.0], [2, -1, 1.5]],
        yaw_deg=[0, 90, None, -170],
    )


def test_passes_waypoints_and_holds_outside(traj):
    s = traj.sample(traj.times)
    assert np.allclose(s.position, traj.positions)
    assert np.allclose(s.velocity[[0, -1]], 0.0)
    before, after = traj.sample([-1.0]), traj.sample([10.0])
    assert np.allclose(before.position, traj.positions[0])
    assert np.allclose(after.position, traj.positions[-1])
    assert np.allclose(after.velocity, 0) and np.allclose(after.acceleration, 0)
    assert np.degrees(s.yaw[1]) == pytest.approx(90.0)
    # a waypoint without yaw keeps the previous one; yaw unwrapped (-170 deg reached from +90)
    assert np.degrees(s.yaw[2]) == pytest.approx(90.0)
    assert np.degrees(s.yaw[3]) == pytest.approx(190.0)


def test_derivatives_match_finite_differences(traj):
    t = np.linspace(-0.5, 6.5, 701)
    h = 1e-6
    s, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    assert np.abs((sp.position - sm.position) / (2 * h) - s.velocity).max() < 1e-6
    assert np.abs((sp.velocity - sm.velocity) / (2 * h) - s.acceleration).max() < 1e-5
    assert np.abs((sp.yaw - sm.yaw) / (2 * h) - s.yaw_rate).max() < 1e-6


def test_continuous_up_to_acceleration(traj):
    for tk in traj.times:
        a, b = traj.sample([tk - 1e-9]), traj.sample([tk + 1e-9])
        for f in ("position", "velocity", "acceleration"):
            assert np.abs(getattr(a, f) - getattr(b, f)).max() < 1e-6, (tk, f)


def test_no_overshoot_between_monotone_waypoints():
    traj = WaypointTrajectory([0, 1, 2, 3], [[0, 0, 0], [1, 0, 0], [3, 0, 0], [3, 0, 0]])
    x = traj.sample(np.linspace(0, 3, 3001)).position[:, 0]
    assert np.all(np.diff(x) >= -1e-12) and x.max() <= 3 + 1e-12


def test_call_returns_position_velocity_yaw_and_validates():
    traj = WaypointTrajectory([0, 5], [[0, 0, 1], [2, 0, 1]])
    p, v, yaw = traj(np.array([0.0, 2.5, 5.0]))
    assert p.shape == (3, 3) and v.shape == (3, 3) and yaw.shape == (3,)
    assert p[1, 0] == pytest.approx(1.0) and v[1, 0] > 0
    with pytest.raises(ValueError, match="increasing"):
        WaypointTrajectory([0, 0], [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="shape|positions"):
        WaypointTrajectory([0, 1], [[0, 0], [1, 0]])
    single = WaypointTrajectory([0.0], [[1, 2, 3]])
    assert np.allclose(single(np.array([5.0]))[0], [[1, 2, 3]])


def test_from_scenario_waypoints():
    traj = WaypointTrajectory.from_waypoints(
        [{"t": 0.0, "position": [0, 0, 1]}, {"t": 4.0, "position": [2, 0, 1], "yaw_deg": 45}]
    )
    assert np.degrees(traj.sample([4.0]).yaw[0]) == pytest.approx(45.0)


def _hermite_numpy(T, Yk, Vk, tt):
    """The segments written out in numpy, term by term (the reference for the C++ sampler)."""
    n, d = tt.size, Yk.shape[1]
    Y, V, A = np.empty((n, d)), np.zeros((n, d)), np.zeros((n, d))
    for j, t in enumerate(tt):
        if T.size == 1 or t <= T[0]:
            Y[j] = Yk[0]
            continue
        if t >= T[-1]:
            Y[j] = Yk[-1]
            continue
        i = int(np.searchsorted(T, t, side="right") - 1)
        h = T[i + 1] - T[i]
        s = (t - T[i]) / h
        y0, y1, v0, v1 = Yk[i], Yk[i + 1], Vk[i] * h, Vk[i + 1] * h
        h00, h10, h11 = (
            1 - 10 * s**3 + 15 * s**4 - 6 * s**5,
            s - 6 * s**3 + 8 * s**4 - 3 * s**5,
            (-4 * s**3 + 7 * s**4 - 3 * s**5),
        )
        Y[j] = h00 * y0 + h10 * v0 + (1 - h00) * y1 + h11 * v1
        d00, d10, d11 = (
            -30 * s**2 + 60 * s**3 - 30 * s**4,
            1 - 18 * s**2 + 32 * s**3 - 15 * s**4,
            -12 * s**2 + 28 * s**3 - 15 * s**4,
        )
        V[j] = (d00 * (y0 - y1) + d10 * v0 + d11 * v1) / h
        a00, a10, a11 = (
            -60 * s + 180 * s**2 - 120 * s**3,
            -36 * s + 96 * s**2 - 60 * s**3,
            (-24 * s + 84 * s**2 - 60 * s**3),
        )
        A[j] = (a00 * (y0 - y1) + a10 * v0 + a11 * v1) / h**2
    return Y, V, A


def test_cpp_sampler_matches_the_segments_written_out():
    rng = np.random.default_rng(3)
    for _ in range(200):
        k = int(rng.integers(1, 7))
        t = np.cumsum(rng.uniform(0.1, 3.0, k))
        traj = WaypointTrajectory(t, rng.normal(size=(k, 3)), rng.uniform(-180, 180, k))
        tt = np.concatenate([rng.uniform(t[0] - 1, t[-1] + 1, 30), t])
        s = traj.sample(tt)
        Y, V, A = _hermite_numpy(traj.times, traj._y, traj._v, tt)
        scale = 1.0 + np.abs(A).max()
        np.testing.assert_allclose(s.position, Y[:, :3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.yaw, Y[:, 3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.velocity, V[:, :3], rtol=0, atol=1e-11)
        np.testing.assert_allclose(s.yaw_rate, V[:, 3], rtol=0, atol=1e-11)
        np.testing.assert_allclose(s.acceleration, A[:, :3], rtol=0, atol=1e-12 * scale)
    with pytest.raises(ValueError, match="hermite_sample"):
        _core.hermite_sample(np.zeros(2), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(4))
