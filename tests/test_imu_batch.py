"""IMU samples handed to the filter in batches (issue 16): identical to the per-sample loop."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc.config import load_scenario
from pcnmpc.estimation.eskf import EskfStatus, Estimator
from pcnmpc.loop.closed_loop import ClosedLoop

from conftest import EXAMPLES

STAT_FIELDS = (
    "predictions",
    "gyro_accepted",
    "gyro_rejected",
    "accel_accepted",
    "accel_rejected",
    "gyro_recoveries",
    "accel_recoveries",
    "nonfinite",
    "stale",
    "last_nis_gyro",
    "last_nis_accel",
)


def _imu_stream(rng: np.random.Generator, k: int):
    """Hover-like samples at 500 Hz with noise, spikes (gate rejections and lockout recoveries), a
    non-finite sample and a stale one."""
    t = np.arange(1, k + 1) / 500.0
    gyro = rng.normal(0.0, 0.02, (k, 3)) + 0.3 * np.sin(t)[:, None]
    accel = rng.normal(0.0, 0.1, (k, 3)) + np.array([0.0, 0.0, 9.81])
    spikes = rng.choice(k, 40, replace=False)
    gyro[spikes[:20], rng.integers(3, size=20)] += 20.0
    accel[spikes[20:], rng.integers(3, size=20)] -= 80.0
    gyro[k // 3, 1] = np.nan
    t[k // 2] = t[k // 2 - 2]  # older than the filter time: stale
    return t, gyro, accel


def _estimator() -> Estimator:
    est = Estimator(500.0, 0.02, 0.1, max_markers=4)
    est.reset(0.0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    return est


def test_batches_equal_the_per_sample_loop() -> None:
    rng = np.random.default_rng(16)
    t, gyro, accel = _imu_stream(rng, 1500)
    one, many = _estimator(), _estimator()
    per_sample = [tuple(int(s) for s in one.imu(t[i], gyro[i], accel[i])) for i in range(len(t))]
    statuses = []
    i = 0
    while i < len(t):  # batches of 1-12 samples, as the physics batches of the closed loop
        j = min(len(t), i + int(rng.integers(1, 13)))
        statuses.append(many.imu_batch(t[i:j], gyro[i:j], accel[i:j]))
        i = j
    batched = np.concatenate(statuses)
    assert batched.shape == (len(t), 2)
    assert [tuple(r) for r in batched.tolist()] == per_sample
    seen = set(batched.ravel().tolist())
    for s in (EskfStatus.Accepted, EskfStatus.RejectedGate, EskfStatus.RejectedNonFinite):
        assert int(s) in seen, s
    assert int(EskfStatus.Stale) in seen
    np.testing.assert_array_equal(one.state(), many.state())
    np.testing.assert_array_equal(one.covariance(), many.covariance())
    for f in STAT_FIELDS:
        assert getattr(one.stats, f) == getattr(many.stats, f), f
    assert one.stats.gyro_rejected > 0 and one.stats.nonfinite == 1 and one.stats.stale >= 1


def test_batch_input_checks() -> None:
    est = _estimator()
    with pytest.raises(ValueError, match="imu_batch"):
        est.imu_batch(np.array([0.1, 0.2]), np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="imu_batch"):
        est.imu_batch(np.array([0.1]), np.zeros(3), np.zeros((1, 3)))
    assert est.imu_batch(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))).shape == (0, 2)
    fresh = Estimator(500.0, 0.02, 0.1)
    with pytest.raises(ValueError, match="reset"):
        fresh.imu_batch(np.array([0.1]), np.zeros((1, 3)), np.zeros((1, 3)))


def test_closed_loop_identical_with_per_sample_feed(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario(EXAMPLES / "fig2_upper.yaml").with_changes(
        duration=0.4, camera_mode="geometric"
    )
    batched = ClosedLoop(sc).run().log

    def per_sample(self, t, gyro, accel):
        return np.array(
            [[int(s) for s in self.imu(*row)] for row in zip(t, gyro, accel, strict=True)]
        )

    monkeypatch.setattr(Estimator, "imu_batch", per_sample)
    looped = ClosedLoop(sc).run().log
    assert len(batched["t"]) == 40
    for key in ("p_est", "q_est", "v_est", "p_true", "thrust_cmd", "p_est_std", "marker_p_est"):
        np.testing.assert_array_equal(batched[key], looped[key], err_msg=key)
