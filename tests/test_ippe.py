"""IPPE for squares in C++ (Collins and Bartoli 2014) against OpenCV's SOLVEPNP_IPPE_SQUARE."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.sim import tags
from pcnmpc.vision.intrinsics import intrinsics, to_core_params


@pytest.fixture(scope="module")
def camera(quadrotor):
    params = to_core_params(quadrotor.camera)
    return _core.CameraModel(params).intrinsics, intrinsics(params).matrix


def _random_view(rng: np.random.Generator, K: np.ndarray, size: float, min_tilt_deg: float = 0.0):
    """A tag facing the camera at 0-70 deg incidence, 0.4-6 m away, anywhere in the image, at
    least 8 px per side: (R_CM, p_CM, corners (4, 2) in AprilTag order)."""
    while True:
        z = rng.uniform(0.4, 6.0)
        u, v = rng.uniform(0.1, 0.9) * 2 * K[0, 2], rng.uniform(0.1, 0.9) * 2 * K[1, 2]
        p = z * np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        tilt = math.radians(rng.uniform(min_tilt_deg, 70.0))
        az, spin = rng.uniform(0, 2 * math.pi), rng.uniform(-math.pi, math.pi)
        R_tilt = cv2.Rodrigues(np.array([math.cos(az), math.sin(az), 0.0]) * tilt)[0]
        R_spin = cv2.Rodrigues(np.array([0.0, 0.0, spin]))[0]
        R_flip = cv2.Rodrigues(np.array([math.pi, 0.0, 0.0]))[0]  # z_M towards the camera
        R = _ray_rotation(p) @ R_flip @ R_tilt @ R_spin
        X = (R @ tags.corners_marker_frame(size).T).T + p
        if np.all(X[:, 2] > 0.05):
            c = K[0, 0] * X[:, :2] / X[:, 2:] + K[:2, 2]
            if np.linalg.norm(c - c[[1, 2, 3, 0]], axis=1).min() > 8.0:
                return R, p, c


def _ray_rotation(p: np.ndarray) -> np.ndarray:
    z = p / np.linalg.norm(p)
    axis = np.cross([0.0, 0.0, 1.0], z)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    return cv2.Rodrigues(axis / s * math.atan2(s, z[2]))[0]


def _opencv(K: np.ndarray, size: float, corners: np.ndarray):
    n, rvecs, tvecs, err = cv2.solvePnPGeneric(
        tags.ippe_object_points(size),
        np.ascontiguousarray(corners[list(tags.IPPE_ORDER)]),
        K,
        None,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    assert n == 2
    return [(cv2.Rodrigues(rvecs[i])[0], tvecs[i].reshape(3)) for i in range(2)], err.reshape(-1)


def _centre_jacobian(K: np.ndarray, size: float, corners: np.ndarray):
    """Independent reference of IPPE's input: v and J at the tag centre of the homography from an
    SVD DLT of the 4 normalised corners."""
    n = (corners - K[:2, 2]) / K[0, 0]
    rows = []
    for (x, y), (u, w) in zip(tags.corners_marker_frame(size)[:, :2], n, strict=True):
        rows += [[x, y, 1, 0, 0, 0, -u * x, -u * y, -u], [0, 0, 0, x, y, 1, -w * x, -w * y, -w]]
    H = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    H /= H[2, 2]
    v = H[:2, 2]
    return v, H[:2, :2] - np.outer(v, H[2, :2])


def _jacobian_residual(R: np.ndarray, v: np.ndarray, J: np.ndarray) -> float:
    """How far R is from explaining J: J = g [I | -v] R[:, :2] for some scale g (IPPE's condition)."""
    M = np.column_stack([np.eye(2), -v]) @ R[:, :2]
    g = float((M * J).sum() / (M * M).sum())
    return float(np.abs(J - g * M).max() / np.abs(J).max())


@pytest.mark.parametrize("noise_px", [0.0, 0.5, 1.5])
def test_both_solutions_match_opencv(camera, noise_px: float) -> None:
    """Both rotations and translations agree with OpenCV's to 1e-9, except on the rare views where
    OpenCV's own solution misses the infinitesimal condition by more than 1e-11 (its homography
    loses digits there): then ours must meet it better, and agree to 1e-7."""
    K_core, K = camera
    rng = np.random.default_rng(16 + int(10 * noise_px))
    worst_R = worst_t = 0.0
    compared = opencv_off = 0
    for _ in range(300):
        size = rng.uniform(0.05, 0.5)
        _, _, c = _random_view(rng, K, size)
        c = c + rng.normal(0.0, noise_px, size=c.shape)
        status, s1, s2 = _core.ippe_square(K_core, size, c)
        if status != _core.CameraStatus.ok:  # noise folded a tiny quadrilateral: no square pose
            assert noise_px > 0.0
            continue
        compared += 1
        ref, err = _opencv(K, size, c)
        assert s1[2] <= s2[2]
        v, J = _centre_jacobian(K, size, c)
        for (R, t, _rms), (R_ref, t_ref) in zip((s1, s2), ref, strict=True):
            R = np.asarray(R)
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-10)
            assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-10)
            ours, theirs = _jacobian_residual(R, v, J), _jacobian_residual(R_ref, v, J)
            assert ours < 1e-11
            dR, dt = float(np.abs(R - R_ref).max()), float(np.abs(np.asarray(t) - t_ref).max())
            if theirs > 1e-11:
                opencv_off += 1
                assert ours < theirs and dR < 1e-7 and dt < 1e-7
                continue
            worst_R, worst_t = max(worst_R, dR), max(worst_t, dt)
        # Our RMS corner distance (px) against OpenCV's RMS per coordinate: a factor sqrt(2).
        # Ours is infinite for a pose with a corner behind the camera (OpenCV projects it anyway).
        rms = np.array([s1[2], s2[2]])
        for R, t, e in (s1, s2):
            if math.isinf(e):
                X = (np.asarray(R) @ tags.corners_marker_frame(size).T).T + np.asarray(t)
                assert X[:, 2].min() <= 0.0
        ok = np.isfinite(rms)
        np.testing.assert_allclose(rms[ok] / math.sqrt(2), err[ok], rtol=1e-6, atol=1e-7)
    assert compared >= 290 and opencv_off <= 0.02 * 2 * compared
    print(f"noise {noise_px} px: worst |R - R_cv| {worst_R:.2e}, |t - t_cv| {worst_t:.2e} m, ")
    print(f"{opencv_off} of {2 * compared} OpenCV poses off the infinitesimal condition")
    assert worst_R < 1e-9 and worst_t < 1e-9, (worst_R, worst_t)


