"""OCP-QP interior-point solver: against OSQP on random controller-sized problems, statuses, warm
start, soft constraints, invalid input, bindings and (with a C compiler) no heap allocation."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from pcnmpc.control import qp as Q

INF = np.inf

# ---- independent reference: the stacked sparse QP solved by OSQP ---------------------------------


class Stacked:
    """min 0.5 w'Pw + c'w s.t. l <= G w <= h for w = [x_0..x_N, u_0..u_{N-1}, sl, su].

    A soft row becomes the two one-sided rows ``C x + D u + sl >= lg``, ``C x + D u - su <= ug``
    plus ``sl, su >= 0``; a hard row stays ``lg <= C x + D u <= ug``.
    """

    def __init__(self, prob: Q.OcpQp) -> None:
        d = prob.dims
        self.dims = d
        self.xoff = np.cumsum([0, *d.nx])
        self.uoff = self.xoff[-1] + np.cumsum([0, *d.nu])
        self.soff = self.uoff[-1] + np.cumsum([0, *d.ns])
        self.nsl = int(self.soff[-1] - self.uoff[-1])
        nw = int(self.soff[-1]) + self.nsl
        pr, pc, pv = [], [], []
        gr, gc, gv = [], [], []
        lo, hi = [], []
        c = np.zeros(nw)
        row = 0
        eq_rows: list[int] = []

        def hess(r0: int, c0: int, M: np.ndarray) -> None:
            ii, jj = np.nonzero(M)
            pr.extend(r0 + ii)
            pc.extend(c0 + jj)
            pv.extend(M[ii, jj])

        def cons(c0: int, M: np.ndarray) -> None:
            M = np.atleast_2d(M)
            ii, jj = np.nonzero(M)
            gr.extend(row + ii)
            gc.extend(c0 + jj)
            gv.extend(M[ii, jj])

        for k in range(d.N + 1):
            x0, u0 = int(self.xoff[k]), int(self.uoff[k])
            sym = lambda M: np.tril(M) + np.tril(M, -1).T  # noqa: E731 (lower triangle is read)
            hess(x0, x0, sym(prob.Q[k]))
            hess(u0, u0, sym(prob.R[k]))
            hess(u0, x0, prob.S[k])
            hess(x0, u0, prob.S[k].T)
            c[x0 : x0 + d.nx[k]] = prob.q[k]
            c[u0 : u0 + d.nu[k]] = prob.r[k]
            if k < d.N:
                cons(x0, prob.A[k])
                cons(u0, prob.B[k])
                cons(int(self.xoff[k + 1]), -np.eye(d.nx[k + 1]))
                lo.append(-prob.b[k])
                hi.append(-prob.b[k])
                eq_rows.extend(range(row, row + d.nx[k + 1]))
                row += d.nx[k + 1]
            for i, j in enumerate(prob.idxbx[k]):
                gr.append(row + i)
                gc.append(x0 + j)
                gv.append(1.0)
            lo.append(prob.lbx[k])
            hi.append(prob.ubx[k])
            row += d.nbx[k]
            for i, j in enumerate(prob.idxbu[k]):
                gr.append(row + i)
                gc.append(u0 + j)
                gv.append(1.0)
            lo.append(prob.lbu[k])
            hi.append(prob.ubu[k])
            row += d.nbu[k]
            soft = {int(r): j for j, r in enumerate(prob.idxs[k])}
            for i in range(d.ng[k]):
                if i not in soft:
                    cons(x0, prob.C[k][i])
                    cons(u0, prob.D[k][i])
                    lo.append(prob.lg[k][i : i + 1])
                    hi.append(prob.ug[k][i : i + 1])
                    row += 1
                    continue
                j = soft[i]
                isl = int(self.soff[k]) + j
                isu = isl + self.nsl
                for side, (islack, sign) in enumerate(((isl, 1.0), (isu, -1.0))):
                    cons(x0, prob.C[k][i])
                    cons(u0, prob.D[k][i])
                    gr.append(row)
                    gc.append(islack)
                    gv.append(sign)
                    lo.append(np.array([prob.lg[k][i] if side == 0 else -INF]))
                    hi.append(np.array([INF if side == 0 else prob.ug[k][i]]))
                    row += 1
                hess(isl, isl, np.array([[prob.Zl[k][j]]]))
                hess(isu, isu, np.array([[prob.Zu[k][j]]]))
                c[isl] = prob.zl[k][j]
                c[isu] = prob.zu[k][j]
        if self.nsl:
            for i in range(2 * self.nsl):
                gr.append(row + i)
                gc.append(int(self.soff[0]) + i)
                gv.append(1.0)
            lo.append(np.zeros(2 * self.nsl))
            hi.append(np.full(2 * self.nsl, INF))
            row += 2 * self.nsl
        self.P = sp.triu(sp.csc_matrix((pv, (pr, pc)), shape=(nw, nw))).tocsc()
        self.c = c
        self.G = sp.csc_matrix((gv, (gr, gc)), shape=(row, nw))
        self.l = np.concatenate(lo)
        self.h = np.concatenate(hi)
        self.eq_rows = np.array(eq_rows, dtype=int)

    def x(self, w: np.ndarray, k: int) -> np.ndarray:
        return w[self.xoff[k] : self.xoff[k + 1]]

    def u(self, w: np.ndarray, k: int) -> np.ndarray:
        return w[self.uoff[k] : self.uoff[k + 1]]


def osqp_solve(prob: Q.OcpQp) -> tuple[str, float, np.ndarray, Stacked]:
    """OSQP with polishing. Tightens eps until the polish succeeds (active set identified) and
    retries with other step sizes rho when ADMM stalls."""
    s = Stacked(prob)
    lo, hi = np.maximum(s.l, -1e30), np.minimum(s.h, 1e30)
    res = None
    for rho in (0.1, 1.0, 10.0):
        for eps in (1e-6, 1e-8, 1e-10):
            solver = osqp.OSQP()
            solver.setup(
                s.P,
                s.c,
                s.G,
                lo,
                hi,
                rho=rho,
                eps_abs=eps,
                eps_rel=eps,
                max_iter=30000,
                polishing=True,
                polish_refine_iter=10,
                verbose=False,
            )
            res = solver.solve(raise_error=False)
            if res.info.status != "solved" or res.info.status_polish == 1:
                break
        if res.info.status in ("solved", "primal infeasible"):
            break
    return res.info.status, res.info.obj_val, res.x, s


# ---- independent KKT check (numpy, from the data and the returned primal-dual point) -------------


def kkt(prob: Q.OcpQp, sol: Q.OcpQpSolution) -> dict[str, float]:
    """Inf-norms of stationarity, dynamics, bound violation, complementarity and dual sign."""
    d = prob.dims
    stat = eq = viol = comp = dual = 0.0
    for k in range(d.N + 1):
        x, u = sol.x[k], sol.u[k]
        sym = lambda M: np.tril(M) + np.tril(M, -1).T  # noqa: E731
        gx = sym(prob.Q[k]) @ x + prob.S[k].T @ u + prob.q[k]
        gu = sym(prob.R[k]) @ u + prob.S[k] @ x + prob.r[k]
        np.subtract.at(gx, prob.idxbx[k], sol.lam_lbx[k] - sol.lam_ubx[k])
        np.subtract.at(gu, prob.idxbu[k], sol.lam_lbu[k] - sol.lam_ubu[k])
        dg = sol.lam_lg[k] - sol.lam_ug[k]
        gx -= prob.C[k].T @ dg
        gu -= prob.D[k].T @ dg
        if k < d.N:
            gx += prob.A[k].T @ sol.pi[k]
            gu += prob.B[k].T @ sol.pi[k]
            eq = max(eq, np.abs(prob.A[k] @ x + prob.B[k] @ u + prob.b[k] - sol.x[k + 1]).max())
        if k > 0:
            gx -= sol.pi[k - 1]
        stat = max(stat, np.abs(gx).max(initial=0), np.abs(gu).max(initial=0))
        idx = prob.idxs[k]
        sl_row = np.zeros(d.ng[k])
        su_row = np.zeros(d.ng[k])
        sl_row[idx] = sol.sl[k]
        su_row[idx] = sol.su[k]
        if d.ns[k]:
            lo_fin = np.isfinite(prob.lg[k][idx])
            up_fin = np.isfinite(prob.ug[k][idx])
            gsl = prob.Zl[k] * sol.sl[k] + prob.zl[k] - sol.lam_lg[k][idx] - sol.lam_ls[k]
            gsu = prob.Zu[k] * sol.su[k] + prob.zu[k] - sol.lam_ug[k][idx] - sol.lam_us[k]
            stat = max(stat, np.abs(gsl[lo_fin]).max(initial=0), np.abs(gsu[up_fin]).max(initial=0))
            # an absent side has no slack at all
            viol = max(viol, np.abs(sol.sl[k][~lo_fin]).max(initial=0))
            viol = max(viol, np.abs(sol.su[k][~up_fin]).max(initial=0))
            viol = max(viol, (-sol.sl[k]).max(initial=0), (-sol.su[k]).max(initial=0))
            comp = max(comp, np.abs(sol.lam_ls[k] * sol.sl[k]).max(initial=0))
            comp = max(comp, np.abs(sol.lam_us[k] * sol.su[k]).max(initial=0))
            dual = max(dual, (-sol.lam_ls[k]).max(initial=0), (-sol.lam_us[k]).max(initial=0))
        rows = [
            (x[prob.idxbx[k]], prob.lbx[k], prob.ubx[k], sol.lam_lbx[k], sol.lam_ubx[k], 0, 0),
            (u[prob.idxbu[k]], prob.lbu[k], prob.ubu[k], sol.lam_lbu[k], sol.lam_ubu[k], 0, 0),
            (
                prob.C[k] @ x + prob.D[k] @ u,
                prob.lg[k],
                prob.ug[k],
                sol.lam_lg[k],
                sol.lam_ug[k],
                sl_row,
                su_row,
            ),
        ]
        for v, lb, ub, ll, lu, sl, su in rows:
            fl, fu = np.isfinite(lb), np.isfinite(ub)
            gl = (v + sl - lb)[fl]
            gu_ = (ub + su - v)[fu]
            viol = max(viol, (-gl).max(initial=0), (-gu_).max(initial=0))
            comp = max(
                comp, np.abs(ll[fl] * gl).max(initial=0), np.abs(lu[fu] * gu_).max(initial=0)
            )
            # absent sides carry no multiplier; present ones are nonnegative
            dual = max(dual, np.abs(ll[~fl]).max(initial=0), np.abs(lu[~fu]).max(initial=0))
            dual = max(dual, (-ll).max(initial=0), (-lu).max(initial=0))
    return {"stat": stat, "eq": eq, "viol": viol, "comp": comp, "dual": dual}


def finite_solution(sol: Q.OcpQpSolution) -> bool:
    fields = ("x", "u", "pi", "lam_lbx", "lam_ubx", "lam_lbu", "lam_ubu", "lam_lg", "lam_ug")
    fields += ("sl", "su", "lam_ls", "lam_us")
    return all(np.isfinite(a).all() for f in fields for a in getattr(sol, f)) and np.isfinite(
        sol.objective
    )


def active_counts(prob: Q.OcpQp, sol: Q.OcpQpSolution, tol: float = 1e-6) -> dict[str, int]:
    box = gen = 0
    for k in range(prob.dims.N + 1):
        xb = sol.x[k][prob.idxbx[k]]
        ub_ = sol.u[k][prob.idxbu[k]]
        box += int(np.sum(np.abs(xb - prob.lbx[k]) < tol) + np.sum(np.abs(xb - prob.ubx[k]) < tol))
        box += int(
            np.sum(np.abs(ub_ - prob.lbu[k]) < tol) + np.sum(np.abs(ub_ - prob.ubu[k]) < tol)
        )
        gen += int(np.sum(sol.lam_lg[k] > 1e-6) + np.sum(sol.lam_ug[k] > 1e-6))
    slack = sum(
        int(np.sum(sol.sl[k] > 1e-6) + np.sum(sol.su[k] > 1e-6)) for k in range(len(sol.sl))
    )
    return {"box": box, "general": gen, "slack": slack}


# ---- 1. random controller-sized problems against OSQP --------------------------------------------

CASES = [(seed, (5, 10, 25)[seed % 3], 16 + seed % 3, 4 + (seed // 3) % 3) for seed in range(108)]


@pytest.fixture(scope="module")
def osqp_results() -> dict:
    return {}


@pytest.mark.parametrize(("seed", "N", "nx", "nu"), CASES)
def test_random_against_osqp(seed: int, N: int, nx: int, nu: int, osqp_results: dict) -> None:
    rng = np.random.default_rng(1000 + seed)
    ng = 1 + seed % 2
    hard_general = seed % 5 == 4  # some problems with hard general rows instead of soft ones
    prob, _ = Q.random_qp(rng, N, nx, nu, ng=ng, soft=not hard_general, nx0=0 if seed % 2 else None)
    solver = Q.OcpQpSolver(prob.dims)
    sol = Q.OcpQpSolution(prob.dims)
    status = solver.solve(prob, sol)
    st = solver.stats
    assert status == Q.QpStatus.Solved, st
    s = solver.settings
    assert st.res_stat <= s.tol_stat and st.res_eq <= s.tol_eq
    assert st.res_ineq <= s.tol_ineq and st.res_comp <= s.tol_comp
    assert 0 < st.iterations <= s.max_iter
    # independent KKT residuals
    r = kkt(prob, sol)
    assert r["stat"] <= 10 * s.tol_stat, r
    assert r["eq"] <= 10 * s.tol_eq, r
    assert r["viol"] <= 10 * s.tol_ineq, r
    assert r["comp"] <= 10 * s.tol_comp, r
    assert r["dual"] <= 1e-12, r
    # OSQP
    ostatus, oobj, w, stk = osqp_solve(prob)
    assert ostatus == "solved"
    assert abs(sol.objective - oobj) <= 1e-6 * max(1.0, abs(oobj))
    scale = 1.0 + max(np.abs(w).max(), 1.0)
    for k in range(N + 1):
        np.testing.assert_allclose(sol.x[k], stk.x(w, k), atol=1e-5 * scale, rtol=0)
        np.testing.assert_allclose(sol.u[k], stk.u(w, k), atol=1e-5 * scale, rtol=0)
    osqp_results[seed] = active_counts(prob, sol)


def _vehicle_like_qp(seed: int, nx: int, nu: int, ng: int) -> Q.OcpQp:
    """A random QP with the vehicles' zero blocks: the last nu states (thrusts) are driven by
    their own inputs only (A rows [0 I], B rows dt I), nothing else enters them, and the general
    rows touch neither the inputs nor the thrusts."""
    rng = np.random.default_rng(seed)
    prob, bar = Q.random_qp(rng, 12, nx, nu, ng=ng, nx0=0)
    t = nx - nu
    for k in range(prob.dims.N):
        A, B = np.array(prob.A[k]), np.array(prob.B[k])
        A[t:, :] = 0.0
        B[t:, :] = 0.08 * np.eye(nu)
        if A.shape[1]:  # (x0 eliminated at node 0)
            A[t:, t:] = np.eye(nu)
            A[:, :3] = np.eye(nx, 3)  # positions enter only themselves
        prob.set_A(k, A)
        prob.set_B(k, B)  # the bounds still hold along the random trajectory:
        prob.set_b(k, bar["x"][k + 1] - A @ bar["x"][k] - B @ bar["u"][k])
    for k in range(prob.dims.N + 1):
        if prob.dims.ng[k]:
            C = np.array(prob.C[k])
            C[:, t:] = 0.0
            prob.set_C(k, C)
            prob.set_D(k, np.zeros_like(np.array(prob.D[k])))
    return prob


def _solved(prob: Q.OcpQp, **settings) -> tuple:
    """(stats, solution) of a solve with these QpSettings fields, which must reach Solved."""
    s = Q.QpSettings()
    for name, value in settings.items():
        setattr(s, name, value)
    solver = Q.OcpQpSolver(prob.dims, s)
    sol = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, sol) == Q.QpStatus.Solved, solver.stats
    return solver.stats, sol


@pytest.mark.parametrize(("nx", "nu", "ng"), [(16, 4, 4), (18, 6, 4), (16, 4, 0), (9, 3, 2)])
def test_structured_path_matches_the_dense_path(nx: int, nu: int, ng: int) -> None:
    """exploit_structure skips exact zero blocks only: the iterates, hence the iteration counts
    and solutions, are those of the dense factorisation up to rounding, and OSQP agrees."""
    prob = _vehicle_like_qp(7 + nx + ng, nx, nu, ng)
    out = []
    for structure in (True, False):
        stats, sol = _solved(prob, exploit_structure=structure)
        # with rows every node has zero blocks (the rows miss inputs and thrusts); without, node 0
        # (inputs only: B' is dense) and node N (no dynamics) have none
        want = (prob.dims.N + 1 if ng else prob.dims.N - 1) if structure else 0
        assert stats.structured_nodes == want
        out.append((stats.iterations, sol))
    (it_s, sol_s), (it_d, sol_d) = out
    assert it_s == it_d
    for k in range(prob.dims.N + 1):
        np.testing.assert_allclose(sol_s.x[k], sol_d.x[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(sol_s.u[k], sol_d.u[k], rtol=0, atol=1e-9)
    ostatus, oobj, _, _ = osqp_solve(prob)
    assert ostatus == "solved"
    assert abs(sol_s.objective - oobj) <= 1e-6 * max(1.0, abs(oobj))


def test_trial_step_is_kept_only_when_certified_and_undone_exactly() -> None:
    """QpSettings.trial_step: in an iteration that would refine, the unrefined step is tried when
    the residual estimate says it converges. Kept only if the true residuals pass (a Solved
    status still means the evaluated residuals); undone, the solve is the one without trials to
    the bit."""
    kept = undone = 0
    for seed in range(36):
        rng = np.random.default_rng(1000 + seed)
        N, nx, nu = (5, 10, 25)[seed % 3], 16 + seed % 3, 4 + (seed // 3) % 3
        prob, _ = Q.random_qp(rng, N, nx, nu, ng=1 + seed % 2, soft=seed % 5 != 4)
        (st, sol), (st0, sol0) = (_solved(prob, trial_step=trial) for trial in (True, False))
        assert st0.trials == 0 and st.trials_kept <= st.trials
        assert st.refinements <= st0.refinements
        kept += st.trials_kept
        undone += st.trials - st.trials_kept
        r = kkt(prob, sol)
        assert max(r["stat"], r["eq"], r["viol"], r["comp"]) <= 10 * 1e-8, r
        if st.trials_kept == 0:  # every trial undone: the same iterates
            assert st.iterations == st0.iterations and sol.objective == sol0.objective
            for k in range(N + 1):
                np.testing.assert_array_equal(sol.x[k], sol0.x[k])
                np.testing.assert_array_equal(sol.lam_lbx[k], sol0.lam_lbx[k])
                np.testing.assert_array_equal(sol.lam_ubu[k], sol0.lam_ubu[k])
            for k in range(N):
                np.testing.assert_array_equal(sol.u[k], sol0.u[k])
                np.testing.assert_array_equal(sol.pi[k], sol0.pi[k])
        else:
            assert st.iterations <= st0.iterations
            assert abs(sol.objective - sol0.objective) <= 1e-7 * max(1.0, abs(sol0.objective))
    assert kept > 0 and undone > 0, (kept, undone)  # both paths exercised
    s = Q.QpSettings()
    s.estimate_residuals = False  # the trial's test is the estimate
    solver = Q.OcpQpSolver(prob.dims, s)
    assert solver.solve(prob, Q.OcpQpSolution(prob.dims)) == Q.QpStatus.Solved
    assert solver.stats.trials == 0


@pytest.mark.parametrize(("nx", "nu", "ng"), [(16, 4, 4), (18, 6, 4), (9, 3, 2)])
def test_affine_step_ends_the_vehicle_like_solves(nx: int, nu: int, ng: int) -> None:
    """At the controller's tolerance the last step of these QPs is the predictor's (no corrector):
    kept because its true residuals pass, and the solution agrees with the one without trials."""
    for seed in range(3):
        prob = _vehicle_like_qp(7 + seed + nx + ng, nx, nu, ng)
        tol = {f"tol_{r}": 3e-5 for r in ("stat", "eq", "ineq", "comp")}
        (st, sol), (st0, sol0) = (_solved(prob, trial_step=t, **tol) for t in (True, False))
        assert st.affine_steps == 1 and st0.affine_steps == 0, (st.affine_steps, st0.affine_steps)
        assert st.iterations <= st0.iterations
        assert max(kkt(prob, sol)[k] for k in ("stat", "eq", "viol", "comp")) <= 3e-4
        assert abs(sol.objective - sol0.objective) <= 1e-4 * max(1.0, abs(sol0.objective))


def test_random_set_has_active_constraints(osqp_results: dict) -> None:
    """The random set exercises every kind of constraint (runs after the parametrized tests)."""
    if len(osqp_results) < len(CASES):
        pytest.skip("needs the full random set in the same session")
    counts = list(osqp_results.values())
    assert all(c["box"] > 0 for c in counts)
    assert sum(c["general"] > 0 for c in counts) >= 0.8 * len(counts)
    assert sum(c["slack"] > 0 for c in counts) >= 0.3 * len(counts)


# ---- 2. infeasibility ----------------------------------------------------------------------------


def _reachable_max(prob: Q.OcpQp, j: int) -> float:
    """max of x_1[j] = (B0 u0 + b0)[j] over the input box (nx[0] == 0)."""
    Bj = prob.B[0][j]
    u = np.where(Bj > 0, prob.ubu[0], prob.lbu[0])
    return float(Bj @ u + prob.b[0][j])


@pytest.mark.parametrize("seed", range(6))
def test_infeasible_box_reported(seed: int) -> None:
    rng = np.random.default_rng(seed)
    prob, _ = Q.random_qp(rng, 10, 16, 4, ng=1, nx0=0)
    j = int(prob.idxbx[1][0])
    prob.lbx[1][0] = _reachable_max(prob, j) + 0.5  # x_1[j] cannot reach its lower bound
    prob.ubx[1][0] = INF
    solver = Q.OcpQpSolver(prob.dims)
    sol = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, sol) == Q.QpStatus.Infeasible, solver.stats
    assert finite_solution(sol)
    assert osqp_solve(prob)[0] == "primal infeasible"


@pytest.mark.parametrize("seed", range(4))
def test_infeasible_general_row_reported(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    prob, _ = Q.random_qp(rng, 10, 17, 5, ng=1, soft=False, nx0=0)
    # a hard general row at node 1 on x_1[j] alone, beyond what the input box can reach
    j = 3
    prob.C[1][:] = 0.0
    prob.C[1][0, j] = 1.0
    prob.D[1][:] = 0.0
    prob.lg[1][:] = -INF
    prob.ug[1][:] = _reachable_min(prob, j) - 0.5  # x_1[j] <= below its reachable minimum
    solver = Q.OcpQpSolver(prob.dims)
    sol = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, sol) == Q.QpStatus.Infeasible, solver.stats
    assert finite_solution(sol)
    assert osqp_solve(prob)[0] == "primal infeasible"


def _reachable_min(prob: Q.OcpQp, j: int) -> float:
    Bj = prob.B[0][j]
    u = np.where(Bj > 0, prob.lbu[0], prob.ubu[0])
    return float(Bj @ u + prob.b[0][j])


def test_crossed_hard_bounds_reported_infeasible() -> None:
    prob, _ = Q.random_qp(np.random.default_rng(7), 5, 16, 4, ng=1)
    prob.lbu[2][1], prob.ubu[2][1] = 1.0, 0.5
    solver = Q.OcpQpSolver(prob.dims)
    sol = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, sol) == Q.QpStatus.Infeasible
    assert finite_solution(sol)


def test_feasible_problems_never_flagged_infeasible() -> None:
    """Tight but feasible boxes (margin down to 1e-3) solve instead of tripping the detector."""
    for seed in range(6):
        prob, _ = Q.random_qp(np.random.default_rng(500 + seed), 10, 16, 4, ng=1, margin=0.06)
        status, sol, st = Q.solve(prob)
        assert status == Q.QpStatus.Solved, st


# ---- 3. soft constraints: exact penalty ----------------------------------------------------------


def _soft_row_problem(lower: float) -> Q.OcpQp:
    """N = 10 problem with a soft lower bound x_1[j] >= lower on a single general row at node 1."""
    rng = np.random.default_rng(42)
    prob, _ = Q.random_qp(rng, 10, 16, 4, ng=1, nx0=0)
    for k in range(prob.dims.N + 1):  # only the row at node 1 stays
        prob.lg[k][:] = -INF
        prob.ug[k][:] = INF
    j = 3
    prob.C[1][:] = 0.0
    prob.C[1][0, j] = 1.0
    prob.D[1][:] = 0.0
    prob.lg[1][0] = lower
    prob.zl[1][0] = 1e4
    prob.Zl[1][0] = 1e-2
    return prob


def test_soft_slack_zero_when_hard_version_feasible() -> None:
    prob = _soft_row_problem(0.0)
    lower = 0.5 * (_reachable_min(prob, 3) + _reachable_max(prob, 3))
    prob.lg[1][0] = lower
    status, sol, st = Q.solve(prob)
    assert status == Q.QpStatus.Solved, st
    assert np.abs(sol.sl[1]).max() < 1e-7
    assert sol.x[1][3] >= lower - 1e-7
    # exact penalty: identical to the hard-constrained problem
    hard_dims = Q.make_dims(
        prob.dims.N, prob.dims.nx, prob.dims.nu, prob.dims.nbx, prob.dims.nbu, prob.dims.ng, 0
    )
    hard = _copy_problem(prob, hard_dims)
    hstatus, hsol, _ = Q.solve(hard)
    assert hstatus == Q.QpStatus.Solved
    for k in range(prob.dims.N + 1):
        np.testing.assert_allclose(sol.x[k], hsol.x[k], atol=1e-6)
    assert sol.objective == pytest.approx(hsol.objective, rel=1e-8)


def test_soft_slack_positive_when_hard_version_infeasible() -> None:
    prob = _soft_row_problem(0.0)
    hard_dims = Q.make_dims(
        prob.dims.N, prob.dims.nx, prob.dims.nu, prob.dims.nbx, prob.dims.nbu, prob.dims.ng, 0
    )
    # the largest x_1[3] the hard constraints allow (LP over the stacked hard problem)
    lp = Stacked(_copy_problem(prob, hard_dims))
    cost = np.zeros(lp.G.shape[1])
    cost[lp.xoff[1] + 3] = -1.0
    eq = lp.l == lp.h
    G = lp.G.tocsr()
    fin_h = ~eq & np.isfinite(lp.h)
    fin_l = ~eq & np.isfinite(lp.l)
    from scipy.optimize import linprog

    out = linprog(
        cost,
        A_ub=sp.vstack([G[fin_h], -G[fin_l]]),
        b_ub=np.concatenate([lp.h[fin_h], -lp.l[fin_l]]),
        A_eq=G[eq],
        b_eq=lp.l[eq],
        bounds=(None, None),
        method="highs",
    )
    assert out.status == 0
    vmax = -out.fun
    prob.lg[1][0] = vmax + 0.7
    status, sol, st = Q.solve(prob)
    assert status == Q.QpStatus.Solved, st
    # the row is active with a slack that is at least the unavoidable violation, and close to it
    # (zl = 1e4 outweighs the motion cost almost everywhere)
    assert sol.x[1][3] + sol.sl[1][0] == pytest.approx(vmax + 0.7, abs=1e-7)
    assert 0.7 - 1e-7 <= sol.sl[1][0] <= 0.71
    assert sol.lam_lg[1][0] > 1e3  # the multiplier sits near the exact penalty
    ostatus, oobj, w, stk = osqp_solve(prob)
    assert ostatus == "solved"
    assert sol.objective == pytest.approx(oobj, rel=1e-6)
    assert sol.sl[1][0] == pytest.approx(w[stk.soff[1]], abs=1e-6)
    # and its hard version is infeasible
    hstatus, _, _ = Q.solve(_copy_problem(prob, hard_dims))
    assert hstatus == Q.QpStatus.Infeasible


def _copy_problem(prob: Q.OcpQp, dims: Q.OcpQpDims) -> Q.OcpQp:
    out = Q.OcpQp(dims)
    for f in ("A", "B", "b", "Q", "S", "R", "q", "r", "idxbx", "idxbu", "lbx", "ubx", "lbu", "ubu"):
        setattr(out, f, getattr(prob, f))
    for f in ("C", "D", "lg", "ug"):
        setattr(out, f, getattr(prob, f))
    return out


# ---- 4. eliminated initial state, warm start -----------------------------------------------------


def test_eliminated_x0_matches_fixed_x0() -> None:
    """nx[0] = 0 with b_0 = A_0 x0 + b_0 equals nx[0] = nx with x0 fixed by an equality box."""
    rng = np.random.default_rng(3)
    full, ref = Q.random_qp(rng, 10, 16, 4, ng=1)
    d = full.dims
    x0 = ref["x"][0]  # keeps the built-in feasible trajectory feasible
    fdims = Q.make_dims(d.N, d.nx, d.nu, [16] + d.nbx[1:], d.nbu, d.ng, d.ns)
    fixed = Q.OcpQp(fdims)
    for f in ("A", "B", "b", "Q", "S", "R", "q", "r", "lbu", "ubu", "idxbu", "C", "D", "lg", "ug"):
        setattr(fixed, f, getattr(full, f))
    for f in ("idxs", "Zl", "Zu", "zl", "zu"):
        setattr(fixed, f, getattr(full, f))
    for k in range(1, d.N + 1):
        for f in ("idxbx", "lbx", "ubx"):
            getattr(fixed, f)[k][:] = getattr(full, f)[k]
    fixed.lbx[0][:] = x0
    fixed.ubx[0][:] = x0
    # at node 0 only the inputs take part in the general rows
    fixed.C[0][:] = 0.0
    full.C[0][:] = 0.0
    edims = Q.make_dims(d.N, d.nx, d.nu, d.nbx, d.nbu, d.ng, d.ns, nx0=0)
    elim = Q.OcpQp(edims)
    for f in ("Q", "S", "R", "q", "r", "idxbx", "idxbu", "lbx", "ubx", "lbu", "ubu"):
        for k in range(1, d.N + 1):
            getattr(elim, f)[k][:] = getattr(full, f)[k]
    for f in ("C", "D", "lg", "ug", "idxs", "Zl", "Zu", "zl", "zu"):
        for k in range(d.N + 1):
            if f != "C" or k > 0:
                getattr(elim, f)[k][:] = getattr(full, f)[k]
    for f in ("R", "idxbu", "lbu", "ubu", "D"):
        getattr(elim, f)[0][:] = getattr(full, f)[0]
    elim.r[0][:] = full.r[0] + full.S[0] @ x0
    for k in range(d.N):
        elim.B[k][:] = full.B[k]
        elim.b[k][:] = full.b[k] + (full.A[0] @ x0 if k == 0 else 0.0)
        if k > 0:
            elim.A[k][:] = full.A[k]
    s1, sol1, st1 = Q.solve(fixed)
    s2, sol2, st2 = Q.solve(elim)
    assert s1 == Q.QpStatus.Solved, st1
    assert s2 == Q.QpStatus.Solved, st2
    assert sol2.x[0].size == 0
    np.testing.assert_allclose(sol1.x[0], x0, atol=1e-7)
    for k in range(d.N + 1):
        np.testing.assert_allclose(sol1.u[k], sol2.u[k], atol=1e-6)
        if k > 0:
            np.testing.assert_allclose(sol1.x[k], sol2.x[k], atol=1e-6)
    const = 0.5 * x0 @ full.Q[0] @ x0 + full.q[0] @ x0
    assert sol1.objective == pytest.approx(sol2.objective + const, rel=1e-8, abs=1e-8)


def _perturb(prob: Q.OcpQp, rng: np.random.Generator, eps: float) -> None:
    for k in range(prob.dims.N):
        prob.b[k][:] += eps * rng.normal(size=prob.b[k].shape)
    for k in range(prob.dims.N + 1):
        prob.q[k][:] += 10 * eps * rng.normal(size=prob.q[k].shape)


@pytest.mark.parametrize("seed", range(5))
def test_warm_start_reduces_iterations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    prob, _ = Q.random_qp(rng, 25, 16, 4, ng=1, nx0=0, margin=0.5)
    solver = Q.OcpQpSolver(prob.dims)
    sol = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, sol) == Q.QpStatus.Solved
    cold_same = solver.stats.iterations
    ref_x = [x.copy() for x in sol.x]
    # same problem from its own solution
    solver.settings.warm_start = True
    assert solver.solve(prob, sol) == Q.QpStatus.Solved
    assert solver.stats.iterations < cold_same
    assert solver.stats.iterations <= 6
    for k in range(prob.dims.N + 1):
        np.testing.assert_allclose(sol.x[k], ref_x[k], atol=1e-6)
    # a slightly different problem (the RTI case) from the previous solution
    _perturb(prob, rng, 1e-3)
    solver.settings.warm_start = False
    cold = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, cold) == Q.QpStatus.Solved
    cold_its = solver.stats.iterations
    solver.settings.warm_start = True
    assert solver.solve(prob, sol) == Q.QpStatus.Solved
    assert solver.stats.iterations <= cold_its
    assert sol.objective == pytest.approx(cold.objective, rel=1e-8)


def _hover_mpc(N: int, x0: np.ndarray) -> tuple[Q.OcpQp, tuple[np.ndarray, ...]]:
    """Linear MPC of a quadrotor linearised at hover: x = [p, theta, v, w, thrusts] (16), u = thrust
    rates (4), exact discretisation; thrust and rate boxes, a soft tilt row with an L1 penalty."""
    from scipy.linalg import expm

    nx, nu, g, dt = 16, 4, 9.81, 0.08
    Ac = np.zeros((nx + nu + 1, nx + nu + 1))
    Ac[0:3, 6:9] = np.eye(3)
    Ac[3:6, 9:12] = np.eye(3)
    Ac[6, 4], Ac[7, 3] = g, -g
    Ac[8, 12:16] = 1.0
    Ac[8, -1] = -g
    arm, c = 0.2, 0.02
    Gt = np.array([[0, arm, 0, -arm], [-arm, 0, arm, 0], [-c, c, -c, c]])
    Ac[9:12, 12:16] = np.diag([100.0, 100.0, 50.0]) @ Gt
    Ac[12:16, nx : nx + nu] = np.eye(4)
    E = expm(Ac * dt)
    Ad, Bd, bd = E[:nx, :nx], E[:nx, nx : nx + nu], E[:nx, -1]
    dims = Q.make_dims(N, nx, nu, nbx=4, nbu=4, ng=1, ns=1, nx0=0)
    qp = Q.OcpQp(dims)
    W = np.diag([10.0] * 3 + [1.0] * 6 + [0.1] * 3 + [0.01] * 4)
    ref = np.r_[np.zeros(12), np.full(4, g / 4)]
    for k in range(N + 1):
        if k < N:
            qp.B[k][:] = Bd
            qp.b[k][:] = bd
            if k > 0:
                qp.A[k][:] = Ad
            qp.R[k][:] = 0.05 * np.eye(4)
            qp.lbu[k][:], qp.ubu[k][:] = -20.0, 20.0
        if k > 0:
            w = 5.0 if k == N else 1.0
            qp.Q[k][:] = w * W
            qp.q[k][:] = -w * W @ ref
            qp.idxbx[k][:] = np.arange(12, 16)
            qp.lbx[k][:], qp.ubx[k][:] = 0.2, 6.0
            qp.C[k][0, 3] = qp.C[k][0, 4] = 1.0
            qp.ug[k][:] = 0.25
            qp.zu[k][:], qp.Zu[k][:] = 1e3, 1.0
    qp.b[0][:] = Ad @ x0 + bd
    return qp, (Ad, Bd, bd)


def _shift(sol: Q.OcpQpSolution, N: int) -> None:
    """The previous solution moved one node ahead (the RTI warm start)."""
    for k in range(N - 1):
        for f in ("u", "pi", "lam_lbu", "lam_ubu"):
            getattr(sol, f)[k][:] = getattr(sol, f)[k + 1]
    for k in range(1, N):
        for f in ("x", "lam_lbx", "lam_ubx", "lam_lg", "lam_ug", "sl", "su", "lam_ls", "lam_us"):
            getattr(sol, f)[k][:] = getattr(sol, f)[k + 1]


def test_warm_start_in_closed_loop_mpc() -> None:
    """A 2 m step of a hover-linearised quadrotor over 40 MPC steps: every warm-started solve
    matches the cold one and the warm starts need fewer iterations in total."""
    N = 25
    x = np.r_[2.0, -1.0, 1.0, np.zeros(9), np.full(4, 9.81 / 4)]
    qp, (Ad, Bd, bd) = _hover_mpc(N, x)
    warm, cold = Q.OcpQpSolver(qp.dims), Q.OcpQpSolver(qp.dims)
    wsol, csol = Q.OcpQpSolution(qp.dims), Q.OcpQpSolution(qp.dims)
    warm_its, cold_its = [], []
    for step in range(40):
        qp.b[0][:] = Ad @ x + bd
        assert warm.solve(qp, wsol) == Q.QpStatus.Solved, warm.stats
        assert cold.solve(qp, csol) == Q.QpStatus.Solved, cold.stats
        assert wsol.objective == pytest.approx(csol.objective, rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(wsol.u[0], csol.u[0], atol=1e-6)
        if step > 0:
            warm_its.append(warm.stats.iterations)
            cold_its.append(cold.stats.iterations)
        x = Ad @ x + Bd @ wsol.u[0] + bd
        _shift(wsol, N)
        warm.settings.warm_start = True
    assert np.abs(x[:3]).max() < 0.05  # the step is done
    assert sum(warm_its) < 0.7 * sum(cold_its)
    assert max(w - c for w, c in zip(warm_its, cold_its, strict=True)) <= 2


def test_warm_started_infeasible_problem_reported() -> None:
    """A warm start from a feasible neighbour's solution still ends Infeasible (cold restart)."""
    rng = np.random.default_rng(4)
    prob, _ = Q.random_qp(rng, 10, 16, 4, ng=1, nx0=0)
    solver = Q.OcpQpSolver(prob.dims)
    sol = Q.OcpQpSolution(prob.dims)
    assert solver.solve(prob, sol) == Q.QpStatus.Solved
    prob.lbx[1][0] = _reachable_max(prob, int(prob.idxbx[1][0])) + 0.5
    prob.ubx[1][0] = INF
    solver.settings.warm_start = True
    assert solver.solve(prob, sol) == Q.QpStatus.Infeasible, solver.stats
    assert solver.stats.restarts == 1
    assert finite_solution(sol)


