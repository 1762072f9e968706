"""Ground-truth metrics of a run: markers truly in view, tracking and estimation errors, summary."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..rotations import quat_angle_deg, quats_to_matrices

__all__ = [
    "SETTING_KEYS",
    "setting_changes",
    "settings_changes",
    "true_visible",
    "true_visible_log",
    "summarize",
]


def true_visible(
    position: np.ndarray,
    quaternion: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray,
    tan_half_h: float,
    tan_half_v: float,
    markers: np.ndarray,
) -> np.ndarray:
    """Boolean mask of the markers (centres, shape (m, 3)) truly inside the FoV and in front."""
    mask = true_visible_log(
        np.asarray(position, float)[None],
        np.asarray(quaternion, float)[None],
        p_BC,
        R_BC,
        tan_half_h,
        tan_half_v,
        np.asarray(markers, float).reshape(-1, 3),
    )
    return mask[0]


def true_visible_log(
    positions: np.ndarray,
    quaternions: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray,
    tan_half_h: float,
    tan_half_v: float,
    markers: np.ndarray,
) -> np.ndarray:
    """:func:`true_visible` over a whole log: mask (n_times, n_markers)."""
    n, m = len(positions), len(markers)
    if m == 0 or n == 0:
        return np.zeros((n, m), dtype=bool)
    R = quats_to_matrices(quaternions)  # (n, 3, 3)
    R_WC = R @ R_BC
    p_WC = positions + R @ p_BC
    d = np.asarray(markers)[None, :, :] - p_WC[:, None, :]  # (n, m, 3)
    c = np.einsum("nmi,nij->nmj", d, R_WC)  # R_WC^T d
    cz = c[..., 2]
    inside = (np.abs(c[..., 0]) <= tan_half_h * cz) & (np.abs(c[..., 1]) <= tan_half_v * cz)
    return (cz > 1e-6) & inside


def _number(v: float) -> int | float:
    v = float(v)
    return int(v) if v.is_integer() else v


# Per-step settings of the log (closed_loop._settings_in_force): what on_control can change.
SETTING_KEYS = (
    "n_min",
    "n_max",
    "nu",
    "mu",
    "perception_on",
    "count_model",
    "fov_margin",
    "marker_radius",
    "reach",
    "depth_steepness",
    "min_depth",
    "view_rate_weight",
    "tilt_limit",
    "slack_penalty",
    "weight_position",
    "weight_velocity",
    "weight_orientation",
    "weight_angular_velocity",
    "weight_thrust",
    "weight_input",
    "weight_vision",
)


def setting_changes(t: np.ndarray, values: np.ndarray) -> list[list[Any]]:
    """``[[t, new value], ...]`` for every step where a per-step setting differs from the step
    before (the initial value is not a change); vector settings give their new vector."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(values)
    if len(v) < 2 or len(v) != len(t):
        return []
    if v.dtype.kind in "USb":  # a named or on/off setting (count_model, perception_on)
        idx = np.flatnonzero(v[1:] != v[:-1]) + 1
        cast = bool if v.dtype.kind == "b" else str
        return [[round(float(t[i]), 6), cast(v[i])] for i in idx]
    v = v.astype(float)
    flat = v.reshape(len(v), -1)
    idx = np.flatnonzero(np.any(flat[1:] != flat[:-1], axis=1)) + 1
    if v.ndim == 1:
        return [[round(float(t[i]), 6), _number(v[i])] for i in idx]
    return [[round(float(t[i]), 6), [_number(x) for x in flat[i]]] for i in idx]


def settings_changes(log: dict[str, np.ndarray]) -> dict[str, list[list[Any]]]:
    """:func:`setting_changes` of every per-step setting of the log that changed during the run."""
    t = log.get("t", np.zeros(0))
    out = {}
    for k in SETTING_KEYS:
        if k in log:
            ch = setting_changes(t, log[k])
            if ch:
                out[k] = ch
    return out


def _rmse(x: np.ndarray) -> float | None:
    if x.size == 0 or not np.isfinite(x).all():
        return None
    return float(math.sqrt(float(np.mean(x * x))))


