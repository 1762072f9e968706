"""AprilTag detection (pupil-apriltags) and the sub-pixel refinement of its corners."""

from __future__ import annotations

import ctypes
from collections.abc import Iterable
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
        full_frame_every: the rendered camera in a closed loop detects in regions of interest
            around the tags the filter predicts in view (:mod:`pcnmpc.vision.roi`) and searches
            the whole image every this many frames (and at every frame without a prediction in
            the image: before the map exists, after a filter reset, between tags) for new tags;
            the sensor model is then applied in the regions only. 1 = the whole image at every
            frame (no regions). Default 6: at 60 Hz a new tag is searched for at 10 Hz.
        roi_margin_px: pixels added around each predicted tag (and its white ring).
        roi_sigmas: standard deviations of the predicted corners added to the margin.
        roi_max_fraction: above this share of the image in regions, the whole image is searched.
        min_white_black_diff: AprilTag's ``qtp.min_white_black_diff`` (grey levels): the quad
            thresholding skips a tile whose neighbourhood's max - min is below it. AprilTag's
            default 5 lies inside the sensor noise's range (about 2.8 grey levels rms at mid
            grey by default: a 3 x 3-tile neighbourhood spans 12-15 of them), so every flat tile
            of a noisy image is thresholded into noise clusters, 10-12 ms of the 480 x 480 frame's
            detection; 15 skips them (1.2 ms) and keeps every tag's edge (docs/performance.md).
    """

    decimation: float = 1.5
    threads: int = 1
    sigma: float = 0.0
    refine_edges: bool = True
    sharpening: float = 0.25
    min_decision_margin: float = 30.0
    max_hamming: int = 0
    refine_corners: bool = True
    min_white_black_diff: int = 15
    full_frame_every: int = 6
    roi_margin_px: float = 8.0
    roi_sigmas: float = 3.0
    roi_max_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not self.decimation >= 1.0:
            raise ValueError(f"DetectorSettings.decimation must be >= 1, got {self.decimation}")
        if int(self.threads) < 1:
            raise ValueError(f"DetectorSettings.threads must be >= 1, got {self.threads}")
        if self.sigma < 0.0 or self.sharpening < 0.0:
            raise ValueError("DetectorSettings.sigma and sharpening must be >= 0")
        if not 0 <= int(self.max_hamming) <= 2:
            raise ValueError(f"DetectorSettings.max_hamming must be 0..2, got {self.max_hamming}")
        if not 0 <= int(self.min_white_black_diff) <= 255:
            raise ValueError(
                "DetectorSettings.min_white_black_diff must be 0..255, "
                f"got {self.min_white_black_diff}"
            )
        if int(self.full_frame_every) < 1:
            raise ValueError(
                f"DetectorSettings.full_frame_every must be >= 1, got {self.full_frame_every}"
            )
        if not (self.roi_margin_px >= 0.0 and self.roi_sigmas >= 0.0):
            raise ValueError("DetectorSettings.roi_margin_px and roi_sigmas must be >= 0")
        if not 0.0 < self.roi_max_fraction <= 1.0:
            raise ValueError("DetectorSettings.roi_max_fraction must be in (0, 1]")


@dataclass(frozen=True)
class Detection:
    """One tag found in an image: id and corners in AprilTag order, shape (4, 2), px."""

    id: int
    corners: np.ndarray
    hamming: int = 0
    decision_margin: float = float("inf")


class _QuadThreshParams(ctypes.Structure):
    """AprilTag 3's ``apriltag_quad_thresh_params`` (apriltag.h)."""

    _fields_ = [
        ("min_cluster_pixels", ctypes.c_int),
        ("max_nmaxima", ctypes.c_int),
        ("critical_rad", ctypes.c_float),
        ("cos_critical_rad", ctypes.c_float),
        ("max_line_fit_mse", ctypes.c_float),
        ("min_white_black_diff", ctypes.c_int),
        ("deglitch", ctypes.c_int),
    ]


