"""C++ platform model: allocation, dynamics (paper eq. 2), RK4 sensitivities, hover."""

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.config import load_platform

from conftest import PLATFORM_FILES, central_diff


def random_state(rng, np_, unit_quat=True):
    q = rng.normal(size=4)
    if unit_quat:
        q /= np.linalg.norm(q)
    return np.concatenate(
        [rng.normal(size=3), q, rng.normal(size=3), rng.normal(size=3), rng.uniform(0.5, 5, np_)]
    )


def rel_err(A, B):
    return np.abs(A - B).max() / max(1.0, np.abs(B).max())


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_dynamics_jacobians_match_finite_differences(path):
    plat = load_platform(path)
    m = plat.model()
    rng = np.random.default_rng(1)
    for unit in (True, False):
        x = random_state(rng, m.nu, unit)
        u = rng.normal(size=m.nu)
        _, Jx, Ju = m.dynamics(x, u)
        assert rel_err(Jx, central_diff(lambda z: m.dynamics(z, u)[0], x)) < 1e-7
        assert rel_err(Ju, central_diff(lambda z: m.dynamics(x, z)[0], u)) < 1e-7


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_rk4_sensitivities_match_finite_differences(path):
    plat = load_platform(path)
    m = plat.model()
    data = _core.PlatformData(m)
    rng = np.random.default_rng(2)
    for dt in (0.001, 0.08):
        x = random_state(rng, m.nu)
        u = rng.normal(size=m.nu) * 10
        _, Jx, Ju = m.rk4(data, x, u, dt)
        Jx_fd = central_diff(lambda z: m.rk4(data, z, u, dt)[0], x)
        Ju_fd = central_diff(lambda z: m.rk4(data, x, z, dt)[0], u)
        assert rel_err(Jx, Jx_fd) < 1e-6
        assert rel_err(Ju, Ju_fd) < 1e-6


@pytest.mark.parametrize("n", [4, 5, 6, 8])
def test_rk4_tangent_sensitivities_match_finite_differences(n):
    """rk4_tangent: d rk4(x (+) dx, u) / d dx with q (+) dtheta = q Exp(dtheta) (fixed sizes for np
    4, 6, 8, dynamic for 5), and the same step and J_next_u as rk4."""
    from pcnmpc.rotations import quat_multiply

    m = _ring_platform(n)
    data = _core.PlatformData(m)
    rng = np.random.default_rng(10 + n)

    def plus(x, dx):
        th = dx[3:6]
        a = np.linalg.norm(th)
        e = np.concatenate([[np.cos(a / 2)], np.sinc(a / (2 * np.pi)) * th / 2])
        return np.concatenate([x[:3] + dx[:3], quat_multiply(x[3:7], e), x[7:] + dx[6:]])

    for dt in (0.001, 0.08):
        x = random_state(rng, n)
        u = rng.normal(size=n) * 10
        xn, Jdx, Ju = m.rk4_tangent(data, x, u, dt)
        ref = m.rk4(data, x, u, dt)
        np.testing.assert_array_equal(xn, ref[0])
        np.testing.assert_allclose(Ju, ref[2], rtol=0, atol=1e-14 * np.abs(ref[2]).max())
        Jfd = central_diff(
            lambda d, x=x, u=u, dt=dt: m.rk4(data, plus(x, d), u, dt)[0], np.zeros(m.nx - 1)
        )
        assert Jdx.shape == (m.nx, m.nx - 1)
        assert rel_err(Jdx, Jfd) < 1e-6


def test_rk4_is_fourth_order(quadrotor):
    m = quadrotor.model()
    data = _core.PlatformData(m)
    rng = np.random.default_rng(3)
    x0 = random_state(rng, m.nu)
    x0[10:13] *= 0.5
    u = rng.normal(size=m.nu)

    def integrate(n):
        x = x0.copy()
        for _ in range(n):
            x = m.rk4(data, x, u, 0.4 / n)[0]
        return x

    ref = integrate(512)
    e1 = np.linalg.norm(integrate(8) - ref)
    e2 = np.linalg.norm(integrate(16) - ref)
    assert 12.0 < e1 / e2 < 20.0  # 2^4 = 16


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_hover_thrusts_balance_weight_with_zero_moment(path):
    plat = load_platform(path)
    m = plat.model()
    g = plat.hover_thrusts()
    assert np.all(g >= plat.thrust.min) and np.all(g <= plat.thrust.max)
    np.testing.assert_allclose(m.Gf @ g, [0, 0, plat.mass * 9.81], atol=1e-9)
    np.testing.assert_allclose(m.Gt @ g, 0.0, atol=1e-9)
    x = np.concatenate([[0, 0, 1], [1, 0, 0, 0], np.zeros(6), g])
    xdot = m.dynamics(x, np.zeros(m.nu))[0]
    np.testing.assert_allclose(xdot, 0.0, atol=1e-9)


def test_quadrotor_yaw_moment_follows_spin(quadrotor):
    """Spin +1 (counter-clockwise about d_i) drags the body clockwise: negative yaw moment."""
    m = quadrotor.model()
    spins = np.array([p.spin for p in quadrotor.propellers])
    c = quadrotor.drag_coefficient
    for i in range(4):
        assert m.Gt[2, i] == pytest.approx(-spins[i] * c)
    # Speeding up the counter-clockwise pair yaws the vehicle clockwise, and the opposite for the other.
    g = quadrotor.hover_thrusts() + 0.3 * (spins > 0)
    assert (m.Gt @ g)[2] < 0
    g = quadrotor.hover_thrusts() + 0.3 * (spins < 0)
    assert (m.Gt @ g)[2] > 0
    # Flipping every spin flips the yaw moment.
    flipped = quadrotor.params()
    flipped.spins = -flipped.spins
    assert np.allclose(_core.Platform(flipped).Gt[2], -m.Gt[2])


