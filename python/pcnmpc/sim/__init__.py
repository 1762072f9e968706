"""The simulated world: the MuJoCo model generated from a platform file (MJCF), the markers and their
tag36h11 textures, and :class:`World` (physics, motors, IMU, ground truth)."""

from __future__ import annotations

from .markers import MarkerSpec
from .mjcf import build_mjcf
from .world import ImuSample, World, WorldWarning

__all__ = ["ImuSample", "MarkerSpec", "World", "WorldWarning", "build_mjcf"]