def test_warm_start_with_nan_guess_falls_back_to_cold() -> None:
    prob, _ = Q.random_qp(np.random.default_rng(9), 5, 16, 4, ng=1)
    s = Q.QpSettings()
    s.warm_start = True
    sol = Q.OcpQpSolution(prob.dims)
    sol.x[2][0] = np.nan
    status, sol, st = Q.solve(prob, s, sol)
    assert status == Q.QpStatus.Solved
    assert finite_solution(sol)


# ---- 5. bounds and sizes edge cases --------------------------------------------------------------


def test_unconstrained_lq_matches_dense_kkt_in_one_iteration() -> None:
    rng = np.random.default_rng(4)
    prob, _ = Q.random_qp(rng, 8, 6, 3, ng=1)
    for k in range(prob.dims.N + 1):  # every bound absent (infinite) on both sides
        for f in ("lbx", "lbu", "lg"):
            getattr(prob, f)[k][:] = -INF
        for f in ("ubx", "ubu", "ug"):
            getattr(prob, f)[k][:] = INF
    status, sol, st = Q.solve(prob)
    assert status == Q.QpStatus.Solved
    assert st.iterations == 1
    assert finite_solution(sol)
    s = Stacked(prob)
    neq = len(s.eq_rows)
    nxu = int(s.soff[0])  # x and u only: absent soft sides have no slack variables
    P = (s.P + s.P.T - sp.diags(s.P.diagonal())).toarray()[:nxu, :nxu]
    E = s.G.toarray()[s.eq_rows, :nxu]
    K = np.block([[P, E.T], [E, np.zeros((neq, neq))]])
    wsol = np.linalg.solve(K, np.concatenate([-s.c[:nxu], s.l[s.eq_rows]]))
    for k in range(prob.dims.N + 1):
        np.testing.assert_allclose(sol.x[k], s.x(wsol, k), atol=1e-9)
        np.testing.assert_allclose(sol.u[k], s.u(wsol, k), atol=1e-9)


