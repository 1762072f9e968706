"""C++ camera geometry: projection, corner Jacobian (eqs. 7-8), covariance (eq. 9), transport."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcnmpc import _core, vision
from pcnmpc.errors import ConfigError
from pcnmpc.sim import tags


def make_params(fov_h: float = math.pi / 2, w: int = 640, h: int = 480) -> _core.CameraParams:
    p = _core.CameraParams()
    p.fov_h, p.width, p.height, p.pixel_noise = fov_h, w, h, 0.7
    p.R_BC = Rotation.from_euler("xyz", [170, 10, -80], degrees=True).as_matrix()
    p.p_BC = np.array([0.03, -0.02, -0.05])
    return p


def exp_so3(theta: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(theta).as_matrix()


def log_so3(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A marker 0.5..3 m in front of the camera, facing it within 60 deg."""
    p = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 3.0)])
    tilt = Rotation.from_rotvec(rng.uniform(-1.0, 1.0, 3) * np.array([0.6, 0.6, 3.0]))
    facing = np.diag([1.0, -1.0, -1.0])  # marker z towards the camera
    return p, facing @ tilt.as_matrix()


def test_intrinsics_and_fov_edges() -> None:
    p = make_params(2.0, 640, 480)
    K = vision.intrinsics(p)
    assert K.f == pytest.approx(320.0 / math.tan(1.0))
    assert (K.cx, K.cy) == (320.0, 240.0)
    cam = _core.CameraModel(p)
    uv, _ = cam.project(np.array([0.0, 0.0, 2.0]))
    np.testing.assert_allclose(uv, [320.0, 240.0])
    # A point on the horizontal FoV edge lands on the image's right edge, the vertical one on the
    # bottom edge (square pixels: tan(fov_v / 2) = tan(fov_h / 2) h / w).
    uv, _ = cam.project(np.array([math.tan(1.0), 0.0, 1.0]))
    assert uv[0] == pytest.approx(640.0)
    uv, _ = cam.project(np.array([0.0, p.tan_half_v(), 1.0]))
    assert uv[1] == pytest.approx(480.0)
    assert cam.project(np.array([0.0, 0.0, -1.0])) is None
    assert vision.fovy_deg(p) == pytest.approx(math.degrees(2 * math.atan(math.tan(1.0) * 0.75)))


def test_corner_order_and_projection() -> None:
    p = make_params()
    cam = _core.CameraModel(p)
    s = 0.3
    np.testing.assert_allclose(_core.marker_corners(s).T, tags.corners_marker_frame(s))
    # Marker facing the camera, upright in the image: corner 0 bottom-left (u small, v large).
    status, c, _ = cam.project_marker(s, np.array([0.0, 0.0, 1.0]), np.diag([1.0, -1.0, -1.0]))
    assert status == _core.CameraStatus.ok
    c = c.reshape(4, 2)
    f = vision.intrinsics(p).f
    expected = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * 0.15 * f + [320.0, 240.0]
    np.testing.assert_allclose(c, expected)


