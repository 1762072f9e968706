"""The camera front end: intrinsics, the geometric and the rendered camera, the AprilTag detector and
the shared pose path (IPPE, gates, covariance) that turns a tag's corners into a
:class:`MarkerObservation` for the filter.

Both cameras are called as ``camera.observe(t, p_WB, q_WB, predicted=None)`` (the rendered camera
renders the MuJoCo data it was built with and ignores the pose arguments).
"""

from __future__ import annotations

from .detector import Detection, DetectorSettings, refine_corners
from .geometric import GeometricCamera
from .intrinsics import (
    Intrinsics,
    check_mujoco_camera,
    default_camera_params,
    fovy_deg,
    intrinsics,
    mujoco_intrinsics,
    to_core_params,
)
from .observation import REJECT_REASONS, Camera, CameraStats, MarkerObservation, Prediction
from .pose import (
    PoseEstimator,
    PoseSettings,
    is_mirror_pose,
    look_at,
    marker_in_body,
    pose_error,
    tilt_variance,
)
from .rendered import NEAR_CLIP_M, RenderedCamera, mocap_scene_xml, select_gl_backend

__all__ = [
    "NEAR_CLIP_M",
    "REJECT_REASONS",
    "Camera",
    "CameraStats",
    "Detection",
    "DetectorSettings",
    "GeometricCamera",
    "Intrinsics",
    "MarkerObservation",
    "PoseEstimator",
    "PoseSettings",
    "Prediction",
    "RenderedCamera",
    "check_mujoco_camera",
    "default_camera_params",
    "fovy_deg",
    "intrinsics",
    "is_mirror_pose",
    "look_at",
    "tilt_variance",
    "marker_in_body",
    "mocap_scene_xml",
    "mujoco_intrinsics",
    "pose_error",
    "refine_corners",
    "select_gl_backend",
    "to_core_params",
]
