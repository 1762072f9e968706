"""AprilTag detection (pupil-apriltags) and the sub-pixel refinement of its corners."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from ..sim import tags

__all__ = ["AprilTagDetector", "Detection", "DetectorSettings", "refine_corners"]


@dataclass(frozen=True)
class DetectorSettings:
    """AprilTag detector (pupil-apriltags, AprilTag 3) settings.

    Attributes:
        decimation: ``quad_decimate``; 1.5 to 2 halves the detection time at 640x480.
        threads: detector threads.
        sigma: ``quad_sigma`` (Gaussian blur before quad detection, px; 0 = none).
        refine_edges: ``refine_edges`` (snap edges to the full-resolution image).
        sharpening: ``decode_sharpening``.
        min_decision_margin: detections with a lower decision margin are rejected.
        max_hamming: detections with more corrected bits are rejected (0: exact codes only).
        refine_corners: refine the detector's corners by line fits to the black square's edges
            (:func:`refine_corners`); cuts corner errors on rendered images about tenfold.
    """

    decimation: float = 1.5
    threads: int = 1
    sigma: float = 0.0
    refine_edges: bool = True
    sharpening: float = 0.25
    min_decision_margin: float = 30.0
    max_hamming: int = 0
    refine_corners: bool = True

    def __post_init__(self) -> None:
        if not self.decimation >= 1.0:
            raise ValueError(f"DetectorSettings.decimation must be >= 1, got {self.decimation}")
        if int(self.threads) < 1:
            raise ValueError(f"DetectorSettings.threads must be >= 1, got {self.threads}")
        if self.sigma < 0.0 or self.sharpening < 0.0:
            raise ValueError("DetectorSettings.sigma and sharpening must be >= 0")
        if not 0 <= int(self.max_hamming) <= 2:
            raise ValueError(f"DetectorSettings.max_hamming must be 0..2, got {self.max_hamming}")


@dataclass(frozen=True)
class Detection:
    """One tag found in an image: id and corners in AprilTag order, shape (4, 2), px."""

    id: int
    corners: np.ndarray
    hamming: int = 0
    decision_margin: float = float("inf")


class AprilTagDetector:
    """Owns a ``pupil_apriltags.Detector`` and releases it safely.

    pupil-apriltags 1.0.4 destroys the tag family before the detector, whose destructor then reads
    the family's freed decode table (an intermittent segfault when a detector is collected).
    Clearing the detector's families first avoids it.
    """

    def __init__(self, settings: DetectorSettings) -> None:
        import pupil_apriltags

        self._det = pupil_apriltags.Detector(
            families=tags.FAMILY,
            nthreads=int(settings.threads),
            quad_decimate=float(settings.decimation),
            quad_sigma=float(settings.sigma),
            refine_edges=int(bool(settings.refine_edges)),
            decode_sharpening=float(settings.sharpening),
        )

    def detect(self, image: np.ndarray) -> list[Any]:
        return self._det.detect(image)

    def __del__(self) -> None:
        det = getattr(self, "_det", None)
        if det is not None and getattr(det, "tag_detector_ptr", None) is not None:
            det.libc.apriltag_detector_clear_families(det.tag_detector_ptr)


def refine_corners(image: np.ndarray, corners: np.ndarray, max_shift_px: float = 1.5) -> np.ndarray:
    """Sub-pixel corners of a tag's black square from straight-line fits to its 4 edges.

    Along each edge (away from the corners) the grayscale profile across the edge is sampled
    (bilinear) within the black and white rings; the edge point is the centroid of the profile's
    gradient, a line is fitted to the points by total least squares and adjacent lines are
    intersected (C++, about 30 us per tag). A corner that would move by more than
    ``max_shift_px`` keeps the detector's value; tags under ~8 px per side are left as they are.

    Args:
        image: grayscale image, uint8 (H, W).
        corners: the detector's corners (4, 2), AprilTag order.

    Returns:
        Refined corners (4, 2).
    """
    img = np.ascontiguousarray(image, dtype=np.uint8)
    out, _ = _core.refine_tag_corners(
        img, np.asarray(corners, dtype=float).reshape(4, 2), max_shift_px
    )
    return np.asarray(out)
