"""The RTI's QP tolerance in the closed loop: QP iterations and the run's metrics of one bundled
case at each tolerance (all four of ``RtiSettings.qp.tol_*`` set to it).

Usage: PYTHONPATH=python python tools/qp_tolerance.py CASE [TOL ...]   (default 1e-6 1e-4)
"""

import sys
import time

import numpy as np

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

METRICS = (
    "visible_time_below_min_s",
    "tracking_rmse_m",
    "final_position_error_m",
    "estimation_position_rmse_m",
    "estimation_attitude_rmse_deg",
)


def main() -> None:
    case = sys.argv[1]
    tols = [float(a) for a in sys.argv[2:]] or [1e-6, 1e-4]
    for tol in tols:
        loop = ClosedLoop(load_scenario(f"examples/{case}.yaml"))
        core = loop.controller.core
        s = core.settings
        q = s.qp
        q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = tol
        s.qp = q
        core.settings = s
        c0 = time.process_time()
        r = loop.run()
        cpu = time.process_time() - c0
        it = r.log["qp_iterations"]
        metrics = " ".join(f"{k}={r.summary[k]:.4g}" for k in METRICS)
        print(
            f"tol {tol:g}: QP iterations mean {it.mean():.2f}, histogram from 1 "
            f"{np.bincount(it)[1:].tolist()}, all solved {bool(r.log['qp_ok'].all())}, "
            f"CPU {cpu:.2f} s | {metrics}"
        )


if __name__ == "__main__":
    main()
