"""The rendered camera's C++ per-frame pieces (detection with its gates and refinement, the sensor
model's arithmetic, the regions of interest) against the NumPy and Python code they replace: the
same images, rectangles and detections bit for bit, piece by piece and over a closed loop."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pcnmpc import _core, rotations, vision  # noqa: E402
from pcnmpc.config import load_scenario  # noqa: E402
from pcnmpc.loop.closed_loop import ClosedLoop  # noqa: E402
from pcnmpc.vision import rendered, roi, sensor  # noqa: E402
from pcnmpc.vision.sensor import SensorModel  # noqa: E402

from conftest import EXAMPLES  # noqa: E402

CAM = vision.default_camera_params()
K = vision.intrinsics(CAM).matrix
P_BC, R_BC = np.asarray(CAM.p_BC), np.asarray(CAM.R_BC)


# --- The former implementations (sensor.py, roi.py, rendered.py before the C++ pieces) ---------


def _homographies_ref(model, K, omega_C):
    n = int(model.blur_samples)
    tau = 1e-3 * model.exposure_ms
    K = np.asarray(K, dtype=float)
    Kinv = np.linalg.inv(K)
    w_C = np.asarray(omega_C, dtype=float)
    return [
        K @ rotations.rotvec_to_matrix(w_C * (s * tau)).T @ Kinv
        for s in (np.arange(n) + 0.5) / n - 0.5
    ]


def _warp_mean_ref(img, Hs, rect):
    return sensor._warp_mean(img, Hs, rect)


def _blur_ref(model, img, K, omega_C):
    import cv2

    if sensor._skip_blur(model, K, omega_C, img.shape):
        return img.astype(np.float32)
    h, w = img.shape
    out = img.astype(np.float32)
    tau = 1e-3 * model.exposure_ms
    Hs = _homographies_ref(model, K, omega_C)
    reach = int(math.ceil(0.5 * sensor.blur_extent_px(K, omega_C, tau, w, h))) + 2
    kernel = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    varies = cv2.dilate(img, kernel) != cv2.erode(img, kernel)
    for bx0, by0, bx1, by1 in sensor._boxes(varies):
        out[by0:by1, bx0:bx1] = _warp_mean_ref(img, Hs, (bx0, by0, bx1, by1))
    return out


def _apply_sensor_ref(model, image, K, omega_C, rng, out=None):
    import cv2

    if model.ideal:
        res = np.array(image, dtype=np.uint8, copy=True)
    else:
        img = _blur_ref(model, np.asarray(image, dtype=np.uint8), K, omega_C)
        cv2.setRNGSeed(int(rng.integers(2**31)))
        res = sensor._noisy_numpy(model, img)
    if out is not None:
        out[...] = res
    return res


def _apply_sensor_rects_ref(model, image, K, omega_C, rng, rects, out):
    import cv2

    img = np.asarray(image, dtype=np.uint8)
    if model.ideal:
        for x0, y0, x1, y1 in rects:
            out[y0:y1, x0:x1] = img[y0:y1, x0:x1]
        return
    cv2.setRNGSeed(int(rng.integers(2**31)))
    skip = sensor._skip_blur(model, K, omega_C, img.shape)
    Hs = None if skip else _homographies_ref(model, K, omega_C)
    for x0, y0, x1, y1 in rects:
        sub = (
            img[y0:y1, x0:x1].astype(np.float32)
            if Hs is None
            else _warp_mean_ref(img, Hs, (x0, y0, x1, y1))
        )
        sensor._noisy_numpy(model, sub, out[y0:y1, x0:x1])


def _detect_ref(cam, image, rects=None):
    """RenderedCamera.detect through pupil-apriltags' Python binding, gates in Python."""
    return cam._detect_python(np.ascontiguousarray(image, dtype=np.uint8), rects)


# --- Pieces --------------------------------------------------------------------------------------


def _scene(rng: np.random.Generator, h: int = 240, w: int = 320) -> np.ndarray:
    """A flat floor with a few textured squares (some cut by the border)."""
    img = np.full((h, w), int(rng.integers(0, 256)), dtype=np.uint8)
    for _ in range(4):
        x, y, s = int(rng.integers(-20, w - 5)), int(rng.integers(-20, h - 5)), 70
        ys, xs = slice(max(y, 0), min(y + s, h)), slice(max(x, 0), min(x + s, w))
        shape = (ys.stop - ys.start, xs.stop - xs.start)
        img[ys, xs] = rng.integers(0, 256) * (rng.random(shape) < 0.5) + rng.integers(0, 80)
    return img


