"""A run as an MCAP file with the Foxglove schemas (``pcnmpc run --mcap``, ``pcnmpc export-mcap``).

Foxglove, the ROS 2 tools (MCAP is rosbag2's default storage) and the ``mcap`` readers open it. Every
message is stamped on the simulation clock (nanoseconds from the start of the run). Channels:

========================== ============================ =============================================
topic                      schema                       content
========================== ============================ =============================================
``/tf``                    ``foxglove.FrameTransforms`` world -> ``body`` (true) and ``body_est``,
                                                        world -> ``marker_<id>_est`` (the filter's map)
``/tf_static``             ``foxglove.FrameTransforms`` ``body`` -> ``camera``, ``body_est`` ->
                                                        ``camera_est``, world -> ``marker_<id>``
                                                        (true), once a second
``/camera/calibration``    ``foxglove.CameraCalibration`` pinhole intrinsics, once a second
``/camera/image``          ``foxglove.CompressedImage`` onboard image (rendered mode, PNG), if given
``/camera/detections``     ``foxglove.ImageAnnotations`` accepted tag corners and ids, per frame
``/scene``                 ``foxglove.SceneUpdate``     markers, reference path, predicted horizon
``/control``               JSON                         thrusts, inputs, visible count and n_min,
                                                        per-marker weights, solver statistics
``/estimator``             JSON                         markers mapped, position std, errors
========================== ============================ =============================================

The writer reads only a run's ``log`` (the arrays of ``log.npz``) and ``summary``, so a finished run
converts the same way (:func:`export_run`); the images exist only while a rendered run flies
(:class:`ImageRecorder` collects them).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PcnmpcError
from ..rotations import matrix_to_quat
from .atomic import atomic_write

__all__ = ["CHANNELS", "ImageRecorder", "export_run", "write_mcap"]

CHANNELS = (
    "/tf",
    "/tf_static",
    "/camera/calibration",
    "/camera/image",
    "/camera/detections",
    "/scene",
    "/control",
    "/estimator",
)
STATIC_PERIOD_S = 1.0

_NUMBER = {"type": "number"}


def _array_schema(n: int | None = None) -> dict[str, Any]:
    s: dict[str, Any] = {"type": "array", "items": _NUMBER}
    if n is not None:
        s["minItems"] = s["maxItems"] = n
    return s


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


class ImageRecorder:
    """``on_camera`` hook of :class:`pcnmpc.loop.ClosedLoop` that keeps each rendered frame as PNG.

    Frames are compressed as they come (a 640x480 grayscale PNG is about 40-80 kB), so memory
    grows with the flight: about 3-5 MB per second at 60 Hz.
    """

    def __init__(self) -> None:
        self.frames: list[tuple[float, bytes]] = []

    def __call__(self, loop: Any, t: float, observations: Sequence[Any]) -> None:
        image = getattr(loop.camera, "last_image", None)
        if image is None:
            return
        import cv2

        ok, png = cv2.imencode(".png", image)
        if ok:
            self.frames.append((float(t), png.tobytes()))


def write_mcap(
    path: str | Path,
    log: Mapping[str, np.ndarray],
    summary: Mapping[str, Any],
    *,
    images: Sequence[tuple[float, bytes]] = (),
) -> Path:
    """Write ``path`` (atomically) from a run's log and summary; returns the path."""
    import foxglove

    path = Path(path)
    if "t" not in log or len(log["t"]) == 0:
        raise PcnmpcError(f"{path}: the run has no logged step to export")

    def write(fh: Any) -> None:
        ctx = foxglove.Context()
        with foxglove.open_mcap(fh, context=ctx) as writer:
            writer.write_metadata(
                "pcnmpc",
                {
                    k: str(summary.get(k))
                    for k in ("scenario", "platform", "camera_mode", "perception", "completed")
                },
            )
            _Writer(ctx, log, summary).write(images)

    atomic_write(path, write)
    return path


