"""Marker scenes: MarkerSpec frames, MJCF fragments, textures written into the compiled model."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from pcnmpc import rotations
from pcnmpc.sim import markers, tags
from pcnmpc.sim.markers import MarkerSpec  # noqa: E402


def test_marker_frames_follow_formats_md() -> None:
    ground = MarkerSpec(0, (1.0, 2.0, 0.0))
    np.testing.assert_allclose(ground.R_WM, np.eye(3))
    wall = MarkerSpec(1, (3.0, 0.0, 1.0), (0.0, -90.0, 0.0))  # "on a wall facing -x"
    np.testing.assert_allclose(wall.R_WM[:, 2], [-1.0, 0.0, 0.0], atol=1e-12)
    rpy = (10.0, -20.0, 135.0)
    spec = MarkerSpec(2, (0.0, 0.0, 0.0), rpy)
    ref = Rotation.from_euler("ZYX", rpy[::-1], degrees=True).as_matrix()  # Rz Ry Rx
    np.testing.assert_allclose(spec.R_WM, ref, atol=1e-12)
    q = spec.q_WM
    assert q[0] >= 0.0
    np.testing.assert_allclose(
        Rotation.from_quat(q, scalar_first=True).as_matrix(), ref, atol=1e-12
    )
    c = spec.corners_world(0.2)
    np.testing.assert_allclose(c, tags.corners_marker_frame(0.2) @ ref.T)


def test_matrix_to_quat_all_branches() -> None:
    rng = np.random.default_rng(0)
    mats = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    mats += list(Rotation.random(20, random_state=rng).as_matrix())
    for R in mats:
        q = rotations.matrix_to_quat(R)
        np.testing.assert_allclose(
            Rotation.from_quat(q, scalar_first=True).as_matrix(), R, atol=1e-12
        )


def test_spec_validation() -> None:
    with pytest.raises(ValueError):
        MarkerSpec(587, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        MarkerSpec(1, (0.0, float("nan"), 0.0))
    with pytest.raises(ValueError):
        MarkerSpec(1, (0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="duplicate"):
        markers.mjcf_fragments([MarkerSpec(1, (0, 0, 0)), MarkerSpec(1, (1, 0, 0))], 0.2)
    with pytest.raises(ValueError):
        markers.mjcf_fragments([MarkerSpec(1, (0, 0, 0))], 0.0)


def compile_scene(specs: list[MarkerSpec], size: float, **kw: object) -> mujoco.MjModel:
    asset, body = markers.mjcf_fragments(specs, size, **kw)  # type: ignore[arg-type]
    xml = f"<mujoco><asset>{asset}</asset><worldbody>{body}</worldbody></mujoco>"
    return mujoco.MjModel.from_xml_string(xml)


def test_fragments_compile_with_face_at_marker_origin() -> None:
    specs = [MarkerSpec(3, (0.5, -0.2, 0.0)), MarkerSpec(250, (2.0, 1.0, 1.5), (0.0, -90.0, 30.0))]
    model = compile_scene(specs, 0.16, thickness=0.004, lift=0.0)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for spec in specs:
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"marker_{spec.id}")
        assert g >= 0
        np.testing.assert_allclose(model.geom_size[g], [0.1, 0.1, 0.002])  # full tag 0.2 m
        R = data.geom_xmat[g].reshape(3, 3)
        np.testing.assert_allclose(R, spec.R_WM, atol=1e-9)
        face = data.geom_xpos[g] + 0.002 * R[:, 2]
        np.testing.assert_allclose(face, spec.p_WM, atol=1e-12)
        assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0
        t = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, f"tag_{spec.id}")
        mat = model.geom_matid[g]
        assert model.mat_texid[mat].max() == t
    lifted = compile_scene(specs[:1], 0.16, thickness=0.004, lift=0.001)
    g = mujoco.mj_name2id(lifted, mujoco.mjtObj.mjOBJ_GEOM, "marker_3")
    np.testing.assert_allclose(lifted.geom_pos[g], [0.5, -0.2, 0.001 - 0.002])


def test_apply_textures_writes_tag_pixels() -> None:
    specs = [MarkerSpec(7, (0.0, 0.0, 0.0)), MarkerSpec(586, (1.0, 0.0, 0.0))]
    model = compile_scene(specs, 0.2, pixels_per_cell=4)
    assert sorted(markers.apply_textures(model)) == [7, 586]
    for spec in specs:
        t = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, f"tag_{spec.id}")
        w, h, c = model.tex_width[t], model.tex_height[t], model.tex_nchannel[t]
        assert (w, h) == (40, 40)
        texels = model.tex_data[model.tex_adr[t] : model.tex_adr[t] + w * h * c].reshape(h, w, c)
        for ch in range(3):
            np.testing.assert_array_equal(texels[:, :, ch], tags.tag_image(spec.id, 4))
    assert sorted(markers.apply_textures(model)) == [7, 586]  # idempotent


def test_apply_textures_rejects_bad_texture() -> None:
    xml = (
        '<mujoco><asset><texture name="tag_5" type="2d" builtin="flat" width="15" height="15" '
        'rgb1="1 1 1"/></asset></mujoco>'
    )
    with pytest.raises(ValueError, match="multiple of 10"):
        markers.apply_textures(mujoco.MjModel.from_xml_string(xml))


def test_visual_xml() -> None:
    xml = markers.visual_xml(640, 480)
    model = mujoco.MjModel.from_xml_string(f"<mujoco>{xml}</mujoco>")
    assert model.vis.quality.shadowsize == 0 and model.vis.quality.offsamples == 0
    assert (model.vis.global_.offwidth, model.vis.global_.offheight) == (640, 480)