@pytest.mark.parametrize(
    "model",
    [
        SensorModel(),
        SensorModel(gain=8.0, read_noise=12.0),
        SensorModel(full_well=300.0, gain=1.0, read_noise=0.0),
        SensorModel(exposure_ms=9.0, blur_samples=3),
        SensorModel(exposure_ms=6.0, blur_samples=7, gain=1.5),
        SensorModel(blur_samples=1),
    ],
)
def test_the_sensor_model_is_the_numpy_one_bit_for_bit(model) -> None:
    rng = np.random.default_rng(5)
    Kc = np.array([[160.0, 0.0, 160.0], [0.0, 160.0, 120.0], [0.0, 0.0, 1.0]])
    for k in range(6):
        img = _scene(rng) if k else np.repeat(np.arange(256, dtype=np.uint8), 300)[:76800]
        img = img.reshape(240, 320)
        w = rng.normal(0.0, 2.0, 3) * (0.0 if k == 1 else 1.0)
        seed = int(rng.integers(1000))
        np.testing.assert_array_equal(
            sensor.apply_sensor(model, img, Kc, w, np.random.default_rng(seed)),
            _apply_sensor_ref(model, img, Kc, w, np.random.default_rng(seed)),
        )
        into = np.full_like(img, 7)
        sensor.apply_sensor(model, img, Kc, w, np.random.default_rng(seed), out=into)
        np.testing.assert_array_equal(
            into, _apply_sensor_ref(model, img, Kc, w, np.random.default_rng(seed))
        )
        rects = [(0, 0, 40, 30), (60, 42, 204, 210), (282, 192, 320, 240), (300, 0, 320, 6)]
        a, b = np.full_like(img, 3), np.full_like(img, 3)
        sensor.apply_sensor_rects(model, img, Kc, w, np.random.default_rng(seed), rects, a)
        _apply_sensor_rects_ref(model, img, Kc, w, np.random.default_rng(seed), rects, b)
        np.testing.assert_array_equal(a, b)


def test_the_noise_arithmetic_is_numpys_on_every_grey_level_and_extreme_noise() -> None:
    import cv2

    for model in (SensorModel(), SensorModel(gain=16.0, read_noise=40.0), SensorModel(gain=1.0)):
        mean = np.linspace(-3.0, 260.0, 64 * 257, dtype=np.float32).reshape(64, 257)
        mean[0, :256] = np.arange(256)
        mean[1, :8] = [0.5, 254.5, 255.0, 255.49, -0.0, 1e-30, 1e-42, 127.5]
        cv2.setRNGSeed(11)
        a = sensor._noisy(model, mean.copy())
        cv2.setRNGSeed(11)
        b = sensor._noisy_numpy(model, mean.copy())
        np.testing.assert_array_equal(a, b)
    planes = np.random.default_rng(1).integers(0, 256, (5, 33, 47), dtype=np.uint8)
    ref = np.zeros((33, 47), np.float32)
    for p in planes:
        cv2.accumulate(p, ref)
    ref *= np.float32(1.0 / 5)
    out = np.empty_like(ref)
    _core.planes_mean(planes, out)
    np.testing.assert_array_equal(out, ref)


def _random_prediction(rng: np.random.Generator):
    p_C = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-0.2, 2.5)])
    R_CM = rotations.rotvec_to_matrix(np.array([np.pi, 0.0, 0.0]) + rng.normal(0.0, 0.6, 3))
    p_B = R_BC @ p_C + P_BC
    q_B = rotations.matrix_to_quat(R_BC @ R_CM) * rng.uniform(0.5, 2.0)  # not normalised
    A = rng.normal(size=(6, 6)) * np.array([0.01] * 3 + [0.02] * 3)
    return (p_B, q_B, A @ A.T) if rng.random() < 0.8 else (p_B, q_B)


