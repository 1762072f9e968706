"""IPPE ambiguity (issue 12): choice of the mode by posterior, mapping by confirmed hypothesis,
recovery of a marker mapped on the mirror mode, and the pose covariance's NEES near frontal."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pcnmpc import _core, vision
from pcnmpc.estimation import Estimator
from pcnmpc.rotations import matrix_to_quat, quat_to_matrix

SIZE = 0.2
GATE6 = 16.812  # chi-square 99 %, 6 dof


def camera() -> _core.CameraParams:
    return vision.default_camera_params()  # 640 x 480, fov pi/2 (f = 320 px), looks down


def tag_in_camera(
    rng: np.random.Generator, f: float, px: float, incidence_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """A tag of about ``px`` pixels across seen at ``incidence_deg``, somewhere near the centre."""
    depth = f * SIZE / px
    u, v = rng.uniform(-0.18, 0.18, 2)
    p = np.array([u, v, 1.0])
    p *= depth / np.linalg.norm(p)
    z = -p / depth  # frontal: the normal towards the camera
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    frontal = np.column_stack([x, np.cross(z, x), z])
    tilt = Rotation.from_euler("zxz", [rng.uniform(0, 2 * math.pi), incidence_deg, 0], True)
    spin = Rotation.from_euler("z", rng.uniform(0, 2 * math.pi))
    return p, frontal @ tilt.as_matrix() @ spin.as_matrix()


class Views:
    """Noisy corners of tags of a given pixel size and incidence, with their true body pose."""

    def __init__(self, seed: int) -> None:
        self.params = camera()
        self.est = vision.PoseEstimator(self.params, SIZE)
        self.geom = _core.CameraModel(self.params, 0.01)
        self.R_BC = np.asarray(self.params.R_BC)
        self.p_BC = np.asarray(self.params.p_BC)
        self.rng = np.random.default_rng(seed)

    def draw(self, px: float, inc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p_CM, R_CM = tag_in_camera(self.rng, self.est.intrinsics.f, px, inc)
        status, c, _ = self.geom.project_marker(SIZE, p_CM, R_CM)
        assert status == _core.CameraStatus.ok
        corners = c.reshape(4, 2) + self.rng.normal(0.0, 1.0, (4, 2))
        return corners, self.R_BC @ p_CM + self.p_BC, self.R_BC @ R_CM


def prediction(p_BM: np.ndarray, R_BM: np.ndarray, rng: np.random.Generator) -> tuple:
    """A filter-like prediction: the truth displaced by a draw of its covariance S."""
    S = np.diag([0.01**2] * 3 + [math.radians(3.0) ** 2] * 3)
    d = rng.multivariate_normal(np.zeros(6), S)
    R = R_BM @ Rotation.from_rotvec(d[3:]).as_matrix()
    return p_BM + d[:3], matrix_to_quat(R), S


def nees(obs: vision.MarkerObservation, p_BM: np.ndarray, R_BM: np.ndarray) -> float:
    e = vision.pose_error(obs, p_BM, R_BM)
    return float(e @ np.linalg.solve(obs.cov, e))


# ----------------------------------------------------------------------------- single frames


@pytest.mark.parametrize("px", [16, 28, 48, 100])
def test_wrong_pose_rate_per_frame(px: int) -> None:
    """Without a prediction small oblique tags often get the mirror pose; with the filter's
    prediction (the modes weighed by its predictive density, none pruned before) almost never."""
    views = Views(px)
    for inc in (0, 20, 45, 60):
        wrong = {False: 0, True: 0}
        n = 0
        for _ in range(80):
            corners, p_BM, R_BM = views.draw(px, inc)
            if views.est.corner_gates(corners) is not None:
                continue  # too small to be seen (16 px at 60 deg)
            n += 1
            for with_pred in (False, True):
                pred = prediction(p_BM, R_BM, views.rng) if with_pred else None
                obs, reason, _ = views.est.estimate(0.0, 0, corners, pred)
                assert obs is not None, reason
                wrong[with_pred] += vision.is_mirror_pose(obs, R_BM)
        assert n >= 20
        assert wrong[True] / n <= 0.02, (px, inc, wrong)
        if px <= 28 and inc >= 20:
            assert wrong[False] / n >= 0.1, (px, inc, wrong)  # the ambiguity is real


def test_pose_nees_in_band_over_sizes_and_incidences() -> None:
    """Mean NEES of the observations (with prediction) near 6 and few beyond the 99 % gate on a
    16-100 px x 0-60 deg grid: the tilt floor covers small near-frontal tags."""
    views = Views(5)
    bad = []
    beyond = []
    for px in (16, 24, 40, 64, 100):
        for inc in (0, 5, 10, 20, 40, 60):
            values = []
            for _ in range(120):
                corners, p_BM, R_BM = views.draw(px, inc)
                if views.est.corner_gates(corners) is not None:
                    continue
                obs, reason, _ = views.est.estimate(
                    0.0, 0, corners, prediction(p_BM, R_BM, views.rng)
                )
                assert obs is not None, reason
                values.append(nees(obs, p_BM, R_BM))
            v = np.asarray(values)
            assert v.size >= 30
            beyond.extend(v > GATE6)
            if not (3.0 <= v.mean() <= 8.5 and np.mean(v > GATE6) <= 0.1):
                bad.append(
                    (px, inc, round(float(v.mean()), 2), round(float(np.mean(v > GATE6)), 3))
                )
    assert not bad, bad
    assert np.mean(beyond) <= 0.04  # 99 % gate: about 1 % if exactly Gaussian


def test_tilt_floor_without_floor_is_overconfident() -> None:
    """The same near-frontal small tags without the floor: NEES well above 6 (the test can fail)."""
    views = Views(6)
    views.est = vision.PoseEstimator(views.params, SIZE, vision.PoseSettings(tilt_floor=False))
    values = []
    for _ in range(200):
        corners, p_BM, R_BM = views.draw(64, 5)
        obs, _, _ = views.est.estimate(0.0, 0, corners, prediction(p_BM, R_BM, views.rng))
        if obs is not None:
            values.append(nees(obs, p_BM, R_BM))
    assert np.mean(values) > 8.5
    # frontal: 2 sqrt(2) Gamma(3/4) / Gamma(1/4) * 2 sigma_c / s (quartic likelihood)
    k = 4.0 * math.sqrt(2.0) * math.gamma(0.75) / math.gamma(0.25)
    assert vision.tilt_variance(28.0, 1.0) == pytest.approx(k / 28.0, rel=0.05)
    # oblique (the first-order regime): no floor; it fades out later for smaller tags
    assert vision.tilt_variance(100.0, math.cos(math.radians(50.0))) == 0.0
    assert vision.tilt_variance(16.0, math.cos(math.radians(15.0))) > 0.0
    assert vision.tilt_variance(100.0, math.cos(math.radians(20.0))) == 0.0


# ----------------------------------------------------------------------------- through the filter


class Flight:
    """A body flying straight and level at 1 m/s over one tilted tag, ideal IMU, the filter and
    the pose path in the loop (the closed loop's wiring: prediction from the filter)."""

    def __init__(self, seed: int, **filter_settings: float) -> None:
        self.rng = np.random.default_rng(seed)
        self.params = camera()
        self.est_pose = vision.PoseEstimator(self.params, SIZE)
        self.geom = _core.CameraModel(self.params, 0.01)
        self.R_BC = np.asarray(self.params.R_BC)
        self.p_BC = np.asarray(self.params.p_BC)
        tilt = self.rng.uniform(40.0, 50.0)
        yaw = self.rng.uniform(0.0, 360.0)
        self.R_WM = Rotation.from_euler("ZY", [yaw, tilt], True).as_matrix()
        self.h = self.rng.uniform(2.2, 2.6)  # 0.2 m tag at 2.2-2.6 m: 20-30 px
        self.v = 1.0
        self.filter = Estimator(500.0, 0.02, 0.1, settings=dict(filter_settings), max_markers=4)
        self.t = 0.0
        self.x0 = -0.7
        self.filter.reset(0.0, self.body(0.0), [1, 0, 0, 0], [self.v, 0, 0])

    def body(self, t: float) -> np.ndarray:
        return np.array([self.x0 + self.v * t, 0.0, self.h])

    def corners(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        p_BM = -self.body(t)  # the tag at the world origin, body axes = world axes
        p_CM = self.R_BC.T @ (p_BM - self.p_BC)
        R_CM = self.R_BC.T @ self.R_WM
        status, c, _ = self.geom.project_marker(SIZE, p_CM, R_CM)
        if status != _core.CameraStatus.ok:
            return None
        return c.reshape(4, 2) + self.rng.normal(0.0, 1.0, (4, 2)), p_BM, self.R_WM

    def observe(self, t: float, *, two_modes: bool = True) -> vision.MarkerObservation | None:
        got = self.corners(t)
        if got is None:
            return None
        pred = self.filter.predicted_markers().get(0)
        obs, _, _ = self.est_pose.estimate(t, 0, got[0], pred)
        if obs is not None and not two_modes:
            obs = dataclasses.replace(obs, alt_p_B=None, alt_q_B=None, alt_cov=None)
        return obs

    def imu_to(self, t: float) -> None:
        while self.t + 0.002 <= t + 1e-12:
            self.t += 0.002
            self.filter.imu(self.t, np.zeros(3), np.array([0.0, 0.0, 9.81]))

    def map_error_deg(self) -> float:
        q = self.filter.marker_quaternions()[0]
        return math.degrees(
            np.linalg.norm(Rotation.from_matrix(self.R_WM.T @ quat_to_matrix(q)).as_rotvec())
        )

    def fly(self, duration: float, *, two_modes: bool = True, start: int = 0) -> list:
        statuses = []
        for k in range(start, start + int(round(duration * 60))):
            t = k / 60.0
            self.imu_to(t)
            obs = self.observe(t, two_modes=two_modes)
            if obs is not None:
                statuses.append(self.filter.markers(t, [obs])[0])
        return statuses


def test_mapping_picks_the_mode_that_stays_fixed_in_the_world() -> None:
    """Small oblique tags (20-30 px, 40-50 deg): mapped by confirmed hypothesis almost never on
    the mirror; from the chosen mode of the confirmation sightings alone (the old rule) often."""
    wrong = {True: 0, False: 0}
    n = 30
    for seed in range(n):
        for two in (True, False):
            fl = Flight(seed)
            fl.fly(1.4, two_modes=two)
            assert len(fl.filter.marker_ids()) == 1
            wrong[two] += fl.map_error_deg() > 30.0
    assert wrong[True] <= 1, wrong
    assert wrong[False] >= 4, wrong


def test_recovery_from_a_marker_mapped_on_the_mirror_mode() -> None:
    """Deliberately mapped on the mirror pose: the marker is re-initialised and its rejections stop;
    without the recovery the rejections go on."""
    results = {}
    for recovery in (True, False):
        hits = []
        for seed in range(6):
            fl = Flight(
                100 + seed,
                marker_confirmations=1,
                marker_recovery_rejections=5 if recovery else 10**6,
            )
            fl.x0 = -1.0
            fl.filter.reset(0.0, fl.body(0.0), [1, 0, 0, 0], [fl.v, 0, 0])
            # First sighting: the mirror pose as if chosen, no other mode known.
            for _ in range(50):
                got = fl.corners(0.0)
                assert got is not None
                obs, _, _ = fl.est_pose.estimate(0.0, 0, got[0], None)
                if obs is not None and obs.alt_q_B is not None:
                    e_c = Rotation.from_matrix(fl.R_WM.T @ quat_to_matrix(obs.q_B)).magnitude()
                    e_a = Rotation.from_matrix(fl.R_WM.T @ quat_to_matrix(obs.alt_q_B)).magnitude()
                    if math.degrees(abs(e_c - e_a)) > 40.0:
                        break
            mirror = (
                obs if e_c > e_a else dataclasses.replace(obs, p_B=obs.alt_p_B, q_B=obs.alt_q_B)
            )
            mirror = dataclasses.replace(mirror, cov=obs.alt_cov if e_c <= e_a else obs.mode_cov)
            mirror = dataclasses.replace(mirror, alt_p_B=None, alt_q_B=None, alt_cov=None)
            fl.filter.markers(0.0, [mirror])
            assert fl.map_error_deg() > 30.0
            statuses = fl.fly(2.0, start=1)
            late = statuses[-30:]
            rejected = sum(s == _core.EskfStatus.RejectedGate for s in late)
            hits.append(
                (
                    fl.filter.stats.markers_reinitialized + fl.filter.stats.markers_flipped,
                    rejected,
                    fl.map_error_deg(),
                )
            )
        results[recovery] = hits
    with_rec, without = results[True], results[False]
    assert all(h[0] >= 1 for h in with_rec), with_rec
    assert all(h[1] <= 3 and h[2] < 15.0 for h in with_rec), with_rec
    assert sum(h[1] >= 10 or h[2] > 30.0 for h in without) >= 4, without
