"""Camera front end: rendered (MuJoCo + AprilTag) and geometric cameras with one output type.

Both cameras end in the same path (:class:`PoseEstimator`): the 4 corners of a tag in AprilTag's
order -> IPPE (``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)``, both solutions kept) -> choice by
reprojection error and, when the caller predicts the pose, by agreement with the prediction ->
gates -> pose covariance ``sigma_c^2 (J^T J)^-1`` of paper eq. 9 from the C++ core -> transport into
the body frame -> :class:`pcnmpc.observation.MarkerObservation`.

- :class:`RenderedCamera` renders the onboard camera of a MuJoCo model off-screen (grayscale, no
  shadows, reflections or anti-aliasing) and detects tags with ``pupil-apriltags``.
- :class:`GeometricCamera` projects the true corners with the same intrinsics and adds Gaussian
  pixel noise ``sigma_c``; markers behind the camera, outside the image, too small or seen too
  obliquely are dropped by the same gates.

Both are called as ``camera.observe(t, p_WB, q_WB, predicted=None)`` (the rendered camera renders
the MuJoCo data it was built with and ignores the pose arguments).

Intrinsics: square pixels, ``f = (width / 2) / tan(fov_h / 2)``, principal point ``(width / 2,
height / 2)`` in the continuous pixel coordinates in which pixel ``(i, j)`` covers ``[i, i + 1) x
[j, j + 1)``; the AprilTag detector and OpenGL both use them. A MuJoCo camera with
``fovy = degrees(2 atan(tan(fov_h / 2) height / width))`` has exactly these intrinsics.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from . import _core, tags
from .errors import ConfigError
from .markers import (
    MarkerSpec,
    apply_textures,
    check_markers,
    matrix_to_quat,
    mjcf_fragments,
    visual_xml,
)
from .metrics import quat_to_matrix
from .observation import MarkerObservation

__all__ = [
    "Camera",
    "CameraStats",
    "Detection",
    "DetectorSettings",
    "GeometricCamera",
    "Intrinsics",
    "PoseEstimator",
    "PoseSettings",
    "RenderedCamera",
    "benchmark_frames",
    "check_mujoco_camera",
    "default_camera_params",
    "fovy_deg",
    "intrinsics",
    "look_at",
    "marker_in_body",
    "mocap_scene_xml",
    "pose_error",
    "mujoco_intrinsics",
    "select_gl_backend",
    "to_core_params",
]


# --------------------------------------------------------------------------------------------
# OpenGL backend


def select_gl_backend() -> str:
    """Choose ``MUJOCO_GL`` before MuJoCo is imported; returns the backend in force.

    Keeps a value the user set. Otherwise, on Linux: ``egl`` when ``libEGL`` loads (Mesa's llvmpipe
    renders on the CPU), else ``osmesa`` when ``libOSMesa`` loads (gone from Mesa 25.1 on). MuJoCo
    reads the variable once at import: after ``import mujoco`` this only reports.
    """
    current = os.environ.get("MUJOCO_GL", "")
    if current or "mujoco" in sys.modules or not sys.platform.startswith("linux"):
        return current
    candidates = (
        ("egl", ("libEGL.so.1", "libEGL.so")),
        ("osmesa", ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")),
    )
    for backend, libs in candidates:
        for lib in libs:
            try:
                ctypes.CDLL(lib)
            except OSError:
                continue
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return backend
    return ""


# --------------------------------------------------------------------------------------------
# Intrinsics


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics: square pixels ``fx = fy = f``, principal point ``(cx, cy)``."""

    f: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.f, 0.0, self.cx], [0.0, self.f, self.cy], [0.0, 0.0, 1.0]])


_PARAM_FIELDS = ("p_BC", "R_BC", "fov_h", "width", "height", "pixel_noise", "rate")