class _DetectorHead(ctypes.Structure):
    """The head of AprilTag 3's ``apriltag_detector`` up to ``qtp`` (pupil-apriltags binds only
    the fields before it)."""

    _fields_ = [
        ("nthreads", ctypes.c_int),
        ("quad_decimate", ctypes.c_float),
        ("quad_sigma", ctypes.c_float),
        ("refine_edges", ctypes.c_int),
        ("decode_sharpening", ctypes.c_double),
        ("debug", ctypes.c_int),
        ("qtp", _QuadThreshParams),
    ]


# apriltag_detector_create()'s values: the layout is trusted only when they are found there.
_QTP_DEFAULTS = {"min_cluster_pixels": 5, "max_nmaxima": 10, "min_white_black_diff": 5}


def _quad_thresh_params(det: Any, check: bool = True) -> _QuadThreshParams:
    """The detector's quad-threshold parameters; with ``check``, after checking that the
    structure is AprilTag 3's (the fields pupil-apriltags binds agree and the others hold
    apriltag_detector_create's defaults: a fresh detector), or RuntimeError."""
    head = ctypes.cast(det.tag_detector_ptr, ctypes.POINTER(_DetectorHead)).contents
    q = head.qtp
    if not check:
        return q
    ok = (
        all(getattr(q, k) == v for k, v in _QTP_DEFAULTS.items())
        and abs(q.max_line_fit_mse - 10.0) < 1e-6
        and abs(q.cos_critical_rad - 0.98480775) < 1e-6
        and q.deglitch == 0
        and head.nthreads == det.tag_detector_ptr.contents.nthreads
    )
    if not ok:
        raise RuntimeError(
            "pupil_apriltags: the detector's quad-threshold parameters are not where AprilTag 3 "
            "keeps them; use DetectorSettings(min_white_black_diff=5) (AprilTag's default)"
        )
    return q


class AprilTagDetector:
    """Owns a ``pupil_apriltags.Detector`` and releases it safely.

    pupil-apriltags 1.0.4 destroys the tag family before the detector, whose destructor then reads
    the family's freed decode table (an intermittent segfault when a detector is collected).
    Clearing the detector's families first avoids it. ``min_white_black_diff`` is not among
    pupil-apriltags' arguments: it is written into the C structure (checked first).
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
        wbd = int(settings.min_white_black_diff)
        if wbd != _QTP_DEFAULTS["min_white_black_diff"]:
            _quad_thresh_params(self._det).min_white_black_diff = wbd

    def detect(self, image: np.ndarray) -> list[Any]:
        return self._det.detect(image)

    def core(self, settings: DetectorSettings, known_ids: Iterable[int] | None) -> Any:
        """The same detector driven from C++ (``_core.TagDetector``: AprilTag's C entry points
        called as pupil-apriltags calls them, each image copied into one of the library's, then
        the Hamming, decision-margin and id gates and the corner refinement of
        :meth:`pcnmpc.vision.rendered.RenderedCamera.detect`), or None when pupil-apriltags does
        not expose them. It holds raw pointers: this object must outlive it."""
        det = self._det
        try:
            lib = det.libc
            address = [
                ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
                for name in (
                    "image_u8_create",
                    "image_u8_destroy",
                    "apriltag_detector_detect",
                    "apriltag_detections_destroy",
                )
            ]
            ptr = ctypes.cast(det.tag_detector_ptr, ctypes.c_void_p).value
        except (AttributeError, ctypes.ArgumentError, TypeError):
            return None
        if not all(address) or not ptr:
            return None
        return _core.TagDetector(
            *address,
            ptr,
            max_hamming=int(settings.max_hamming),
            min_decision_margin=float(settings.min_decision_margin),
            known_ids=None if known_ids is None else sorted(int(i) for i in known_ids),
            refine=bool(settings.refine_corners),
        )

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
