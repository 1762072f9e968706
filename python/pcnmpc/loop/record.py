"""What a run folder records besides its log: the scenario as run (``scenario.yaml``, a file that
``pcnmpc run`` flies identically), the package ``version`` and, from a source tree, its ``revision``.
"""

from __future__ import annotations

import math
import subprocess
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..config import PlatformConfig, ScenarioConfig, load_platform, load_yaml
from ..errors import PcnmpcError
from ..io import atomic_write_text

__all__ = [
    "package_version",
    "platform_to_mapping",
    "scenario_to_mapping",
    "scenario_yaml",
    "source_revision",
    "write_record",
]

_LOOKS = {
    "down": np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "forward": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
}


def package_version() -> str:
    from .. import __version__

    return __version__


@cache
def source_revision() -> str | None:
    """``git describe --always --dirty`` of the source tree this package runs from, else None
    (an installed package has no revision)."""
    root = Path(__file__).resolve().parents[3]  # python/pcnmpc/loop -> repository root
    if not ((root / ".git").exists() and (root / "pyproject.toml").is_file()):
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "describe", "--always", "--dirty", "--tags"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _plain(value: Any) -> Any:
    """numpy values as plain YAML scalars and lists (floats keep every digit)."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    return value


def _same(a: Any, b: Any) -> bool:
    """Field-by-field equality of two loaded configurations (arrays exactly)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if hasattr(a, "__dict__") and type(a) is type(b) and not callable(a):
        da = {k: v for k, v in vars(a).items() if not k.startswith("_") and k != "source"}
        db = {k: v for k, v in vars(b).items() if not k.startswith("_") and k != "source"}
        return _same(da, db)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def platform_to_mapping(platform: PlatformConfig) -> dict[str, Any]:
    """The platform as a platform-file mapping.

    The file it was loaded from, when it still loads to the very same platform (its own words, e.g.
    ``look: down`` or ``tilt_deg``); else the derived values (directions, camera angles).
    """
    src = platform.source
    if src and Path(src).is_file():
        try:
            raw = load_yaml(src)
            if isinstance(raw, dict) and _same(load_platform(raw), platform):
                return _plain(raw)
        except PcnmpcError:
            pass
    cam = platform.camera
    camera: dict[str, Any] = {"position": _plain(cam.position)}
    look = next((k for k, R in _LOOKS.items() if np.array_equal(R, cam.R_BC)), None)
    if look is not None:
        camera["look"] = look
    else:
        camera["rpy_deg"] = _matrix_to_rpy_deg(cam.R_BC)
    camera.update(
        fov_h=float(cam.fov_h),
        resolution=[int(cam.resolution[0]), int(cam.resolution[1])],
        pixel_noise=float(cam.pixel_noise),
        rate=float(cam.rate),
    )
    return {
        "name": platform.name,
        "mass": float(platform.mass),
        "inertia": _plain(platform.inertia),
        "drag_coefficient": float(platform.drag_coefficient),
        "gravity": float(platform.gravity),
        "propellers": [
            {"position": _plain(p.position), "direction": _plain(p.direction), "spin": int(p.spin)}
            for p in platform.propellers
        ],
        "thrust": {
            "min": float(platform.thrust.min),
            "max": float(platform.thrust.max),
            "rate_min": float(platform.thrust.rate_min),
            "rate_max": float(platform.thrust.rate_max),
        },
        "motor_time_constant": float(platform.motor_time_constant),
        "camera": camera,
        "imu": {
            "rate": float(platform.imu.rate),
            "gyro_noise": float(platform.imu.gyro_noise),
            "accel_noise": float(platform.imu.accel_noise),
        },
    }


def _matrix_to_rpy_deg(R: np.ndarray) -> list[float]:
    """Inverse of ``R = Rz(y) Ry(p) Rx(r)`` (formats.md), degrees."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put the whole rotation about z into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)]


def scenario_to_mapping(sc: ScenarioConfig) -> dict[str, Any]:
    """The scenario as a self-contained scenario-file mapping (the platform inline): loading it gives
    the same scenario, field by field."""
    c = sc.controller
    w = c.weights
    out: dict[str, Any] = {
        "name": sc.name,
        "platform": platform_to_mapping(sc.platform),
        "duration": float(sc.duration),
        "seed": int(sc.seed),
        "camera_mode": sc.camera_mode,
        "estimator": sc.estimator,
        "initial": {
            "position": _plain(sc.initial_position),
            "yaw_deg": float(sc.initial_yaw_deg),
        },
        "markers": {
            "size": float(sc.markers.size),
            "family": sc.markers.family,
            "items": [
                {"id": int(m.id), "position": _plain(m.position), "rpy_deg": _plain(m.rpy_deg)}
                for m in sc.markers.items
            ],
        },
        "reference": {
            "waypoints": [
                {"t": float(wp.t), "position": _plain(wp.position)}
                | ({} if wp.yaw_deg is None else {"yaw_deg": float(wp.yaw_deg)})
                for wp in sc.waypoints
            ]
        },
        "controller": {
            "horizon": float(c.horizon),
            "nodes": int(c.nodes),
            "rate": float(c.rate),
            "perception": bool(c.perception),
            "min_visible": int(c.min_visible),
            "max_visible": None if c.max_visible is None else int(c.max_visible),
            "steepness": float(c.steepness),
            "quality_decay": float(c.quality_decay),
            "count_model": c.count_model,
            "weights": {
                "position": _plain(w.position),
                "velocity": _plain(w.velocity),
                "orientation": _plain(w.orientation),
                "angular_velocity": _plain(w.angular_velocity),
                "thrust": float(w.thrust),
                "input": float(w.input),
                "vision": float(w.vision),
            },
        },
        "estimator_settings": {
            "max_markers": int(sc.estimator_settings.max_markers),
            **_plain(dict(sc.estimator_settings.filter)),
        },
        "faults": {
            "camera_dropout": [[float(a), float(b)] for a, b in sc.faults.camera_dropout],
            "false_detections": float(sc.faults.false_detections),
            "imu_spikes": float(sc.faults.imu_spikes),
        },
    }
    return out


def scenario_yaml(sc: ScenarioConfig) -> str:
    header = (
        f"# The scenario {sc.name!r} as run (from {sc.source or 'a mapping'}), every field resolved\n"
        f"# and the platform inline: `pcnmpc run scenario.yaml` flies it again. pcnmpc {package_version()}\n"
    )
    body = yaml.safe_dump(
        scenario_to_mapping(sc), sort_keys=False, default_flow_style=None, width=100
    )
    return header + body


def write_record(sc: ScenarioConfig, out_dir: Path) -> None:
    """``scenario.yaml``, ``version`` and (from a source tree) ``revision`` into ``out_dir``."""
    atomic_write_text(out_dir / "scenario.yaml", scenario_yaml(sc))
    atomic_write_text(out_dir / "version", package_version() + "\n")
    rev = source_revision()
    if rev:
        atomic_write_text(out_dir / "revision", rev + "\n")
