"""Our RTI iterated to convergence (a Gauss-Newton SQP) against the same OCP built and solved
independently in CasADi (fatrop, or ipopt), from the same initial guess."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core
from pcnmpc.controller import Controller
from test_controller import hover_state

casadi = pytest.importorskip("casadi")


@pytest.mark.parametrize("perception", [False, True])
def test_converged_sqp_matches_casadi(quadrotor, perception):
    from pcnmpc.reference_solver import CasadiOcp

    ctl = Controller(quadrotor, {"perception": perception, "min_visible": 2})
    ctl.set_markers(np.array([[0.3, 0.2, 0], [0.5, -0.3, 0], [-0.4, 0.1, 0]]))
    ctl.set_reference([0.8, 0.3, 1.2], yaw=0.3)
    core = ctl.core
    s = core.settings
    s.step_penalty_position = s.step_penalty_attitude = 0.0  # full steps: faster convergence
    # The reference is the paper's OCP: the sigmoid row of eq. 14a/15 on the FoV itself, no
    # perception-only regularisation.
    s.count_model = _core.CountModel.Sigmoid
    v = s.visibility
    v.margin = v.marker_radius = 0.0
    s.visibility = v
    s.view_rate_weight = s.tilt_weight = s.terminal_accel_weight = 0.0
    q = s.qp
    q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = 1e-10
    q.max_iter = 100
    s.qp = q
    core.settings = s
    x0 = hover_state(quadrotor)
    core.initialize(x0)
    X0, U0 = ctl.predicted_states(), ctl.predicted_inputs()
    for _ in range(40):
        core.prepare(0.0)
        core.feedback(x0)
        assert core.stats.status_name == "success"
    core.prepare(0.0)
    assert core.stats.defect_max < 1e-9
    ocp = CasadiOcp(ctl)
    ref = ocp.solve(x0, X0, U0)
    assert ref.success, ref.status
    ours_u, ours_x = ctl.predicted_inputs(), ctl.predicted_states()
    # the input weight is small (flat objective in u): compare inputs to 1e-2 N/s of +-40 N/s
    assert np.abs(ref.u0 - ours_u[0]).max() < 1e-2
    assert np.abs(ref.x - ours_x).max() < 2e-3
    o = ocp.opti
    subs = [ocp.X[k] == ours_x[k] for k in range(ocp.N + 1)]
    subs += [ocp.U[k] == ours_u[k] for k in range(ocp.N)]
    subs += [sl == 0 for sl in ocp.Sl]
    j_ours, j_ref = o.value(ocp.objective, subs), o.value(ocp.objective)
    assert j_ours == pytest.approx(j_ref, rel=1e-5)
