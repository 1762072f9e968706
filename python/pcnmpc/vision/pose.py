"""The shared pose path of both cameras: the 4 corners of a tag in AprilTag's order -> IPPE
(``pcnmpc._core.ippe_square_batch``, all tags of a frame in one C++ call; the same poses as OpenCV's
``SOLVEPNP_IPPE_SQUARE``, tests/test_ippe.py; both solutions kept and refined) -> pose
covariance ``sigma_c^2 (J^T J)^-1`` of paper eq. 9 for each mode (C++ core), with a tilt floor ->
choice of the mode by posterior (corner likelihood times the filter's predictive density) -> gates
-> transport into the body frame -> :class:`pcnmpc.vision.observation.MarkerObservation`, which
carries the other mode too (the filter maps new tags by confirmed hypothesis, see
``cpp/include/pcnmpc/eskf.hpp``).

All of it runs in C++ for all tags of a frame in one call (``_core.PoseEstimator.estimate_frame``,
cpp/src/pose_estimator.cpp, issue 16); ``PoseEstimator(..., backend="python")`` keeps the same steps
in Python and numpy as the reference of tests/test_pose_estimator.py (the same results up to
rounding).

IPPE ambiguity (issue 12). For a small or oblique tag both IPPE poses (the true one and its mirror
about the line of sight) explain the corners within the noise. Neither is pruned by its
reprojection error alone: each mode ``j`` gets the log posterior

    log w_j = -SSE_j / (2 sigma_c^2) - 1/2 r_j^T S_j^-1 r_j - 1/2 log det S_j,

``r_j`` its difference to the predicted pose, ``S_j = H P H^T + R_j`` (the filter's predictive
covariance plus the mode's own), the second and third terms only with a prediction. The mode of
highest posterior is chosen; while the other one keeps posterior weight ``w2`` the covariance gets
the two-mode moment ``w2 d d^T`` (``d`` the difference between the modes). Two modes within each
other's 99 % region (near frontal they straddle the truth) that the prediction does not decide
between (the corners' favourite keeps posterior weight 0.2 or more) are left to the corners:
choosing the prediction's side there would pull the map further to the side it leans to.

Tilt floor. Near frontal the corners depend on a tilt ``theta`` of the tag about an in-plane axis
only to second order (foreshortening ``cos theta ~ 1 - theta^2 / 2``), and the first-order
covariance at the noisy estimate is too small (NEES 11-14 below 10 deg incidence at 16-60 px). Of
the foreshortening, a shrink by ``theta^2 / 2`` along one axis, half is a change of scale that the
depth absorbs; the other half moves the 4 corners by ``s theta^2 / 8`` (``s`` the side in px), so
``SSE ~ s^2 theta^4 / 16``. The likelihood of the incidence ``phi'`` given the estimate ``phi`` is
then ``exp(-(s / sigma_c)^2 (cos phi' - cos phi)^2 / 8)``; its lobe's variance about ``phi``
(``1.91 sigma_c / s`` at frontal, ``4 sigma_c^2 / (s sin phi)^2`` when oblique), taken one standard
deviation nearer frontal (the estimated incidence is itself that uncertain), is a floor on the
variance of the in-plane rotation axes (``PoseSettings.tilt_floor``), in the quartic regime only:
once ``tan phi`` exceeds twice the lobe's standard deviation, ``cos`` is linear over the lobe and
the first-order covariance is right. The floor widens the tilt's marginal and keeps the
first-order distribution of the rest given the tilt. The lobe's variance is a 2 x 20-node
Gauss-Legendre quadrature over its support (1e-7 of the integral; the former 257-point grid on
``[0, pi / 2]`` was off by up to 2.5 % for big tags near frontal). Measured (640 px, fov pi/2,
1 px noise, with a prediction): mean NEES 4.5-7.3 and at most 7 % beyond the 99 % gate on
16-100 px x 0-60 deg (without the floor: up to 13.6 and 26 %).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from ..rotations import matrix_to_quat, quat_to_matrix
from ..sim import tags
from ..sim.markers import MarkerSpec
from .detector import Detection
from .intrinsics import intrinsics, to_core_params
from .observation import CameraStats, MarkerObservation, Prediction

__all__ = [
    "PoseEstimator",
    "PoseSettings",
    "is_mirror_pose",
    "look_at",
    "marker_in_body",
    "pose_error",
    "side_px",
    "tilt_variance",
]


@dataclass(frozen=True)
class PoseSettings:
    """Gates and choices of the shared pose path (both camera modes).

    Attributes:
        border_px: reject a tag with a corner closer than this to the image border (a cut tag).
        min_side_px: reject a tag whose shortest side is below this (too small to be reliable).
        max_view_angle_deg: reject a tag whose normal makes a larger angle with the line of sight
            (seen too obliquely; 75 deg by default: corners of grazing tags are biased by blur).
        max_reprojection_px: reject a pose whose RMS corner reprojection error exceeds this.
        ambiguity_ratio, ambiguity_px: no longer used (the modes are chosen by posterior, none
            is pruned by its reprojection error); kept so that old settings still load.
        inflate_ambiguous: add ``w2 d d^T`` to the covariance, ``d`` the difference to the other
            IPPE solution and ``w2`` its posterior weight (corner likelihood times the
            prediction's density): an ambiguous pose is flagged by its covariance.
        tilt_floor: near frontal, keep the variance of the in-plane rotation axes at least the
            variance of the foreshortening likelihood (second-order tilt ambiguity, module text).
        refine: polish both IPPE solutions by Levenberg-Marquardt on the 4 corners (maximum
            likelihood under Gaussian corner noise; halves the orientation error of small tags).
        sigma_c: corner noise standard deviation for the covariance, px; None = the platform's
            ``pixel_noise``.
    """

    border_px: float = 3.0
    min_side_px: float = 10.0
    max_view_angle_deg: float = 75.0
    max_reprojection_px: float = 4.0
    ambiguity_ratio: float = 3.0
    ambiguity_px: float = 1.0
    inflate_ambiguous: bool = True
    tilt_floor: bool = True
    refine: bool = True
    sigma_c: float | None = None

    def __post_init__(self) -> None:
        if self.border_px < 0.0 or self.min_side_px < 0.0:
            raise ValueError("PoseSettings.border_px and min_side_px must be >= 0")
        if not 0.0 < self.max_view_angle_deg <= 90.0:
            raise ValueError("PoseSettings.max_view_angle_deg must be in (0, 90]")
        if not self.max_reprojection_px > 0.0:
            raise ValueError("PoseSettings.max_reprojection_px must be positive")
        if self.ambiguity_ratio < 1.0 or self.ambiguity_px < 0.0:
            raise ValueError("PoseSettings.ambiguity_ratio must be >= 1 and ambiguity_px >= 0")
        if self.sigma_c is not None and not self.sigma_c > 0.0:
            raise ValueError("PoseSettings.sigma_c must be positive")


def _rotvec(R: np.ndarray) -> np.ndarray:
    """``Log``: the rotation vector of a rotation matrix (angle in [0, pi]), through its quaternion
    as the C++ core's so3::log (cv2.Rodrigues returns 0 below about 1e-5 rad)."""
    q = matrix_to_quat(R)
    v = q[1:]
    n = float(np.linalg.norm(v))
    if n < 1e-8:
        return 2.0 * v / q[0]
    return (2.0 * math.atan2(n, q[0]) / n) * v


_TILT_GRID = np.linspace(0.0, 0.5 * math.pi, 257)
_QUARTIC_REGIME = 2.0
# Gauss-Legendre quadrature of the lobe over its support (as cpp/src/pose_estimator.cpp): 2 panels
# of 20 nodes where the exponent is above -40; about 1e-7 relative to the exact integral, where
# the former 257-point grid on [0, pi / 2] was off by up to 2.5 % (tests/test_pose_estimator.py).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(20)
_GL_PANELS = 2
_LOBE_SUPPORT = 40.0


def _lobe(a: float, phi: float) -> float:
    """Variance about ``phi`` of the lobe ``exp(-a (cos phi' - cos phi)^2)`` on ``[0, pi / 2]``."""
    c = math.cos(phi)
    delta = math.sqrt(_LOBE_SUPPORT / a) if a > 0.0 else 2.0
    lo, hi = math.acos(min(1.0, c + delta)), math.acos(max(0.0, c - delta))
    h = (hi - lo) / _GL_PANELS
    mid = lo + h * (np.arange(_GL_PANELS) + 0.5)
    x = (mid[:, None] + 0.5 * h * _GL_X).ravel()
    w = np.tile(_GL_W, _GL_PANELS) * np.exp(-a * (np.cos(x) - c) ** 2)
    den = float(w.sum())
    return float(w @ (x - phi) ** 2) / den if den > 0.0 else 0.0


def _lobe_grid(a: float, phi: float) -> float:
    """The former lobe variance on a 257-point grid (the reference of the tests)."""
    lw = -a * (np.cos(_TILT_GRID) - math.cos(phi)) ** 2
    w = np.exp(lw - lw.max())
    return float(w @ (_TILT_GRID - phi) ** 2 / w.sum())


def tilt_variance(side_over_sigma: float, cos_view: float, *, lobe: Any = None) -> float:
    """Variance (rad^2) of a tag's tilt from its foreshortening alone (module text).

    ``side_over_sigma``: the tag's side in px over sigma_c; ``cos_view``: cosine of the estimated
    incidence. The lobe ``[0, pi / 2]`` of ``exp(-(s / sigma_c)^2 (cos phi' - cos phi)^2 / 8)``,
    its variance about ``phi`` evaluated one standard deviation nearer frontal. ``lobe``: the
    lobe's variance ``(a, phi) -> rad^2`` (default: the quadrature; tests pass the grid).
    """
    lobe = lobe or _lobe
    a = 0.125 * side_over_sigma**2
    phi = math.acos(min(1.0, max(-1.0, cos_view)))
    # The estimated incidence is itself uncertain by about the lobe's width, and the variance grows
    # towards frontal: take it one standard deviation nearer frontal.
    phi_c = max(0.0, phi - math.sqrt(lobe(a, phi)))
    var = lobe(a, phi_c)
    # Oblique regime: cos(phi + d) - cos(phi) is linear in d over the lobe (|d| < 2 tan phi) and
    # the first-order covariance is exact there; the floor is for the quartic regime only.
    return var if math.tan(phi_c) < _QUARTIC_REGIME * math.sqrt(var) else 0.0


def _sym(A: np.ndarray) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    return 0.5 * (A + A.T)


def _weights(log_w: np.ndarray) -> np.ndarray:
    """Normalised weights of log weights (-inf allowed)."""
    lw = np.asarray(log_w, dtype=float)
    m = float(np.max(lw))
    if not math.isfinite(m):
        return np.full(lw.shape, 1.0 / lw.size)
    w = np.exp(lw - m)
    return w / w.sum()


class PoseEstimator:
    """Corners -> IPPE -> gates -> covariance -> body-frame :class:`MarkerObservation`.

    Args:
        params: the platform camera (CameraParams or an object/mapping with its fields).
        size: side of the black square of every tag, m.
        settings: gates and choices.
    """

    def __init__(
        self,
        params: Any,
        size: float,
        settings: PoseSettings | None = None,
        backend: str = "cpp",
    ) -> None:
        if not (math.isfinite(size) and size > 0.0):
            raise ValueError(f"marker size must be positive, got {size}")
        if backend not in ("cpp", "python"):
            raise ValueError(f"PoseEstimator backend must be 'cpp' or 'python', got {backend!r}")
        self.backend = backend
        self.params = to_core_params(params)
        self.model = _core.CameraModel(self.params)
        self.size = float(size)
        self.settings = settings or PoseSettings()
        self.intrinsics = intrinsics(self.params)
        self._K = self.intrinsics.matrix
        self._K_core = self.model.intrinsics
        self._obj = tags.ippe_object_points(self.size)
        self._R_BC = np.asarray(self.params.R_BC)
        self._sigma = (
            float(self.settings.sigma_c)
            if self.settings.sigma_c is not None
            else float(self.params.pixel_noise)
        )
        # A calibrated table (camera.pixel_noise: {side_px, sigma_px}) gives sigma_c per tag size.
        self.noise_table = (
            getattr(params, "pixel_noise_table", None) if self.settings.sigma_c is None else None
        )
        self._cos_max = math.cos(math.radians(self.settings.max_view_angle_deg))
        cs = _core.PoseEstimatorSettings()
        st = self.settings
        cs.border_px, cs.min_side_px, cs.cos_max_view = st.border_px, st.min_side_px, self._cos_max
        cs.max_reprojection_px, cs.inflate_ambiguous = st.max_reprojection_px, st.inflate_ambiguous
        cs.tilt_floor, cs.refine = st.tilt_floor, st.refine
        self._core = _core.PoseEstimator(self.params, self.size, cs)

    def corner_gates(self, corners: np.ndarray) -> str | None:
        """The reject reason of a tag's image corners (border, size), or None."""
        s = self.settings
        c = np.asarray(corners, dtype=float)
        W, H = self.intrinsics.width, self.intrinsics.height
        b = s.border_px
        if not np.all(np.isfinite(c)):
            return "border"
        if c[:, 0].min() < b or c[:, 1].min() < b or c[:, 0].max() > W - b or c[:, 1].max() > H - b:
            return "border"
        e = c[[1, 2, 3, 0]] - c
        if math.sqrt(float(np.min(np.einsum("ij,ij->i", e, e)))) < s.min_side_px:
            return "small"
        return None

    def sigma_c(self, corners: np.ndarray) -> float:
        """Corner noise (px) for a tag with these image corners: the calibrated table at its mean
        side, or the one sigma_c."""
        if self.noise_table is None:
            return self._sigma
        return self.noise_table.sigma(side_px(corners))

    def view_cosine(self, p_CM: np.ndarray, R_CM: np.ndarray) -> float:
        """Cosine of the angle between the marker normal and the line of sight to the camera."""
        d = np.linalg.norm(p_CM)
        return float(-(R_CM[:, 2] @ p_CM) / d) if d > 0.0 else -1.0

    def estimate(
        self,
        t: float,
        tag_id: int,
        corners: np.ndarray,
        predicted: Sequence[Any] | None = None,
        ippe: tuple[int, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[MarkerObservation | None, str | None, bool]:
        """Pose of one tag from its corners (AprilTag order, (4, 2) px).

        ``predicted``: the filter's prediction of this tag in the body frame, ``(p_B, q_B)`` or
        ``(p_B, q_B, S)`` with ``S = H P H^T`` (6x6; zero when left out).

        ``ippe``: this tag's entry of a frame's ``_core.ippe_square_batch`` ``(status, R (2, 3, 3),
        p (2, 3))`` when the Python path's :meth:`estimate_all` computed them in one call.

        Returns:
            ``(observation or None, reject reason or None, ambiguous)``.
        """
        if self.backend == "cpp" and ippe is None:
            obs, reasons, res = self._estimate_core(t, [tag_id], [corners], [predicted])
            return obs[0], reasons[0], bool(res[1][0])
        return self._estimate_python(t, tag_id, corners, predicted, ippe)

    def estimate_rows(
        self,
        t: float,
        ids: Sequence[int],
        corners: Sequence[np.ndarray] | np.ndarray,
        predicted: Prediction | None,
        stats: CameraStats,
    ) -> list[MarkerObservation]:
        """:meth:`estimate_all` of the tags ``ids`` with their corners ((n, 4, 2) or n (4, 2)),
        without :class:`Detection` objects (the C++ path: one call for the frame)."""
        if self.backend != "cpp":
            dets = [Detection(i, c) for i, c in zip(ids, corners, strict=True)]
            return self.estimate_all(t, dets, predicted, stats)
        get = predicted.get if predicted is not None else None
        obs, _, res = self._estimate_core(
            t, ids, corners, [get(i) for i in ids] if get is not None else [None] * len(ids)
        )
        count_frame(stats, res[0], res[1])
        return [o for o in obs if o is not None]

    def _estimate_core(
        self,
        t: float,
        ids: Sequence[int],
        corners: Sequence[np.ndarray] | np.ndarray,
        predicted: Sequence[Sequence[Any] | None],
    ) -> tuple[list[MarkerObservation | None], list[str | None], tuple[np.ndarray, ...]]:
        """All tags of a frame in one C++ call (``_core.PoseEstimator.estimate_frame``, the same
        steps as :meth:`_estimate_python`); per tag: observation or None, reason or None; and the
        call's arrays."""
        n = len(ids)
        C = np.array(corners, dtype=float).reshape(n, 4, 2)
        has = np.zeros(n, dtype=bool)
        P, Q, S = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 6, 6))
        for k, pr in enumerate(predicted):
            if pr is not None:
                has[k] = True
                P[k], Q[k] = pr[0], pr[1]
                if len(pr) > 2:
                    S[k] = pr[2]
        res = self._core.estimate_frame(C.reshape(n, 8), self.sigmas(C), has, P, Q, S)
        obs, reasons = observations_from(t, ids, C, res)
        return obs, reasons, res

    def sigmas(self, corners: np.ndarray) -> np.ndarray:
        """Corner noise sigma_c (n,) of n tags' corners (n, 4, 2): the calibrated table at each
        tag's mean side, or the one sigma_c."""
        table = self.noise_table
        if table is None:
            return np.full(len(corners), self._sigma)
        sides = np.linalg.norm(corners[:, [1, 2, 3, 0]] - corners, axis=2).mean(axis=1)
        return np.interp(sides, table.side_px, table.sigma_px)

    def _estimate_python(
        self,
        t: float,
        tag_id: int,
        corners: np.ndarray,
        predicted: Sequence[Any] | None = None,
        ippe: tuple[int, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[MarkerObservation | None, str | None, bool]:
        """:meth:`estimate` in Python and numpy (the reference of the C++ path)."""
        s = self.settings
        corners = np.asarray(corners, dtype=float).reshape(4, 2)
        reason = self.corner_gates(corners)
        if reason is not None:
            return None, reason, False
        sigma = self.sigma_c(corners)
        if ippe is None:
            st, R_ip, p_ip, _ = _core.ippe_square_batch(self._K_core, self.size, corners)
            ippe = (int(st[0]), R_ip[0], p_ip[0])
        flat = corners.reshape(8)
        sols = []
        # Both IPPE solutions (C++, as OpenCV's SOLVEPNP_IPPE_SQUARE), the better one first.
        for i in range(2 if ippe[0] == 0 else 0):
            p, R = ippe[2][i], ippe[1][i]
            if p[2] <= 0.0:
                continue
            if s.refine:
                # IPPE is close to, not at, the maximum-likelihood pose: polish each solution.
                status, p_r, R_r, err_r, _ = self.model.refine_pose(self.size, flat, p, R)
                if status == _core.CameraStatus.ok and p_r[2] > 0.0:
                    sols.append((float(err_r), np.asarray(p_r), np.asarray(R_r)))
                    continue
            sols.append((self.model.reprojection_rms(self.size, flat, p, R), p, R))
        if not sols:
            return None, "behind", False
        sols.sort(key=lambda e: e[0])
        if len(sols) == 2 and np.linalg.norm(_rotvec(sols[0][2].T @ sols[1][2])) < _SAME_MODE_RAD:
            sols = sols[:1]  # both refined into the same minimum
        modes = []
        for err, p_CM, R_CM in sols:
            m = self.model.measure(self.size, p_CM, R_CM, sigma)
            if m.status != _core.CameraStatus.ok:
                modes.append((err, p_CM, R_CM, m, None, None))
                continue
            cos_view = self.view_cosine(p_CM, R_CM)
            cov_C = self._floored(np.asarray(m.cov_C), corners, cos_view, sigma)
            cov_B = np.asarray(self.model.covariance_to_body(cov_C)[0])
            modes.append((err, p_CM, R_CM, m, cov_C, cov_B))
        # Corner log-likelihood -SSE / (2 sigma^2), SSE = 4 rms^2; then the prediction's density.
        log_c = np.array([-2.0 * e[0] ** 2 / sigma**2 for e in modes])
        log_p = log_c.copy()
        if predicted is not None:
            for j, (_, _, _, m, _, cov_B) in enumerate(modes):
                log_p[j] += self._log_predictive(m, cov_B, predicted)
        k = int(np.argmax(log_p))
        w_post = _weights(log_p)
        if k != 0 and w_post[0] >= _UNDECIDED and self._overlap(modes):
            k = 0  # the prediction does not decide between overlapping modes: the corners do
        w_corner = _weights(log_c)
        ambiguous = len(modes) == 2 and float(w_post[1 - k]) > 0.01
        err, p_CM, R_CM, m, cov_C, cov_B = modes[k]
        if err > s.max_reprojection_px:
            return None, "reprojection", ambiguous
        if self.view_cosine(p_CM, R_CM) < self._cos_max:
            return None, "oblique", ambiguous
        if cov_C is None or cov_B is None:
            return (
                None,
                "behind" if m.status == _core.CameraStatus.behind_camera else "degenerate",
                ambiguous,
            )
        cov = cov_B
        alt: dict[str, Any] = {}
        if len(modes) == 2 and modes[1 - k][4] is not None:
            o = modes[1 - k]
            w2 = float(w_post[1 - k])
            if s.inflate_ambiguous and w2 > 1e-6:
                # Moments of the two-mode posterior about the chosen mode: cov + w2 d d^T.
                d = np.concatenate([o[1] - p_CM, _rotvec(R_CM.T @ o[2])])
                cov = np.asarray(self.model.covariance_to_body(cov_C + w2 * np.outer(d, d))[0])
            alt = {
                "mode_cov": _sym(cov_B),
                "alt_p_B": np.array(o[3].p_BM),
                "alt_q_B": np.array(o[3].q_BM),
                "alt_cov": _sym(o[5]),
                "alt_weight": w2,
                "alt_corner_weight": float(w_corner[1 - k]),
            }
        obs = MarkerObservation(
            id=int(tag_id),
            t=float(t),
            p_B=np.array(m.p_BM),
            q_B=np.array(m.q_BM),
            cov=_sym(cov),
            corners=corners.copy(),
            reprojection_error=float(err),
            **alt,
        )
        return obs, None, ambiguous

    def _floored(
        self, cov_C: np.ndarray, corners: np.ndarray, cos_view: float, sigma: float
    ) -> np.ndarray:
        """Covariance with the in-plane rotation variances raised to the tilt floor."""
        if not self.settings.tilt_floor:
            return cov_C
        floor = tilt_variance(side_px(corners) / sigma, cos_view)
        if floor <= 0.0:
            return cov_C
        B = 0.5 * (cov_C[3:5, 3:5] + cov_C[3:5, 3:5].T)
        lam, V = np.linalg.eigh(B)
        extra = (V * np.maximum(floor - lam, 0.0)) @ V.T
        # Widen the tilt's marginal, keep the rest's distribution given the tilt (the first-order
        # one): G = [C_xT C_TT^-1; I] maps the extra tilt variance onto the correlated position.
        G = np.linalg.solve(B, cov_C[3:5, :]).T
        return cov_C + G @ extra @ G.T  # PSD: only raises

    @staticmethod
    def _overlap(modes: list[Any]) -> bool:
        """Two modes within each other's 99 % region (near frontal they straddle the truth)."""
        (_, p1, R1, _, C1, _), (_, p2, R2, _, C2, _) = modes
        if C1 is None or C2 is None:
            return False
        d = np.concatenate([p2 - p1, _rotvec(R1.T @ R2)])
        return bool(d @ np.linalg.solve(C1 + C2, d) <= _CHI2_6_99)

    @staticmethod
    def _log_predictive(m: Any, cov_B: np.ndarray | None, predicted: Sequence[Any]) -> float:
        """log N(r; 0, S + R) of a mode against the prediction ``(p_B, q_B[, S])``."""
        if cov_B is None:
            return -math.inf
        p_pred, q_pred = np.asarray(predicted[0], dtype=float), np.asarray(predicted[1], float)
        S = np.asarray(predicted[2], dtype=float) if len(predicted) > 2 else np.zeros((6, 6))
        r = np.concatenate(
            [
                np.asarray(m.p_BM) - p_pred,
                _rotvec(quat_to_matrix(q_pred).T @ quat_to_matrix(np.asarray(m.q_BM))),
            ]
        )
        C = _sym(S + cov_B)
        try:
            L = np.linalg.cholesky(C)
        except np.linalg.LinAlgError:
            return -math.inf
        z = np.linalg.solve(L, r)
        return float(-0.5 * z @ z - np.log(np.diag(L)).sum())

    def estimate_all(
        self,
        t: float,
        detections: Iterable[Detection],
        predicted: Prediction | None,
        stats: CameraStats,
    ) -> list[MarkerObservation]:
        """:meth:`estimate` for each detection, counting rejections in ``stats``."""
        dets = list(detections)
        if self.backend == "cpp":
            return self.estimate_rows(
                t, [d.id for d in dets], [d.corners for d in dets], predicted, stats
            )
        out = []
        # IPPE of all tags of the frame in one C++ call.
        corners = np.array([np.asarray(d.corners, dtype=float).reshape(8) for d in dets])
        st, R_ip, p_ip, _ = _core.ippe_square_batch(self._K_core, self.size, corners.reshape(-1, 8))
        for k, det in enumerate(dets):
            pred = predicted.get(det.id) if predicted is not None else None
            obs, reason, ambiguous = self._estimate_python(
                t, det.id, det.corners, pred, ippe=(int(st[k]), R_ip[k], p_ip[k])
            )
            stats.ambiguous += int(ambiguous)
            if obs is None:
                stats.rejected[reason or "degenerate"] += 1
            else:
                out.append(obs)
        stats.observations += len(out)
        return out


def side_px(corners: np.ndarray) -> float:
    """Mean side (px) of a tag's image quadrilateral."""
    c = np.asarray(corners, dtype=float).reshape(4, 2)
    return float(np.mean(np.linalg.norm(c[[1, 2, 3, 0]] - c, axis=1)))


def look_at(
    params: Any,
    target_W: Sequence[float],
    camera_W: Sequence[float],
    up_W: Sequence[float] = (0.0, 1.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Body pose ``(p_WB, q_WB)`` whose camera sits at ``camera_W`` and looks at ``target_W``.

    The image's up direction (``-y_C``) is as close to ``up_W`` as possible.
    """
    p = to_core_params(params)
    c = np.asarray(camera_W, dtype=float)
    z = np.asarray(target_W, dtype=float) - c
    if np.linalg.norm(z) == 0.0:
        raise ValueError("look_at: target and camera coincide")
    z /= np.linalg.norm(z)
    up = np.asarray(up_W, dtype=float)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R_WC = np.column_stack([x, np.cross(z, x), z])
    R_WB = R_WC @ np.asarray(p.R_BC).T
    return c - R_WB @ np.asarray(p.p_BC), matrix_to_quat(R_WB)


def marker_in_body(
    marker: MarkerSpec, p_WB: Sequence[float], q_WB: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """True pose ``(p_BM, R_BM)`` of a marker in the body frame of a body at ``(p_WB, q_WB)``."""
    R_WB = quat_to_matrix(np.asarray(q_WB, dtype=float))
    return R_WB.T @ (marker.p_WM - np.asarray(p_WB, dtype=float)), R_WB.T @ marker.R_WM


def pose_error(obs: MarkerObservation, p_BM: np.ndarray, R_BM: np.ndarray) -> np.ndarray:
    """Error ``[p_est - p_true, Log(R_true^T R_est)]``, shape (6,), of an observation."""
    dtheta = _rotvec(np.asarray(R_BM).T @ quat_to_matrix(obs.q_B))
    return np.concatenate([np.asarray(obs.p_B) - np.asarray(p_BM), dtheta])


_CHI2_3_99 = 11.345  # chi-square 99 % quantile, 3 dof
_CHI2_6_99 = 16.812  # 6 dof
_UNDECIDED = 0.05  # posterior weight of the corners' favourite above which it is kept (overlap)
# Two refined IPPE modes closer than this are the same minimum (near frontal the refinement stops
# in a flat valley, 1e-6-1e-5 rad apart; the former cv2.Rodrigues test had this threshold in effect).
_SAME_MODE_RAD = 1e-5


# _core.PoseReject's values in order (0 = none).
def observations_from(
    t: float, ids: Sequence[int], corners: np.ndarray, result: tuple[np.ndarray, ...]
) -> tuple[list[MarkerObservation | None], list[str | None]]:
    """Per tag, the observation (None if rejected) and the reject reason (None if kept), from the
    C++ pose path's frame result (``estimate_frame``, ``FrameFusion.estimates``) of tags ``ids``
    with ``corners`` (n, 4, 2)."""
    rej, _, err, p, q, cov, has_alt, mcov, ap, aq, acov, aw, acw = result
    obs: list[MarkerObservation | None] = []
    reasons: list[str | None] = []
    alt_flags, err_l, aw_l, acw_l = has_alt.tolist(), err.tolist(), aw.tolist(), acw.tolist()
    for k, r in enumerate(rej.tolist()):
        if r:
            obs.append(None)
            reasons.append(_CORE_REASONS[r])
            continue
        alt: dict[str, Any] = {}
        if alt_flags[k]:
            alt = {
                "mode_cov": mcov[k],
                "alt_p_B": ap[k],
                "alt_q_B": aq[k],
                "alt_cov": acov[k],
                "alt_weight": aw_l[k],
                "alt_corner_weight": acw_l[k],
            }
        obs.append(
            MarkerObservation(
                id=int(ids[k]),
                t=float(t),
                p_B=p[k],
                q_B=q[k],
                cov=cov[k],
                corners=corners[k],
                reprojection_error=err_l[k],
                **alt,
            )
        )
        reasons.append(None)
    return obs, reasons


_CORE_REASONS = (None, "border", "small", "behind", "oblique", "reprojection", "degenerate")


def count_frame(stats: CameraStats, reject: np.ndarray, ambiguous: np.ndarray) -> int:
    """A frame's C++ pose results (the reject codes and ambiguous flags of ``estimate_frame`` or
    ``FrameFusion.run``) into the camera's counters; returns the observations."""
    codes = np.bincount(np.asarray(reject, dtype=np.int64), minlength=len(_CORE_REASONS))
    kept = int(codes[0])
    add_frame_counts(stats, codes.tolist(), int(np.asarray(ambiguous).sum()), kept)
    return kept


def add_frame_counts(
    stats: CameraStats, rejected: Sequence[int], ambiguous: int, observations: int
) -> None:
    """Counters of C++ frames (``_core.LoopRunner``) into the camera's: ``rejected`` by reject
    code (PoseReject, index 0 unused), the ambiguous tags and the observations."""
    for code, k in enumerate(rejected):
        if code and k:
            stats.rejected[_CORE_REASONS[code]] += int(k)
    stats.ambiguous += int(ambiguous)
    stats.observations += int(observations)


def is_mirror_pose(obs: MarkerObservation, R_BM: np.ndarray) -> bool:
    """True when the observation's chosen pose is the mirror one: the other IPPE mode is at most
    half as far from the true orientation ``R_BM`` and the truth lies outside the chosen mode's own
    99 % region (near frontal both modes can straddle the truth: neither is then the mirror)."""
    if obs.alt_q_B is None:
        return False
    R = np.asarray(R_BM, dtype=float)
    e_c = _rotvec(R.T @ quat_to_matrix(obs.q_B))
    e_a = _rotvec(R.T @ quat_to_matrix(obs.alt_q_B))
    if np.linalg.norm(e_a) >= 0.5 * np.linalg.norm(e_c):
        return False
    C = np.asarray(obs.mode_cov if obs.mode_cov is not None else obs.cov)[3:, 3:]
    return bool(e_c @ np.linalg.solve(C, e_c) > _CHI2_3_99)
