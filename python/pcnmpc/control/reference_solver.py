"""The controller's OCP (paper eq. 19) rebuilt in CasADi: an independent reference for tests and the
``reference_solver`` benchmark.

Same model (RK4 of eq. 2 in CasADi symbols, one step per shooting interval), same costs (least
squares on position, velocity, rotation-vector error, angular velocity, thrusts, inputs, the bearing
residuals of eq. 18), same constraints (x0, multiple shooting, thrust bounds on nodes 1..N, rate
bounds, the soft visible-count row with its L1 + quadratic slack penalty), read from a live
``Controller`` (settings, references, markers). Solved to convergence by fatrop (structure
exploiting, through ``casadi.nlpsol``) or ipopt, from a given initial guess (the same warm start
as ours). CasADi is a test-only dependency: it is imported on use.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CasadiOcp", "ReferenceResult"]


@dataclass(frozen=True)
class ReferenceResult:
    u0: np.ndarray  # first input (thrust rates), N/s
    x: np.ndarray  # (N+1, nx) states
    u: np.ndarray  # (N, np)
    solve_time_s: float
    status: str
    solver: str
    success: bool


def _quat_mul(ca: Any, a: Any, b: Any) -> Any:
    aw, av = a[0], a[1:4]
    bw, bv = b[0], b[1:4]
    return ca.vertcat(aw * bw - ca.dot(av, bv), aw * bv + bw * av + ca.cross(av, bv))


def _rot(ca: Any, q: Any) -> Any:
    # Homogeneous quadratic form, as the C++ model.
    w, v = q[0], q[1:4]
    S = ca.skew(v)
    return (w * w - ca.dot(v, v)) * ca.DM.eye(3) + 2 * (v @ v.T) + 2 * w * S


def _log_quat(ca: Any, q: Any) -> Any:
    sgn = ca.if_else(q[0] < 0, -1, 1)
    w, v = sgn * q[0], sgn * q[1:4]
    n2 = ca.dot(v, v)
    n = ca.sqrt(n2 + 1e-300)
    f = ca.if_else(n2 < 1e-16, 2.0 / w * (1 - n2 / (3 * w * w)), 2 * ca.atan2(n, w) / n)
    return f * v


def _sig(ca: Any, x: Any) -> Any:
    return 1.0 / (1.0 + ca.exp(-x))


def paper_ocp_settings(settings: Any) -> Any:
    """The paper's OCP (eq. 19) in our settings: the sigmoid row of eq. 14a/15 on the FoV itself,
    none of the perception-only regularisation of our default (margin rows, view rate, tilt,
    terminal acceleration), full SQP steps. Returns the modified copy."""
    from .. import _core

    s = settings
    s.step_penalty_position = s.step_penalty_attitude = 0.0
    s.count_model = _core.CountModel.Sigmoid
    v = s.visibility
    v.margin = v.marker_radius = 0.0
    s.visibility = v
    s.view_rate_weight = s.tilt_weight = s.terminal_accel_weight = 0.0
    return s


class CasadiOcp:
    """The OCP of a ``Controller`` as a CasADi NLP; ``solve(x0, x_guess, u_guess)``.

    Build it after the controller's references and markers are set (they are read now);
    ``solver``: "fatrop" (default when available) or "ipopt".
    """

    def __init__(self, controller: Any, solver: str | None = None, tol: float = 1e-10) -> None:
        import casadi as ca

        self.ca = ca
        core = controller.core
        model = controller._model
        params = model.params
        s = core.settings
        N, dt, nx, np_ = core.N, core.dt, core.nx, core.nu
        self.N, self.nx, self.np = N, nx, np_
        Gf, Gt = np.asarray(model.Gf), np.asarray(model.Gt)
        J = np.asarray(params.inertia)
        Jinv = np.linalg.inv(J)
        m, g = params.mass, params.gravity

        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", np_)

        def f(x: Any, u: Any) -> Any:
            q, v, w, gam = x[3:7], x[7:10], x[10:13], x[13:]
            qd = 0.5 * _quat_mul(ca, q, ca.vertcat(0, w))
            vd = _rot(ca, q) @ (ca.DM(Gf) @ gam) / m - ca.DM([0, 0, g])
            wd = ca.DM(Jinv) @ (ca.DM(Gt) @ gam - ca.cross(w, ca.DM(J) @ w))
            return ca.vertcat(v, qd, vd, wd, u)

        k1 = f(x, u)
        k2 = f(x + dt / 2 * k1, u)
        k3 = f(x + dt / 2 * k2, u)
        k4 = f(x + dt * k3, u)
        F = ca.Function("F", [x, u], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        ref = core.reference
        W = s.weights
        wp, wv, wq, ww = (
            np.asarray(getattr(W, k))
            for k in ("position", "velocity", "orientation", "angular_velocity")
        )
        cam = core.camera
        H, V, R_BC, p_BC = cam.H, cam.V, np.asarray(cam.R_BC), np.asarray(cam.p_BC)
        vis = s.visibility
        markers = np.asarray(core.marker_positions).reshape(3, -1)
        normals = np.asarray(core.marker_normals).reshape(3, -1)
        lambdas = np.asarray(core.marker_lambdas)
        perception = bool(s.perception) and markers.shape[1] > 0
        lo, hi = params.thrust_min, params.thrust_max
        rlo, rhi = params.rate_min, params.rate_max

        def visible_and_bearing_cost(xk: Any) -> tuple[Any, Any]:
            R = _rot(ca, xk[3:7])
            n = 0
            cost = 0
            for i in range(markers.shape[1]):
                c = ca.DM(R_BC.T) @ (R.T @ (ca.DM(markers[:, i]) - xk[0:3]) - ca.DM(p_BC))
                fl = vis.depth_floor
                dz = c[2] - fl
                czf = 0.5 * (c[2] + fl + ca.sqrt(dz * dz + fl * fl))
                a, b = c[0] / czf, c[1] / czf
                e2 = vis.abs_eps**2
                xi = (
                    _sig(ca, vis.nu * (H - ca.sqrt(a * a + e2)))
                    * _sig(ca, vis.nu * (V - ca.sqrt(b * b + e2)))
                    * _sig(ca, vis.nu_z * (c[2] - vis.z_min))
                )
                rho = ca.sqrt(ca.dot(c, c) + 1e-6)
                if np.linalg.norm(normals[:, i]) > 0:
                    nc = ca.DM(R_BC.T) @ (R.T @ ca.DM(normals[:, i]))
                    cos_phi = -ca.dot(nc, c) / rho
                    xi = xi * _sig(ca, vis.nu_facing * (cos_phi - vis.cos_facing))
                n = n + xi
                wl = W.vision * lambdas[i]
                if wl > 0:
                    r = math.sqrt(0.5 * wl) * (c / rho - ca.DM([0, 0, 1]))
                    cost = cost + ca.dot(r, r)
            return n, cost

        # Variables and constraints in stage order (x_k, u_k, s_k), as fatrop's structure
        # detection expects: path constraints of stage k, then the gap to stage k + 1.
        opti = ca.Opti()
        X, U, Sl = [], [], []
        for k in range(N + 1):
            X.append(opti.variable(nx))
            if k < N:
                U.append(opti.variable(np_))
            if perception:
                Sl.append(opti.variable())
        x0 = opti.parameter(nx)
        J_total = 0
        n_cap = min(s.n_max, markers.shape[1])
        for k in range(N + 1):
            xk = X[k]
            if k < N:
                opti.subject_to(X[k + 1] == F(X[k], U[k]))
            if k == 0:
                opti.subject_to(X[0] == x0)
            else:
                ep = xk[0:3] - ca.DM(ref["position"][:, k])
                ev = xk[7:10] - ca.DM(ref["velocity"][:, k])
                ew = xk[10:13] - ca.DM(ref["angular_velocity"][:, k])
                qr = ref["orientation"][:, k] / np.linalg.norm(ref["orientation"][:, k])
                qc = ca.DM([qr[0], -qr[1], -qr[2], -qr[3]])
                eq = _log_quat(ca, _quat_mul(ca, qc, xk[3:7]))
                eg = xk[13:] - ca.DM(ref["thrust"][:, k])
                J_total += (
                    ca.dot(ca.DM(wp) * ep, ep)
                    + ca.dot(ca.DM(wv) * ev, ev)
                    + ca.dot(ca.DM(wq) * eq, eq)
                    + ca.dot(ca.DM(ww) * ew, ew)
                    + W.thrust * ca.dot(eg, eg)
                )
                opti.subject_to(opti.bounded(lo, xk[13:], hi))
            if perception:
                if k == 0:  # node 0 is fixed: its slack is unused
                    opti.subject_to(Sl[0] == 0)
                else:
                    n, cost = visible_and_bearing_cost(xk)
                    J_total += cost + s.slack_l1 * Sl[k] + 0.5 * s.slack_l2 * Sl[k] ** 2
                    opti.subject_to(Sl[k] >= 0)
                    opti.subject_to(n + Sl[k] >= s.n_min)
                    if math.isfinite(s.n_max):
                        opti.subject_to(n <= n_cap)
            if k < N:
                du = U[k] - ca.DM(ref["input"][:, k])
                J_total += W.input * ca.dot(du, du)
                opti.subject_to(opti.bounded(rlo, U[k], rhi))
        opti.minimize(J_total)
        if solver is None:
            solver = "fatrop" if ca.has_nlpsol("fatrop") else "ipopt"
        if solver == "fatrop":
            opti.solver(
                "fatrop",
                {
                    "structure_detection": "auto",
                    "expand": True,
                    "print_time": False,
                    "fatrop.print_level": 0,
                    "fatrop.tol": tol,
                    "fatrop.mu_init": 1e-1,
                },
            )
        else:
            opti.solver(
                "ipopt",
                {"expand": True, "print_time": False},
                {"print_level": 0, "tol": tol, "sb": "yes"},
            )
        self.solver = solver
        self.opti, self.X, self.U, self.Sl, self.x0 = opti, X, U, Sl, x0
        self.objective = J_total

    def solve(self, x0: np.ndarray, x_guess: np.ndarray, u_guess: np.ndarray) -> ReferenceResult:
        """Solve from the initial guess (x_guess (N+1, nx), u_guess (N, np))."""
        opti = self.opti
        opti.set_value(self.x0, np.asarray(x0, float))
        for k in range(self.N + 1):
            opti.set_initial(self.X[k], x_guess[k])
            if self.Sl:
                opti.set_initial(self.Sl[k], 0.0)
        for k in range(self.N):
            opti.set_initial(self.U[k], u_guess[k])
        t0 = time.perf_counter()
        try:
            sol = opti.solve()
            ok, get = True, sol.value
            status = str(opti.stats().get("return_status", "solved"))
        except RuntimeError as e:  # not converged: report the last iterate
            ok, get = False, opti.debug.value
            status = str(e).splitlines()[0][:200]
        elapsed = time.perf_counter() - t0
        X = np.array([np.asarray(get(xk)).reshape(-1) for xk in self.X])
        U = np.array([np.asarray(get(uk)).reshape(-1) for uk in self.U])
        return ReferenceResult(U[0].copy(), X, U, elapsed, status, self.solver, ok)
