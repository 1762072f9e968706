"""Platform files (formats.md "Platform file"): the model of the file and the validated platform.

:class:`PlatformSpec` is what a file may say (its JSON Schema is ``pcnmpc schema platform``);
:class:`PlatformConfig` is the immutable platform the package uses, with the C++ model's own
checks (rank of the allocation, hover within the thrust bounds) applied on top.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .. import _core
from ..errors import ConfigError
from ..rotations import rpy_deg_to_matrix
from ._spec import Name, Number, Spec, Vec3, config_error, fail, integer, tag, vector
from .files import read_yaml, resolve_file

__all__ = [
    "CameraConfig",
    "PixelNoiseTable",
    "SensorModel",
    "ImuConfig",
    "PlatformConfig",
    "PlatformSpec",
    "Propeller",
    "ThrustLimits",
    "load_platform",
]

# ------------------------------------------------------------------------------------ the file


def _spin(value: Any) -> Any:
    if isinstance(value, bool) or value not in (1, -1):
        fail(f"must be 1 or -1, got {value!r}")
    return int(value)


class PropellerSpec(Spec):
    # For the schema too: direction, or tilt_deg/tilt_azimuth_deg, not both.
    model_config = ConfigDict(
        json_schema_extra={
            "anyOf": [{"required": [k]} for k in ("direction", "tilt_deg", "tilt_azimuth_deg")],
            "not": {
                "required": ["direction"],
                "anyOf": [{"required": ["tilt_deg"]}, {"required": ["tilt_azimuth_deg"]}],
            },
        }
    )

    position: Vec3 = Field(description="m, body frame")
    direction: Vec3 | None = Field(None, description="unit thrust direction, body frame")
    tilt_deg: Annotated[Number, Field(ge=0.0, le=90.0)] | None = Field(
        None, description="instead of direction: angle from the body z axis"
    )
    tilt_azimuth_deg: Number | None = Field(None, description="with tilt_deg: azimuth of the tilt")
    spin: Annotated[Literal[1, -1], BeforeValidator(_spin)] = Field(
        description="+1: counter-clockwise about direction, -1: clockwise"
    )

    @field_validator("direction")
    @classmethod
    def _unit(cls, v: list[float] | None) -> list[float] | None:
        if v is not None:
            n = math.sqrt(sum(x * x for x in v))
            if n < 1e-9:
                fail("zero vector")
            if abs(n - 1.0) > 1e-6:
                fail(f"not a unit vector (norm {n:.6g})")
        return v

    @model_validator(mode="after")
    def _one_direction(self) -> PropellerSpec:
        tilted = self.tilt_deg is not None or self.tilt_azimuth_deg is not None
        if self.direction is not None and tilted:
            fail("give either direction or tilt_deg/tilt_azimuth_deg, not both")
        if self.direction is None and not tilted:
            fail("missing required field (or tilt_deg)", "direction")
        return self

    def unit_direction(self) -> np.ndarray:
        if self.direction is not None:
            d = np.array(self.direction, dtype=float)
            return d / np.linalg.norm(d)
        tilt = math.radians(self.tilt_deg or 0.0)
        az = math.radians(self.tilt_azimuth_deg or 0.0)
        return np.array(
            [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
        )


class ThrustSpec(Spec):
    min: Number = Field(ge=0.0, description="N, per propeller")
    max: Number = Field(gt=0.0, description="N, > min")
    rate_min: Number = Field(lt=0.0, description="N/s")
    rate_max: Number = Field(gt=0.0, description="N/s")

    @model_validator(mode="after")
    def _ordered(self) -> ThrustSpec:
        if not self.min < self.max:
            fail(f"must be > thrust.min ({self.min:g}), got {self.max:g}", "max")
        return self


_LOOK = {
    "down": np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "forward": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
}


class SensorSpec(Spec):
    """The onboard camera's sensor (``camera.sensor``): what the rendered camera adds to MuJoCo's
    image (:mod:`pcnmpc.vision.sensor`)."""

    ideal: bool = Field(False, description="true: MuJoCo's image as it is (no sensor effects)")
    exposure_ms: Number = Field(4.0, ge=0.0, le=100.0, description="exposure time, ms (blur)")
    full_well: Number = Field(10000.0, gt=0.0, description="photo-electrons at full scale, gain 1")
    read_noise: Number = Field(4.0, ge=0.0, description="read noise, electrons rms")
    gain: Number = Field(
        2.0, ge=1.0, description="electrons per grey level: full_well / (255 gain)"
    )
    blur_samples: integer(ge=1, le=32) = Field(4, description="sub-frames over the exposure")


def _increasing(v: list[float]) -> list[float]:
    if any(b <= a for a, b in zip(v, v[1:], strict=False)):
        fail("must be increasing")
    return v


class PixelNoiseTableSpec(Spec):
    """sigma_c (and the detection rate) against the tag's side in the image, as written by
    ``pcnmpc calibrate-camera``."""

    side_px: Annotated[
        list[Annotated[Number, Field(gt=0.0)]], Field(min_length=1), AfterValidator(_increasing)
    ] = Field(description="tag side, px (increasing)")
    sigma_px: list[Annotated[Number, Field(gt=0.0)]] = Field(description="sigma_c at each side, px")
    detection_rate: list[Annotated[Number, Field(ge=0.0, le=1.0)]] | None = Field(
        None, description="share of views detected at each side"
    )

    @model_validator(mode="after")
    def _lengths(self) -> PixelNoiseTableSpec:
        n = len(self.side_px)
        if len(self.sigma_px) != n:
            fail(f"needs one value per side_px ({n}), got {len(self.sigma_px)}", "sigma_px")
        if self.detection_rate is not None and len(self.detection_rate) != n:
            fail(
                f"needs one value per side_px ({n}), got {len(self.detection_rate)}",
                "detection_rate",
            )
        return self


PixelNoise = Annotated[
    Annotated[Annotated[Number, Field(ge=0.0)], tag("<sigma_c>")]
    | Annotated[PixelNoiseTableSpec, tag("<table>")],
    Discriminator(
        lambda v: "<table>" if isinstance(v, (Mapping, PixelNoiseTableSpec)) else "<sigma_c>",
        custom_error_type="config",
        custom_error_message="expected sigma_c in px, or a table {side_px, sigma_px, detection_rate}",
    ),
]


class CameraSpec(Spec):
    model_config = ConfigDict(json_schema_extra={"not": {"required": ["rpy_deg", "look"]}})

    position: Vec3 = Field([0.0, 0.0, -0.05], description="p_BC, m, body frame")
    rpy_deg: Vec3 | None = Field(None, description="camera (OpenCV) frame in the body; or look")
    look: Literal["down", "forward"] | None = Field(None, description="default: down")
    fov_h: Number = Field(
        math.pi / 2,
        description="horizontal field of view, rad, in (0, pi)",
        json_schema_extra={"exclusiveMinimum": 0.0, "exclusiveMaximum": math.pi},
    )
    resolution: vector(2, integer(ge=16, le=8192), what="expected [width, height]") = Field(
        [640, 480], description="width, height in pixels"
    )
    pixel_noise: PixelNoise = Field(
        1.0, description="sigma_c, px; or a table against the tag's side (calibrate-camera)"
    )
    rate: Number = Field(60.0, gt=0.0, le=1000.0, description="Hz")
    sensor: SensorSpec = Field(default_factory=SensorSpec, description="rendered camera's sensor")

    @field_validator("fov_h")
    @classmethod
    def _fov(cls, v: float) -> float:
        if not 0.0 < v < math.pi:
            fail(f"must be in (0, pi), got {v:g}")
        return v

    @model_validator(mode="after")
    def _one_orientation(self) -> CameraSpec:
        if self.rpy_deg is not None and self.look is not None:
            fail("give either rpy_deg or look, not both")
        return self

    def R_BC(self) -> np.ndarray:
        if self.rpy_deg is not None:
            return rpy_deg_to_matrix(np.array(self.rpy_deg, dtype=float))
        return _LOOK[self.look or "down"].copy()


class ImuSpec(Spec):
    rate: Number = Field(500.0, gt=0.0, le=10000.0, description="Hz")
    gyro_noise: Number = Field(0.02, ge=0.0, description="rad/s")
    accel_noise: Number = Field(0.1, ge=0.0, description="m/s^2")


def _inertia_shape(value: Any) -> str | None:
    if isinstance(value, (list, tuple)) and len(value) == 3:
        return "<matrix>" if all(isinstance(v, (list, tuple)) for v in value) else "<diagonal>"
    return None


Inertia = Annotated[
    Annotated[Vec3, tag("<diagonal>")] | Annotated[vector(3, Vec3), tag("<matrix>")],
    Discriminator(
        _inertia_shape,
        custom_error_type="config",
        custom_error_message="expected a diagonal [Jxx, Jyy, Jzz] or a 3x3 list",
    ),
]


class PlatformSpec(Spec):
    """A pcnmpc platform file (models/*.yaml): mass, inertia, propellers, thrust, camera, IMU."""

    name: Name
    mass: Number = Field(gt=0.0, description="kg")
    inertia: Inertia = Field(
        description="kg m^2: diagonal, or a 3x3 list; symmetric positive definite"
    )
    drag_coefficient: Number = Field(ge=0.0, description="propeller moment / thrust, m")
    gravity: Number = Field(9.81, gt=0.0, description="m/s^2")
    propellers: list[PropellerSpec] = Field(min_length=4, description="np >= 4")
    thrust: ThrustSpec
    motor_time_constant: Number = Field(0.03, ge=0.0, description="s, simulator only")
    camera: CameraSpec = Field(default_factory=CameraSpec)
    imu: ImuSpec = Field(default_factory=ImuSpec)

    @field_validator("inertia")
    @classmethod
    def _spd(cls, v: list[Any]) -> list[Any]:
        J = inertia_matrix(v)
        if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(J).max())):
            fail("not symmetric")
        if np.linalg.eigvalsh(J).min() <= 0.0:
            fail("not positive definite")
        return v


def _pixel_noise(v: float | PixelNoiseTableSpec) -> tuple[float, PixelNoiseTable | None]:
    if not isinstance(v, PixelNoiseTableSpec):
        return float(v), None
    rate = tuple(v.detection_rate) if v.detection_rate is not None else None
    table = PixelNoiseTable(tuple(v.side_px), tuple(v.sigma_px), rate)
    return float(np.median(v.sigma_px)), table


def inertia_matrix(v: list[Any]) -> np.ndarray:
    J = np.array(v, dtype=float)
    return J if J.ndim == 2 else np.diag(J)


# ----------------------------------------------------------------------------- the values used


@dataclass(frozen=True)
class Propeller:
    position: np.ndarray  # body frame, m
    direction: np.ndarray  # unit thrust direction, body frame
    spin: int  # +1: counter-clockwise about direction (drags the body clockwise), -1: clockwise


@dataclass(frozen=True)
class ThrustLimits:
    min: float
    max: float
    rate_min: float
    rate_max: float


@dataclass(frozen=True)
class SensorModel:
    """The rendered camera's sensor (platform file ``camera.sensor``; :mod:`pcnmpc.vision.sensor`
    applies it). Defaults: a 60 Hz global-shutter grayscale machine-vision camera under indoor
    light, the paper's kind: 4 ms exposure, 10 000 e- full well, 4 e- read noise, gain 2.

    Attributes:
        ideal: True: no sensor effects (MuJoCo's image as it is).
        exposure_ms: exposure time, ms (motion blur); 0 = none.
        full_well: photo-electrons at full scale at gain 1.
        read_noise: read noise, electrons rms.
        gain: electrons per grey level are ``full_well / (255 gain)``; >= 1.
        blur_samples: sub-frames averaged over the exposure (1 = no blur).
    """

    ideal: bool = False
    exposure_ms: float = 4.0
    full_well: float = 10000.0
    read_noise: float = 4.0
    gain: float = 2.0
    blur_samples: int = 4

    def __post_init__(self) -> None:
        try:  # the file's rules, in one place
            SensorSpec.model_validate(self.to_mapping())
        except ValidationError as exc:
            raise ValueError(str(config_error(exc, None, ("camera", "sensor")))) from None

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None) -> SensorModel:
        """From a ``camera.sensor`` mapping (None: the defaults)."""
        if data is None:
            return cls()
        try:
            spec = SensorSpec.model_validate(dict(data))
        except ValidationError as exc:
            raise ValueError(str(config_error(exc, None, ("camera", "sensor")))) from None
        return cls(**spec.model_dump())

    def to_mapping(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in SensorSpec.model_fields}

    @property
    def electrons_per_level(self) -> float:
        return self.full_well / (255.0 * self.gain)


@dataclass(frozen=True)
class PixelNoiseTable:
    """sigma_c and the detection rate against the tag's side in the image (px), interpolated
    linearly and held at the ends (``pcnmpc calibrate-camera`` writes it)."""

    side_px: tuple[float, ...]
    sigma_px: tuple[float, ...]
    detection_rate: tuple[float, ...] | None = None

    def sigma(self, side_px: float) -> float:
        return float(np.interp(float(side_px), self.side_px, self.sigma_px))

    def detection(self, side_px: float) -> float:
        if self.detection_rate is None:
            return 1.0
        return float(np.interp(float(side_px), self.side_px, self.detection_rate))

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {"side_px": list(self.side_px), "sigma_px": list(self.sigma_px)}
        if self.detection_rate is not None:
            out["detection_rate"] = list(self.detection_rate)
        return out


@dataclass(frozen=True)
class CameraConfig:
    position: np.ndarray  # p_BC, m
    R_BC: np.ndarray  # OpenCV camera frame in the body frame
    fov_h: float
    resolution: tuple[int, int]  # width, height
    pixel_noise: float  # sigma_c, px (with a table: its median, for what needs one number)
    rate: float
    sensor: SensorModel = SensorModel()
    pixel_noise_table: PixelNoiseTable | None = None

    @property
    def width(self) -> int:
        return self.resolution[0]

    @property
    def height(self) -> int:
        return self.resolution[1]

    @property
    def tan_half_h(self) -> float:
        return math.tan(0.5 * self.fov_h)

    @property
    def tan_half_v(self) -> float:
        return self.tan_half_h * self.height / self.width

    @property
    def fovy_deg(self) -> float:
        """MuJoCo's vertical field of view, degrees."""
        return math.degrees(2.0 * math.atan(self.tan_half_v))

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width / self.tan_half_h

    def intrinsics(self) -> np.ndarray:
        f = self.focal_px
        return np.array([[f, 0.0, 0.5 * self.width], [0.0, f, 0.5 * self.height], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class ImuConfig:
    rate: float
    gyro_noise: float
    accel_noise: float


@dataclass(frozen=True, eq=False)
class PlatformConfig:
    """A validated platform file. Immutable; :meth:`model` builds the C++ model once."""

    name: str
    mass: float
    inertia: np.ndarray
    drag_coefficient: float
    propellers: tuple[Propeller, ...]
    thrust: ThrustLimits
    motor_time_constant: float
    camera: CameraConfig
    imu: ImuConfig
    source: str | None = None
    gravity: float = 9.81

    @property
    def num_propellers(self) -> int:
        return len(self.propellers)

    def params(self):  # -> _core.PlatformParams
        p = _core.PlatformParams()
        p.name = self.name
        p.mass = self.mass
        p.inertia = self.inertia
        p.drag_coefficient = self.drag_coefficient
        p.positions = np.array([pr.position for pr in self.propellers]).T.copy()
        p.directions = np.array([pr.direction for pr in self.propellers]).T.copy()
        p.spins = np.array([float(pr.spin) for pr in self.propellers])
        p.thrust_min = self.thrust.min
        p.thrust_max = self.thrust.max
        p.rate_min = self.thrust.rate_min
        p.rate_max = self.thrust.rate_max
        p.gravity = self.gravity
        cam = _core.CameraParams()
        cam.p_BC = self.camera.position
        cam.R_BC = self.camera.R_BC
        cam.fov_h = self.camera.fov_h
        cam.width, cam.height = self.camera.resolution
        cam.pixel_noise = self.camera.pixel_noise
        cam.rate = self.camera.rate
        p.camera = cam
        return p

    @cached_property
    def _model(self):
        return _core.Platform(self.params())

    def model(self):  # -> _core.Platform
        """The C++ model (built once, shared: it is immutable)."""
        return self._model

    @cached_property
    def _hover(self) -> np.ndarray:
        return np.asarray(self.model().hover_thrusts(), dtype=float)

    def hover_thrusts(self) -> np.ndarray:
        return self._hover.copy()

    def allocation_rank(self) -> int:
        return int(self.model().check().rank)

    def describe(self) -> str:
        h = self.hover_thrusts()
        return (
            f"platform {self.name}: np={self.num_propellers}, mass={self.mass:g} kg, "
            f"hover thrust {h.min():.3f}..{h.max():.3f} N "
            f"({100.0 * h.max() / self.thrust.max:.0f}% of max), "
            f"allocation rank {self.allocation_rank()}"
        )


# ------------------------------------------------------------------------------------ loading


def load_platform(
    source: str | Path | Mapping[str, Any], *, name: str | None = None
) -> PlatformConfig:
    """Load and validate a platform file (a path or a bundled name such as ``quadrotor``) or mapping.

    ``name`` labels a mapping in error messages (defaults to ``<platform>``).
    """
    if isinstance(source, Mapping):
        return platform_from_data(source, name or "<platform>")
    path, shown = resolve_file(source, kinds=("models",))
    return platform_from_data(read_yaml(path, shown), shown)


def platform_from_data(
    data: Any, src: str | None, prefix: tuple[str | int, ...] = ()
) -> PlatformConfig:
    """Validate parsed YAML ``data`` (errors name ``src`` and fields below ``prefix``)."""
    try:
        spec = PlatformSpec.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc, src, prefix) from None
    return platform_from_spec(spec, src, prefix)


# The C++ model's own checks, and the field each one is about.
_CHECK_FIELDS = {
    "fewer than 4 propellers": "propellers",
    "inertia is not symmetric positive definite": "inertia",
    "mass must be positive": "mass",
    "thrust bounds not ordered (min >= max)": "thrust.max",
}


def platform_from_spec(
    spec: PlatformSpec, src: str | None, prefix: tuple[str | int, ...] = ()
) -> PlatformConfig:
    cam = spec.camera
    sigma_c, noise_table = _pixel_noise(cam.pixel_noise)
    cfg = PlatformConfig(
        name=spec.name,
        mass=spec.mass,
        inertia=inertia_matrix(spec.inertia),
        drag_coefficient=spec.drag_coefficient,
        propellers=tuple(
            Propeller(np.array(p.position, dtype=float), p.unit_direction(), int(p.spin))
            for p in spec.propellers
        ),
        thrust=ThrustLimits(
            spec.thrust.min, spec.thrust.max, spec.thrust.rate_min, spec.thrust.rate_max
        ),
        motor_time_constant=spec.motor_time_constant,
        camera=CameraConfig(
            np.array(cam.position, dtype=float),
            cam.R_BC(),
            cam.fov_h,
            (int(cam.resolution[0]), int(cam.resolution[1])),
            sigma_c,
            cam.rate,
            SensorModel(**cam.sensor.model_dump()),
            noise_table,
        ),
        imu=ImuConfig(spec.imu.rate, spec.imu.gyro_noise, spec.imu.accel_noise),
        source=src,
        gravity=spec.gravity,
    )
    check = cfg.model().check()
    if not check.ok:
        if check.message.startswith("allocation"):
            fld, msg = "propellers", f"{check.message}: the platform is not controllable"
        elif check.message.startswith("hover infeasible"):
            fld = "thrust.max"
            msg = "hover infeasible: no thrusts within [thrust.min, thrust.max] hold the level body still"
        else:
            fld, msg = _CHECK_FIELDS.get(check.message, "<root>"), check.message
        if prefix:
            fld = f"{'.'.join(str(p) for p in prefix)}.{fld}" if fld != "<root>" else prefix[0]
        raise ConfigError(src, str(fld), msg)
    return cfg
