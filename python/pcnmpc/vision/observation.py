"""The camera front end's types, shared by the rendered and the geometric camera: what they output
(:class:`MarkerObservation`, fed to the filter), what they count (:class:`CameraStats`), what the loop
calls (:class:`Camera`) and the filter's prediction they take (:data:`Prediction`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class MarkerObservation:
    """One detected marker at one camera frame.

    Attributes:
        id: tag id.
        t: timestamp of the image, s.
        p_B: marker origin in the body frame, shape (3,).
        q_B: marker orientation in the body frame, Hamilton [w, x, y, z], shape (4,).
        cov: 6x6 covariance of [position, rotation vector], the rotation vector being the local
            (right) perturbation ``q_B (x) Exp(dtheta)`` (design.md), both in the body frame's units.
        corners: the 4 corner pixels in AprilTag order, shape (4, 2).
        reprojection_error: RMS reprojection error of the chosen pose, px.
        mode_cov: the chosen IPPE mode's own covariance (``cov`` may carry the two-mode moment
            inflation), None when there is no other mode.
        alt_p_B, alt_q_B, alt_cov: the other IPPE mode of the same corners (the mirror pose) and
            its own covariance, None when there is none.
        alt_weight: its posterior weight (corner likelihood times the prediction), [0, 1].
        alt_corner_weight: its weight by the corner likelihood alone, [0, 1].
    """

    id: int
    t: float
    p_B: np.ndarray
    q_B: np.ndarray
    cov: np.ndarray
    corners: np.ndarray
    reprojection_error: float = 0.0
    mode_cov: np.ndarray | None = None
    alt_p_B: np.ndarray | None = None
    alt_q_B: np.ndarray | None = None
    alt_cov: np.ndarray | None = None
    alt_weight: float = 0.0
    alt_corner_weight: float = 0.0


REJECT_REASONS = (
    "undetected",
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
    """Counters and timings of a camera (last frame timings, cumulated counters).

    ``full_frames``: frames whose whole image was searched for tags (the rendered camera; the
    others were searched in regions of interest around the predicted tags, ``roi_pixels`` pixels
    in all)."""

    frames: int = 0
    full_frames: int = 0
    roi_pixels: int = 0
    observations: int = 0
    ambiguous: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    render_ms: float = 0.0
    detect_ms: float = 0.0
    pose_ms: float = 0.0
    total_ms: float = 0.0


Prediction = Mapping[int, tuple[np.ndarray, ...]]
"""Predicted marker poses in the body frame, ``{id: (p_BM (3,), q_BM [w, x, y, z][, S (6, 6)])}``,
``S = H P H^T`` the filter's predictive covariance of the pose (without the measurement's)."""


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
