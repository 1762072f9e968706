"""Regions of interest of the rendered camera: where the filter predicts its mapped tags in the image.

Each mapped marker's predicted pose in the body frame ``(p_BM, q_BM, S)`` (``S = H P H^T``, the
filter's predictive covariance, :data:`pcnmpc.vision.Prediction`) is projected with the camera model;
the rectangle around its 4 corners is padded by

    pad = side / 8 + margin_px + sigmas * sigma_px + blur_px / 2

``side / 8`` the white ring around the black square (the detector needs it), ``sigma_px`` the
largest corner standard deviation of the first-order projection of ``S`` (position and the local
rotation ``R_BM Exp(dtheta)``), ``blur_px`` the motion blur's extent over the exposure. Rectangles
are aligned to the detector's decimation tiles (:func:`tile_alignment`: the crop's quad
thresholding then sees the full image's tiles), clipped to the image and merged where they overlap.

A tag the camera found in the last frame but the filter has not mapped yet (the filter confirms a
new id by 2 sightings within 0.1 s) is followed from its last corners (:func:`corner_rect`), padded
by twice the margin and its last image motion: otherwise it would be seen only at the whole-image
searches and never confirmed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .. import _core
from ..rotations import quats_to_matrices
from ..sim import tags
from .observation import Prediction

__all__ = [
    "Rect",
    "corner_rect",
    "merge_rects",
    "predicted_corners",
    "predicted_rects",
    "tile_alignment",
]

Rect = tuple[int, int, int, int]
"""``(x0, y0, x1, y1)``: pixel columns ``x0 .. x1 - 1`` and rows ``y0 .. y1 - 1``."""

_NEAR_M = 0.02  # a corner nearer than this to the camera plane: no rectangle for that tag


def tile_alignment(decimation: float) -> int:
    """Pixels between the origins of the AprilTag detector's threshold tiles (4 decimated pixels):
    6 at ``quad_decimate = 1.5`` (3 px -> 2), ``4 f`` at an integer factor ``f`` (the detector
    truncates other factors to an integer)."""
    if decimation == 1.5:
        return 6
    return 4 * max(1, int(decimation))


def predicted_corners(
    predicted: Prediction,
    K: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray,
    size: float,
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The predicted tags' corners in the image and their spread.

    Returns:
        ``(ids, corners (n, 4, 2) px, NaN for a tag with a corner nearer than 2 cm to the camera
        plane or behind it; sigma_px (n,))``, ``sigma_px`` the square root of the largest trace of
        a corner's first-order covariance ``J S J^T`` (an upper bound of its largest standard
        deviation).
    """
    ids = [int(i) for i in predicted]
    n = len(ids)
    if not n:
        return ids, np.zeros((0, 4, 2)), np.zeros(0)
    values = [predicted[i] for i in ids]
    p = np.array([v[0] for v in values], dtype=float).reshape(n, 3)
    R = quats_to_matrices(np.array([v[1] for v in values], dtype=float).reshape(n, 4))
    S = np.zeros((n, 6, 6))
    for k, v in enumerate(values):
        if len(v) > 2:
            S[k] = v[2]
    c_M = tags.corners_marker_frame(size)  # (4, 3)
    R_CB = np.asarray(R_BC, float).T
    # Corners in the camera frame, (n, 4, 3): R_CB (p + R c - p_BC).
    X = (p[:, None, :] + c_M @ np.swapaxes(R, 1, 2) - np.asarray(p_BC, float)) @ R_BC
    f, cx, cy = float(K[0, 0]), float(K[0, 2]), float(K[1, 2])
    z = X[..., 2]
    zs = np.where(z > _NEAR_M, z, 1.0)
    corners = np.stack([f * X[..., 0] / zs + cx, f * X[..., 1] / zs + cy], axis=-1)
    corners[~np.all(z > _NEAR_M, axis=1)] = np.nan
    # d(u, v)/dX_C (n, 4, 2, 3) and dX_C/d(p, dtheta) (n, 4, 3, 6), dtheta the local rotation:
    # d(R Exp(dtheta) c)/d dtheta = -R [c]x.
    Ju = np.zeros((n, 4, 2, 3))
    Ju[..., 0, 0] = Ju[..., 1, 1] = f / zs
    Ju[..., 0, 2] = -f * X[..., 0] / zs**2
    Ju[..., 1, 2] = -f * X[..., 1] / zs**2
    skew = _skews(c_M)
    Jx = np.empty((n, 4, 3, 6))
    Jx[..., :3] = R_CB
    Jx[..., 3:] = -((R_CB @ R)[:, None] @ skew)
    J = Ju @ Jx  # (n, 4, 2, 6)
    cov = J @ S[:, None] @ np.swapaxes(J, -1, -2)  # (n, 4, 2, 2)
    tr = np.maximum(cov[..., 0, 0] + cov[..., 1, 1], 0.0)
    return ids, corners, np.sqrt(tr.max(axis=1))


