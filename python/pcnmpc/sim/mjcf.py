"""MJCF generated from a platform file (and the markers of a scenario).

The vehicle is one free body with the platform's mass and inertia; each propeller is a ``general``
actuator on a site whose z axis is ``d_i``: force along ``d_i`` and reaction moment ``-s_i c`` per newton
(``Gt[:, i] = r_i x d_i - s_i c d_i``), with the first-order motor lag as MuJoCo filter dynamics. An IMU
site carries a gyro and an accelerometer. The onboard camera ``onboard`` is the platform's camera mount:
MuJoCo cameras look along their -z with y up, so the MuJoCo camera frame is ``R_BC diag(1, -1, -1)``.
"""

from __future__ import annotations

from collections.abc import Iterable
from xml.sax.saxutils import quoteattr

import numpy as np

from ..config import PlatformConfig
from ..rotations import yaw_quaternion

__all__ = ["CAMERA_NAME", "build_mjcf", "camera_xyaxes"]

CAMERA_NAME = "onboard"
_VEHICLE = "vehicle"


def _f(values: Iterable[float]) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def camera_xyaxes(R_BC: np.ndarray) -> np.ndarray:
    """MuJoCo ``xyaxes`` of a camera whose OpenCV frame in the body is ``R_BC``.

    MuJoCo's camera x is OpenCV's x and its y is OpenCV's -y (it looks along -z).
    """
    R = np.asarray(R_BC, dtype=float)
    return np.concatenate([R[:, 0], -R[:, 1]])


def build_mjcf(
    platform: PlatformConfig,
    *,
    timestep: float = 0.001,
    initial_position: Iterable[float] = (0.0, 0.0, 1.0),
    initial_yaw_deg: float = 0.0,
    extra_assets: str = "",
    extra_worldbody: str = "",
    ground: bool = True,
) -> str:
    """The MJCF of the vehicle (and of extra scene content), as a string.

    ``extra_assets`` and ``extra_worldbody`` are spliced in verbatim (the markers of a scenario).
    The ``hover`` keyframe holds the vehicle at ``initial_position`` with the hover thrusts.
    """
    cam = platform.camera
    J = platform.inertia
    arm = max(float(np.linalg.norm(p.position[:2])) for p in platform.propellers)
    hover = platform.hover_thrusts()
    tau = platform.motor_time_constant
    p0 = np.asarray(list(initial_position), dtype=float)
    q0 = yaw_quaternion(initial_yaw_deg)

    lines: list[str] = []
    add = lines.append
    add(f"<mujoco model={quoteattr(platform.name)}>")
    add('  <compiler angle="radian" autolimits="true"/>')
    add(f'  <option timestep="{timestep:.10g}" gravity="0 0 {-platform.gravity:.10g}"/>')
    add("  <visual>")
    # No shadows, no multisampling: they cost most of a CPU-rendered frame (design.md).
    add('    <quality shadowsize="0" offsamples="0"/>')
    add(f'    <global offwidth="{max(cam.width, 640)}" offheight="{max(cam.height, 480)}"/>')
    add('    <headlight ambient="0.55 0.55 0.55" diffuse="0.45 0.45 0.45" specular="0 0 0"/>')
    add("  </visual>")
    add("  <asset>")
    add('    <material name="body" rgba="0.2 0.2 0.25 1"/>')
    add('    <material name="prop_ccw" rgba="0.1 0.5 0.9 0.6"/>')
    add('    <material name="prop_cw" rgba="0.9 0.4 0.1 0.6"/>')
    add('    <material name="ground" rgba="0.62 0.64 0.6 1"/>')
    if extra_assets:
        add(extra_assets)
    add("  </asset>")
    add("  <worldbody>")
    if ground:
        add('    <geom name="ground" type="plane" size="100 100 0.1" material="ground"/>')
    add(f'    <body name="{_VEHICLE}" pos="{_f(p0)}" quat="{_f(q0)}">')
    add('      <freejoint name="root"/>')
    add(
        f'      <inertial pos="0 0 0" mass="{platform.mass:.10g}" '
        f'fullinertia="{_f([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])}"/>'
    )
    add(
        f'      <geom name="hull" type="box" size="{_f([0.3 * arm, 0.3 * arm, 0.03])}" material="body" mass="0"/>'
    )
    add('      <site name="imu" pos="0 0 0" size="0.01"/>')
    for i, prop in enumerate(platform.propellers):
        r, d = prop.position, prop.direction
        length = float(np.linalg.norm(r[:2]))
        if length > 1e-6:
            add(
                f'      <geom name="arm{i}" type="capsule" fromto="0 0 0 {_f(r)}" size="0.008" '
                f'material="body" mass="0"/>'
            )
        mat = "prop_ccw" if prop.spin > 0 else "prop_cw"
        add(f'      <site name="prop{i}" pos="{_f(r)}" zaxis="{_f(d)}" size="0.01"/>')
        add(
            f'      <geom name="rotor{i}" type="cylinder" pos="{_f(r + 0.02 * d)}" zaxis="{_f(d)}" '
            f'size="{0.35 * arm:.4g} 0.004" material="{mat}" mass="0" contype="0" conaffinity="0"/>'
        )
    add(
        f'      <camera name="{CAMERA_NAME}" pos="{_f(cam.position)}" '
        f'xyaxes="{_f(camera_xyaxes(cam.R_BC))}" fovy="{cam.fovy_deg:.10g}" '
        f'resolution="{cam.width} {cam.height}"/>'
    )
    add("    </body>")
    if extra_worldbody:
        add(extra_worldbody)
    add("  </worldbody>")
    add("  <actuator>")
    for i, prop in enumerate(platform.propellers):
        k = -prop.spin * platform.drag_coefficient
        dyn = f' dyntype="filter" dynprm="{tau:.10g}"' if tau > 0.0 else ""
        add(
            f'    <general name="motor{i}" site="prop{i}" gear="0 0 1 0 0 {k:.10g}"{dyn} '
            f'gaintype="fixed" gainprm="1" biastype="none" '
            f'ctrlrange="{platform.thrust.min:.10g} {platform.thrust.max:.10g}"/>'
        )
    add("  </actuator>")
    add("  <sensor>")
    add('    <gyro name="gyro" site="imu"/>')
    add('    <accelerometer name="accel" site="imu"/>')
    add("  </sensor>")
    add("  <keyframe>")
    act = f' act="{_f(hover)}"' if tau > 0.0 else ""
    add(f'    <key name="hover" qpos="{_f(np.concatenate([p0, q0]))}" ctrl="{_f(hover)}"{act}/>')
    add("  </keyframe>")
    add("</mujoco>")
    return "\n".join(lines) + "\n"