def test_one_sided_and_absent_bounds_give_no_nan() -> None:
    prob, _ = Q.random_qp(np.random.default_rng(12), 10, 16, 4, ng=2, one_sided=1.0)
    for k in range(prob.dims.N + 1):
        prob.lbx[k][::2] = -INF
        prob.ubu[k][1::2] = INF
    status, sol, st = Q.solve(prob)
    assert status == Q.QpStatus.Solved, st
    assert finite_solution(sol)
    r = kkt(prob, sol)
    assert r["stat"] < 1e-7 and r["viol"] < 1e-7 and r["dual"] < 1e-12


def test_max_iterations_status_and_finite_output() -> None:
    prob, _ = Q.random_qp(np.random.default_rng(13), 10, 16, 4, ng=1)
    s = Q.QpSettings()
    s.max_iter = 3
    status, sol, st = Q.solve(prob, s)
    assert status == Q.QpStatus.MaxIterations
    assert st.iterations == 3
    assert finite_solution(sol)


def test_single_stage_and_mixed_sizes() -> None:
    """Per-node sizes may differ (here nx 3 -> 5 -> 2, a node without inputs)."""
    dims = Q.make_dims(
        2, [3, 5, 2], [2, 0, 0], nbx=[1, 2, 1], nbu=[2, 0, 0], ng=[1, 0, 1], ns=[1, 0, 0]
    )
    prob = Q.OcpQp(dims)
    rng = np.random.default_rng(0)
    for k in range(2):
        prob.A[k][:] = rng.normal(size=prob.A[k].shape)
        prob.B[k][:] = rng.normal(size=prob.B[k].shape)
        prob.b[k][:] = rng.normal(size=prob.b[k].shape)
    for k in range(3):
        n = dims.nx[k]
        prob.Q[k][:] = np.eye(n)
        prob.q[k][:] = 5 * rng.normal(size=n)
        prob.lbx[k][:] = -0.3
        prob.ubx[k][:] = 0.3
    prob.R[0][:] = np.eye(2)
    prob.lbu[0][:] = -1
    prob.ubu[0][:] = 1
    prob.C[0][:] = 1.0
    prob.D[0][:] = 1.0
    prob.lg[0][:] = 0.5
    prob.zl[0][:] = 100.0
    prob.C[2][:] = [1.0, -1.0]
    prob.ug[2][:] = 0.1
    status, sol, st = Q.solve(prob)
    assert status == Q.QpStatus.Solved, st
    ostatus, oobj, _, _ = osqp_solve(prob)
    assert ostatus == "solved"
    assert sol.objective == pytest.approx(oobj, rel=1e-6)
    r = kkt(prob, sol)
    assert max(r.values()) < 1e-7


