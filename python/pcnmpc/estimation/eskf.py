"""ESKF-SLAM front door: feed IMU samples and marker detections in time order, read the estimate.

The filter itself (paper Sec. III, design.md) is the C++ class ``pcnmpc._core.Eskf``; this
module adds argument checking, the conversion of :class:`pcnmpc.vision.MarkerObservation`
lists and the controller-facing outputs (state in the controller's layout, marker positions and
weights).

Marker weights (paper eq. 17): ``lambda_i = exp(-mu * tr_i)`` where ``tr_i`` is the trace of marker
``i``'s 6x6 covariance block plus an aging term ``6 * marker_aging_noise * (time unseen - grace)``.
The aging term is kept out of the filter's covariance, so it does not touch the consistency of
what is seen, and a marker that comes back into view still corrects the drift accumulated
meanwhile (a forgetting process noise large enough to drop the weight within 2 s would erase the
map instead). With the defaults (``marker_aging_noise = 0.5``,
``grace = 0.05 s``) and ``mu = 1`` a marker's weight is below 0.1 about 0.8 s after it was last
seen, and above 0.9 while it is seen at the camera rate.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from .. import _core
from ..config import make_settings
from ..errors import ConfigError
from ..vision.observation import MarkerObservation

EskfSettings = _core.EskfSettings
EskfStatus = _core.EskfStatus
EskfStats = _core.EskfStats

__all__ = [
    "EskfSettings",
    "EskfStats",
    "EskfStatus",
    "Estimator",
    "EstimatorSnapshot",
    "make_settings",
]

_MIN_GYRO_NOISE = 1e-4  # rad/s
_MIN_ACCEL_NOISE = 1e-3  # m/s^2


class EstimatorSnapshot(NamedTuple):
    """The filter's estimate at one instant (see :meth:`Estimator.snapshot`)."""

    state: np.ndarray  # (13,) [p, q (w x y z), v (world), w (body)]
    marker_ids: np.ndarray  # (n,) in slot order
    marker_positions: np.ndarray  # (n, 3) world
    marker_quaternions: np.ndarray  # (n, 4) world, [w x y z]
    marker_traces: np.ndarray  # (n,) weight traces
    body_std: np.ndarray  # (15,) sqrt of the body covariance's diagonal (negative -> 0)


def _alternative(o: MarkerObservation) -> Any:
    """The other IPPE mode of an observation for the filter, or None."""
    if o.alt_p_B is None or o.alt_q_B is None or o.alt_cov is None:
        return None
    a = _core.MarkerAlternative()
    a.p_B = np.asarray(o.alt_p_B, dtype=float)
    a.q_B_wxyz = np.asarray(o.alt_q_B, dtype=float)
    a.cov = np.asarray(o.alt_cov, dtype=float)
    a.cov_chosen = np.asarray(o.mode_cov if o.mode_cov is not None else o.cov, dtype=float)
    a.weight = float(o.alt_weight)
    a.corner_weight = float(o.alt_corner_weight)
    return a


