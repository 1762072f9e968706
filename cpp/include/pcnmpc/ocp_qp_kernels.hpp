// Dense kernels of the OCP-QP interior-point solver (ocp_qp.cpp holds the algorithm), the way
// BLASFEO and HPIPM are split: the Riccati factorisation and sweeps call only these.
//
// Storage: column-major, leading dimensions given; the matrices of the factorisation have their
// rows padded with zeros to a multiple of 4 (pad4), so that every column is a whole number of
// 4-wide vectors. The kernels are compiled twice, generic (two SSE2/NEON registers per 4-vector)
// and AVX2/FMA, the latter picked at run time when the CPU has it (the wheel stays portable).
#pragma once

namespace pcnmpc::qp_kernels {

constexpr int pad4(int n) { return (n + 3) / 4 * 4; }

// One set of kernels. Argument conventions (sizes first, then data with their leading dimension):
struct DenseKernels {
  // M[i, j] += sum_p U[i, p] U[j, p] on the 4 x 4 blocks on and below the diagonal: row blocks up
  // to mp (a multiple of 4, U zero below its real rows), column blocks covering j < n; U mp x k.
  // Structure (lo, hi null: dense): U's row block b (rows 4b..4b+3) is zero outside the columns
  // [lo[b], hi[b]), so that each block product sums over the two ranges' intersection only.
  void (*syrk_add)(int mp, int n, int k, const double* U, int ldu, double* M, int ldm,
                   const int* lo, const int* hi);
  // Y = X L, L (m x m) lower triangular (its strict upper part is not read), X and Y mp x m.
  // Structure (ext null: dense): X's row block b is zero from column ext[b] on (see
  // row_block_extents); Y's is then too (written as zeros) and the sums stop at ext[b].
  void (*trmm_rl)(int mp, int m, const double* X, int ldx, const double* L, int ldl, double* Y,
                  int ldy, const int* ext);
  // In place lower Cholesky factor of the leading n x n block of M (mp padded rows, zero below
  // n; the rows below n of the factor's columns are computed too). False on a pivot <= 0 or NaN.
  bool (*potrf)(int mp, int n, double* M, int ldm);
  // out (= | +=) H z [+ g] + BAt pi - [0; pim], H = [R S; S' Q] (lower triangles of R and Q read;
  // R nu x nu, S nu x nx, Q nx x nx, all unpadded), BAt (nu + nx) x nx1 with leading dim ldb:
  // the stationarity of one node for z = [u; x]. g and pim may be null; S null: S = 0.
  void (*stat)(int nu, int nx, int nx1, const double* R, const double* S, const double* Q,
               const double* BAt, int ldb, const double* z, const double* pi, const double* pim,
               const double* g, double* out, bool acc);
  // out (= | +=) BAt' z [+ b] - xn: the dynamics residual of one node (b null when acc).
  void (*dyn)(int nz, int nx1, const double* BAt, int ldb, const double* z, const double* b,
              const double* xn, double* out, bool acc);
  // Backward Riccati sweep of a node on h (nz): h += BAt (Lp Lp' req + p1), then the first nu
  // columns of the forward substitution with L, leaving [Luu^-1 h_u; h_x - Lxu Luu^-1 h_u] in h.
  // Lp: nx1 x nx1 lower triangular (ldp); t1, t2: nx1 scratch. nx1 = 0: no coupling term.
  // BLp (null: not used; leading dim ldb): the product BAt Lp, so that the coupling term is
  // BLp (Lp' req) + BAt p1, one pass over the two (no product with the triangle Lp).
  void (*back)(int nz, int nu, const double* L, int ldl, double* h, int nx1, const double* Lp,
               int ldp, const double* req, const double* p1, const double* BAt, int ldb, double* t1,
               double* t2, const double* BLp);
  // Forward sweep of a node: du = -Luu^-T (lu + Lxu' dx) from dz = [., dx] and h = [lu; .]
  // (written into dz[0:nu]), then dxn = BAt' dz + req and dpi = Lp Lp' dxn + p1; t1 nx1 scratch.
  // dpi null: dpi not computed (the predictor's step length needs only the primal step).
  void (*fwd)(int nz, int nu, const double* L, int ldl, const double* h, double* dz, int nx1,
              const double* Lp, int ldp, const double* req, const double* p1, const double* BAt,
              int ldb, double* dxn, double* dpi, double* t1);
  // fwd's dpi alone, dpi = Lp Lp' dxn + p1, for a dxn it computed (the predictor's duals when its
  // step is tried, see OcpQpSolver): no chain from node to node.
  void (*duals)(int nx1, const double* Lp, int ldp, const double* dxn, const double* p1,
                double* dpi, double* t1);
  // The largest a <= 1 with t + a dt >= 0 and l + a dl >= 0 (n entries; t > 0 and l >= 0, entries
  // with l = dl = 0 never bind): the step to the boundary.
  double (*step)(int n, const double* t, const double* dt, const double* l, const double* dl);
  // syrk_add then potrf in one left-looking pass (each block loaded and stored once): the lower
  // Cholesky factor of tril(M) + U U' in place; same arguments, same result up to rounding.
  // H (null: M): the blocks on and below the diagonal are read from H (same layout as M) and
  // only written to M, and dg (null: none; mp entries) is added to the diagonal: the factor of
  // tril(H) + diag(dg) + U U' without copying H into M first.
  bool (*syrk_potrf)(int mp, int n, int k, const double* U, int ldu, double* M, int ldm,
                     const int* lo, const int* hi, const double* H, const double* dg);
  // B = A' (A m x n, leading dims lda, ldb; no padding needed), 4 x 4 blocks in registers; returns
  // the sum of A * 0: 0, or NaN when A holds a NaN or an inf (the solver's input scan rides on the
  // copy of its data).
  double (*transpose)(int m, int n, const double* A, int lda, double* B, int ldb);
  // B = A (m x n); returns the sum of A * 0 as transpose does.
  double (*copy)(int m, int n, const double* A, int lda, double* B, int ldb);
  // B = A on and below the diagonal 4 x 4 blocks of the first n columns (mp rows, a multiple of
  // 4, leading dim ld for both): the factorisation's copy of the node Hessian.
  void (*copy_tril)(int mp, int n, const double* A, double* B, int ld);
  // y += A x and y = A' x (A m x n, leading dim lda): the general rows' products (A = [D C]').
  void (*gemv_n)(int m, int n, const double* A, int lda, const double* x, double* y);
  void (*gemv_t)(int m, int n, const double* A, int lda, const double* x, double* y);
  const char* name;
};

// The element-wise work of the interior-point iteration on the stacked vectors of all nodes
// (inequalities: l the multipliers, t the slacks, m the mask of the present sides), compiled
// like the dense kernels. "Scan" sums x * 0: 0, or NaN when x holds a NaN or an inf.
struct VectorKernels {
  // x += a d (n entries); returns the scan of d.
  double (*axpy_scan)(int n, double a, const double* d, double* x);
  double (*scan)(int n, const double* x);
  // The step on the inequalities, l = max(l + a dl, 1e-300 m), t likewise, and what the next
  // iteration needs of the new l, t: tinv = 1 / t, W = l tinv, rc = l t, out = [max(l t),
  // sum(l t), max(l)].
  void (*update_ineq)(int n, double a, const double* dl, const double* dt, const double* m,
                      double* l, double* t, double* tinv, double* W, double* rc, double* out);
  // max(l t) after the step a: update_ineq's out[0] (the same bits), nothing written.
  double (*comp_after)(int n, double a, const double* dl, const double* dt, const double* m,
                       const double* l, const double* t);
  // The same for the current l, t (no step; out[2] = max |l|).
  void (*ineq_state)(int n, const double* l, const double* t, double* tinv, double* W,
                     double* rc, double* out);
  // out = s (rc + l r) tinv.
  void (*scaled_comp)(int n, double s, const double* rc, const double* l, const double* r,
                      const double* tinv, double* out);
  // sum (l + a dl)(t + a dt).
  double (*mu_after)(int n, double a, const double* l, const double* t, const double* dl,
                     const double* dt);
  // rc += dl dt - target m.
  void (*corrector)(int n, double target, const double* dl, const double* dt, const double* m,
                    double* rc);
  // max |x| (0 for n = 0).
  double (*amax)(int n, const double* x);
  // DenseKernels::step.
  double (*step)(int n, const double* t, const double* dt, const double* l, const double* dl);
  const char* name;
};
// AVX2/FMA when the CPU has it (and ocp_qp_kernels(true) did not force generic), else generic.
const VectorKernels& vector_kernels(bool generic = false);

// ext[b] = 1 + the last column of X (mp x m, mp a multiple of 4) with a nonzero entry in rows
// 4b..4b+3, 0 when there is none (NaN counts as nonzero): the trmm_rl structure of X, exact.
void row_block_extents(int mp, int m, const double* X, int ldx, int* ext);

// The kernels in use ("avx2-fma" or "generic", see pcnmpc::ocp_qp_kernels to force generic).
const DenseKernels& dense_kernels();
// The portable ones, whatever the CPU (tests).
const DenseKernels& generic_kernels();
// The kernels for a node of that shape: compiled for its sizes when it is an inner node of the
// vehicles we fly (nu, nx = nx1: 4, 16 / 6, 18 / 8, 20), else the run-time-size ones; generic:
// the portable build (also when ocp_qp_kernels(true) forced it).
const DenseKernels& kernels_for(int nu, int nx, int nx1, bool generic = false);

}  // namespace pcnmpc::qp_kernels
