"""The closed loop of design.md.

MuJoCo physics at 1 kHz with motor lag, IMU at its rate into the ESKF, camera at its rate (rendered or
geometric) into the same filter, controller at ``controller.rate`` from the filter's estimate and
per-marker weights, thrust commands back to the motors. Ground truth reaches the controller only with
``estimator: ground_truth``; it is used otherwise for the metrics alone.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ScenarioConfig
from ..rotations import matrix_to_quat, quat_angle_deg, quat_multiply
from ..sim.world import World, WorldWarning
from ..vision.observation import MarkerObservation
from ..vision.pose import add_frame_counts, observations_from
from .metrics import summarize, true_visible_log

__all__ = ["ClosedLoop", "RunResult"]

# Envelope outside which a run counts as crashed (besides touching the ground).
MAX_DISTANCE_M = 100.0
MAX_ESTIMATE_ERROR_M = 2.0
MAX_TILT_DEG = 89.0
WRONG_POSE_DEG = 30.0  # a mapped marker this far off in orientation sits on the wrong IPPE mode
# The crash checks' verdicts, by the name of _core.CrashReason (the C++ loop's check).
_CRASH_REASONS = {
    "ground": "touched the ground",
    "envelope": "left the envelope",
    "flipped": "flipped over",
    "diverged": "estimate diverged",
}


@dataclass
class RunResult:
    summary: dict[str, Any]
    log: dict[str, np.ndarray]
    out_dir: Path | None = None


@dataclass
class _Log:
    """Rows of named values; ``rows`` gives them by column (lists, in the order added).

    ``add`` keeps the row as it is and the columns are built when asked (the apps ask while
    flying, ``arrays`` at the end): one append per row instead of one per value."""

    _cols: dict[str, list[Any]] = field(default_factory=dict)
    _pending: list[dict[str, Any]] = field(default_factory=list)

    def add(self, **values: Any) -> None:
        self._pending.append(values)

    @property
    def rows(self) -> dict[str, list[Any]]:
        pending = self._pending
        if pending:
            self._pending = []
            keys = dict.fromkeys(pending[0])
            same = all(len(r) == len(keys) and r.keys() == keys.keys() for r in pending)
            if not same:  # rows of different keys: each column in first-seen order
                for r in pending:
                    keys.update(dict.fromkeys(r))
            for k in keys:
                col = self._cols.setdefault(k, [])
                col.extend([r[k] for r in pending] if same else [r[k] for r in pending if k in r])
        return self._cols

    def extend(self, **columns: list[Any]) -> None:
        """Rows given by column (lists of equal length), after those added so far."""
        cols = self.rows
        for k, v in columns.items():
            cols.setdefault(k, []).extend(v)

    @property
    def count(self) -> int:
        """Rows added so far."""
        return (
            len(self._cols.get("t", ())) + len(self._pending) if self._cols else len(self._pending)
        )

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, v in self.rows.items():
            try:
                out[k] = np.asarray(v)
            except ValueError:  # ragged rows
                out[k] = np.asarray(v, dtype=object)
        return out


class _CycleLog:
    """The log of :class:`pcnmpc._core.ControlCycle` (the loop's default path): the rows are
    written in C++ into a buffer allocated once; ``rows`` and ``arrays`` give what :class:`_Log`
    gives for the same cycles, the tunables' columns included (``tunables``: revision -> the
    values of :func:`_settings_in_force`, recorded whenever the loop resumes)."""

    _STATUS = {0: "success", 1: "qp_failure", 2: "non_finite", 3: "invalid_input"}  # RtiStatus

    def __init__(self, cycle: Any, tunables: dict[int, dict[str, Any]]) -> None:
        self.cycle, self.tunables = cycle, tunables

    @property
    def count(self) -> int:
        return int(self.cycle.rows)

    @property
    def rows(self) -> dict[str, list[Any]]:
        return {k: list(v) for k, v in self.arrays().items()}

    def arrays(self) -> dict[str, np.ndarray]:
        data = self.cycle.log()
        n = len(data)
        columns = self.cycle.columns
        out: dict[str, np.ndarray] = {}
        for name, off, width, shape, kind in columns:
            if name == "settings_revision":
                continue
            col = data[:, off : off + width].reshape(n, *shape)
            if kind == "int":
                col = col.astype(int)
            elif kind == "bool":
                col = col.astype(bool)
            elif kind == "status":
                col = np.asarray([self._STATUS[int(v)] for v in col])
            out[name] = np.ascontiguousarray(col)
            if name == "detected_mask":  # the Python log's order: the tunables come next
                rev = next(c[1] for c in columns if c[0] == "settings_revision")
                out.update(self._tunable_columns(data[:, rev]))
        return out

    def _tunable_columns(self, revisions: np.ndarray) -> dict[str, np.ndarray]:
        if not len(revisions):
            return {}
        latest = self.tunables[max(self.tunables)]
        rows = [self.tunables.get(int(r), latest) for r in revisions]
        out = {}
        for k in rows[0]:
            vals = [r[k] for r in rows]
            try:
                out[k] = np.asarray(vals)
            except ValueError:  # ragged rows
                out[k] = np.asarray(vals, dtype=object)
        return out


class ClosedLoop:
    """One scenario's world, camera, estimator and controller, stepped together.

    Where it runs: with the ESKF, no ``on_control`` or ``policy`` and no IMU-spike fault, the
    control cycles, crash checks and physics batches run in C++ (``_core.LoopRunner``), and so do
    the geometric camera's frames unless an ``on_camera`` callback, the false-detection fault or a
    calibrated pixel-noise table needs them in Python (the rendered camera's frames always are;
    its pieces are C++ calls too). Callbacks may be set or cleared between two ``step`` calls;
    every path flies the same run bit for bit for the same seed (the noise is drawn from the same
    generators in the same order).

    Args:
        scenario: a validated scenario (see :func:`pcnmpc.config.load_scenario`).
        camera_mode: override of ``scenario.camera_mode``.
        perception: override of ``controller.perception`` (False: the baseline).
        on_control: called as ``on_control(loop, t)`` before every controller cycle; change weights,
            ``n_min`` or markers of ``loop.controller`` there (interactive tuning).
        on_camera: called as ``on_camera(loop, t, observations)`` after every camera frame that was
            not dropped (recorders: the rendered image is ``loop.camera.last_image``).
        policy: called as ``policy(loop, t, x_est)`` at every control cycle instead of the N-MPC;
            returns the thrust command (np,), which is clipped to the thrust bounds. The markers and
            the reference still reach ``loop.controller`` (a policy may use it). Default: the N-MPC.
        detector: the rendered camera's AprilTag settings
            (:class:`pcnmpc.vision.DetectorSettings`; ``full_frame_every=1``: the whole image at
            every frame, no regions of interest). Default: its defaults.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        *,
        camera_mode: str | None = None,
        perception: bool | None = None,
        on_control: Callable[[ClosedLoop, float], None] | None = None,
        on_camera: Callable[[ClosedLoop, float, list[MarkerObservation]], None] | None = None,
        policy: Callable[[ClosedLoop, float, np.ndarray], np.ndarray] | None = None,
        detector: Any = None,
    ) -> None:
        if camera_mode is not None:
            scenario = scenario.with_changes(camera_mode=camera_mode)
        if perception is not None:
            scenario = scenario.with_controller(perception=perception)
        self.scenario = sc = scenario
        self.platform = plat = sc.platform
        self.on_control = on_control
        self.on_camera = on_camera
        self.policy = policy
        self.detector_settings = detector
        self.rng = np.random.default_rng(sc.seed)
        self.world = World(
            plat,
            sc.markers,
            seed=int(self.rng.integers(2**31)),
            initial_position=sc.initial_position,
            initial_yaw_deg=sc.initial_yaw_deg,
        )
        self.dt = self.world.timestep
        self.marker_positions_true = sc.markers.positions()
        self.marker_ids_true = np.array(sc.markers.ids, dtype=int)
        self._marker_index = {int(i): k for k, i in enumerate(self.marker_ids_true)}
        self.camera = self._make_camera()
        self.estimator = self._make_estimator()
        from ..control.controller import Controller
        from ..control.reference import WaypointTrajectory

        self.reference = WaypointTrajectory.from_waypoints(sc.waypoints)
        # The controller knows as many markers as the filter can hold.
        self.controller = Controller(
            plat,
            sc.controller,
            max_markers=sc.estimator_settings.max_markers,
            marker_size=sc.markers.size,
        )
        self.controller.count_model = sc.controller.count_model
        self.controller.swing = sc.controller.count_swing
        self.controller.set_reference_function(self.reference)
        self.ctrl_every = max(1, round(1.0 / (sc.controller.rate * self.dt)))
        self.cam_period = 1.0 / plat.camera.rate
        self._next_cam = 0.0
        self._last_seen: dict[int, float] = {}
        self._detected: set[int] = set()  # ids detected in the latest camera frame
        self.counters = {
            "camera_frames": 0,
            "camera_dropped_frames": 0,
            "detections": 0,
            "false_detections_injected": 0,
            "imu_spikes_injected": 0,
        }
        self.log = _Log()
        self.detections = _Log()  # one row per accepted observation: t, id, corners (MCAP export)
        self._frames = _Log()  # camera-frame samples (their own time base)
        # Orientation error (deg) of each marker the filter maps, when it first appears.
        self._mapped_error_deg: dict[int, float] = {}
        self._true_quat = {m.id: matrix_to_quat(m.rotation) for m in sc.markers.items}
        self._steps = 0
        self.crashed = False
        self.crash_reason = ""
        self.stopped_early = False
        cam = plat.camera
        self._vis_args = (cam.position, cam.R_BC, cam.tan_half_h, cam.tan_half_v)
        self._detected_mask = np.zeros(len(self.marker_ids_true), dtype=bool)
        self._tunables: dict[int, dict[str, Any]] = {}
        self._last_obs: list[MarkerObservation] = []
        self._fused_frame: tuple[float, np.ndarray, np.ndarray] | None = None
        self._fusion = self._make_fusion()
        self._cycle = self._make_cycle()
        if self._cycle is not None:
            self.log = _CycleLog(self._cycle, self._tunables)  # type: ignore[assignment]
        self._runner = self._make_runner()

    # ---------------------------------------------------------------- construction
    def _make_camera(self) -> Any:
        from .. import vision as cam

        sc = self.scenario
        if sc.camera_mode == "rendered":
            return cam.RenderedCamera(
                self.world.model,
                self.world.data,
                params=self.platform.camera,
                size=sc.markers.size,
                known_ids=sc.markers.ids,
                detector=self.detector_settings,
                sensor=self.platform.camera.sensor,
                rng=np.random.default_rng(int(self.rng.integers(2**31))),
            )
        return cam.GeometricCamera(
            self.platform.camera,
            self.world.marker_specs,
            sc.markers.size,
            np.random.default_rng(int(self.rng.integers(2**31))),
        )

    def _make_fusion(self) -> Any:
        """The geometric camera's frames straight into the filter (``_core.FrameFusion``), when
        the filter is the ESKF and the pose path the C++ one; None: the Python path."""
        from ..vision import GeometricCamera

        if (
            self.estimator is None
            or not isinstance(self.camera, GeometricCamera)
            or self.camera.estimator.backend != "cpp"
        ):
            return None
        from .. import _core

        return _core.FrameFusion(max(1, len(self.marker_ids_true)))

    @property
    def last_observations(self) -> list[MarkerObservation]:
        """The observations of the latest camera frame (built on first access after a frame
        that went straight into the filter)."""
        if self._fused_frame is not None:
            t, ids, C = self._fused_frame
            res = self._fusion.estimates(len(ids))
            self._last_obs = [o for o in observations_from(t, ids, C, res)[0] if o is not None]
            self._fused_frame = None
        return self._last_obs

    @last_observations.setter
    def last_observations(self, obs: list[MarkerObservation]) -> None:
        self._last_obs, self._fused_frame = obs, None

    def _make_cycle(self) -> Any:
        """The default loop's control cycle in one C++ call (``_core.ControlCycle``): with the
        filter, the N-MPC and the scenario's waypoints, when no callback or policy runs inside
        the cycle. None: the Python path (:meth:`_control`)."""
        if self.estimator is None or self.on_control is not None or self.policy is not None:
            return None
        from .. import _core

        ctl, ref = self.controller, self.reference
        return _core.ControlCycle(
            self.estimator.core,
            ctl.core,
            ref.times,
            ref._y,
            ref._v,
            ctl._hover,
            self.marker_ids_true.astype(np.int32),
            ctl.count_model == "margin",
            self.n_steps // self.ctrl_every + 2,
        )

    def _make_runner(self) -> Any:
        """The default loop's events in C++ (``_core.LoopRunner``: the crash check, the control
        cycle and the physics batches, the same values as :meth:`_advance`'s Python path), when
        the control cycle is in C++, the world steps in C++ and no fault draws at every IMU
        sample. The geometric camera's frames run in it too when they can go straight into the
        filter with the one sigma_c (:attr:`_runner_frames`; callbacks and the false-detection
        fault keep them in Python); any other frame is taken by :meth:`_camera_frame` when the
        runner stops for it. None: the Python path."""
        sc, cam, w = self.scenario, self.camera, self.world
        if self._cycle is None or not w.steps_in_cpp or sc.faults.imu_spikes > 0.0:
            return None
        from .. import _core

        geometric = self._fusion is not None and cam.estimator.noise_table is None
        self._runner_frames = geometric and sc.faults.false_detections <= 0.0
        est = cam.estimator if geometric else None
        none3, none9 = np.zeros((0, 3)), np.zeros((0, 9))
        ids = np.asarray(cam._ids if geometric else [], dtype=np.int32)
        return _core.LoopRunner(
            w._stepper,
            self.estimator.core,
            self._cycle,
            self._fusion if geometric else None,
            est._core if geometric else None,
            cam._geom if geometric else None,
            ctrl_every=self.ctrl_every,
            timestep=self.dt,
            cam_period=self.cam_period,
            max_distance=MAX_DISTANCE_M,
            max_tilt_deg=MAX_TILT_DEG,
            max_estimate_error=MAX_ESTIMATE_ERROR_M,
            ground_geom=int(w._ground_id),
            vehicle_body=int(w._vehicle_id),
            pixel_noise=cam._noise if geometric else 0.0,
            sigma_c=est._sigma if geometric else 0.0,
            marker_size=est.size if geometric else sc.markers.size,
            gates=cam._gates if geometric else _core.VisibilityGates(),
            p_WM=cam._P if geometric else none3,
            R_WM=cam._R9 if geometric else none9,
            ids=ids,
            mask_slot=np.array([self._marker_index.get(i, -1) for i in ids.tolist()], np.int32),
            dropouts=[tuple(map(float, d)) for d in sc.faults.camera_dropout],
            frames_hint=int(sc.duration / self.cam_period) + 2,
            slots=len(self.marker_ids_true),
        )

    def _leave_cycle(self) -> None:
        """To the Python path from here on (a callback or policy was set on a running loop): the
        rows logged so far move to the Python log, and the controller gets the cycle's state."""
        cycle, self._cycle = self._cycle, None
        arrays = self.log.arrays()
        self.log = _Log()
        for k, v in arrays.items():
            self.log._cols[k] = list(v)
        self._sync_controller(cycle)

    def _sync_controller(self, cycle: Any) -> None:
        """What ``Controller.step`` would have left in the Python controller."""
        t = cycle.last_time
        if math.isfinite(t):
            self.controller._t_prev = self.controller._t_plan = t
        self.controller._stats = None

    def _make_estimator(self) -> Any:
        if self.scenario.estimator == "ground_truth":
            return None
        from ..estimation.eskf import Estimator

        es = self.scenario.estimator_settings
        est = Estimator.from_platform(
            self.platform, max_markers=es.max_markers, settings=dict(es.filter)
        )
        s = self.world.state()
        est.reset(0.0, s[0:3], s[3:7])
        return est

    # ---------------------------------------------------------------- one physics step
    def _feed_imu(self) -> None:
        faults = self.scenario.faults
        if faults.imu_spikes <= 0.0:  # no per-sample fault draws: one call per physics batch
            t, gyro, accel = self.world.pop_imu_arrays()
            if self.estimator is not None and len(t):
                self.estimator.imu_batch(t, gyro, accel)
            return
        for smp in self.world.pop_imu():
            gyro, accel = smp.gyro, smp.accel
            if faults.imu_spikes > 0.0 and self.rng.random() < faults.imu_spikes:
                gyro, accel = gyro.copy(), accel.copy()
                axis = int(self.rng.integers(3))
                if self.rng.random() < 0.5:
                    gyro[axis] += self.rng.choice([-1.0, 1.0]) * 20.0
                else:
                    accel[axis] += self.rng.choice([-1.0, 1.0]) * 80.0
                self.counters["imu_spikes_injected"] += 1
            if self.estimator is not None:
                self.estimator.imu(smp.t, gyro, accel)

    def _camera_frame(self, t: float) -> None:
        sc = self.scenario
        self.counters["camera_frames"] += 1
        self.last_frame_time, self.last_observations = t, []  # what the camera saw (the apps)
        s = self.world.state()
        # The true pose at every frame: the visible count is judged at the frames too.
        self._frames.add(frame_t=t, frame_p_true=s[0:3], frame_q_true=s[3:7])
        if any(a <= t < b for a, b in sc.faults.camera_dropout):
            self.counters["camera_dropped_frames"] += 1
            self._detected = set()
            self._detected_mask[:] = False
            return
        if (
            self._fusion is not None
            and self.on_camera is None
            and sc.faults.false_detections <= 0.0
        ):
            self._fused_camera_frame(t, s)
            return
        obs = self.camera.observe(t, s[0:3], s[3:7], self._predicted_markers())
        self.last_observations = obs
        if sc.faults.false_detections > 0.0 and self.rng.random() < sc.faults.false_detections:
            fake = self._false_detection(t, obs)
            if fake is not None:
                obs = [*obs, fake]
                self.counters["false_detections_injected"] += 1
        self._record_detections(t, [o.id for o in obs], [o.corners for o in obs])
        if self.estimator is not None and obs:
            self.estimator.markers(t, obs)
        if self.on_camera is not None:
            self.on_camera(self, t, obs)

    def _fused_camera_frame(self, t: float, s: np.ndarray) -> None:
        """:meth:`_camera_frame`'s observation and filter steps in one C++ call (the same values,
        the same log rows; see :meth:`GeometricCamera.fuse`)."""
        ids, C, reject = self.camera.fuse(t, s[0:3], s[3:7], self.estimator.core, self._fusion)
        self._fused_frame = (t, ids, C)
        kept = reject == 0
        self._record_detections(t, ids[kept].tolist(), C[kept])

    def _record_detections(self, t: float, ids: list[int], corners: Any) -> None:
        """A frame's accepted detections (ids, corners (4, 2) each, in frame order): counters,
        the detected set and mask the controller reads, the last sightings, the detection log."""
        self.counters["detections"] += len(ids)
        self._detected = set(ids)
        mask, index = self._detected_mask, self._marker_index
        mask[:] = False
        add = self.detections.add
        for i, c in zip(ids, corners, strict=True):
            if i in index:
                mask[index[i]] = True
            self._last_seen[i] = t
            add(det_t=t, det_id=i, det_corners=c)

    def _predicted_markers(self) -> dict[int, tuple[np.ndarray, ...]] | None:
        """Poses of the mapped markers in the body frame with their predictive covariance
        ``H P H^T``, from the filter (never the truth): the pose path weighs the two IPPE modes
        of small or distant tags by them."""
        est = self.estimator
        if est is None or len(est.marker_ids()) == 0:
            return None
        return est.predicted_markers()

    def _false_detection(self, t: float, obs: list[MarkerObservation]) -> MarkerObservation | None:
        """A lie of the detector: a known id with a wrong pose, or a wrong id."""
        template = obs[0] if obs else None
        if template is None:
            return None
        if self.rng.random() < 0.5:
            # Wrong pose for a known id: displaced by 0.3-0.8 m and rotated by 20-60 degrees.
            d = self.rng.normal(size=3)
            d *= self.rng.uniform(0.3, 0.8) / np.linalg.norm(d)
            axis = self.rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            ang = math.radians(self.rng.uniform(20.0, 60.0))
            dq = np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * axis])
            q = quat_multiply(template.q_B, dq)
            return MarkerObservation(
                template.id, t, template.p_B + d, q, template.cov, template.corners, 0.0
            )
        # Wrong id: an id that is not in the scene, at the pose of a real marker.
        unused = sorted(set(range(587)) - set(self.marker_ids_true.tolist()))
        fake_id = int(self.rng.choice(unused[:200]))
        return MarkerObservation(
            fake_id, t, template.p_B, template.q_B, template.cov, template.corners, 0.0
        )

    # ---------------------------------------------------------------- controller cycle
    def _estimate_std(self, snap: Any) -> tuple[np.ndarray, np.ndarray]:
        """The filter's standard deviations of position (m, world axes) and of the attitude error
        (deg, body axes: dtheta = Log(q_est^-1 q), the local perturbation); zeros with ground truth.
        ``snap``: the cycle's :meth:`Estimator.snapshot` (None with ground truth)."""
        if snap is None:
            return np.zeros(3), np.zeros(3)
        d = snap.body_std
        return d[:3], np.degrees(d[3:6])

    def _estimate(
        self, snap: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(state 13, marker ids, world positions, weights, covariance traces) for the controller,
        from ``snap`` (the cycle's :meth:`Estimator.snapshot`, None with ground truth).

        With the ESKF the controller gets the traces and computes lambda_i = exp(-mu tr P_i) (eq. 17)
        itself, so a live change of ``quality_decay`` acts at once.
        """
        if snap is None:
            s = self.world.state()[:13]
            t = self.world.time
            ids = np.array(sorted(self._last_seen), dtype=int)
            idx = [int(np.flatnonzero(self.marker_ids_true == i)[0]) for i in ids]
            pos = self.marker_positions_true[idx].reshape(-1, 3)
            # Ground truth has no covariance: a marker keeps full weight while it is seen, and the
            # weight decays over a second once it is lost (as the filter's does).
            age = np.array([t - self._last_seen[i] for i in ids])
            w = np.exp(-np.maximum(age - 0.1, 0.0) * 3.0)
            return s, ids, pos, w, None
        ids = snap.marker_ids
        if len(ids) > len(self._mapped_error_deg):
            self._note_mapped(ids, snap.marker_quaternions)
        traces = snap.marker_traces
        mu = self.controller.quality_decay
        return snap.state, ids, snap.marker_positions, np.exp(-mu * traces), traces

    def _control_cycle(self, t: float) -> np.ndarray:
        """:meth:`_control` in one C++ call (the same values; see ``_core.ControlCycle``)."""
        cmd = self._cycle.run(t, self.world.state(), self._detected_mask)
        est = self.estimator.core
        if est.num_markers > len(self._mapped_error_deg):  # as _estimate does, at the same cycle
            self._note_mapped(est.marker_ids(), est.marker_quaternions())
        return cmd

    def _note_mapped(self, ids: np.ndarray, quats: np.ndarray) -> None:
        """The orientation error (deg) of each marker the filter maps, when it first appears."""
        for i, q in zip(ids, quats, strict=True):
            if int(i) not in self._mapped_error_deg and int(i) in self._true_quat:
                err = float(quat_angle_deg(q, self._true_quat[int(i)])[0])
                self._mapped_error_deg[int(i)] = err

    def _control(self, t: float) -> np.ndarray:
        if self.on_control is not None:
            self.on_control(self, t)
        # The filter's values of this cycle in one call (nothing updates the filter until the
        # physics resumes).
        snap = None if self.estimator is None else self.estimator.snapshot()
        x_est, ids, pos, weights, traces = self._estimate(snap)
        ctl = self.controller
        cap = self.scenario.estimator_settings.max_markers
        if len(ids) > cap:  # ground truth knows every marker seen: keep the best-weighted ones
            keep = np.sort(np.argsort(-weights, kind="stable")[:cap])
            ids, pos, weights = ids[keep], pos[keep], weights[keep]
            traces = None if traces is None else traces[keep]
        if traces is not None:
            ctl.set_markers(pos, traces=traces)
        else:
            ctl.set_markers(pos, lambdas=weights)
        # The thrusts are not measured: the controller uses its last command (the paper's choice).
        if self.policy is None:
            cmd = ctl.step(t, x_est)
        else:
            th = self.platform.thrust
            cmd = np.clip(np.asarray(self.policy(self, t, x_est), dtype=float), th.min, th.max)
        st = ctl.stats
        s = self.world.state()
        p_std, theta_std = self._estimate_std(snap)
        detected = np.zeros(len(self.marker_ids_true), dtype=bool)  # np.isin without its sort
        index = self._marker_index
        for i in self._detected:
            if i in index:
                detected[index[i]] = True
        self.log.add(
            t=t,
            p_true=s[0:3],
            q_true=s[3:7],
            v_true=s[7:10],
            w_true=s[10:13],
            thrust_true=s[13:],
            p_est=x_est[0:3],
            p_est_std=_rms3(p_std),
            p_est_std_xyz=p_std,
            theta_est_std_deg=theta_std,
            q_est=x_est[3:7],
            v_est=x_est[7:10],
            w_est=x_est[10:13],
            thrust_cmd=cmd,
            input=ctl.input,
            markers_known=len(ids),
            marker_weights=self._per_marker(weights, ids),
            qp_ok=bool(st.ok),
            qp_status=str(st.status),
            qp_iterations=int(st.qp_iterations),
            fallback=bool(st.fallback),
            solve_us=float(st.prepare_us + st.feedback_us),
            prepare_us=float(st.prepare_us),
            feedback_us=float(st.feedback_us),
            slack=float(st.slack_max),
            count_slack=float(st.count_slack_max),
            visible_predicted_min=float(st.visible_predicted_min),
            detected_mask=detected,
            **self._settings_in_force(ctl),
            **self._map_and_plan(snap),
        )
        return cmd

    def _rows_of(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k, rows): the entries of ``ids`` that are scenario markers and their rows in the
        scenario's order; cached for the last id list (it changes only when the map grows)."""
        key = ids.tobytes()
        cached = getattr(self, "_rows_cache", None)
        if cached is not None and cached[0] == key:
            return cached[1], cached[2]
        index = self._marker_index
        pairs = [(k, index[int(i)]) for k, i in enumerate(ids) if int(i) in index]
        src = np.array([k for k, _ in pairs], dtype=np.intp)
        dst = np.array([r for _, r in pairs], dtype=np.intp)
        self._rows_cache = (key, src, dst)
        return src, dst

    def _map_and_plan(self, snap: Any) -> dict[str, np.ndarray]:
        """The filter's marker map (NaN where a marker is not mapped) and the planned positions;
        ``snap``: the cycle's :meth:`Estimator.snapshot` (None with ground truth: no map)."""
        m = len(self.marker_ids_true)
        p_map, q_map = np.full((m, 3), np.nan), np.full((m, 4), np.nan)
        if snap is not None:
            src, dst = self._rows_of(snap.marker_ids)
            if len(src):
                p_map[dst] = snap.marker_positions[src]
                q_map[dst] = snap.marker_quaternions[src]
        return {
            "marker_p_est": p_map,
            "marker_q_est": q_map,
            "plan_p": self.controller.predicted_states()[:, 0:3],
        }

    def _settings_in_force(self, ctl: Any) -> dict[str, Any]:
        """The controller's tunables for the log row, rebuilt only after a settings write."""
        rev = ctl.core.settings_revision
        cached = getattr(self, "_tunables_cache", None)
        if cached is None or cached[0] != rev:
            cached = self._tunables_cache = (rev, _settings_in_force(ctl))
        return cached[1]

    def _per_marker(self, values: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Per-marker values in the scenario's marker order (0 for markers not in ``ids``)."""
        out = np.zeros(len(self.marker_ids_true))
        if len(ids):
            src, dst = self._rows_of(np.asarray(ids))
            out[dst] = np.asarray(values)[src]
        return out

    def _check_crash(self) -> None:
        # Scalar arithmetic on the few numbers it needs: numpy's per-call overhead on 3-vectors
        # was most of this check's cost (it runs every control cycle).
        d = self.world.data
        pose = d.qpos[:7].tolist()
        x, y, z, qw, qx, qy, qz = pose
        thrusts = d.act if self.world.model.na else d.ctrl
        finite = all(map(math.isfinite, pose + d.qvel[:6].tolist() + thrusts.tolist()))
        reason = ""
        if self.world.touching_ground():
            reason = _CRASH_REASONS["ground"]
        elif not finite or math.sqrt(x * x + y * y + z * z) > MAX_DISTANCE_M:
            reason = _CRASH_REASONS["envelope"]
        elif _tilt_deg_wxyz(qw, qx, qy, qz) > MAX_TILT_DEG:
            reason = _CRASH_REASONS["flipped"]
        elif self.estimator is not None:
            ex, ey, ez = self.estimator.state()[:3].tolist()
            ex, ey, ez = ex - x, ey - y, ez - z
            err = math.sqrt(ex * ex + ey * ey + ez * ez)
            if not math.isfinite(err) or err > MAX_ESTIMATE_ERROR_M:
                reason = _CRASH_REASONS["diverged"]
        if reason:
            self.crashed = True
            self.crash_reason = reason

    # ---------------------------------------------------------------- stepping API
    # ``step(dt)`` / ``paused`` / ``reset()``: the one loop, used by ``run()`` as well as by the
    # tuning app and by scripts or a REPL. Everything below is driven by ``_advance``.
    #
    #   loop = ClosedLoop(load_scenario("examples/fig2_lower.yaml"))
    #   loop.step()            # exactly one control cycle (controller, then physics and sensors)
    #   loop.step(0.5)         # the control cycles due in the next 0.5 s of simulated time
    #   loop.controller.weights.vision = 10.0   # takes effect at the next cycle
    #   loop.paused = True     # step(dt) now holds the time; step() still runs one cycle
    #   loop.reset()           # t = 0, same seed: the first run again
    #   result = loop.run()    # the rest of the scenario, then summary and log

    @property
    def n_steps(self) -> int:
        """Physics steps of the whole scenario (``duration / timestep``)."""
        return int(round(self.scenario.duration / self.dt))

    @property
    def control_period(self) -> float:
        """Simulated time of one control cycle, s."""
        return self.ctrl_every * self.dt

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self.world.time

    @property
    def cycles(self) -> int:
        """Control cycles run so far (rows of the log)."""
        return self.log.count

    @property
    def done(self) -> bool:
        """The scenario's duration is reached or the vehicle crashed: ``step`` does nothing more."""
        return self.crashed or self._steps >= self.n_steps

    @property
    def paused(self) -> bool:
        """While True, ``step(dt)`` holds the simulated time (a paced driver's clock stops);
        ``step()`` without ``dt`` still runs one cycle. ``run()`` is not paced and ignores it."""
        return getattr(self, "_paused", False)

    @paused.setter
    def paused(self, value: bool) -> None:
        self._paused = bool(value)

    def step(self, dt: float | None = None) -> int:
        """Advance the closed loop; returns the number of control cycles run.

        ``dt=None``: exactly one control cycle (the controller at the current time, then the
        physics, IMU and camera up to the next controller tick), paused or not. ``dt`` in seconds:
        the control cycles that fall due in ``dt`` of simulated time; a remainder shorter than a
        cycle is carried over to the next call, so a driver can pass wall-clock intervals (times a
        speed factor). Cycles always run whole and in order, so any sequence of calls flies
        exactly what ``run()`` flies. Settings changed between two calls (directly on
        ``controller`` or in ``on_control``) act at the next cycle. Nothing happens once ``done``.
        """
        if dt is None:
            cycles = 1
        else:
            if not math.isfinite(dt) or dt < 0.0:
                raise ValueError(f"step: dt must be finite and >= 0, got {dt}")
            if self.paused:
                return 0
            self._step_carry = getattr(self, "_step_carry", 0.0) + dt
            cycles = int(math.floor(self._step_carry / self.control_period + 1e-9))
            self._step_carry = max(0.0, self._step_carry - cycles * self.control_period)
        before = self.cycles
        if cycles > 0 and not self.done:
            # Cycle boundaries are controller ticks: a multiple of ctrl_every physics steps.
            start = self._steps - self._steps % self.ctrl_every
            self._advance(start + cycles * self.ctrl_every)
        return self.cycles - before

    def reset(self, scenario: ScenarioConfig | None = None) -> None:
        """Back to t = 0 with the same seed: world, camera, filter, controller and log built anew
        from ``scenario`` (default: this loop's, with its overrides), exactly as a new
        ``ClosedLoop`` would be. The callbacks (``on_control``, ``on_camera``, ``policy``), the
        detector settings and ``paused`` are kept."""
        paused = self.paused
        callbacks = {k: getattr(self, k, None) for k in ("on_control", "on_camera", "policy")}
        callbacks["detector"] = getattr(self, "detector_settings", None)
        close = getattr(self.camera, "close", None)
        if close is not None:
            close()  # the rendered camera's GL context
        scenario = scenario or self.scenario
        # The same constructor on a cleared object, so a reset loop cannot drift from a new one.
        self.__dict__.clear()
        self.__init__(scenario, **callbacks)  # type: ignore[misc]
        self.paused = paused

    def _advance(self, target_steps: int) -> None:
        """Physics, sensors and controller cycles up to ``target_steps`` physics steps (at most
        the scenario's end), or until a crash. The only stepping loop (``run`` and ``step``)."""
        target = min(int(target_steps), self.n_steps)
        wall0 = time.perf_counter()
        bar = getattr(self, "_bar", None)
        cmd = getattr(self, "_cmd", None)
        if cmd is None:
            cmd = self.world.command()
        if self._cycle is not None and (self.on_control is not None or self.policy is not None):
            self._leave_cycle()
        cycle = self._cycle
        if cycle is not None:  # settings are written only between two resumes here
            ctl = self.controller
            self._tunables.setdefault(ctl.core.settings_revision, _settings_in_force(ctl))
        if self._runner is not None:
            use = cycle is not None and self.world.steps_in_cpp
            cpp_frames = (
                use and self._runner_frames and self.on_camera is None and self._fusion is not None
            )
            if not cpp_frames and self._runner.frames_in_cpp:
                # Frames in Python from here: the normals the C++ loop drew ahead come first.
                self.camera.hand_back_normals(self._runner.take_camera_noise())
            if use:
                self._advance_in_cpp(target, bar, wall0, cpp_frames)
                return
        control = self._control if cycle is None else self._control_cycle
        into = None  # the filter the world's C++ stepper feeds, or None: _feed_imu does
        if (
            self.estimator is not None
            and self.world.steps_in_cpp
            and self.scenario.faults.imu_spikes <= 0.0
        ):
            into = self.estimator.core
        try:
            while self._steps < target:
                if self._steps % self.ctrl_every == 0:
                    if self._steps:
                        self._check_crash()
                        if self.crashed:
                            break
                    cmd = control(self.world.time)
                    if bar is not None and self._steps % (10 * self.ctrl_every) == 0:
                        bar.update(round(10 * self.ctrl_every * self.dt, 6))
                # Step in one go up to the next event: a controller tick or a camera frame.
                to_ctrl = self.ctrl_every - self._steps % self.ctrl_every
                to_cam = max(1, math.ceil((self._next_cam - self.world.time) / self.dt - 1e-6))
                n = min(to_ctrl, to_cam, target - self._steps)
                if into is not None:  # the steps and the IMU batch into the filter in one call
                    self.world.step_into(cmd, n, into)
                else:
                    self.world.step(cmd, n)
                    self._feed_imu()
                self._steps += n
                t = self.world.time
                if t + 1e-9 >= self._next_cam:
                    self._camera_frame(t)
                    self._next_cam += self.cam_period
        except WorldWarning as exc:
            self.crashed, self.crash_reason = True, str(exc)
        finally:
            if cycle is not None:
                self._sync_controller(cycle)
            self._cmd = cmd
            self.wall_time_s = getattr(self, "wall_time_s", 0.0) + time.perf_counter() - wall0
            self._completed = self._steps >= self.n_steps and not self.crashed

    def _advance_in_cpp(self, target: int, bar: Any, wall0: float, cpp_frames: bool) -> None:
        """:meth:`_advance` in ``_core.LoopRunner`` (the same events, values and logs): Python
        draws the noise, notes the markers' first mappings, takes the camera frames that are not
        in C++ (``cpp_frames`` False) and the logs."""
        from .. import _core

        E = _core.LoopEvent
        r, cam, world = self._runner, self.camera, self.world
        if cpp_frames:
            ahead = cam.take_normals_ahead()
            if ahead is not None:
                r.add_camera_noise(ahead)
        r.detected = self._detected_mask
        r.start(self._steps, self._next_cam, len(self._mapped_error_deg), cpp_frames)
        # Progress: 10 control cycles per call (the Python path's bar steps).
        chunk = 10 * self.ctrl_every if bar is not None else target
        try:
            while r.steps < target:
                stop = min(target, (r.steps // chunk + 1) * chunk)
                before = r.steps
                ev = r.advance(stop)
                while ev != E.done:
                    if ev == E.frame:
                        self._steps = r.steps
                        self._camera_frame(world.time)
                        r.detected = self._detected_mask
                    elif ev == E.imu_noise:
                        world._draw_noise(world._stepper.noise_needed)
                    elif ev == E.camera_noise:
                        r.add_camera_noise(
                            cam.rng.standard_normal(max(r.camera_noise_needed, 4096))
                        )
                    elif ev == E.mapped:
                        est = self.estimator.core
                        self._note_mapped(est.marker_ids(), est.marker_quaternions())
                        r.set_mapped(len(self._mapped_error_deg))
                    elif ev == E.crashed:
                        self.crashed, self.crash_reason = True, _CRASH_REASONS[r.crash_reason.name]
                        return
                    else:  # E.warning: the steps of that batch do not count, as in Python
                        world._raise_warning(r.warning)
                    ev = r.advance(stop)
                if bar is not None:
                    bar.update(round((r.steps - before) * self.dt, 6))
        except WorldWarning as exc:
            self.crashed, self.crash_reason = True, str(exc)
        finally:
            self._steps, self._next_cam = r.steps, r.next_cam
            self._take_runner_logs(r)
            self._sync_controller(self._cycle)
            self._cmd = world.command()
            self.wall_time_s = getattr(self, "wall_time_s", 0.0) + time.perf_counter() - wall0
            self._completed = self._steps >= self.n_steps and not self.crashed

    def _take_runner_logs(self, r: Any) -> None:
        """The C++ loop's frames, detections and counters into the loop's and the camera's."""
        last = r.last_frame()
        frames, dets = r.take_logs()
        c = r.take_counters()
        self.counters["camera_frames"] += c["frames"]
        self.counters["camera_dropped_frames"] += c["dropped"]
        self.counters["detections"] += len(dets)
        if len(frames):
            self._frames.extend(
                frame_t=frames[:, 0].tolist(),
                frame_p_true=list(frames[:, 1:4]),
                frame_q_true=list(frames[:, 4:8]),
            )
        if len(dets):
            ts, ids = dets[:, 0].tolist(), dets[:, 1].astype(int).tolist()
            self.detections.extend(
                det_t=ts, det_id=ids, det_corners=list(dets[:, 2:].reshape(-1, 4, 2))
            )
            seen = self._last_seen
            for t, i in zip(ts, ids, strict=True):
                seen[i] = t
        st = self.camera.stats
        st.frames += c["camera_frames"]
        add_frame_counts(st, c["rejected"], c["ambiguous"], c["observations"])
        self._detected_mask[:] = r.detected
        if last is not None:
            t, dropped, ids, C, reject, detect_ms, pose_ms = last
            self.last_frame_time, self.last_observations = t, []
            if dropped:
                self._detected = set()
            else:
                self._fused_frame = (t, ids, C)
                self._detected = set(ids[reject == 0].tolist())
                st.render_ms, st.detect_ms = 0.0, detect_ms
                st.pose_ms, st.total_ms = pose_ms, detect_ms + pose_ms

    # ---------------------------------------------------------------- the loop
    def run(self, progress: bool = False) -> RunResult:
        """Run to the scenario's duration (or until a crash or Ctrl-C); returns summary and log.

        Continues from where ``step`` left the loop (from the start on a new or reset loop)."""
        self._bar = _progress(self.n_steps * self.dt, self.scenario.name) if progress else None
        try:
            self._advance(self.n_steps)
        except KeyboardInterrupt:
            self.stopped_early = True
            raise
        finally:
            if self._bar is not None:
                self._bar.close()
            self._bar = None
        return self.result()

    def result(self) -> RunResult:
        sc = self.scenario
        log = self.log.arrays()
        # Reference and ground-truth visibility, computed once for the whole log (vectorised).
        n = len(log.get("t", ()))
        if n:
            p_ref, v_ref, yaw_ref = self.reference(log["t"])
            log.update(p_ref=p_ref, v_ref=v_ref, yaw_ref=yaw_ref)
            mask = true_visible_log(
                log["p_true"], log["q_true"], *self._vis_args, self.marker_positions_true
            )
            log.update(visible_mask=mask, visible_count=mask.sum(axis=1))
        frames = self._frames.arrays()
        if len(frames.get("frame_t", ())):
            fmask = true_visible_log(
                frames["frame_p_true"],
                frames["frame_q_true"],
                *self._vis_args,
                self.marker_positions_true,
            )
            log.update(frame_t=frames["frame_t"], frame_visible_count=fmask.sum(axis=1))
        log["goal"] = np.asarray(sc.waypoints[-1].position, dtype=float)
        log["marker_ids"] = self.marker_ids_true
        log["marker_positions"] = self.marker_positions_true
        log["marker_quaternions"] = np.array([m.q_WM for m in self.world.marker_specs]).reshape(
            -1, 4
        )
        log["marker_size"] = np.array(sc.markers.size)
        cam = self.platform.camera
        log["camera_p_BC"], log["camera_R_BC"] = np.asarray(cam.position), np.asarray(cam.R_BC)
        log["camera_resolution"] = np.array(cam.resolution, dtype=int)
        log["camera_fov_h"] = np.array(cam.fov_h)
        log.update(self.detections.arrays())
        extra: dict[str, Any] = {
            "crash_reason": self.crash_reason or None,
            "thrust_bounds": [self.platform.thrust.min, self.platform.thrust.max],
            **self.counters,
        }
        if self.estimator is not None:
            extra["estimator"] = est = _stats_dict(self.estimator.stats)
            seen = est.get("marker_accepted", 0) + est.get("marker_rejected", 0)
            # Share of marker updates the filter's gate rejected (issue 12's figure).
            extra["marker_rejection_rate"] = est.get("marker_rejected", 0) / seen if seen else 0.0
            # Markers mapped with their orientation more than 30 deg off (the mirror IPPE pose of
            # a small or oblique tag is 50-107 deg off), against the truth, when first mapped.
            errs = list(self._mapped_error_deg.values())
            wrong = sum(1 for e in errs if e > WRONG_POSE_DEG)
            extra["markers_mapped"] = len(errs)
            extra["markers_mapped_wrong_pose"] = wrong
            extra["wrong_pose_rate_at_mapping"] = wrong / len(errs) if errs else 0.0
            # The same judged on the final map (a tag mapped ambiguous may resolve later).
            final = [
                float(quat_angle_deg(q, self._true_quat[int(i)])[0])
                for i, q in zip(
                    self.estimator.marker_ids(), self.estimator.marker_quaternions(), strict=True
                )
                if int(i) in self._true_quat
            ]
            extra["wrong_pose_rate_final"] = (
                sum(1 for e in final if e > WRONG_POSE_DEG) / len(final) if final else 0.0
            )
        summary = summarize(
            log,
            scenario=sc.name,
            platform=self.platform.name,
            camera_mode=sc.camera_mode,
            perception=sc.controller.perception,
            n_min=sc.controller.min_visible,
            duration=sc.duration,
            completed=getattr(self, "_completed", False),
            crashed=self.crashed,
            thrust_bounds=(self.platform.thrust.min, self.platform.thrust.max),
            wall_time_s=getattr(self, "wall_time_s", 0.0),
            extra=extra,
        )
        return RunResult(summary, log)


def _settings_in_force(ctl: Any) -> dict[str, Any]:
    """The tunables of the controller at this step (after ``on_control``): the log keeps them per
    step, so a live change (a script, a tuning page) is judged against the value then in force."""
    v = ctl.tunables()
    out: dict[str, Any] = {
        "n_min": v["min_visible"],
        "n_max": v["max_visible_value"],  # inf: no upper bound
        "nu": v["steepness"],
        "mu": v["quality_decay"],
        "perception_on": v["perception"],
        "count_model": v["count_model"],
        "fov_margin": v["fov_margin"],
        "marker_radius": v["marker_radius"],
        "reach": v["reach"],
        "depth_steepness": v["depth_steepness"],
        "min_depth": v["min_depth"],
        "view_rate_weight": v["view_rate_weight"],
        "tilt_limit": np.asarray(v["tilt_limit"], dtype=float),  # [deg, weight]
        "slack_penalty": np.asarray(v["slack_penalty"], dtype=float),  # [L1, quadratic]
    }
    out.update({f"weight_{k}": np.asarray(x, dtype=float) for k, x in v["weights"].items()})
    for a in out.values():  # shared by the rows of the log until the next settings write
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    return out


def _tilt_deg_wxyz(w: float, x: float, y: float, z: float) -> float:
    """Angle between the body z axis and the world z axis, deg (q = [w x y z], any norm)."""
    n2 = w * w + x * x + y * y + z * z
    c = 1.0 - 2.0 * (x * x + y * y) / n2 if n2 > 0.0 else math.nan
    return math.degrees(math.acos(max(-1.0, min(1.0, c)))) if math.isfinite(c) else math.inf


def _rms3(v: np.ndarray) -> float:
    """sqrt(mean(v**2)) of a 3-vector, summed in numpy's order (the same bits)."""
    a, b, c = v.tolist()
    return math.sqrt((a * a + b * b + c * c) / 3.0)


def _stats_dict(stats: Any) -> dict[str, Any]:
    if isinstance(stats, dict):
        return stats
    out = {}
    for k in dir(stats):
        if k.startswith("_"):
            continue
        v = getattr(stats, k)
        if isinstance(v, (int, float, bool, str)) and not callable(v):
            out[k] = v
    return out


def _progress(total: float, name: str) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=round(total, 3),
        desc=name,
        unit="sim s",
        file=sys.stderr,
        leave=False,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]",
    )
