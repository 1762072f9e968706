"""pcnmpc: perception-constrained N-MPC and ESKF-SLAM for generic multirotors.

The public API is this package; ``pcnmpc._core`` is the private C++ extension.
"""

from __future__ import annotations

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
