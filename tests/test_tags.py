"""tag36h11 images: structure, every id decodes, AprilTag's corner order on the printed tag."""

from __future__ import annotations

import numpy as np
import pupil_apriltags
import pytest

from pcnmpc.sim import tags

PPC = 4  # pixels per cell of the test images
TILE = (tags.CELLS + 2) * PPC  # a tag with one extra white cell of margin


@pytest.fixture(scope="module")
def detector() -> pupil_apriltags.Detector:
    return pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=1.0)


def test_cell_structure() -> None:
    for tag_id in (0, 1, 300, 586):
        c = tags.tag_cells(tag_id)
        assert c.shape == (10, 10) and c.dtype == np.uint8
        assert set(np.unique(c)) <= {0, 255}
        ring = np.concatenate([c[0], c[-1], c[:, 0], c[:, -1]])
        assert np.all(ring == 255), "outer ring must be white"
        inner = c[1:-1, 1:-1]
        black = np.concatenate([inner[0], inner[-1], inner[:, 0], inner[:, -1]])
        assert np.all(black == 0), "second ring must be black"
    codes = {tags.tag_cells(i)[2:-2, 2:-2].tobytes() for i in range(tags.NUM_IDS)}
    assert len(codes) == tags.NUM_IDS


def test_bad_ids() -> None:
    for bad in (-1, tags.NUM_IDS, 1.5, True, "3"):
        with pytest.raises(ValueError):
            tags.tag_cells(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        tags.tag_image(0, pixels_per_cell=0)


def test_image_scaling() -> None:
    img = tags.tag_image(5, pixels_per_cell=3, margin_cells=2)
    assert img.shape == (14 * 3, 14 * 3)
    np.testing.assert_array_equal(img[6::3, 6::3][:10, :10], tags.tag_cells(5))


def test_every_id_decodes_with_corner_order(detector: pupil_apriltags.Detector) -> None:
    """All 587 ids, tiled 10 x 10 per image: right id, exact code, corners BL, BR, TR, TL."""
    ids = list(range(tags.NUM_IDS))
    per_row = 10
    found: dict[int, np.ndarray] = {}
    expected: dict[int, np.ndarray] = {}
    for start in range(0, len(ids), per_row * per_row):
        chunk = ids[start : start + per_row * per_row]
        sheet = np.full((per_row * TILE, per_row * TILE), 255, dtype=np.uint8)
        for k, tag_id in enumerate(chunk):
            r, c = divmod(k, per_row)
            sheet[r * TILE : (r + 1) * TILE, c * TILE : (c + 1) * TILE] = tags.tag_image(
                tag_id, PPC, margin_cells=1
            )
            # Black square from cell 2 to cell 10 of the tile; pixel edges at integer coordinates.
            x0, y0 = c * TILE + 2 * PPC, r * TILE + 2 * PPC
            x1, y1 = x0 + 8 * PPC, y0 + 8 * PPC
            expected[tag_id] = np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]], dtype=float)
        for det in detector.detect(sheet):
            assert det.hamming == 0
            found[int(det.tag_id)] = np.asarray(det.corners)
    assert sorted(found) == ids
    for tag_id in ids:
        # corner 0 bottom-left, 1 bottom-right, 2 top-right, 3 top-left (image rows grow down)
        np.testing.assert_allclose(found[tag_id], expected[tag_id], atol=0.3, err_msg=str(tag_id))


def test_marker_frame_order() -> None:
    s = 0.2
    c = tags.corners_marker_frame(s)
    np.testing.assert_allclose(c[:, :2], [[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    np.testing.assert_allclose(
        tags.ippe_object_points(s)[:, :2], [[-0.1, 0.1], [0.1, 0.1], [0.1, -0.1], [-0.1, -0.1]]
    )
    assert tags.full_side(0.2) == pytest.approx(0.25)
