"""Structure-exploiting OCP-QP solver (Mehrotra interior point, Riccati Newton step).

The problem, for nodes ``k = 0..N`` (no input at ``N``)::

    min  sum_k 0.5 x'Qx + u'Sx + 0.5 u'Ru + q'x + r'u
         + sum_soft 0.5 Zl sl^2 + zl sl + 0.5 Zu su^2 + zu su
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k
         lbx <= x_k[idxbx] <= ubx,  lbu <= u_k[idxbu] <= ubu
         lg - sl <= C_k x_k + D_k u_k <= ug + su,  sl, su >= 0   (sl = su = 0 on rows not in idxs)

Infinite bounds are absent constraints; only the lower triangles of ``Q`` and ``R`` are read. The
dynamics multipliers follow ``+ pi_k'(A x_k + B u_k + b_k - x_{k+1})`` in the Lagrangian and every
inequality multiplier is nonnegative.

The per-node fields of :class:`OcpQp` and :class:`OcpQpSolution` are lists of numpy arrays that
view the C++ storage: ``qp.Q[3][:] = M`` writes in place, ``qp.set_Q(3, M)`` copies with a shape
check and ``qp.Q = [...]`` replaces all nodes (shape checked).

Example::

    from pcnmpc import qp
    dims = qp.make_dims(N=25, nx=16, nu=4, nbx=4, nbu=4, ng=1, ns=1, nx0=0)
    prob = qp.OcpQp(dims)
    ...  # fill prob.A, prob.B, ...
    solver = qp.OcpQpSolver(dims)
    sol = qp.OcpQpSolution(dims)
    status = solver.solve(prob, sol)   # qp.QpStatus.Solved
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._core import (
    OcpQp,
    OcpQpDims,
    OcpQpSolution,
    OcpQpSolver,
    QpSettings,
    QpStats,
    QpStatus,
)

__all__ = [
    "OcpQp",
    "OcpQpDims",
    "OcpQpSolution",
    "OcpQpSolver",
    "QpSettings",
    "QpStats",
    "QpStatus",
    "benchmark",
    "make_dims",
    "random_qp",
    "solve",
]

IntOrList = int | Sequence[int]


def _per_node(value: IntOrList, n1: int, name: str) -> list[int]:
    if isinstance(value, int | np.integer):
        return [int(value)] * n1
    out = [int(v) for v in value]
    if len(out) != n1:
        raise ValueError(f"make_dims: {name} must be an int or have N+1 = {n1} entries")
    return out


def make_dims(
    N: int,
    nx: IntOrList,
    nu: IntOrList,
    nbx: IntOrList = 0,
    nbu: IntOrList = 0,
    ng: IntOrList = 0,
    ns: IntOrList = 0,
    nx0: int | None = None,
) -> OcpQpDims:
    """Build (and validate) :class:`OcpQpDims` from ints (same at every node) or per-node lists.

    With ints, ``nu[N]`` and ``nbu[N]`` are set to 0. ``nx0`` overrides ``nx[0]`` (0 when the
    caller eliminates the initial state; ``nbx[0]`` is then clipped to 0 as well).
    """
    n1 = N + 1
    d = OcpQpDims(
        N=N,
        nx=_per_node(nx, n1, "nx"),
        nu=_per_node(nu, n1, "nu"),
        nbx=_per_node(nbx, n1, "nbx"),
        nbu=_per_node(nbu, n1, "nbu"),
        ng=_per_node(ng, n1, "ng"),
        ns=_per_node(ns, n1, "ns"),
    )
    if isinstance(nu, int | np.integer):
        d.nu = d.nu[:N] + [0]
    if isinstance(nbu, int | np.integer):
        d.nbu = d.nbu[:N] + [0]
    if nx0 is not None:
        d.nx = [nx0, *d.nx[1:]]
        d.nbx = [min(d.nbx[0], nx0), *d.nbx[1:]]
    d.validate()
    return d


def solve(
    problem: OcpQp,
    settings: QpSettings | None = None,
    sol: OcpQpSolution | None = None,
) -> tuple[QpStatus, OcpQpSolution, QpStats]:
    """One-shot convenience: a solver for ``problem.dims`` solves it (allocates: not for loops)."""
    solver = OcpQpSolver(problem.dims, settings or QpSettings())
    out = sol if sol is not None else OcpQpSolution(problem.dims)
    status = solver.solve(problem, out)
    return status, out, solver.stats


def random_qp(
    rng: np.random.Generator,
    N: int,
    nx: int,
    nu: int,
    ng: int = 1,
    soft: bool = True,
    nx0: int | None = None,
    margin: float = 0.3,
    gradient: float = 10.0,
    one_sided: float = 0.7,
) -> tuple[OcpQp, dict[str, list[np.ndarray]]]:
    """A random feasible OCP-QP shaped like the controller's (for tests and benchmarks).

    Stable-ish dynamics ``A = I + 0.1 G``, ``nu`` boxed state components (the "thrusts", the last
    ``nu`` of ``x``) and boxed inputs at every node, ``ng`` general rows per node (soft with exact
    L1 penalties 1e2..1e4 and small quadratic ones when ``soft``, only one side finite with
    probability ``one_sided``). Feasibility is built in: the bounds contain a dynamically feasible
    trajectory ``(xbar, ubar)``, returned in the dict, with a random ``margin`` in (0.05, margin);
    the large random gradients (scale ``gradient``) push the optimum onto the bounds.
    """
    nx0 = nx if nx0 is None else nx0
    dims = make_dims(N, nx, nu, nbx=min(nu, nx), nbu=nu, ng=ng, ns=ng if soft else 0, nx0=nx0)
    qp = OcpQp(dims)
    xbar = [rng.normal(size=dims.nx[k]) for k in range(N + 1)]
    ubar = [rng.normal(size=dims.nu[k]) for k in range(N + 1)]
    for k in range(N):
        A = np.eye(dims.nx[k + 1], dims.nx[k]) + 0.1 * rng.normal(size=(dims.nx[k + 1], dims.nx[k]))
        B = 0.3 * rng.normal(size=(dims.nx[k + 1], dims.nu[k]))
        qp.A[k][:] = A
        qp.B[k][:] = B
        qp.b[k][:] = xbar[k + 1] - A @ xbar[k] - B @ ubar[k]
    for k in range(N + 1):
        n, m = dims.nx[k], dims.nu[k]
        G = rng.normal(size=(n + m, n + m))
        H = G @ G.T / (n + m) + 0.05 * np.eye(n + m)
        qp.R[k][:] = H[:m, :m]
        qp.S[k][:] = H[:m, m:]
        qp.Q[k][:] = H[m:, m:]
        qp.q[k][:] = gradient * rng.normal(size=n)
        qp.r[k][:] = gradient * rng.normal(size=m)
        nbx = dims.nbx[k]
        idx = np.arange(n - nbx, n, dtype=np.int32)
        qp.idxbx[k][:] = idx
        qp.lbx[k][:] = xbar[k][idx] - rng.uniform(0.05, margin, nbx)
        qp.ubx[k][:] = xbar[k][idx] + rng.uniform(0.05, margin, nbx)
        qp.lbu[k][:] = ubar[k] - rng.uniform(0.05, margin, m)
        qp.ubu[k][:] = ubar[k] + rng.uniform(0.05, margin, m)
        ngk = dims.ng[k]
        if ngk == 0:
            continue
        C = rng.normal(size=(ngk, n)) / np.sqrt(max(n, 1))
        D = rng.normal(size=(ngk, m)) / np.sqrt(max(m, 1))
        qp.C[k][:] = C
        qp.D[k][:] = D
        val = C @ xbar[k] + D @ ubar[k]
        lg = val - rng.uniform(0.05, margin, ngk)
        ug = val + rng.uniform(0.05, margin, ngk)
        side = rng.uniform(size=ngk)
        lg[(side < one_sided / 2)] = -np.inf
        ug[(side >= one_sided / 2) & (side < one_sided)] = np.inf
        if soft:
            # Soft rows may be violated by the optimum: shift them past the feasible point.
            lg = np.where(np.isfinite(lg), lg + rng.uniform(0.0, 2 * margin, ngk), lg)
            ug = np.where(np.isfinite(ug), ug - rng.uniform(0.0, 2 * margin, ngk), ug)
            qp.zl[k][:] = 10 ** rng.uniform(2, 4, ngk)
            qp.zu[k][:] = 10 ** rng.uniform(2, 4, ngk)
            qp.Zl[k][:] = rng.uniform(0.0, 1.0, ngk)
            qp.Zu[k][:] = rng.uniform(0.0, 1.0, ngk)
        qp.lg[k][:] = lg
        qp.ug[k][:] = ug
    return qp, {"x": xbar, "u": ubar}


def benchmark(
    nodes: Sequence[int] = (10, 25, 50, 100),
    nx: int = 16,
    nu: int = 4,
    repeats: int = 50,
    seed: int = 0,
) -> dict[int, dict[str, float]]:
    """Solve times of random controller-shaped QPs (:func:`random_qp`, x0 eliminated, one soft
    row per node) for each horizon in ``nodes``: cold solves, then warm re-solves of a slightly
    perturbed problem from the previous solution (the RTI case). CPU time of the C++ solve loop,
    median and minimum over ``repeats`` rounds, in microseconds; iterations are per solve.
    """
    import time

    out: dict[int, dict[str, float]] = {}
    for N in nodes:
        rng = np.random.default_rng(seed)
        prob, _ = random_qp(rng, N, nx, nu, ng=1, nx0=0)
        solver = OcpQpSolver(prob.dims)
        sol = OcpQpSolution(prob.dims)
        row: dict[str, float] = {}
        for mode in ("cold", "warm"):
            solver.settings.warm_start = False
            if solver.solve(prob, sol) != QpStatus.Solved:
                raise RuntimeError(f"benchmark: N={N} not solved: {solver.stats}")
            guess = OcpQpSolution(prob.dims)
            if mode == "warm":
                for k in range(N):  # the RTI-like change: new initial state, new gradients
                    prob.b[k][:] += 1e-3 * rng.normal(size=prob.b[k].shape)
                for f in ("x", "u", "pi", "lam_lbx", "lam_ubx", "lam_lbu", "lam_ubu", "lam_lg"):
                    setattr(guess, f, getattr(sol, f))
                for f in ("lam_ug", "sl", "su", "lam_ls", "lam_us"):
                    setattr(guess, f, getattr(sol, f))
            solver.settings.warm_start = mode == "warm"
            times = []
            for _ in range(repeats):
                work = OcpQpSolution(prob.dims)
                for f in ("x", "u", "pi", "lam_lbx", "lam_ubx", "lam_lbu", "lam_ubu", "lam_lg"):
                    setattr(work, f, getattr(guess, f))
                for f in ("lam_ug", "sl", "su", "lam_ls", "lam_us"):
                    setattr(work, f, getattr(guess, f))
                t0 = time.process_time()
                status = solver.solve(prob, work)
                times.append(time.process_time() - t0)
                if status != QpStatus.Solved:
                    raise RuntimeError(f"benchmark: N={N} {mode} not solved: {solver.stats}")
            it = solver.stats.iterations
            med, best = 1e6 * float(np.median(times)), 1e6 * float(np.min(times))
            row[f"{mode}_iterations"] = it
            row[f"{mode}_median_us"] = round(med, 1)
            row[f"{mode}_min_us"] = round(best, 1)
            row[f"{mode}_per_iteration_us"] = round(med / max(it, 1), 2)
        out[N] = row
    return out
