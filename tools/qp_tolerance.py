"""The RTI's QP tolerance in the closed loop: for each bundled case, the same seeds flown at a
reference tolerance and at a candidate one (all four of ``RtiSettings.qp.tol_*`` set to it), the QP
iterations per cycle and, per run metric, the paired difference candidate - reference over the
seeds (mean with its standard error, median, extremes, how many seeds came out worse).

Usage: PYTHONPATH=python python tools/qp_tolerance.py SEEDS [CASE ...] [--tol T] [--ref T]
       [--first S]  (default: the five paper cases, candidate 1e-4, reference 1e-6, seeds 0 ..
       SEEDS-1; --first S flies the seeds S .. S+SEEDS-1)
"""

import argparse

import numpy as np

from pcnmpc.config import load_scenario
from pcnmpc.loop.closed_loop import ClosedLoop

CASES = ("fig2_upper", "fig2_lower", "fig3_hexarotor", "fig4_quadrotor", "fig4_hexarotor")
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
    ap = argparse.ArgumentParser()
    ap.add_argument("seeds", type=int)
    ap.add_argument("cases", nargs="*", default=list(CASES))
    ap.add_argument("--tol", type=float, default=1e-4, help="candidate tolerance")
    ap.add_argument("--ref", type=float, default=1e-6, help="reference tolerance")
    ap.add_argument("--first", type=int, default=0, help="first seed")
    a = ap.parse_args()
    seeds = range(a.first, a.first + a.seeds)
    for case in a.cases:
        ref = np.array([fly(case, s, a.ref) for s in seeds])
        new = np.array([fly(case, s, a.tol) for s in seeds])
        print(
            f"{case}, seeds {seeds.start}-{seeds.stop - 1}: QP iterations {ref[:, 0].mean():.2f}"
            f" -> {new[:, 0].mean():.2f}, crashed {int(ref[:, 1].sum())} -> "
            f"{int(new[:, 1].sum())} (tol {a.ref:g} -> {a.tol:g})",
            flush=True,
        )
        for i, k in enumerate(METRICS):
            d = new[:, 2 + i] - ref[:, 2 + i]
            se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
            print(
                f"  {k}: median {np.median(ref[:, 2 + i]):.4g} -> {np.median(new[:, 2 + i]):.4g};"
                f" paired difference mean {d.mean():.3g} (se {se:.2g}), median {np.median(d):.3g},"
                f" {d.min():.3g} .. {d.max():.3g}, worse in {int((d > 0).sum())}/{len(d)}",
                flush=True,
            )


if __name__ == "__main__":
    main()