def export_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Convert a run folder's ``log.npz`` and ``summary.json`` into ``run.mcap`` (or ``out``)."""
    run_dir = Path(run_dir)
    log_path, summary_path = run_dir / "log.npz", run_dir / "summary.json"
    if not run_dir.is_dir():
        raise PcnmpcError(f"{run_dir}: not a run folder (no such directory)")
    if not log_path.is_file():
        raise PcnmpcError(f"{run_dir}: not a run folder (no log.npz)")
    try:
        with np.load(log_path, allow_pickle=False) as z:
            log = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise PcnmpcError(f"{log_path}: cannot be read: {exc}") from None
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    return write_mcap(out if out is not None else run_dir / "run.mcap", log, summary)


class _Writer:
    """Channels bound to one context; one method per kind of message."""

    def __init__(self, ctx: Any, log: Mapping[str, np.ndarray], summary: Mapping[str, Any]) -> None:
        import foxglove
        import foxglove.messages
        from foxglove import channels as ch

        self.m = foxglove.messages
        self.log, self.summary = log, summary
        self.tf = ch.FrameTransformsChannel("/tf", context=ctx)
        self.tf_static = ch.FrameTransformsChannel("/tf_static", context=ctx)
        self.calib = ch.CameraCalibrationChannel("/camera/calibration", context=ctx)
        self.image = ch.CompressedImageChannel("/camera/image", context=ctx)
        self.dets = ch.ImageAnnotationsChannel("/camera/detections", context=ctx)
        self.scene = ch.SceneUpdateChannel("/scene", context=ctx)
        n_u = int(np.asarray(log["thrust_cmd"]).shape[1]) if "thrust_cmd" in log else None
        n_m = len(log.get("marker_ids", ()))
        self.control = foxglove.Channel(
            "/control",
            schema={
                "type": "object",
                "title": "pcnmpc.Control",
                "properties": {
                    "thrust_cmd": _array_schema(n_u),
                    "thrust_true": _array_schema(n_u),
                    "input": _array_schema(n_u),
                    "visible_count": _NUMBER,
                    "n_min": _NUMBER,
                    "marker_weights": _array_schema(n_m),
                    "qp_iterations": _NUMBER,
                    "qp_ok": {"type": "boolean"},
                    "fallback": {"type": "boolean"},
                    "prepare_us": _NUMBER,
                    "feedback_us": _NUMBER,
                    "slack": _NUMBER,
                },
            },
            context=ctx,
        )
        self.estimator = foxglove.Channel(
            "/estimator",
            schema={
                "type": "object",
                "title": "pcnmpc.Estimator",
                "properties": {
                    "markers_known": _NUMBER,
                    "p_est_std": _NUMBER,
                    "position_error_m": _NUMBER,
                    "attitude_error_deg": _NUMBER,
                },
            },
            context=ctx,
        )

    # ------------------------------------------------------------------ helpers
    def _stamp(self, t: float) -> Any:
        sec = math.floor(t)
        return self.m.Timestamp(int(sec), int(round((t - sec) * 1e9)) % 1_000_000_000)

    def _tf(self, t: float, parent: str, child: str, p: Any, q_wxyz: Any) -> Any:
        m = self.m
        return m.FrameTransform(
            timestamp=self._stamp(t),
            parent_frame_id=parent,
            child_frame_id=child,
            translation=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=m.Quaternion(
                w=float(q_wxyz[0]), x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3])
            ),
        )

    def _pose(self, p: Any, q_wxyz: Any) -> Any:
        m = self.m
        return m.Pose(
            position=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=m.Quaternion(
                w=float(q_wxyz[0]), x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3])
            ),
        )

    def _line(self, points: np.ndarray, color: tuple[float, float, float, float]) -> Any:
        m = self.m
        return m.LinePrimitive(
            type=m.LinePrimitiveLineType.LineStrip,
            pose=self._pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
            thickness=2.0,
            scale_invariant=True,
            points=[m.Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in points],
            color=m.Color(r=color[0], g=color[1], b=color[2], a=color[3]),
        )

    # ------------------------------------------------------------------ content
    def write(self, images: Sequence[tuple[float, bytes]]) -> None:
        log = self.log
        t = np.asarray(log["t"], dtype=float)
        self._static(t)
        self._scene_once(float(t[0]))
        for k, tk in enumerate(t):
            self._step(k, float(tk))
        self._detections()
        for ti, png in images:
            self.image.log(
                self.m.CompressedImage(
                    timestamp=self._stamp(ti), frame_id="camera", data=png, format="png"
                ),
                log_time=_ns(ti),
            )

    def _static(self, t: np.ndarray) -> None:
        log, m = self.log, self.m
        ids = [int(i) for i in log.get("marker_ids", ())]
        P = np.asarray(log.get("marker_positions", np.zeros((0, 3))))
        Q = np.asarray(log.get("marker_quaternions", np.zeros((0, 4))))
        p_BC = np.asarray(log.get("camera_p_BC", np.zeros(3)))
        q_BC = matrix_to_quat(np.asarray(log.get("camera_R_BC", np.eye(3))))
        w, h = (int(v) for v in log.get("camera_resolution", (0, 0)))
        fov = float(log.get("camera_fov_h", 0.0))
        f = 0.5 * w / math.tan(0.5 * fov) if w and fov else 0.0
        ts = np.arange(float(t[0]), float(t[-1]) + 1e-9, STATIC_PERIOD_S)
        for tk in ts:
            tfs = [
                self._tf(tk, "body", "camera", p_BC, q_BC),
                self._tf(tk, "body_est", "camera_est", p_BC, q_BC),
            ]
            if len(Q) == len(ids):
                tfs += [self._tf(tk, "world", f"marker_{i}", P[j], Q[j]) for j, i in enumerate(ids)]
            self.tf_static.log(m.FrameTransforms(transforms=tfs), log_time=_ns(tk))
            if w:
                self.calib.log(
                    m.CameraCalibration(
                        timestamp=self._stamp(tk),
                        frame_id="camera",
                        width=w,
                        height=h,
                        distortion_model="plumb_bob",
                        D=[0.0] * 5,
                        K=[f, 0.0, 0.5 * w, 0.0, f, 0.5 * h, 0.0, 0.0, 1.0],
                        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                        P=[f, 0.0, 0.5 * w, 0.0, 0.0, f, 0.5 * h, 0.0, 0.0, 0.0, 1.0, 0.0],
                    ),
                    log_time=_ns(tk),
                )

    def _scene_once(self, t0: float) -> None:
        log, m = self.log, self.m
        ids = [int(i) for i in log.get("marker_ids", ())]
        size = float(log.get("marker_size", 0.2))
        entities = []
        for i in ids:
            entities.append(
                m.SceneEntity(
                    timestamp=self._stamp(t0),
                    frame_id=f"marker_{i}",
                    id=f"marker_{i}",
                    cubes=[
                        m.CubePrimitive(
                            pose=self._pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
                            size=m.Vector3(x=1.25 * size, y=1.25 * size, z=0.005),
                            color=m.Color(r=0.1, g=0.1, b=0.1, a=0.9),
                        )
                    ],
                    texts=[
                        m.TextPrimitive(
                            pose=self._pose((0.0, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0)),
                            billboard=True,
                            font_size=14.0,
                            scale_invariant=True,
                            color=m.Color(r=1.0, g=1.0, b=1.0, a=1.0),
                            text=str(i),
                        )
                    ],
                )
            )
        if "p_ref" in log:
            entities.append(
                m.SceneEntity(
                    timestamp=self._stamp(t0),
                    frame_id="world",
                    id="reference",
                    lines=[self._line(np.asarray(log["p_ref"]), (0.2, 0.6, 1.0, 1.0))],
                )
            )
        self.scene.log(m.SceneUpdate(entities=entities), log_time=_ns(t0))

    def _step(self, k: int, t: float) -> None:
        log, m = self.log, self.m
        tfs = [
            self._tf(t, "world", "body", log["p_true"][k], log["q_true"][k]),
            self._tf(t, "world", "body_est", log["p_est"][k], log["q_est"][k]),
        ]
        if "marker_p_est" in log:
            for j, i in enumerate(log["marker_ids"]):
                p, q = log["marker_p_est"][k, j], log["marker_q_est"][k, j]
                if np.all(np.isfinite(p)) and np.all(np.isfinite(q)):
                    tfs.append(self._tf(t, "world", f"marker_{int(i)}_est", p, q))
        self.tf.log(m.FrameTransforms(transforms=tfs), log_time=_ns(t))
        if "plan_p" in log:
            self.scene.log(
                m.SceneUpdate(
                    entities=[
                        m.SceneEntity(
                            timestamp=self._stamp(t),
                            frame_id="world",
                            id="horizon",
                            lines=[self._line(np.asarray(log["plan_p"][k]), (1.0, 0.5, 0.0, 1.0))],
                        )
                    ]
                ),
                log_time=_ns(t),
            )
        row: dict[str, Any] = {}
        for key in ("thrust_cmd", "thrust_true", "input", "marker_weights"):
            if key in log:
                row[key] = [float(v) for v in np.asarray(log[key][k]).ravel()]
        for key in (
            "visible_count",
            "n_min",
            "qp_iterations",
            "prepare_us",
            "feedback_us",
            "slack",
        ):
            if key in log:
                row[key] = float(log[key][k])
        for key in ("qp_ok", "fallback"):
            if key in log:
                row[key] = bool(log[key][k])
        self.control.log(row, log_time=_ns(t))
        est: dict[str, Any] = {}
        if "markers_known" in log:
            est["markers_known"] = float(log["markers_known"][k])
        if "p_est_std" in log:
            est["p_est_std"] = float(log["p_est_std"][k])
        est["position_error_m"] = float(np.linalg.norm(log["p_est"][k] - log["p_true"][k]))
        d = abs(float(np.dot(log["q_est"][k], log["q_true"][k])))
        est["attitude_error_deg"] = math.degrees(2.0 * math.acos(min(1.0, d)))
        self.estimator.log(est, log_time=_ns(t))

    def _detections(self) -> None:
        log, m = self.log, self.m
        if "det_t" not in log or len(log["det_t"]) == 0:
            return
        t_all = np.asarray(log["det_t"], dtype=float)
        ids = np.asarray(log["det_id"], dtype=int)
        corners = np.asarray(log["det_corners"], dtype=float).reshape(-1, 4, 2)
        for tk in np.unique(t_all):
            sel = np.flatnonzero(t_all == tk)
            points, texts = [], []
            for j in sel:
                c = corners[j]
                points.append(
                    m.PointsAnnotation(
                        timestamp=self._stamp(tk),
                        type=m.PointsAnnotationType.LineLoop,
                        points=[m.Point2(x=float(x), y=float(y)) for x, y in c],
                        outline_color=m.Color(r=0.0, g=1.0, b=0.3, a=1.0),
                        thickness=2.0,
                    )
                )
                texts.append(
                    m.TextAnnotation(
                        timestamp=self._stamp(tk),
                        position=m.Point2(x=float(c[:, 0].mean()), y=float(c[:, 1].mean())),
                        text=str(int(ids[j])),
                        font_size=14.0,
                        text_color=m.Color(r=1.0, g=0.2, b=0.2, a=1.0),
                        background_color=m.Color(r=0.0, g=0.0, b=0.0, a=0.5),
                    )
                )
            self.dets.log(m.ImageAnnotations(points=points, texts=texts), log_time=_ns(float(tk)))
