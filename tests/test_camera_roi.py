"""The rendered camera's regions of interest: the predicted corners and their spread, the
rectangles, and in a rendered closed loop the same tags and corners as a whole-image detection."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pcnmpc import rotations, vision  # noqa: E402
from pcnmpc.config import load_scenario  # noqa: E402
from pcnmpc.loop.closed_loop import ClosedLoop  # noqa: E402
from pcnmpc.sim import tags  # noqa: E402
from pcnmpc.vision.roi import (  # noqa: E402
    merge_rects,
    predicted_corners,
    predicted_rects,
    tile_alignment,
)

from conftest import EXAMPLES  # noqa: E402

CAM = vision.default_camera_params()
K = vision.intrinsics(CAM).matrix
P_BC, R_BC = np.asarray(CAM.p_BC), np.asarray(CAM.R_BC)


def _random_prediction(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tag 0.8-2 m in front of the camera, tilted, with a random pose covariance."""
    p_C = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.8, 2.0)])
    R_CM = rotations.rotvec_to_matrix(np.array([np.pi, 0.0, 0.0]) + rng.normal(0.0, 0.4, 3))
    p_B = R_BC @ p_C + P_BC
    q_B = rotations.matrix_to_quat(R_BC @ R_CM)
    A = rng.normal(size=(6, 6)) * np.array([0.01] * 3 + [0.02] * 3)
    return p_B, q_B, A @ A.T


def test_predicted_corners_are_the_projection_and_their_spread_the_sampled_one():
    rng = np.random.default_rng(0)
    size = 0.2
    for _ in range(5):
        p_B, q_B, S = _random_prediction(rng)
        ids, corners, sigma = predicted_corners({3: (p_B, q_B, S)}, K, P_BC, R_BC, size)
        assert ids == [3]
        # The projection: the geometric camera's noise-free corners of the same pose.
        R_BM = rotations.quat_to_matrix(q_B)
        c_B = p_B + (R_BM @ tags.corners_marker_frame(size).T).T
        x = (c_B - P_BC) @ R_BC
        np.testing.assert_allclose(
            corners[0], (x[:, :2] / x[:, 2:]) * K[0, 0] + K[:2, 2], atol=1e-9
        )
        # The spread: poses drawn from S (position, then the local rotation R Exp(dtheta)).
        d = rng.multivariate_normal(np.zeros(6), S, size=4000)
        samples = []
        for e in d:
            R = R_BM @ rotations.rotvec_to_matrix(e[3:])
            _, c, _ = predicted_corners(
                {3: (p_B + e[:3], rotations.matrix_to_quat(R))}, K, P_BC, R_BC, size
            )
            samples.append(c[0])
        s = np.asarray(samples)  # (m, 4, 2)
        tr = s.var(axis=0).sum(axis=1)  # per corner: var u + var v
        assert sigma[0] == pytest.approx(np.sqrt(tr.max()), rel=0.08)


def test_a_tag_behind_the_camera_has_no_corners_and_no_prediction_no_rectangle():
    p_B = R_BC @ np.array([0.0, 0.0, -1.0]) + P_BC
    q_B = rotations.matrix_to_quat(R_BC)
    _, corners, _ = predicted_corners({1: (p_B, q_B)}, K, P_BC, R_BC, 0.2)
    assert np.isnan(corners).all()
    rects, seen = predicted_rects(
        {1: (p_B, q_B)}, K, P_BC, R_BC, 0.2, 480, 480, margin_px=8.0, sigmas=3.0
    )
    assert rects == [] and seen == []


def test_rectangles_merge_when_they_overlap_and_are_aligned_to_the_tiles():
    assert tile_alignment(1.5) == 6 and tile_alignment(2.0) == 8 and tile_alignment(1.0) == 4
    r = merge_rects([(0, 0, 12, 12), (6, 6, 24, 30), (60, 60, 72, 72)], 6, 100, 100)
    assert r == [(0, 0, 24, 30), (60, 60, 72, 72)]
    # Clipped to the image; the far edge is the image's even when not a multiple of the tiles.
    assert merge_rects([(90, 90, 120, 120)], 8, 100, 100) == [(88, 88, 100, 100)]


@pytest.fixture(scope="module")
def rendered_run():
    """fig2_upper, rendered, 3 s: every frame's image, regions and detections, and the
    detections of the same image searched whole."""
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=3.0, camera_mode="rendered"
    )
    loop = ClosedLoop(sc)
    cam = loop.camera
    frames: list[dict] = []
    observe, detect = cam.observe, cam.detect

    def spy_detect(image, rects=None):  # the detections the loop's frame used
        out = detect(image, rects)
        frames[-1]["dets"] = {d.id: d.corners for d in out}
        return out

    def spy_observe(t, p_WB=None, q_WB=None, predicted=None):
        frames.append({"predicted": dict(predicted) if predicted else {}})
        return observe(t, p_WB, q_WB, predicted)

    def on_camera(lp, t, obs):
        f = frames[-1]
        f["rects"], f["windows"] = cam.last_rects, cam.last_windows
        f["window_clean"] = cam._clean.copy()  # before the whole scene is rendered for the image
        f["image"] = cam.last_image.copy()  # the rest of a region frame filled in now
        f["clean"] = cam._clean.copy()
        f["whole"] = {d.id: d.corners for d in detect(f["image"])}

    cam.detect, cam.observe = spy_detect, spy_observe
    loop.on_camera = on_camera
    res = loop.run()
    return loop, res, frames


