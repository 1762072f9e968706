"""The rendered camera: an off-screen grayscale render of the MuJoCo onboard camera (no shadows,
reflections or anti-aliasing), AprilTag detection, then the shared pose path; and the OpenGL back end."""

from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np

from .. import _core
from ..rotations import matrix_to_quat
from ..sim.markers import MarkerSpec, apply_textures, mjcf_fragments, visual_xml
from .detector import AprilTagDetector, Detection, DetectorSettings, refine_corners
from .gl import make_renderer
from .intrinsics import _camera_id, check_mujoco_camera, fovy_deg, to_core_params
from .observation import CameraStats, MarkerObservation, Prediction
from .pose import PoseEstimator, PoseSettings
from .roi import Rect, corner_rect, merge_rects, predicted_rects, tile_alignment
from .sensor import SensorModel, apply_sensor, apply_sensor_rects, blur_extent_px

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

# _core.TagDetector's rejection codes.
_TAG_REJECTS = ("hamming", "decision_margin", "unknown_id")


class RenderedCamera:
    """Off-screen grayscale render of a MuJoCo camera, AprilTag detection, then the shared path.

    On construction it writes the tag textures (:func:`pcnmpc.sim.markers.apply_textures`), turns
    shadows and anti-aliasing off (``model.vis.quality.shadowsize = offsamples = 0``: the world
    MJCF should say so itself, see :func:`pcnmpc.sim.markers.visual_xml`), makes the renderer's
    off-screen buffer the image's size and its uniformly lit planes one quad (the model keeps its
    own values, :func:`_coarse_planes`), brings the near
    clipping plane to at most ``NEAR_CLIP_M`` (``vis.map.znear`` is relative to ``stat.extent``,
    0.2 m in a 20 m world), checks the MuJoCo camera against the platform camera
    (:func:`check_mujoco_camera`) and creates the renderer. Shadows, reflections, skybox, fog and
    haze are switched off in the scene flags; sites are hidden.

    Regions of interest (``DetectorSettings.full_frame_every``, default 6): :meth:`observe`, given
    the filter's prediction, applies the sensor model and the AprilTag detector only in
    rectangles around the mapped tags predicted in view (:mod:`pcnmpc.vision.roi`), and to the
    whole image every ``full_frame_every`` frames and whenever no mapped tag is predicted in the
    image (no map yet, a filter reset, a gap between tags), to find new tags. A tag the filter has
    not mapped is then found at the next whole-image frame at the latest (and followed in the
    frames after it, from its last corners). The corners are in full-image pixels and refined on
    the full image, as on a whole-image frame. Such a frame renders only windows of the scene
    around its regions (:meth:`_render_window`); the rest of the image is rendered and gets its
    sensor model when :attr:`last_image` is read (a recorder), with noise of its own stream: the
    pixels the detector saw are the image's, and a run's results do not depend on whether its
    images are read. ``full_frame_every=1``: the whole image at every frame.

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
        sensor: the sensor model applied to each render (:mod:`pcnmpc.vision.sensor`); None: the
            ideal image (MuJoCo's, as it is).
        rng: the sensor's noise generator (default: seeded 0).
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
        sensor: SensorModel | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        select_gl_backend()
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
        extent = float(model.stat.extent)
        if float(model.vis.map.znear) * extent > NEAR_CLIP_M:
            model.vis.map.znear = NEAR_CLIP_M / extent  # do not clip a marker 0.2 m away
        # The off-screen buffer of exactly the image's size (a larger one, 640 x 480 for the
        # world's other views, is cleared whole at every frame: 0.5 ms of 3.5 on llvmpipe); the
        # model keeps its own size for the renderers made after this one.
        off = (int(model.vis.global_.offwidth), int(model.vis.global_.offheight))
        model.vis.global_.offwidth, model.vis.global_.offheight = self.width, self.height
        planes = _coarse_planes(model)
        try:
            self._renderer = make_renderer(model, self.height, self.width)  # or GLBackendError
        finally:
            model.vis.global_.offwidth = max(off[0], self.width)
            model.vis.global_.offheight = max(off[1], self.height)
            for g, spacing in planes:
                model.geom_size[g][2] = spacing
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
        self._cull = _FrustumCull(model, self.camera_id, p, self._option)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._clean = np.empty((self.height, self.width), dtype=np.uint8)  # MuJoCo's image
        self._gray = np.zeros((self.height, self.width), dtype=np.uint8)  # the camera's
        self._scratch = np.empty(self.height * self.width, dtype=np.uint8)  # a window's grey
        self.sensor = sensor if sensor is not None and not sensor.ideal else None
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._K = self.estimator.intrinsics.matrix
        self._mj_velocity = np.zeros(6)
        self._detector = AprilTagDetector(self.detector_settings)
        # The detection, its gates and the corner refinement in one C++ call (None: in Python).
        self._tags = self._detector.core(self.detector_settings, self.known_ids)
        self._align = tile_alignment(self.detector_settings.decimation)
        self._since_full = 0  # frames since the last whole-image search
        # The rest of a region frame: (seed, omega_C, rects, only windows rendered).
        self._pending: tuple[int, Any, list[Rect], bool] | None = None
        # Windows of the scene rendered alone (mujoco.Renderer's context, a private attribute).
        self._window_rendering = all(
            hasattr(self._renderer, a) for a in ("_mjr_context", "_gl_context")
        )
        # glReadPixels of RGBA, MuJoCo's off-screen buffer's own format (None: mjr_readPixels).
        self._read_rgba = _rgba_reader(self._renderer) if self._window_rendering else None
        self._rgba = np.empty(4 * self.height * self.width, dtype=np.uint8)
        self._rgba_address = self._rgba.ctypes.data
        self.last_rects: list[Rect] | None = None  # the last frame's regions (None: whole image)
        self.last_windows: list[Rect] | None = None  # the windows rendered (None: whole image)
        self._tracked: dict[int, tuple[np.ndarray, float]] = {}  # unmapped: corners, motion px
        self._warm_up()

    def _warm_up(self) -> None:
        """Render the scene once whole and once in a window, discarded: llvmpipe compiles its
        shaders (LLVM, 15-20 ms) at the first draws of a context, the first frame of a closed
        loop would wait for them. Every frame renders what it reads (a whole frame clears the
        buffer, a window reads only its own viewport): no image changes."""
        self._render_gl()
        if self._window_rendering:
            self._render_gl([(0, 0, min(self.width, 64), min(self.height, 64))])
        self._clean[...] = 0

    def render(self, omega_C: np.ndarray | None = None) -> np.ndarray:
        """Render the current MjData from the camera: grayscale uint8 (height, width), row 0 on top,
        through the sensor model if there is one (the whole image).

        ``omega_C``: the camera's angular velocity (rad/s, OpenCV camera frame) for the motion
        blur; default: MuJoCo's velocity of the camera. The returned array is reused by the next
        call: copy it to keep it.
        """
        self._render_gl()
        self._sensor_whole(omega_C)
        return self._gray

    def _sensor_whole(self, omega_C: np.ndarray | None) -> None:
        self._pending = None
        self.last_rects = None
        if self.sensor is None:
            np.copyto(self._gray, self._clean)
            return
        if omega_C is None:
            omega_C = self.angular_velocity()
        apply_sensor(self.sensor, self._clean, self._K, omega_C, self._rng, out=self._gray)

    def _render_gl(self, windows: list[Rect] | None = None) -> None:
        """MuJoCo's image of the current MjData into ``self._clean`` (no sensor model); with
        ``windows`` ``[(x0, y0, x1, y1), ...]``, of those windows only (the rest of
        ``self._clean`` is left as it was; see :meth:`_render_window`).

        The moving bodies' geoms (the vehicle's own) are left out of the scene when all of them
        lie outside the camera's view frustum (:class:`_FrustumCull`): they would draw nothing,
        and llvmpipe still transforms, clips and sorts them (0.25 ms a frame)."""
        import mujoco

        r = self._renderer
        if self._cull.outside(self.data):
            mujoco.mjv_updateScene(
                self.model, self.data, self._option, None, self._cam, self._cull.catmask, r.scene
            )
        else:
            r.update_scene(self.data, camera=self._cam, scene_option=self._option)
        if windows is not None:
            for window in windows:
                self._render_window(window)
            return
        self._render_whole()

    def _render_whole(self) -> None:
        """The scene as built, rendered whole into ``self._clean``: ``mujoco.Renderer.render``
        and the conversion to grey, or (:func:`_rgba_reader`) the same render read back as RGBA
        (no conversion to RGB in Mesa), to grey, rows flipped: the same pixels."""
        r = self._renderer
        if self._read_rgba is None:
            r.render(out=self._rgb)
            cv2.cvtColor(self._rgb, cv2.COLOR_RGB2GRAY, dst=self._clean)
            return
        import mujoco

        r._gl_context.make_current()
        mujoco.mjr_render(mujoco.MjrRect(0, 0, self.width, self.height), r.scene, r._mjr_context)
        self._read_gray(0, 0, self.width, self.height)

    def _read_gray(self, x0: int, y0: int, x1: int, y1: int) -> None:
        """The rendered pixels of the viewport ``(0, 0, x1 - x0, y1 - y0)`` (OpenGL's rows, bottom
        first) into ``self._clean[y0:y1, x0:x1]`` as grey, row 0 on top."""
        w, h = x1 - x0, y1 - y0
        n = w * h
        if self._read_rgba is not None:
            self._read_rgba(0, 0, w, h, _GL_RGBA, _GL_UNSIGNED_BYTE, self._rgba_address)
            # COLOR_RGBA2GRAY's grey levels, rows flipped, in one pass (no OpenCV worker woken)
            _core.rgba_to_gray_flipped(
                self._rgba[: 4 * n].reshape(h, w, 4), self._clean[y0:y1, x0:x1]
            )
            return
        import mujoco

        # The window's pixels in the head of the whole frame's buffers (no new arrays).
        rgb = self._rgb.reshape(-1)[: 3 * n].reshape(h, w, 3)
        rect = mujoco.MjrRect(0, 0, w, h)
        mujoco.mjr_readPixels(rgb, None, rect, self._renderer._mjr_context)
        gray = self._scratch[:n].reshape(h, w)
        cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY, dst=gray)
        self._clean[y0:y1, x0:x1] = gray[::-1]  # row 0 on top

    def _render_window(self, region: Rect) -> None:
        """Render the window ``region`` of the scene just built: its frustum is the full one's
        window (OpenGL's off-axis frustum, ``mjvGLCamera.frustum_*``) in a viewport of the
        window's size, so its pixels are the full image's there (up to the rasterizer's rounding
        of the single-precision frustum: 1 grey level on 1e-4 to 2e-3 of them, a pixel on a
        tag's edge falling the other way on 1e-6; tests/test_camera_roi.py). The full frustum
        is restored after, so :meth:`_complete` can render the whole scene of the same instant."""
        import mujoco

        r = self._renderer
        x0, y0, x1, y1 = region
        W, H = self.width, self.height
        cams = [r.scene.camera[k] for k in range(2)]
        saved = [(c.frustum_center, c.frustum_width, c.frustum_bottom, c.frustum_top) for c in cams]
        for c, (cx, hw, b, t) in zip(cams, saved, strict=True):
            if hw == 0.0:  # MuJoCo's default: the half width from the viewport's aspect ratio
                hw = 0.5 * (W / H) * (t - b)
            left, right = cx - hw + 2.0 * hw * x0 / W, cx - hw + 2.0 * hw * x1 / W
            c.frustum_center, c.frustum_width = 0.5 * (left + right), 0.5 * (right - left)
            c.frustum_top, c.frustum_bottom = t - (t - b) * y0 / H, t - (t - b) * y1 / H
        try:
            rect = mujoco.MjrRect(0, 0, x1 - x0, y1 - y0)
            r._gl_context.make_current()
            mujoco.mjr_render(rect, r.scene, r._mjr_context)
            self._read_gray(x0, y0, x1, y1)
        finally:
            for c, (cx, hw, b, t) in zip(cams, saved, strict=True):
                c.frustum_center, c.frustum_width, c.frustum_bottom, c.frustum_top = cx, hw, b, t

    def angular_velocity(self) -> np.ndarray:
        """The camera's angular velocity in its OpenCV frame, rad/s (MuJoCo's camera: y up, -z)."""
        import mujoco

        mujoco.mj_objectVelocity(
            self.model, self.data, mujoco.mjtObj.mjOBJ_CAMERA, self.camera_id, self._mj_velocity, 1
        )
        w = self._mj_velocity[:3]
        return np.array([w[0], -w[1], -w[2]])

    @property
    def last_image(self) -> np.ndarray:
        """The last rendered grayscale image (the buffer the next :meth:`render` overwrites).

        After a frame searched in regions only, the sensor model of the rest of the image is
        applied now (noise from the frame's own seed; the regions keep the pixels the detector
        saw)."""
        self._complete()
        return self._gray

    def _complete(self) -> None:
        """The whole image of a frame searched in regions: the scene of that instant rendered
        whole (when only a window was), the sensor model applied, the regions' pixels kept."""
        if self._pending is None:
            return
        seed, omega_C, rects, windowed = self._pending
        self._pending = None
        if windowed:  # the scene still holds the frame's instant (see _render_window)
            self._render_whole()
        if self.sensor is None:
            full = self._clean.copy()
        else:
            full = apply_sensor(
                self.sensor, self._clean, self._K, omega_C, np.random.default_rng(seed)
            )
        for x0, y0, x1, y1 in rects:
            full[y0:y1, x0:x1] = self._gray[y0:y1, x0:x1]
        self._gray[...] = full

    def _windows(self, rects: list[Rect], omega_C: np.ndarray | None) -> list[Rect] | None:
        """The windows to render for a frame searched in ``rects``: the rectangles grown by the
        motion blur's reach (the sub-frames read that far), merged where they overlap, or None
        (the whole image) when they cover most of the image. Each window costs a render call
        (0.1-0.3 ms on llvmpipe with the planes in one quad), so nearby windows are merged."""
        reach = 0
        if self.sensor is not None and omega_C is not None:
            tau = 1e-3 * self.sensor.exposure_ms
            extent = blur_extent_px(self._K, omega_C, tau, self.width, self.height)
            reach = int(math.ceil(0.5 * extent)) + 2
        W, H = self.width, self.height
        grown = [
            (max(0, x0 - reach), max(0, y0 - reach), min(W, x1 + reach), min(H, y1 + reach))
            for x0, y0, x1, y1 in rects
        ]
        windows = merge_rects(grown, 1, W, H)
        x0, y0 = min(r[0] for r in windows), min(r[1] for r in windows)
        x1, y1 = max(r[2] for r in windows), max(r[3] for r in windows)
        area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in windows)
        if (x1 - x0) * (y1 - y0) < area + 0.1 * W * H:
            windows = [(x0, y0, x1, y1)]  # one window where the gaps between them are small
            area = (x1 - x0) * (y1 - y0)
        return None if area > 0.7 * W * H else windows

    def regions(self, predicted: Prediction | None, omega_C: np.ndarray | None) -> list[Rect]:
        """The rectangles ``(x0, y0, x1, y1)`` around the mapped tags of ``predicted`` that fall in
        the image (:func:`pcnmpc.vision.roi.predicted_rects` with this camera's settings; the
        motion blur's extent at ``omega_C`` widens them) and around the tags of the last frame
        that are not mapped (their last corners, :mod:`pcnmpc.vision.roi`)."""
        if not predicted:
            return []
        d = self.detector_settings
        blur_px = 0.0
        if self.sensor is not None and omega_C is not None:
            tau = 1e-3 * self.sensor.exposure_ms
            blur_px = blur_extent_px(self._K, omega_C, tau, self.width, self.height)
        p = self.estimator.params
        rects, _ = predicted_rects(
            predicted,
            self._K,
            np.asarray(p.p_BC),
            np.asarray(p.R_BC),
            self.estimator.size,
            self.width,
            self.height,
            margin_px=d.roi_margin_px,
            sigmas=d.roi_sigmas,
            blur_px=blur_px,
            align=self._align,
        )
        for i, (corners, motion) in self._tracked.items():
            if i not in predicted:
                pad = 2.0 * d.roi_margin_px + motion + 0.5 * blur_px
                r = corner_rect(corners, pad, self._align, self.width, self.height)
                if r is not None:
                    rects.append(r)
        return merge_rects(rects, self._align, self.width, self.height)

    def detect(self, image: np.ndarray, rects: list[Rect] | None = None) -> list[Detection]:
        """AprilTag detections of a grayscale image that pass the Hamming and margin gates; with
        ``rects``, of those rectangles only (corners in the full image's pixels, refined on the
        full image; a tag found in two rectangles is kept once)."""
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if self._tags is not None:
            ids, hamming, margins, corners, rejects = self._tags.detect(image, rects)
            for code in rejects:
                self.stats.rejected[_TAG_REJECTS[code]] += 1
            return [
                Detection(i, c, h, m)
                for i, c, h, m in zip(ids, list(corners), hamming, margins, strict=True)
            ]
        return self._detect_python(image, rects)

    def _detect_python(self, image: np.ndarray, rects: list[Rect] | None) -> list[Detection]:
        """:meth:`detect` through pupil-apriltags' Python binding and the gates in Python: the
        path without ``_core.TagDetector`` (and the tests' reference of it). ``image``: uint8,
        contiguous."""
        d = self.detector_settings
        if rects is None:
            raw = [(r, None) for r in self._detector.detect(image)]
        else:
            raw, ids = [], set()
            for x0, y0, x1, y1 in rects:
                crop = image[y0:y1, x0:x1]  # a view: pupil-apriltags copies it into its own
                for r in self._detector.detect(crop):
                    if int(r.tag_id) not in ids:
                        ids.add(int(r.tag_id))
                        raw.append((r, (x0, y0)))
        out = []
        for r, offset in raw:
            if r.hamming > d.max_hamming:
                self.stats.rejected["hamming"] += 1
            elif r.decision_margin < d.min_decision_margin:
                self.stats.rejected["decision_margin"] += 1
            elif self.known_ids is not None and int(r.tag_id) not in self.known_ids:
                self.stats.rejected["unknown_id"] += 1
            else:
                corners = np.asarray(r.corners, dtype=float).reshape(4, 2)
                if offset is not None:
                    corners = corners + np.asarray(offset, dtype=float)
                if d.refine_corners:
                    corners = refine_corners(image, corners)
                out.append(
                    Detection(int(r.tag_id), corners, int(r.hamming), float(r.decision_margin))
                )
        return out

    def observe_image(
        self,
        t: float,
        image: np.ndarray,
        predicted: Prediction | None = None,
        rects: list[Rect] | None = None,
    ) -> list[MarkerObservation]:
        """Observations from a given grayscale image (of this camera's size); with ``rects``,
        detected in those rectangles only (see :meth:`detect`)."""
        if image.shape != (self.height, self.width):
            raise ValueError(f"image shape {image.shape} != ({self.height}, {self.width})")
        t0 = time.perf_counter()
        dets = self.detect(image, rects)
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
        """Render the MjData as it is now, detect (in regions of interest around ``predicted``,
        see the class text), estimate. The pose arguments are not used."""
        t0 = time.perf_counter()
        self.stats.frames += 1
        omega_C = self.angular_velocity() if self.sensor is not None else None
        rects = self._roi_frame(predicted, omega_C)
        if rects is None:
            self.last_windows = None
            self._render_gl()
            self._sensor_whole(omega_C)
            self._since_full = 0
            self.stats.full_frames += 1
        else:
            self._since_full += 1
            self.last_rects = rects
            self.stats.roi_pixels += sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in rects)
            windows = self._windows(rects, omega_C) if self._window_rendering else None
            self.last_windows = windows
            self._render_gl(windows)
            # The rest of the image when it is read, from its own seed (drawn at every such
            # frame, so that reading it or not leaves the run as it is).
            seed = int(self._rng.integers(2**31)) if self.sensor is not None else 0
            self._pending = (seed, omega_C, rects, windows is not None)
            if self.sensor is None:
                for x0, y0, x1, y1 in rects:
                    self._gray[y0:y1, x0:x1] = self._clean[y0:y1, x0:x1]
            else:
                apply_sensor_rects(
                    self.sensor, self._clean, self._K, omega_C, self._rng, rects, self._gray
                )
        t1 = time.perf_counter()
        dets = self.detect(self._gray, rects)
        t2 = time.perf_counter()
        self._track(dets, predicted)
        out = self.estimator.estimate_all(t, dets, predicted, self.stats)
        t3 = time.perf_counter()
        self.stats.render_ms, self.stats.detect_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3
        self.stats.pose_ms, self.stats.total_ms = (t3 - t2) * 1e3, (t3 - t0) * 1e3
        return out

    def _track(self, dets: list[Detection], predicted: Prediction | None) -> None:
        """Keep this frame's detections of tags the filter has not mapped, with their motion."""
        tracked = {}
        for det in dets:
            if predicted is not None and det.id in predicted:
                continue
            last = self._tracked.get(det.id)
            motion = 0.0 if last is None else float(np.abs(det.corners - last[0]).max())
            tracked[det.id] = (det.corners, motion)
        self._tracked = tracked

    def _roi_frame(
        self, predicted: Prediction | None, omega_C: np.ndarray | None
    ) -> list[Rect] | None:
        """This frame's regions of interest, or None to search the whole image."""
        d = self.detector_settings
        if int(d.full_frame_every) <= 1 or not predicted:
            return None
        if self._since_full + 1 >= int(d.full_frame_every):
            return None
        rects = self.regions(predicted, omega_C)
        area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in rects)
        if not rects or area > d.roi_max_fraction * self.width * self.height:
            return None
        return rects

    def close(self) -> None:
        """Free the renderer's OpenGL context."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> RenderedCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_GL_RGBA, _GL_UNSIGNED_BYTE = 0x1908, 0x1401


def _rgba_reader(renderer: Any) -> Any:
    """``glReadPixels(x, y, w, h, format, type, address)`` of the OpenGL library PyOpenGL loaded
    for MuJoCo's context (a ctypes function of its own), or None.

    ``mjr_readPixels`` of an off-screen buffer without multisampling is ``glReadPixels`` of
    ``GL_RGB`` from the framebuffer the context keeps bound; Mesa converts its RGBA pixels to
    RGB on the way (0.35 ms of a 480 x 480 frame). Read as RGBA and converted with OpenCV's
    ``COLOR_RGB2GRAY`` weights (``_core.rgba_to_gray_flipped``) the grey image is the same, bit
    for bit (tests/test_camera_core_paths.py)."""
    import ctypes

    import mujoco

    con = getattr(renderer, "_mjr_context", None)
    if (
        con is None
        or int(con.offSamples) != 0
        or int(con.currentBuffer) != int(mujoco.mjtFramebuffer.mjFB_OFFSCREEN)
    ):
        return None
    try:
        from OpenGL import platform

        address = ctypes.cast(platform.PLATFORM.GL.glReadPixels, ctypes.c_void_p).value
    except Exception:  # no PyOpenGL, or a platform without the entry point
        return None
    if not address:
        return None
    c = ctypes
    proto = c.CFUNCTYPE(None, c.c_int, c.c_int, c.c_int, c.c_int, c.c_uint, c.c_uint, c.c_void_p)
    return proto(address)


def _coarse_planes(model: Any) -> list[tuple[int, float]]:
    """Give the planes that are lit the same everywhere one rendering quad; returns the planes
    changed and their former grid spacings (to restore once the renderer is made).

    MuJoCo draws a plane as a grid of quads of ``size[2]`` (up to 200 x 200 of them: the world's
    100 m ground at 0.1 m), built when the renderer is made, and lights it per vertex: the grid
    only matters when the lighting varies over the plane. Under directional lights only (the
    headlight is one) without a specular term the plane's colour is one value, and a single quad
    renders the same pixels; llvmpipe then no longer transforms and clips 80 000 triangles a frame
    (1.2 ms, a quarter of a 480 x 480 frame). Textured planes are left as they are."""
    import mujoco

    active = np.flatnonzero(np.asarray(model.light_active, dtype=bool))
    directional = int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    if not all(int(model.light_type[k]) == directional for k in active):
        return []
    head = model.vis.headlight
    no_specular = all(not np.any(model.light_specular[k]) for k in active) and (
        not int(head.active) or not np.any(np.asarray(head.specular))
    )
    out = []
    for g in range(model.ngeom):
        if int(model.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_PLANE):
            continue
        mat = int(model.geom_matid[g])
        if mat >= 0 and np.any(np.asarray(model.mat_texid[mat]) >= 0):
            continue
        specular = float(model.mat_specular[mat]) if mat >= 0 else 0.5  # MuJoCo's default
        size = np.asarray(model.geom_size[g], dtype=float)
        if (no_specular or specular == 0.0) and size[0] > 0.0 and size[1] > 0.0:
            out.append((g, float(size[2])))
            model.geom_size[g][2] = max(size[0], size[1])
    return out


class _FrustumCull:
    """Whether every geom of a moving body (MuJoCo's ``mjCAT_DYNAMIC``) in a visible group lies
    outside the camera's view frustum: all 8 corners of its bounding box (``geom_aabb``, 1 mm
    added) beyond the near plane or beyond one side plane. The scene can then be built without
    them and renders the same image."""

    def __init__(self, model: Any, camera_id: int, params: Any, option: Any) -> None:
        import mujoco

        self.catmask = int(mujoco.mjtCatBit.mjCAT_STATIC) | int(mujoco.mjtCatBit.mjCAT_DECOR)
        self.camera_id = int(camera_id)
        groups = np.asarray(option.geomgroup, dtype=bool)
        ids = [
            g
            for g in range(model.ngeom)
            if int(model.body_weldid[model.geom_bodyid[g]]) != 0  # MuJoCo's "dynamic"
            and groups[min(max(int(model.geom_group[g]), 0), len(groups) - 1)]
        ]
        self.ids = np.array(ids, dtype=int)
        aabb = np.asarray(model.geom_aabb, dtype=float).reshape(-1, 6)[self.ids]
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        # Box corners in each geom's frame, (n, 8, 3).
        self.corners = aabb[:, None, :3] + signs[None] * (aabb[:, None, 3:] + 1e-3)
        # A plane (infinite) bounds nothing; flexes and skins are dynamic too: never cull then.
        self.enabled = bool(
            len(ids)
            and np.all(np.isfinite(self.corners))
            and not np.any(
                np.asarray(model.geom_type)[self.ids] == int(mujoco.mjtGeom.mjGEOM_PLANE)
            )
            and int(getattr(model, "nflex", 0)) == 0
            and int(getattr(model, "nskin", 0)) == 0
        )
        near = float(model.vis.map.znear) * float(model.stat.extent)
        t_h = math.tan(0.5 * float(params.fov_h))
        t_v = t_h * float(params.height) / float(params.width)
        # Outward half-spaces n . X > d of the frustum, X in OpenCV's camera frame.
        self.normals = np.array(
            [
                [0.0, 0.0, -1.0],
                [1.0, 0.0, -t_h],
                [-1.0, 0.0, -t_h],
                [0.0, 1.0, -t_v],
                [0.0, -1.0, -t_v],
            ]
        )
        self.offsets = np.array([-near, 0.0, 0.0, 0.0, 0.0])
        self._id_list = [int(g) for g in ids]
        self._corners24 = np.ascontiguousarray(self.corners.reshape(len(ids), 24))

    def outside(self, data: Any) -> bool:
        """:meth:`outside_numpy` in one C++ call."""
        if not self.enabled:
            return False
        c = self.camera_id
        return _core.boxes_outside_frustum(
            data.cam_xpos[c],
            data.cam_xmat[c].reshape(3, 3),
            data.geom_xpos,
            data.geom_xmat,
            self._id_list,
            self._corners24,
            self.normals,
            self.offsets,
        )

    def outside_numpy(self, data: Any) -> bool:
        """Whether every box is beyond one plane of the frustum, in NumPy (the reference)."""
        if not self.enabled:
            return False
        R = np.asarray(data.cam_xmat[self.camera_id]).reshape(3, 3)
        Rg = np.asarray(data.geom_xmat)[self.ids].reshape(-1, 3, 3)
        pts = np.asarray(data.geom_xpos)[self.ids][:, None, :] + np.einsum(
            "nij,nkj->nki", Rg, self.corners
        )
        X = (pts - data.cam_xpos[self.camera_id]) @ R
        X[..., 1:] *= -1.0  # MuJoCo's camera (x right, y up, looking along -z) -> OpenCV's
        beyond = np.all(X @ self.normals.T > self.offsets, axis=1)  # (n, 5): all 8 corners
        return bool(np.all(np.any(beyond, axis=1)))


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