@pytest.fixture
def generic_kernels():
    from pcnmpc import _core

    name = _core._qp_kernels(True)
    yield name
    _core._qp_kernels(False)


@pytest.mark.parametrize("seed", range(4))
def test_generic_kernels_agree_with_the_default_ones(seed: int, generic_kernels: str) -> None:
    """The portable (2-wide) kernels give the same iterates as the AVX2/FMA ones when present."""
    from pcnmpc import _core

    assert generic_kernels == "generic"
    rng = np.random.default_rng(300 + seed)
    prob, _ = Q.random_qp(rng, (5, 25)[seed % 2], 16 + seed % 3, 4 + seed % 3, ng=2, nx0=0)
    status, gen, st = Q.solve(prob)
    assert status == Q.QpStatus.Solved, st
    assert max(kkt(prob, gen).values()) < 1e-7
    _core._qp_kernels(False)
    status, ref, st2 = Q.solve(prob)
    assert status == Q.QpStatus.Solved
    assert st2.iterations == st.iterations
    for k in range(prob.dims.N + 1):
        np.testing.assert_allclose(gen.x[k], ref.x[k], atol=1e-9)
    _core._qp_kernels(True)


# ---- 6. invalid input ----------------------------------------------------------------------------


def _base() -> Q.OcpQp:
    return Q.random_qp(np.random.default_rng(21), 5, 16, 4, ng=1)[0]


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda p: p.Q[2].__setitem__((0, 0), np.nan),
        lambda p: p.A[1].__setitem__((3, 2), np.inf),
        lambda p: p.q[0].__setitem__(1, np.nan),
        lambda p: p.lbx[1].__setitem__(0, np.nan),
        lambda p: p.lbx[1].__setitem__(0, np.inf),  # lower bound +inf
        lambda p: p.ug[1].__setitem__(0, -np.inf),  # upper bound -inf
        lambda p: p.zl[2].__setitem__(0, np.nan),
        lambda p: p.Zl[2].__setitem__(0, -1.0),
        lambda p: p.idxbx[3].__setitem__(0, 99),
        lambda p: p.idxbu[3].__setitem__(0, -1),
        lambda p: p.idxs[3].__setitem__(0, 5),
        # The scan rides on the setup's copies: every datum it copies, the upper triangle of Q
        # (not read by the solver) included.
        lambda p: p.B[1].__setitem__((0, 3), np.inf),
        lambda p: p.b[4].__setitem__(15, np.nan),
        lambda p: p.R[0].__setitem__((1, 1), -np.inf),
        lambda p: p.S[3].__setitem__((3, 15), np.nan),
        lambda p: p.Q[2].__setitem__((0, 15), np.nan),
        lambda p: p.C[2].__setitem__((0, 14), np.inf),
        lambda p: p.D[1].__setitem__((0, 2), np.nan),
        lambda p: p.Zu[3].__setitem__(0, np.inf),
        # the inner nodes' fixed-size copies (nu, nx = 4, 16), their last entries
        lambda p: p.q[2].__setitem__(15, np.nan),
        lambda p: p.r[2].__setitem__(3, np.inf),
        lambda p: p.R[2].__setitem__((3, 3), np.nan),
        lambda p: p.A[3].__setitem__((15, 15), -np.inf),
        lambda p: p.B[3].__setitem__((15, 3), np.nan),
    ],
    ids=[
        "Q-nan",
        "A-inf",
        "q-nan",
        "lbx-nan",
        "lbx+inf",
        "ug-inf",
        "zl-nan",
        "Zl<0",
        "idxbx",
        "idxbu",
        "idxs",
        "B-inf",
        "b-nan",
        "R-inf",
        "S-nan",
        "Qupper-nan",
        "C-inf",
        "D-nan",
        "Zu-inf",
        "q-inner-nan",
        "r-inner-inf",
        "R-inner-nan",
        "A-last-inf",
        "B-last-nan",
    ],
)
def test_invalid_input_reported(corrupt) -> None:
    prob = _base()
    corrupt(prob)
    status, sol, st = Q.solve(prob)
    assert status == Q.QpStatus.InvalidInput
    assert st.status == Q.QpStatus.InvalidInput
    assert finite_solution(sol)


