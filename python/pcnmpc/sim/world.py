"""The MuJoCo world: physics, motors with first-order lag, a noisy IMU and the ground truth.

``World.step(thrust_cmd)`` advances one physics step. IMU samples are produced at the platform's rate
with the platform's white noise added by us (MuJoCo's sensor ``noise`` attribute adds none) and are
stamped with the time of the state they were computed from: after ``mj_step`` the sensor data belongs
to the state before the step.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402  (MUJOCO_GL must be set before the import)

from ..config import MarkersConfig, PlatformConfig  # noqa: E402
from ..errors import PcnmpcError  # noqa: E402
from ..rotations import yaw_quaternion  # noqa: E402
from .mjcf import CAMERA_NAME, build_mjcf  # noqa: E402

__all__ = ["ImuSample", "World", "WorldWarning"]

_log = logging.getLogger("pcnmpc.sim")
_NOISE_ROWS = 512  # IMU noise drawn ahead, rows of 6 standard normals


def _mujoco_warning(message: str) -> None:
    _log.warning("MuJoCo: %s", message)


def _route_mujoco_warnings() -> None:
    """MuJoCo's default warning handler prints and appends to ``MUJOCO_LOG.TXT`` in the working
    directory (a batch of diverging runs would litter the user's folder); ours logs instead. The
    handler is process-wide: one the user installed is kept. ``World`` turns the warning itself
    into :class:`WorldWarning` from ``data.warning``."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_mujoco_warning)


class WorldWarning(PcnmpcError):
    """MuJoCo reported a warning (instability, bad contact...) while stepping."""


@dataclass(frozen=True)
class ImuSample:
    t: float
    gyro: np.ndarray  # rad/s, body frame
    accel: np.ndarray  # specific force, m/s^2, body frame


class World:
    """A platform (and optionally the markers of a scenario) simulated in MuJoCo."""

    def __init__(
        self,
        platform: PlatformConfig,
        markers: MarkersConfig | None = None,
        *,
        timestep: float = 0.001,
        seed: int = 0,
        imu_noise: bool = True,
        initial_position: Iterable[float] = (0.0, 0.0, 1.0),
        initial_yaw_deg: float = 0.0,
    ) -> None:
        _route_mujoco_warnings()
        self.platform = platform
        self.markers = markers
        assets, bodies = "", ""
        self.marker_specs: list = []
        if markers is not None and markers.items:
            from . import markers as marker_scene

            self.marker_specs = [
                marker_scene.MarkerSpec(m.id, tuple(m.position), tuple(m.rpy_deg))
                for m in markers.items
            ]
            assets, bodies = marker_scene.mjcf_fragments(self.marker_specs, markers.size)
        self.xml = build_mjcf(
            platform,
            timestep=timestep,
            initial_position=initial_position,
            initial_yaw_deg=initial_yaw_deg,
            extra_assets=assets,
            extra_worldbody=bodies,
        )
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        if self.marker_specs:
            from . import markers as marker_scene

            marker_scene.apply_textures(self.model)
        self.data = mujoco.MjData(self.model)
        # A live view of MuJoCo's warning counters, tested after every batch of steps.
        self._warning_counts = self.data.warning.number
        self.np = platform.num_propellers
        self.timestep = timestep
        self._rng = np.random.default_rng(seed)
        self._imu_noise = imu_noise
        self._imu_period = 1.0 / platform.imu.rate
        self._gyro_adr = self.model.sensor_adr[self.model.sensor("gyro").id]
        self._accel_adr = self.model.sensor_adr[self.model.sensor("accel").id]
        # The IMU's 6 sensor values [gyro, accel] in one fancy index (a copy per sample).
        self._imu_index = np.r_[
            self._gyro_adr : self._gyro_adr + 3, self._accel_adr : self._accel_adr + 3
        ]
        self._vehicle_id = self.model.body("vehicle").id
        self._ground_id = self.model.geom("ground").id
        self.camera_id = self.model.camera(CAMERA_NAME).id
        self._lo = platform.thrust.min
        self._hi = platform.thrust.max
        self._cmd = np.zeros(self.np)
        self._imu_t: list[float] = []
        self._imu_raw: list[np.ndarray] = []
        self._next_imu = 0.0
        self._stepper = self._make_stepper()
        self.reset(position=initial_position, yaw_deg=initial_yaw_deg)

    def _make_stepper(self) -> Any:
        """The steps and the IMU in C++ (``_core.MujocoStepper``: MuJoCo's C API, the same
        operations as the Python path below), or None when this build or this MuJoCo cannot
        (the Python path then does the same)."""
        if os.environ.get("PCNMPC_PYTHON_WORLD"):
            return None
        from .. import _core

        lib = sorted(Path(mujoco.__file__).parent.glob("libmujoco.so*"))
        if not lib:
            return None
        imu = self.platform.imu
        try:
            return _core.MujocoStepper(
                str(lib[0]),
                self.model._address,
                self.data._address,
                int(self._gyro_adr),
                int(self._accel_adr),
                self._imu_period,
                bool(self._imu_noise),
                float(imu.gyro_noise),
                float(imu.accel_noise),
                float(self._lo),
                float(self._hi),
            )
        except RuntimeError as exc:  # another MuJoCo release than the headers', or none
            _log.debug("World steps in Python: %s", exc)
            return None

    # ------------------------------------------------------------------ state
    def reset(
        self,
        position: Iterable[float] = (0.0, 0.0, 1.0),
        yaw_deg: float = 0.0,
        *,
        quaternion: Iterable[float] | None = None,
        velocity: Iterable[float] | None = None,
        angular_velocity: Iterable[float] | None = None,
        thrusts: Iterable[float] | None = None,
        seed: int | None = None,
    ) -> None:
        """Put the vehicle at a pose (world velocity, body angular velocity) with given thrusts
        (default: hover thrusts), at time 0."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        q = yaw_quaternion(yaw_deg) if quaternion is None else np.asarray(list(quaternion), float)
        q = q / np.linalg.norm(q)
        d.qpos[:3] = np.asarray(list(position), dtype=float)
        d.qpos[3:7] = q
        d.qvel[:3] = 0.0 if velocity is None else np.asarray(list(velocity), dtype=float)
        d.qvel[3:6] = 0.0 if angular_velocity is None else np.asarray(list(angular_velocity), float)
        g = self.platform.hover_thrusts() if thrusts is None else np.asarray(list(thrusts), float)
        g = np.clip(g, self._lo, self._hi)
        if m.na:
            d.act[:] = g
        d.ctrl[:] = g
        self._cmd = g.copy()
        mujoco.mj_forward(m, d)
        self._imu_t, self._imu_raw = [], []
        self._next_imu = 0.0
        if self._stepper is not None:
            self._stepper.reset()
            if seed is not None:
                self._stepper.clear_noise()
            self._stepper.set_command(g)

    @property
    def steps_in_cpp(self) -> bool:
        """Whether :meth:`step` runs in C++ (``_core.MujocoStepper``; else in Python, the same)."""
        return self._stepper is not None

    @property
    def time(self) -> float:
        return float(self.data.time)

    def thrusts(self) -> np.ndarray:
        """Thrusts the motors actually produce now (after the lag), N."""
        return np.array(self.data.act if self.model.na else self.data.ctrl, dtype=float)

    def command(self) -> np.ndarray:
        if self._stepper is not None:
            return np.array(self._stepper.command)
        return self._cmd.copy()

    def state(self) -> np.ndarray:
        """Ground truth in the controller layout: [p, q (wxyz), v (world), w (body), gamma]."""
        d = self.data
        return np.concatenate((d.qpos[:7], d.qvel[:6], d.act if self.model.na else d.ctrl))

    def position(self) -> np.ndarray:
        return self.data.qpos[:3].copy()

    def quaternion(self) -> np.ndarray:
        return self.data.qpos[3:7].copy()

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and MuJoCo frame (x right, y up, looking along -z) of the onboard camera."""
        return self.data.cam_xpos[self.camera_id].copy(), self.data.cam_xmat[
            self.camera_id
        ].reshape(3, 3).copy()

    # ------------------------------------------------------------------ stepping
    def step(self, thrust_cmd: Iterable[float] | None = None, n: int = 1) -> None:
        """Advance ``n`` physics steps with the given thrust commands (clipped to the bounds;
        non-finite commands keep the previous one)."""
        cmd = None
        if thrust_cmd is not None:
            cmd = np.asarray(thrust_cmd, dtype=float).reshape(-1)
            if cmd.shape != (self.np,):
                raise ValueError(f"thrust command must have shape ({self.np},), got {cmd.shape}")
        if self._stepper is not None:
            warning, _ = self._stepper.step(cmd, n)
            if warning >= 0:
                self._raise_warning(warning)
            return
        if cmd is not None:
            cmd = np.where(np.isfinite(cmd), cmd, self._cmd)
            self._cmd = np.clip(cmd, self._lo, self._hi)
        m, d = self.model, self.data
        d.ctrl[:] = self._cmd
        step = mujoco.mj_step
        sens = d.sensordata
        imu_index = self._imu_index
        raw_t, raw = self._imu_t, self._imu_raw
        next_imu, period = self._next_imu, self._imu_period
        # The steps up to and including the next one that samples the IMU run as one mj_step
        # call: a step's sensors are those of the state it starts from, so they are read after
        # the chunk. The chunk's start times repeat MuJoCo's own sum (time += timestep).
        h = m.opt.timestep
        t = d.time
        left = n
        while left:
            k, t_before = 1, t
            while k < left and not t_before + 1e-9 >= next_imu:
                t_before += h
                k += 1
            step(m, d, k)
            left -= k
            t = d.time
            if t_before + 1e-9 >= next_imu:
                raw_t.append(t_before)
                raw.append(sens[imu_index])
                next_imu += period
                if next_imu <= t_before:  # never fall behind by more than one sample
                    next_imu = t_before + period
        self._next_imu = next_imu
        self._check_warnings()

    def step_into(self, thrust_cmd: np.ndarray, n: int, filter: Any) -> None:
        """:meth:`step`, then this batch's IMU samples into ``filter`` (a ``_core.Eskf``) in the
        same C++ call: what ``step`` and ``filter.process_imu_batch(*pop_imu_arrays())`` do.
        ``thrust_cmd``: a float array of shape (np,)."""
        st = self._stepper
        if st is None:
            self.step(thrust_cmd, n)
            t, gyro, accel = self.pop_imu_arrays()
            if len(t):
                filter.process_imu_batch(t, gyro, accel)
            return
        warning, need = st.step(thrust_cmd, n, filter)
        if need:
            self._draw_noise(need)
            st.feed(filter)
        if warning >= 0:
            self._raise_warning(warning)

    def _draw_noise(self, need: int) -> None:
        """The stepper's IMU noise drawn ahead ran out: at least ``need`` more rows, from the same
        generator stream the Python path draws at each pop."""
        self._stepper.add_noise(self._rng.normal(size=(max(need, _NOISE_ROWS), 6)))

    def pop_imu(self) -> list[ImuSample]:
        """IMU samples produced since the last call, oldest first, with the platform's noise."""
        t, gyro, accel = self.pop_imu_arrays()
        return [ImuSample(float(ti), g, a) for ti, g, a in zip(t, gyro, accel, strict=True)]

    def pop_imu_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples of :meth:`pop_imu` as arrays: times (k,), gyro (k, 3), accel (k, 3) (the same
        noise draws; one batch for the filter's ``imu_batch``)."""
        st = self._stepper
        if st is not None:
            if st.noise_needed:
                self._draw_noise(st.noise_needed)
            return st.pop()
        if not self._imu_t:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        data = np.array(self._imu_raw)
        if self._imu_noise:
            imu = self.platform.imu
            noise = self._rng.normal(size=data.shape)
            noise[:, :3] *= imu.gyro_noise
            noise[:, 3:] *= imu.accel_noise
            data += noise
        t = np.array(self._imu_t)
        self._imu_t, self._imu_raw = [], []
        return t, data[:, :3], data[:, 3:]

    def _check_warnings(self) -> None:
        if not np.count_nonzero(self._warning_counts):  # the usual case: no warning
            return
        w = self.data.warning
        for i in range(len(w)):
            if w[i].number > 0:
                self._raise_warning(i)

    def _raise_warning(self, i: int) -> None:
        name = mujoco.mjtWarning(i).name
        raise WorldWarning(f"MuJoCo warning {name} at t = {self.time:.3f} s")

    def touching_ground(self) -> bool:
        """Whether any vehicle geom is in contact with the ground plane."""
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._ground_id in (g1, g2):
                other = g2 if g1 == self._ground_id else g1
                if self.model.geom_bodyid[other] == self._vehicle_id:
                    return True
        return False