def test_the_regions_are_the_numpy_ones() -> None:
    rng = np.random.default_rng(8)
    n_rects = 0
    for _ in range(400):
        pred = {int(i): _random_prediction(rng) for i in rng.choice(40, rng.integers(1, 6), False)}
        kw = dict(
            margin_px=float(rng.uniform(0, 12)),
            sigmas=float(rng.uniform(0, 4)),
            blur_px=float(rng.uniform(0, 8)),
            align=int(rng.choice([1, 4, 6, 8])),
        )
        got = roi.predicted_rects(pred, K, P_BC, R_BC, 0.2, 480, 480, **kw)
        ref = roi.predicted_rects_numpy(pred, K, P_BC, R_BC, 0.2, 480, 480, **kw)
        assert got == ref
        n_rects += len(got[0])
        ids, c_ref, s_ref = roi.predicted_corners(pred, K, P_BC, R_BC, 0.2)
        c, s = _core.predicted_tag_corners(
            [pred[i] for i in ids], K[0, 0], K[0, 2], K[1, 2], P_BC, R_BC, 0.2, 0.02
        )
        np.testing.assert_allclose(c, c_ref.reshape(-1, 8), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(s, s_ref, rtol=1e-9, atol=1e-12)
        for k in range(len(ids)):
            pad = float(rng.uniform(0, 20))
            args = (c_ref[k], pad, kw["align"], 480, 480)
            assert roi.corner_rect(*args) == roi.corner_rect_numpy(*args)
    assert n_rects > 300
    for _ in range(300):
        rects = [
            tuple(int(v) for v in (x, y, x + rng.integers(1, 90), y + rng.integers(1, 90)))
            for x, y in rng.integers(0, 470, (int(rng.integers(0, 8)), 2))
        ]
        align = int(rng.choice([1, 6]))
        assert roi.merge_rects(rects, align, 480, 480) == roi.merge_rects_python(
            rects, align, 480, 480
        )


def test_the_frustum_cull_is_the_numpy_one() -> None:
    import mujoco

    from pcnmpc.sim.markers import MarkerSpec

    xml = vision.mocap_scene_xml(CAM, [MarkerSpec(3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))], 0.2)
    xml = xml.replace(
        "</worldbody>",
        '<body name="box" pos="0 0 0.5"><freejoint/>'
        '<geom type="box" size="0.05 0.08 0.03"/><geom type="capsule" size="0.03 0.1" '
        'pos="0.1 0 0"/></body></worldbody>',
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    p, q = vision.look_at(CAM, (0.0, 0.0, 0.0), (0.0, 0.0, 1.5))
    data.mocap_pos[0], data.mocap_quat[0] = p, q
    cam = vision.RenderedCamera(model, data, CAM, 0.2, sensor=None, check_mount=False)
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(3000):
        data.qpos[:3] = rng.uniform([-3.0, -3.0, -0.5], [3.0, 3.0, 3.0])
        quat = rng.normal(size=4)
        data.qpos[3:7] = quat / np.linalg.norm(quat)
        mujoco.mj_forward(model, data)
        got = cam._cull.outside(data)
        assert got == cam._cull.outside_numpy(data)
        seen.add(got)
    assert seen == {True, False}
    cam.close()


def test_the_grey_conversion_is_opencvs_on_every_colour() -> None:
    import cv2

    v = np.arange(2**24, dtype=np.uint32)
    rgba = np.stack([v >> 16, (v >> 8) & 255, v & 255, v % 7], -1).astype(np.uint8)
    rgba = rgba.reshape(4096, 4096, 4)
    ref = cv2.cvtColor(np.ascontiguousarray(rgba[..., :3]), cv2.COLOR_RGB2GRAY)
    out = np.empty((4096, 4096), np.uint8)
    _core.rgba_to_gray_flipped(rgba, out)
    np.testing.assert_array_equal(out[::-1], ref)
    np.testing.assert_array_equal(cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY), ref)
    small = np.ascontiguousarray(rgba[:37, :53])  # a view of a larger image as the output
    big = np.full((40, 60), 5, np.uint8)
    _core.rgba_to_gray_flipped(small, big[2:39, 4:57])
    np.testing.assert_array_equal(big[2:39, 4:57], ref[:37, :53][::-1])
    assert (big[:2] == 5).all() and (big[:, :4] == 5).all() and (big[39:] == 5).all()


