"""Model folders (MuJoCo Menagerie layout): README, up-to-date scene.xml, hover keyframe, no warnings."""

import mujoco
import numpy as np
import pytest

from pcnmpc.config import load_platform
from pcnmpc.sim.mjcf import build_mjcf

from conftest import MODELS, PLATFORM_FILES


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_model_folder_is_complete_and_up_to_date(path):
    folder = MODELS / path.stem
    assert (folder / "README.md").is_file()
    scene = folder / "scene.xml"
    assert scene.read_text() == build_mjcf(load_platform(path)), (
        f"regenerate with: pcnmpc mjcf {path.relative_to(MODELS.parent)} -o {scene.relative_to(MODELS.parent)}"
    )


@pytest.mark.parametrize("path", PLATFORM_FILES, ids=lambda p: p.stem)
def test_scene_hover_keyframe_holds_and_steps_without_warnings(path):
    model = mujoco.MjModel.from_xml_path(str(MODELS / path.stem / "scene.xml"))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("hover").id)
    p0 = data.qpos[:3].copy()
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert all(data.warning[i].number == 0 for i in range(len(data.warning)))
    assert np.linalg.norm(data.qpos[:3] - p0) < 1e-6
    rng = np.random.default_rng(0)
    lo, hi = model.actuator_ctrlrange.T
    for _ in range(1000):
        data.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(model, data)
    assert all(data.warning[i].number == 0 for i in range(len(data.warning)))
