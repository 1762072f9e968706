"""The RTI's QP tolerance in the closed loop: for each bundled case and tolerance (all four of
``RtiSettings.qp.tol_*`` set to it), the QP iterations per cycle and the median and worst of the
run metrics over the seeds 0 .. SEEDS-1.

Usage: PYTHONPATH=python python tools/qp_tolerance.py SEEDS [CASE ...]
       (default: the five paper cases; tolerances 1e-6, the default, and 1e-4)
"""

import sys

import numpy as np

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

CASES = ("fig2_upper", "fig2_lower", "fig3_hexarotor", "fig4_quadrotor", "fig4_hexarotor")
TOLERANCES = (1e-6, 1e-4)
METRICS = (
    "visible_time_below_min_s",
    "tracking_rmse_m",
    "final_position_error_m",
    "estimation_position_rmse_m",
    "estimation_attitude_rmse_deg",
)


def fly(case: str, seed: int, tol: float) -> list[float]:
    """[mean QP iterations, crashed, metrics...] of one run."""
    loop = ClosedLoop(load_scenario(f"examples/{case}.yaml").with_changes(seed=seed))
    core = loop.controller.core
    s = core.settings
    q = s.qp
    q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = tol
    s.qp = q
    core.settings = s
    r = loop.run()
    crashed = float(bool(r.summary.get("crashed", False)))
    return [float(r.log["qp_iterations"].mean()), crashed] + [float(r.summary[k]) for k in METRICS]


def main() -> None:
    seeds = int(sys.argv[1])
    for case in sys.argv[2:] or CASES:
        for tol in TOLERANCES:
            a = np.array([fly(case, seed, tol) for seed in range(seeds)])
            cols = " ".join(
                f"{k}: {np.median(a[:, 2 + i]):.4g} / {a[:, 2 + i].max():.4g}"
                for i, k in enumerate(METRICS)
            )
            print(
                f"{case} tol {tol:g}: QP iterations {a[:, 0].mean():.2f}, crashed "
                f"{int(a[:, 1].sum())} | median / worst: {cols}",
                flush=True,
            )


if __name__ == "__main__":
    main()
