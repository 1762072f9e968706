"""The rendered camera: an off-screen grayscale render of the MuJoCo onboard camera (no shadows,
reflections or anti-aliasing), AprilTag detection, then the shared pose path; and the OpenGL back end."""

from __future__ import annotations

import ctypes
import os
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np

from ..rotations import matrix_to_quat
from ..sim.markers import MarkerSpec, apply_textures, mjcf_fragments, visual_xml
from .detector import AprilTagDetector, Detection, DetectorSettings, refine_corners
from .intrinsics import _camera_id, check_mujoco_camera, fovy_deg, to_core_params
from .observation import CameraStats, MarkerObservation, Prediction
from .pose import PoseEstimator, PoseSettings

__all__ = ["NEAR_CLIP_M", "RenderedCamera", "mocap_scene_xml", "select_gl_backend"]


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


NEAR_CLIP_M = 0.02  # near clipping distance the rendered camera enforces, m


class RenderedCamera:
    """Off-screen grayscale render of a MuJoCo camera, AprilTag detection, then the shared path.

    On construction it writes the tag textures (:func:`pcnmpc.sim.markers.apply_textures`), turns
    shadows and anti-aliasing off and enlarges the off-screen buffer if needed
    (``model.vis.quality.shadowsize = offsamples = 0``, ``model.vis.global_.offwidth/offheight``:
    the world MJCF should say so itself, see :func:`pcnmpc.sim.markers.visual_xml`), brings the near
    clipping plane to at most ``NEAR_CLIP_M`` (``vis.map.znear`` is relative to ``stat.extent``,
    0.2 m in a 20 m world), checks the MuJoCo camera against the platform camera
    (:func:`check_mujoco_camera`) and creates the renderer. Shadows, reflections, skybox, fog and
    haze are switched off in the scene flags; sites are hidden.

    Args:
        model, data: the compiled MjModel (textures declared by
            :func:`pcnmpc.sim.markers.mjcf_fragments`) and the MjData whose state is rendered.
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
                "was set; export MUJOCO_GL=egl (or call pcnmpc.vision.select_gl_backend() before "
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
        self._detector = AprilTagDetector(self.detector_settings)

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
