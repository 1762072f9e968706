"""The dense kernels of the OCP-QP solver (cpp/src/ocp_qp_kernels.cpp) one by one, against plain
numpy references, for the sizes the controllers fly (nx 16/18, nu 4/6/8: the fixed-size kernels)
and odd ones (run-time sizes), through both the dispatched (AVX2/FMA when present) and the
generic kernels."""

from __future__ import annotations

import numpy as np
import pytest

from pcnmpc import _core

# (nu, nx, nx1): the vehicles (quadrotor, hexarotor, octorotor), the first and last nodes (nx 0,
# nx1 0) and sizes that are not multiples of 4.
SHAPES = [
    (4, 16, 16),
    (6, 18, 18),
    (8, 20, 20),
    (4, 0, 16),
    (0, 16, 0),
    (3, 5, 7),
    (1, 1, 1),
    (4, 16, 12),
]
KERNELS = [False, True]  # generic?


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng(abs(hash(key)) % 2**32)


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    X = rng.standard_normal((n, n))
    return X @ X.T + n * np.eye(n)


def _lower(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.linalg.cholesky(_spd(rng, n)) if n else np.zeros((0, 0))


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize(
    "n,k,nu", [(20, 20, 4), (20, 16, 4), (24, 22, 6), (28, 24, 8), (24, 22, -1), (5, 3, -1)]
)
def test_syrk_adds_the_lower_triangle_of_u_ut(n: int, k: int, nu: int, generic: bool) -> None:
    rng = _rng(n, k)
    M = rng.standard_normal((n, n))
    U = rng.standard_normal((n, k))
    got = _core._qpk_syrk_add(M, U, generic, nu)
    np.testing.assert_allclose(got, np.tril(M + U @ U.T), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize(
    "r,m,nu", [(20, 16, 4), (24, 18, 6), (28, 20, 8), (20, 16, -1), (5, 3, -1), (7, 9, -1)]
)
def test_trmm_multiplies_by_the_lower_triangle(r: int, m: int, nu: int, generic: bool) -> None:
    rng = _rng(r, m, 1)
    X = rng.standard_normal((r, m))
    L = rng.standard_normal((m, m))  # the strict upper part must not be read
    got = _core._qpk_trmm(X, L, generic, nu)
    np.testing.assert_allclose(got, X @ np.tril(L), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize(
    "n,nu", [(20, 4), (24, 6), (28, 8), (20, -1), (26, -1), (5, -1), (1, -1), (7, -1)]
)
def test_potrf_is_the_cholesky_factor(n: int, nu: int, generic: bool) -> None:
    rng = _rng(n, 2)
    M = _spd(rng, n)
    junk = np.triu(rng.standard_normal((n, n)), 1)  # the strict upper part must not be read
    ok, L = _core._qpk_potrf(M + junk, generic, nu)
    assert ok
    np.testing.assert_allclose(L, np.linalg.cholesky(M), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("generic", KERNELS)
def test_potrf_reports_an_indefinite_matrix(generic: bool) -> None:
    M = np.diag([4.0, 1.0, -1.0, 2.0, 3.0])
    ok, _ = _core._qpk_potrf(M, generic)
    assert not ok
    ok, _ = _core._qpk_potrf(np.diag([1.0, np.nan, 1.0]), generic)
    assert not ok
    M = np.eye(20)
    M[17, 17] = -1.0  # in the last panel of a fixed-size (quadrotor) factorisation
    ok, _ = _core._qpk_potrf(M, generic, 4)
    assert not ok


def _stage(rng: np.random.Generator, nu: int, nx: int, nx1: int) -> dict[str, np.ndarray]:
    H = _spd(rng, nu + nx)
    # upper triangles of R and Q hold junk: only the lower triangles may be read
    R = np.tril(H[:nu, :nu]) + np.triu(rng.standard_normal((nu, nu)), 1)
    Q = np.tril(H[nu:, nu:]) + np.triu(rng.standard_normal((nx, nx)), 1)
    return {
        "H": H,
        "R": R,
        "S": H[:nu, nu:].copy(),
        "Q": Q,
        "BAt": rng.standard_normal((nu + nx, nx1)),
    }


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("nu,nx,nx1", SHAPES)
def test_stat_is_the_node_stationarity(nu: int, nx: int, nx1: int, generic: bool) -> None:
    rng = _rng(nu, nx, nx1, 3)
    d = _stage(rng, nu, nx, nx1)
    z = rng.standard_normal(nu + nx)
    pi = rng.standard_normal(nx1)
    pim = rng.standard_normal(nx)
    g = rng.standard_normal(nu + nx)
    want = d["H"] @ z + g + d["BAt"] @ pi - np.concatenate([np.zeros(nu), pim])
    got = _core._qpk_stat(d["R"], d["S"], d["Q"], d["BAt"], z, pi, pim, g, generic)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11)
    got = _core._qpk_stat(d["R"], d["S"], d["Q"], d["BAt"], z, pi, None, None, generic)
    np.testing.assert_allclose(got, d["H"] @ z + d["BAt"] @ pi, rtol=1e-12, atol=1e-11)
    # S passed as null: the products with S are skipped (H without its cross terms), whatever
    # the S given
    H0 = d["H"].copy()
    H0[:nu, nu:] = 0.0
    H0[nu:, :nu] = 0.0
    got = _core._qpk_stat(d["R"], d["S"], d["Q"], d["BAt"], z, pi, pim, g, generic, zero_s=True)
    np.testing.assert_allclose(
        got,
        H0 @ z + g + d["BAt"] @ pi - np.concatenate([np.zeros(nu), pim]),
        rtol=1e-12,
        atol=1e-11,
    )


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("nu,nx,nx1", SHAPES)
def test_dyn_is_the_dynamics_residual(nu: int, nx: int, nx1: int, generic: bool) -> None:
    rng = _rng(nu, nx, nx1, 4)
    BAt = rng.standard_normal((nu + nx, nx1))
    z, b, xn = rng.standard_normal(nu + nx), rng.standard_normal(nx1), rng.standard_normal(nx1)
    got = _core._qpk_dyn(BAt, z, b, xn, generic)
    np.testing.assert_allclose(got, BAt.T @ z + b - xn, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("nu,nx,nx1", SHAPES)
def test_riccati_sweeps_solve_the_node_system(nu: int, nx: int, nx1: int, generic: bool) -> None:
    """back + fwd of one node against the dense formulas: with M = L L' = [Muu Mux; Mxu Mxx],
    back leaves [Luu^-1 h_u; h_x - Lxu Luu^-1 h_u] for h = h0 + BAt (P req + p1), P = Lp Lp', and
    fwd gives du = -Luu^-T (lu + Lxu' dx), dxn = BAt' dz + req, dpi = P dxn + p1."""
    rng = _rng(nu, nx, nx1, 5)
    nz = nu + nx
    L = _lower(rng, nz) + np.triu(rng.standard_normal((nz, nz)), 1)  # junk above the diagonal
    Lt = np.tril(L)
    Lp = _lower(rng, nx1)
    P = Lp @ Lp.T
    Lp = Lp + np.triu(rng.standard_normal((nx1, nx1)), 1)  # junk above the diagonal, never read
    Lp[np.triu_indices(nx1, 1)[0][::3], np.triu_indices(nx1, 1)[1][::3]] = np.nan
    BAt = rng.standard_normal((nz, nx1))
    h0 = rng.standard_normal(nz)
    req, p1 = rng.standard_normal(nx1), rng.standard_normal(nx1)
    h = _core._qpk_back(L, h0, nu, Lp, req, p1, BAt, generic)
    hh = h0 + BAt @ (P @ req + p1)
    Luu, Lxu = Lt[:nu, :nu], Lt[nu:, :nu]
    lu = np.linalg.solve(Luu, hh[:nu]) if nu else np.zeros(0)
    want = np.concatenate([lu, hh[nu:] - Lxu @ lu])
    np.testing.assert_allclose(h, want, rtol=1e-11, atol=1e-11)
    # the solver's way: with the factorisation's BAt Lp, h += (BAt Lp)(Lp' req) + BAt p1
    hp = _core._qpk_back(L, h0, nu, Lp, req, p1, BAt, generic, product=True)
    np.testing.assert_allclose(hp, want, rtol=1e-11, atol=1e-11)

    dx = rng.standard_normal(nx)
    dz0 = np.concatenate([np.full(nu, np.nan), dx])  # du is written, never read
    dz, dxn, dpi = _core._qpk_fwd(L, h, dz0, nu, Lp, req, p1, BAt, generic)
    du = -np.linalg.solve(Luu.T, lu + Lxu.T @ dx) if nu else np.zeros(0)
    np.testing.assert_allclose(dz, np.concatenate([du, dx]), rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(dxn, BAt.T @ dz + req, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(dpi, P @ dxn + p1, rtol=1e-11, atol=1e-11)
    # the predictor's sweep (duals=False): the same primal step to the bit, dpi not written
    dz2, dxn2, dpi2 = _core._qpk_fwd(L, h, dz0, nu, Lp, req, p1, BAt, generic, duals=False)
    assert np.array_equal(dz2, dz) and np.array_equal(dxn2, dxn)
    assert np.all(dpi2 == 7.0)
    # ... whose multipliers, when its step is tried, come from duals alone: fwd's to the bit
    assert np.array_equal(_core._qpk_duals(Lp, dxn, p1, nu, nx, generic), dpi)


# ---- the zero-block structure (QpSettings.exploit_structure) -----------------------------------


def _zero_tails(rng: np.random.Generator, X: np.ndarray) -> None:
    """Zero a random tail of columns in each 4-row block of X (some blocks dense, some empty)."""
    m = X.shape[1]
    for b in range((X.shape[0] + 3) // 4):
        X[4 * b : 4 * b + 4, int(rng.integers(0, m + 1)) :] = 0.0


@pytest.mark.parametrize("r,m", [(20, 16), (24, 18), (28, 20), (22, 17), (9, 7), (4, 1)])
def test_row_block_extents_are_the_last_nonzero_columns(r: int, m: int) -> None:
    rng = _rng(r, m, 6)
    X = rng.standard_normal((r, m))
    _zero_tails(rng, X)
    X[0, m - 1] = np.nan  # NaN is not a zero: the block stays dense
    got = _core._qpk_row_block_extents(X)
    want = []
    for b in range((r + 3) // 4):
        cols = np.nonzero(np.any(X[4 * b : 4 * b + 4] != 0.0, axis=0))[0]
        want.append(int(cols[-1]) + 1 if cols.size else 0)
    assert list(got) == want
    assert got[0] == m


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize(
    "r,m,nu", [(20, 16, 4), (24, 18, 6), (28, 20, 8), (20, 16, -1), (22, 17, -1), (9, 7, -1)]
)
def test_trmm_with_structure_is_the_dense_product(r: int, m: int, nu: int, generic: bool) -> None:
    rng = _rng(r, m, 7)
    for _ in range(5):
        X = rng.standard_normal((r, m))
        _zero_tails(rng, X)
        L = rng.standard_normal((m, m))  # the strict upper part must not be read
        ext = _core._qpk_row_block_extents(X)
        got = _core._qpk_trmm(X, L, generic, nu, ext)  # every entry written (zeros included)
        np.testing.assert_allclose(got, X @ np.tril(L), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("n,k,nu", [(20, 20, 4), (20, 16, 4), (24, 22, 6), (28, 24, 8), (9, 5, -1)])
def test_syrk_with_column_ranges_is_the_dense_product(
    n: int, k: int, nu: int, generic: bool
) -> None:
    rng = _rng(n, k, 8)
    nb = (n + 3) // 4
    for _ in range(5):
        U = rng.standard_normal((n, k))
        lo, hi = np.zeros(nb, np.int32), np.zeros(nb, np.int32)
        for b in range(nb):
            lo[b], hi[b] = sorted(rng.integers(0, k + 1, 2))
            U[4 * b : 4 * b + 4, : lo[b]] = 0.0
            U[4 * b : 4 * b + 4, hi[b] :] = 0.0
        M = rng.standard_normal((n, n))
        got = _core._qpk_syrk_add(M, U, generic, nu, lo, hi)
        np.testing.assert_allclose(got, np.tril(M + U @ U.T), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize(
    "n,k,nu",
    [(20, 20, 4), (20, 16, 4), (24, 22, 6), (28, 24, 8), (26, 9, -1), (5, 3, -1), (1, 0, -1)],
)
@pytest.mark.parametrize("ranges", [False, True])
def test_syrk_potrf_is_the_cholesky_factor_of_m_plus_u_ut(
    n: int, k: int, nu: int, generic: bool, ranges: bool
) -> None:
    rng = _rng(n, k, 9)
    nb = (n + 3) // 4
    U = rng.standard_normal((n, k))
    lo, hi = np.zeros(nb, np.int32), np.full(nb, k, np.int32)
    if ranges:
        for b in range(nb):
            lo[b], hi[b] = sorted(rng.integers(0, k + 1, 2))
            U[4 * b : 4 * b + 4, : lo[b]] = 0.0
            U[4 * b : 4 * b + 4, hi[b] :] = 0.0
    M = _spd(rng, n)
    junk = np.triu(rng.standard_normal((n, n)), 1)  # the strict upper part must not be read
    args = (lo, hi) if ranges else (None, None)
    ok, L = _core._qpk_syrk_potrf(M + junk, U, generic, nu, *args)
    assert ok
    np.testing.assert_allclose(L, np.linalg.cholesky(M + U @ U.T), rtol=1e-11, atol=1e-11)
    # read from a separate H (the destination's entries never read) with a diagonal added
    dg = rng.uniform(0.0, 3.0, n)
    ok, L = _core._qpk_syrk_potrf(M + junk, U, generic, nu, *args, dg, True)
    assert ok
    ref = np.linalg.cholesky(M + np.diag(dg) + U @ U.T)
    np.testing.assert_allclose(L, ref, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("generic", KERNELS)
def test_syrk_potrf_reports_an_indefinite_matrix(generic: bool) -> None:
    M = np.diag([4.0, 1.0, -3.0, 2.0, 3.0, 1.0, 1.0, 1.0, 2.0])
    U = np.zeros((9, 2))
    U[2, 0] = 1.0  # -3 + 1 < 0
    ok, _ = _core._qpk_syrk_potrf(M, U, generic)
    assert not ok


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("copy", [False, True])
@pytest.mark.parametrize(
    "r,c", [(16, 16), (16, 4), (18, 6), (4, 16), (4, 18), (5, 3), (1, 7), (0, 4)]
)
def test_setup_copies_and_transposes_and_scans_the_data(
    r: int, c: int, copy: bool, generic: bool
) -> None:
    rng = _rng(r, c, 3)
    A = rng.standard_normal((r, c))
    B, scan = _core._qpk_transpose(A, copy, generic)
    want = A if copy else A.T
    np.testing.assert_array_equal(B[: want.shape[0]], want)  # a copy: exact
    np.testing.assert_array_equal(B[want.shape[0] :], 7.0)  # nothing written outside
    assert scan == 0.0
    # Every position (the scan's partial sums run in several accumulators).
    for i, j in np.ndindex(r, c):
        Ab = A.copy()
        Ab[i, j] = (np.nan, np.inf, -np.inf)[(i + j) % 3]
        _, scan = _core._qpk_transpose(Ab, copy, generic)
        assert np.isnan(scan), (i, j)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("n,nu", [(20, 4), (24, 6), (28, 8), (20, -1), (7, -1), (1, -1)])
def test_copy_tril_copies_the_lower_block_triangle(n: int, nu: int, generic: bool) -> None:
    rng = _rng(n, 4)
    M = rng.standard_normal((n, n))
    got = _core._qpk_copy_tril(M, generic, nu)
    np_ = (n + 3) // 4 * 4
    Mp = np.zeros((np_, np_))
    Mp[:n, :n] = M
    for j in range(np_):
        top = j // 4 * 4  # the diagonal 4 x 4 block starts here
        if j < n:
            np.testing.assert_array_equal(got[top:, j], Mp[top:, j])
            np.testing.assert_array_equal(got[:top, j], 7.0)
        else:
            np.testing.assert_array_equal(got[:, j], 7.0)  # columns past n are not written


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("trans", [False, True])
@pytest.mark.parametrize("r,c,nu", [(20, 4, 4), (24, 4, 6), (28, 5, 8), (20, 4, -1), (7, 3, -1)])
def test_general_row_products(r: int, c: int, nu: int, trans: bool, generic: bool) -> None:
    rng = _rng(r, c, 5)
    A = rng.standard_normal((r, c))
    x = rng.standard_normal(r if trans else c)
    y = rng.standard_normal(c if trans else r)
    got = _core._qpk_gemv(A, x, y, trans, generic, nu)
    want = A.T @ x if trans else y + A @ x
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


# ---- the element-wise kernels of the iteration (VectorKernels) -----------------------------------

LENGTHS = [0, 1, 3, 4, 7, 16, 33, 832]


def _ineq(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Slacks t > 0, multipliers lam >= 0 and steps; about a quarter of the sides absent (mask 0,
    lam = 0, t = 1, zero step) as in the solver."""
    m = (rng.random(n) > 0.25).astype(float)
    t = np.where(m > 0, rng.uniform(1e-3, 2.0, n), 1.0)
    lam = np.where(m > 0, rng.uniform(1e-3, 2.0, n), 0.0)
    dt = rng.standard_normal(n) * m
    dl = rng.standard_normal(n) * m
    return {"m": m, "t": t, "l": lam, "dt": dt, "dl": dl}


def _step_reference(t: np.ndarray, dt: np.ndarray, lam: np.ndarray, dl: np.ndarray) -> float:
    ratios = [1.0]
    for x, d in ((t, dt), (lam, dl)):
        neg = d < 0
        ratios.extend(list(-x[neg] / d[neg]))
    return float(min(ratios))


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("n", LENGTHS)
def test_step_is_the_exact_minimum_ratio(n: int, generic: bool) -> None:
    rng = _rng(n, 30)
    for scale in (0.1, 1.0, 30.0):  # full steps, some blocks crossing, most blocks crossing
        v = _ineq(rng, n)
        dt, dl = v["dt"] * scale, v["dl"] * scale
        got = _core._qpk_step(v["t"], dt, v["l"], dl, generic)
        # the same divisions as the reference: equal to the last bit, not only close
        assert got == _step_reference(v["t"], dt, v["l"], dl)
        assert np.all(v["t"] + got * dt >= -1e-15 * np.abs(v["t"]))


@pytest.mark.parametrize("generic", KERNELS)
def test_step_finds_a_ratio_a_hair_below_the_current_one(generic: bool) -> None:
    # ratios 0.5 then 0.5 (1 - 1e-15) in a later block: the second one must be found, though
    # t + 0.5 dt rounds to (almost) zero there
    n = 16
    t, lam = np.ones(n), np.ones(n)
    dt, dl = np.zeros(n), np.zeros(n)
    dt[1] = -2.0
    t[9] = 0.5 * (1 - 1e-15)
    dt[9] = -1.0
    got = _core._qpk_step(t, dt, lam, dl, generic)
    assert got == _step_reference(t, dt, lam, dl) == t[9]


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("n", LENGTHS)
def test_update_ineq_steps_and_derives_the_next_iteration(n: int, generic: bool) -> None:
    rng = _rng(n, 31)
    v = _ineq(rng, n)
    a = 0.7
    lam, t, tinv, W, rc, (mx, sm, lm) = _core._qpk_update_ineq(
        a, v["dl"], v["dt"], v["m"], v["l"], v["t"], generic
    )
    l_ref = np.maximum(v["l"] + a * v["dl"], 1e-300 * v["m"])
    t_ref = np.maximum(v["t"] + a * v["dt"], 1e-300 * v["m"])
    np.testing.assert_allclose(lam, l_ref, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(t, t_ref, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(tinv, 1 / t, rtol=1e-15)
    np.testing.assert_allclose(W, lam / t, rtol=1e-15)
    np.testing.assert_allclose(rc, lam * t, rtol=1e-15)
    assert mx == (np.max(lam * t) if n else 0.0)
    assert sm == pytest.approx(np.sum(lam * t), rel=1e-14, abs=1e-300)
    assert lm == (np.max(lam) if n else 0.0)
    # the trial step's test predicts update_ineq's largest product to the bit
    assert _core._qpk_comp_after(a, v["dl"], v["dt"], v["m"], v["l"], v["t"], generic) == mx
    assert np.all(lam[v["m"] == 0] == 0) and np.all(t[v["m"] == 0] == 1)
    assert np.all(lam[v["m"] > 0] > 0) and np.all(t[v["m"] > 0] > 0)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("n", LENGTHS)
def test_ineq_state_and_the_newton_products(n: int, generic: bool) -> None:
    rng = _rng(n, 32)
    v = _ineq(rng, n)
    lam, t = v["l"], v["t"]
    tinv, W, rc, (mx, sm, lm) = _core._qpk_ineq_state(lam, t, generic)
    np.testing.assert_allclose(tinv, 1 / t, rtol=1e-15)
    np.testing.assert_allclose(W, lam / t, rtol=1e-15)
    np.testing.assert_allclose(rc, lam * t, rtol=1e-15)
    assert mx == (np.max(lam * t) if n else 0.0) and lm == (np.max(np.abs(lam)) if n else 0.0)
    assert sm == pytest.approx(np.sum(lam * t), rel=1e-14, abs=1e-300)
    r = rng.standard_normal(n)
    for s in (1.0, -1.0):
        got = _core._qpk_scaled_comp(s, rc, lam, r, tinv, generic)
        scale = (np.abs(rc) + np.abs(lam * r)) / t  # cancellation: error ~ eps scale
        assert np.all(np.abs(got - s * (rc + lam * r) / t) <= 4e-16 * scale)
    a = 0.3
    got = _core._qpk_mu_after(a, lam, t, v["dl"], v["dt"], generic)
    ref = np.sum((lam + a * v["dl"]) * (t + a * v["dt"]))
    assert got == pytest.approx(ref, rel=1e-13, abs=1e-13)
    got = _core._qpk_corrector(0.01, v["dl"], v["dt"], v["m"], rc.copy(), generic)
    ref = lam * t + v["dl"] * v["dt"] - 0.01 * v["m"]
    scale = np.abs(lam * t) + np.abs(v["dl"] * v["dt"]) + 0.01  # cancellation: error ~ eps scale
    assert np.all(np.abs(got - ref) <= 4e-16 * scale)


@pytest.mark.parametrize("generic", KERNELS)
@pytest.mark.parametrize("n", LENGTHS)
def test_axpy_scan_and_amax(n: int, generic: bool) -> None:
    rng = _rng(n, 33)
    d, x = rng.standard_normal(n), rng.standard_normal(n)
    y, scan, scan2, amax = _core._qpk_axpy_scan(0.25, d, x, generic)
    np.testing.assert_allclose(y, x + 0.25 * d, rtol=1e-15, atol=1e-15)
    assert scan == 0.0 and scan2 == 0.0
    assert amax == (np.max(np.abs(d)) if n else 0.0)
    for bad in (np.nan, np.inf, -np.inf):
        for i in range(n):  # every position: the scans run in several accumulators
            db = d.copy()
            db[i] = bad
            _, scan, scan2, _ = _core._qpk_axpy_scan(0.25, db, x, generic)
            assert np.isnan(scan) and np.isnan(scan2)
