import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
EXAMPLES = ROOT / "examples"
PLATFORM_FILES = sorted(MODELS.glob("*.yaml"))


def child_env(**extra: str) -> dict[str, str]:
    """The environment for a child ``python -m pcnmpc``: it imports the pcnmpc this process runs
    (the installed wheel under ``make test``, the source tree under ``make devtest``)."""
    import pcnmpc

    env = dict(os.environ, MUJOCO_GL="egl")
    env["PYTHONPATH"] = os.pathsep.join(
        [
            str(Path(pcnmpc.__file__).resolve().parents[1]),
            *(p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p),
        ]
    )
    env.update(extra)
    return env


@pytest.fixture(scope="session")
def quadrotor():
    from pcnmpc.config import load_platform

    return load_platform(MODELS / "quadrotor.yaml")


@pytest.fixture(scope="session")
def hexarotor():
    from pcnmpc.config import load_platform

    return load_platform(MODELS / "hexarotor_tilted.yaml")


def central_diff(f, x, h=1e-6):
    """Central finite-difference Jacobian of f (scalar or vector valued) at x."""
    y0 = np.atleast_1d(f(x))
    J = np.zeros((y0.size, x.size))
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        J[:, i] = (np.atleast_1d(f(x + e)) - np.atleast_1d(f(x - e))) / (2 * h)
    return J
