import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
EXAMPLES = ROOT / "examples"
PLATFORM_FILES = sorted(MODELS.glob("*.yaml"))


def short_file(folder: Path, fname: str = "s.yaml", duration: Any = 0.4, **fields: Any) -> Path:
    """fig2_upper.yaml written into ``folder`` with the given duration and fields (its platform
    made absolute, so that the copy flies from anywhere)."""
    import yaml

    d = yaml.safe_load((EXAMPLES / "fig2_upper.yaml").read_text())
    if (EXAMPLES / d["platform"]).is_file():  # a relative path (else a bundled name)
        d["platform"] = str((EXAMPLES / d["platform"]).resolve())
    d.update(duration=duration, **fields)
    p = folder / fname
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(yaml.safe_dump(d))
    return p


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
