"""The rendered camera's sensor model: noise statistics, blur, ideal images bit for bit, and the
calibration of sigma_c and the detection rate against the tag's size."""

import math

import mujoco
import numpy as np
import pytest

from pcnmpc import vision
from pcnmpc.sim.markers import MarkerSpec
from pcnmpc.vision.calibration import CalibrationGrid, calibrate, interp_table
from pcnmpc.vision.sensor import SensorModel, apply_sensor, blur, blur_extent_px

K = vision.intrinsics(vision.default_camera_params()).matrix


def test_noise_follows_shot_and_read_noise():
    """On a flat grey image the output's variance is (e + read^2) / (electrons per level)^2."""
    s = SensorModel(exposure_ms=0.0)
    for level in (20, 128, 230):
        img = np.full((240, 320), level, dtype=np.uint8)
        out = apply_sensor(s, img, K, np.zeros(3), np.random.default_rng(level)).astype(float)
        epl = s.electrons_per_level
        expected = math.sqrt(level * epl + s.read_noise**2) / epl
        assert abs(out.mean() - level) < 0.05
        # Rounding to integers adds 1/12 of a level squared.
        assert out.std() == pytest.approx(math.sqrt(expected**2 + 1 / 12), rel=0.03)
    # More gain, more noise at the same brightness.
    lo = apply_sensor(
        SensorModel(exposure_ms=0.0, gain=1.0), img, K, np.zeros(3), np.random.default_rng(0)
    )
    hi = apply_sensor(
        SensorModel(exposure_ms=0.0, gain=8.0), img, K, np.zeros(3), np.random.default_rng(0)
    )
    assert hi.astype(float).std() > 1.8 * lo.astype(float).std()


