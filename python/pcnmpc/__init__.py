"""pcnmpc: perception-constrained N-MPC and ESKF-SLAM for generic multirotors.

The public API is this package; ``pcnmpc._core`` is the private C++ extension.
"""

from __future__ import annotations

import os as _os

# MuJoCo reads MUJOCO_GL once, at import: headless EGL (Mesa llvmpipe on CPU) unless the user chose.
_os.environ.setdefault("MUJOCO_GL", "egl")

from .config import PlatformConfig, ScenarioConfig, load_platform, load_scenario
from .controller import Controller, ControllerStats
from .errors import ConfigError, PcnmpcError
from .reference import WaypointTrajectory

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "Controller",
    "ControllerStats",
    "PcnmpcError",
    "PlatformConfig",
    "ScenarioConfig",
    "WaypointTrajectory",
    "__version__",
    "load_platform",
    "load_scenario",
]