def _skews(c: np.ndarray) -> np.ndarray:
    """``[c_k]x`` of the rows of ``c`` (m, 3), (m, 3, 3)."""
    skew = np.zeros((len(c), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -c[:, 2], c[:, 1], -c[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = c[:, 2], -c[:, 1], c[:, 0]
    return skew


def predicted_rects(
    predicted: Prediction,
    K: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray,
    size: float,
    width: int,
    height: int,
    *,
    margin_px: float,
    sigmas: float,
    blur_px: float = 0.0,
    align: int = 1,
) -> tuple[list[Rect], list[int]]:
    """Rectangles around the predicted tags that fall at least partly in the image (merged), and
    the ids of those tags."""
    if not predicted:
        return [], []
    ids = [int(i) for i in predicted]
    # predicted_corners, _corner_boxes, _aligned and merge_rects in one C++ call: the same
    # rectangles (the corners' floats may differ from NumPy's in the last bits).
    rects, kept = _core.predicted_tag_rects(
        [predicted[i] for i in ids],
        float(K[0, 0]),
        float(K[0, 2]),
        float(K[1, 2]),
        np.asarray(p_BC, dtype=float),
        np.asarray(R_BC, dtype=float),
        float(size),
        _NEAR_M,
        float(margin_px),
        float(sigmas),
        float(blur_px),
        float(tags.BLACK_CELLS),
        int(align),
        int(width),
        int(height),
    )
    return rects, [ids[k] for k in kept]


def predicted_rects_numpy(
    predicted: Prediction,
    K: np.ndarray,
    p_BC: np.ndarray,
    R_BC: np.ndarray,
    size: float,
    width: int,
    height: int,
    *,
    margin_px: float,
    sigmas: float,
    blur_px: float = 0.0,
    align: int = 1,
) -> tuple[list[Rect], list[int]]:
    """:func:`predicted_rects` in NumPy and Python (the reference of the tests)."""
    if not predicted:
        return [], []
    ids, corners, sigma_px = predicted_corners(predicted, K, p_BC, R_BC, size)
    pads = margin_px + sigmas * sigma_px + 0.5 * blur_px
    boxes = _corner_boxes(corners, pads, width, height)
    rects: list[Rect] = []
    seen: list[int] = []
    for k, i in enumerate(ids):
        if boxes[k] is not None:
            rects.append(_aligned(boxes[k], align, width, height))
            seen.append(i)
    return merge_rects_python(rects, align, width, height), seen


def _corner_boxes(
    corners: np.ndarray, pads: np.ndarray, width: int, height: int
) -> list[list[float] | None]:
    """:func:`corner_rect`'s padded boxes ``[x0, y0, x1, y1]`` (before alignment) of tags'
    corners (n, 4, 2) with pads (n,), all tags at once; None for a tag that misses the image or
    has a corner that is not finite."""
    c = np.asarray(corners, dtype=float).reshape(-1, 4, 2)
    side = np.max(np.sqrt(np.sum((c[:, [1, 2, 3, 0]] - c) ** 2, axis=2)), axis=1)
    pad = side / tags.BLACK_CELLS + np.asarray(pads, dtype=float)
    lo = c.min(axis=1) - pad[:, None]
    hi = c.max(axis=1) + pad[:, None]
    ok = (
        np.all(np.isfinite(c), axis=(1, 2))
        & (hi[:, 0] > 0.0)
        & (hi[:, 1] > 0.0)
        & (lo[:, 0] < width)
        & (lo[:, 1] < height)
    )
    box = np.concatenate([lo, hi], axis=1).tolist()
    return [b if good else None for b, good in zip(box, ok.tolist(), strict=True)]


def corner_rect(
    corners: np.ndarray, pad: float, align: int, width: int, height: int
) -> Rect | None:
    """The aligned rectangle around a tag's corners (4, 2) padded by its white ring (side / 8)
    and ``pad`` px, clipped to the image; None when it misses the image or a corner is not finite."""
    c = np.asarray(corners, dtype=float).reshape(1, 8)
    return _core.corner_rects(
        c, np.array([float(pad)]), float(tags.BLACK_CELLS), int(align), int(width), int(height)
    )[0]


def corner_rect_numpy(
    corners: np.ndarray, pad: float, align: int, width: int, height: int
) -> Rect | None:
    """:func:`corner_rect` in NumPy (the reference of the tests)."""
    box = _corner_boxes(corners, np.array([pad]), width, height)[0]
    return None if box is None else _aligned(box, align, width, height)


def _aligned(r: Sequence[float], align: int, width: int, height: int) -> Rect:
    x0 = max(0, int(math.floor(r[0] / align)) * align)
    y0 = max(0, int(math.floor(r[1] / align)) * align)
    x1 = min(int(width), int(math.ceil(r[2] / align)) * align)
    y1 = min(int(height), int(math.ceil(r[3] / align)) * align)
    return x0, y0, x1, y1


def merge_rects(rects: Sequence[Rect], align: int, width: int, height: int) -> list[Rect]:
    """Rectangles that overlap (or touch) replaced by their bounding box until none do; sorted
    (C++: :func:`merge_rects_python`'s integer steps)."""
    return _core.merge_rects([tuple(int(v) for v in r) for r in rects], align, width, height)


def merge_rects_python(rects: Sequence[Rect], align: int, width: int, height: int) -> list[Rect]:
    """:func:`merge_rects` in Python (the reference of the tests)."""
    out = [tuple(int(v) for v in r) for r in rects]
    merged = True
    while merged:
        merged = False
        for a in range(len(out)):
            for b in range(a + 1, len(out)):
                ra, rb = out[a], out[b]
                if ra[0] <= rb[2] and rb[0] <= ra[2] and ra[1] <= rb[3] and rb[1] <= ra[3]:
                    out[a] = (
                        min(ra[0], rb[0]),
                        min(ra[1], rb[1]),
                        max(ra[2], rb[2]),
                        max(ra[3], rb[3]),
                    )
                    del out[b]
                    merged = True
                    break
            if merged:
                break
    return sorted(_aligned(r, align, width, height) for r in out)  # type: ignore[arg-type]
