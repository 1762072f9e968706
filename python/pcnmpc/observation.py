"""The camera front end's output, shared by the rendered and the geometric camera and fed to the filter."""

from __future__ import annotations

from dataclasses import dataclass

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
    """

    id: int
    t: float
    p_B: np.ndarray
    q_B: np.ndarray
    cov: np.ndarray
    corners: np.ndarray
    reprojection_error: float = 0.0