def test_allocation_ranks(quadrotor, hexarotor):
    assert quadrotor.allocation_rank() == 4
    assert hexarotor.allocation_rank() == 6


def test_generic_platforms_load():
    """Any np >= 4 and any controllable geometry: an octorotor and a tilted quadrotor."""
    base = {
        "mass": 2.0,
        "inertia": [0.05, 0.05, 0.09],
        "drag_coefficient": 0.02,
        "thrust": {"min": 0.0, "max": 8.0, "rate_min": -50, "rate_max": 50},
    }
    octo = dict(
        base,
        name="octo",
        propellers=[
            {"position": [0.4 * np.cos(a), 0.4 * np.sin(a), 0.0], "direction": [0, 0, 1], "spin": s}
            for a, s in zip(np.linspace(0, 2 * np.pi, 8, endpoint=False), [1, -1] * 4, strict=True)
        ],
    )
    cfg = load_platform(octo)
    assert cfg.num_propellers == 8 and cfg.allocation_rank() == 4
    tilted4 = dict(
        base,
        name="tilted4",
        propellers=[
            {
                "position": [0.3 * np.cos(a), 0.3 * np.sin(a), 0.0],
                "tilt_deg": 15,
                "tilt_azimuth_deg": float(np.degrees(a) + 90 * s),
                "spin": s,
            }
            for a, s in zip(np.linspace(0, 2 * np.pi, 4, endpoint=False), [1, -1] * 2, strict=True)
        ],
    )
    cfg = load_platform(tilted4)
    assert cfg.allocation_rank() >= 4
    np.testing.assert_allclose(cfg.model().Gt @ cfg.hover_thrusts(), 0.0, atol=1e-8)


def test_hover_infeasible_detected():
    cfg = load_platform(PLATFORM_FILES[0])
    params = cfg.params()
    params.thrust_max = 2.0  # 4 x 2 N < 9.81 N
    check = _core.Platform(params).check()
    assert not check.ok and "hover infeasible" in check.message


def test_true_visible_log_matches_single_evaluations():
    from pcnmpc.loop.metrics import true_visible, true_visible_log

    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = rng.normal(size=(50, 3)) + [0, 0, 1.5]
    markers = rng.uniform(-2, 2, size=(12, 3)) * [1, 1, 0]
    R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    args = (np.array([0, 0, -0.05]), R_BC, 1.0, 0.75)
    mask = true_visible_log(p, q, *args, markers)
    for i in range(50):
        np.testing.assert_array_equal(mask[i], true_visible(p[i], q[i], *args, markers))
    assert 0 < mask.sum() < mask.size


def test_quat_multiply_is_the_hamilton_product():
    from pcnmpc.rotations import quat_multiply, quat_to_matrix

    rng = np.random.default_rng(6)
    a, b = rng.normal(size=4), rng.normal(size=4)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    np.testing.assert_allclose(
        quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12
    )
    np.testing.assert_allclose(quat_multiply([1, 0, 0, 0], b), b)


def _ring_platform(n: int, *, hover: bool = False) -> _core.Platform:
    """n propellers on a ring, alternating spins, tilted a little (a generic, not a bundled one):
    tangentially; with ``hover``, outwards for even n and not at all for odd n, so that it can
    hover (a controller needs it), with thrust-rate limits."""
    p = _core.PlatformParams()
    p.mass = 1.5
    p.inertia = np.diag([0.02, 0.025, 0.04])
    p.drag_coefficient = 0.016
    a = 2 * np.pi * np.arange(n) / n
    p.positions = np.vstack([0.25 * np.cos(a), 0.25 * np.sin(a), np.zeros(n)])
    if hover:
        tilt = 0.1 if n % 2 == 0 else 0.0
        d = np.vstack([tilt * np.cos(a), tilt * np.sin(a), np.ones(n)])
    else:
        d = np.vstack([0.1 * np.sin(a), -0.1 * np.cos(a), np.ones(n)])
    p.directions = d / np.linalg.norm(d, axis=0)
    p.spins = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    p.thrust_min, p.thrust_max = 0.0, 10.0
    if hover:
        p.rate_min, p.rate_max = -50.0, 50.0
    return _core.Platform(p)


@pytest.mark.parametrize("n", [4, 5, 6, 8])
def test_fixed_size_rk4_equals_the_dynamic_one(n):
    """rk4 takes fixed sizes for np 4, 6, 8 (other np: the dynamic path): same step, same
    sensitivities, on and off the unit sphere."""
    m = _ring_platform(n)
    data = _core.PlatformData(m)
    rng = np.random.default_rng(n)
    for unit, dt in ((True, 0.08), (False, 0.02)):
        x = random_state(rng, n, unit)
        u = rng.normal(size=n) * 10
        fixed = m.rk4(data, x, u, dt)
        dyn = m._rk4_generic(data, x, u, dt)
        for a, b in zip(fixed, dyn, strict=True):
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
        Jx_fd = central_diff(lambda z, u=u: m.rk4(data, z, u, dt)[0], x)
        assert rel_err(fixed[1], Jx_fd) < 1e-6