def test_duplicate_soft_index_reported() -> None:
    dims = Q.make_dims(3, 4, 2, ng=2, ns=2)
    prob = Q.OcpQp(dims)
    prob.idxs[1][:] = [1, 1]
    assert Q.solve(prob)[0] == Q.QpStatus.InvalidInput


def test_api_misuse_raises() -> None:
    prob = _base()
    with pytest.raises(ValueError, match=r"OcpQp.A\[0\]: expected shape \(16, 16\)"):
        prob.set_A(0, np.zeros((16, 15)))
    with pytest.raises(ValueError, match="list of 5"):
        prob.A = [np.zeros((16, 16))] * 4
    with pytest.raises(IndexError):
        prob.set_b(7, np.zeros(16))
    other = Q.make_dims(5, 16, 4)
    with pytest.raises(ValueError, match="differ"):
        Q.OcpQpSolver(other).solve(prob, Q.OcpQpSolution(other))
    with pytest.raises(ValueError, match="nu"):
        Q.OcpQpDims(
            N=1, nx=[2, 2], nu=[1, 1], nbx=[0, 0], nbu=[0, 0], ng=[0, 0], ns=[0, 0]
        ).validate()
    with pytest.raises(ValueError):
        Q.OcpQp(Q.OcpQpDims(N=1, nx=[2], nu=[1, 0], nbx=[0, 0], nbu=[0, 0], ng=[0, 0], ns=[0, 0]))


