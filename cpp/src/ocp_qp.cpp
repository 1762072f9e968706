// Mehrotra predictor-corrector interior-point method for OCP-QPs with a Riccati Newton step.
//
// Every inequality (a box side, a general-row side, or a slack sign constraint) is written as
// a_i' z + c_i - t_i = 0 with a slack t_i >= 0 and a multiplier lam_i >= 0. Per node the
// inequalities are stored as [lower sides (nc) | upper sides (nc) | sl >= 0 (ns) | su >= 0 (ns)],
// the rows being [u boxes (nbu) | x boxes (nbx) | general rows (ng)], nc = nbu + nbx + ng.
// Infinite sides are masked out (mask 0, lam 0, t 1, zero step), so they never enter the
// arithmetic.
//
// Newton step: eliminating dt and dlam gives, per node, the Hessian H + sum_i W_i a_i a_i' with
// W = lam / t and the gradient r_stat + sum_i a_i rho_i with rho = (r_comp + lam r_ineq) / t. The
// soft slacks are node-local and are eliminated in closed form (a scalar Schur complement per
// side), which leaves a weight w_row and a gradient g_row per row. The remaining
// equality-constrained LQ problem is solved by the square-root Riccati recursion: with Lp_{k+1} the
// Cholesky factor of P_{k+1}, M_k = [R S; S' Q] + [B'; A'] Lp Lp' [B A] is factorised once, and the
// trailing block of chol(M_k) is Lp_k (the Schur complement Q - S' R^-1 S is P_k).
#include "pcnmpc/ocp_qp.hpp"

#include "pcnmpc/ocp_qp_kernels.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>

namespace pcnmpc {

using Eigen::Index;
using Eigen::Lower;
using Eigen::MatrixXd;
using Eigen::Upper;
using Eigen::VectorXd;
using Eigen::VectorXi;
using qp_kernels::DenseKernels;
using qp_kernels::pad4;

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();

[[noreturn]] void dims_error(const std::string& field, const std::string& problem) {
  throw std::invalid_argument("OcpQpDims." + field + ": " + problem);
}

VectorXi iota(int n) { return VectorXi::LinSpaced(n, 0, n - 1); }

}  // namespace

const char* to_string(QpStatus s) {
  switch (s) {
    case QpStatus::Solved:
      return "Solved";
    case QpStatus::MaxIterations:
      return "MaxIterations";
    case QpStatus::Infeasible:
      return "Infeasible";
    case QpStatus::NumericalError:
      return "NumericalError";
    case QpStatus::InvalidInput:
      return "InvalidInput";
  }
  return "Unknown";
}

void OcpQpDims::validate() const {
  if (N < 0) dims_error("N", "must be >= 0, got " + std::to_string(N));
  const size_t n1 = static_cast<size_t>(N) + 1;
  auto check_size = [&](const std::vector<int>& v, const char* name) {
    if (v.size() != n1)
      dims_error(name, "must have N+1 = " + std::to_string(n1) + " entries, got " +
                           std::to_string(v.size()));
  };
  check_size(nx, "nx");
  check_size(nu, "nu");
  check_size(nbx, "nbx");
  check_size(nbu, "nbu");
  check_size(ng, "ng");
  check_size(ns, "ns");
  for (size_t k = 0; k < n1; ++k) {
    const std::string at = "[" + std::to_string(k) + "]";
    if (nx[k] < 0) dims_error("nx" + at, "must be >= 0");
    if (nu[k] < 0) dims_error("nu" + at, "must be >= 0");
    if (nbx[k] < 0 || nbx[k] > nx[k]) dims_error("nbx" + at, "must be in [0, nx]");
    if (nbu[k] < 0 || nbu[k] > nu[k]) dims_error("nbu" + at, "must be in [0, nu]");
    if (ng[k] < 0) dims_error("ng" + at, "must be >= 0");
    if (ns[k] < 0 || ns[k] > ng[k]) dims_error("ns" + at, "must be in [0, ng]");
  }
  if (nu[N] != 0) dims_error("nu[N]", "must be 0 (no input at the last node)");
}

bool OcpQpDims::operator==(const OcpQpDims& o) const {
  return N == o.N && nx == o.nx && nu == o.nu && nbx == o.nbx && nbu == o.nbu && ng == o.ng &&
         ns == o.ns;
}

OcpQp::OcpQp(const OcpQpDims& d) : dims(d) {
  dims.validate();
  const int N = d.N;
  for (int k = 0; k < N; ++k) {
    A.push_back(MatrixXd::Zero(d.nx[k + 1], d.nx[k]));
    B.push_back(MatrixXd::Zero(d.nx[k + 1], d.nu[k]));
    b.push_back(VectorXd::Zero(d.nx[k + 1]));
  }
  for (int k = 0; k <= N; ++k) {
    const int nx = d.nx[k], nu = d.nu[k], ng = d.ng[k], ns = d.ns[k];
    Q.push_back(MatrixXd::Zero(nx, nx));
    S.push_back(MatrixXd::Zero(nu, nx));
    R.push_back(MatrixXd::Zero(nu, nu));
    q.push_back(VectorXd::Zero(nx));
    r.push_back(VectorXd::Zero(nu));
    idxbx.push_back(iota(d.nbx[k]));
    idxbu.push_back(iota(d.nbu[k]));
    lbx.push_back(VectorXd::Constant(d.nbx[k], -kInf));
    ubx.push_back(VectorXd::Constant(d.nbx[k], kInf));
    lbu.push_back(VectorXd::Constant(d.nbu[k], -kInf));
    ubu.push_back(VectorXd::Constant(d.nbu[k], kInf));
    C.push_back(MatrixXd::Zero(ng, nx));
    D.push_back(MatrixXd::Zero(ng, nu));
    lg.push_back(VectorXd::Constant(ng, -kInf));
    ug.push_back(VectorXd::Constant(ng, kInf));
    idxs.push_back(iota(ns));
    Zl.push_back(VectorXd::Zero(ns));
    Zu.push_back(VectorXd::Zero(ns));
    zl.push_back(VectorXd::Zero(ns));
    zu.push_back(VectorXd::Zero(ns));
  }
}

OcpQpSolution::OcpQpSolution(const OcpQpDims& d) {
  d.validate();
  for (int k = 0; k <= d.N; ++k) {
    x.push_back(VectorXd::Zero(d.nx[k]));
    u.push_back(VectorXd::Zero(d.nu[k]));
    if (k < d.N) pi.push_back(VectorXd::Zero(d.nx[k + 1]));
    lam_lbx.push_back(VectorXd::Zero(d.nbx[k]));
    lam_ubx.push_back(VectorXd::Zero(d.nbx[k]));
    lam_lbu.push_back(VectorXd::Zero(d.nbu[k]));
    lam_ubu.push_back(VectorXd::Zero(d.nbu[k]));
    lam_lg.push_back(VectorXd::Zero(d.ng[k]));
    lam_ug.push_back(VectorXd::Zero(d.ng[k]));
    sl.push_back(VectorXd::Zero(d.ns[k]));
    su.push_back(VectorXd::Zero(d.ns[k]));
    lam_ls.push_back(VectorXd::Zero(d.ns[k]));
    lam_us.push_back(VectorXd::Zero(d.ns[k]));
  }
}

