"""Pinhole intrinsics of the platform camera and their check against a MuJoCo camera.

Square pixels, ``f = (width / 2) / tan(fov_h / 2)``, principal point ``(width / 2, height / 2)`` in the
continuous pixel coordinates in which pixel ``(i, j)`` covers ``[i, i + 1) x [j, j + 1)``; the AprilTag
detector and OpenGL both use them. A MuJoCo camera with
``fovy = degrees(2 atan(tan(fov_h / 2) height / width))`` has exactly these intrinsics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from ..errors import ConfigError

__all__ = [
    "Intrinsics",
    "check_mujoco_camera",
    "default_camera_params",
    "fovy_deg",
    "intrinsics",
    "mujoco_intrinsics",
    "to_core_params",
]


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


def default_camera_params() -> _core.CameraParams:
    """The formats.md example camera: looks down, fov_h = pi/2, 640x480, 1 px noise, 60 Hz."""
    p = _core.CameraParams()
    p.fov_h, p.width, p.height, p.pixel_noise, p.rate = math.pi / 2, 640, 480, 1.0, 60.0
    p.R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    p.p_BC = np.array([0.0, 0.0, -0.05])
    return p
