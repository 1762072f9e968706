"""Perception terms of the N-MPC (paper Sec. IV): visibility (eq. 15 + in-front factor), visible
count (eq. 14a), bearing residual of the perception cost (eq. 18), all with Jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core

from conftest import central_diff


def expm_so3(w):
    a = np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(a) / a * K + (1 - np.cos(a)) / a**2 * K @ K


def random_rotation(rng):
    return expm_so3(rng.normal(size=3))


@pytest.fixture
def cam(quadrotor):
    return _core.CameraGeometry(quadrotor.params().camera)


@pytest.fixture
def vis():
    return _core.VisibilitySettings()


def pose_fd(f, R, p, h=1e-6):
    """Central differences w.r.t. [dp (world), dtheta (local: R Exp(dtheta))]."""
    cols = []
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        fp = np.atleast_1d(f(R @ expm_so3(e[3:]), p + e[:3]))
        fm = np.atleast_1d(f(R @ expm_so3(-e[3:]), p - e[:3]))
        cols.append((fp - fm) / (2 * h))
    return np.stack(cols, axis=-1)


def test_camera_frame_is_the_platform_mount(quadrotor, cam):
    # look: down: optical axis = -z_B; a point straight below the vehicle is on the axis.
    c, _ = _core.camera_point(cam, np.eye(3), np.array([0, 0, 1.0]), np.zeros(3))
    assert np.allclose(c[:2], 0) and c[2] == pytest.approx(1.0 + quadrotor.camera.position[2])
    # body forward (+x_B) is image up (-y_C)
    c, _ = _core.camera_point(cam, np.eye(3), np.array([0, 0, 1.0]), np.array([0.3, 0, 0]))
    assert c[1] < 0 and abs(c[0]) < 1e-12


def test_visibility_values(cam, vis):
    centre = _core.visibility(cam, vis, np.array([0, 0, 1.0]))[0]
    assert centre > 0.99
    behind = _core.visibility(cam, vis, np.array([0.0, 0.0, -1.0]))[0]
    assert behind < 1e-6
    # the paper's product alone would say 1 behind the camera: our in-front factor removes it
    for c in ([0.1, 0.1, -0.5], [0.0, 0.0, -1e-9], [0.0, 0.0, 0.0], [2.0, 0.0, -0.01]):
        assert _core.visibility(cam, vis, np.array(c))[0] < 1e-2
    outside = _core.visibility(cam, vis, np.array([1.3 * cam.H, 0, 1.0]))[0]
    assert outside < 1e-6
    at_edge = _core.visibility(cam, vis, np.array([cam.H * 2.0, 0, 2.0]))[0]
    assert at_edge == pytest.approx(0.5, abs=1e-3)


def test_visibility_jacobian_fd_including_edges_and_cz_zero(cam, vis):
    rng = np.random.default_rng(0)
    pts = [rng.normal(size=3) * [1, 1, 1] + [0, 0, 1] for _ in range(200)]
    # near the FoV edges, the corners, and around cz = 0 (front and back)
    for z in (0.3, 1.0, 3.0):
        pts += [np.array([cam.H * z + d, 0.1, z]) for d in (-0.01, -0.002, 0.0, 0.002, 0.01)]
        pts += [np.array([0.2, -cam.V * z + d, z]) for d in (-0.01, 0.0, 0.01)]
        pts += [np.array([cam.H * z, cam.V * z, z])]
    pts += [
        np.array([x, y, z])
        for x in (-0.3, 0.0, 0.05)
        for y in (0.0, 0.2)
        for z in (-0.05, -1e-3, 0.0, 1e-3, 0.02, 0.05, 0.1, 0.15)
    ]
    worst = 0.0
    for c in pts:
        xi, J = _core.visibility(cam, vis, c)
        assert np.isfinite(xi) and np.all(np.isfinite(J))
        assert 0.0 <= xi <= 1.0
        Jfd = central_diff(lambda z: _core.visibility(cam, vis, z)[0], c, h=1e-7)[0]
        err = np.abs(J - Jfd).max() / max(1.0, np.abs(Jfd).max())
        worst = max(worst, err)
    assert worst < 1e-5


def test_visibility_gradient_bounded_near_and_behind_camera(cam, vis):
    # Nothing explodes near cz = 0 or behind: the depth floor bounds cx / cz.
    rng = np.random.default_rng(1)
    biggest = 0.0
    for _ in range(2000):
        c = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.5, 0.08, 1)])
        _, J = _core.visibility(cam, vis, c)
        biggest = max(biggest, np.abs(J).max())
    # bounded by nu H / depth_floor times a small in-front factor (about 1e2), not 1e6
    assert biggest < 1e3


def test_facing_factor_jacobians(cam, vis):
    rng = np.random.default_rng(2)
    for _ in range(100):
        c = rng.normal(size=3) + [0, 0, 1.5]
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        xi, Jc, Jn = _core.visibility_facing(cam, vis, c, n)
        assert np.isfinite(xi)
        Jc_fd = central_diff(lambda z: _core.visibility_facing(cam, vis, z, n)[0], c)[0]
        Jn_fd = central_diff(lambda z: _core.visibility_facing(cam, vis, c, z)[0], n)[0]
        assert np.abs(Jc - Jc_fd).max() < 1e-6 * max(1, np.abs(Jc_fd).max())
        assert np.abs(Jn - Jn_fd).max() < 1e-6 * max(1, np.abs(Jn_fd).max())
    # a tag facing the camera is visible, one seen from its back is not
    c = np.array([0, 0, 1.0])
    assert _core.visibility_facing(cam, vis, c, np.array([0, 0, -1.0]))[0] > 0.99
    assert _core.visibility_facing(cam, vis, c, np.array([0, 0, 1.0]))[0] < 1e-4


def test_camera_point_jacobian(cam):
    rng = np.random.default_rng(3)
    for _ in range(20):
        R, p, pm = random_rotation(rng), rng.normal(size=3), rng.normal(size=3)
        c, J = _core.camera_point(cam, R, p, pm)
        expected = cam.R_BC.T @ (R.T @ (pm - p) - cam.p_BC)
        assert np.allclose(c, expected)
        Jfd = pose_fd(lambda RR, pp: _core.camera_point(cam, RR, pp, pm)[0], R, p)
        assert np.abs(J - Jfd).max() < 1e-7


def test_bearing_residual_and_jacobian():
    rng = np.random.default_rng(4)
    w = 3.7
    for _ in range(50):
        c = rng.normal(size=3) * rng.uniform(0.05, 5)
        r, J = _core.bearing_residual(c, w)
        b = c / np.linalg.norm(c)
        # |r|^2 = w (1 - cos beta), beta between the bearing and the optical axis (eq. 18)
        assert r @ r == pytest.approx(w * (1 - b[2]), rel=1e-5, abs=1e-9)
        Jfd = central_diff(lambda z: _core.bearing_residual(z, w)[0], c)
        assert np.abs(J - Jfd).max() < 1e-6 * max(1, np.abs(Jfd).max())
    # at (and near) the optical centre: finite
    for c in (np.zeros(3), np.array([0, 0, 1e-9]), np.array([1e-5, 0, -1e-5])):
        r, J = _core.bearing_residual(c, w)
        assert np.all(np.isfinite(r)) and np.all(np.isfinite(J))


def grid_markers(n_side=4, spacing=0.6, z=0.0):
    xs = (np.arange(n_side) - (n_side - 1) / 2) * spacing
    return np.array([[x, y, z] for x in xs for y in xs]).T


def test_visible_count_and_bearings_jacobians_on_poses(cam, vis):
    rng = np.random.default_rng(5)
    mk = _core.MarkerSet(64)
    P = grid_markers(8, 0.4)
    normals = np.tile([[0.0], [0.0], [1.0]], (1, P.shape[1]))
    lambdas = rng.uniform(0.1, 1.0, P.shape[1])
    for with_normals in (False, True):
        mk.set(P, lambdas, normals if with_normals else np.zeros((3, 0)))
        for _ in range(15):
            R = expm_so3(rng.normal(size=3) * 0.4)
            p = np.array([*rng.uniform(-1, 1, 2), rng.uniform(0.5, 2.0)])
            n, Jn = _core.visible_count(cam, vis, mk, R, p)
            Jfd = pose_fd(lambda RR, pp: _core.visible_count(cam, vis, mk, RR, pp)[0], R, p, h=1e-7)
            assert np.abs(Jn - Jfd[0]).max() < 1e-5 * max(1.0, np.abs(Jfd).max())
            r, Jr = _core.bearing_residuals(cam, mk, 2.0, R, p)
            Jrfd = pose_fd(lambda RR, pp: _core.bearing_residuals(cam, mk, 2.0, RR, pp)[0], R, p)
            assert np.abs(Jr - Jrfd).max() < 1e-6


def brute_force_inside(cam, c):
    return c[2] > 0 and abs(c[0] / c[2]) <= cam.H and abs(c[1] / c[2]) <= cam.V


def test_visible_count_matches_brute_force_outside_edge_band(cam, vis):
    """Sum of sigmoids vs the Boolean count of eq. 14b, except within a band of the FoV edges set by
    nu (and of the depth transition set by nu_z)."""
    rng = np.random.default_rng(6)
    band = 8.0 / vis.nu  # sig(8) > 0.9996
    checked = 0
    for _ in range(300):
        R = expm_so3(rng.normal(size=3) * 0.6)
        p = np.array([*rng.uniform(-2, 2, 2), rng.uniform(0.3, 3.0)])
        P = rng.uniform([-3, -3, -0.5], [3, 3, 0.5], size=(12, 3)).T
        Rc = cam.R_BC.T @ R.T
        C = Rc @ (P - p[:, None]) - (cam.R_BC.T @ cam.p_BC)[:, None]
        near_edge = False
        for c in C.T:
            if abs(c[2]) < 0.3 or (
                c[2] > 0
                and (abs(abs(c[0] / c[2]) - cam.H) < band or abs(abs(c[1] / c[2]) - cam.V) < band)
            ):
                near_edge = True
        if near_edge:
            continue
        mk = _core.MarkerSet(16)
        mk.set(P)
        n, _ = _core.visible_count(cam, vis, mk, R, p)
        truth = sum(brute_force_inside(cam, c) for c in C.T)
        assert n == pytest.approx(truth, abs=0.01)
        checked += 1
    assert checked > 30


def test_marker_set_capacity_and_lambdas():
    mk = _core.MarkerSet(4)
    with pytest.raises(ValueError, match="capacity"):
        mk.set(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="lambdas"):
        mk.set(np.zeros((3, 2)), np.ones(3))
    mk.set(np.zeros((3, 3)))
    assert np.allclose(mk.lambdas, 1.0)
    mk.set_lambdas_from_traces(np.array([0.0, 1.0, 100.0]), 2.0)
    assert mk.lambdas == pytest.approx([1.0, np.exp(-2.0), 0.0], abs=1e-12)


@pytest.fixture
def shrunk():
    v = _core.VisibilitySettings()
    v.margin, v.marker_radius = 0.03, 0.18
    return v


def shrunk_inside(cam, v, c):
    """Eq. 14b with the FoV shrunk by margin + marker_radius / depth (the whole tag inside)."""
    if c[2] <= v.z_min:
        return False
    s = v.margin + v.marker_radius / c[2]
    return abs(c[0] / c[2]) <= cam.H - s and abs(c[1] / c[2]) <= cam.V - s


def test_shrunk_fov_visibility_is_one_half_at_the_shrunk_edge_with_fd_jacobian(cam, shrunk):
    for z in (0.5, 1.0, 2.5):
        edge = (cam.H - shrunk.margin - shrunk.marker_radius / z) * z
        # (the depth floor moves the edge by < 1e-3 tan units at these depths)
        assert _core.visibility(cam, shrunk, np.array([edge, 0.0, z]))[0] == pytest.approx(
            0.5, abs=0.02
        )
    rng = np.random.default_rng(7)
    for _ in range(200):
        c = rng.normal(size=3) * [0.8, 0.8, 0.5] + [0, 0, 1.2]
        xi, J = _core.visibility(cam, shrunk, c)
        Jfd = central_diff(lambda z: _core.visibility(cam, shrunk, z)[0], c, h=1e-7)[0]
        assert np.abs(J - Jfd).max() < 1e-5 * max(1.0, np.abs(Jfd).max())


def test_margin_jacobians_fd_including_edges_corners_and_behind(cam, vis, shrunk):
    rng = np.random.default_rng(8)
    pts = [rng.normal(size=3) + [0, 0, 1] for _ in range(200)]
    for z in (0.3, 1.0, 3.0):
        pts += [np.array([cam.H * z + d, 0.1, z]) for d in (-0.01, 0.0, 0.01)]
        pts += [np.array([cam.H * z, cam.V * z, z]), np.array([0.0, 0.0, z])]
    pts += [np.array([0.1, 0.2, z]) for z in (-0.5, -1e-3, 0.0, 1e-3, 0.05, 0.1, 0.15)]
    for v in (vis, shrunk):
        for c in pts:
            g, J = _core.visibility_margin(cam, v, c)
            assert np.isfinite(g) and np.all(np.isfinite(J))
            Jfd = central_diff(lambda z, v=v: _core.visibility_margin(cam, v, z)[0], c, h=1e-7)[0]
            assert np.abs(J - Jfd).max() < 1e-5 * max(1.0, np.abs(Jfd).max()), c
        for _ in range(50):
            c = rng.normal(size=3) + [0, 0, 1.5]
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            g, Jc, Jn = _core.visibility_margin_facing(cam, v, c, n)
            Jc_fd = central_diff(lambda z, v=v: _core.visibility_margin_facing(cam, v, z, n)[0], c)
            Jn_fd = central_diff(lambda z, v=v: _core.visibility_margin_facing(cam, v, c, z)[0], n)
            assert np.abs(Jc - Jc_fd[0]).max() < 1e-6 * max(1, np.abs(Jc_fd).max())
            assert np.abs(Jn - Jn_fd[0]).max() < 1e-6 * max(1, np.abs(Jn_fd).max())


def test_margin_is_the_signed_distance_to_the_shrunk_fov_edge(cam, shrunk):
    """Inside: the distance (tan units) to the nearest edge; its sign is eq. 14b on the shrunk FoV
    away from the corners (where the smooth minimum is lower by at most log(3) / sharpness)."""
    z = 1.5
    s = shrunk.margin + shrunk.marker_radius / z
    for x in (0.0, 0.3, 0.6, 0.9, 1.2):  # along the image x axis, y at the centre
        g = _core.visibility_margin(cam, shrunk, np.array([x * z, 0.0, z]))[0]
        assert g == pytest.approx(cam.H - s - x, abs=np.log(3) / shrunk.margin_sharpness + 2e-3)
    rng = np.random.default_rng(9)
    checked = 0
    for _ in range(2000):
        c = np.array([*rng.uniform(-2, 2, 2), rng.uniform(0.3, 2.0)])
        g = _core.visibility_margin(cam, shrunk, c)[0]
        if abs(g) < 0.05:
            continue
        assert (g > 0) == shrunk_inside(cam, shrunk, c), c
        checked += 1
    assert checked > 1000
    # behind the camera: very negative, finite
    g, J = _core.visibility_margin(cam, shrunk, np.array([0.1, 0.0, -0.5]))
    assert g < -1.0 and np.all(np.isfinite(J))


def test_marker_margin_pose_jacobian(cam, shrunk):
    rng = np.random.default_rng(10)
    mk = _core.MarkerSet(16)
    P = grid_markers(3, 0.5)
    for normals in (np.zeros((3, 0)), np.tile([[0.0], [0.0], [1.0]], (1, P.shape[1]))):
        mk.set(P, np.ones(P.shape[1]), normals)
        for _ in range(10):
            R = expm_so3(rng.normal(size=3) * 0.4)
            p = np.array([*rng.uniform(-1, 1, 2), rng.uniform(0.5, 2.0)])
            for i in range(P.shape[1]):
                g, J = _core.marker_margin(cam, shrunk, mk, i, R, p)
                Jfd = pose_fd(
                    lambda RR, pp, i=i: _core.marker_margin(cam, shrunk, mk, i, RR, pp)[0], R, p
                )
                assert np.abs(J - Jfd[0]).max() < 1e-6 * max(1.0, np.abs(Jfd).max())
    with pytest.raises(IndexError):
        _core.marker_margin(cam, shrunk, mk, P.shape[1], np.eye(3), np.zeros(3))
