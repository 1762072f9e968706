"""Geometric camera and the shared pose path: NEES consistency, gates, IPPE choice, refinement."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from pcnmpc import _core, rotations, vision
from pcnmpc.sim.markers import MarkerSpec


def quad_params(noise: float = 1.0) -> _core.CameraParams:
    p = _core.CameraParams()
    p.fov_h, p.width, p.height, p.pixel_noise = math.pi / 2, 480, 480, noise
    p.R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    p.p_BC = np.array([0.05, 0.0, -0.04])
    return p


def view(params, marker: MarkerSpec, dist: float, tilt_deg: float, az: float, offset=(0, 0)):
    a = math.radians(tilt_deg)
    d = np.array([math.sin(a) * math.cos(az), math.sin(a) * math.sin(az), math.cos(a)])
    target = marker.p_WM + np.array([offset[0], offset[1], 0.0])
    return vision.look_at(params, target, marker.p_WM + dist * d)


def nees(obs, p_BM, R_BM) -> float:
    e = vision.pose_error(obs, p_BM, R_BM)
    return float(e @ np.linalg.solve(obs.cov, e))


def test_nees_consistent_monte_carlo() -> None:
    """600 draws of pose and pixel noise: mean NEES inside the 95 % band of chi-square(6 N) / N."""
    params = quad_params(1.0)
    marker = MarkerSpec(4, (0.2, -0.1, 0.0), (0.0, 0.0, 30.0))
    rng = np.random.default_rng(11)
    geo = vision.GeometricCamera(params, [marker], 0.3, rng)
    values = []
    for _ in range(600):
        p_WB, q_WB = view(
            params,
            marker,
            rng.uniform(0.6, 1.2),
            rng.uniform(20.0, 50.0),
            rng.uniform(0, 2 * math.pi),
            rng.uniform(-0.1, 0.1, 2),
        )
        obs = geo.observe(0.0, p_WB, q_WB)
        assert len(obs) == 1
        values.append(nees(obs[0], *vision.marker_in_body(marker, p_WB, q_WB)))
    n = len(values)
    lo, hi = chi2.ppf(0.025, 6 * n) / n, chi2.ppf(0.975, 6 * n) / n
    assert lo < np.mean(values) < hi, (np.mean(values), lo, hi)


def test_covariance_scales_with_pixel_noise() -> None:
    marker = MarkerSpec(4, (0.0, 0.0, 0.0))
    p_WB, q_WB = view(quad_params(), marker, 0.7, 40.0, 0.5)
    covs = []
    settings = vision.PoseSettings(inflate_ambiguous=False)
    for noise in (0.5, 2.0):
        rng = np.random.default_rng(0)
        geo = vision.GeometricCamera(quad_params(noise), [marker], 0.3, rng, settings)
        covs.append(geo.observe(0.0, p_WB, q_WB)[0].cov)
    np.testing.assert_allclose(np.diag(covs[1]), 16.0 * np.diag(covs[0]), rtol=0.15)


def test_visibility_gates() -> None:
    params = quad_params()
    markers = [
        MarkerSpec(0, (0.0, 0.0, 0.0)),  # in view
        MarkerSpec(1, (0.0, 0.0, 2.0)),  # above the camera: behind it
        MarkerSpec(2, (3.0, 0.0, 0.0)),  # outside the FoV
        MarkerSpec(3, (-0.4, 0.0, 0.0), (0.0, -60.2, 0.0)),  # seen at 85 deg: too oblique
        MarkerSpec(5, (-0.4, 0.2, 0.0), (0.0, -45.0, 0.0)),  # seen at 70 deg: still seen
        MarkerSpec(4, (0.3, 0.3, 0.0)),  # in view
    ]
    geo = vision.GeometricCamera(params, markers, 0.2, np.random.default_rng(0))
    p_WB, q_WB = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0])
    assert sorted(geo.project(p_WB, q_WB)) == [0, 4, 5]
    assert sorted(o.id for o in geo.observe(0.0, p_WB, q_WB)) == [0, 4, 5]
    far = vision.GeometricCamera(params, markers[:1], 0.2, np.random.default_rng(0))
    assert far.project(np.array([0.0, 0.0, 6.0]), q_WB) == {}  # 0.2 m at 6 m: 8 px, too small
    assert sorted(far.project(np.array([0.0, 0.0, 4.0]), q_WB)) == [0]  # 12 px
    with pytest.raises(ValueError):
        geo.observe(0.0)


def ambiguous_draws(predict: str, n: int = 300):
    """Small marker at 2 m seen at 25 deg: IPPE's two solutions (tilt +-25 deg) nearly tie."""
    params = quad_params(0.5)
    marker = MarkerSpec(6, (0.0, 0.0, 0.0))
    rng = np.random.default_rng(5)
    settings = vision.PoseSettings(ambiguity_ratio=10.0, ambiguity_px=3.0)
    geo = vision.GeometricCamera(params, [marker], 0.2, rng, settings)
    errors, values = [], []
    for _ in range(n):
        p_WB, q_WB = view(params, marker, 2.0, 25.0, rng.uniform(0, 2 * math.pi))
        p_BM, R_BM = vision.marker_in_body(marker, p_WB, q_WB)
        pred = None
        if predict == "truth":
            pred = {6: (p_BM, rotations.matrix_to_quat(R_BM))}
        obs = geo.observe(0.0, p_WB, q_WB, predicted=pred)
        if obs:
            errors.append(np.linalg.norm(vision.pose_error(obs[0], p_BM, R_BM)[3:]))
            values.append(nees(obs[0], p_BM, R_BM))
    return np.degrees(errors), np.array(values), geo.stats


