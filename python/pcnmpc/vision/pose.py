"""The shared pose path of both cameras: the 4 corners of a tag in AprilTag's order -> IPPE
(``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``, both solutions kept) -> choice by reprojection
error and, when the caller predicts the pose, by agreement with the prediction -> gates -> pose
covariance ``sigma_c^2 (J^T J)^-1`` of paper eq. 9 from the C++ core -> transport into the body frame ->
:class:`pcnmpc.vision.observation.MarkerObservation`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .. import _core
from ..rotations import matrix_to_quat, quat_to_matrix
from ..sim import tags
from ..sim.markers import MarkerSpec
from .detector import Detection
from .intrinsics import intrinsics, to_core_params
from .observation import CameraStats, MarkerObservation, Prediction

__all__ = ["PoseEstimator", "PoseSettings", "look_at", "marker_in_body", "pose_error"]


@dataclass(frozen=True)
class PoseSettings:
    """Gates and choices of the shared pose path (both camera modes).

    Attributes:
        border_px: reject a tag with a corner closer than this to the image border (a cut tag).
        min_side_px: reject a tag whose shortest side is below this (too small to be reliable).
        max_view_angle_deg: reject a tag whose normal makes a larger angle with the line of sight
            (seen too obliquely; 75 deg by default: corners of grazing tags are biased by blur).
        max_reprojection_px: reject a pose whose RMS corner reprojection error exceeds this.
        ambiguity_ratio, ambiguity_px: the second IPPE solution is a candidate when its RMS
            reprojection error is below ``max(ratio * e1, e1 + px)``, ``e1`` the best error.
        inflate_ambiguous: unless a prediction chose between two candidates, add ``w2 d d^T`` to
            the covariance, ``d`` the difference to the other IPPE solution and ``w2`` its
            likelihood weight ``1 / (1 + exp(dSSE / (2 sigma_c^2)))``: an ambiguous pose is then
            flagged by its covariance instead of trusted.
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
    return cv2.Rodrigues(np.ascontiguousarray(R, dtype=float))[0].reshape(3)


class PoseEstimator:
    """Corners -> IPPE -> gates -> covariance -> body-frame :class:`MarkerObservation`.

    Args:
        params: the platform camera (CameraParams or an object/mapping with its fields).
        size: side of the black square of every tag, m.
        settings: gates and choices.
    """

    def __init__(self, params: Any, size: float, settings: PoseSettings | None = None) -> None:
        if not (math.isfinite(size) and size > 0.0):
            raise ValueError(f"marker size must be positive, got {size}")
        self.params = to_core_params(params)
        self.model = _core.CameraModel(self.params)
        self.size = float(size)
        self.settings = settings or PoseSettings()
        self.intrinsics = intrinsics(self.params)
        self._K = self.intrinsics.matrix
        self._obj = tags.ippe_object_points(self.size)
        self._R_BC = np.asarray(self.params.R_BC)
        self._sigma = (
            float(self.settings.sigma_c)
            if self.settings.sigma_c is not None
            else float(self.params.pixel_noise)
        )
        self._cos_max = math.cos(math.radians(self.settings.max_view_angle_deg))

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

    def view_cosine(self, p_CM: np.ndarray, R_CM: np.ndarray) -> float:
        """Cosine of the angle between the marker normal and the line of sight to the camera."""
        d = np.linalg.norm(p_CM)
        return float(-(R_CM[:, 2] @ p_CM) / d) if d > 0.0 else -1.0

    def estimate(
        self,
        t: float,
        tag_id: int,
        corners: np.ndarray,
        predicted: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[MarkerObservation | None, str | None, bool]:
        """Pose of one tag from its corners (AprilTag order, (4, 2) px).

        Returns:
            ``(observation or None, reject reason or None, ambiguous)``.
        """
        s = self.settings
        corners = np.asarray(corners, dtype=float).reshape(4, 2)
        reason = self.corner_gates(corners)
        if reason is not None:
            return None, reason, False
        img = np.ascontiguousarray(corners[list(tags.IPPE_ORDER)])
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            self._obj, img, self._K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        flat = corners.reshape(8)
        sols = []
        for i in range(int(n)):
            p = np.asarray(tvecs[i], dtype=float).reshape(3)
            R = cv2.Rodrigues(np.asarray(rvecs[i], dtype=float))[0]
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
        if len(sols) == 2 and np.linalg.norm(_rotvec(sols[0][2].T @ sols[1][2])) < 1e-6:
            sols = sols[:1]  # both refined into the same minimum
        e1 = sols[0][0]
        bound = max(s.ambiguity_ratio * e1, e1 + s.ambiguity_px)
        cands = [sol for sol in sols if sol[0] <= bound]
        ambiguous = len(cands) > 1
        chosen = cands[0]
        if ambiguous and predicted is not None:
            R_CM_pred = self._R_BC.T @ quat_to_matrix(predicted[1])
            chosen = min(cands, key=lambda c: np.linalg.norm(_rotvec(R_CM_pred.T @ c[2])))
        err, p_CM, R_CM = chosen
        if err > s.max_reprojection_px:
            return None, "reprojection", ambiguous
        if self.view_cosine(p_CM, R_CM) < self._cos_max:
            return None, "oblique", ambiguous
        m = self.model.measure(self.size, p_CM, R_CM, self._sigma)
        if m.status != _core.CameraStatus.ok:
            return (
                None,
                "behind" if m.status == _core.CameraStatus.behind_camera else "degenerate",
                ambiguous,
            )
        cov_B = np.asarray(m.cov_B)
        if len(sols) == 2 and s.inflate_ambiguous and not (ambiguous and predicted is not None):
            # Moments of the two-mode posterior about the chosen mode: cov + w2 d d^T, w2 the
            # likelihood weight of the other IPPE solution under Gaussian corner noise.
            other = sols[1] if chosen is sols[0] else sols[0]
            dsse = 4.0 * (other[0] ** 2 - err**2) / (self._sigma**2)
            w2 = 1.0 / (1.0 + math.exp(min(0.5 * dsse, 700.0)))
            if w2 > 1e-6:
                d = np.concatenate([other[1] - p_CM, _rotvec(R_CM.T @ other[2])])
                cov_C = np.asarray(m.cov_C) + w2 * np.outer(d, d)
                cov_B = np.asarray(self.model.covariance_to_body(cov_C)[0])
        obs = MarkerObservation(
            id=int(tag_id),
            t=float(t),
            p_B=np.array(m.p_BM),
            q_B=np.array(m.q_BM),
            cov=0.5 * (cov_B + cov_B.T),
            corners=corners.copy(),
            reprojection_error=float(err),
        )
        return obs, None, ambiguous

    def estimate_all(
        self,
        t: float,
        detections: Iterable[Detection],
        predicted: Prediction | None,
        stats: CameraStats,
    ) -> list[MarkerObservation]:
        """:meth:`estimate` for each detection, counting rejections in ``stats``."""
        out = []
        for det in detections:
            pred = predicted.get(det.id) if predicted is not None else None
            obs, reason, ambiguous = self.estimate(t, det.id, det.corners, pred)
            stats.ambiguous += int(ambiguous)
            if obs is None:
                stats.rejected[reason or "degenerate"] += 1
            else:
                out.append(obs)
        stats.observations += len(out)
        return out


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