def test_corner_jacobian_vs_finite_differences() -> None:
    rng = np.random.default_rng(3)
    cam = _core.CameraModel(make_params())
    s = 0.25
    h = 1e-6
    for _ in range(20):
        p, R = random_pose(rng)
        status, c0, J = cam.project_marker(s, p, R)
        assert status == _core.CameraStatus.ok
        J_fd = np.zeros((8, 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = h
            _, cp, _ = cam.project_marker(s, p + d[:3], R @ exp_so3(d[3:]))
            _, cm, _ = cam.project_marker(s, p - d[:3], R @ exp_so3(-d[3:]))
            J_fd[:, k] = (cp - cm) / (2 * h)
        np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-4 * np.abs(J).max())


def test_covariance_equals_eq9_and_is_symmetric() -> None:
    rng = np.random.default_rng(4)
    cam = _core.CameraModel(make_params())
    for _ in range(10):
        p, R = random_pose(rng)
        _, _, J = cam.project_marker(0.2, p, R)
        status, cov = cam.pose_covariance(0.2, 1.5, p, R)
        assert status == _core.CameraStatus.ok
        ref = 1.5**2 * np.linalg.inv(J.T @ J)
        np.testing.assert_allclose(cov, ref, rtol=1e-7, atol=1e-14)
        np.testing.assert_array_equal(cov, cov.T)
        assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_covariance_grows_with_distance_and_frontal_orientation() -> None:
    """Paper Sec. III-C: orientation uncertainty is largest for a centred, frontal marker."""
    cam = _core.CameraModel(make_params())
    facing = np.diag([1.0, -1.0, -1.0])
    _, near = cam.pose_covariance(0.2, 1.0, np.array([0, 0, 1.0]), facing)
    _, far = cam.pose_covariance(0.2, 1.0, np.array([0, 0, 2.0]), facing)
    assert np.trace(far[:3, :3]) > 4 * np.trace(near[:3, :3])
    tilted = facing @ exp_so3(np.array([0.6, 0.0, 0.0]))
    _, tilt = cam.pose_covariance(0.2, 1.0, np.array([0, 0, 1.0]), tilted)
    assert tilt[3, 3] < near[3, 3]


def test_body_transport_vs_finite_differences() -> None:
    """J_B_C of (p_C, theta_C) -> (p_B, theta_B) by finite differences; cov_B = J cov_C J^T."""
    rng = np.random.default_rng(5)
    params = make_params()
    cam = _core.CameraModel(params)
    p, R = random_pose(rng)
    pB, RB = cam.pose_to_body(p, R)
    np.testing.assert_allclose(pB, params.R_BC @ p + params.p_BC)
    np.testing.assert_allclose(RB, params.R_BC @ R)
    h = 1e-6
    J_fd = np.zeros((6, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        pp, Rp = cam.pose_to_body(p + d[:3], R @ exp_so3(d[3:]))
        pm, Rm = cam.pose_to_body(p - d[:3], R @ exp_so3(-d[3:]))
        yp = np.concatenate([pp - pB, log_so3(RB.T @ Rp)])
        ym = np.concatenate([pm - pB, log_so3(RB.T @ Rm)])
        J_fd[:, k] = (yp - ym) / (2 * h)
    _, cov_C = cam.pose_covariance(0.2, 1.0, p, R)
    cov_B, J = cam.covariance_to_body(cov_C)
    np.testing.assert_allclose(J, J_fd, atol=1e-8)
    np.testing.assert_allclose(cov_B, J_fd @ cov_C @ J_fd.T, rtol=1e-6, atol=1e-14)
    # Cross terms rotate with the position, the rotation block is unchanged.
    np.testing.assert_allclose(cov_B[3:, 3:], cov_C[3:, 3:])
    np.testing.assert_allclose(cov_B[:3, 3:], params.R_BC @ cov_C[:3, 3:], atol=1e-15)


def test_measure_and_batch() -> None:
    rng = np.random.default_rng(6)
    params = make_params()
    cam = _core.CameraModel(params)
    poses = [random_pose(rng) for _ in range(4)]
    P = np.array([p for p, _ in poses]).T
    Q = np.array([Rotation.from_matrix(R).as_quat(scalar_first=True) for _, R in poses]).T
    batch = cam.measure_batch(0.2, P, Q)
    assert len(batch) == 4
    for (p, R), m in zip(poses, batch, strict=True):
        single = cam.measure(0.2, p, R)
        assert m.status == single.status == _core.CameraStatus.ok
        np.testing.assert_allclose(m.p_BM, params.R_BC @ p + params.p_BC, atol=1e-12)
        R_BM = Rotation.from_quat(m.q_BM, scalar_first=True).as_matrix()
        np.testing.assert_allclose(R_BM, params.R_BC @ R, atol=1e-9)
        assert m.q_BM[0] >= 0
        np.testing.assert_allclose(m.cov_B, single.cov_B, rtol=1e-6, atol=1e-15)
        # sigma defaults to the platform's pixel noise
        _, cov = cam.pose_covariance(0.2, params.pixel_noise, p, R)
        np.testing.assert_allclose(m.cov_C, cov, rtol=1e-6, atol=1e-15)


def test_status_behind_degenerate_invalid() -> None:
    cam = _core.CameraModel(make_params())
    facing = np.diag([1.0, -1.0, -1.0])
    status, _ = cam.pose_covariance(0.2, 1.0, np.array([0, 0, -1.0]), facing)
    assert status == _core.CameraStatus.behind_camera
    # Straddling the image plane: one corner behind the camera.
    status, _ = cam.pose_covariance(0.2, 1.0, np.array([0, 0, 0.05]), facing @ exp_so3([1.4, 0, 0]))
    assert status == _core.CameraStatus.behind_camera
    # A vanishing marker (5 mm of image at 10^7 m) is degenerate. Note: an edge-on marker is not:
    # its corners lie at different depths and the first-order covariance is small, which is why
    # the front end gates on the view angle (PoseSettings.max_view_angle_deg).
    status, _ = cam.pose_covariance(0.2, 1.0, np.array([0, 0.0, 1e7]), facing)
    assert status == _core.CameraStatus.degenerate
    status, _ = cam.pose_covariance(0.2, 1.0, np.array([np.nan, 0, 1.0]), facing)
    assert status == _core.CameraStatus.invalid_input
    status, _ = cam.pose_covariance(0.2, 0.0, np.array([0, 0, 1.0]), facing)
    assert status == _core.CameraStatus.invalid_input
    m = cam.measure(-0.2, np.array([0, 0, 1.0]), facing)
    assert m.status == _core.CameraStatus.invalid_input


def test_bad_params_rejected() -> None:
    p = make_params()
    p.R_BC = np.diag([1.0, 1.0, -1.0])  # a reflection
    with pytest.raises(ValueError):
        _core.CameraModel(p)
    with pytest.raises(ConfigError, match="camera.R_BC"):
        vision.to_core_params(p)
    q = make_params()
    q.fov_h = 3.5
    with pytest.raises(ConfigError, match="camera.fov_h"):
        vision.intrinsics(q)
    with pytest.raises(ConfigError, match="camera.width"):
        vision.to_core_params(
            {
                "fov_h": 1.0,
                "width": 0,
                "height": 480,
                "pixel_noise": 1.0,
                "p_BC": [0, 0, 0],
                "R_BC": np.eye(3),
            }
        )
    with pytest.raises(ConfigError, match="camera.pixel_noise"):
        vision.to_core_params(
            {"fov_h": 1.0, "width": 64, "height": 48, "p_BC": [0, 0, 0], "R_BC": np.eye(3)}
        )
    with pytest.raises(ConfigError, match="camera.p_BC: missing"):
        vision.to_core_params({"fov_h": 1.0, "width": 64, "height": 48, "pixel_noise": 1.0})


def test_platform_config_camera_accepted(quadrotor) -> None:
    """pcnmpc.config's CameraConfig (position, resolution) converts field by field."""
    cfg = quadrotor.camera
    p = vision.to_core_params(cfg)
    np.testing.assert_array_equal(p.p_BC, cfg.position)
    np.testing.assert_array_equal(p.R_BC, cfg.R_BC)
    assert (p.width, p.height, p.fov_h) == (cfg.width, cfg.height, cfg.fov_h)
    assert p.pixel_noise == cfg.pixel_noise and p.rate == cfg.rate
    assert vision.intrinsics(cfg).f == pytest.approx(cfg.focal_px)
    assert vision.fovy_deg(cfg) == pytest.approx(cfg.fovy_deg)


def square_image(corners: np.ndarray, size: int, inner: float = 0.75, ss: int = 8) -> np.ndarray:
    """Anti-aliased image (area coverage, ss x ss supersampling) of a black square with a white
    core (the worst case of a tag's data bits), on white. Pixel (i, j) covers [i, i + 1)."""
    g = (np.arange(size * ss) + 0.5) / ss
    X, Y = np.meshgrid(g, g)
    e1, e2 = corners[1] - corners[0], corners[3] - corners[0]
    M = np.linalg.inv(np.column_stack([e1, e2]))
    uv = np.einsum("ij,jkl->ikl", M, np.stack([X - corners[0, 0], Y - corners[0, 1]]))
    inside = (uv >= 0).all(axis=0) & (uv <= 1).all(axis=0)
    w = 0.5 * (1 - inner)
    core = (uv >= w).all(axis=0) & (uv <= 1 - w).all(axis=0)
    black = inside & ~core
    cover = black.reshape(size, ss, size, ss).mean(axis=(1, 3))
    return np.round(255.0 * (1.0 - cover)).astype(np.uint8)


def test_refine_tag_corners_on_synthetic_edges() -> None:
    rng = np.random.default_rng(8)
    for side in (24.0, 60.0):
        a = rng.uniform(0, 2 * math.pi)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        half = 0.5 * side * np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]])  # BL, BR, TR, TL
        truth = np.array([60.3, 57.8]) + half @ R.T
        img = square_image(truth, 120)
        start = truth + rng.uniform(-0.4, 0.4, (4, 2))
        out, moved = _core.refine_tag_corners(img, start)
        assert moved == 4
        err = np.linalg.norm(out - truth, axis=1)
        assert err.max() < 0.06, (side, err)
        assert err.max() < 0.3 * np.linalg.norm(start - truth, axis=1).max()
    # A tag too small to refine is left alone; a shift beyond max_shift_px is refused.
    tiny = np.array([[10.0, 14.0], [14.0, 14.0], [14.0, 10.0], [10.0, 10.0]])
    out, moved = _core.refine_tag_corners(np.full((30, 30), 255, np.uint8), tiny)
    assert moved == 0
    np.testing.assert_array_equal(out, tiny)
    out, moved = _core.refine_tag_corners(img, truth + 3.0, 0.5)
    assert moved == 0
