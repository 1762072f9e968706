"""Platform, scenario and sweep files (formats.md): typed models, loading and validation.

Every loader accepts a path, the bare name of a bundled file (``quadrotor``, ``fig2_upper``) or an
already-parsed mapping, rejects unknown fields, wrong types, missing required fields and physically
meaningless values, and raises one :class:`~pcnmpc.errors.ConfigError` whose message names the file
and the field (``quadrotor.yaml: propellers[3].direction: zero vector``). YAML is read with the safe
loader only. The files' JSON Schemas: :func:`json_schema` (``pcnmpc schema platform``).

- ``platform``: :class:`PlatformSpec` (the file) -> :class:`PlatformConfig` (:func:`load_platform`)
- ``scenario``: :class:`ScenarioSpec` -> :class:`ScenarioConfig` (:func:`load_scenario`)
- ``sweep``: :class:`SweepSpec` (loaded by :func:`pcnmpc.experiments.load_sweep`)
"""

from .files import load_yaml, resolve_file
from .platform import (
    CameraConfig,
    ImuConfig,
    PixelNoiseTable,
    PlatformConfig,
    PlatformSpec,
    Propeller,
    SensorModel,
    ThrustLimits,
    load_platform,
)
from .scenario import (
    ControllerConfig,
    ControllerSpec,
    ControllerWeights,
    EstimatorSettingsConfig,
    FaultsConfig,
    MarkerItem,
    MarkersConfig,
    ScenarioConfig,
    ScenarioSpec,
    Waypoint,
    controller_config,
    load_scenario,
    make_settings,
)
from .schema import SCHEMAS, json_schema
from .sweep import ScenesSpec, SweepSpec

__all__ = [
    "SCHEMAS",
    "CameraConfig",
    "ControllerConfig",
    "ControllerSpec",
    "ControllerWeights",
    "EstimatorSettingsConfig",
    "FaultsConfig",
    "ImuConfig",
    "MarkerItem",
    "MarkersConfig",
    "PixelNoiseTable",
    "PlatformConfig",
    "PlatformSpec",
    "Propeller",
    "ScenarioConfig",
    "ScenarioSpec",
    "ScenesSpec",
    "SensorModel",
    "SweepSpec",
    "ThrustLimits",
    "Waypoint",
    "controller_config",
    "json_schema",
    "load_platform",
    "load_scenario",
    "load_yaml",
    "make_settings",
    "resolve_file",
]
