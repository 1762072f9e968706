"""tag36h11 marker images, generated from the family's codes (OpenCV's built-in dictionary).

A tag36h11 image is 10 x 10 cells: a white outer ring, a black ring and 6 x 6 data bits. The pose
"tag size" is the side of the black square, 8/10 of the full image side.

Orientation. The images here are in AprilTag's printed orientation: the AprilTag detector reports
the corners of such an image, upright on screen, as bottom-left, bottom-right, top-right, top-left
(corners 0..3). OpenCV 4.x's ``DICT_APRILTAG_36h11`` draws the same codes rotated by 180 degrees
(corner 0 top-right), so :func:`tag_cells` turns them back. OpenCV 5 changed that dictionary's
orientation again: the package pins ``opencv-python-headless < 5`` and a test decodes every image.

Marker frame (formats.md): origin at the tag centre, x right, y up on the printed tag, z out of the
printed face. The detector's corners 0..3 are then at ``(-s/2, -s/2)``, ``(s/2, -s/2)``,
``(s/2, s/2)``, ``(-s/2, s/2)`` (:func:`corners_marker_frame`), and OpenCV's
``SOLVEPNP_IPPE_SQUARE`` object points ``(-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2)`` are
detector corners ``IPPE_ORDER = (3, 2, 1, 0)``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

FAMILY = "tag36h11"
NUM_IDS = 587  # codes in tag36h11
CELLS = 10  # cells per side of the full image (white ring included)
BLACK_CELLS = 8  # cells per side of the black square (the pose "size")
IPPE_ORDER = (3, 2, 1, 0)  # detector corners in SOLVEPNP_IPPE_SQUARE's object-point order


def _check_id(tag_id: int) -> int:
    if isinstance(tag_id, bool) or not isinstance(tag_id, (int, np.integer)):
        raise ValueError(f"{FAMILY}: tag id must be an integer, got {tag_id!r}")
    if not 0 <= int(tag_id) < NUM_IDS:
        raise ValueError(f"{FAMILY}: tag id {tag_id} outside [0, {NUM_IDS - 1}]")
    return int(tag_id)


@lru_cache(maxsize=1024)
def _cells_cached(tag_id: int) -> np.ndarray:
    import cv2  # local: only image generation needs OpenCV

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    inner = cv2.aruco.generateImageMarker(dictionary, tag_id, BLACK_CELLS, borderBits=1)
    inner = np.rot90(inner, 2)  # OpenCV 4.x draws AprilTag codes upside down
    cells = np.pad(inner, 1, constant_values=255)
    cells = np.where(cells > 127, 255, 0).astype(np.uint8)
    cells.setflags(write=False)
    return cells


def tag_cells(tag_id: int) -> np.ndarray:
    """The 10 x 10 cell image of a tag (uint8, 0 black / 255 white), row 0 at the top."""
    return _cells_cached(_check_id(tag_id)).copy()


def tag_image(tag_id: int, pixels_per_cell: int = 16, margin_cells: int = 0) -> np.ndarray:
    """Tag image upscaled by pixel repetition (sharp edges), optionally with extra white margin.

    Args:
        tag_id: id in ``[0, 586]``.
        pixels_per_cell: image pixels per tag cell (>= 1).
        margin_cells: extra white cells around the 10 x 10 image (>= 0), for detector tests.

    Returns:
        uint8 array of shape ``((10 + 2 m) p, (10 + 2 m) p)``.
    """
    if int(pixels_per_cell) < 1:
        raise ValueError(f"pixels_per_cell must be >= 1, got {pixels_per_cell}")
    if int(margin_cells) < 0:
        raise ValueError(f"margin_cells must be >= 0, got {margin_cells}")
    cells = np.pad(_cells_cached(_check_id(tag_id)), int(margin_cells), constant_values=255)
    ppc = int(pixels_per_cell)
    return np.repeat(np.repeat(cells, ppc, axis=0), ppc, axis=1)


def full_side(size: float) -> float:
    """Side of the full tag image (white ring included) for a black-square side ``size``."""
    return float(size) * CELLS / BLACK_CELLS


def corners_marker_frame(size: float) -> np.ndarray:
    """Corners in the marker frame, shape (4, 3), in the detector's order (see module doc)."""
    h = 0.5 * float(size)
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


def ippe_object_points(size: float) -> np.ndarray:
    """SOLVEPNP_IPPE_SQUARE's object points, shape (4, 3): corners ``IPPE_ORDER`` of the tag."""
    return corners_marker_frame(size)[list(IPPE_ORDER)]
