"""pcnmpc: perception-constrained N-MPC and ESKF-SLAM for generic multirotors.

The public API is this package; ``pcnmpc._core`` is the private C++ extension. The subpackages follow
the data path of the loop: :mod:`pcnmpc.sim` (MuJoCo world, markers), :mod:`pcnmpc.vision` (cameras,
detector, pose path), :mod:`pcnmpc.estimation` (ESKF-SLAM), :mod:`pcnmpc.control` (RTI N-MPC, QP),
:mod:`pcnmpc.loop` (closed loop, metrics), :mod:`pcnmpc.experiments` (sweeps), :mod:`pcnmpc.apps`
(runs with figures, demo, command line) and :mod:`pcnmpc.bench`.
"""

from __future__ import annotations

import os as _os

# MuJoCo reads MUJOCO_GL once, at import: headless EGL (Mesa llvmpipe on CPU) unless the user chose.
_os.environ.setdefault("MUJOCO_GL", "egl")

from .apps import run_scenario  # noqa: E402
from .config import PlatformConfig, ScenarioConfig, load_platform, load_scenario  # noqa: E402
from .control import Controller, ControllerStats, WaypointTrajectory  # noqa: E402
from .errors import ConfigError, PcnmpcError  # noqa: E402
from .estimation import Estimator  # noqa: E402
from .loop import ClosedLoop, RunResult  # noqa: E402
from .sim import World  # noqa: E402
from .vision import GeometricCamera, MarkerObservation, RenderedCamera  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ClosedLoop",
    "ConfigError",
    "Controller",
    "ControllerStats",
    "Estimator",
    "GeometricCamera",
    "MarkerObservation",
    "PcnmpcError",
    "PlatformConfig",
    "RenderedCamera",
    "RunResult",
    "ScenarioConfig",
    "WaypointTrajectory",
    "World",
    "__version__",
    "load_platform",
    "load_scenario",
    "run_scenario",
]
