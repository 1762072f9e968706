"""``pcnmpc calibrate-camera``: the corner noise and the detection rate of the rendered camera under
its sensor model, as functions of the tag's size in the image.

A tag of the scenario's size is rendered from a grid of distances, incidences (angle between the
tag's normal and the line of sight) and angular rates of the camera (about a random axis), at random
rolls about the optical axis and positions in the image, through the platform's sensor model; the
AprilTag detector (with the corner refinement of the loop) runs on each image. A view counts as
detected when the tag's id is found; its corner error is the detected corners minus the true
projection. Views are binned by the tag's mean side in pixels: ``sigma_px`` is the RMS corner error
per coordinate in each bin, ``detection_rate`` the share of views detected. The table goes into the
platform file as ``camera.pixel_noise: {side_px: [...], sigma_px: [...], detection_rate: [...]}``:
the pose covariance then takes sigma_c at each tag's size, and the geometric camera draws its noise
and its detections from the same table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from ..rotations import matrix_to_quat, quat_to_matrix, rotvec_to_matrix
from ..sim.markers import MarkerSpec
from .detector import DetectorSettings
from .intrinsics import to_core_params
from .pose import look_at
from .rendered import RenderedCamera, mocap_scene_xml
from .sensor import SensorModel

__all__ = ["CalibrationGrid", "calibrate", "interp_table"]

SIDE_BINS_PX = (12.0, 20.0, 28.0, 40.0, 56.0, 80.0, 112.0, 160.0, 240.0)
TAG_ID = 7


@dataclass(frozen=True)
class CalibrationGrid:
    """Where the tag is seen from (the product of the three lists, ``views`` each)."""

    distances_m: Sequence[float] = (0.5, 0.8, 1.2, 1.8, 2.6, 3.6)
    incidences_deg: Sequence[float] = (0.0, 25.0, 45.0, 60.0)
    rates_rad_s: Sequence[float] = (0.0, 1.0, 2.5, 5.0)
    views: int = 3


def interp_table(side_px: float, sides: Sequence[float], values: Sequence[float]) -> float:
    """Linear interpolation of a table against the tag side (px), held at its ends."""
    return float(np.interp(float(side_px), np.asarray(sides, float), np.asarray(values, float)))


def calibrate(
    camera: Any,
    sensor: SensorModel,
    *,
    tag_size: float = 0.2,
    grid: CalibrationGrid | None = None,
    detector: DetectorSettings | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Render the grid's views and measure; returns the table and the per-rate statistics.

    Args:
        camera: the platform's camera (``CameraConfig`` or ``_core.CameraParams``).
        sensor: the sensor model (``ideal`` for MuJoCo's images).
        tag_size: side of the black square, m.
    """
    import mujoco

    grid = grid or CalibrationGrid()
    params = to_core_params(camera)
    rng = np.random.default_rng(seed)
    marker = MarkerSpec(TAG_ID, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    model = mujoco.MjModel.from_xml_string(mocap_scene_xml(params, [marker], tag_size, floor=False))
    data = mujoco.MjData(model)
    geom = _core.CameraModel(params, 0.01)
    rows = []
    with RenderedCamera(
        model,
        data,
        params,
        tag_size,
        detector=detector,
        sensor=sensor,
        rng=np.random.default_rng(seed + 1),
        check_mount=False,
    ) as cam:
        R_BC = np.asarray(params.R_BC)
        p_BC = np.asarray(params.p_BC)
        for d in grid.distances_m:
            for inc in grid.incidences_deg:
                for rate in grid.rates_rad_s:
                    for _ in range(int(grid.views)):
                        row = _one_view(
                            cam, model, data, geom, params, R_BC, p_BC, marker, tag_size,
                            float(d), float(inc), float(rate), rng,
                        )  # fmt: skip
                        if row is not None:
                            rows.append(row)
    return _tables(rows, sensor, tag_size, grid)


def _one_view(
    cam: RenderedCamera,
    model: Any,
    data: Any,
    geom: Any,
    params: Any,
    R_BC: np.ndarray,
    p_BC: np.ndarray,
    marker: MarkerSpec,
    size: float,
    dist: float,
    inc_deg: float,
    rate: float,
    rng: np.random.Generator,
) -> dict[str, Any] | None:
    import mujoco

    az = rng.uniform(0.0, 2.0 * math.pi)
    inc = math.radians(inc_deg)
    eye = dist * np.array(
        [math.sin(inc) * math.cos(az), math.sin(inc) * math.sin(az), math.cos(inc)]
    )
    # Aim near the tag, not at it, so that it falls anywhere in the middle of the image.
    target = np.r_[rng.uniform(-0.3, 0.3, 2) * dist * math.tan(0.5 * params.fov_h), 0.0]
    p_WB, q_WB = look_at(params, target, eye, up_W=(math.cos(az + 1.3), math.sin(az + 1.3), 0.0))
    roll = rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)]))
    R_WB = quat_to_matrix(q_WB)
    R_WC = R_WB @ R_BC @ roll
    R_WB = R_WC @ R_BC.T
    p_WB = eye - R_WB @ p_BC
    data.mocap_pos[0], data.mocap_quat[0] = p_WB, matrix_to_quat(R_WB)
    mujoco.mj_forward(model, data)
    R_CM = R_WC.T @ marker.R_WM
    p_CM = R_WC.T @ (marker.p_WM - eye)
    status, c, _ = geom.project_marker(size, p_CM, R_CM)
    if status != _core.CameraStatus.ok:
        return None
    true = np.asarray(c, dtype=float).reshape(4, 2)
    b = 3.0
    if (
        true.min() < b
        or true[:, 0].max() > params.width - b
        or true[:, 1].max() > params.height - b
    ):
        return None  # not wholly in the image: the view says nothing about the detector
    side = float(np.mean(np.linalg.norm(true[[1, 2, 3, 0]] - true, axis=1)))
    axis = rng.normal(size=3)
    omega = rate * axis / np.linalg.norm(axis)
    image = cam.render(omega_C=omega)
    dets = [x for x in cam.detect(image) if x.id == TAG_ID]
    err = (dets[0].corners - true).reshape(-1) if dets else None
    return {"side_px": side, "rate": rate, "incidence_deg": inc_deg, "distance_m": dist, "err": err}