namespace {

// ---- input checks -------------------------------------------------------------------------------

bool shape(const MatrixXd& m, int r, int c) { return m.rows() == r && m.cols() == c; }
bool shape(const VectorXd& v, int n) { return v.size() == n; }
bool shape(const VectorXi& v, int n) { return v.size() == n; }

template <class V>
bool sizes_ok(const std::vector<V>& v, size_t n) {
  return v.size() == n;
}

bool lower_bound_ok(const VectorXd& l) {
  for (Index i = 0; i < l.size(); ++i)
    if (std::isnan(l(i)) || l(i) == kInf) return false;
  return true;
}
bool upper_bound_ok(const VectorXd& u) {
  for (Index i = 0; i < u.size(); ++i)
    if (std::isnan(u(i)) || u(i) == -kInf) return false;
  return true;
}
bool indices_ok(const VectorXi& idx, int n) {
  for (Index i = 0; i < idx.size(); ++i)
    if (idx(i) < 0 || idx(i) >= n) return false;
  return true;
}

bool check_qp(const OcpQp& qp, const OcpQpDims& d, bool scan_values) {
  if (qp.dims != d) return false;
  const size_t N = d.N, n1 = N + 1;
  if (!sizes_ok(qp.A, N) || !sizes_ok(qp.B, N) || !sizes_ok(qp.b, N) || !sizes_ok(qp.Q, n1) ||
      !sizes_ok(qp.S, n1) || !sizes_ok(qp.R, n1) || !sizes_ok(qp.q, n1) || !sizes_ok(qp.r, n1) ||
      !sizes_ok(qp.idxbx, n1) || !sizes_ok(qp.idxbu, n1) || !sizes_ok(qp.lbx, n1) ||
      !sizes_ok(qp.ubx, n1) || !sizes_ok(qp.lbu, n1) || !sizes_ok(qp.ubu, n1) ||
      !sizes_ok(qp.C, n1) || !sizes_ok(qp.D, n1) || !sizes_ok(qp.lg, n1) || !sizes_ok(qp.ug, n1) ||
      !sizes_ok(qp.idxs, n1) || !sizes_ok(qp.Zl, n1) || !sizes_ok(qp.Zu, n1) ||
      !sizes_ok(qp.zl, n1) || !sizes_ok(qp.zu, n1))
    return false;
  for (size_t k = 0; k < n1; ++k) {
    const int nx = d.nx[k], nu = d.nu[k], nbx = d.nbx[k], nbu = d.nbu[k], ng = d.ng[k],
              ns = d.ns[k];
    if (k < N) {
      const int nx1 = d.nx[k + 1];
      if (!shape(qp.A[k], nx1, nx) || !shape(qp.B[k], nx1, nu) || !shape(qp.b[k], nx1))
        return false;
    }
    if (!shape(qp.Q[k], nx, nx) || !shape(qp.S[k], nu, nx) || !shape(qp.R[k], nu, nu) ||
        !shape(qp.q[k], nx) || !shape(qp.r[k], nu) || !shape(qp.idxbx[k], nbx) ||
        !shape(qp.idxbu[k], nbu) || !shape(qp.lbx[k], nbx) || !shape(qp.ubx[k], nbx) ||
        !shape(qp.lbu[k], nbu) || !shape(qp.ubu[k], nbu) || !shape(qp.C[k], ng, nx) ||
        !shape(qp.D[k], ng, nu) || !shape(qp.lg[k], ng) || !shape(qp.ug[k], ng) ||
        !shape(qp.idxs[k], ns) || !shape(qp.Zl[k], ns) || !shape(qp.Zu[k], ns) ||
        !shape(qp.zl[k], ns) || !shape(qp.zu[k], ns))
      return false;
    if (!indices_ok(qp.idxbx[k], nx) || !indices_ok(qp.idxbu[k], nu) || !indices_ok(qp.idxs[k], ng))
      return false;
    if (scan_values) {  // the other data are scanned by the solver's setup (its copies)
      if (!lower_bound_ok(qp.lbx[k]) || !lower_bound_ok(qp.lbu[k]) || !lower_bound_ok(qp.lg[k]) ||
          !upper_bound_ok(qp.ubx[k]) || !upper_bound_ok(qp.ubu[k]) || !upper_bound_ok(qp.ug[k]))
        return false;
      if ((qp.Zl[k].array() < 0.0).any() || (qp.Zu[k].array() < 0.0).any()) return false;
    }
  }
  return true;
}

bool check_solution_shape(const OcpQpSolution& s, const OcpQpDims& d) {
  const size_t N = d.N, n1 = N + 1;
  if (!sizes_ok(s.x, n1) || !sizes_ok(s.u, n1) || !sizes_ok(s.pi, N) || !sizes_ok(s.lam_lbx, n1) ||
      !sizes_ok(s.lam_ubx, n1) || !sizes_ok(s.lam_lbu, n1) || !sizes_ok(s.lam_ubu, n1) ||
      !sizes_ok(s.lam_lg, n1) || !sizes_ok(s.lam_ug, n1) || !sizes_ok(s.sl, n1) ||
      !sizes_ok(s.su, n1) || !sizes_ok(s.lam_ls, n1) || !sizes_ok(s.lam_us, n1))
    return false;
  for (size_t k = 0; k < n1; ++k) {
    if (!shape(s.x[k], d.nx[k]) || !shape(s.u[k], d.nu[k]) || !shape(s.lam_lbx[k], d.nbx[k]) ||
        !shape(s.lam_ubx[k], d.nbx[k]) || !shape(s.lam_lbu[k], d.nbu[k]) ||
        !shape(s.lam_ubu[k], d.nbu[k]) || !shape(s.lam_lg[k], d.ng[k]) ||
        !shape(s.lam_ug[k], d.ng[k]) || !shape(s.sl[k], d.ns[k]) || !shape(s.su[k], d.ns[k]) ||
        !shape(s.lam_ls[k], d.ns[k]) || !shape(s.lam_us[k], d.ns[k]))
      return false;
    if (k < N && !shape(s.pi[k], d.nx[k + 1])) return false;
  }
  return true;
}

bool solution_finite(const OcpQpSolution& s) {
  auto all = [](const std::vector<VectorXd>& v) {
    for (const auto& e : v)
      if (!e.allFinite()) return false;
    return true;
  };
  return all(s.x) && all(s.u) && all(s.pi) && all(s.lam_lbx) && all(s.lam_ubx) && all(s.lam_lbu) &&
         all(s.lam_ubu) && all(s.lam_lg) && all(s.lam_ug) && all(s.sl) && all(s.su) &&
         all(s.lam_ls) && all(s.lam_us);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Workspace: sizes and offsets of the nodes, per-node matrices, and the iterate, step and residual
// vectors of all nodes stored contiguously, so that element-wise work is one loop over all nodes.

namespace {

struct Node {
  int nx, nu, nx1, nz, nbu, nbx, nb, ng, ns, nc, nt;
  // Offsets into the stacked vectors: z = [u; x] (nz), pi (nx1), x-sized, u-sized, rows (nc),
  // inequalities (nt: [lower sides | upper sides | sl >= 0 | su >= 0]) and soft rows (ns).
  Index oz, oy, ox, ou, oc, ot, os;
  int lo(int i) const { return i; }
  int up(int i) const { return nc + i; }
  int ls(int j) const { return 2 * nc + j; }
  int us(int j) const { return 2 * nc + ns + j; }
};

struct Residuals {
  double stat = 0, eq = 0, ineq = 0, comp = 0, mu = 0, ynorm = 0;
};

double inf_norm(const Eigen::Ref<const VectorXd>& v) {
  return v.size() ? v.cwiseAbs().maxCoeff() : 0.0;
}

}  // namespace

struct OcpQpSolver::Workspace {
  int N = 0;
  std::vector<Node> nd;
  // Per node: BAt = [B'; A'], G = [D C]' (nz x ng: each general row a contiguous column), the
  // Cholesky factor L of M_k (its trailing nx x nx block is chol(P_k)), U = [G w^1/2 | BAt Lp].
  std::vector<MatrixXd> BAt, G, L, U;
  std::vector<MatrixXd> H;  // [R S; S' Q] (lower triangle), rows and columns padded like L
  std::vector<VectorXd> dg;  // the diagonal added to H in M_k (reg + box weights; padded, 0)
  std::vector<VectorXi> bidx, soft, srow;  // z-index of box rows; row -> soft j or -1; j -> row
  // Zero-block structure per node (QpSettings::exploit_structure), per 4-row block of z: BAt's
  // extents (trmm_rl) and U's nonzero column ranges [ulo, uhi) (syrk_add); sparse: any of them
  // smaller than dense (else the dense kernels run).
  std::vector<VectorXi> ext, ulo, uhi;
  std::vector<char> sparse;
  std::vector<char> s_zero;  // S_k == 0 exactly (the stationarity products skip it)
  // Stacked over the nodes.
  VectorXd z, dz, dz0, rs, grad, h;                                                   // sum nz
  VectorXd pi, dpi, dpi0, req, bvec, tmp1, tmp2;                                      // sum nx1
  VectorXd lam, t, dlam, dt, dlam0, dt0, mask, rin, rc, W, rho, tinv;                 // sum nt
  VectorXd v, dv, lb, ub, wrow, grow, dl;                                             // sum nc
  // The iterate and the linear residuals before a trial step (save_iterate, save_residuals).
  VectorXd z_s, rs_s, pi_s, req_s, lam_s, t_s, rin_s, sl_s, su_s, rsl_s, rsu_s;
  bool primal_zero_s = false;
  VectorXd sl, su, dsl, dsu, dsl0, dsu0, rsl, rsu, Dl, Du, gsl, gsu, Zl, Zu, zl, zu;  // sum ns
  int m = 0;  // number of present inequalities
  double quad_cost = 0.0;  // 0.5 z'Hz + g'z at the iterate of the last residuals()
  const OcpQp* qp = nullptr;
  const QpSettings* s = nullptr;
  std::vector<const DenseKernels*> kn;  // per node, chosen per solve (see ocp_qp_kernels)
  const qp_kernels::VectorKernels* vk = nullptr;  // the element-wise work, chosen per solve
  // tinv = 1 / t, W = lam tinv and lt = [max, sum, max lam] of the products lam t belong to the
  // current lam, t (update() computes them with the step; lam and t change nowhere else but in
  // initialize() and mehrotra_shift()). rc_lt: rc holds the products lam t (the predictor's).
  bool ineq_fresh = false, rc_lt = false;
  // z = 0 and pi = 0 exactly (a cold start before its first step): the products with z and pi in
  // the residuals are then zero and skipped.
  bool primal_zero = false;
  double lt[3] = {0.0, 0.0, 0.0};

  explicit Workspace(const OcpQpDims& d) : N(d.N) {
    Index oz = 0, oy = 0, ox = 0, ou = 0, oc = 0, ot = 0, os = 0;
    for (int k = 0; k <= N; ++k) {
      Node n;
      n.nx = d.nx[k];
      n.nu = d.nu[k];
      n.nx1 = k < N ? d.nx[k + 1] : 0;
      n.nz = n.nu + n.nx;
      n.nbu = d.nbu[k];
      n.nbx = d.nbx[k];
      n.nb = n.nbu + n.nbx;
      n.ng = d.ng[k];
      n.ns = d.ns[k];
      n.nc = n.nb + n.ng;
      n.nt = 2 * n.nc + 2 * n.ns;
      n.oz = oz;
      n.oy = oy;
      n.ox = ox;
      n.ou = ou;
      n.oc = oc;
      n.ot = ot;
      n.os = os;
      oz += n.nz;
      oy += n.nx1;
      ox += n.nx;
      ou += n.nu;
      oc += n.nc;
      ot += n.nt;
      os += n.ns;
      nd.push_back(n);
      BAt.push_back(MatrixXd::Zero(pad4(n.nz), n.nx1));
      G.push_back(MatrixXd::Zero(n.nz, n.ng));
      L.push_back(MatrixXd::Zero(pad4(n.nz), pad4(n.nz)));
      H.push_back(MatrixXd::Zero(pad4(n.nz), pad4(n.nz)));
      dg.push_back(VectorXd::Zero(pad4(n.nz)));
      kn.push_back(nullptr);
      U.push_back(MatrixXd::Zero(pad4(n.nz), n.nx1 + n.ng));
      bidx.push_back(VectorXi::Zero(n.nb));
      soft.push_back(VectorXi::Constant(n.nc, -1));
      srow.push_back(VectorXi::Zero(n.ns));
      ext.push_back(VectorXi::Zero(pad4(n.nz) / 4));
      ulo.push_back(VectorXi::Zero(pad4(n.nz) / 4));
      uhi.push_back(VectorXi::Zero(pad4(n.nz) / 4));
      sparse.push_back(0);
      s_zero.push_back(0);
    }
    for (VectorXd* w : {&z, &dz, &dz0, &rs, &grad, &h, &z_s, &rs_s}) w->setZero(oz);
    for (VectorXd* w : {&pi, &dpi, &dpi0, &req, &bvec, &tmp1, &tmp2, &pi_s, &req_s}) w->setZero(oy);
    for (VectorXd* w :
         {&lam, &t, &dlam, &dt, &dlam0, &dt0, &mask, &rin, &rc, &W, &rho, &tinv, &lam_s, &t_s})
      w->setZero(ot);
    for (VectorXd* w : {&v, &dv, &lb, &ub, &wrow, &grow, &dl}) w->setZero(oc);
    for (VectorXd* w : {&sl,  &su,  &dsl, &dsu, &dsl0, &dsu0, &rsl,  &rsu,  &Dl,    &Du,
                        &gsl, &gsu, &Zl,  &Zu,  &zl,   &zu,   &sl_s, &su_s, &rsl_s, &rsu_s})
      w->setZero(os);
  }

  // ---- setup --------------------------------------------------------------------------------

  // Copies the data into the node matrices, builds bounds, masks and soft maps. Returns false on
  // a soft row listed twice, or (scan) on a NaN/inf in the data other than the bounds, found by the
  // copies themselves (the bounds are checked in check_qp); sets trivially_infeasible if a hard row
  // has a finite lb > ub.
  bool setup(bool& trivially_infeasible, bool scan) {
    trivially_infeasible = false;
    m = 0;
    double nan0 = 0.0;  // the sum of every datum * 0: NaN iff one of them is NaN or inf
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      const DenseKernels& kk = *kn[k];
      const int np = pad4(n.nz);
      nan0 += kk.copy(n.nu, 1, qp->r[k].data(), n.nu, grad.data() + n.oz, n.nu);
      nan0 += kk.copy(n.nx, 1, qp->q[k].data(), n.nx, grad.data() + n.oz + n.nu, n.nx);
      if (k < N) {
        double* bat = BAt[k].data();
        nan0 += kk.transpose(n.nx1, n.nu, qp->B[k].data(), n.nx1, bat, np);
        nan0 += kk.transpose(n.nx1, n.nx, qp->A[k].data(), n.nx1, bat + n.nu, np);
        nan0 += kk.copy(n.nx1, 1, qp->b[k].data(), n.nx1, bvec.data() + n.oy, n.nx1);
      }
      // H = [R S'; S Q]: whole blocks copied (their strict upper parts are never read).
      double* hk = H[k].data();
      nan0 += kk.copy(n.nu, n.nu, qp->R[k].data(), n.nu, hk, np);
      nan0 += kk.transpose(n.nu, n.nx, qp->S[k].data(), n.nu, hk + n.nu, np);
      nan0 += kk.copy(n.nx, n.nx, qp->Q[k].data(), n.nx, hk + n.nu + n.nu * np, np);
      int s_nonzero = 0;  // exact (NaN counts as nonzero), branch-free
      if (s->exploit_structure) {
        const double* sk = qp->S[k].data();
        for (Index i = 0; i < qp->S[k].size(); ++i) s_nonzero |= sk[i] != 0.0;
      }
      s_zero[k] = s->exploit_structure && s_nonzero == 0 ? 1 : 0;
      double* gk = G[k].data();
      nan0 += kk.transpose(n.ng, n.nu, qp->D[k].data(), n.ng, gk, n.nz);
      nan0 += kk.transpose(n.ng, n.nx, qp->C[k].data(), n.ng, gk + n.nu, n.nz);
      int* bi = bidx[k].data();
      for (int i = 0; i < n.nbu; ++i) bi[i] = qp->idxbu[k](i);
      for (int i = 0; i < n.nbx; ++i) bi[n.nbu + i] = n.nu + qp->idxbx[k](i);
      double* lbk = lb.data() + n.oc;
      double* ubk = ub.data() + n.oc;
      std::copy_n(qp->lbu[k].data(), n.nbu, lbk);
      std::copy_n(qp->lbx[k].data(), n.nbx, lbk + n.nbu);
      std::copy_n(qp->lg[k].data(), n.ng, lbk + n.nb);
      std::copy_n(qp->ubu[k].data(), n.nbu, ubk);
      std::copy_n(qp->ubx[k].data(), n.nbx, ubk + n.nbu);
      std::copy_n(qp->ug[k].data(), n.ng, ubk + n.nb);
      int* sk = soft[k].data();
      std::fill_n(sk, n.nc, -1);
      for (int j = 0; j < n.ns; ++j) {
        const int row = n.nb + qp->idxs[k](j);
        if (sk[row] >= 0) return false;
        sk[row] = j;
        srow[k](j) = row;
      }
      double* mk = mask.data() + n.ot;
      for (int i = 0; i < n.nc; ++i) {
        const bool has_l = std::isfinite(lbk[i]), has_u = std::isfinite(ubk[i]);
        mk[n.lo(i)] = has_l ? 1.0 : 0.0;
        mk[n.up(i)] = has_u ? 1.0 : 0.0;
        if (has_l && has_u && sk[i] < 0 && lbk[i] > ubk[i]) trivially_infeasible = true;
        if (!has_l) lbk[i] = 0.0;
        if (!has_u) ubk[i] = 0.0;
      }
      for (int j = 0; j < n.ns; ++j) {
        mk[n.ls(j)] = mk[n.lo(srow[k](j))];
        mk[n.us(j)] = mk[n.up(srow[k](j))];
      }
      find_structure(k);
      nan0 += kk.copy(n.ns, 1, qp->Zl[k].data(), n.ns, Zl.data() + n.os, n.ns);
      nan0 += kk.copy(n.ns, 1, qp->Zu[k].data(), n.ns, Zu.data() + n.os, n.ns);
      nan0 += kk.copy(n.ns, 1, qp->zl[k].data(), n.ns, zl.data() + n.os, n.ns);
      nan0 += kk.copy(n.ns, 1, qp->zu[k].data(), n.ns, zu.data() + n.os, n.ns);
    }
    if (scan && !(nan0 == 0.0)) return false;
    m = static_cast<int>(mask.sum());
    return true;
  }

  // The zero blocks of node k's BAt and G (exact), in the layout U = [G w^1/2 | BAt Lp]: row block
  // b of U is zero outside [ulo, uhi), ulo = 0 if G has a nonzero there (else ng), uhi = ng +
  // the extent of BAt's row block.
  void find_structure(int k) {
    const Node& n = nd[k];
    sparse[k] = 0;
    if (!s->exploit_structure || n.nz == 0) return;
    const int np = pad4(n.nz), nblk = np / 4;
    VectorXi& e = ext[k];
    if (k < N && n.nx1 > 0)
      qp_kernels::row_block_extents(np, n.nx1, BAt[k].data(), np, e.data());
    else
      e.setZero();
    bool sp = false;
    for (int b = 0; b < nblk; ++b) {
      bool g_nz = false;
      const int r0 = 4 * b, r1 = std::min(r0 + 4, n.nz);
      for (int j = 0; j < n.ng && !g_nz; ++j) {
        const double* g = G[k].data() + static_cast<Index>(j) * n.nz;
        for (int r = r0; r < r1; ++r) g_nz = g_nz || g[r] != 0.0;
      }
      ulo[k](b) = g_nz ? 0 : n.ng;
      uhi[k](b) = n.ng + e(b);
      sp = sp || e(b) < n.nx1 || (n.ng > 0 && !g_nz);
    }
    sparse[k] = sp ? 1 : 0;
  }

  // ---- small per-node helpers ---------------------------------------------------------------

  // out = [zz(bidx); G' zz], the values of the constrained rows at zz.
  void rows(int k, const VectorXd& zz, VectorXd& out) const {
    const Node& n = nd[k];
    const auto zk = zz.segment(n.oz, n.nz);
    auto o = out.segment(n.oc, n.nc);
    for (int i = 0; i < n.nb; ++i) o(i) = zk(bidx[k](i));
    if (n.ng > 0) kn[k]->gemv_t(n.nz, n.ng, G[k].data(), n.nz, zk.data(), o.data() + n.nb);
  }

  // f -= J'(l_lower - l_upper): the forces of the multipliers ll of node k on z.
  template <class Out>
  void forces(int k, const VectorXd& ll, Out&& f) {
    const Node& n = nd[k];
    double* d = dl.data() + n.oc;  // upper minus lower: the force on z
    const double* lk = ll.data() + n.ot;
    for (int i = 0; i < n.nc; ++i) d[i] = lk[n.up(i)] - lk[n.lo(i)];
    double* fk = f.data();
    const int* bi = bidx[k].data();
    for (int i = 0; i < n.nb; ++i) fk[bi[i]] += d[i];
    if (n.ng > 0) kn[k]->gemv_n(n.nz, n.ng, G[k].data(), n.nz, d + n.nb, fk);
  }

  // ---- initial point ------------------------------------------------------------------------

  // Cold: z = 0, slacks t = max(constraint value, sqrt(mu0)), lam = mu0 / t. Warm: z (and pi,
  // soft slacks) from sol; with warm_duals the multipliers too, t and lam floored at warm_floor;
  // without, t and lam as on a cold start with mu0 -> warm_mu.
  void initialize(const OcpQpSolution* warm_sol, double floor_override = -1.0) {
    const bool warm = warm_sol != nullptr;
    const bool duals = warm && s->warm_duals;
    ineq_fresh = rc_lt = false;
    primal_zero = !warm;
    double mu0 = std::max(warm ? s->warm_mu : s->mu0, 1e-16);
    const OcpQpSolution* ws = warm_sol;
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      auto zk = z.segment(n.oz, n.nz);
      auto lk = lam.segment(n.ot, n.nt);
      if (warm) {
        zk.head(n.nu) = ws->u[k];
        zk.tail(n.nx) = ws->x[k];
        sl.segment(n.os, n.ns) = ws->sl[k].cwiseMax(0.0);
        su.segment(n.os, n.ns) = ws->su[k].cwiseMax(0.0);
        if (k < N) pi.segment(n.oy, n.nx1) = ws->pi[k];
      }
      if (duals) {
        const OcpQpSolution* warm = ws;
        lk.segment(n.lo(0), n.nbu) = warm->lam_lbu[k];
        lk.segment(n.lo(n.nbu), n.nbx) = warm->lam_lbx[k];
        lk.segment(n.lo(n.nb), n.ng) = warm->lam_lg[k];
        lk.segment(n.up(0), n.nbu) = warm->lam_ubu[k];
        lk.segment(n.up(n.nbu), n.nbx) = warm->lam_ubx[k];
        lk.segment(n.up(n.nb), n.ng) = warm->lam_ug[k];
        lk.segment(n.ls(0), n.ns) = warm->lam_ls[k];
        lk.segment(n.us(0), n.ns) = warm->lam_us[k];
      }
    }
    if (warm) {
      sl = sl.cwiseProduct(mask_ls());
      su = su.cwiseProduct(mask_us());
    } else {
      z.setZero();
      sl.setZero();
      su.setZero();
      pi.setZero();
    }
    // Constraint values at the initial primal point.
    double violation = 0.0;
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      if (warm)
        rows(k, z, v);
      else
        v.segment(n.oc, n.nc).setZero();  // z = 0
      double* tk = t.data() + n.ot;
      const double* vk = v.data() + n.oc;
      const double* lbk = lb.data() + n.oc;
      const double* ubk = ub.data() + n.oc;
      const int* sk = soft[k].data();
      const double* slk = sl.data() + n.os;
      const double* suk = su.data() + n.os;
      for (int i = 0; i < n.nc; ++i) {
        const int j = sk[i];
        tk[n.lo(i)] = vk[i] - lbk[i] + (j >= 0 ? slk[j] : 0.0);
        tk[n.up(i)] = ubk[i] - vk[i] + (j >= 0 ? suk[j] : 0.0);
      }
      for (int j = 0; j < n.ns; ++j) {
        tk[n.ls(j)] = slk[j];
        tk[n.us(j)] = suk[j];
      }
      const double* mk = mask.data() + n.ot;
      for (int i = 0; i < n.nt; ++i)
        if (mk[i] != 0.0) violation = std::max(violation, -tk[i]);
    }
    if (!warm) {
      // A cold start whose z = 0 is (nearly) primal feasible, e.g. the shifted plan of an RTI
      // scheme in delta coordinates, starts closer to the boundary: mu0 follows the violation.
      mu0 = std::clamp(std::max(violation, inf_norm(bvec)), std::min(s->mu0_min, mu0), mu0);
    }
    const double tmin =
        duals ? (floor_override >= 0 ? floor_override : s->warm_floor) : std::sqrt(mu0);
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      double* tk = t.data() + n.ot;
      double* lk = lam.data() + n.ot;
      const double* mk = mask.data() + n.ot;
      for (int i = 0; i < n.nt; ++i) {
        if (mk[i] == 0.0) {
          tk[i] = 1.0;
          lk[i] = 0.0;
        } else if (duals) {
          tk[i] = std::max(tk[i], tmin);
          lk[i] = std::max(lk[i], tmin);
        } else {
          tk[i] = std::max(tk[i], tmin);
          lk[i] = mu0 / tk[i];
        }
      }
      if (!duals) {
        // The slack-sign multipliers start at the exact penalty (zeroing the slack stationarity),
        // often orders of magnitude above mu0.
        for (int j = 0; j < n.ns; ++j) {
          const int row = srow[k](j);
          if (mk[n.ls(j)] != 0.0) lk[n.ls(j)] = std::max(zl(n.os + j) - lk[n.lo(row)], lk[n.ls(j)]);
          if (mk[n.us(j)] != 0.0) lk[n.us(j)] = std::max(zu(n.os + j) - lk[n.up(row)], lk[n.us(j)]);
        }
      }
    }
  }

  // mask of the sl >= 0 (resp. su >= 0) constraints, as a vector over the soft rows.
  VectorXd& mask_ls() {
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      for (int j = 0; j < n.ns; ++j) Dl(n.os + j) = mask(n.ot + n.ls(j));
    }
    return Dl;
  }
  VectorXd& mask_us() {
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      for (int j = 0; j < n.ns; ++j) Du(n.os + j) = mask(n.ot + n.us(j));
    }
    return Du;
  }

  // ---- residuals ----------------------------------------------------------------------------

  // Also sets quad_cost, the objective without the soft terms at this iterate, from the products
  // the residuals compute anyway: with out_k = H z + g + BAt pi_k - [0; pi_{k-1}] and the dynamics
  // residual e_k = BAt' z + b - x_{k+1}, z'Hz = z'out - z'g - pi'(e - b) - pi_k'x_{k+1} +
  // x_k'pi_{k-1}, whose last two terms cancel in the sum over the nodes.
  Residuals residuals() {
    Residuals res;
    double fz = 0.0;
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      const auto zk = z.segment(n.oz, n.nz);
      if (primal_zero)
        v.segment(n.oc, n.nc).setZero();
      else
        rows(k, z, v);
      // Primal inequality residuals a'z + c - t.
      // (Raw loops, as in recover_node; an absent side's slack is 0, so the soft terms may
      // follow the mask.)
      double* rk = rin.data() + n.ot;
      const double* tk = t.data() + n.ot;
      const double* vk = v.data() + n.oc;
      const double* lbk = lb.data() + n.oc;
      const double* ubk = ub.data() + n.oc;
      const double* mk = mask.data() + n.ot;
      const int nc = n.nc;
      for (int i = 0; i < nc; ++i) {
        rk[i] = (vk[i] - lbk[i] - tk[i]) * mk[i];
        rk[nc + i] = (ubk[i] - vk[i] - tk[nc + i]) * mk[nc + i];
      }
      for (int j = 0; j < n.ns; ++j) {
        const int row = srow[k](j);
        const double slj = sl(n.os + j), suj = su(n.os + j);
        rk[n.lo(row)] += slj * mk[n.lo(row)];
        rk[n.up(row)] += suj * mk[n.up(row)];
        rk[n.ls(j)] = (slj - tk[n.ls(j)]) * mk[n.ls(j)];
        rk[n.us(j)] = (suj - tk[n.us(j)]) * mk[n.us(j)];
      }
      // Stationarity.
      auto rsk = rs.segment(n.oz, n.nz);
      const auto gk = grad.segment(n.oz, n.nz);
      if (primal_zero) {
        rsk = gk;  // H 0 + g + BAt 0 - 0 (the data are finite)
      } else {
        kn[k]->stat(n.nu, n.nx, n.nx1, qp->R[k].data(), s_zero[k] ? nullptr : qp->S[k].data(),
                    qp->Q[k].data(), BAt[k].data(), pad4(n.nz), zk.data(), pi.data() + n.oy,
                    k > 0 ? pi.data() + nd[k - 1].oy : nullptr, grad.data() + n.oz, rsk.data(),
                    false);
        fz += zk.dot(rsk) + zk.dot(gk);
      }
      forces(k, lam, rsk);
      const double* lk = lam.data() + n.ot;
      for (int j = 0; j < n.ns; ++j) {
        const int row = srow[k](j), q = n.os + j;
        rsl(q) = mk[n.ls(j)] * (Zl(q) * sl(q) + zl(q) - lk[n.lo(row)] - lk[n.ls(j)]);
        rsu(q) = mk[n.us(j)] * (Zu(q) * su(q) + zu(q) - lk[n.up(row)] - lk[n.us(j)]);
      }
      // Dynamics.
      if (k < N && primal_zero) {
        req.segment(n.oy, n.nx1) = bvec.segment(n.oy, n.nx1);  // BAt' 0 + b - 0
      } else if (k < N) {
        kn[k]->dyn(n.nz, n.nx1, BAt[k].data(), pad4(n.nz), zk.data(), bvec.data() + n.oy,
                   z.data() + nd[k + 1].oz + nd[k + 1].nu, req.data() + n.oy, false);
        const auto pk = pi.segment(n.oy, n.nx1);
        fz -= pk.dot(req.segment(n.oy, n.nx1)) - pk.dot(bvec.segment(n.oy, n.nx1));
      }
    }
    quad_cost = 0.5 * fz;
    res.stat = std::max({vk->amax(static_cast<int>(rs.size()), rs.data()),
                         vk->amax(static_cast<int>(rsl.size()), rsl.data()),
                         vk->amax(static_cast<int>(rsu.size()), rsu.data())});
    res.eq = vk->amax(static_cast<int>(req.size()), req.data());
    res.ineq = vk->amax(static_cast<int>(rin.size()), rin.data());
    ineq_stats(res);
    return res;
  }

  // tinv, W, rc = lam t and lt for the current lam, t (see ineq_fresh).
  void refresh_ineq() {
    vk->ineq_state(static_cast<int>(lam.size()), lam.data(), t.data(), tinv.data(), W.data(),
                   rc.data(), lt);
    ineq_fresh = rc_lt = true;
  }
  // The complementarity and the dual norm of the residuals.
  void ineq_stats(Residuals& res) {
    if (!ineq_fresh) refresh_ineq();
    res.comp = lt[0];  // 0 on absent sides
    res.mu = m > 0 ? lt[1] / m : 0.0;
    res.ynorm = std::max(lt[2], vk->amax(static_cast<int>(pi.size()), pi.data()));
  }

  // The residuals after a step of length a along an exact Newton direction: the stationarity,
  // dynamics and inequality residuals are linear in the iterate, so they shrink by (1 - a) (up to
  // the rounding of the linear solve); complementarity and the dual norm are computed afresh.
  Residuals scaled_residuals(double a, const Residuals& prev) {
    const double f = 1.0 - a;
    rs *= f;
    rsl *= f;
    rsu *= f;
    req *= f;
    rin *= f;
    Residuals res;
    res.stat = f * prev.stat;
    res.eq = f * prev.eq;
    res.ineq = f * prev.ineq;
    ineq_stats(res);
    return res;
  }

  // Farkas certificate of the constraint set in the current duals (rule in the header).
  bool infeasible(double ynorm) {
    if (!(ynorm >= s->infeas_dual)) return false;
    double force = 0.0, gap = -bvec.dot(pi);
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      auto hk = h.segment(n.oz, n.nz);
      hk.setZero();
      if (k < N) hk.noalias() += BAt[k].topRows(n.nz) * pi.segment(n.oy, n.nx1);
      if (k > 0) hk.tail(n.nx) -= pi.segment(nd[k - 1].oy, n.nx);
      forces(k, lam, hk);
      const auto lk = lam.segment(n.ot, n.nt);
      for (int j = 0; j < n.ns; ++j) {
        const int row = srow[k](j);
        force = std::max(force, std::abs(lk(n.lo(row)) + lk(n.ls(j))));
        force = std::max(force, std::abs(lk(n.up(row)) + lk(n.us(j))));
      }
      gap += ub.segment(n.oc, n.nc).dot(lk.segment(n.up(0), n.nc)) -
             lb.segment(n.oc, n.nc).dot(lk.segment(n.lo(0), n.nc));
    }
    force = std::max(force, inf_norm(h));
    return force <= s->infeas_tol * ynorm && gap <= -s->infeas_tol * ynorm;
  }

  // ---- factorisation ------------------------------------------------------------------------

  // back: also the backward sweep of newton() for the right-hand sides as they are (the
  // predictor's), each node right after its factorisation, so that the sweep's node-to-node
  // chain runs alongside the factorisation's work; newton_fwd() then completes the step.
  bool factorize(bool back = false) {
    if (!ineq_fresh) refresh_ineq();  // W = lam / t: 0 on absent sides (lam = 0, t = 1)
    if (back) newton_rho();
    for (int k = N; k >= 0; --k) {
      const Node& n = nd[k];
      const double* Wk = W.data() + n.ot;
      const double* mk = mask.data() + n.ot;
      double* wk = wrow.data() + n.oc;
      for (int i = 0; i < n.nc; ++i) wk[i] = Wk[i] + Wk[n.nc + i];
      // Soft rows: eliminating the slack leaves the weight W_row (Z + W_sign) / (Z + W_row +
      // W_sign).
      for (int j = 0; j < n.ns; ++j) {
        const int row = srow[k](j), q = n.os + j;
        double w = 0.0;
        if (mk[n.ls(j)] != 0.0) {
          const double wl = Wk[n.lo(row)], ws = Wk[n.ls(j)];
          Dl(q) = Zl(q) + wl + ws;
          w += wl * (Zl(q) + ws) / Dl(q);
        }
        if (mk[n.us(j)] != 0.0) {
          const double wu = Wk[n.up(row)], ws = Wk[n.us(j)];
          Du(q) = Zu(q) + wu + ws;
          w += wu * (Zu(q) + ws) / Du(q);
        }
        wk[row] = w;
      }
      double dmax = 0.0;
      if (!factor_node(k, s->reg, dmax, true) && !factor_node(k, s->reg, dmax, false)) {
        // Rounding can make a nearly singular M indefinite: retry once with a larger shift.
        if (!factor_node(k, std::max(s->reg, 1e-8 * (1.0 + dmax)), dmax, false)) return false;
      }
      if (back) {
        rhs_node(k);
        back_node(k);
      }
    }
    return true;
  }

  // L = chol(M_k), M_k = H + reg I + box weights + G w G' + [B'; A'] P_{k+1} [B A]. L, U and
  // BAt have their rows padded to a multiple of 4 with zeros for the dense kernels. fused: M's
  // U U' term and the factorisation in one pass (dmax not computed); else apart, dmax = the
  // largest |diagonal entry| of M (for the shift of a retry).
  bool factor_node(int k, double reg, double& dmax, bool fused) {
    const Node& n = nd[k];
    if (n.nz == 0) return true;
    const int np = pad4(n.nz);
    MatrixXd& Lk = L[k];
    double* lk = Lk.data();
    const double* wk = wrow.data() + n.oc;
    const int* bi = bidx[k].data();
    double* dgk = dg[k].data();
    if (fused) {
      // The fused kernel reads H itself and adds the diagonal reg + box weights.
      for (int i = 0; i < n.nz; ++i) dgk[i] = reg;
      for (int i = 0; i < n.nb; ++i) dgk[bi[i]] += wk[i];
    } else {
      // L = H on and below the diagonal 4 x 4 blocks (the strict upper part is never read).
      kn[k]->copy_tril(np, n.nz, H[k].data(), lk, np);
      for (int i = 0; i < n.nz; ++i) lk[i * (np + 1)] += reg;
      for (int i = 0; i < n.nb; ++i) lk[bi[i] * (np + 1)] += wk[i];
    }
    MatrixXd& Uk = U[k];  // [G w^1/2 | BAt Lp]
    const bool sp = sparse[k] != 0;
    if (k < N && n.nx1 > 0) {
      const Node& nn = nd[k + 1];
      const int np1 = pad4(nn.nz);
      // The dense trmm: with BAt's extents it saves 22-36 % of the products but its run-time
      // loop bounds cost more instructions than that on the quadrotor (callgrind), about 1 % less
      // on the hexarotor; the extents serve syrk's ranges below.
      kn[k]->trmm_rl(np, n.nx1, BAt[k].data(), np, L[k + 1].data() + nn.nu + nn.nu * np1, np1,
                     Uk.data() + static_cast<Index>(n.ng) * np, np, nullptr);
    }
    for (int j = 0; j < n.ng; ++j) {
      const double sw = std::sqrt(wk[n.nb + j]);
      const double* g = G[k].data() + static_cast<Index>(j) * n.nz;
      double* u = Uk.data() + static_cast<Index>(j) * np;
      for (int i = 0; i < n.nz; ++i) u[i] = sw * g[i];
    }
    if (fused)
      return kn[k]->syrk_potrf(np, n.nz, static_cast<int>(Uk.cols()), Uk.data(), np, lk, np,
                               sp ? ulo[k].data() : nullptr, sp ? uhi[k].data() : nullptr,
                               H[k].data(), dgk);
    if (Uk.cols() > 0)
      kn[k]->syrk_add(np, n.nz, static_cast<int>(Uk.cols()), Uk.data(), np, Lk.data(), np,
                      sp ? ulo[k].data() : nullptr, sp ? uhi[k].data() : nullptr);
    dmax = Lk.diagonal().head(n.nz).cwiseAbs().maxCoeff();
    return kn[k]->potrf(np, n.nz, Lk.data(), np);
  }

  // ---- Newton step --------------------------------------------------------------------------

  // Step for the right-hand sides in rs, rsl, rsu, req, rin and rc (complementarity); fills dz,
  // dpi, dsl, dsu, dt, dlam. Uses the factorisation of the current iteration. duals false: dpi
  // is left as it was (the predictor: its step length and complementarity need dz, dt, dlam).
  void newton(bool duals = true) {
    newton_rho();
    for (int k = N; k >= 0; --k) {  // each node's right-hand side beside the sweep's chain
      rhs_node(k);
      back_node(k);
    }
    newton_fwd(duals);
  }
  // rho = (rc + lam rin) / t: 0 on absent sides
  void newton_rho() {
    vk->scaled_comp(static_cast<int>(lam.size()), 1.0, rc.data(), lam.data(), rin.data(),
                    tinv.data(), rho.data());
  }
  // Backward: h_k -> [lu_k; p_k] in place (p_k: gradient of the cost-to-go at node k), with the
  // factorisation's BAt Lp (in U after the general rows' columns).
  void back_node(int k) {
    const Node& n = nd[k];
    const bool next = k < N && n.nx1 > 0;
    const Node& nn = nd[next ? k + 1 : k];
    const int ld1 = pad4(nn.nz);
    kn[k]->back(n.nz, n.nu, L[k].data(), pad4(n.nz), h.data() + n.oz, next ? n.nx1 : 0,
                next ? L[k + 1].data() + nn.nu * (ld1 + 1) : nullptr, ld1, req.data() + n.oy,
                next ? h.data() + nn.oz + nn.nu : nullptr, BAt[k].data(), pad4(n.nz),
                tmp1.data() + n.oy, tmp2.data() + n.oy,
                next ? U[k].data() + static_cast<Index>(n.ng) * pad4(n.nz) : nullptr);
  }
  // dpi of a step whose forward sweep left it out (newton_fwd(false)).
  void predictor_duals() {
    for (int k = 0; k < N; ++k) {
      const Node& n = nd[k];
      if (n.nx1 == 0) continue;
      const Node& nn = nd[k + 1];
      const int ld1 = pad4(nn.nz);
      kn[k]->duals(n.nx1, L[k + 1].data() + nn.nu * (ld1 + 1), ld1, dz.data() + nn.oz + nn.nu,
                   h.data() + nn.oz + nn.nu, dpi.data() + n.oy, tmp1.data() + n.oy);
    }
  }
  // The step from the backward sweep's h: dx0, the forward sweep, dlam.
  void newton_fwd(bool duals) {
    {  // x0 when it is a variable: P0 dx0 = -p0.
      const Node& n = nd[0];
      auto dx0 = dz.segment(n.oz + n.nu, n.nx);
      dx0 = -h.segment(n.oz + n.nu, n.nx);
      const auto Lxx = L[0].block(n.nu, n.nu, n.nx, n.nx);
      Lxx.triangularView<Lower>().solveInPlace(dx0);
      Lxx.transpose().triangularView<Upper>().solveInPlace(dx0);
    }
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      const bool next = k < N && n.nx1 > 0;
      const Node& nn = nd[next ? k + 1 : k];
      const int ld1 = pad4(nn.nz);
      kn[k]->fwd(n.nz, n.nu, L[k].data(), pad4(n.nz), h.data() + n.oz, dz.data() + n.oz,
                 next ? n.nx1 : 0, next ? L[k + 1].data() + nn.nu * (ld1 + 1) : nullptr, ld1,
                 req.data() + n.oy, next ? h.data() + nn.oz + nn.nu : nullptr, BAt[k].data(),
                 pad4(n.nz), next ? dz.data() + nn.oz + nn.nu : nullptr,
                 duals ? dpi.data() + n.oy : nullptr, tmp1.data() + n.oy);
      recover_node(k);
    }
    // dlam = -(rc + lam dt) / t: 0 on absent sides (rc = dt = 0)
    vk->scaled_comp(static_cast<int>(lam.size()), -1.0, rc.data(), lam.data(), dt.data(),
                    tinv.data(), dlam.data());
  }

  // h = rs + J'(g_row): the reduced gradient, soft slacks eliminated.
  // (Plain loops on the node's raw entries: the nodes' vectors are a dozen entries long, too short
  // for Eigen's per-expression set-up to pay.)
  void rhs_node(int k) {
    const Node& n = nd[k];
    const double* rk = rho.data() + n.ot;
    const double* Wk = W.data() + n.ot;
    const double* mk = mask.data() + n.ot;
    double* gk = grow.data() + n.oc;
    const int nc = n.nc;
    for (int i = 0; i < nc; ++i) gk[i] = rk[i] - rk[nc + i];
    for (int j = 0; j < n.ns; ++j) {
      const int row = srow[k](j), q = n.os + j;
      double gr = 0.0;
      if (mk[n.ls(j)] != 0.0) {
        gsl(q) = rsl(q) + rk[n.lo(row)] + rk[n.ls(j)];
        gr += rk[n.lo(row)] - Wk[n.lo(row)] * gsl(q) / Dl(q);
      }
      if (mk[n.us(j)] != 0.0) {
        gsu(q) = rsu(q) + rk[n.up(row)] + rk[n.us(j)];
        gr -= rk[n.up(row)] - Wk[n.up(row)] * gsu(q) / Du(q);
      }
      gk[row] = gr;
    }
    double* hk = h.data() + n.oz;
    std::copy_n(rs.data() + n.oz, n.nz, hk);
    const int* bi = bidx[k].data();
    for (int i = 0; i < n.nb; ++i) hk[bi[i]] += gk[i];
    if (n.ng > 0) kn[k]->gemv_n(n.nz, n.ng, G[k].data(), n.nz, gk + n.nb, hk);
  }

  // Slack steps and dt of node k from dz (dlam follows globally). An absent side has mask 0 and
  // no slack step (dsl = 0 where the lower side is absent, dsu likewise), so masking before the
  // soft rows' terms gives the same dt.
  void recover_node(int k) {
    const Node& n = nd[k];
    rows(k, dz, dv);
    const double* dvk = dv.data() + n.oc;
    const double* Wk = W.data() + n.ot;
    const double* mk = mask.data() + n.ot;
    const double* rk = rin.data() + n.ot;
    double* dtk = dt.data() + n.ot;
    const int nc = n.nc;
    for (int i = 0; i < nc; ++i) {
      dtk[i] = (dvk[i] + rk[i]) * mk[i];
      dtk[nc + i] = (rk[nc + i] - dvk[i]) * mk[nc + i];
    }
    for (int j = 0; j < n.ns; ++j) {
      const int row = srow[k](j), q = n.os + j;
      const double l = mk[n.ls(j)] != 0.0 ? -(gsl(q) + Wk[n.lo(row)] * dvk[row]) / Dl(q) : 0.0;
      const double u = mk[n.us(j)] != 0.0 ? -(gsu(q) - Wk[n.up(row)] * dvk[row]) / Du(q) : 0.0;
      dsl(q) = l;
      dsu(q) = u;
      dtk[n.lo(row)] += l;
      dtk[n.up(row)] += u;
      dtk[n.ls(j)] = (l + rk[n.ls(j)]) * mk[n.ls(j)];
      dtk[n.us(j)] = (u + rk[n.us(j)]) * mk[n.us(j)];
    }
  }

  // Residual of the Newton equations (stationarity, dynamics) at the computed step, written into
  // the right-hand-side buffers with zero inequality/complementarity parts: newton() then
  // returns the iterative-refinement correction. Returns its inf-norm.
  double linear_residual() {
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      const auto dzk = dz.segment(n.oz, n.nz);
      auto rsk = rs.segment(n.oz, n.nz);
      kn[k]->stat(n.nu, n.nx, n.nx1, qp->R[k].data(), s_zero[k] ? nullptr : qp->S[k].data(), qp->Q[k].data(),
                  BAt[k].data(), pad4(n.nz), dzk.data(), dpi.data() + n.oy,
                  k > 0 ? dpi.data() + nd[k - 1].oy : nullptr, nullptr, rsk.data(), true);
      forces(k, dlam, rsk);
      const auto dlk = dlam.segment(n.ot, n.nt);
      const auto mk = mask.segment(n.ot, n.nt);
      for (int j = 0; j < n.ns; ++j) {
        const int row = srow[k](j), q = n.os + j;
        rsl(q) += mk(n.ls(j)) * (Zl(q) * dsl(q) - dlk(n.lo(row)) - dlk(n.ls(j)));
        rsu(q) += mk(n.us(j)) * (Zu(q) * dsu(q) - dlk(n.up(row)) - dlk(n.us(j)));
      }
      if (k < N)
        kn[k]->dyn(n.nz, n.nx1, BAt[k].data(), pad4(n.nz), dzk.data(), nullptr,
                   dz.data() + nd[k + 1].oz + nd[k + 1].nu, req.data() + n.oy, true);
    }
    rin.setZero();
    rc.setZero();
    rc_lt = false;
    return std::max({inf_norm(rs), inf_norm(rsl), inf_norm(rsu), inf_norm(req)});
  }

  void save_step() {
    dz0 = dz;
    dpi0 = dpi;
    dlam0 = dlam;
    dt0 = dt;
    dsl0 = dsl;
    dsu0 = dsu;
  }
  void restore_step() {
    dz = dz0;
    dpi = dpi0;
    dlam = dlam0;
    dt = dt0;
    dsl = dsl0;
    dsu = dsu0;
  }
  // rc += v - clamp(v, 0.1 target, 10 target) with v the products at the trial step length a.
  void add_centrality(double a, double target) {
    rc_lt = false;
    const double lo = 0.1 * target, hi = 10.0 * target;
    for (Index i = 0; i < t.size(); ++i) {
      if (mask(i) == 0.0) continue;
      const double v = (t(i) + a * dt(i)) * (lam(i) + a * dlam(i));
      double c = 0.0;
      if (v < lo)
        c = v - lo;
      else if (v > hi)
        c = std::min(v - hi, hi);
      rc(i) += c;
    }
  }
  // A trial step (see solve()) is undone from these copies: the iterate and the residuals (the
  // right-hand sides of the corrector, or of linear_residual()). tinv, W, rc = lam t and lt are
  // recomputed from lam, t by the formulas update() used for them: the same bits.
  void save_iterate() {
    z_s = z;
    pi_s = pi;
    sl_s = sl;
    su_s = su;
    lam_s = lam;
    t_s = t;
    primal_zero_s = primal_zero;
    rs_s = rs;
    rin_s = rin;
    rsl_s = rsl;
    rsu_s = rsu;
    req_s = req;
  }
  void restore_iterate() {
    z = z_s;
    pi = pi_s;
    sl = sl_s;
    su = su_s;
    lam = lam_s;
    t = t_s;
    primal_zero = primal_zero_s;
    refresh_ineq();
    rs = rs_s;
    rin = rin_s;
    rsl = rsl_s;
    rsu = rsu_s;
    req = req_s;
  }
  void add_saved_step() {
    dz += dz0;
    dpi += dpi0;
    dlam += dlam0;
    dt += dt0;
    dsl += dsl0;
    dsu += dsu0;
  }

  // ---- step ---------------------------------------------------------------------------------

  // Mehrotra's starting point: the full affine step from the cold start, then t and lam shifted
  // to be positive (1.5 x the most negative entry) and centred (half the mean product).
  void mehrotra_shift() {
    ineq_fresh = rc_lt = primal_zero = false;
    z += dz;
    pi += dpi;
    sl += dsl;
    su += dsu;
    t += dt;
    lam += dlam;
    double tmin = 0.0, lmin = 0.0;
    for (Index i = 0; i < t.size(); ++i) {
      if (mask(i) == 0.0) continue;
      tmin = std::min(tmin, t(i));
      lmin = std::min(lmin, lam(i));
    }
    const double floor = 1e-8 * std::max(1.0, s->mu0);
    t += (1.5 * -tmin + floor) * mask;
    lam += (1.5 * -lmin + floor) * mask;
    const double prod = lam.dot(t);
    const double st = t.dot(mask), sla = lam.dot(mask);
    t += (0.5 * prod / std::max(sla, 1e-300)) * mask;
    lam += (0.5 * prod / std::max(st, 1e-300)) * mask;
  }

  double max_step() const {
    return vk->step(static_cast<int>(lam.size()), t.data(), dt.data(), lam.data(), dlam.data());
  }

  // The largest product lam t after a step of length a (what update(a) and residuals() report).
  double comp_after(double a) const {
    return vk->comp_after(static_cast<int>(lam.size()), a, dlam.data(), dt.data(), mask.data(),
                          lam.data(), t.data());
  }

  double mu_after(double a) const {
    if (m == 0) return 0.0;
    return vk->mu_after(static_cast<int>(lam.size()), a, lam.data(), t.data(), dlam.data(),
                        dt.data()) /
           m;
  }

  void set_rc_affine() {
    if (!ineq_fresh) refresh_ineq();
    if (!rc_lt) rc = lam.cwiseProduct(t);
    rc_lt = true;
  }
  // rc = lam t + dlam dt - target mask (rc held lam t).
  void set_rc_corrector(double target) {
    set_rc_affine();
    vk->corrector(static_cast<int>(rc.size()), target, dlam.data(), dt.data(), mask.data(),
                  rc.data());
    rc_lt = false;
  }

  bool step_finite() const {
    auto scan = [&](const VectorXd& x) { return vk->scan(static_cast<int>(x.size()), x.data()); };
    return scan(dz) + scan(dpi) + scan(dlam) + scan(dt) + scan(dsl) + scan(dsu) == 0.0;
  }

  // The step, and with it tinv, W, rc = lam t and lt of the new lam, t (ineq_fresh).
  void update(double a) {
    auto axpy = [&](const VectorXd& d, VectorXd& x) {
      vk->axpy_scan(static_cast<int>(x.size()), a, d.data(), x.data());
    };
    axpy(dz, z);
    axpy(dpi, pi);
    axpy(dsl, sl);
    axpy(dsu, su);
    // Keep the present sides strictly interior against rounding (absent ones stay lam 0, t 1).
    vk->update_ineq(static_cast<int>(lam.size()), a, dlam.data(), dt.data(), mask.data(),
                    lam.data(), t.data(), tinv.data(), W.data(), rc.data(), lt);
    ineq_fresh = rc_lt = true;
    primal_zero = false;
  }

  // ---- output -------------------------------------------------------------------------------

  // The objective at the iterate of the last residuals() call (quad_cost, no second H z).
  double objective() const {
    return quad_cost + (0.5 * Zl.cwiseProduct(sl) + zl).dot(sl) +
           (0.5 * Zu.cwiseProduct(su) + zu).dot(su);
  }

  void write(OcpQpSolution& sol) const {
    for (int k = 0; k <= N; ++k) {
      const Node& n = nd[k];
      const auto zk = z.segment(n.oz, n.nz);
      const auto lk = lam.segment(n.ot, n.nt);
      sol.u[k] = zk.head(n.nu);
      sol.x[k] = zk.tail(n.nx);
      if (k < N) sol.pi[k] = pi.segment(n.oy, n.nx1);
      sol.lam_lbu[k] = lk.segment(n.lo(0), n.nbu);
      sol.lam_lbx[k] = lk.segment(n.lo(n.nbu), n.nbx);
      sol.lam_lg[k] = lk.segment(n.lo(n.nb), n.ng);
      sol.lam_ubu[k] = lk.segment(n.up(0), n.nbu);
      sol.lam_ubx[k] = lk.segment(n.up(n.nbu), n.nbx);
      sol.lam_ug[k] = lk.segment(n.up(n.nb), n.ng);
      sol.lam_ls[k] = lk.segment(n.ls(0), n.ns);
      sol.lam_us[k] = lk.segment(n.us(0), n.ns);
      sol.sl[k] = sl.segment(n.os, n.ns);
      sol.su[k] = su.segment(n.os, n.ns);
    }
  }
};

