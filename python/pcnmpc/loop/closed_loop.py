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
from .metrics import summarize, true_visible_log

__all__ = ["ClosedLoop", "RunResult"]

# Envelope outside which a run counts as crashed (besides touching the ground).
MAX_DISTANCE_M = 100.0
MAX_ESTIMATE_ERROR_M = 2.0
MAX_TILT_DEG = 89.0
WRONG_POSE_DEG = 30.0  # a mapped marker this far off in orientation sits on the wrong IPPE mode


@dataclass
class RunResult:
    summary: dict[str, Any]
    log: dict[str, np.ndarray]
    out_dir: Path | None = None


@dataclass
class _Log:
    rows: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, **values: Any) -> None:
        for k, v in values.items():
            self.rows.setdefault(k, []).append(v)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, v in self.rows.items():
            try:
                out[k] = np.asarray(v)
            except ValueError:  # ragged rows
                out[k] = np.asarray(v, dtype=object)
        return out


class ClosedLoop:
    """One scenario's world, camera, estimator and controller, stepped together.

    Args:
        scenario: a validated scenario (see :func:`pcnmpc.config.load_scenario`).
        camera_mode: override of ``scenario.camera_mode``.
        perception: override of ``controller.perception`` (False: the baseline).
        on_control: called as ``on_control(loop, t)`` before every controller cycle; change weights,
            ``n_min`` or markers of ``loop.controller`` there (interactive tuning).
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        *,
        camera_mode: str | None = None,
        perception: bool | None = None,
        on_control: Callable[[ClosedLoop, float], None] | None = None,
    ) -> None:
        if camera_mode is not None:
            scenario = scenario.with_changes(camera_mode=camera_mode)
        if perception is not None:
            scenario = scenario.with_controller(perception=perception)
        self.scenario = sc = scenario
        self.platform = plat = sc.platform
        self.on_control = on_control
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
        self.counters = {
            "camera_frames": 0,
            "camera_dropped_frames": 0,
            "detections": 0,
            "false_detections_injected": 0,
            "imu_spikes_injected": 0,
        }
        self.log = _Log()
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
            )
        return cam.GeometricCamera(
            self.platform.camera,
            self.world.marker_specs,
            sc.markers.size,
            np.random.default_rng(int(self.rng.integers(2**31))),
        )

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
        s = self.world.state()
        # The true pose at every frame: the visible count is judged at the frames too.
        self._frames.add(frame_t=t, frame_p_true=s[0:3], frame_q_true=s[3:7])
        if any(a <= t < b for a, b in sc.faults.camera_dropout):
            self.counters["camera_dropped_frames"] += 1
            return
        obs = self.camera.observe(t, s[0:3], s[3:7], self._predicted_markers())
        if sc.faults.false_detections > 0.0 and self.rng.random() < sc.faults.false_detections:
            fake = self._false_detection(t, obs)
            if fake is not None:
                obs = [*obs, fake]
                self.counters["false_detections_injected"] += 1
        self.counters["detections"] += len(obs)
        for o in obs:
            self._last_seen[o.id] = t
        if self.estimator is not None and obs:
            self.estimator.markers(t, obs)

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
    def _estimate_std(self) -> float:
        """RMS of the filter's position standard deviations (0 with ground truth)."""
        if self.estimator is None:
            return 0.0
        P = self.estimator.covariance_body()
        return float(np.sqrt(np.trace(P[:3, :3]) / 3.0))

    def _estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(state 13, marker ids, world positions, weights, covariance traces) for the controller.

        With the ESKF the controller gets the traces and computes lambda_i = exp(-mu tr P_i) (eq. 17)
        itself, so a live change of ``quality_decay`` acts at once.
        """
        if self.estimator is None:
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
        est = self.estimator
        ids = est.marker_ids()
        if len(ids) > len(self._mapped_error_deg):
            for i, q in zip(ids, est.marker_quaternions(), strict=True):
                if int(i) not in self._mapped_error_deg and int(i) in self._true_quat:
                    err = float(quat_angle_deg(q, self._true_quat[int(i)])[0])
                    self._mapped_error_deg[int(i)] = err
        traces = est.marker_traces()
        mu = self.controller.quality_decay
        return est.state(), est.marker_ids(), est.marker_positions(), np.exp(-mu * traces), traces

    def _control(self, t: float) -> np.ndarray:
        if self.on_control is not None:
            self.on_control(self, t)
        x_est, ids, pos, weights, traces = self._estimate()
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
        cmd = ctl.step(t, x_est)
        st = ctl.stats
        s = self.world.state()
        self.log.add(
            t=t,
            p_true=s[0:3],
            q_true=s[3:7],
            v_true=s[7:10],
            w_true=s[10:13],
            thrust_true=s[13:],
            p_est=x_est[0:3],
            p_est_std=self._estimate_std(),
            q_est=x_est[3:7],
            v_est=x_est[7:10],
            w_est=x_est[10:13],
            thrust_cmd=cmd,
            input=ctl.input,
            markers_known=len(ids),
            marker_weights=_pad(weights, len(self.marker_ids_true), ids, self.marker_ids_true),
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
            n_min=int(ctl.min_visible),
        )
        return cmd

    def _check_crash(self) -> None:
        s = self.world.state()
        reason = ""
        if self.world.touching_ground():
            reason = "touched the ground"
        elif not np.isfinite(s).all() or np.linalg.norm(s[:3]) > MAX_DISTANCE_M:
            reason = "left the envelope"
        elif _tilt_deg(s[3:7]) > MAX_TILT_DEG:
            reason = "flipped over"
        elif self.estimator is not None:
            err = np.linalg.norm(self.estimator.state()[:3] - s[:3])
            if not np.isfinite(err) or err > MAX_ESTIMATE_ERROR_M:
                reason = "estimate diverged"
        if reason:
            self.crashed = True
            self.crash_reason = reason

    # ---------------------------------------------------------------- the loop
    def run(self, progress: bool = False) -> RunResult:
        """Run to the scenario's duration (or until a crash or Ctrl-C); returns summary and log."""
        sc = self.scenario
        n_steps = int(round(sc.duration / self.dt))
        bar = _progress(n_steps * self.dt, sc.name) if progress else None
        wall0 = time.perf_counter()
        completed = False
        cmd = self.world.command()
        try:
            while self._steps < n_steps:
                if self._steps % self.ctrl_every == 0:
                    if self._steps:
                        self._check_crash()
                        if self.crashed:
                            break
                    cmd = self._control(self.world.time)
                    if bar is not None and self._steps % (10 * self.ctrl_every) == 0:
                        bar.update(round(10 * self.ctrl_every * self.dt, 6))
                # Step in one go up to the next event: a controller tick or a camera frame.
                to_ctrl = self.ctrl_every - self._steps % self.ctrl_every
                to_cam = max(1, math.ceil((self._next_cam - self.world.time) / self.dt - 1e-6))
                n = min(to_ctrl, to_cam, n_steps - self._steps)
                self.world.step(cmd, n)
                self._steps += n
                self._feed_imu()
                t = self.world.time
                if t + 1e-9 >= self._next_cam:
                    self._camera_frame(t)
                    self._next_cam += self.cam_period
            completed = not self.crashed
        except WorldWarning as exc:
            self.crashed, self.crash_reason = True, str(exc)
        except KeyboardInterrupt:
            self.stopped_early = True
            raise
        finally:
            if bar is not None:
                bar.close()
            self.wall_time_s = time.perf_counter() - wall0
            self._completed = completed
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


def _tilt_deg(q: np.ndarray) -> float:
    """Angle between the body z axis and the world z axis."""
    w, x, y, z = q / np.linalg.norm(q)
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def _pad(values: np.ndarray, n: int, ids: np.ndarray, all_ids: np.ndarray) -> np.ndarray:
    """Per-marker values in the scenario's marker order (0 for markers the estimator does not know)."""
    out = np.zeros(n)
    if len(ids):
        ids = np.asarray(ids)
        match = ids[:, None] == np.asarray(all_ids)[None, :]
        rows, cols = np.nonzero(match)
        out[cols] = np.asarray(values)[rows]
    return out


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