def test_noise_free_first_solution_is_the_true_pose(camera) -> None:
    K_core, K = camera
    rng = np.random.default_rng(3)
    for _ in range(200):
        size = rng.uniform(0.1, 0.3)
        R, p, c = _random_view(rng, K, size, min_tilt_deg=10.0)
        status, s1, s2 = _core.ippe_square(K_core, size, c)
        assert status == _core.CameraStatus.ok
        np.testing.assert_allclose(s1[0], R, atol=1e-8)
        np.testing.assert_allclose(s1[1], p, atol=1e-8 * max(1.0, np.linalg.norm(p)))
        assert s1[2] < 1e-8
        # The second solution is the mirror pose (the other tilt about the centre ray): it explains
        # the Jacobian at the centre but not the perspective of the four corners.
        assert s2[2] > s1[2]
        tilt_true = math.degrees(math.acos(min(1.0, -R[:, 2] @ p / np.linalg.norm(p))))
        tilt_other = math.degrees(math.acos(min(1.0, -s2[0][:, 2] @ p / np.linalg.norm(p))))
        assert abs(tilt_true - tilt_other) < 1e-3 * max(1.0, tilt_true)


def test_batch_equals_single_calls(camera) -> None:
    K_core, K = camera
    rng = np.random.default_rng(5)
    views = [_random_view(rng, K, 0.2)[2] + rng.normal(0, 1.0, (4, 2)) for _ in range(7)]
    C = np.array(views)
    status, R, t, rms = _core.ippe_square_batch(K_core, 0.2, C)
    status8, R8, t8, rms8 = _core.ippe_square_batch(K_core, 0.2, C.reshape(-1, 8))
    assert status.shape == (7,) and R.shape == (7, 2, 3, 3) and t.shape == (7, 2, 3)
    np.testing.assert_array_equal(R, R8)
    np.testing.assert_array_equal(rms, rms8)
    for k, c in enumerate(views):
        st, s1, s2 = _core.ippe_square(K_core, 0.2, c)
        assert int(status[k]) == int(st) == 0
        for j, s in enumerate((s1, s2)):
            np.testing.assert_array_equal(R[k, j], s[0])
            np.testing.assert_array_equal(t[k, j], s[1])
            assert rms[k, j] == s[2]
    empty = _core.ippe_square_batch(K_core, 0.2, np.zeros((0, 4, 2)))
    assert empty[0].shape == (0,) and empty[1].shape == (0, 2, 3, 3)
    with pytest.raises(ValueError, match="8 values per tag"):
        _core.ippe_square_batch(K_core, 0.2, np.zeros((3, 3)))


def test_bad_input_is_flagged(camera) -> None:
    K_core, K = camera
    line = np.array([[100.0, 100.0], [120.0, 100.0], [140.0, 100.0], [160.0, 100.0]])
    assert _core.ippe_square(K_core, 0.2, line)[0] == _core.CameraStatus.degenerate
    point = np.full((4, 2), 200.0)
    assert _core.ippe_square(K_core, 0.2, point)[0] == _core.CameraStatus.degenerate
    nan = line.copy()
    nan[2, 1] = np.nan
    assert _core.ippe_square(K_core, 0.2, nan)[0] == _core.CameraStatus.invalid_input
    good = _random_view(np.random.default_rng(0), K, 0.2)[2]
    assert _core.ippe_square(K_core, -0.2, good)[0] == _core.CameraStatus.invalid_input
    st = _core.ippe_square_batch(K_core, 0.2, np.array([good, line, nan]))[0]
    assert st.tolist() == [
        0,
        int(_core.CameraStatus.degenerate),
        int(_core.CameraStatus.invalid_input),
    ]
