"""Our RTI iterated to convergence (a Gauss-Newton SQP) against the same OCP built and solved
independently in CasADi (fatrop, or ipopt), from the same initial guess."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc.control.controller import Controller
from test_controller import hover_state

casadi = pytest.importorskip("casadi")

NONUNIFORM_WEIGHTS = {
    "position": [8.0, 12.0, 15.0],
    "velocity": [0.5, 1.5, 2.0],
    "orientation": [1.0, 1.0, 50.0],
    "angular_velocity": [0.05, 0.2, 0.1],
    "thrust": 0.02,
    "input": 0.002,
    "vision": 3.0,
}


@pytest.mark.parametrize("perception", [False, True])
def test_converged_sqp_matches_casadi(quadrotor, perception):
    from pcnmpc.control.reference_solver import CasadiOcp, paper_ocp_settings

    ctl = Controller(quadrotor, {"perception": perception, "min_visible": 2})
    ctl.set_markers(np.array([[0.3, 0.2, 0], [0.5, -0.3, 0], [-0.4, 0.1, 0]]))
    ctl.set_reference([0.8, 0.3, 1.2], yaw=0.3)
    # Non-uniform weights on every weighted term, none at its default: a weight lost (or an axis
    # swapped) in the cost's Hessian or gradient moves the converged plan away from CasADi's. The
    # yaw reference 0.3 with a heavy yaw weight keeps the orientation error off zero.
    for name, value in NONUNIFORM_WEIGHTS.items():
        setattr(ctl.weights, name, value)
    core = ctl.core
    s = paper_ocp_settings(core.settings)  # the paper's OCP, full SQP steps
    q = s.qp
    q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = 1e-10
    q.max_iter = 100
    s.qp = q
    core.settings = s
    W = core.settings.weights  # what both solvers read
    for name, value in NONUNIFORM_WEIGHTS.items():
        np.testing.assert_array_equal(getattr(W, name), value)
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


def _margin_ocp(ctl, x0, X0, U0, rows):
    """The margin-model OCP in CasADi (ipopt), rows[k] = markers with a row at node k (the
    selection of the converged SQP, frozen): same dynamics and costs as the paper's OCP
    (reference_solver), plus the perception-only terms of the controller (view rate, tilt cap,
    terminal acceleration) and one soft row g_i(x_k) >= 0 per selected marker."""
    import casadi as ca

    from pcnmpc.control.reference_solver import _log_quat, _quat_mul, _rot

    core, model = ctl.core, ctl._model
    s, W, vis, cam = core.settings, core.settings.weights, core.settings.visibility, core.camera
    params = model.params
    N, dt, nx, np_ = core.N, core.dt, core.nx, core.nu
    Gf, Gt, J = np.asarray(model.Gf), np.asarray(model.Gt), np.asarray(params.inertia)
    m, g0 = params.mass, params.gravity
    R_BC, p_BC = np.asarray(cam.R_BC), np.asarray(cam.p_BC)
    markers, lam = np.asarray(core.marker_positions), np.asarray(core.marker_lambdas)
    ref = core.reference

    def accel(x):
        q, w, gam = x[3:7], x[10:13], x[13:]
        vd = _rot(ca, q) @ (ca.DM(Gf) @ gam) / m - ca.DM([0, 0, g0])
        wd = ca.DM(np.linalg.inv(J)) @ (ca.DM(Gt) @ gam - ca.cross(w, ca.DM(J) @ w))
        return vd, wd

    def f(x, u):
        vd, wd = accel(x)
        qd = 0.5 * _quat_mul(ca, x[3:7], ca.vertcat(0, x[10:13]))
        return ca.vertcat(x[7:10], qd, vd, wd, u)

    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", np_)
    k1 = f(xs, us)
    k2 = f(xs + dt / 2 * k1, us)
    k3 = f(xs + dt / 2 * k2, us)
    k4 = f(xs + dt * k3, us)
    F = ca.Function("F", [xs, us], [xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

    def camera(xk, i):
        return ca.DM(R_BC.T) @ (
            _rot(ca, xk[3:7]).T @ (ca.DM(markers[:, i]) - xk[0:3]) - ca.DM(p_BC)
        )

    def margin(c):
        fl = vis.depth_floor
        dz = c[2] - fl
        czf = 0.5 * (c[2] + fl + ca.sqrt(dz * dz + fl * fl))
        e2 = vis.abs_eps**2
        shrink = vis.margin + vis.marker_radius / czf
        t = ca.vertcat(
            cam.H - shrink - ca.sqrt((c[0] / czf) ** 2 + e2),
            cam.V - shrink - ca.sqrt((c[1] / czf) ** 2 + e2),
            c[2] - vis.z_min,
        )
        return -ca.log(ca.sum1(ca.exp(-vis.margin_sharpness * t))) / vis.margin_sharpness

    opti = ca.Opti()
    X = [opti.variable(nx) for _ in range(N + 1)]
    U = [opti.variable(np_) for _ in range(N)]
    S = {(k, i): opti.variable() for k in range(1, N + 1) for i in rows[k]}
    opti.subject_to(X[0] == ca.DM(x0))
    cost = 0
    for k in range(N + 1):
        xk = X[k]
        if k < N:
            opti.subject_to(X[k + 1] == F(xk, U[k]))
            du = U[k] - ca.DM(ref["input"][:, k])
            cost += W.input * ca.dot(du, du)
            opti.subject_to(opti.bounded(params.rate_min, U[k], params.rate_max))
        if k == 0:
            continue
        opti.subject_to(opti.bounded(params.thrust_min, xk[13:], params.thrust_max))
        qr = ref["orientation"][:, k]
        eq = _log_quat(ca, _quat_mul(ca, ca.DM([qr[0], -qr[1], -qr[2], -qr[3]]), xk[3:7]))
        for sl, w, r in (
            (slice(0, 3), W.position, ref["position"][:, k]),
            (slice(7, 10), W.velocity, ref["velocity"][:, k]),
            (slice(10, 13), W.angular_velocity, ref["angular_velocity"][:, k]),
        ):
            e = xk[sl] - ca.DM(r)
            cost += ca.dot(ca.DM(np.asarray(w)) * e, e)
        cost += ca.dot(ca.DM(np.asarray(W.orientation)) * eq, eq)
        eg = xk[13:] - ca.DM(ref["thrust"][:, k])
        cost += W.thrust * ca.dot(eg, eg)
        cost += s.view_rate_weight * ca.dot(xk[10:13], xk[10:13])
        hinge = ca.fmax(0, np.cos(s.tilt_max) - _rot(ca, xk[3:7])[2, 2])
        cost += s.tilt_weight * hinge**2
        for i in range(markers.shape[1]):
            c = camera(xk, i)
            rho = ca.sqrt(ca.dot(c, c) + 1e-6)
            r = np.sqrt(0.5 * W.vision * lam[i]) * (c / rho - ca.DM([0, 0, 1]))
            cost += ca.dot(r, r)
        for i in rows[k]:
            opti.subject_to(S[k, i] >= 0)
            opti.subject_to(margin(camera(xk, i)) + S[k, i] >= 0)
            cost += s.slack_l1 * S[k, i] + 0.5 * s.slack_l2 * S[k, i] ** 2
        if k == N:
            vd, wd = accel(xk)
            a_ref = (ref["velocity"][:, N] - ref["velocity"][:, N - 1]) / dt
            cost += s.terminal_accel_weight * (ca.sumsqr(vd - ca.DM(a_ref)) + ca.sumsqr(wd))
    opti.minimize(cost)
    opti.solver(
        "ipopt",
        {"expand": True, "print_time": False},
        {"print_level": 0, "tol": 1e-10, "sb": "yes"},
    )
    for k in range(N + 1):
        opti.set_initial(X[k], X0[k])
    for k in range(N):
        opti.set_initial(U[k], U0[k])
    sol = opti.solve()
    return (
        np.array([np.asarray(sol.value(x)).reshape(-1) for x in X]),
        np.array([np.asarray(sol.value(u)).reshape(-1) for u in U]),
    )


def test_converged_margin_model_sqp_matches_casadi(quadrotor):
    """Margin model with its regularisation, constraint active: from the goal only one marker is
    in view, the optimum holds both at the edge of the (shrunk) image. The reference OCP has the
    rows at the nodes: no swing term (count_swing 0)."""
    ctl = Controller(quadrotor, {"perception": True, "min_visible": 2, "count_swing": 0.0})
    markers = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    ctl.set_markers(markers)
    ctl.set_reference([1.5, 0.0, 1.0])
    # Yaw is symmetric here (0 is a stationary point a Gauss-Newton SQP cannot leave, while a
    # rotated square view sees both markers lower): weigh it so that 0 is the minimum.
    ctl.weights.orientation = [1.0, 1.0, 50.0]
    core = ctl.core
    s = core.settings
    q = s.qp
    q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = 1e-10
    q.max_iter = 100
    s.qp = q
    core.settings = s
    x0 = hover_state(quadrotor, (0.75, 0.0, 1.2))
    core.initialize(x0)
    s = core.settings
    s.step_penalty_position = s.step_penalty_attitude = 0.0  # full steps: faster convergence
    core.settings = s
    for _ in range(60):  # (the proximal terms vanish at the fixed point)
        core.prepare(0.0)
        core.feedback(x0)
        assert core.stats.status_name == "success"
    core.prepare(0.0)
    assert core.stats.defect_max < 1e-9
    # the selection of the converged plan (both markers everywhere), all with full weight
    rows = {}
    for k in range(1, core.N + 1):
        st = core.qp_stage(k)
        low = np.isfinite(st["lg"])
        assert low.sum() == 2 and np.allclose(st["zl"][low], st["zl"][low].max())
        rows[k] = [0, 1]
    X, U = ctl.predicted_states(), ctl.predicted_inputs()
    # the constraint is active: some margin is (numerically) zero
    closest = min(np.abs(core.qp_stage(k)["lg"][:2]).min() for k in rows)
    assert closest / (core.settings.slack_l1 / 10.0) < 1e-4
    Xr, Ur = _margin_ocp(ctl, x0, X, U, rows)
    assert np.abs(Ur[0] - U[0]).max() < 1e-2
    assert np.abs(Xr - X).max() < 2e-3
    assert X[-1, 2] > 1.1  # it holds both markers: higher than the goal
