"""Scenario files (formats.md "Scenario file"): the model of the file and the validated scenario.

:class:`ScenarioSpec` is what a file may say (``pcnmpc schema scenario``); :class:`ScenarioConfig`
is the immutable scenario the package runs, with its platform loaded.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    Discriminator,
    Field,
    StrictBool,
    ValidationError,
    create_model,
    model_validator,
)

from .. import _core
from ..errors import ConfigError
from ..rotations import rpy_deg_to_matrix
from ._spec import Int, Name, Number, Spec, Vec3, config_error, fail, integer, kind, tag, vector
from .files import read_yaml, resolve_file
from .platform import PlatformConfig, PlatformSpec, platform_from_data, platform_from_spec

__all__ = [
    "ControllerConfig",
    "ControllerSpec",
    "ControllerWeights",
    "EstimatorSettingsConfig",
    "FaultsConfig",
    "MarkerItem",
    "MarkersConfig",
    "ScenarioConfig",
    "ScenarioSpec",
    "Waypoint",
    "controller_config",
    "load_scenario",
    "make_settings",
]

# ------------------------------------------------------------------------------------ the file


class MarkerItemSpec(Spec):
    id: Int = Field(ge=0, le=586, description="tag36h11 id")
    position: Vec3 = Field(description="m, world frame")
    rpy_deg: Vec3 = Field([0.0, 0.0, 0.0], description="marker frame in the world (z: normal)")


class MarkersSpec(Spec):
    size: Number = Field(gt=0.0, le=10.0, description="m, side of the black square")
    family: Literal["tag36h11"] = "tag36h11"
    items: list[MarkerItemSpec]

    @model_validator(mode="after")
    def _unique(self) -> MarkersSpec:
        seen: set[int] = set()
        for i, it in enumerate(self.items):
            if it.id in seen:
                fail(f"duplicate marker id {it.id}", "items", i, "id")
            seen.add(it.id)
        return self


class WaypointSpec(Spec):
    t: Number = Field(ge=0.0, description="s")
    position: Vec3 = Field(description="m, world frame")
    yaw_deg: Number | None = None


class ReferenceSpec(Spec):
    waypoints: list[WaypointSpec] = Field(min_length=1, description="times increasing; smoothed")

    @model_validator(mode="after")
    def _increasing(self) -> ReferenceSpec:
        for i in range(1, len(self.waypoints)):
            t, before = self.waypoints[i].t, self.waypoints[i - 1].t
            if not t > before:
                fail(f"times must increase ({t:g} after {before:g})", "waypoints", i, "t")
        return self


def _scalar_or_vector(value: Any) -> str:
    return (
        "<scalar>"
        if isinstance(value, (int, float)) and not isinstance(value, bool)
        else "<vector>"
    )


NonNeg = Annotated[Number, Field(ge=0.0)]
Weight3 = Annotated[
    Annotated[NonNeg, tag("<scalar>")] | Annotated[vector(3, NonNeg), tag("<vector>")],
    Discriminator(_scalar_or_vector),
]


class WeightsSpec(Spec):
    position: Weight3 = [10.0, 10.0, 10.0]
    velocity: Weight3 = [1.0, 1.0, 1.0]
    orientation: Weight3 = [1.0, 1.0, 1.0]
    angular_velocity: Weight3 = [0.1, 0.1, 0.1]
    thrust: NonNeg = 0.01
    input: NonNeg = 0.001
    vision: NonNeg = Field(5.0, description="w")


class ControllerSpec(Spec):
    horizon: Number = Field(2.0, gt=0.0, le=60.0, description="s")
    nodes: Int = Field(25, ge=2, le=1000)
    rate: Number = Field(100.0, gt=0.0, le=1000.0, description="Hz")
    perception: StrictBool = Field(True, description="false: the baseline, no visibility terms")
    min_visible: Int = Field(2, ge=0, description="n_min")
    max_visible: integer(ge=0) | None = Field(None, description="n_max, null: none")
    steepness: Number = Field(100.0, gt=0.0, description="nu")
    quality_decay: Number = Field(1.0, gt=0.0, description="mu")
    count_model: Literal["margin", "sigmoid"] = Field(
        "margin", description="how n_min <= #visible <= n_max enters the QP"
    )
    count_swing: Number = Field(
        0.5,
        ge=0.0,
        le=10.0,
        description="margin model: the count rows hold over +-count_swing horizon/nodes around "
        "each node (first order in its velocity and angular velocity); 0: at the nodes only",
    )
    weights: WeightsSpec = Field(default_factory=WeightsSpec)

    @model_validator(mode="after")
    def _consistent(self) -> ControllerSpec:
        if self.max_visible is not None and self.max_visible < self.min_visible:
            fail(
                f"must be >= min_visible ({self.min_visible}), got {self.max_visible}",
                "max_visible",
            )
        if not self.horizon / self.nodes <= 1.0:
            fail("horizon / nodes must be at most 1 s", "nodes")
        return self


def _interval(v: list[float]) -> list[float]:
    a, b = v
    if a < 0.0 or not b > a:
        fail(f"expected [start, end] with 0 <= start < end, got [{a:g}, {b:g}]")
    return v


Probability = Annotated[Number, Field(ge=0.0, le=1.0)]


class FaultsSpec(Spec):
    camera_dropout: list[vector(2, check=_interval)] = Field(
        [], description="time intervals [start, end] with no image, s"
    )
    false_detections: Probability = Field(0.0, description="per frame")
    imu_spikes: Probability = Field(0.0, description="per sample")


class InitialSpec(Spec):
    position: Vec3 = [0.0, 0.0, 1.0]
    yaw_deg: Number = 0.0


# Every field of the C++ filter's settings, typed and defaulted as the filter has it.
_ESKF_DEFAULTS = _core.EskfSettings()
_ESKF_FIELDS = tuple(
    n for n in dir(_ESKF_DEFAULTS) if not n.startswith("_") and n not in ("validate",)
)


def _eskf_field(name: str) -> tuple[Any, Any]:
    default = getattr(_ESKF_DEFAULTS, name)
    if isinstance(default, bool):
        return (StrictBool, default)
    return (Int if isinstance(default, int) else Number, default)


EskfSettingsSpec = create_model(
    "EskfSettingsSpec",
    __base__=Spec,
    __doc__="Fields of pcnmpc.estimation.EskfSettings (ranges checked by the filter).",
    **{n: _eskf_field(n) for n in _ESKF_FIELDS},
)

EstimatorSettingsSpec = create_model(
    "EstimatorSettingsSpec",
    __base__=EskfSettingsSpec,
    __doc__="The filter's capacity and any field of pcnmpc.estimation.EskfSettings.",
    max_markers=(Int, Field(16, ge=1, le=256, description="filter capacity n")),
)


def _platform_kind(value: Any) -> str | None:
    if isinstance(value, str):
        return "<path>"
    return "<mapping>" if isinstance(value, Mapping) else None


PlatformRef = Annotated[
    Annotated[Name, tag("<path>")] | Annotated[PlatformSpec, tag("<mapping>")],
    Discriminator(
        _platform_kind,
        custom_error_type="config",
        custom_error_message="expected a path or a mapping",
    ),
]


class ScenarioSpec(Spec):
    """A pcnmpc scenario file (examples/*.yaml): platform, markers, reference, controller, ..."""

    name: Name
    platform: PlatformRef = Field(
        description="a platform file (relative to this file), a bundled name, or inline"
    )
    duration: Number = Field(gt=0.0, le=3600.0, description="s")
    seed: Int = Field(0, ge=0)
    camera_mode: Literal["geometric", "rendered"] = "geometric"
    estimator: Literal["eskf", "ground_truth"] = "eskf"
    initial: InitialSpec = Field(default_factory=InitialSpec)
    markers: MarkersSpec
    reference: ReferenceSpec
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    estimator_settings: EstimatorSettingsSpec = Field(default_factory=EstimatorSettingsSpec)
    faults: FaultsSpec = Field(default_factory=FaultsSpec)

    @model_validator(mode="after")
    def _enough_markers(self) -> ScenarioSpec:
        c, n = self.controller, len(self.markers.items)
        if c.perception and c.min_visible > n:
            fail(
                f"{c.min_visible} is larger than the number of markers ({n})",
                "controller",
                "min_visible",
            )
        return self


# ----------------------------------------------------------------------------- the values used


@dataclass(frozen=True)
class MarkerItem:
    id: int
    position: np.ndarray
    rpy_deg: np.ndarray

    @property
    def rotation(self) -> np.ndarray:
        """Marker frame in the world (z out of the printed face)."""
        return rpy_deg_to_matrix(self.rpy_deg)

    @property
    def normal(self) -> np.ndarray:
        return self.rotation[:, 2].copy()


@dataclass(frozen=True)
class MarkersConfig:
    size: float
    family: str
    items: tuple[MarkerItem, ...]

    @property
    def ids(self) -> list[int]:
        return [m.id for m in self.items]

    def positions(self) -> np.ndarray:
        return np.array([m.position for m in self.items]).reshape(-1, 3)


@dataclass(frozen=True)
class Waypoint:
    t: float
    position: np.ndarray
    yaw_deg: float | None = None


@dataclass(frozen=True)
class ControllerWeights:
    position: np.ndarray
    velocity: np.ndarray
    orientation: np.ndarray
    angular_velocity: np.ndarray
    thrust: float
    input: float
    vision: float

    @classmethod
    def from_spec(cls, w: WeightsSpec) -> ControllerWeights:
        def v3(x: Any) -> np.ndarray:
            return np.full(3, float(x)) if isinstance(x, (int, float)) else np.array(x, dtype=float)

        return cls(
            v3(w.position),
            v3(w.velocity),
            v3(w.orientation),
            v3(w.angular_velocity),
            w.thrust,
            w.input,
            w.vision,
        )


_CONTROLLER_DEFAULTS = ControllerSpec()


@dataclass(frozen=True)
class ControllerConfig:
    """The ``controller:`` section; the defaults are those of :class:`ControllerSpec`."""

    horizon: float = _CONTROLLER_DEFAULTS.horizon
    nodes: int = _CONTROLLER_DEFAULTS.nodes
    rate: float = _CONTROLLER_DEFAULTS.rate
    perception: bool = _CONTROLLER_DEFAULTS.perception
    min_visible: int = _CONTROLLER_DEFAULTS.min_visible
    max_visible: int | None = _CONTROLLER_DEFAULTS.max_visible
    steepness: float = _CONTROLLER_DEFAULTS.steepness
    quality_decay: float = _CONTROLLER_DEFAULTS.quality_decay
    # How n_min <= #visible <= n_max enters the QP: "margin" (default, robust under RTI) or
    # "sigmoid" (the paper's single row on the sum of sigmoids, eq. 14a/15).
    count_model: str = _CONTROLLER_DEFAULTS.count_model
    weights: ControllerWeights = field(
        default_factory=lambda: ControllerWeights.from_spec(_CONTROLLER_DEFAULTS.weights)
    )
    # Margin model: the count rows hold over +-count_swing * horizon / nodes around each node.
    count_swing: float = _CONTROLLER_DEFAULTS.count_swing

    @classmethod
    def from_spec(cls, c: ControllerSpec) -> ControllerConfig:
        return cls(
            c.horizon,
            c.nodes,
            c.rate,
            c.perception,
            c.min_visible,
            c.max_visible,
            c.steepness,
            c.quality_decay,
            c.count_model,
            ControllerWeights.from_spec(c.weights),
            c.count_swing,
        )


_FAULTS_DEFAULTS = FaultsSpec()


@dataclass(frozen=True)
class FaultsConfig:
    camera_dropout: tuple[tuple[float, float], ...] = ()
    false_detections: float = _FAULTS_DEFAULTS.false_detections
    imu_spikes: float = _FAULTS_DEFAULTS.imu_spikes


@dataclass(frozen=True)
class EstimatorSettingsConfig:
    max_markers: int = EstimatorSettingsSpec().max_markers
    # The fields of pcnmpc.estimation.EskfSettings the file sets (process noises, gates, ...).
    filter: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ScenarioConfig:
    name: str
    platform: PlatformConfig
    duration: float
    seed: int
    camera_mode: str
    estimator: str
    initial_position: np.ndarray
    initial_yaw_deg: float
    markers: MarkersConfig
    waypoints: tuple[Waypoint, ...]
    controller: ControllerConfig
    estimator_settings: EstimatorSettingsConfig
    faults: FaultsConfig
    source: str | None = None

    def with_changes(self, **changes: Any) -> ScenarioConfig:
        """A copy with some top-level fields replaced (e.g. ``camera_mode``, ``seed``)."""
        return replace(self, **changes)

    def with_controller(self, **changes: Any) -> ScenarioConfig:
        """A copy with some controller fields replaced (e.g. ``perception=False``)."""
        return replace(self, controller=replace(self.controller, **changes))

    def describe(self) -> str:
        return (
            f"scenario {self.name}: {self.platform.name}, {self.duration:g} s, "
            f"{len(self.markers.items)} markers, {len(self.waypoints)} waypoints, "
            f"camera {self.camera_mode}, estimator {self.estimator}, "
            f"perception {'on' if self.controller.perception else 'off'}"
        )


# ------------------------------------------------------------------------------------ loading


def load_scenario(
    source: str | Path | Mapping[str, Any], *, name: str | None = None
) -> ScenarioConfig:
    """Load and validate a scenario file (a path or a bundled name such as ``fig2_upper``) or
    mapping, and the platform it names.

    A relative ``platform:`` path is resolved against the scenario file's folder (or the current
    directory for a mapping); a bare name with no such file there names a bundled platform.
    """
    if isinstance(source, Mapping):
        return scenario_from_data(source, name or "<scenario>", Path.cwd())
    path, shown = resolve_file(source, kinds=("examples",))
    return scenario_from_data(read_yaml(path, shown), shown, path.resolve().parent)


def scenario_from_data(data: Any, src: str, base: Path) -> ScenarioConfig:
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc, src) from None
    if isinstance(spec.platform, str):
        ppath, pshown = resolve_file(
            spec.platform,
            base=base,
            kinds=("models",),
            source=src,
            field="platform",
            what="platform",
        )
        platform = platform_from_data(read_yaml(ppath, pshown), pshown)
    else:
        platform = platform_from_spec(spec.platform, src, ("platform",))
    est = spec.estimator_settings
    filter_fields = {k: getattr(est, k) for k in est.model_fields_set if k != "max_markers"}
    if filter_fields:
        make_settings(filter_fields, source=src)  # the ranges the filter itself checks
    return ScenarioConfig(
        name=spec.name,
        platform=platform,
        duration=spec.duration,
        seed=spec.seed,
        camera_mode=spec.camera_mode,
        estimator=spec.estimator,
        initial_position=np.array(spec.initial.position, dtype=float),
        initial_yaw_deg=spec.initial.yaw_deg,
        markers=MarkersConfig(
            spec.markers.size,
            spec.markers.family,
            tuple(
                MarkerItem(
                    m.id, np.array(m.position, dtype=float), np.array(m.rpy_deg, dtype=float)
                )
                for m in spec.markers.items
            ),
        ),
        waypoints=tuple(
            Waypoint(w.t, np.array(w.position, dtype=float), w.yaw_deg)
            for w in spec.reference.waypoints
        ),
        controller=ControllerConfig.from_spec(spec.controller),
        estimator_settings=EstimatorSettingsConfig(est.max_markers, filter_fields),
        faults=FaultsConfig(
            tuple((a, b) for a, b in spec.faults.camera_dropout),
            spec.faults.false_detections,
            spec.faults.imu_spikes,
        ),
        source=src,
    )


def controller_config(settings: Mapping[str, Any], source: str | None = None) -> ControllerConfig:
    """A ``controller:`` section (a mapping as in formats.md) validated into a ControllerConfig."""
    try:
        return ControllerConfig.from_spec(ControllerSpec.model_validate(dict(settings)))
    except ValidationError as exc:
        raise config_error(exc, source, ("controller",)) from None


# ---------------------------------------------------------------- the filter's settings (C++)


def make_settings(
    overrides: _core.EskfSettings | Mapping[str, Any] | None = None,
    source: str | None = None,
    base: _core.EskfSettings | None = None,
) -> _core.EskfSettings:
    """Build validated :class:`pcnmpc._core.EskfSettings` from ``base`` (default: the defaults) and overrides.

    Raises:
        ConfigError: an unknown field, a wrong type or a value the filter rejects.
    """
    if isinstance(overrides, _core.EskfSettings):
        s = overrides
    else:
        s = base if base is not None else _core.EskfSettings()
        if overrides is not None and not isinstance(overrides, Mapping):
            raise ConfigError(
                source, "estimator_settings", f"expected a mapping, got {kind(overrides)}"
            )
        try:
            given = EskfSettingsSpec.model_validate(dict(overrides or {}))
        except ValidationError as exc:
            raise config_error(exc, source, ("estimator_settings",)) from None
        for key in given.model_fields_set:
            setattr(s, key, getattr(given, key))
    try:
        s.validate()
    except ValueError as exc:  # std::invalid_argument from C++
        fld, _, problem = str(exc).partition(": ")
        raise ConfigError(
            source, fld.replace("EskfSettings", "estimator_settings"), problem
        ) from None
    return s