def summarize(
    log: dict[str, np.ndarray],
    *,
    scenario: str,
    platform: str,
    camera_mode: str,
    perception: bool,
    n_min: int,
    duration: float,
    completed: bool,
    crashed: bool,
    thrust_bounds: tuple[float, float],
    wall_time_s: float,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` of formats.md from a run's log (controller-rate samples)."""
    t = log.get("t", np.zeros(0))
    n = int(t.size)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.0
    vis = log.get("visible_count", np.zeros(0))
    # n_min in force at each step (a script or a tuning page may change it); else the scenario's.
    n_min_t = np.asarray(log.get("n_min", np.full(n, float(n_min))), dtype=float)
    if n_min_t.shape != (n,):
        n_min_t = np.full(n, float(n_min))
    p_true = log.get("p_true", np.zeros((0, 3)))
    p_ref = log.get("p_ref", np.zeros((0, 3)))
    p_est = log.get("p_est", np.zeros((0, 3)))
    q_true = log.get("q_true", np.zeros((0, 4)))
    q_est = log.get("q_est", np.zeros((0, 4)))
    cmd = log.get("thrust_cmd", np.zeros((0, 1)))
    solve_ms = log.get("solve_us", np.zeros(0)) / 1000.0
    status = log.get("qp_ok", np.ones(0, dtype=bool))
    lo, hi = thrust_bounds
    tol = 1e-9
    track = np.linalg.norm(p_true - p_ref, axis=1) if n else np.zeros(0)
    est = np.linalg.norm(p_est - p_true, axis=1) if n else np.zeros(0)
    att = quat_angle_deg(q_est, q_true) if n else np.zeros(0)
    goal = log.get("goal", None)
    final_err = None
    if n and goal is not None:
        final_err = float(np.linalg.norm(p_true[-1] - goal))
    summary: dict[str, Any] = {
        "scenario": scenario,
        "platform": platform,
        "camera_mode": camera_mode,
        "perception": bool(perception),
        "duration_s": round(float(t[-1] - t[0] + dt) if n else 0.0, 6),
        "completed": bool(completed),
        "crashed": bool(crashed),
        "min_visible": int(vis.min()) if n else 0,
        "visible_time_below_min_s": round(float(np.sum(vis < n_min_t) * dt), 6),
        "n_min": _number(n_min_t[0]) if n else _number(n_min),
        "n_min_changes": setting_changes(t, n_min_t),
        "settings_changes": settings_changes(log),
        "tracking_rmse_m": _rmse(track),
        "final_position_error_m": final_err,
        "estimation_position_rmse_m": _rmse(est),
        "estimation_attitude_rmse_deg": _rmse(att),
        "thrust_within_bounds": bool(
            n == 0 or (np.isfinite(cmd).all() and cmd.min() >= lo - tol and cmd.max() <= hi + tol)
        ),
        "mpc_solve_ms": {
            "median": round(float(np.median(solve_ms)), 4) if n else None,
            "p99": round(float(np.percentile(solve_ms, 99)), 4) if n else None,
            "max": round(float(solve_ms.max()), 4) if n else None,
        },
        "qp_failures": int(np.sum(~status.astype(bool))),
        "real_time_factor": round(float((t[-1] - t[0] + dt) / wall_time_s), 3)
        if n and wall_time_s > 0
        else None,
        "scenario_duration_s": float(duration),
    }
    # The QP's slack of the visible-count rows (margin rows: tan units; sigmoid row: markers).
    cs = log.get("count_slack", np.zeros(0))
    summary["count_slack_max"] = round(float(cs.max()), 6) if cs.size else 0.0
    # The same ground-truth count at every camera frame (its own rate).
    fv = log.get("frame_visible_count", np.zeros(0))
    if fv.size:
        ft = log["frame_t"]
        fdt = float(np.median(np.diff(ft))) if ft.size > 1 else 0.0
        summary["min_visible_frames"] = int(fv.min())
        summary["visible_time_below_min_frames_s"] = round(float(np.sum(fv < n_min) * fdt), 6)
    if extra:
        summary.update(extra)
    return summary