def test_same_seed_same_image_and_ideal_is_the_input():
    img = (np.random.default_rng(1).random((120, 160)) * 255).astype(np.uint8)
    w = np.array([1.0, -2.0, 0.5])
    a = apply_sensor(SensorModel(), img, K, w, np.random.default_rng(3))
    b = apply_sensor(SensorModel(), img, K, w, np.random.default_rng(3))
    c = apply_sensor(SensorModel(), img, K, w, np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(
        apply_sensor(SensorModel(ideal=True), img, K, w, np.random.default_rng(3)), img
    )


def test_blur_spreads_an_edge_by_the_rotation_over_the_exposure():
    """A vertical edge under a rotation about the camera's y axis spreads over f * w * tau px."""
    img = np.zeros((200, 400), dtype=np.uint8)
    img[:, 200:] = 200
    Kc = np.array([[300.0, 0.0, 200.0], [0.0, 300.0, 100.0], [0.0, 0.0, 1.0]])
    s = SensorModel(exposure_ms=10.0, blur_samples=16, read_noise=0.0, full_well=1e9)
    w = np.array([0.0, 4.0, 0.0])
    out = blur(s, img, Kc, w)
    row = out[100]
    ramp = np.flatnonzero((row > 10) & (row < 190))
    width = ramp.max() - ramp.min() + 1
    assert width == pytest.approx(300.0 * 4.0 * 0.010, abs=2.5)  # 12 px
    # The extent is the largest flow over the image: (1 + x^2) times the centre's at the border.
    extent = blur_extent_px(Kc, w, 0.010, 400, 200)
    assert 12.0 * (1 + (200 / 300) ** 2) < extent < 1.1 * 12.0 * (1 + (200 / 300) ** 2)
    # Below a quarter of a pixel nothing is done.
    np.testing.assert_array_equal(blur(s, img, Kc, np.array([0.0, 1e-3, 0.0])), img)


def test_bad_sensor_fields_are_named():
    with pytest.raises(ValueError, match="camera.sensor.gain: must be >= 1"):
        SensorModel(gain=0.5)
    with pytest.raises(ValueError, match="camera.sensor.colour: unknown field"):
        SensorModel.from_mapping({"colour": 1})


def _scene(params, dist=1.2):
    marker = MarkerSpec(7, (0.0, 0.0, 0.0), (0.0, 0.0, 15.0))
    model = mujoco.MjModel.from_xml_string(vision.mocap_scene_xml(params, [marker], 0.2))
    data = mujoco.MjData(model)
    p, q = vision.look_at(params, (0.0, 0.0, 0.0), (0.2, 0.1, dist))
    data.mocap_pos[0], data.mocap_quat[0] = p, q
    mujoco.mj_forward(model, data)
    return model, data


def test_ideal_sensor_reproduces_the_mujoco_image_bit_for_bit():
    import cv2

    params = vision.default_camera_params()
    model, data = _scene(params)
    with vision.RenderedCamera(model, data, params, 0.2, sensor=SensorModel(ideal=True)) as cam:
        img = cam.render().copy()
    r = mujoco.Renderer(model, params.height, params.width)
    opt = mujoco.MjvOption()
    opt.sitegroup[:] = 0
    for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
        r.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
    r.update_scene(data, camera="onboard", scene_option=opt)
    ref = cv2.cvtColor(r.render(), cv2.COLOR_RGB2GRAY)
    r.close()
    np.testing.assert_array_equal(img, ref)


def test_camera_angular_velocity_is_read_in_the_opencv_frame():
    from pcnmpc.config import load_platform
    from pcnmpc.resources import models_dir
    from pcnmpc.sim.world import World

    plat = load_platform(models_dir() / "quadrotor.yaml")
    from pcnmpc.config import load_scenario
    from pcnmpc.resources import examples_dir

    sc = load_scenario(examples_dir() / "fig2_upper.yaml")
    world = World(plat, sc.markers, seed=0)
    w_B = np.array([0.7, -1.1, 0.4])
    world.data.qvel[3:6] = w_B  # a free joint's angular velocity is in the body frame
    mujoco.mj_forward(world.model, world.data)
    cam = vision.RenderedCamera(
        world.model, world.data, plat.camera, sc.markers.size, sensor=SensorModel()
    )
    np.testing.assert_allclose(cam.angular_velocity(), plat.camera.R_BC.T @ w_B, atol=1e-12)
    cam.close()


@pytest.fixture(scope="module")
def calibration():
    from pcnmpc.config import load_platform
    from pcnmpc.resources import models_dir

    plat = load_platform(models_dir() / "quadrotor.yaml")
    grid = CalibrationGrid(distances_m=(0.6, 1.2, 2.4, 3.6), incidences_deg=(0.0, 45.0), views=3)
    return plat, grid, calibrate(plat.camera, SensorModel(), grid=grid, seed=0)


@pytest.mark.slow
def test_calibration_matches_an_independent_sample_and_detection_falls_with_blur(calibration):
    plat, grid, cal = calibration
    table = cal["pixel_noise"]
    assert len(table["side_px"]) >= 3 and all(s > 0 for s in table["sigma_px"])
    # Another seed, the same grid: the measured corner noise agrees with the table within the
    # sampling error of a few dozen views per bin.
    other = calibrate(plat.camera, SensorModel(), grid=grid, seed=11)["pixel_noise"]
    for side, sigma in zip(other["side_px"], other["sigma_px"], strict=True):
        ref = interp_table(side, table["side_px"], table["sigma_px"])
        assert sigma == pytest.approx(ref, rel=0.5, abs=0.05)
    rates = {r["rate_rad_s"]: r for r in cal["by_rate"]}
    assert rates[5.0]["detection_rate"] < rates[0.0]["detection_rate"]
    assert rates[5.0]["corner_rms_px"] > rates[0.0]["corner_rms_px"]
    # Small tags are found less often than large ones.
    assert table["detection_rate"][0] < table["detection_rate"][-1]


@pytest.mark.slow
def test_pose_nees_in_band_with_the_calibrated_sigma(calibration):
    """Rendered views through the sensor model: with sigma_c from the calibrated table the pose
    covariance is consistent (NEES near or below its 6 degrees of freedom, the 99 % gate rarely
    crossed); with the platform's 1 px it is far too cautious."""
    import dataclasses

    from pcnmpc.config import PixelNoiseTable

    plat, _, cal = calibration
    t = cal["pixel_noise"]
    table = PixelNoiseTable(tuple(t["side_px"]), tuple(t["sigma_px"]), tuple(t["detection_rate"]))
    marker = MarkerSpec(7, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    model = mujoco.MjModel.from_xml_string(
        vision.mocap_scene_xml(plat.camera, [marker], 0.2, floor=False)
    )
    data = mujoco.MjData(model)
    results = {}
    for name, cam_cfg in (
        ("table", dataclasses.replace(plat.camera, pixel_noise_table=table)),
        ("scalar", plat.camera),
    ):
        rng = np.random.default_rng(5)
        nees = []
        with vision.RenderedCamera(
            model, data, cam_cfg, 0.2, sensor=plat.camera.sensor, check_mount=False
        ) as cam:
            for _ in range(80):
                d, inc, az = (
                    rng.uniform(0.6, 3.0),
                    math.radians(rng.uniform(0, 55)),
                    rng.uniform(0, 6.3),
                )
                eye = d * np.array(
                    [math.sin(inc) * math.cos(az), math.sin(inc) * math.sin(az), math.cos(inc)]
                )
                p, q = vision.look_at(plat.camera, (0.0, 0.0, 0.0), eye)
                data.mocap_pos[0], data.mocap_quat[0] = p, q
                mujoco.mj_forward(model, data)
                obs = cam.observe_image(0.0, cam.render(omega_C=0.5 * rng.normal(size=3)))
                if obs:
                    e = vision.pose_error(obs[0], *vision.marker_in_body(marker, p, q))
                    # The mirror IPPE pose (a wrong mode, not a noise sample) is the pose
                    # hypotheses' business (tests/test_pose_hypotheses.py), not the covariance's.
                    if np.degrees(np.linalg.norm(e[3:])) < 15.0:
                        nees.append(float(e @ np.linalg.solve(obs[0].cov, e)))
        results[name] = np.array(nees)
    n = results["table"]
    assert len(n) > 50
    assert 0.8 < np.median(n) < 8.0 and n.mean() < 10.0 and (n > 16.81).mean() <= 0.05
    # The platform's 1 px: the covariance is far too cautious.
    assert np.median(results["scalar"]) < 0.2 * np.median(n)


def _reference_blur(s, img, Kc, w):
    """The warp-mean of the module text, every sub-frame over the whole image."""
    import cv2

    from pcnmpc.rotations import rotvec_to_matrix

    n, tau = s.blur_samples, 1e-3 * s.exposure_ms
    h, wd = img.shape
    acc = np.zeros((h, wd), np.float32)
    for t in (np.arange(n) + 0.5) / n - 0.5:
        H = Kc @ rotvec_to_matrix(w * (t * tau)).T @ np.linalg.inv(Kc)
        sub = cv2.warpPerspective(
            img, H, (wd, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        cv2.accumulate(sub, acc)
    return acc * np.float32(1.0 / n)


def _tag_image(rng, h=240, w=320, level=160):
    """A flat floor with a few tags (and a tag cut by the border), as the loop renders them."""
    from pcnmpc.sim import tags

    img = np.full((h, w), level, dtype=np.uint8)
    for k, (x, y) in enumerate([(20, 30), (150, 100), (290, 200), (-10, 150)]):
        side = int(rng.integers(20, 60))
        t = tags.tag_image(k, pixels_per_cell=1)
        t = np.kron(t, np.ones((side // 10 + 1,) * 2, np.uint8))
        ys, xs = slice(max(y, 0), min(y + t.shape[0], h)), slice(max(x, 0), min(x + t.shape[1], w))
        img[ys, xs] = t[ys.start - y : ys.stop - y, xs.start - x : xs.stop - x]
    return img


def test_blur_equals_the_warp_mean_of_every_sub_frame_bit_for_bit():
    """The blur warps only where the image is not constant within the blur's reach; its result is
    the warp-mean of whole sub-frames exactly, on tag scenes and on a random texture."""
    rng = np.random.default_rng(2)
    s = SensorModel(exposure_ms=8.0, blur_samples=5)
    Kc = np.array([[160.0, 0.0, 160.0], [0.0, 160.0, 120.0], [0.0, 0.0, 1.0]])
    n_blurred = 0
    for k in range(12):
        img = _tag_image(rng) if k < 10 else (rng.random((240, 320)) * 255).astype(np.uint8)
        w = rng.normal(0.0, 2.0, 3) * (0.2 if k == 3 else 1.0)
        if blur_extent_px(Kc, w, 8e-3, 320, 240) < 0.25:
            continue
        n_blurred += 1
        np.testing.assert_array_equal(blur(s, img, Kc, w), _reference_blur(s, img, Kc, w))
    assert n_blurred >= 10


def test_sensor_in_rectangles_is_the_whole_images_blur_there_with_its_own_noise():
    from pcnmpc.vision.sensor import _blur_warps, apply_sensor_rects

    rng = np.random.default_rng(4)
    img = _tag_image(rng)
    Kc = np.array([[160.0, 0.0, 160.0], [0.0, 160.0, 120.0], [0.0, 0.0, 1.0]])
    w = np.array([1.5, -2.0, 0.7])
    rects = [(12, 18, 84, 96), (144, 96, 216, 168), (282, 192, 320, 240)]
    s = SensorModel()
    full = blur(s, img, Kc, w)
    for x0, y0, x1, y1 in rects:  # the blur of a rectangle is the whole image's there, exactly
        np.testing.assert_array_equal(
            _blur_warps(s, img, Kc, w, (x0, y0, x1, y1)), full[y0:y1, x0:x1]
        )
    noiseless = SensorModel(read_noise=0.0, full_well=1e12)  # noise far below a grey level
    whole = apply_sensor(noiseless, img, Kc, w, np.random.default_rng(0))
    out = np.zeros_like(img)
    apply_sensor_rects(noiseless, img, Kc, w, np.random.default_rng(0), rects, out)
    mask = np.zeros(img.shape, bool)
    for x0, y0, x1, y1 in rects:
        mask[y0:y1, x0:x1] = True
    # Equal but where the mean of the sub-frames is a tie of the rounding (k + 1/2).
    assert np.abs(out[mask].astype(int) - whole[mask]).max() <= 1
    assert np.mean(out[mask] != whole[mask]) < 0.05
    assert not out[~mask].any()  # the rest is left alone
    # With noise: the same statistics inside as the whole image's, reproducible per seed.
    a, b = np.zeros_like(img), np.zeros_like(img)
    apply_sensor_rects(SensorModel(), img, Kc, w, np.random.default_rng(1), rects, a)
    apply_sensor_rects(SensorModel(), img, Kc, w, np.random.default_rng(1), rects, b)
    np.testing.assert_array_equal(a, b)
    x0, y0, x1, y1 = rects[0]
    flat = img[y0:y1, x0:x1] == 160  # floor pixels of the first rectangle
    sd = (a[y0:y1, x0:x1][flat].astype(float) - whole[y0:y1, x0:x1][flat]).std()
    epl = SensorModel().electrons_per_level
    expected = math.sqrt((160 * epl + 4.0**2) / epl**2 + 1 / 12)
    assert sd == pytest.approx(expected, rel=0.1)