OcpQpSolver::OcpQpSolver(const OcpQpDims& dims, const QpSettings& settings)
    : dims_(dims), settings_(settings) {
  dims_.validate();
  ws_ = std::make_unique<Workspace>(dims_);
}
OcpQpSolver::~OcpQpSolver() = default;
OcpQpSolver::OcpQpSolver(OcpQpSolver&&) noexcept = default;
OcpQpSolver& OcpQpSolver::operator=(OcpQpSolver&&) noexcept = default;

QpStatus OcpQpSolver::solve(const OcpQp& qp, OcpQpSolution& sol) {
  const auto t0 = std::chrono::steady_clock::now();
  stats_ = QpStats{};
  auto finish = [&](QpStatus status) {
    stats_.status = status;
    stats_.solve_time_us =
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    return status;
  };
  if (!check_solution_shape(sol, dims_) || !check_qp(qp, dims_, settings_.check_input))
    return finish(QpStatus::InvalidInput);

  Workspace& w = *ws_;
  const QpSettings& st = settings_;
  for (int k = 0; k <= dims_.N; ++k) {
    const Node& n = w.nd[k];
    w.kn[k] = &qp_kernels::kernels_for(n.nu, n.nx, n.nx1);
  }
  w.vk = &qp_kernels::vector_kernels();
  w.qp = &qp;
  w.s = &st;
  bool trivially_infeasible = false;
  if (!w.setup(trivially_infeasible, st.check_input)) return finish(QpStatus::InvalidInput);
  for (int k = 0; k <= dims_.N; ++k) stats_.structured_nodes += w.sparse[k];
  const bool warm = st.warm_start && solution_finite(sol);
  const bool adapt = warm && st.warm_duals && st.warm_adapt > 0.0;
  if (!adapt) w.initialize(warm ? &sol : nullptr);  // (adapt: initialised twice below)
  if (adapt) {
    // The floor follows the distance of the guess from optimality for this problem: a guess that
    // (nearly) solves it keeps its complementarity, a poor one is pushed into the interior.
    w.initialize(&sol, 1e-12);
    const Residuals r0 = w.residuals();
    const double d = std::max({r0.stat, r0.eq, r0.ineq});
    w.initialize(&sol, std::clamp(st.warm_adapt * d, st.warm_floor_min, st.warm_floor));
  }

  QpStatus status = QpStatus::MaxIterations;
  int it = 0;
  Residuals res = w.residuals();
  // Cold start: one affine step from the initial point, then Mehrotra's shift (an iteration).
  auto mehrotra_start = [&]() {
    if (!st.mehrotra_start || w.m == 0 || it >= st.max_iter) return true;
    if (!w.factorize()) return false;
    w.set_rc_affine();
    w.newton();
    if (!w.step_finite()) return false;
    w.mehrotra_shift();
    res = w.residuals();
    ++it;
    return true;
  };
  if (!warm && !trivially_infeasible && !mehrotra_start()) return finish(QpStatus::NumericalError);
  bool warm_phase = warm;
  bool exact = true;  // res holds the true residuals (not the (1 - alpha) estimate)
  int short_steps = 0;
  if (trivially_infeasible) status = QpStatus::Infeasible;
  // The linear residuals times f (their estimate after a step of length 1 - f) within tolerance.
  auto linear_within = [&](double f) {
    return f * res.stat <= st.tol_stat && f * res.eq <= st.tol_eq && f * res.ineq <= st.tol_ineq;
  };
  auto converged = [&](const Residuals& r) {
    return r.stat <= st.tol_stat && r.eq <= st.tol_eq && r.ineq <= st.tol_ineq &&
           r.comp <= st.tol_comp;
  };
  const bool trials = st.trial_step && st.estimate_residuals;
  for (; !trivially_infeasible; ++it) {
#ifdef PCNMPC_QP_DEBUG
    std::fprintf(stderr, "it %2d stat %.2e eq %.2e ineq %.2e comp %.2e mu %.2e y %.2e alpha %.3e\n",
                 it, res.stat, res.eq, res.ineq, res.comp, res.mu, res.ynorm, stats_.alpha);
#endif
    if (converged(res)) {
      status = QpStatus::Solved;
      break;
    }
    if (it >= st.max_iter) break;
    if (w.infeasible(res.ynorm)) {
      status = QpStatus::Infeasible;
      break;
    }
    // Predictor: the affine-scaling direction (its dpi is not needed), its backward sweep within
    // the factorisation.
    if (w.m > 0) w.set_rc_affine();
    if (!w.factorize(w.m > 0)) {
      status = QpStatus::NumericalError;
      break;
    }
    const double tau = std::min(std::max(st.tau, 1.0 - res.mu), 1.0 - 1e-10);
    auto step_length = [&](double a_max) { return w.m == 0 ? 1.0 : std::min(1.0, tau * a_max); };
    bool taken = false;
    double alpha = 1.0;
    double a_max = -1.0;  // the step to the boundary of the current step, once known
    // A step that the (1 - alpha) estimate and the exact complementarity after it say converges is
    // tried: kept if the true residuals at the new iterate pass (they then end the solve), else
    // undone to the bit.
    auto try_step = [&](double a, bool predictor) {
      if (!(linear_within(1.0 - a) && w.comp_after(a) <= st.tol_comp)) return false;
      if (predictor) w.predictor_duals();  // (its sweep left dpi out)
      if (!w.step_finite()) return false;
      ++stats_.trials;
      w.save_iterate();
      w.update(a);
      const Residuals r1 = w.residuals();
      if (!converged(r1)) {
        w.restore_iterate();
        return false;
      }
      ++stats_.trials_kept;
      res = r1;
      exact = true;
      stats_.alpha = a;
      return true;
    };
    if (w.m > 0) {
      // When even the longest step (tau) could meet the linear tolerances, the affine step is
      // tried as it is: it may end the solve without a corrector.
      const bool affine_trial = trials && linear_within(1.0 - tau);
      w.newton_fwd(false);
      const double a_aff = w.max_step();
      if (affine_trial) {
        alpha = step_length(a_aff);
        taken = try_step(alpha, true);
        stats_.affine_steps += taken;
      }
      if (!taken) {
        const double mu_aff = w.mu_after(a_aff);
        const double sigma =
            std::clamp(std::pow(mu_aff / std::max(res.mu, 1e-300), 3), 0.0, 1.0);
        // Corrector with centring. The target never goes far below the tolerance: products much
        // smaller than tol_comp only make W = lam / t badly scaled.
        const double target = std::max(sigma * res.mu, 0.1 * st.tol_comp);
        w.set_rc_corrector(target);
        w.newton();
        // Gondzio's centrality correctors: push the products at a longer trial step into
        // [0.1, 10] x target; kept only if they lengthen the step.
        double a = w.max_step();
        for (int c = 0; c < st.gondzio_max && a < 0.9; ++c) {
          const double a_trial = std::min(1.0, 1.5 * a + 0.1);
          w.save_step();
          w.add_centrality(a_trial, target);
          w.newton();
          const double a_new = w.max_step();
          if (a_new < a + 0.1 * (a_trial - a)) {
            w.restore_step();
            break;
          }
          a = a_new;
          ++stats_.correctors;
        }
        a_max = a;
      }
    } else {
      w.rc.setZero();
      w.rc_lt = false;
      w.newton();
    }
    // Iterative refinement once the Riccati recursion sees large W (t -> 0 on active sides).
    const bool refine = !taken && st.itref_max > 0 && res.mu < st.itref_mu;
    // A step that meets every tolerance needs no refinement (the last one, usually): tried first.
    if (refine && trials) {
      if (a_max < 0.0) a_max = w.max_step();
      alpha = step_length(a_max);
      taken = try_step(alpha, false);
    }
    if (!taken) {
      if (refine) {
        const double thr = 0.1 * std::min(st.tol_stat, st.tol_eq);
        double e = w.linear_residual();
        for (int r = 0; r < st.itref_max && e > thr; ++r) {
          w.save_step();
          w.newton();               // correction for the residual e
          e = w.linear_residual();  // e + K correction
          w.add_saved_step();
          ++stats_.refinements;
          a_max = -1.0;  // a refined step
        }
      }
      alpha = step_length(a_max >= 0.0 ? a_max : w.max_step());
      if (!w.step_finite()) {
        status = QpStatus::NumericalError;
        break;
      }
      w.update(alpha);
      stats_.alpha = alpha;
      // Residuals computed only when a termination test could pass (always on the true
      // residuals): otherwise the linear ones follow from the step (1 - alpha), which is exact for
      // the Newton system; near the end (refinement) they are always computed.
      exact = refine || !st.estimate_residuals;
      if (exact) {
        res = w.residuals();
      } else {
        res = w.scaled_residuals(alpha, res);
        exact = converged(res);
        if (exact) res = w.residuals();
      }
    }
    if (alpha < 1e-12) {
      status = w.infeasible(res.ynorm) ? QpStatus::Infeasible : QpStatus::NumericalError;
      ++it;
      break;
    }
    // A warm start jammed against the boundary (the guess is poor for this problem, e.g. an
    // active-set change or an infeasible problem) crawls with tiny steps: restart cold.
    short_steps = alpha < st.warm_restart_alpha ? short_steps + 1 : 0;
    if (warm_phase && short_steps >= 2) {
      warm_phase = false;
      short_steps = 0;
      ++stats_.restarts;
      w.initialize(nullptr);
      res = w.residuals();
      exact = true;
      ++it;
      if (!mehrotra_start()) {
        status = QpStatus::NumericalError;
        break;
      }
      --it;  // the loop increment counts the next one
    }
  }
  if (!exact) res = w.residuals();  // the stats report true residuals
  stats_.iterations = it;
  stats_.res_stat = res.stat;
  stats_.res_eq = res.eq;
  stats_.res_ineq = res.ineq;
  stats_.res_comp = res.comp;
  stats_.mu = res.mu;
  w.write(sol);
  sol.objective = w.objective();
  return finish(status);
}

}  // namespace pcnmpc