def test_the_rgba_readback_is_mujocos_rgb_one() -> None:
    import mujoco

    from pcnmpc.sim.markers import MarkerSpec

    markers = [MarkerSpec(i, (0.3 * i - 0.4, 0.1 * i, 0.0), (0.0, 0.0, 30.0 * i)) for i in range(4)]
    xml = vision.mocap_scene_xml(CAM, markers, 0.2)
    xml = xml.replace(
        "</worldbody>",
        '<geom type="box" size="0.05 0.08 0.03" pos="0.2 -0.3 0.1" rgba="0.8 0.3 0.1 1"/>'
        "</worldbody>",
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    cam = vision.RenderedCamera(model, data, CAM, 0.2, sensor=None, check_mount=False)
    assert cam._read_rgba is not None
    rng = np.random.default_rng(4)
    for k in range(6):
        p, q = vision.look_at(CAM, (0.0, 0.0, 0.0), (rng.uniform(-0.5, 0.5), 0.2, 0.8 + 0.2 * k))
        data.mocap_pos[0], data.mocap_quat[0] = p, q
        mujoco.mj_forward(model, data)
        W, H = cam.width, cam.height
        c = (W // 2 - 90, H // 2 - 77, W // 2 + 67, H // 2 + 101)
        for window in [None, (13, 7, 170, 201), c, (W - 179, H - 25, W, H), (1, 1, 2, 3)]:
            got = np.full((H, W), 9, np.uint8)
            ref = np.full((H, W), 9, np.uint8)
            reader = cam._read_rgba
            for out, fn in ((got, reader), (ref, None)):
                cam._read_rgba = fn
                cam._clean[...] = 9
                cam._render_gl(None if window is None else [window])
                out[...] = cam._clean
            cam._read_rgba = reader
            np.testing.assert_array_equal(got, ref)
            assert len(np.unique(got)) > 2 or window is not None
    cam.close()


# --- A closed loop -------------------------------------------------------------------------------


def _run(duration: float, reference: bool, mp: pytest.MonkeyPatch | None = None):
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=duration, camera_mode="rendered"
    )
    loop = ClosedLoop(sc)
    cam = loop.camera
    frames = []
    if reference:
        assert mp is not None
        mp.setattr(rendered, "apply_sensor", _apply_sensor_ref)
        mp.setattr(rendered, "apply_sensor_rects", _apply_sensor_rects_ref)
        mp.setattr(rendered, "predicted_rects", roi.predicted_rects_numpy)
        mp.setattr(rendered, "corner_rect", roi.corner_rect_numpy)
        mp.setattr(rendered, "merge_rects", roi.merge_rects_python)
        cam.detect = lambda image, rects=None: _detect_ref(cam, image, rects)
    else:
        assert cam._tags is not None  # the C++ detection runs
        inner = cam.detect

        def detect(image, rects=None):  # the same frame through pupil-apriltags' binding
            out = inner(image, rects)
            stats = cam.stats.rejected
            before = dict(stats)
            ref = _detect_ref(cam, image, rects)
            stats.clear()
            stats.update(before)
            frames.append((out, ref))
            return out

        cam.detect = detect
    images = []
    loop.on_camera = lambda lp, t, obs: images.append(
        (lp.camera.last_rects, lp.camera.last_image.copy())
    )
    res = loop.run()
    return res, images, frames, cam.stats


def test_a_rendered_loop_is_the_python_paths_bit_for_bit() -> None:
    fast, images, frames, stats = _run(1.5, reference=False)
    mp = pytest.MonkeyPatch()
    try:
        slow, ref_images, _, ref_stats = _run(1.5, reference=True, mp=mp)
    finally:
        mp.undo()
    assert fast.summary["detections"] == slow.summary["detections"] > 0
    assert stats.rejected == ref_stats.rejected and stats.full_frames == ref_stats.full_frames
    assert len(images) == len(ref_images) > 80
    for (r, a), (r_ref, b) in zip(images, ref_images, strict=True):
        assert r == r_ref
        np.testing.assert_array_equal(a, b)
    for key in fast.log:
        if key.endswith("_us"):  # timings
            continue
        np.testing.assert_array_equal(
            np.asarray(fast.log[key]), np.asarray(slow.log[key]), err_msg=key
        )
    n = 0
    for out, ref in frames:  # each frame's detections, also through pupil-apriltags' binding
        assert [d.id for d in out] == [d.id for d in ref]
        for d, e in zip(out, ref, strict=True):
            np.testing.assert_array_equal(d.corners, e.corners)
            assert (d.hamming, d.decision_margin) == (e.hamming, e.decision_margin)
            n += 1
    assert n > 100
