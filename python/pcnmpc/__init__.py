"""pcnmpc: perception-constrained N-MPC and ESKF-SLAM for generic multirotors.

The public API is this package; ``pcnmpc._core`` is the private C++ extension.
"""

from __future__ import annotations

from .config import PlatformConfig, ScenarioConfig, load_platform, load_scenario
from .errors import ConfigError, PcnmpcError

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "PcnmpcError",
    "PlatformConfig",
    "ScenarioConfig",
    "__version__",
    "load_platform",
    "load_scenario",
]