def _tables(
    rows: list[dict[str, Any]], sensor: SensorModel, size: float, grid: CalibrationGrid
) -> dict[str, Any]:
    edges = np.asarray(SIDE_BINS_PX)
    sides, measured, var, rates, counts = [], [], [], [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = [r for r in rows if lo <= r["side_px"] < hi]
        if len(sel) < 3:
            continue
        found = [r["err"] for r in sel if r["err"] is not None]
        # Gross outliers (a corner on the wrong edge) are the detector's failures, not noise.
        e = np.concatenate(found) if found else np.zeros(0)
        e = e[np.abs(e) < 5.0]
        sides.append(float(np.median([r["side_px"] for r in sel])))
        var.append((float(np.mean(e**2)), e.size))
        measured.append(float(np.sqrt(var[-1][0])) if e.size else float("nan"))
        rates.append(len(found) / len(sel))
        counts.append(len(sel))
    sigma = _smooth_sigma(np.asarray(sides), var)
    by_rate = []
    for rate in grid.rates_rad_s:
        sel = [r for r in rows if r["rate"] == float(rate)]
        found = [r["err"] for r in sel if r["err"] is not None]
        e = np.concatenate(found) if found else np.zeros(0)
        e = e[np.abs(e) < 5.0]
        by_rate.append(
            {
                "rate_rad_s": float(rate),
                "views": len(sel),
                "detection_rate": len(found) / len(sel) if sel else 0.0,
                "corner_rms_px": float(np.sqrt(np.mean(e**2))) if e.size else None,
            }
        )
    return {
        "pixel_noise": {
            "side_px": [round(v, 2) for v in sides],
            "sigma_px": [round(float(v), 4) for v in sigma],
            "detection_rate": [round(v, 4) for v in rates],
        },
        "sigma_px_measured": [None if np.isnan(v) else round(v, 4) for v in measured],
        "views_per_bin": counts,
        "by_rate": by_rate,
        "views": len(rows),
        "tag_size_m": size,
        "sensor": sensor.to_mapping(),
        "grid": {
            "distances_m": list(grid.distances_m),
            "incidences_deg": list(grid.incidences_deg),
            "rates_rad_s": list(grid.rates_rad_s),
            "views": int(grid.views),
        },
    }


SIGMA_FLOOR_PX = 0.05


def _smooth_sigma(sides: np.ndarray, var: list[tuple[float, int]]) -> np.ndarray:
    """sigma_c per bin from a fit ``sigma^2 = a + b side`` (a, b >= 0) to the bins' mean squared
    errors weighted by their sample counts: a few dozen views per bin leave the raw values too
    noisy to be trusted one by one (a lucky bin would make its tags overconfident). Floored at
    ``SIGMA_FLOOR_PX``."""
    v = np.array([m for m, _ in var])
    w = np.array([float(n) for _, n in var])
    if not (w > 0).any():
        return np.full(len(sides), 1.0)
    # Non-negative least squares on two unknowns: the full fit, else the better one-term fit.
    sw = np.sqrt(w)
    fits = [np.linalg.lstsq(np.column_stack([sw, sides * sw]), v * sw, rcond=None)[0]]
    fits.append(np.array([np.sum(w * v) / np.sum(w), 0.0]))
    fits.append(np.array([0.0, np.sum(w * sides * v) / np.sum(w * sides**2)]))
    feasible = [c for c in fits if c.min() >= 0.0]
    coef = min(feasible, key=lambda c: float(np.sum(w * (c[0] + c[1] * sides - v) ** 2)))
    return np.maximum(np.sqrt(coef[0] + coef[1] * sides), SIGMA_FLOOR_PX)
