"""The recorded-QP benchmark's pieces: the controller's QP copy, the .npz round trip and the
solver on a recorded QP (bench entry ``qp_recorded``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pcnmpc import _core
from pcnmpc.bench.qp import load_qps, record_qps, save_qps, solve_timings


def test_recorded_qp_round_trips_and_solves(tmp_path: Path) -> None:
    qps, settings = record_qps("quadrotor", True, cycles=(55, 60))
    assert len(qps) == 2
    qp = qps[1]
    d = qp.dims
    assert d.N == 25 and d.nx[1] == 16 and d.nu[0] == 4 and sum(d.ns) > 0
    save_qps(tmp_path / "qps.npz", qps)
    back = load_qps(tmp_path / "qps.npz")
    assert back[1].dims == d
    for f in ("A", "B", "b", "Q", "R", "S", "q", "r", "C", "D", "lg", "ug", "Zl", "zl", "idxs"):
        for a, b in zip(getattr(qp, f), getattr(back[1], f), strict=True):
            np.testing.assert_array_equal(a, b)
    sols = []
    for p in (qp, back[1]):
        solver = _core.OcpQpSolver(p.dims, settings)
        sol = _core.OcpQpSolution(p.dims)
        assert solver.solve(p, sol) == _core.QpStatus.Solved
        sols.append(sol)
    np.testing.assert_array_equal(sols[0].u[0], sols[1].u[0])
    r = solve_timings(back, settings, reps=3)
    assert r["iterations"] >= 1 and r["min"] > 0 and r["median"] >= r["min"]
    assert [p["status"] for p in r["per_qp"]] == ["Solved", "Solved"]
    assert np.isclose(r["per_qp"][1]["objective"], sols[0].objective, rtol=1e-12, atol=1e-14)


def test_qp_copy_is_the_controllers_qp() -> None:
    qps, _ = record_qps("quadrotor", False, cycles=(52,))
    qp = qps[0]
    assert sum(qp.dims.ns) == 0  # perception off: no count rows
    assert all(np.isfinite(a).all() for a in qp.A) and np.abs(qp.B[3]).max() > 0