def to_core_params(params: Any, source: str | None = None) -> _core.CameraParams:
    """A validated ``_core.CameraParams`` from a CameraParams or an object/mapping with its fields.

    Accepts ``pcnmpc.config.CameraConfig`` (``position`` for ``p_BC``, ``resolution``) too.

    Raises:
        ConfigError: a field is missing or meaningless (``camera.fov_h: must be in (0, pi)``).
    """
    if isinstance(params, _core.CameraParams):
        values = {k: getattr(params, k) for k in _PARAM_FIELDS}
    else:

        def get(name: str) -> Any:
            if isinstance(params, Mapping):
                return params.get(name)
            return getattr(params, name, None)

        values = {}
        for k in _PARAM_FIELDS:
            v = get(k)
            if v is None and k == "p_BC":
                v = get("position")  # pcnmpc.config.CameraConfig's name
            if v is None and k in ("width", "height") and get("resolution") is not None:
                v = get("resolution")[0 if k == "width" else 1]
            if v is None and k == "rate":
                v = 60.0
            if v is None:
                raise ConfigError(source, f"camera.{k}", "missing")
            values[k] = v
    fov_h = float(values["fov_h"])
    if not (0.0 < fov_h < math.pi):
        raise ConfigError(source, "camera.fov_h", f"must be in (0, pi), got {fov_h}")
    for k in ("width", "height"):
        v = values[k]
        if int(v) != v or int(v) < 2:
            raise ConfigError(source, f"camera.{k}", f"must be an integer >= 2, got {v}")
    sigma = float(values["pixel_noise"])
    if not (sigma > 0.0 and math.isfinite(sigma)):
        raise ConfigError(source, "camera.pixel_noise", f"must be positive, got {sigma}")
    rate = float(values["rate"])
    if not (rate > 0.0 and math.isfinite(rate)):
        raise ConfigError(source, "camera.rate", f"must be positive, got {rate}")
    p = np.asarray(values["p_BC"], dtype=float).reshape(-1)
    R = np.asarray(values["R_BC"], dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ConfigError(source, "camera.p_BC", "must be 3 finite numbers")
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ConfigError(source, "camera.R_BC", "must be a finite 3x3 matrix")
    if np.linalg.norm(R.T @ R - np.eye(3)) > 1e-6 or np.linalg.det(R) < 0.0:
        raise ConfigError(source, "camera.R_BC", "is not a rotation matrix")
    out = _core.CameraParams()
    out.p_BC, out.R_BC, out.fov_h = p, R, fov_h
    out.width, out.height = int(values["width"]), int(values["height"])
    out.pixel_noise, out.rate = sigma, rate
    return out


def intrinsics(params: Any) -> Intrinsics:
    """Intrinsics of a platform camera (square pixels, principal point at the image centre)."""
    K = _core.Intrinsics.from_params(to_core_params(params))
    return Intrinsics(K.f, K.cx, K.cy, K.width, K.height)


def fovy_deg(params: Any) -> float:
    """MuJoCo's vertical ``fovy`` (degrees) for a camera of horizontal FoV fov_h and its image."""
    p = to_core_params(params)
    return math.degrees(2.0 * math.atan(math.tan(0.5 * p.fov_h) * p.height / p.width))


def _camera_id(model: Any, camera: str | int) -> int:
    import mujoco

    if isinstance(camera, str):
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise ValueError(f"MuJoCo model has no camera named {camera!r}")
        return int(cam_id)
    if not 0 <= int(camera) < model.ncam:
        raise ValueError(f"camera id {camera} outside [0, {model.ncam})")
    return int(camera)


def mujoco_intrinsics(model: Any, camera: str | int, width: int, height: int) -> Intrinsics:
    """Intrinsics of a MuJoCo perspective camera rendered at ``width x height``.

    ``fovy`` is vertical, in degrees: ``f = (height / 2) / tan(fovy / 2)``, principal point at the
    centre. Cameras given by ``sensorsize``/``focal`` or orthographic ones are refused.
    """
    cam_id = _camera_id(model, camera)
    if int(model.cam_projection[cam_id]) != 0:
        raise ValueError("orthographic MuJoCo cameras are not supported")
    if np.any(np.asarray(model.cam_sensorsize[cam_id]) > 0.0):
        raise ValueError("MuJoCo cameras given by sensorsize/focal are not supported; use fovy")
    fovy = math.radians(float(model.cam_fovy[cam_id]))
    f = 0.5 * height / math.tan(0.5 * fovy)
    return Intrinsics(f, 0.5 * width, 0.5 * height, int(width), int(height))


def check_mujoco_camera(
    model: Any, camera: str | int, params: Any, *, rtol: float = 1e-6, check_mount: bool = True
) -> Intrinsics:
    """Check that a MuJoCo camera matches the platform camera; returns its intrinsics.

    Compares the focal lengths (relative ``rtol``) and, with ``check_mount``, the camera's pose in
    its parent body with ``(p_BC, R_BC diag(1, -1, -1))`` (MuJoCo cameras look along -z, y up).

    Raises:
        ConfigError: on a mismatch, naming what differs.
    """
    p = to_core_params(params)
    mine = intrinsics(p)
    theirs = mujoco_intrinsics(model, camera, p.width, p.height)
    if abs(theirs.f - mine.f) > rtol * mine.f:
        raise ConfigError(
            "mjcf",
            "camera.fovy",
            f"focal {theirs.f:.6f} px differs from the platform's {mine.f:.6f} px "
            f"(fovy should be {fovy_deg(p):.9g} deg)",
        )
    if check_mount:
        import mujoco

        cam_id = _camera_id(model, camera)
        R_mj = np.empty(9)
        mujoco.mju_quat2Mat(R_mj, np.asarray(model.cam_quat[cam_id], dtype=float))
        R_expected = np.asarray(p.R_BC) @ np.diag([1.0, -1.0, -1.0])
        if np.abs(R_mj.reshape(3, 3) - R_expected).max() > 1e-6:
            raise ConfigError(
                "mjcf", "camera.quat", "camera orientation is not R_BC diag(1, -1, -1)"
            )
        if np.abs(np.asarray(model.cam_pos[cam_id]) - np.asarray(p.p_BC)).max() > 1e-9:
            raise ConfigError("mjcf", "camera.pos", "camera position differs from p_BC")
    return mine


# --------------------------------------------------------------------------------------------
# Settings, detections, statistics


@dataclass(frozen=True)
class DetectorSettings:
    """AprilTag detector (pupil-apriltags, AprilTag 3) settings.

    Attributes:
        decimation: ``quad_decimate``; 1.5 to 2 halves the detection time at 640x480.
        threads: detector threads.
        sigma: ``quad_sigma`` (Gaussian blur before quad detection, px; 0 = none).
        refine_edges: ``refine_edges`` (snap edges to the full-resolution image).
        sharpening: ``decode_sharpening``.
        min_decision_margin: detections with a lower decision margin are rejected.
        max_hamming: detections with more corrected bits are rejected (0: exact codes only).
        refine_corners: refine the detector's corners by line fits to the black square's edges
            (:func:`refine_corners`); cuts corner errors on rendered images about tenfold.
    """

    decimation: float = 1.5
    threads: int = 1
    sigma: float = 0.0
    refine_edges: bool = True
    sharpening: float = 0.25
    min_decision_margin: float = 30.0
    max_hamming: int = 0
    refine_corners: bool = True

    def __post_init__(self) -> None:
        if not self.decimation >= 1.0:
            raise ValueError(f"DetectorSettings.decimation must be >= 1, got {self.decimation}")
        if int(self.threads) < 1:
            raise ValueError(f"DetectorSettings.threads must be >= 1, got {self.threads}")
        if self.sigma < 0.0 or self.sharpening < 0.0:
            raise ValueError("DetectorSettings.sigma and sharpening must be >= 0")
        if not 0 <= int(self.max_hamming) <= 2:
            raise ValueError(f"DetectorSettings.max_hamming must be 0..2, got {self.max_hamming}")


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


@dataclass(frozen=True)
class Detection:
    """One tag found in an image: id and corners in AprilTag order, shape (4, 2), px."""

    id: int
    corners: np.ndarray
    hamming: int = 0
    decision_margin: float = float("inf")


REJECT_REASONS = (
    "hamming",
    "decision_margin",
    "unknown_id",
    "border",
    "small",
    "behind",
    "oblique",
    "reprojection",
    "degenerate",
)


@dataclass
class CameraStats:
    """Counters and timings of a camera (last frame timings, cumulated counters)."""

    frames: int = 0
    observations: int = 0
    ambiguous: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    render_ms: float = 0.0
    detect_ms: float = 0.0
    pose_ms: float = 0.0
    total_ms: float = 0.0


NEAR_CLIP_M = 0.02  # near clipping distance the rendered camera enforces, m

Prediction = Mapping[int, tuple[np.ndarray, np.ndarray]]
"""Predicted marker poses in the body frame, ``{id: (p_BM (3,), q_BM [w, x, y, z])}``."""


class Camera(Protocol):
    """What the closed loop calls at the camera rate, in either mode."""

    stats: CameraStats

    def observe(
        self,
        t: float,
        p_WB: np.ndarray | None = None,
        q_WB: np.ndarray | None = None,
        predicted: Prediction | None = None,
    ) -> list[MarkerObservation]: ...


# --------------------------------------------------------------------------------------------
# Shared pose path


_quat_to_matrix = quat_to_matrix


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
            R_CM_pred = self._R_BC.T @ _quat_to_matrix(predicted[1])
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


def refine_corners(image: np.ndarray, corners: np.ndarray, max_shift_px: float = 1.5) -> np.ndarray:
    """Sub-pixel corners of a tag's black square from straight-line fits to its 4 edges.

    Along each edge (away from the corners) the grayscale profile across the edge is sampled
    (bilinear) within the black and white rings; the edge point is the centroid of the profile's
    gradient, a line is fitted to the points by total least squares and adjacent lines are
    intersected (C++, about 30 us per tag). A corner that would move by more than
    ``max_shift_px`` keeps the detector's value; tags under ~8 px per side are left as they are.

    Args:
        image: grayscale image, uint8 (H, W).
        corners: the detector's corners (4, 2), AprilTag order.

    Returns:
        Refined corners (4, 2).
    """
    img = np.ascontiguousarray(image, dtype=np.uint8)
    out, _ = _core.refine_tag_corners(
        img, np.asarray(corners, dtype=float).reshape(4, 2), max_shift_px
    )
    return np.asarray(out)


# --------------------------------------------------------------------------------------------
# Geometric camera


class GeometricCamera:
    """Projected true corners plus Gaussian pixel noise, then the shared pose path.

    A marker is seen when all corners are in front of the camera (depth > 1 cm) and the gates of
    :class:`PoseSettings` pass on the true corners: inside the image by ``border_px``, shortest
    side >= ``min_side_px`` and view angle <= ``max_view_angle_deg`` (75 deg by default). The noisy
    corners then go through the same gates and IPPE as a rendered image's.

    Args:
        params: the platform camera (its ``pixel_noise`` is sigma_c).
        markers: the scene's markers.
        size: side of the black square, m.
        rng: random generator of the pixel noise.
        settings: shared pose settings.
    """

    def __init__(
        self,
        params: Any,
        markers: Iterable[MarkerSpec],
        size: float,
        rng: np.random.Generator,
        settings: PoseSettings | None = None,
    ) -> None:
        self.estimator = PoseEstimator(params, size, settings)
        self.markers = check_markers(markers)
        self.rng = rng
        self.stats = CameraStats()
        self._noise = float(self.estimator.params.pixel_noise)
        self._P = np.array([m.p_WM for m in self.markers]).reshape(-1, 3)
        self._R = np.array([m.R_WM for m in self.markers]).reshape(-1, 3, 3)
        self._geom = _core.CameraModel(self.estimator.params, 0.01)

    def marker_poses_camera(
        self, p_WB: np.ndarray, q_WB: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """True marker poses in the camera frame: p_CM (n, 3) and R_CM (n, 3, 3)."""
        est = self.estimator
        R_WB = _quat_to_matrix(np.asarray(q_WB, dtype=float))
        R_WC = R_WB @ np.asarray(est.params.R_BC)
        p_WC = np.asarray(p_WB, dtype=float) + R_WB @ np.asarray(est.params.p_BC)
        p_CM = (self._P - p_WC) @ R_WC
        R_CM = np.einsum("ji,njk->nik", R_WC, self._R)
        return p_CM, R_CM

    def project(self, p_WB: np.ndarray, q_WB: np.ndarray) -> dict[int, np.ndarray]:
        """Noise-free corners (4, 2) of the markers that pass the visibility gates, by id."""
        p_CM, R_CM = self.marker_poses_camera(p_WB, q_WB)
        est = self.estimator
        out = {}
        for i, m in enumerate(self.markers):
            status, c, _ = self._geom.project_marker(est.size, p_CM[i], R_CM[i])
            if status != _core.CameraStatus.ok:
                continue
            c = c.reshape(4, 2)
            if est.corner_gates(c) is not None:
                continue
            if est.view_cosine(p_CM[i], R_CM[i]) < est._cos_max:
                continue
            out[m.id] = c
        return out

    def observe(
        self,
        t: float,
        p_WB: np.ndarray | None = None,
        q_WB: np.ndarray | None = None,
        predicted: Prediction | None = None,
    ) -> list[MarkerObservation]:
        """Observations at time ``t`` of a body at the true pose ``(p_WB, q_WB [w, x, y, z])``."""
        if p_WB is None or q_WB is None:
            raise ValueError("GeometricCamera.observe needs the true body pose p_WB, q_WB")
        t0 = time.perf_counter()
        self.stats.frames += 1
        dets = [
            Detection(i, c + self.rng.normal(0.0, self._noise, size=(4, 2)))
            for i, c in self.project(p_WB, q_WB).items()
        ]
        t1 = time.perf_counter()
        out = self.estimator.estimate_all(t, dets, predicted, self.stats)
        t2 = time.perf_counter()
        self.stats.render_ms, self.stats.detect_ms = 0.0, (t1 - t0) * 1e3
        self.stats.pose_ms, self.stats.total_ms = (t2 - t1) * 1e3, (t2 - t0) * 1e3
        return out


# --------------------------------------------------------------------------------------------
# Rendered camera


class _AprilTagDetector:
    """Owns a ``pupil_apriltags.Detector`` and releases it safely.

    pupil-apriltags 1.0.4 destroys the tag family before the detector, whose destructor then reads
    the family's freed decode table (an intermittent segfault when a detector is collected).
    Clearing the detector's families first avoids it.
    """

    def __init__(self, settings: DetectorSettings) -> None:
        import pupil_apriltags

        self._det = pupil_apriltags.Detector(
            families=tags.FAMILY,
            nthreads=int(settings.threads),
            quad_decimate=float(settings.decimation),
            quad_sigma=float(settings.sigma),
            refine_edges=int(bool(settings.refine_edges)),
            decode_sharpening=float(settings.sharpening),
        )

    def detect(self, image: np.ndarray) -> list[Any]:
        return self._det.detect(image)

    def __del__(self) -> None:
        det = getattr(self, "_det", None)
        if det is not None and getattr(det, "tag_detector_ptr", None) is not None:
            det.libc.apriltag_detector_clear_families(det.tag_detector_ptr)


class RenderedCamera:
    """Off-screen grayscale render of a MuJoCo camera, AprilTag detection, then the shared path.

    On construction it writes the tag textures (:func:`pcnmpc.markers.apply_textures`), turns
    shadows and anti-aliasing off and enlarges the off-screen buffer if needed
    (``model.vis.quality.shadowsize = offsamples = 0``, ``model.vis.global_.offwidth/offheight``:
    the world MJCF should say so itself, see :func:`pcnmpc.markers.visual_xml`), brings the near
    clipping plane to at most ``NEAR_CLIP_M`` (``vis.map.znear`` is relative to ``stat.extent``,
    0.2 m in a 20 m world), checks the MuJoCo camera against the platform camera
    (:func:`check_mujoco_camera`) and creates the renderer. Shadows, reflections, skybox, fog and
    haze are switched off in the scene flags; sites are hidden.

    Args:
        model, data: the compiled MjModel (textures declared by
            :func:`pcnmpc.markers.mjcf_fragments`) and the MjData whose state is rendered.
        params: the platform camera; image size and FoV come from it.
        size: side of the black square of every tag, m.
        camera: MuJoCo camera name or id.
        detector: AprilTag settings.
        settings: shared pose settings.
        known_ids: if given, detections of other ids are rejected (``unknown_id``).
        check_mount: also check the camera's mount in its body against ``p_BC, R_BC``.
        geomgroup: visible geom groups (6 flags); None = MuJoCo's default (0, 1, 2).
    """

    def __init__(
        self,
        model: Any,
        data: Any,
        params: Any,
        size: float,
        *,
        camera: str | int = "onboard",
        detector: DetectorSettings | None = None,
        settings: PoseSettings | None = None,
        known_ids: Iterable[int] | None = None,
        check_mount: bool = True,
        geomgroup: Sequence[int] | None = None,
    ) -> None:
        backend = select_gl_backend()
        if not backend and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RuntimeError(
                "no OpenGL backend for off-screen rendering: MuJoCo was imported before MUJOCO_GL "
                "was set; export MUJOCO_GL=egl (or call pcnmpc.camera.select_gl_backend() before "
                "importing mujoco)"
            )
        import mujoco

        self.estimator = PoseEstimator(params, size, settings)
        p = self.estimator.params
        self.model, self.data = model, data
        self.camera_id = _camera_id(model, camera)
        check_mujoco_camera(model, self.camera_id, p, check_mount=check_mount)
        self.width, self.height = int(p.width), int(p.height)
        self.detector_settings = detector or DetectorSettings()
        self.known_ids = None if known_ids is None else frozenset(int(i) for i in known_ids)
        self.stats = CameraStats()
        apply_textures(model)
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), self.width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), self.height)
        extent = float(model.stat.extent)
        if float(model.vis.map.znear) * extent > NEAR_CLIP_M:
            model.vis.map.znear = NEAR_CLIP_M / extent  # do not clip a marker 0.2 m away
        self._renderer = mujoco.Renderer(model, self.height, self.width)
        flags = self._renderer.scene.flags
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
            flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self._option = mujoco.MjvOption()
        if geomgroup is not None:
            self._option.geomgroup[:] = np.asarray(geomgroup, dtype=np.uint8)
        self._option.sitegroup[:] = 0  # sites are not physical
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.camera_id
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._gray = np.empty((self.height, self.width), dtype=np.uint8)
        self._detector = _AprilTagDetector(self.detector_settings)

    def render(self) -> np.ndarray:
        """Render the current MjData from the camera: grayscale uint8 (height, width), row 0 on top.

        The returned array is reused by the next call: copy it to keep it.
        """
        self._renderer.update_scene(self.data, camera=self._cam, scene_option=self._option)
        self._renderer.render(out=self._rgb)
        cv2.cvtColor(self._rgb, cv2.COLOR_RGB2GRAY, dst=self._gray)
        return self._gray

    def detect(self, image: np.ndarray) -> list[Detection]:
        """AprilTag detections of a grayscale image that pass the Hamming and margin gates."""
        d = self.detector_settings
        out = []
        for r in self._detector.detect(np.ascontiguousarray(image, dtype=np.uint8)):
            if r.hamming > d.max_hamming:
                self.stats.rejected["hamming"] += 1
            elif r.decision_margin < d.min_decision_margin:
                self.stats.rejected["decision_margin"] += 1
            elif self.known_ids is not None and int(r.tag_id) not in self.known_ids:
                self.stats.rejected["unknown_id"] += 1
            else:
                corners = np.asarray(r.corners, dtype=float).reshape(4, 2)
                if d.refine_corners:
                    corners = refine_corners(image, corners)
                out.append(
                    Detection(int(r.tag_id), corners, int(r.hamming), float(r.decision_margin))
                )
        return out

    def observe_image(
        self, t: float, image: np.ndarray, predicted: Prediction | None = None
    ) -> list[MarkerObservation]:
        """Observations from a given grayscale image (of this camera's size)."""
        if image.shape != (self.height, self.width):
            raise ValueError(f"image shape {image.shape} != ({self.height}, {self.width})")
        t0 = time.perf_counter()
        dets = self.detect(image)
        t1 = time.perf_counter()
        out = self.estimator.estimate_all(t, dets, predicted, self.stats)
        self.stats.detect_ms, self.stats.pose_ms = (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3
        return out

    def observe(
        self,
        t: float,
        p_WB: np.ndarray | None = None,
        q_WB: np.ndarray | None = None,
        predicted: Prediction | None = None,
    ) -> list[MarkerObservation]:
        """Render the MjData as it is now, detect, estimate. The pose arguments are not used."""
        t0 = time.perf_counter()
        self.stats.frames += 1
        image = self.render()
        t1 = time.perf_counter()
        out = self.observe_image(t, image, predicted)
        self.stats.render_ms = (t1 - t0) * 1e3
        self.stats.total_ms = (time.perf_counter() - t0) * 1e3
        return out

    def close(self) -> None:
        """Free the renderer's OpenGL context."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> RenderedCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def mocap_scene_xml(
    params: Any,
    markers: Iterable[MarkerSpec],
    size: float,
    *,
    floor: bool = True,
    pixels_per_cell: int = 16,
) -> str:
    """A minimal MJCF for tests and benchmarks: markers, a floor, and a mocap body ``rig`` carrying
    the camera ``onboard`` at the platform's mount (MuJoCo frame ``R_BC diag(1, -1, -1)``).

    The world generator builds the real vehicle; this scene has the same camera rule and the
    ``<visual>`` settings the rendered camera needs.
    """
    p = to_core_params(params)
    asset, body = mjcf_fragments(markers, size, pixels_per_cell=pixels_per_cell)
    q_mj = matrix_to_quat(np.asarray(p.R_BC) @ np.diag([1.0, -1.0, -1.0]))
    pos = " ".join(f"{v:.9g}" for v in np.asarray(p.p_BC))
    quat = " ".join(f"{v:.9g}" for v in q_mj)
    floor_xml = (
        '<geom name="floor" type="plane" size="20 20 0.1" pos="0 0 -0.01" rgba="0.45 0.45 0.45 1"/>'
        if floor
        else ""
    )
    visual = visual_xml(p.width, p.height).replace(
        "</visual>",
        '<headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5" specular="0 0 0"/></visual>',
    )
    return f"""<mujoco model="camera_scene">
{visual}
<asset>
{asset}
</asset>
<worldbody>
{floor_xml}
{body}
<body name="rig" mocap="true" pos="0 0 1">
<camera name="onboard" pos="{pos}" quat="{quat}" fovy="{fovy_deg(p):.12g}"/>
</body>
</worldbody>
</mujoco>
"""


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
    R_WB = _quat_to_matrix(np.asarray(q_WB, dtype=float))
    return R_WB.T @ (marker.p_WM - np.asarray(p_WB, dtype=float)), R_WB.T @ marker.R_WM


def pose_error(obs: MarkerObservation, p_BM: np.ndarray, R_BM: np.ndarray) -> np.ndarray:
    """Error ``[p_est - p_true, Log(R_true^T R_est)]``, shape (6,), of an observation."""
    dtheta = _rotvec(np.asarray(R_BM).T @ _quat_to_matrix(obs.q_B))
    return np.concatenate([np.asarray(obs.p_B) - np.asarray(p_BM), dtheta])


def default_camera_params() -> _core.CameraParams:
    """The formats.md example camera: looks down, fov_h = pi/2, 640x480, 1 px noise, 60 Hz."""
    p = _core.CameraParams()
    p.fov_h, p.width, p.height, p.pixel_noise, p.rate = math.pi / 2, 640, 480, 1.0, 60.0
    p.R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    p.p_BC = np.array([0.0, 0.0, -0.05])
    return p


def benchmark_frames(
    mode: str = "rendered",
    params: Any = None,
    *,
    n_markers: int = 8,
    size: float = 0.2,
    frames: int = 200,
    warmup: int = 10,
    detector: DetectorSettings | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Time one camera frame (render + detect + poses, or project + noise + poses).

    Scene: ``n_markers`` tags of side ``size`` in a grid on the ground, the body flying a small
    circle 1.2 m above them with a few degrees of tilt, every marker in view.

    Returns:
        ``{"median", "p99", "min"}`` of the frame time in microseconds, the medians of the
        stages (``render_us``, ``detect_us``, ``pose_us``), the median number of markers
        observed and the worst position (m) and orientation (deg) errors against the truth.
    """
    from .markers import rpy_deg_to_matrix

    params = to_core_params(params if params is not None else default_camera_params())
    cols = max(1, math.ceil(math.sqrt(2 * n_markers)))
    markers = []
    for i in range(n_markers):
        r, c = divmod(i, cols)
        pos = (
            0.35 * (r - 0.5 * (math.ceil(n_markers / cols) - 1)),
            0.35 * (c - 0.5 * (cols - 1)),
            0,
        )
        markers.append(MarkerSpec(i, pos, (0.0, 0.0, 17.0 * i)))
    rng = np.random.default_rng(seed)
    if mode == "rendered":
        import mujoco

        model = mujoco.MjModel.from_xml_string(mocap_scene_xml(params, markers, size))
        data = mujoco.MjData(model)
        cam: Camera = RenderedCamera(model, data, params, size, detector=detector)
    elif mode == "geometric":
        model = data = None
        cam = GeometricCamera(params, markers, size, rng)
    else:
        raise ValueError(f"mode must be 'rendered' or 'geometric', got {mode!r}")
    totals, stages, seen = [], [], []
    worst_p = worst_r = 0.0
    for k in range(warmup + frames):
        a = 2.0 * math.pi * k / 120.0
        p_WB = np.array([0.08 * math.cos(a), 0.08 * math.sin(a), 1.2])
        q_WB = matrix_to_quat(rpy_deg_to_matrix([4.0 * math.sin(a), 3.0 * math.cos(a), 10.0 * a]))
        if model is not None:
            data.mocap_pos[0], data.mocap_quat[0] = p_WB, q_WB
            mujoco.mj_forward(model, data)
        t0 = time.perf_counter()
        obs = cam.observe(k / 60.0, p_WB, q_WB)
        dt = time.perf_counter() - t0
        if k < warmup:
            continue
        totals.append(dt * 1e6)
        st = cam.stats
        stages.append((st.render_ms * 1e3, st.detect_ms * 1e3, st.pose_ms * 1e3))
        seen.append(len(obs))
        by_id = {m.id: m for m in markers}
        for o in obs:
            e = pose_error(o, *marker_in_body(by_id[o.id], p_WB, q_WB))
            worst_p = max(worst_p, float(np.linalg.norm(e[:3])))
            worst_r = max(worst_r, math.degrees(float(np.linalg.norm(e[3:]))))
    if isinstance(cam, RenderedCamera):
        cam.close()
    t = np.asarray(totals)
    s = np.median(np.asarray(stages), axis=0)
    return {
        "median": float(np.median(t)),
        "p99": float(np.percentile(t, 99)),
        "min": float(t.min()),
        "render_us": float(s[0]),
        "detect_us": float(s[1]),
        "pose_us": float(s[2]),
        "markers_in_scene": n_markers,
        "markers_observed_median": float(np.median(seen)),
        "worst_position_error_m": worst_p,
        "worst_orientation_error_deg": worst_r,
        "resolution": [int(params.width), int(params.height)],
    }


def rotation_error_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle of the rotation between two quaternions ``[w, x, y, z]``, degrees."""
    qa = np.asarray(q_a, dtype=float) / np.linalg.norm(q_a)
    qb = np.asarray(q_b, dtype=float) / np.linalg.norm(q_b)
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(qa @ qb)))))


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``[w, x, y, z]``."""
    return _quat_to_matrix(q)


def quaternion(R: np.ndarray) -> np.ndarray:
    """Quaternion ``[w, x, y, z]`` (w >= 0) of a rotation matrix."""
    return matrix_to_quat(R)