def test_prediction_resolves_ipe_ambiguity() -> None:
    err_none, nees_none, stats = ambiguous_draws("none")
    err_pred, _, _ = ambiguous_draws("truth")
    assert stats.ambiguous > 100  # the regime is really ambiguous
    flips_none = np.mean(err_none > 30.0)  # the mirrored solution is ~50 deg away
    flips_pred = np.mean(err_pred > 30.0)
    assert flips_none > 0.08
    assert flips_pred <= 0.01
    # Without a prediction the flips are flagged through the covariance (w2 d d^T): their NEES
    # stays below the 99.9 % gate for nearly all draws.
    assert np.mean(nees_none > 22.46) < 0.03


def test_refine_pose_matches_independent_least_squares() -> None:
    params = quad_params()
    cam = _core.CameraModel(params)
    rng = np.random.default_rng(2)
    facing = np.diag([1.0, -1.0, -1.0])
    for _ in range(10):
        p0 = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 2.0)])
        R0 = facing @ Rotation.from_rotvec(rng.uniform(-0.6, 0.6, 3)).as_matrix()
        _, c, _ = cam.project_marker(0.25, p0, R0)
        z = c + rng.normal(0.0, 1.0, 8)
        status, p, R, rms, it = cam.refine_pose(0.25, z, p0, R0)
        assert status == _core.CameraStatus.ok and 0 < it <= 20

        def residual(x: np.ndarray, p0=p0, R0=R0, z=z) -> np.ndarray:
            Rx = R0 @ Rotation.from_rotvec(x[3:]).as_matrix()
            return cam.project_marker(0.25, p0 + x[:3], Rx)[1] - z

        ref = least_squares(residual, np.zeros(6), xtol=1e-14, ftol=1e-14, gtol=1e-14)
        R_ref = R0 @ Rotation.from_rotvec(ref.x[3:]).as_matrix()
        np.testing.assert_allclose(p, p0 + ref.x[:3], atol=1e-7)
        np.testing.assert_allclose(R, R_ref, atol=1e-6)
        assert rms == pytest.approx(math.sqrt(np.sum(ref.fun**2) / 4), rel=1e-6)
        assert cam.reprojection_rms(0.25, z, p, R) == pytest.approx(rms, rel=1e-9)


def test_observation_fields_and_body_frame() -> None:
    params = quad_params(1e-3)  # nearly noise-free
    marker = MarkerSpec(12, (0.3, 0.2, 0.0), (0.0, 0.0, 70.0))
    geo = vision.GeometricCamera(params, [marker], 0.25, np.random.default_rng(0))
    p_WB = np.array([0.1, 0.0, 1.1])
    q_WB = rotations.matrix_to_quat(
        Rotation.from_euler("xyz", [5, -10, 40], degrees=True).as_matrix()
    )
    (obs,) = geo.observe(1.25, p_WB, q_WB)
    assert obs.id == 12 and obs.t == 1.25
    assert obs.p_B.shape == (3,) and obs.q_B.shape == (4,) and obs.cov.shape == (6, 6)
    assert obs.corners.shape == (4, 2) and obs.reprojection_error < 0.01
    p_BM, R_BM = vision.marker_in_body(marker, p_WB, q_WB)
    np.testing.assert_allclose(obs.p_B, p_BM, atol=1e-5)
    assert rotations.rotation_error_deg(obs.q_B, rotations.matrix_to_quat(R_BM)) < 0.01
    np.testing.assert_array_equal(obs.cov, obs.cov.T)
    assert np.all(np.linalg.eigvalsh(obs.cov) > 0.0)