# ---- 7. bindings -------------------------------------------------------------------------------


def test_lists_are_views_and_setters_copy() -> None:
    prob = _base()
    A1 = prob.A[1]
    A1[0, 0] = 123.0
    assert prob.A[1][0, 0] == 123.0  # in-place write through the view
    M = np.arange(16.0 * 16).reshape(16, 16)
    prob.set_A(1, M)
    assert np.array_equal(prob.A[1], M)
    M[0, 0] = -1.0
    assert prob.A[1][0, 0] == 0.0  # set_ copies
    prob.Q = [np.eye(16)] * 6
    assert np.array_equal(prob.Q[5], np.eye(16))
    assert prob.idxbx[0].dtype == np.int32
    solver = Q.OcpQpSolver(prob.dims)
    solver.settings.max_iter = 7
    assert solver.settings.max_iter == 7
    status = solver.solve(prob, Q.OcpQpSolution(prob.dims))
    assert status in (Q.QpStatus.Solved, Q.QpStatus.MaxIterations)
    st = solver.stats
    assert st.solve_time_us > 0 and st.iterations > 0
    assert "QpStats(status=" in repr(st)


# ---- 8. no heap allocation inside solve() (LD_PRELOAD counting malloc) -------------------------

_COUNTER_C = r"""
#include <stddef.h>
extern void* __libc_malloc(size_t);
extern void* __libc_calloc(size_t, size_t);
extern void* __libc_realloc(void*, size_t);
extern void* __libc_memalign(size_t, size_t);
static long counter = 0;
static int active = 0;
void* malloc(size_t n) { if (active) ++counter; return __libc_malloc(n); }
void* calloc(size_t a, size_t b) { if (active) ++counter; return __libc_calloc(a, b); }
void* realloc(void* p, size_t n) { if (active) ++counter; return __libc_realloc(p, n); }
int posix_memalign(void** p, size_t a, size_t n) {
  if (active) ++counter; *p = __libc_memalign(a, n); return *p ? 0 : 12; }
void* aligned_alloc(size_t a, size_t n) { if (active) ++counter; return __libc_memalign(a, n); }
void* memalign(size_t a, size_t n) { if (active) ++counter; return __libc_memalign(a, n); }
void count_start(void) { counter = 0; active = 1; }
long count_stop(void) { active = 0; return counter; }
"""

