"""OCP-QP interior-point solver against OSQP on random controller-sized problems, plus statuses."""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from pcnmpc import qp as Q

# ---- independent reference: the stacked sparse QP solved by OSQP ---------------------------------


def stacked(prob: Q.OcpQp) -> dict:
    """Sparse stacked formulation of ``prob``: min 0.5 w'Pw + c'w s.t. l <= G w <= h.

    w = [x_0..x_N, u_0..u_{N-1}, sl (all soft rows), su]; soft rows become two one-sided rows
    ``C x + D u + sl >= lg`` and ``C x + D u - su <= ug`` plus ``sl, su >= 0``.
    """
    d = prob.dims
    N = d.N
    xoff = np.cumsum([0, *d.nx])
    uoff = xoff[-1] + np.cumsum([0, *d.nu])
    soff = uoff[-1] + np.cumsum([0, *d.ns])
    nsl = soff[-1] - uoff[-1]
    nw = soff[-1] + nsl
    P = sp.lil_matrix((nw, nw))
    c = np.zeros(nw)
    rows: list[sp.spmatrix] = []
    lo: list[np.ndarray] = []
    hi: list[np.ndarray] = []

    def block(nr: int) -> sp.lil_matrix:
        return sp.lil_matrix((nr, nw))

    for k in range(N + 1):
        xs = slice(xoff[k], xoff[k + 1])
        us = slice(uoff[k], uoff[k + 1])
        P[xs, xs] = np.tril(prob.Q[k]) + np.tril(prob.Q[k], -1).T
        P[us, us] = np.tril(prob.R[k]) + np.tril(prob.R[k], -1).T
        P[us, xs] = prob.S[k]
        P[xs, us] = prob.S[k].T
        c[xs] = prob.q[k]
        c[us] = prob.r[k]
        if k < N:
            G = block(d.nx[k + 1])
            G[:, xs] = prob.A[k]
            G[:, us] = prob.B[k]
            G[:, slice(xoff[k + 1], xoff[k + 2])] = -np.eye(d.nx[k + 1])
            rows.append(G)
            lo.append(-prob.b[k])
            hi.append(-prob.b[k])
        if d.nbx[k]:
            G = block(d.nbx[k])
            for i, j in enumerate(prob.idxbx[k]):
                G[i, xoff[k] + j] = 1.0
            rows.append(G)
            lo.append(prob.lbx[k])
            hi.append(prob.ubx[k])
        if d.nbu[k]:
            G = block(d.nbu[k])
            for i, j in enumerate(prob.idxbu[k]):
                G[i, uoff[k] + j] = 1.0
            rows.append(G)
            lo.append(prob.lbu[k])
            hi.append(prob.ubu[k])
        soft = {int(r): j for j, r in enumerate(prob.idxs[k])}
        for i in range(d.ng[k]):
            if i not in soft:
                G = block(1)
                G[0, xs] = prob.C[k][i]
                G[0, us] = prob.D[k][i]
                rows.append(G)
                lo.append(prob.lg[k][i : i + 1])
                hi.append(prob.ug[k][i : i + 1])
                continue
            j = soft[i]
            isl, isu = soff[k] + j, soff[k] + j + nsl
            G = block(2)
            G[:, xs] = np.vstack([prob.C[k][i], prob.C[k][i]])
            G[:, us] = np.vstack([prob.D[k][i], prob.D[k][i]])
            G[0, isl] = 1.0
            G[1, isu] = -1.0
            rows.append(G)
            lo.append(np.array([prob.lg[k][i], -np.inf]))
            hi.append(np.array([np.inf, prob.ug[k][i]]))
            P[isl, isl] = prob.Zl[k][j]
            P[isu, isu] = prob.Zu[k][j]
            c[isl] = prob.zl[k][j]
            c[isu] = prob.zu[k][j]
    if nsl:
        G = block(2 * nsl)
        G[:, soff[0] :] = np.eye(2 * nsl)
        rows.append(G)
        lo.append(np.zeros(2 * nsl))
        hi.append(np.full(2 * nsl, np.inf))
    return {
        "P": sp.csc_matrix(sp.triu(P.tocsc())),
        "c": c,
        "G": sp.vstack(rows).tocsc(),
        "l": np.concatenate(lo),
        "h": np.concatenate(hi),
        "xoff": xoff,
        "uoff": uoff,
        "soff": soff,
        "nsl": nsl,
    }


def osqp_solve(prob: Q.OcpQp) -> tuple[str, float, np.ndarray, dict]:
    s = stacked(prob)
    solver = osqp.OSQP()
    solver.setup(
        s["P"],
        s["c"],
        s["G"],
        np.maximum(s["l"], -1e30),
        np.minimum(s["h"], 1e30),
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=200000,
        polishing=True,
        polish_refine_iter=10,
        verbose=False,
    )
    res = solver.solve()
    return res.info.status, res.info.obj_val, res.x, s