def _vec(x: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a


class Estimator:
    """ESKF-SLAM of the multirotor body and the marker map.

    Args:
        imu_rate: IMU sample rate, Hz; the prediction runs at this rate or faster.
        gyro_noise: gyro white noise per sample, rad/s (0 is floored to 1e-4).
        accel_noise: accelerometer white noise per sample, m/s^2 (0 is floored to 1e-3).
        settings: :class:`EskfSettings` or a mapping of its fields to override the defaults. The
            IMU noises above take precedence over the ones in ``settings``; ``max_dt`` defaults
            to ``1 / imu_rate`` unless given.
        max_markers: filter capacity n; markers seen after the n-th are ignored (and counted).

    Samples must come in time order. A sample older than the filter time is dropped and counted
    in ``stats.stale``; a non-finite one is dropped and counted in ``stats.nonfinite``.
    """

    def __init__(
        self,
        imu_rate: float,
        gyro_noise: float,
        accel_noise: float,
        settings: EskfSettings | Mapping[str, Any] | None = None,
        max_markers: int = 16,
    ) -> None:
        for name, value, lo in (
            ("imu.rate", imu_rate, 0.0),
            ("imu.gyro_noise", gyro_noise, -1.0),
            ("imu.accel_noise", accel_noise, -1.0),
        ):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (ok and math.isfinite(value) and value > lo and value >= 0):
                raise ConfigError(
                    None,
                    name,
                    f"must be a {'positive' if lo == 0 else 'non-negative'} number, got {value!r}",
                )
        if isinstance(max_markers, bool) or not isinstance(max_markers, int) or max_markers < 0:
            raise ConfigError(None, "estimator_settings.max_markers", "must be an integer >= 0")
        explicit_dt = isinstance(settings, EskfSettings) or (
            isinstance(settings, Mapping) and "max_dt" in settings
        )
        s = make_settings(settings)
        # An ideal IMU (noise 0 in a platform file) still needs a positive measurement variance.
        s.gyro_noise = max(float(gyro_noise), _MIN_GYRO_NOISE)
        s.accel_noise = max(float(accel_noise), _MIN_ACCEL_NOISE)
        if not explicit_dt:
            s.max_dt = 1.0 / float(imu_rate)
        self.imu_rate = float(imu_rate)
        self._filter = _core.Eskf(max_markers, s)

    @classmethod
    def from_platform(cls, platform_config: Any, **kw: Any) -> Estimator:
        """Estimator with the IMU rate and noises of a platform.

        ``platform_config`` is a :class:`pcnmpc.config.PlatformConfig` (anything with
        ``.imu.rate``, ``.imu.gyro_noise``, ``.imu.accel_noise``), or a path or mapping that
        ``pcnmpc.config.load_platform`` accepts. ``kw`` goes to the constructor.
        """
        if not hasattr(platform_config, "imu"):
            from ..config import load_platform

            platform_config = load_platform(platform_config)
        imu = platform_config.imu
        return cls(imu.rate, imu.gyro_noise, imu.accel_noise, **kw)

    # ------------------------------------------------------------------ inputs

    def reset(
        self,
        t: float,
        position: Sequence[float],
        quaternion_wxyz: Sequence[float],
        velocity: Sequence[float] | float = 0.0,
        angular_velocity: Sequence[float] | float = 0.0,
    ) -> None:
        """Start (or restart) at time ``t``: clears the map, initial covariance from the settings.

        ``velocity`` is in the world frame, ``angular_velocity`` in the body frame.
        """
        p = _vec(position, 3, "position")
        q = _vec(quaternion_wxyz, 4, "quaternion_wxyz")
        v = _vec(velocity, 3, "velocity")
        w = _vec(angular_velocity, 3, "angular_velocity")
        if not (math.isfinite(t) and np.all(np.isfinite(np.r_[p, q, v, w]))):
            raise ValueError("reset: non-finite initial state")
        if np.linalg.norm(q) < 1e-6:
            raise ValueError("reset: zero quaternion")
        self._filter.reset(float(t), p, q, v, w)

    def _require_initialized(self) -> None:
        if not self._filter.initialized:
            raise ValueError("Estimator: call reset() before feeding samples")

    def imu(
        self, t: float, gyro: Sequence[float], accel: Sequence[float]
    ) -> tuple[EskfStatus, EskfStatus]:
        """One IMU sample at time ``t``: gyro (rad/s, body), specific force (m/s^2, body).

        Predicts to ``t`` and fuses both; returns their statuses (gyro, accel).
        """
        self._require_initialized()
        return self._filter.process_imu(
            float(t), np.asarray(gyro, dtype=float), np.asarray(accel, dtype=float)
        )

    def imu_batch(self, t: Any, gyro: Any, accel: Any) -> np.ndarray:
        """k IMU samples in one call: times (k,), gyro and accel (k, 3), in time order.

        The same as :meth:`imu` per sample (predict, gyro update, accelerometer update), without a
        Python call per sample. Returns the statuses (k, 2) as ints (``int(EskfStatus.X)``).
        """
        self._require_initialized()
        t = np.ascontiguousarray(t, dtype=float).reshape(-1)
        g = np.ascontiguousarray(gyro, dtype=float)
        a = np.ascontiguousarray(accel, dtype=float)
        k = t.shape[0]
        if g.shape != (k, 3) or a.shape != (k, 3):
            raise ValueError(
                f"imu_batch: expected t ({k},), gyro and accel ({k}, 3), got {g.shape}, {a.shape}"
            )
        return np.asarray(self._filter.process_imu_batch(t, g, a))

    def markers(self, t: float, observations: Iterable[MarkerObservation]) -> list[EskfStatus]:
        """Marker detections of one camera frame taken at time ``t``.

        Markers already in the map are fused first, so that new ones are initialised from the
        corrected body. Returns the statuses in the order of ``observations``.
        """
        self._require_initialized()
        obs = list(observations)
        for o in obs:
            if not abs(float(o.t) - float(t)) <= 1e-9:
                raise ValueError(f"markers: observation of id {o.id} has t={o.t}, frame t={t}")
        f = self._filter
        order = sorted(range(len(obs)), key=lambda k: f.slot_of(int(obs[k].id)) < 0)
        statuses: list[EskfStatus] = [EskfStatus.Accepted] * len(obs)
        for k in order:
            o = obs[k]
            statuses[k] = f.update_marker(
                float(t),
                int(o.id),
                np.asarray(o.p_B, dtype=float),
                np.asarray(o.q_B, dtype=float),
                np.asarray(o.cov, dtype=float),
                _alternative(o),
            )
        return statuses

    def predicted_markers(self) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The mapped markers' predicted poses in the body frame with ``S = H P H^T``:
        ``{id: (p_B, q_B [w x y z], S (6, 6))}`` (a :data:`pcnmpc.vision.Prediction`)."""
        ids, P, Q, S = self._filter.predict_markers()
        return {i: (P[k], Q[k], S[k]) for k, i in enumerate(ids.tolist())}

    def predict(self, t: float) -> EskfStatus:
        """Propagate to ``t`` without a measurement (the IMU and marker calls do this already)."""
        self._require_initialized()
        return self._filter.predict(float(t))

    # ------------------------------------------------------------------ outputs

    @property
    def time(self) -> float:
        """Filter time, s."""
        return self._filter.time

    @property
    def initialized(self) -> bool:
        return self._filter.initialized

    @property
    def capacity(self) -> int:
        return self._filter.capacity

    @property
    def settings(self) -> EskfSettings:
        """A copy of the settings; assign a modified copy to change them at run time."""
        return self._filter.settings

    @settings.setter
    def settings(self, value: EskfSettings | Mapping[str, Any]) -> None:
        self._filter.settings = make_settings(value, base=self._filter.settings)

    @property
    def stats(self) -> EskfStats:
        """Counters and timings (a snapshot)."""
        return self._filter.stats

    @property
    def core(self) -> Any:
        """The underlying ``pcnmpc._core.Eskf`` (full covariance, models)."""
        return self._filter

    def state(self) -> np.ndarray:
        """Body state in the controller's layout: [p, q (w x y z), v (world), w (body)], (13,)."""
        return np.asarray(self._filter.controller_state())

    def acceleration(self) -> np.ndarray:
        """Estimated acceleration of the body origin, world frame, (3,)."""
        return np.asarray(self._filter.acceleration())

    def covariance_body(self) -> np.ndarray:
        """15x15 covariance of [dp, dtheta, dv (world), dw (body), da (world)]."""
        return np.asarray(self._filter.covariance_body())

    def covariance(self) -> np.ndarray:
        """Full error-state covariance, (15 + 6 n) square, n the markers in the map."""
        return np.asarray(self._filter.covariance())

    def marker_ids(self) -> np.ndarray:
        """Ids of the mapped markers, in slot order, (n,)."""
        return np.asarray(self._filter.marker_ids(), dtype=int)

    def marker_positions(self) -> np.ndarray:
        """World positions of the mapped markers, (n, 3)."""
        return np.asarray(self._filter.marker_positions()).reshape(-1, 3)

    def marker_quaternions(self) -> np.ndarray:
        """World orientations of the mapped markers [w x y z], (n, 4)."""
        return np.asarray(self._filter.marker_quaternions()).reshape(-1, 4)

    def snapshot(self) -> EstimatorSnapshot:
        """The values a control cycle reads (:meth:`state`, :meth:`marker_ids`,
        :meth:`marker_positions`, :meth:`marker_quaternions`, :meth:`marker_traces` and the
        standard deviations of :meth:`covariance_body`'s diagonal), from one C++ call."""
        state, ids, pos, quat, traces, std = self._filter.snapshot()
        return EstimatorSnapshot(state, ids.astype(int), pos, quat, traces, std)

    def marker_covariances(self) -> np.ndarray:
        """6x6 covariance blocks of [dp_i, dtheta_i] of the mapped markers, (n, 6, 6)."""
        return np.asarray(self._filter.marker_covariances()).reshape(-1, 6, 6)

    def marker_traces(self) -> np.ndarray:
        """Weight traces: trace of each marker's 6x6 block plus the aging term, (n,)."""
        return np.asarray(self._filter.marker_traces())

    def marker_weights(self, mu: float = 1.0) -> np.ndarray:
        """Perception weights ``lambda_i = exp(-mu * tr_i)`` (paper eq. 17), (n,)."""
        if not (math.isfinite(mu) and mu > 0):
            raise ValueError(f"marker_weights: mu must be > 0, got {mu!r}")
        return np.exp(-mu * self.marker_traces())