_COUNTER_PY = r"""
import ctypes, sys
import numpy as np
from pcnmpc.control import qp as Q
lib = ctypes.CDLL(sys.argv[1])
lib.count_stop.restype = ctypes.c_long
prob, _ = Q.random_qp(np.random.default_rng(0), 10, 16, 4, ng=2)
solver = Q.OcpQpSolver(prob.dims)
sol = Q.OcpQpSolution(prob.dims)
solver._solve_repeat(prob, sol, 2)
counts = []
for n in (1, 6):
    for warm in (False, True):
        solver.settings.warm_start = warm
        lib.count_start()
        solver._solve_repeat(prob, sol, n)
        counts.append(lib.count_stop())
print(counts[0], counts[1], counts[2], counts[3], solver.stats.iterations)
"""


def counting_allocator(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    """The counting allocator built into ``tmp_path`` (skips without a C compiler), and the
    environment that preloads it into a child Python."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler for the counting allocator")
    src = tmp_path / "count.c"
    src.write_text(_COUNTER_C)
    lib = tmp_path / "libcount.so"
    subprocess.run([cc, "-O1", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    env = dict(os.environ, LD_PRELOAD=str(lib), PYTHONPATH=os.pathsep.join(sys.path))
    env["OPENBLAS_NUM_THREADS"] = "1"  # no allocating helper threads during the count
    return lib, env


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc LD_PRELOAD")
def test_solve_does_not_allocate(tmp_path: Path) -> None:
    lib, env = counting_allocator(tmp_path)
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(_COUNTER_PY))
    out = subprocess.run(
        [sys.executable, str(script), str(lib)], env=env, check=True, capture_output=True, text=True
    )
    cold1, warm1, cold6, warm6, iterations = map(int, out.stdout.split())
    assert iterations > 1
    # Whatever the Python call itself allocates is the same for 1 and 6 solves: the solves add 0.
    assert cold6 == cold1
    assert warm6 == warm1
