"""Camera entries of ``pcnmpc bench``: one rendered and one geometric frame, render to observations."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from ..rotations import matrix_to_quat, rpy_deg_to_matrix
from ..sim.markers import MarkerSpec
from ..vision import (
    Camera,
    DetectorSettings,
    GeometricCamera,
    RenderedCamera,
    default_camera_params,
    is_mirror_pose,
    marker_in_body,
    mocap_scene_xml,
    pose_error,
    to_core_params,
)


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
        observed, and the pose quality against the truth: ``wrong_pose_rate`` (share of the
        observations whose chosen pose is the mirror one, :func:`pcnmpc.vision.is_mirror_pose`,
        without a prediction), ``wrong_pose_rate_predicted`` (the same corners again with a
        filter-like prediction: the truth displaced by a draw of ``S`` = 1 cm, 2 deg, passed with
        ``S``), ``pose_nees`` and ``pose_nees_predicted`` (mean NEES of the accepted
        observations, 6 when consistent).
    """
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
    wrong, wrong_pred, nees, nees_pred = [], [], [], []
    S = np.diag([0.01**2] * 3 + [math.radians(2.0) ** 2] * 3)
    check_rng = np.random.default_rng(seed + 1)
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
            p_BM, R_BM = marker_in_body(by_id[o.id], p_WB, q_WB)
            wrong.append(is_mirror_pose(o, R_BM))
            nees.append(_nees(o, p_BM, R_BM))
            # The same corners with a prediction, outside the timed frame.
            d = check_rng.multivariate_normal(np.zeros(6), S)
            R_pred = R_BM @ cv2.Rodrigues(np.ascontiguousarray(d[3:]))[0]
            pred = (p_BM + d[:3], matrix_to_quat(R_pred), S)
            op, _, _ = cam.estimator.estimate(o.t, o.id, o.corners, pred)  # type: ignore[attr-defined]
            if op is not None:
                wrong_pred.append(is_mirror_pose(op, R_BM))
                nees_pred.append(_nees(op, p_BM, R_BM))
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
        "wrong_pose_rate": _mean(wrong),
        "wrong_pose_rate_predicted": _mean(wrong_pred),
        "pose_nees": _mean(nees),
        "pose_nees_predicted": _mean(nees_pred),
        "resolution": [int(params.width), int(params.height)],
    }


def _nees(o: Any, p_BM: np.ndarray, R_BM: np.ndarray) -> float:
    e = pose_error(o, p_BM, R_BM)
    return float(e @ np.linalg.solve(o.cov, e))


def _mean(values: list[Any]) -> float | None:
    return float(np.mean(values)) if values else None


def _bench_perception(quick: bool) -> dict[str, Any]:
    frames = 40 if quick else 200
    return {
        "perception_frame_rendered": benchmark_frames("rendered", frames=frames),
        "perception_frame_geometric": benchmark_frames("geometric", frames=5 * frames),
    }


BENCHMARKS: dict[str, Callable[[bool], dict[str, Any]]] = {"perception": _bench_perception}
