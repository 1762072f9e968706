import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
EXAMPLES = ROOT / "examples"
PLATFORM_FILES = sorted(MODELS.glob("*.yaml"))


@pytest.fixture(scope="session")
def quadrotor():
    from pcnmpc.config import load_platform

    return load_platform(MODELS / "quadrotor.yaml")


@pytest.fixture(scope="session")
def hexarotor():
    from pcnmpc.config import load_platform

    return load_platform(MODELS / "hexarotor_tilted.yaml")
