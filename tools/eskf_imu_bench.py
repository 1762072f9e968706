"""IMU updates of the ESKF with 6 and 20 markers mapped: microseconds per IMU sample (min of 7
batches of 500), for before/after comparisons of the filter's C++ (or run it under callgrind with
--toggle-collect='pcnmpc::Eskf::process_imu_batch*' for instruction counts).

Usage: PYTHONPATH=python python tools/eskf_imu_bench.py [--direct] [MARKERS ...]  (default: 6 20)
--direct: defer_marker_blocks off (every IMU update on the whole covariance).
"""

import sys
import time

import numpy as np

from pcnmpc.estimation.eskf import Estimator
from pcnmpc.vision.observation import MarkerObservation


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "--direct"]
    settings = {"defer_marker_blocks": "--direct" not in sys.argv[1:]}
    for n_markers in [int(a) for a in args] or [6, 20]:
        est = Estimator(
            imu_rate=500.0,
            gyro_noise=0.01,
            accel_noise=0.1,
            max_markers=n_markers,
            settings=settings,
        )
        est.reset(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        rng = np.random.default_rng(1)
        t = 0.002
        cov = np.diag([1e-4] * 3 + [1e-3] * 3)
        for _ in range(5):  # confirmed and mapped
            obs = [
                MarkerObservation(
                    id=i,
                    t=t,
                    p_B=np.array([0.3 * i, 0.1, 1.5]),
                    q_B=np.array([1.0, 0.0, 0.0, 0.0]),
                    cov=cov,
                    corners=np.zeros((4, 2)),
                    reprojection_error=0.1,
                )
                for i in range(n_markers)
            ]
            est.imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81]))
            est.markers(t, obs)
            t += 0.002
        n, best = 500, float("inf")
        for _ in range(7):
            tt = t + 0.002 * np.arange(1, n + 1)
            t = float(tt[-1])
            g = rng.normal(0.0, 0.05, (n, 3))
            a = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.2, (n, 3))
            c = time.perf_counter()
            est.imu_batch(tt, g, a)
            best = min(best, (time.perf_counter() - c) / n * 1e6)
        print(f"markers {len(est.marker_ids())}: {best:.2f} us per IMU sample")


if __name__ == "__main__":
    main()
