"""Platform and scenario files (formats.md): loading and validation.

Every loader accepts a path or an already-parsed mapping, rejects unknown fields, wrong types, missing
required fields and physically meaningless values, and raises one :class:`~pcnmpc.errors.ConfigError`
whose message names the file and the field (``quadrotor.yaml: propellers[3].direction: zero vector``).
YAML is read with the safe loader only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import _core
from .errors import ConfigError
from .rotations import rpy_deg_to_matrix

__all__ = [
    "CameraConfig",
    "ControllerConfig",
    "FaultsConfig",
    "ImuConfig",
    "MarkerItem",
    "MarkersConfig",
    "PlatformConfig",
    "Propeller",
    "ScenarioConfig",
    "ThrustLimits",
    "Waypoint",
    "load_platform",
    "make_settings",
    "load_scenario",
    "load_yaml",
]

# ----------------------------------------------------------------------------------------------
# Small validation toolkit: each helper knows the file (src) and the dotted field path it checks.


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file with the safe loader; a missing or unparsable file is a ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "", "file not found")
    try:
        with p.open("r", encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(str(p), "", f"not valid YAML{where}") from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "", "not a UTF-8 text file") from None


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _mapping(
    value: Any,
    src: str | None,
    path: str,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(src, path or "<root>", f"expected a mapping, got {_kind(value)}")
    for key in value:
        if not isinstance(key, str):
            raise ConfigError(src, path or "<root>", f"field names must be strings, got {key!r}")
        if key not in required and key not in optional:
            allowed = ", ".join(sorted(required + optional))
            raise ConfigError(src, _join(path, key), f"unknown field (allowed: {allowed})")
    for key in required:
        if key not in value:
            raise ConfigError(src, _join(path, key), "missing required field")
    return value


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, Mapping):
        return "a mapping"
    return type(value).__name__


def _number(
    value: Any,
    src: str | None,
    path: str,
    *,
    positive: bool = False,
    nonneg: bool = False,
    lo: float | None = None,
    hi: float | None = None,
    integer: bool = False,
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(src, path, f"expected a number, got {_kind(value)}")
    if integer and (not float(value).is_integer()):
        raise ConfigError(src, path, f"expected an integer, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(src, path, "must be finite")
    if positive and not v > 0.0:
        raise ConfigError(src, path, f"must be > 0, got {value!r}")
    if nonneg and v < 0.0:
        raise ConfigError(src, path, f"must be >= 0, got {value!r}")
    if lo is not None and v < lo:
        raise ConfigError(src, path, f"must be >= {lo}, got {value!r}")
    if hi is not None and v > hi:
        raise ConfigError(src, path, f"must be <= {hi}, got {value!r}")
    return int(v) if integer else v


def _vector(value: Any, n: int, src: str | None, path: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(src, path, f"expected a list of {n} numbers, got {_kind(value)}")
    if len(value) != n:
        raise ConfigError(src, path, f"expected {n} numbers, got {len(value)}")
    return np.array([_number(v, src, _join(path, i)) for i, v in enumerate(value)], dtype=float)


def _bool(value: Any, src: str | None, path: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(src, path, f"expected true or false, got {_kind(value)}")
    return value


def _string(value: Any, src: str | None, path: str, choices: tuple[str, ...] = ()) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(src, path, f"expected a non-empty string, got {_kind(value)}")
    if choices and value not in choices:
        raise ConfigError(src, path, f"must be one of {', '.join(choices)}, got {value!r}")
    return value


def _list(value: Any, src: str | None, path: str, *, nonempty: bool = True) -> list[Any]:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(src, path, f"expected a list, got {_kind(value)}")
    if nonempty and len(value) == 0:
        raise ConfigError(src, path, "must not be empty")
    return list(value)


_LOOK = {
    "down": np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "forward": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
}

# ----------------------------------------------------------------------------------------------
# Platform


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
class CameraConfig:
    position: np.ndarray  # p_BC, m
    R_BC: np.ndarray  # OpenCV camera frame in the body frame
    fov_h: float
    resolution: tuple[int, int]  # width, height
    pixel_noise: float
    rate: float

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


_PLATFORM_REQUIRED = ("name", "mass", "inertia", "drag_coefficient", "propellers", "thrust")
_PLATFORM_OPTIONAL = ("motor_time_constant", "camera", "imu", "gravity")


def load_platform(
    source: str | Path | Mapping[str, Any], *, name: str | None = None
) -> PlatformConfig:
    """Load and validate a platform file (a path) or mapping.

    ``name`` labels a mapping in error messages (defaults to ``<platform>``).
    """
    if isinstance(source, Mapping):
        return _parse_platform(source, name or "<platform>")
    path = Path(source)
    return _parse_platform(load_yaml(path), str(path))


def _parse_platform(data: Any, src: str) -> PlatformConfig:
    d = _mapping(data, src, "", _PLATFORM_REQUIRED, _PLATFORM_OPTIONAL)
    name = _string(d["name"], src, "name")
    mass = _number(d["mass"], src, "mass", positive=True)
    inertia = _parse_inertia(d["inertia"], src)
    drag = _number(d["drag_coefficient"], src, "drag_coefficient", nonneg=True)
    gravity = _number(d.get("gravity", 9.81), src, "gravity", positive=True)
    props_raw = _list(d["propellers"], src, "propellers")
    if len(props_raw) < 4:
        raise ConfigError(src, "propellers", f"need at least 4 propellers, got {len(props_raw)}")
    props = tuple(_parse_propeller(p, src, f"propellers[{i}]") for i, p in enumerate(props_raw))
    thrust = _parse_thrust(d["thrust"], src)
    tau = _number(d.get("motor_time_constant", 0.03), src, "motor_time_constant", nonneg=True)
    camera = _parse_camera(d.get("camera", {}), src)
    imu = _parse_imu(d.get("imu", {}), src)
    cfg = PlatformConfig(
        name=name,
        mass=mass,
        inertia=inertia,
        drag_coefficient=drag,
        propellers=props,
        thrust=thrust,
        motor_time_constant=tau,
        camera=camera,
        imu=imu,
        source=src,
        gravity=gravity,
    )
    check = cfg.model().check()
    if not check.ok:
        field_of = {
            "fewer than 4 propellers": "propellers",
            "inertia is not symmetric positive definite": "inertia",
            "mass must be positive": "mass",
            "thrust bounds not ordered (min >= max)": "thrust.max",
        }
        if check.message.startswith("allocation"):
            fld = "propellers"
            msg = f"{check.message}: the platform is not controllable"
        elif check.message.startswith("hover infeasible"):
            fld = "thrust.max"
            msg = "hover infeasible: no thrusts within [thrust.min, thrust.max] hold the level body still"
        else:
            fld = field_of.get(check.message, "<root>")
            msg = check.message
        raise ConfigError(src, fld, msg)
    return cfg


def _parse_inertia(value: Any, src: str) -> np.ndarray:
    if (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(v, (list, tuple)) for v in value)
    ):
        J = np.array([_vector(row, 3, src, f"inertia[{i}]") for i, row in enumerate(value)])
    elif isinstance(value, (list, tuple)) and len(value) == 3:
        J = np.diag(_vector(value, 3, src, "inertia"))
    else:
        raise ConfigError(src, "inertia", "expected a diagonal [Jxx, Jyy, Jzz] or a 3x3 list")
    if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(J).max())):
        raise ConfigError(src, "inertia", "not symmetric")
    if np.linalg.eigvalsh(J).min() <= 0.0:
        raise ConfigError(src, "inertia", "not positive definite")
    return J


def _parse_propeller(value: Any, src: str, path: str) -> Propeller:
    d = _mapping(
        value, src, path, ("position", "spin"), ("direction", "tilt_deg", "tilt_azimuth_deg")
    )
    position = _vector(d["position"], 3, src, _join(path, "position"))
    has_dir = "direction" in d
    has_tilt = "tilt_deg" in d or "tilt_azimuth_deg" in d
    if has_dir and has_tilt:
        raise ConfigError(src, path, "give either direction or tilt_deg/tilt_azimuth_deg, not both")
    if has_dir:
        direction = _vector(d["direction"], 3, src, _join(path, "direction"))
        n = float(np.linalg.norm(direction))
        if n < 1e-9:
            raise ConfigError(src, _join(path, "direction"), "zero vector")
        if abs(n - 1.0) > 1e-6:
            raise ConfigError(src, _join(path, "direction"), f"not a unit vector (norm {n:.6g})")
        direction = direction / n
    elif has_tilt:
        tilt = math.radians(
            _number(d.get("tilt_deg", 0.0), src, _join(path, "tilt_deg"), lo=0.0, hi=90.0)
        )
        az = math.radians(
            _number(d.get("tilt_azimuth_deg", 0.0), src, _join(path, "tilt_azimuth_deg"))
        )
        direction = np.array(
            [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)]
        )
    else:
        raise ConfigError(src, _join(path, "direction"), "missing required field (or tilt_deg)")
    spin = d["spin"]
    if isinstance(spin, bool) or spin not in (1, -1):
        raise ConfigError(src, _join(path, "spin"), f"must be 1 or -1, got {spin!r}")
    return Propeller(position=position, direction=direction, spin=int(spin))


def _parse_thrust(value: Any, src: str) -> ThrustLimits:
    d = _mapping(value, src, "thrust", ("min", "max", "rate_min", "rate_max"))
    tmin = _number(d["min"], src, "thrust.min", nonneg=True)
    tmax = _number(d["max"], src, "thrust.max", positive=True)
    if not tmin < tmax:
        raise ConfigError(src, "thrust.max", f"must be > thrust.min ({tmin:g}), got {tmax:g}")
    rmin = _number(d["rate_min"], src, "thrust.rate_min")
    rmax = _number(d["rate_max"], src, "thrust.rate_max")
    if not rmin < 0.0:
        raise ConfigError(src, "thrust.rate_min", f"must be < 0, got {rmin:g}")
    if not rmax > 0.0:
        raise ConfigError(src, "thrust.rate_max", f"must be > 0, got {rmax:g}")
    return ThrustLimits(tmin, tmax, rmin, rmax)


_CAMERA_KEYS = ("position", "rpy_deg", "look", "fov_h", "resolution", "pixel_noise", "rate")


def _parse_camera(value: Any, src: str) -> CameraConfig:
    d = _mapping(value, src, "camera", (), _CAMERA_KEYS)
    position = _vector(d.get("position", [0.0, 0.0, -0.05]), 3, src, "camera.position")
    if "rpy_deg" in d and "look" in d:
        raise ConfigError(src, "camera", "give either rpy_deg or look, not both")
    if "rpy_deg" in d:
        R_BC = rpy_deg_to_matrix(_vector(d["rpy_deg"], 3, src, "camera.rpy_deg"))
    else:
        R_BC = _LOOK[_string(d.get("look", "down"), src, "camera.look", tuple(_LOOK))].copy()
    fov_h = _number(d.get("fov_h", math.pi / 2), src, "camera.fov_h")
    if not 0.0 < fov_h < math.pi:
        raise ConfigError(src, "camera.fov_h", f"must be in (0, pi), got {fov_h:g}")
    res = d.get("resolution", [640, 480])
    if not isinstance(res, (list, tuple)) or len(res) != 2:
        raise ConfigError(src, "camera.resolution", "expected [width, height]")
    w = _number(res[0], src, "camera.resolution[0]", integer=True, lo=16, hi=8192)
    h = _number(res[1], src, "camera.resolution[1]", integer=True, lo=16, hi=8192)
    noise = _number(d.get("pixel_noise", 1.0), src, "camera.pixel_noise", nonneg=True)
    rate = _number(d.get("rate", 60.0), src, "camera.rate", positive=True, hi=1000.0)
    return CameraConfig(position, R_BC, fov_h, (int(w), int(h)), noise, rate)


def _parse_imu(value: Any, src: str) -> ImuConfig:
    d = _mapping(value, src, "imu", (), ("rate", "gyro_noise", "accel_noise"))
    return ImuConfig(
        rate=_number(d.get("rate", 500.0), src, "imu.rate", positive=True, hi=10000.0),
        gyro_noise=_number(d.get("gyro_noise", 0.02), src, "imu.gyro_noise", nonneg=True),
        accel_noise=_number(d.get("accel_noise", 0.1), src, "imu.accel_noise", nonneg=True),
    )


# ----------------------------------------------------------------------------------------------
# Scenario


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


@dataclass(frozen=True)
class ControllerConfig:
    horizon: float = 2.0
    nodes: int = 25
    rate: float = 100.0
    perception: bool = True
    min_visible: int = 2
    max_visible: int | None = None
    steepness: float = 100.0
    quality_decay: float = 1.0
    # How n_min <= #visible <= n_max enters the QP: "margin" (default, robust under RTI) or
    # "sigmoid" (the paper's single row on the sum of sigmoids, eq. 14a/15).
    count_model: str = "margin"
    weights: ControllerWeights = field(
        default_factory=lambda: ControllerWeights(
            position=np.array([10.0, 10.0, 10.0]),
            velocity=np.array([1.0, 1.0, 1.0]),
            orientation=np.array([1.0, 1.0, 1.0]),
            angular_velocity=np.array([0.1, 0.1, 0.1]),
            thrust=0.01,
            input=0.001,
            vision=5.0,
        )
    )
    # Margin model: the count rows hold over +-count_swing * horizon / nodes around each node (to
    # first order in the node's velocity and angular velocity); 0: at the nodes only.
    count_swing: float = 0.5


@dataclass(frozen=True)
class FaultsConfig:
    camera_dropout: tuple[tuple[float, float], ...] = ()
    false_detections: float = 0.0
    imu_spikes: float = 0.0


@dataclass(frozen=True)
class EstimatorSettingsConfig:
    max_markers: int = 16
    # Any field of pcnmpc.estimation.EskfSettings (process noises, gates, confirmations, ...).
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


_SCENARIO_REQUIRED = ("name", "platform", "duration", "markers", "reference")
_SCENARIO_OPTIONAL = (
    "seed",
    "camera_mode",
    "estimator",
    "initial",
    "controller",
    "estimator_settings",
    "faults",
)


def load_scenario(
    source: str | Path | Mapping[str, Any], *, name: str | None = None
) -> ScenarioConfig:
    """Load and validate a scenario file (a path) or mapping, and the platform it names.

    A relative ``platform:`` path is resolved against the scenario file's folder (or the current
    directory for a mapping).
    """
    if isinstance(source, Mapping):
        return _parse_scenario(source, name or "<scenario>", Path.cwd())
    path = Path(source)
    return _parse_scenario(load_yaml(path), str(path), path.resolve().parent)


def _parse_scenario(data: Any, src: str, base: Path) -> ScenarioConfig:
    d = _mapping(data, src, "", _SCENARIO_REQUIRED, _SCENARIO_OPTIONAL)
    name = _string(d["name"], src, "name")
    plat = d["platform"]
    if isinstance(plat, str):
        ppath = Path(plat)
        if not ppath.is_absolute():
            ppath = base / ppath
        if not ppath.is_file():
            raise ConfigError(src, "platform", f"platform file not found: {plat}")
        platform = load_platform(ppath)
    elif isinstance(plat, Mapping):
        platform = load_platform(plat, name=f"{src}: platform")
    else:
        raise ConfigError(src, "platform", f"expected a path or a mapping, got {_kind(plat)}")
    duration = _number(d["duration"], src, "duration", positive=True, hi=3600.0)
    seed = _number(d.get("seed", 0), src, "seed", integer=True, nonneg=True)
    camera_mode = _string(
        d.get("camera_mode", "geometric"), src, "camera_mode", ("geometric", "rendered")
    )
    estimator = _string(d.get("estimator", "eskf"), src, "estimator", ("eskf", "ground_truth"))
    ini = _mapping(d.get("initial", {}), src, "initial", (), ("position", "yaw_deg"))
    initial_position = _vector(ini.get("position", [0.0, 0.0, 1.0]), 3, src, "initial.position")
    initial_yaw = _number(ini.get("yaw_deg", 0.0), src, "initial.yaw_deg")
    markers = _parse_markers(d["markers"], src)
    waypoints = _parse_reference(d["reference"], src)
    controller = _parse_controller(d.get("controller", {}), src)
    est = d.get("estimator_settings", {})
    est = _mapping(
        est, src, "estimator_settings", (), tuple(est) if isinstance(est, Mapping) else ()
    )
    filter_fields = {k: v for k, v in est.items() if k != "max_markers"}
    if filter_fields:
        make_settings(filter_fields, source=src)  # unknown field, wrong type or bad value
    max_markers = _number(
        est.get("max_markers", 16),
        src,
        "estimator_settings.max_markers",
        integer=True,
        lo=1,
        hi=256,
    )
    est_cfg = EstimatorSettingsConfig(max_markers=int(max_markers), filter=filter_fields)
    faults = _parse_faults(d.get("faults", {}), src, duration)
    if controller.perception and controller.min_visible > len(markers.items):
        raise ConfigError(
            src,
            "controller.min_visible",
            f"{controller.min_visible} is larger than the number of markers ({len(markers.items)})",
        )
    return ScenarioConfig(
        name=name,
        platform=platform,
        duration=duration,
        seed=int(seed),
        camera_mode=camera_mode,
        estimator=estimator,
        initial_position=initial_position,
        initial_yaw_deg=initial_yaw,
        markers=markers,
        waypoints=waypoints,
        controller=controller,
        estimator_settings=est_cfg,
        faults=faults,
        source=src,
    )


def _parse_markers(value: Any, src: str) -> MarkersConfig:
    d = _mapping(value, src, "markers", ("size", "items"), ("family",))
    size = _number(d["size"], src, "markers.size", positive=True, hi=10.0)
    family = _string(d.get("family", "tag36h11"), src, "markers.family", ("tag36h11",))
    items_raw = _list(d["items"], src, "markers.items", nonempty=False)
    items: list[MarkerItem] = []
    seen: set[int] = set()
    for i, it in enumerate(items_raw):
        path = f"markers.items[{i}]"
        m = _mapping(it, src, path, ("id", "position"), ("rpy_deg",))
        mid = int(_number(m["id"], src, f"{path}.id", integer=True, lo=0, hi=586))
        if mid in seen:
            raise ConfigError(src, f"{path}.id", f"duplicate marker id {mid}")
        seen.add(mid)
        pos = _vector(m["position"], 3, src, f"{path}.position")
        rpy = _vector(m.get("rpy_deg", [0.0, 0.0, 0.0]), 3, src, f"{path}.rpy_deg")
        items.append(MarkerItem(mid, pos, rpy))
    return MarkersConfig(size=size, family=family, items=tuple(items))


def _parse_reference(value: Any, src: str) -> tuple[Waypoint, ...]:
    d = _mapping(value, src, "reference", ("waypoints",))
    raw = _list(d["waypoints"], src, "reference.waypoints")
    wps: list[Waypoint] = []
    for i, w in enumerate(raw):
        path = f"reference.waypoints[{i}]"
        m = _mapping(w, src, path, ("t", "position"), ("yaw_deg",))
        t = _number(m["t"], src, f"{path}.t", nonneg=True)
        if wps and not t > wps[-1].t:
            raise ConfigError(src, f"{path}.t", f"times must increase ({t:g} after {wps[-1].t:g})")
        pos = _vector(m["position"], 3, src, f"{path}.position")
        yaw = _number(m["yaw_deg"], src, f"{path}.yaw_deg") if "yaw_deg" in m else None
        wps.append(Waypoint(t, pos, yaw))
    return tuple(wps)


_CONTROLLER_KEYS = (
    "horizon",
    "nodes",
    "rate",
    "perception",
    "min_visible",
    "max_visible",
    "steepness",
    "quality_decay",
    "count_model",
    "count_swing",
    "weights",
)
_WEIGHT_VECTORS = ("position", "velocity", "orientation", "angular_velocity")
_WEIGHT_SCALARS = ("thrust", "input", "vision")


def _parse_controller(value: Any, src: str) -> ControllerConfig:
    d = _mapping(value, src, "controller", (), _CONTROLLER_KEYS)
    base = ControllerConfig()
    horizon = _number(
        d.get("horizon", base.horizon), src, "controller.horizon", positive=True, hi=60.0
    )
    nodes = int(
        _number(d.get("nodes", base.nodes), src, "controller.nodes", integer=True, lo=2, hi=1000)
    )
    rate = _number(d.get("rate", base.rate), src, "controller.rate", positive=True, hi=1000.0)
    perception = _bool(d.get("perception", base.perception), src, "controller.perception")
    nmin = int(
        _number(
            d.get("min_visible", base.min_visible),
            src,
            "controller.min_visible",
            integer=True,
            nonneg=True,
        )
    )
    nmax_raw = d.get("max_visible", None)
    nmax = None
    if nmax_raw is not None:
        nmax = int(_number(nmax_raw, src, "controller.max_visible", integer=True, nonneg=True))
        if nmax < nmin:
            raise ConfigError(
                src, "controller.max_visible", f"must be >= min_visible ({nmin}), got {nmax}"
            )
    steep = _number(d.get("steepness", base.steepness), src, "controller.steepness", positive=True)
    decay = _number(
        d.get("quality_decay", base.quality_decay), src, "controller.quality_decay", positive=True
    )
    wd = _mapping(
        d.get("weights", {}), src, "controller.weights", (), _WEIGHT_VECTORS + _WEIGHT_SCALARS
    )
    bw = base.weights
    vec: dict[str, np.ndarray] = {}
    for k in _WEIGHT_VECTORS:
        path = f"controller.weights.{k}"
        raw = wd.get(k, getattr(bw, k).tolist())
        v = (
            np.full(3, _number(raw, src, path, nonneg=True))
            if isinstance(raw, (int, float)) and not isinstance(raw, bool)
            else _vector(raw, 3, src, path)
        )
        if (v < 0).any():
            raise ConfigError(src, path, "weights must be >= 0")
        vec[k] = v
    sca = {
        k: _number(wd.get(k, getattr(bw, k)), src, f"controller.weights.{k}", nonneg=True)
        for k in _WEIGHT_SCALARS
    }
    weights = ControllerWeights(**vec, **sca)
    if not horizon / nodes <= 1.0:
        raise ConfigError(src, "controller.nodes", "horizon / nodes must be at most 1 s")
    count_model = _string(
        d.get("count_model", base.count_model), src, "controller.count_model", ("margin", "sigmoid")
    )
    swing = _number(
        d.get("count_swing", base.count_swing), src, "controller.count_swing", nonneg=True, hi=10.0
    )
    return ControllerConfig(
        horizon, nodes, rate, perception, nmin, nmax, steep, decay, count_model, weights, swing
    )


def _parse_faults(value: Any, src: str, duration: float) -> FaultsConfig:
    d = _mapping(value, src, "faults", (), ("camera_dropout", "false_detections", "imu_spikes"))
    intervals: list[tuple[float, float]] = []
    for i, iv in enumerate(
        _list(d.get("camera_dropout", []), src, "faults.camera_dropout", nonempty=False)
    ):
        path = f"faults.camera_dropout[{i}]"
        a, b = _vector(iv, 2, src, path)
        if a < 0.0 or not b > a:
            raise ConfigError(
                src, path, f"expected [start, end] with 0 <= start < end, got [{a:g}, {b:g}]"
            )
        intervals.append((float(a), float(b)))
    fd = _number(d.get("false_detections", 0.0), src, "faults.false_detections", lo=0.0, hi=1.0)
    sp = _number(d.get("imu_spikes", 0.0), src, "faults.imu_spikes", lo=0.0, hi=1.0)
    return FaultsConfig(tuple(intervals), fd, sp)


# ----------------------------------------------------------------------------------------------
# Estimator settings (fields of the C++ filter's settings)

_SETTINGS_FIELDS = tuple(
    name for name in dir(_core.EskfSettings()) if not name.startswith("_") and name != "validate"
)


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
        for key, value in (overrides or {}).items():
            if key not in _SETTINGS_FIELDS:
                raise ConfigError(source, f"estimator_settings.{key}", "unknown field")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(source, f"estimator_settings.{key}", "must be a number")
            integral = isinstance(getattr(s, key), int)
            if integral and not (math.isfinite(value) and value == int(value)):
                raise ConfigError(source, f"estimator_settings.{key}", "must be an integer")
            setattr(s, key, int(value) if integral else float(value))
    try:
        s.validate()
    except ValueError as exc:  # std::invalid_argument from C++
        field, _, problem = str(exc).partition(": ")
        name = field.replace("EskfSettings", "estimator_settings")
        raise ConfigError(source, name, problem) from None
    return s