def test_regions_find_every_mapped_tag_the_whole_image_finds_with_the_same_corners(rendered_run):
    loop, res, frames = rendered_run
    n_every = loop.camera.detector_settings.full_frame_every
    region_frames = [f for f in frames if f["rects"] is not None]
    assert len(region_frames) > 0.6 * len(frames)  # the regions are the rule, not the exception
    assert sum(len(f["whole"]) for f in region_frames) > len(region_frames)  # tags in view
    worst = 0.0
    for f in region_frames:
        for i, c in f["whole"].items():
            if i in f["predicted"]:  # a mapped tag: the regions must find it
                assert i in f["dets"], f"tag {i} lost in the regions"
                worst = max(worst, float(np.abs(f["dets"][i] - c).max()))
        # Nothing found in the regions that the whole image does not find.
        assert set(f["dets"]) <= set(f["whole"])
    assert worst < 0.05
    # A tag the filter has not mapped yet waits at most until the next whole-image search.
    since = 0
    for f in frames:
        since = 0 if f["rects"] is None else since + 1
        assert since < n_every
    whole = [f for f in frames if f["rects"] is None]
    for f in whole:
        assert set(f["dets"]) == set(f["whole"])
    assert loop.camera.stats.full_frames == len(whole)
    assert res.summary["detections"] > 0 and not res.summary["crashed"]


def test_the_rendered_window_is_the_whole_renders_window(rendered_run):
    """A region frame renders the windows around its regions only; their pixels are those of the
    whole scene rendered at the same instant, up to the rasterizer's rounding: 1 grey level on
    a few in 1e4 of them, and a pixel whose centre lies on a tag's edge or a texel boundary that
    falls the other way (a few in 1e6)."""
    _, _, frames = rendered_run
    windowed = [f for f in frames if f["windows"] is not None]
    assert len(windowed) > 0.5 * len(frames)
    assert any(len(f["windows"]) > 1 for f in windowed)
    big, differing, total = 0, 0, 0
    for f in windowed:
        assert sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in f["windows"]) < 0.7 * 480 * 480
        for x, y, xe, ye in f["rects"]:  # each region lies in a window
            assert any(
                x0 <= x and y0 <= y and xe <= x1 and ye <= y1 for x0, y0, x1, y1 in f["windows"]
            )
        for x0, y0, x1, y1 in f["windows"]:
            d = np.abs(f["window_clean"][y0:y1, x0:x1].astype(int) - f["clean"][y0:y1, x0:x1])
            big += int((d > 1).sum())
            differing += int((d > 0).sum())
            total += d.size
    assert differing < 1e-3 * total and big < 1e-5 * total


def test_a_region_frame_image_is_noisy_everywhere_and_the_detector_saw_its_pixels(rendered_run):
    loop, _, frames = rendered_run
    f = next(f for f in frames if f["rects"] is not None and len(f["rects"]) >= 1)
    img = f["image"].astype(float)
    mask = np.zeros(img.shape, bool)
    for x0, y0, x1, y1 in f["rects"]:
        mask[y0:y1, x0:x1] = True
    # Outside the regions the sensor model was applied too (shot noise on the lit floor): the
    # difference of neighbouring pixels is noisy, not the clean render's zeros.
    dx = np.diff(img, axis=1)[~mask[:, 1:] & ~mask[:, :-1]]
    assert 1.5 < np.median(np.abs(dx)) < 10.0


def test_runs_do_not_depend_on_reading_the_images_and_whole_frames_stay_available():
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=1.2, camera_mode="rendered"
    )
    plain = ClosedLoop(sc).run()
    read = ClosedLoop(sc, on_camera=lambda lp, t, o: lp.camera.last_image.sum())
    watched = read.run()
    for k in ("det_t", "det_id", "det_corners", "p_true"):
        np.testing.assert_array_equal(plain.log[k], watched.log[k])
    whole = ClosedLoop(sc, detector=vision.DetectorSettings(full_frame_every=1))
    res = whole.run()
    assert whole.camera.stats.full_frames == whole.camera.stats.frames > 60
    assert whole.camera.stats.roi_pixels == 0
    assert res.summary["detections"] > 0
    assert read.camera.stats.full_frames < read.camera.stats.frames / 2


def test_the_quad_threshold_above_the_noise_finds_the_same_tags(rendered_run):
    """``min_white_black_diff`` 15 (the default) against AprilTag's 5 on the loop's noisy
    frames: the same tags with the same corners (it skips the flat tiles of the floor only)."""
    from pcnmpc.vision.detector import AprilTagDetector, DetectorSettings, _quad_thresh_params

    loop, _, frames = rendered_run
    cam = loop.camera
    assert _quad_thresh_params(cam._detector._det, check=False).min_white_black_diff == 15
    apriltag_default = AprilTagDetector(DetectorSettings(min_white_black_diff=5))
    assert _quad_thresh_params(apriltag_default._det, check=False).min_white_black_diff == 5
    # A fresh detector holds AprilTag 3's defaults where the structure is read.
    assert _quad_thresh_params(apriltag_default._det).max_nmaxima == 10
    n = 0
    for f in frames[::8]:
        ours = {int(r.tag_id): r.corners for r in cam._detector.detect(f["image"])}
        theirs = {int(r.tag_id): r.corners for r in apriltag_default.detect(f["image"])}
        assert ours.keys() == theirs.keys()
        for i in ours:
            np.testing.assert_allclose(ours[i], theirs[i], atol=1e-9)
        n += len(ours)
    assert n > 20


def test_region_settings_are_checked():
    for bad in (
        {"full_frame_every": 0},
        {"roi_margin_px": -1.0},
        {"roi_sigmas": -0.5},
        {"roi_max_fraction": 0.0},
        {"min_white_black_diff": 300},
    ):
        with pytest.raises(ValueError, match="DetectorSettings"):
            vision.DetectorSettings(**bad)
