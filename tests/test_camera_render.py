"""Rendered camera: textures, intrinsics, decoding, corner order, accuracy, failure cases."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pcnmpc import _core, rotations, vision  # noqa: E402
from pcnmpc.errors import ConfigError  # noqa: E402
from pcnmpc.sim.markers import MarkerSpec, rpy_deg_to_matrix  # noqa: E402

GATE_999 = 22.458  # chi-square 99.9 %, 6 DoF


def make_params(fov_h: float, w: int, h: int, look: str = "down") -> _core.CameraParams:
    p = _core.CameraParams()
    p.fov_h, p.width, p.height, p.pixel_noise = fov_h, w, h, 1.0
    if look == "down":  # formats.md: z_C = -z_B, x_C = -y_B, y_C = -x_B
        p.R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    else:  # forward, pitched 15 deg down: a mount that is not axis-aligned
        fwd = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        p.R_BC = rpy_deg_to_matrix([0.0, 15.0, 0.0]) @ fwd
    p.p_BC = np.array([0.05, 0.01, -0.04])
    return p


QUAD = make_params(math.pi / 2, 480, 480)  # the quadrotor's camera: FoV pi/2, square image
HEX = make_params(2.0, 640, 480, look="forward")  # the hexarotor's camera


class Scene:
    def __init__(
        self, params: _core.CameraParams, markers: list[MarkerSpec], size: float, **kw: object
    ):
        self.params, self.markers, self.size = params, markers, size
        self.model = mujoco.MjModel.from_xml_string(vision.mocap_scene_xml(params, markers, size))
        self.data = mujoco.MjData(self.model)
        self.cam = vision.RenderedCamera(self.model, self.data, params, size, **kw)  # type: ignore[arg-type]
        self.geo = vision.GeometricCamera(params, markers, size, np.random.default_rng(0))

    def place(self, p_WB: np.ndarray, q_WB: np.ndarray) -> None:
        self.data.mocap_pos[0] = p_WB
        self.data.mocap_quat[0] = q_WB
        mujoco.mj_forward(self.model, self.data)

    def observe(self, p_WB: np.ndarray, q_WB: np.ndarray, **kw: object):
        self.place(p_WB, q_WB)
        return self.cam.observe(0.0, p_WB, q_WB, **kw)  # type: ignore[arg-type]

    def truth(self, tag_id: int, p_WB: np.ndarray, q_WB: np.ndarray):
        spec = next(m for m in self.markers if m.id == tag_id)
        return vision.marker_in_body(spec, p_WB, q_WB)


def mahalanobis(obs, p_BM, R_BM) -> float:
    e = vision.pose_error(obs, p_BM, R_BM)
    return float(e @ np.linalg.solve(obs.cov, e))


# ---------------------------------------------------------------------------------------------


def test_intrinsics_equal_mujoco() -> None:
    for params in (QUAD, HEX):
        xml = vision.mocap_scene_xml(params, [], 0.2)
        model = mujoco.MjModel.from_xml_string(xml)
        mine = vision.intrinsics(params)
        theirs = vision.mujoco_intrinsics(model, "onboard", params.width, params.height)
        assert theirs.f == pytest.approx(mine.f, rel=1e-9)
        assert (theirs.cx, theirs.cy) == (mine.cx, mine.cy)
        assert vision.check_mujoco_camera(model, "onboard", params) == mine


def test_mismatched_mujoco_camera_is_refused() -> None:
    xml = vision.mocap_scene_xml(QUAD, [], 0.2)
    wrong_fov = xml.replace(f'fovy="{vision.fovy_deg(QUAD):.12g}"', 'fovy="60"')
    model = mujoco.MjModel.from_xml_string(wrong_fov)
    with pytest.raises(ConfigError, match="fovy"):
        vision.check_mujoco_camera(model, "onboard", QUAD)
    # A camera mounted with R_BC itself (forgetting diag(1, -1, -1)) renders a rotated image.
    q_bad = " ".join(f"{v:.9g}" for v in rotations.matrix_to_quat(np.asarray(QUAD.R_BC)))
    q_good = " ".join(
        f"{v:.9g}"
        for v in rotations.matrix_to_quat(np.asarray(QUAD.R_BC) @ np.diag([1.0, -1.0, -1.0]))
    )
    model = mujoco.MjModel.from_xml_string(xml.replace(q_good, q_bad))
    with pytest.raises(ConfigError, match="orientation"):
        vision.check_mujoco_camera(model, "onboard", QUAD)


IDS = list(range(21)) + [99, 250, 401, 586]


def test_all_ids_decode_in_place_with_corner_order() -> None:
    """25 ids on the ground in an asymmetric layout with random yaws, seen from above."""
    params = make_params(math.pi / 2, 640, 480)
    rng = np.random.default_rng(7)
    size = 0.12
    markers = []
    for k, tag_id in enumerate(IDS):
        r, c = divmod(k, 5)
        pos = (0.55 - 0.27 * r + 0.03 * c, -0.7 + 0.33 * c, 0.0)  # rows along +x, columns along +y
        markers.append(MarkerSpec(tag_id, pos, (0.0, 0.0, float(rng.uniform(-180, 180)))))
    scene = Scene(params, markers, size, detector=vision.DetectorSettings(decimation=1.0))
    p_WB, q_WB = np.array([0.0, 0.0, 1.2]), np.array([1.0, 0.0, 0.0, 0.0])
    obs = scene.observe(p_WB, q_WB)
    assert sorted(o.id for o in obs) == sorted(IDS)
    truth = scene.geo.project(p_WB, q_WB)
    for o in obs:
        # Corner by corner where the camera geometry puts them: catches a wrong order, a mirrored
        # axis or a rotated texture.
        err = np.linalg.norm(o.corners - truth[o.id], axis=1)
        assert err.max() < 0.6, (o.id, err)
    # Independent of our projection code, from formats.md's look-down mount: body +x is image
    # up, body +y is image left.
    centre = {o.id: o.corners.mean(axis=0) for o in obs}
    front, back = IDS[0], IDS[20]  # row 0 at x = +0.55, row 4 at x = -0.53
    left, right = IDS[4], IDS[0]  # column 4 at y = +0.62, column 0 at y = -0.7
    assert centre[front][1] < 240 < centre[back][1]
    assert centre[left][0] < centre[right][0]


def test_marker_on_wall_pose_in_world() -> None:
    """rpy_deg handling and texture mapping on rotated boxes: poses recovered in the world."""
    markers = [
        MarkerSpec(3, (2.0, 0.0, 1.0), (0.0, -90.0, 0.0)),  # on a wall facing -x
        MarkerSpec(42, (2.0, 0.6, 1.2), (0.0, -90.0, 30.0)),
        MarkerSpec(5, (1.8, -0.6, 0.9), (20.0, -70.0, 10.0)),
    ]
    scene = Scene(HEX, markers, 0.25, detector=vision.DetectorSettings(decimation=1.0))
    p_WB, q_WB = vision.look_at(HEX, (2.0, 0.0, 1.0), (0.2, 0.1, 1.1))
    obs = scene.observe(p_WB, q_WB)
    assert sorted(o.id for o in obs) == [3, 5, 42]
    R_WB = rotations.quat_to_matrix(q_WB)
    for o in obs:
        spec = next(m for m in markers if m.id == o.id)
        p_W = p_WB + R_WB @ o.p_B
        R_W = R_WB @ rotations.quat_to_matrix(o.q_B)
        assert np.linalg.norm(p_W - spec.p_WM) < 0.02 * 1.9
        assert rotations.rotation_error_deg(rotations.matrix_to_quat(R_W), spec.q_WM) < 3.0


@pytest.mark.parametrize("name", ["quad", "hex"])
def test_accuracy_distance_and_view_angle(name: str) -> None:
    """0.5..3 m, view angles 0..50 deg: position error < 2 % of distance, orientation < 3 deg."""
    params = QUAD if name == "quad" else HEX
    marker = MarkerSpec(7, (0.3, -0.2, 0.0), (0.0, 0.0, 20.0))
    scene = Scene(params, [marker], 0.35)
    worst_p = worst_r = 0.0
    n = 0
    for dist in (0.5, 1.0, 2.0, 3.0):
        for ang in (0.0, 25.0, 50.0):
            for az in (0.0, 120.0, 240.0):
                a, b = math.radians(ang), math.radians(az)
                d = np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)])
                target = marker.p_WM + 0.06 * dist * np.array([math.cos(b), -math.sin(b), 0.0])
                p_WB, q_WB = vision.look_at(params, target, marker.p_WM + dist * d)
                obs = scene.observe(p_WB, q_WB)
                assert [o.id for o in obs] == [7], (dist, ang, az)
                p_BM, R_BM = scene.truth(7, p_WB, q_WB)
                e = vision.pose_error(obs[0], p_BM, R_BM)
                worst_p = max(worst_p, np.linalg.norm(e[:3]) / dist)
                worst_r = max(worst_r, math.degrees(np.linalg.norm(e[3:])))
                n += 1
    assert n == 36
    assert worst_p < 0.02, worst_p
    assert worst_r < 3.0, worst_r


def test_no_marker_no_detection() -> None:
    scene = Scene(QUAD, [MarkerSpec(1, (5.0, 5.0, 0.0))], 0.2)
    assert scene.observe(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0, 0, 0])) == []
    img = scene.cam.render()
    assert img.shape == (480, 480) and img.dtype == np.uint8 and img.std() < 1.0  # bare floor
    assert scene.cam.observe_image(0.0, np.full((480, 480), 128, np.uint8)) == []
    noise = np.random.default_rng(0).integers(0, 256, (480, 480), dtype=np.uint8)
    assert scene.cam.observe_image(0.0, noise) == []


def test_marker_cut_by_border_never_trusted_wrongly() -> None:
    """Slide a marker out of the image: full views detected, cut views give nothing or a pose
    consistent with its covariance."""
    marker = MarkerSpec(9, (0.0, 0.0, 0.0))
    scene = Scene(QUAD, [marker], 0.3)
    q_WB = np.array([1.0, 0.0, 0.0, 0.0])
    seen = cut_seen = 0
    for y in np.linspace(-0.4, -1.4, 21):  # the marker leaves through the image's left edge
        p_WB = np.array([0.0, y, 1.0])
        obs = scene.observe(p_WB, q_WB)
        p_CM, R_CM = scene.geo.marker_poses_camera(p_WB, q_WB)
        _, c, _ = scene.geo.estimator.model.project_marker(0.3, p_CM[0], R_CM[0])
        inside = bool(np.all(c.reshape(4, 2) >= 0.0) and np.all(c.reshape(4, 2) <= 480.0))
        for o in obs:
            assert mahalanobis(o, *scene.truth(9, p_WB, q_WB)) < GATE_999
            assert np.all(o.corners >= 3.0)
        seen += bool(obs) and inside
        cut_seen += bool(obs) and not inside
    assert seen >= 5
    assert cut_seen == 0


def test_marker_edge_on_never_trusted_wrongly() -> None:
    marker = MarkerSpec(11, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    scene = Scene(HEX, [marker], 0.3, detector=vision.DetectorSettings(decimation=1.0))
    detected_low = 0
    for ang in (60.0, 70.0, 74.0, 78.0, 82.0, 86.0, 89.0, 90.0):
        a = math.radians(ang)
        p_WB, q_WB = vision.look_at(
            HEX, marker.p_WM, 1.0 * np.array([math.sin(a), 0.0, math.cos(a)])
        )
        obs = scene.observe(p_WB, q_WB)
        for o in obs:
            assert mahalanobis(o, *scene.truth(11, p_WB, q_WB)) < GATE_999
        if ang >= 80.0:
            assert obs == [], ang
        elif ang <= 70.0:
            detected_low += len(obs)
    assert detected_low == 2


def test_rendered_and_geometric_agree() -> None:
    markers = [
        MarkerSpec(2, (0.2, 0.1, 0.0), (0, 0, 45)),
        MarkerSpec(8, (-0.3, 0.2, 0.05), (10, 0, 0)),
    ]
    params = make_params(math.pi / 2, 480, 480)
    params.pixel_noise = 0.05
    scene = Scene(params, markers, 0.2)
    geo = vision.GeometricCamera(params, markers, 0.2, np.random.default_rng(1))
    p_WB, q_WB = vision.look_at(params, (0.0, 0.1, 0.0), (0.3, -0.4, 0.9), up_W=(1.0, 0.0, 0.0))
    r = {o.id: o for o in scene.observe(p_WB, q_WB)}
    g = {o.id: o for o in geo.observe(0.0, p_WB, q_WB)}
    assert sorted(r) == sorted(g) == [2, 8]
    for i in r:
        assert np.linalg.norm(r[i].p_B - g[i].p_B) < 0.01
        assert rotations.rotation_error_deg(r[i].q_B, g[i].q_B) < 2.0
        np.testing.assert_allclose(r[i].cov, g[i].cov, rtol=0.2, atol=1e-8)


def test_settings_validation_and_stats() -> None:
    with pytest.raises(ValueError):
        vision.DetectorSettings(decimation=0.5)
    with pytest.raises(ValueError):
        vision.DetectorSettings(max_hamming=3)
    with pytest.raises(ValueError):
        vision.PoseSettings(max_view_angle_deg=0.0)
    scene = Scene(QUAD, [MarkerSpec(0, (0.0, 0.0, 0.0))], 0.2, known_ids=[1])
    assert scene.observe(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0])) == []
    assert scene.cam.stats.rejected["unknown_id"] == 1
    assert scene.cam.stats.frames == 1 and scene.cam.stats.render_ms > 0.0


def test_in_the_generated_world() -> None:
    """The lead's World (vehicle MJCF, ground plane at the markers' height, demo markers): the
    rendered camera sees what the geometry says, with poses consistent with their covariance."""
    from pcnmpc.config import load_scenario
    from pcnmpc.sim.world import World

    sc = load_scenario(Path(__file__).resolve().parents[1] / "examples" / "demo.yaml")
    world = World(sc.platform, sc.markers)
    cam = vision.RenderedCamera(
        world.model, world.data, sc.platform.camera, sc.markers.size, known_ids=sc.markers.ids
    )
    strict = vision.PoseSettings(border_px=12.0, min_side_px=16.0, max_view_angle_deg=60.0)
    geo = vision.GeometricCamera(
        sc.platform.camera, world.marker_specs, sc.markers.size, np.random.default_rng(0), strict
    )
    rng = np.random.default_rng(3)
    seen = 0
    for _ in range(12):
        p = np.array([rng.uniform(-0.3, 3.0), rng.uniform(-0.6, 0.7), rng.uniform(0.5, 2.0)])
        q = rotations.matrix_to_quat(
            rpy_deg_to_matrix(rng.uniform(-15, 15, 3) + [0, 0, rng.uniform(-180, 180)])
        )
        world.data.qpos[0:3], world.data.qpos[3:7] = p, q
        mujoco.mj_forward(world.model, world.data)
        obs = cam.observe(0.0, p, q)
        expected = set(geo.project(p, q))
        assert expected <= {o.id for o in obs}
        for o in obs:
            spec = next(m for m in world.marker_specs if m.id == o.id)
            assert mahalanobis(o, *vision.marker_in_body(spec, p, q)) < GATE_999
        seen += len(expected)
    assert seen >= 6


def test_moving_geoms_outside_the_view_are_left_out_and_the_image_is_the_same() -> None:
    """A free body's box: left out of the scene only when all its corners are outside the view
    frustum (then the image is MuJoCo's with it, bit for bit); in view, at the image's edge or
    just in front of the camera it is drawn."""
    xml = vision.mocap_scene_xml(QUAD, [MarkerSpec(3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))], 0.2)
    xml = xml.replace(
        "</worldbody>",
        '<body name="box" pos="0 0 0.5"><freejoint/>'
        '<geom type="box" size="0.05 0.05 0.05" rgba="0.9 0.1 0.1 1"/></body></worldbody>',
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    p, q = vision.look_at(QUAD, (0.0, 0.0, 0.0), (0.0, 0.0, 1.5))  # camera 1.5 m above the tag
    data.mocap_pos[0], data.mocap_quat[0] = p, q
    cam = vision.RenderedCamera(model, data, QUAD, 0.2, sensor=None, check_mount=False)

    def at(pos):
        data.qpos[:3] = pos  # the box's free joint (the mocap rig has none)
        mujoco.mj_forward(model, data)
        return cam._cull.outside(data)

    def image(cull: bool) -> np.ndarray:
        cam._cull.enabled = cull
        cam._render_gl()
        cam._cull.enabled = True
        return cam._clean.copy()

    assert not at([0.3, 0.0, 0.5])  # in view between camera and floor
    in_view = image(True)
    assert at([0.3, 0.0, 3.0])  # above (behind) the camera
    cam_z = float(data.cam_xpos[cam.camera_id][2])
    assert cam_z == pytest.approx(1.5, abs=1e-6)
    behind = image(True)
    np.testing.assert_array_equal(behind, image(False))
    assert np.abs(in_view.astype(int) - behind).sum() > 1000  # the box was drawn in view
    assert at([5.0, 0.0, 0.5])  # far to the side
    np.testing.assert_array_equal(image(True), image(False))
    # Its centre outside the view at the edge, a corner inside: drawn. The view's half width at
    # the box's depth (1 m) is 1 m (FoV pi/2); the centre 4 cm beyond the edge.
    assert not at([1.04, 0.0, 0.5])
    assert not at([0.0, 0.0, 1.5 - 0.06])  # just in front of the camera, around the axis
    cam.close()


def test_a_uniformly_lit_plane_is_rendered_as_one_quad_with_the_same_image() -> None:
    """The world's ground (100 m, grid 0.1 m) under the headlight alone: rendered as one quad,
    the image is the grid's bit for bit; the model keeps its grid. Under a spotlight, or with a
    specular headlight on a shiny plane, the grid is kept."""
    from pcnmpc.vision import rendered

    xml = vision.mocap_scene_xml(QUAD, [MarkerSpec(3, (0.1, 0.0, 0.0), (0.0, 0.0, 20.0))], 0.2)
    xml = xml.replace('size="20 20 0.1"', 'size="100 100 0.1"')
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    p, q = vision.look_at(QUAD, (0.0, 0.0, 0.0), (0.4, 0.3, 1.2))
    data.mocap_pos[0], data.mocap_quat[0] = p, q
    mujoco.mj_forward(model, data)
    plane = int(np.flatnonzero(model.geom_type == int(mujoco.mjtGeom.mjGEOM_PLANE))[0])
    images = {}
    for coarse in (True, False):
        keep = rendered._coarse_planes
        if not coarse:
            rendered._coarse_planes = lambda m: []  # type: ignore[assignment]
        try:
            cam = vision.RenderedCamera(model, data, QUAD, 0.2, sensor=None, check_mount=False)
        finally:
            rendered._coarse_planes = keep  # type: ignore[assignment]
        assert model.geom_size[plane][2] == pytest.approx(0.1)  # restored for the others
        images[coarse] = cam.render().copy()
        cam.close()
    np.testing.assert_array_equal(images[True], images[False])
    assert images[True].std() > 10.0  # the tag is in view
    assert [g for g, _ in rendered._coarse_planes(model)] == [plane]
    model.geom_size[plane][2] = 0.1
    spot = mujoco.MjModel.from_xml_string(
        xml.replace("<worldbody>", '<worldbody><light pos="0 0 2" dir="0 0 -1" type="spot"/>')
    )
    assert rendered._coarse_planes(spot) == []
    shiny = mujoco.MjModel.from_xml_string(
        xml.replace('specular="0 0 0"', 'specular="0.3 0.3 0.3"')
    )
    assert rendered._coarse_planes(shiny) == []  # the ground has MuJoCo's default specular 0.5
