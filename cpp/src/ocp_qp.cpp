// Mehrotra predictor-corrector interior-point method for OCP-QPs with a Riccati Newton step.
//
// Every inequality (a box side, a general-row side, or a slack sign constraint) is written as
// a_i' z + c_i - t_i = 0 with a slack t_i >= 0 and a multiplier lam_i >= 0. Per node the
// inequalities are stored as [lower sides (nc) | upper sides (nc) | sl >= 0 (ns) | su >= 0 (ns)],
// the rows being [u boxes (nbu) | x boxes (nbx) | general rows (ng)], nc = nbu + nbx + ng.
// Infinite sides are masked out (mask 0, lam 0, t 1, zero step), so they never enter the arithmetic.
//
// Newton step: eliminating dt and dlam gives, per node, the Hessian H + sum_i W_i a_i a_i' with
// W = lam / t and the gradient r_stat + sum_i a_i rho_i with rho = (r_comp + lam r_ineq) / t. The
// soft slacks are node-local and are eliminated in closed form (a scalar Schur complement per side),
// which leaves a weight w_row and a gradient g_row per row. The remaining equality-constrained LQ
// problem is solved by the square-root Riccati recursion: with Lp_{k+1} the Cholesky factor of
// P_{k+1}, M_k = [R S; S' Q] + [B'; A'] Lp Lp' [B A] is factorised once, and the trailing block of
// chol(M_k) is Lp_k (the Schur complement Q - S' R^-1 S is P_k).
#include "pcnmpc/ocp_qp.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cstdio>
#include <chrono>
#include <cmath>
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

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();

[[noreturn]] void dims_error(const std::string& field, const std::string& problem) {
  throw std::invalid_argument("OcpQpDims." + field + ": " + problem);
}

VectorXi iota(int n) { return VectorXi::LinSpaced(n, 0, n - 1); }

bool finite(const Eigen::Ref<const MatrixXd>& m) { return m.allFinite(); }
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

// ---------------------------------------------------------------------------------------------
// Workspace: everything the iterations touch, sized once in the constructor.

struct Stage {
  int nx, nu, nx1, nbu, nbx, nb, ng, ns, nc, nt, nz;
  // Iterate and step.
  VectorXd x, u, sl, su, pi, lam, t;
  VectorXd dx, du, dsl, dsu, dpi, dlam, dt;
  // Bounds with absent sides replaced by 0, masks (1 = present), soft row maps.
  VectorXd lb, ub, mask;
  VectorXi soft;  // row -> soft index or -1
  VectorXi srow;  // soft index -> row
  // Residuals.
  VectorXd v, dv, rs_u, rs_x, rs_sl, rs_su, r_eq, r_ineq, dl;
  // Newton step.
  VectorXd W, rho, rcomp, wrow, grow, Dl, Du, gsl, gsu, h, p, lu, tu, tmp, tmp2;
  MatrixXd L, BAt, U;

  Stage(const OcpQpDims& d, int k) {
    const int N = d.N;
    nx = d.nx[k];
    nu = d.nu[k];
    nx1 = k < N ? d.nx[k + 1] : 0;
    nbu = d.nbu[k];
    nbx = d.nbx[k];
    nb = nbu + nbx;
    ng = d.ng[k];
    ns = d.ns[k];
    nc = nb + ng;
    nt = 2 * nc + 2 * ns;
    nz = nu + nx;
    for (VectorXd* vec : {&x, &dx, &rs_x, &p}) vec->setZero(nx);
    for (VectorXd* vec : {&u, &du, &rs_u, &lu, &tu}) vec->setZero(nu);
    for (VectorXd* vec : {&sl, &su, &dsl, &dsu, &rs_sl, &rs_su, &Dl, &Du, &gsl, &gsu})
      vec->setZero(ns);
    for (VectorXd* vec : {&pi, &dpi, &r_eq, &tmp, &tmp2}) vec->setZero(nx1);
    for (VectorXd* vec : {&lam, &t, &dlam, &dt, &mask, &r_ineq, &W, &rho, &rcomp}) vec->setZero(nt);
    for (VectorXd* vec : {&lb, &ub, &v, &dv, &wrow, &grow, &dl}) vec->setZero(nc);
    h.setZero(nz);
    soft.setConstant(nc, -1);
    srow.setZero(ns);
    L.setZero(nz, nz);
    BAt.setZero(nz, nx1);
    U.setZero(nz, nx1 + ng);
  }

  // Lower-side and upper-side index of row i, sl/su sign-constraint index of soft j.
  int lo(int i) const { return i; }
  int up(int i) const { return nc + i; }
  int ls(int j) const { return 2 * nc + j; }
  int us(int j) const { return 2 * nc + ns + j; }

  // v = [u(idxbu); x(idxbx); C x + D u] for the given (x, u).
  void rows(const OcpQp& qp, int k, const VectorXd& xx, const VectorXd& uu, VectorXd& out) const {
    const VectorXi& ibu = qp.idxbu[k];
    const VectorXi& ibx = qp.idxbx[k];
    for (int i = 0; i < nbu; ++i) out(i) = uu(ibu(i));
    for (int i = 0; i < nbx; ++i) out(nbu + i) = xx(ibx(i));
    if (ng > 0) {
      auto g = out.tail(ng);
      g.noalias() = qp.C[k] * xx;
      g.noalias() += qp.D[k] * uu;
    }
  }
};

struct OcpQpSolver::Workspace {
  std::vector<Stage> st;
  int m = 0;  // number of present inequalities
  bool trivially_infeasible = false;

  explicit Workspace(const OcpQpDims& d) {
    st.reserve(d.N + 1);
    for (int k = 0; k <= d.N; ++k) st.emplace_back(d, k);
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
      if (scan_values && !(finite(qp.A[k]) && finite(qp.B[k]) && finite(qp.b[k]))) return false;
    }
    if (!shape(qp.Q[k], nx, nx) || !shape(qp.S[k], nu, nx) || !shape(qp.R[k], nu, nu) ||
        !shape(qp.q[k], nx) || !shape(qp.r[k], nu) || !shape(qp.idxbx[k], nbx) ||
        !shape(qp.idxbu[k], nbu) || !shape(qp.lbx[k], nbx) || !shape(qp.ubx[k], nbx) ||
        !shape(qp.lbu[k], nbu) || !shape(qp.ubu[k], nbu) || !shape(qp.C[k], ng, nx) ||
        !shape(qp.D[k], ng, nu) || !shape(qp.lg[k], ng) || !shape(qp.ug[k], ng) ||
        !shape(qp.idxs[k], ns) || !shape(qp.Zl[k], ns) || !shape(qp.Zu[k], ns) ||
        !shape(qp.zl[k], ns) || !shape(qp.zu[k], ns))
      return false;
    if (!indices_ok(qp.idxbx[k], nx) || !indices_ok(qp.idxbu[k], nu) ||
        !indices_ok(qp.idxs[k], ng))
      return false;
    if (scan_values) {
      if (!(finite(qp.Q[k]) && finite(qp.S[k]) && finite(qp.R[k]) && finite(qp.q[k]) &&
            finite(qp.r[k]) && finite(qp.C[k]) && finite(qp.D[k]) && finite(qp.Zl[k]) &&
            finite(qp.Zu[k]) && finite(qp.zl[k]) && finite(qp.zu[k])))
        return false;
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
  if (!sizes_ok(s.x, n1) || !sizes_ok(s.u, n1) || !sizes_ok(s.pi, N) ||
      !sizes_ok(s.lam_lbx, n1) || !sizes_ok(s.lam_ubx, n1) || !sizes_ok(s.lam_lbu, n1) ||
      !sizes_ok(s.lam_ubu, n1) || !sizes_ok(s.lam_lg, n1) || !sizes_ok(s.lam_ug, n1) ||
      !sizes_ok(s.sl, n1) || !sizes_ok(s.su, n1) || !sizes_ok(s.lam_ls, n1) ||
      !sizes_ok(s.lam_us, n1))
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
  return all(s.x) && all(s.u) && all(s.pi) && all(s.lam_lbx) && all(s.lam_ubx) &&
         all(s.lam_lbu) && all(s.lam_ubu) && all(s.lam_lg) && all(s.lam_ug) && all(s.sl) &&
         all(s.su) && all(s.lam_ls) && all(s.lam_us);
}

// ---- the algorithm ------------------------------------------------------------------------------

struct Residuals {
  double stat = 0, eq = 0, ineq = 0, comp = 0, mu = 0, ynorm = 0;
};

class Ipm {
 public:
  Ipm(std::vector<Stage>& st, const OcpQp& qp, const QpSettings& s) : st_(st), qp_(qp), s_(s) {}

  // Bounds, masks and soft maps from the data; returns the number of present inequalities and
  // whether a hard row has lb > ub.
  int setup(bool& trivially_infeasible) {
    int m = 0;
    trivially_infeasible = false;
    const int N = qp_.dims.N;
    for (int k = 0; k <= N; ++k) {
      Stage& g = st_[k];
      g.lb.head(g.nbu) = qp_.lbu[k];
      g.lb.segment(g.nbu, g.nbx) = qp_.lbx[k];
      g.lb.tail(g.ng) = qp_.lg[k];
      g.ub.head(g.nbu) = qp_.ubu[k];
      g.ub.segment(g.nbu, g.nbx) = qp_.ubx[k];
      g.ub.tail(g.ng) = qp_.ug[k];
      g.soft.setConstant(-1);
      for (int j = 0; j < g.ns; ++j) {
        const int row = g.nb + qp_.idxs[k](j);
        if (g.soft(row) >= 0) return -1;  // a row listed twice
        g.soft(row) = j;
        g.srow(j) = row;
      }
      for (int i = 0; i < g.nc; ++i) {
        const bool has_l = std::isfinite(g.lb(i)), has_u = std::isfinite(g.ub(i));
        g.mask(g.lo(i)) = has_l ? 1.0 : 0.0;
        g.mask(g.up(i)) = has_u ? 1.0 : 0.0;
        if (has_l && has_u && g.soft(i) < 0 && g.lb(i) > g.ub(i)) trivially_infeasible = true;
        if (!has_l) g.lb(i) = 0.0;
        if (!has_u) g.ub(i) = 0.0;
      }
      for (int j = 0; j < g.ns; ++j) {
        g.mask(g.ls(j)) = g.mask(g.lo(g.srow(j)));
        g.mask(g.us(j)) = g.mask(g.up(g.srow(j)));
      }
      m += static_cast<int>(g.mask.sum());
      if (k < N) {
        g.BAt.topRows(g.nu) = qp_.B[k].transpose();
        g.BAt.bottomRows(g.nx) = qp_.A[k].transpose();
      }
    }
    return m;
  }

  // Initial iterate: primal from zero (cold) or from sol (warm); slacks from the constraint values.
  void initialize(const OcpQpSolution* warm) {
    const int N = qp_.dims.N;
    const double tmin = warm ? s_.warm_floor : std::sqrt(std::max(s_.mu0, 1e-16));
    for (int k = 0; k <= N; ++k) {
      Stage& g = st_[k];
      if (warm) {
        g.x = warm->x[k];
        g.u = warm->u[k];
        g.sl = warm->sl[k].cwiseMax(0.0);
        g.su = warm->su[k].cwiseMax(0.0);
        if (k < N) g.pi = warm->pi[k];
        g.lam.segment(g.lo(0), g.nbu) = warm->lam_lbu[k];
        g.lam.segment(g.lo(g.nbu), g.nbx) = warm->lam_lbx[k];
        g.lam.segment(g.lo(g.nb), g.ng) = warm->lam_lg[k];
        g.lam.segment(g.up(0), g.nbu) = warm->lam_ubu[k];
        g.lam.segment(g.up(g.nbu), g.nbx) = warm->lam_ubx[k];
        g.lam.segment(g.up(g.nb), g.ng) = warm->lam_ug[k];
        g.lam.segment(g.ls(0), g.ns) = warm->lam_ls[k];
        g.lam.segment(g.us(0), g.ns) = warm->lam_us[k];
      } else {
        g.x.setZero();
        g.u.setZero();
        g.sl.setZero();
        g.su.setZero();
        g.pi.setZero();
      }
      for (int j = 0; j < g.ns; ++j) {
        if (g.mask(g.ls(j)) == 0.0) g.sl(j) = 0.0;
        if (g.mask(g.us(j)) == 0.0) g.su(j) = 0.0;
      }
      g.rows(qp_, k, g.x, g.u, g.v);
      for (int i = 0; i < g.nc; ++i) {
        const int j = g.soft(i);
        g.t(g.lo(i)) = g.v(i) - g.lb(i) + (j >= 0 ? g.sl(j) : 0.0);
        g.t(g.up(i)) = g.ub(i) - g.v(i) + (j >= 0 ? g.su(j) : 0.0);
      }
      g.t.segment(g.ls(0), g.ns) = g.sl;
      g.t.segment(g.us(0), g.ns) = g.su;
      for (int i = 0; i < g.nt; ++i) {
        if (g.mask(i) == 0.0) {
          g.t(i) = 1.0;
          g.lam(i) = 0.0;
        } else if (warm) {
          g.t(i) = std::max(g.t(i), tmin);
          g.lam(i) = std::max(g.lam(i), tmin);
        } else {
          g.t(i) = std::max(g.t(i), tmin);
          g.lam(i) = s_.mu0 / g.t(i);
        }
      }
      if (!warm) {
        // Start the slack-sign multipliers at the exact penalty, which zeroes the slacks'
        // stationarity residual (the penalties are often orders of magnitude above mu0).
        for (int j = 0; j < g.ns; ++j) {
          const int row = g.srow(j);
          if (g.mask(g.ls(j)) != 0.0)
            g.lam(g.ls(j)) = std::max(qp_.zl[k](j) - g.lam(g.lo(row)), g.lam(g.ls(j)));
          if (g.mask(g.us(j)) != 0.0)
            g.lam(g.us(j)) = std::max(qp_.zu[k](j) - g.lam(g.up(row)), g.lam(g.us(j)));
        }
      }
    }
  }

  Residuals residuals() {
    Residuals res;
    const int N = qp_.dims.N;
    double comp_sum = 0.0;
    for (int k = 0; k <= N; ++k) {
      Stage& g = st_[k];
      g.rows(qp_, k, g.x, g.u, g.v);
      for (int i = 0; i < g.nc; ++i) {
        const int j = g.soft(i);
        g.r_ineq(g.lo(i)) = g.v(i) - g.lb(i) + (j >= 0 ? g.sl(j) : 0.0) - g.t(g.lo(i));
        g.r_ineq(g.up(i)) = g.ub(i) - g.v(i) + (j >= 0 ? g.su(j) : 0.0) - g.t(g.up(i));
      }
      g.r_ineq.segment(g.ls(0), g.ns) = g.sl - g.t.segment(g.ls(0), g.ns);
      g.r_ineq.segment(g.us(0), g.ns) = g.su - g.t.segment(g.us(0), g.ns);
      g.r_ineq.array() *= g.mask.array();
      // Stationarity.
      g.rs_u.noalias() = qp_.R[k].selfadjointView<Lower>() * g.u;
      g.rs_u += qp_.r[k];
      g.rs_u.noalias() += qp_.S[k] * g.x;
      g.rs_x.noalias() = qp_.Q[k].selfadjointView<Lower>() * g.x;
      g.rs_x += qp_.q[k];
      g.rs_x.noalias() += qp_.S[k].transpose() * g.u;
      if (k < N) {
        g.rs_u.noalias() += qp_.B[k].transpose() * g.pi;
        g.rs_x.noalias() += qp_.A[k].transpose() * g.pi;
      }
      if (k > 0) g.rs_x -= st_[k - 1].pi;
      constraint_forces(k, g.rs_u, g.rs_x);
      for (int j = 0; j < g.ns; ++j) {
        const int row = g.srow(j);
        g.rs_sl(j) = g.mask(g.ls(j)) * (qp_.Zl[k](j) * g.sl(j) + qp_.zl[k](j) -
                                        g.lam(g.lo(row)) - g.lam(g.ls(j)));
        g.rs_su(j) = g.mask(g.us(j)) * (qp_.Zu[k](j) * g.su(j) + qp_.zu[k](j) -
                                        g.lam(g.up(row)) - g.lam(g.us(j)));
      }
      if (k < N) {
        g.r_eq.noalias() = qp_.A[k] * g.x;
        g.r_eq.noalias() += qp_.B[k] * g.u;
        g.r_eq += qp_.b[k];
        g.r_eq -= st_[k + 1].x;
        res.eq = std::max(res.eq, inf_norm(g.r_eq));
        res.ynorm = std::max(res.ynorm, inf_norm(g.pi));
      }
      res.stat = std::max({res.stat, inf_norm(g.rs_u), inf_norm(g.rs_x), inf_norm(g.rs_sl),
                           inf_norm(g.rs_su)});
      res.ineq = std::max(res.ineq, inf_norm(g.r_ineq));
      for (int i = 0; i < g.nt; ++i) {
        const double c = g.lam(i) * g.t(i);  // 0 on absent sides
        comp_sum += c;
        res.comp = std::max(res.comp, c);
      }
      res.ynorm = std::max(res.ynorm, inf_norm(g.lam));
    }
    res.mu = m_ > 0 ? comp_sum / m_ : 0.0;
    return res;
  }

  // Farkas certificate of the constraint set in the current duals (see the header).
  bool infeasible(double ynorm) {
    if (!(ynorm >= s_.infeas_dual)) return false;
    const int N = qp_.dims.N;
    double force = 0.0, gap = 0.0;
    for (int k = 0; k <= N; ++k) {
      Stage& g = st_[k];
      auto hu = g.h.head(g.nu);
      auto hx = g.h.tail(g.nx);
      hu.setZero();
      hx.setZero();
      if (k < N) {
        hu.noalias() += qp_.B[k].transpose() * g.pi;
        hx.noalias() += qp_.A[k].transpose() * g.pi;
        gap -= qp_.b[k].dot(g.pi);
      }
      if (k > 0) hx -= st_[k - 1].pi;
      constraint_forces(k, hu, hx);
      force = std::max(force, inf_norm(g.h));
      for (int j = 0; j < g.ns; ++j) {
        const int row = g.srow(j);
        force = std::max(force, std::abs(g.lam(g.lo(row)) + g.lam(g.ls(j))));
        force = std::max(force, std::abs(g.lam(g.up(row)) + g.lam(g.us(j))));
      }
      gap += g.ub.dot(g.lam.segment(g.up(0), g.nc)) - g.lb.dot(g.lam.segment(g.lo(0), g.nc));
    }
    return force <= s_.infeas_tol * ynorm && gap <= -s_.infeas_tol * ynorm;
  }

  // Builds and factorises M_k for k = N..0. False if a Cholesky factorisation fails.
  bool factorize() {
    const int N = qp_.dims.N;
    for (int k = N; k >= 0; --k) {
      Stage& g = st_[k];
      g.W = g.lam.cwiseQuotient(g.t);  // 0 on absent sides (lam = 0, t = 1)
      for (int i = 0; i < g.nc; ++i) g.wrow(i) = g.W(g.lo(i)) + g.W(g.up(i));
      for (int j = 0; j < g.ns; ++j) {
        const int row = g.srow(j);
        double w = 0.0;
        if (g.mask(g.ls(j)) != 0.0) {
          const double wl = g.W(g.lo(row)), ws = g.W(g.ls(j)), Z = qp_.Zl[k](j);
          g.Dl(j) = Z + wl + ws;
          w += wl * (Z + ws) / g.Dl(j);
        }
        if (g.mask(g.us(j)) != 0.0) {
          const double wu = g.W(g.up(row)), ws = g.W(g.us(j)), Z = qp_.Zu[k](j);
          g.Du(j) = Z + wu + ws;
          w += wu * (Z + ws) / g.Du(j);
        }
        g.wrow(row) = w;
      }
      double dmax = 0.0;
      if (!factor_stage(k, s_.reg, dmax)) {
        // Rounding can make a nearly singular M indefinite: retry once with a larger shift.
        if (!factor_stage(k, std::max(s_.reg, 1e-8 * (1.0 + dmax)), dmax)) return false;
      }
    }
    return true;
  }

  // Newton step for the complementarity right-hand side in g.rcomp; fills dx, du, dpi, dlam, dt.
  void newton() {
    const int N = qp_.dims.N;
    for (int k = 0; k <= N; ++k) rhs_stage(k);
    // Backward: p_k = h_x - Lxu Luu^-1 h_u with h including the propagated [B'; A'] (P b + p).
    for (int k = N; k >= 0; --k) {
      Stage& g = st_[k];
      if (k < N) {
        const Stage& n = st_[k + 1];
        const auto Lp = n.L.bottomRightCorner(n.nx, n.nx);
        g.tmp.noalias() = Lp.transpose().triangularView<Upper>() * g.r_eq;
        g.tmp2.noalias() = Lp.triangularView<Lower>() * g.tmp;
        g.tmp2 += n.p;
        g.h.noalias() += g.BAt * g.tmp2;
      }
      g.lu = g.h.head(g.nu);
      g.L.topLeftCorner(g.nu, g.nu).triangularView<Lower>().solveInPlace(g.lu);
      g.p = g.h.tail(g.nx);
      g.p.noalias() -= g.L.bottomLeftCorner(g.nx, g.nu) * g.lu;
    }
    // x0 (when it is a variable): P0 dx0 = -p0.
    {
      Stage& g = st_[0];
      auto Lxx = g.L.bottomRightCorner(g.nx, g.nx);
      g.dx = -g.p;
      Lxx.triangularView<Lower>().solveInPlace(g.dx);
      Lxx.transpose().triangularView<Upper>().solveInPlace(g.dx);
    }
    // Forward.
    for (int k = 0; k <= N; ++k) {
      Stage& g = st_[k];
      g.tu = g.lu;
      g.tu.noalias() += g.L.bottomLeftCorner(g.nx, g.nu).transpose() * g.dx;
      g.L.topLeftCorner(g.nu, g.nu).transpose().triangularView<Upper>().solveInPlace(g.tu);
      g.du = -g.tu;
      if (k < N) {
        Stage& n = st_[k + 1];
        n.dx = g.r_eq;
        n.dx.noalias() += qp_.A[k] * g.dx;
        n.dx.noalias() += qp_.B[k] * g.du;
        const auto Lp = n.L.bottomRightCorner(n.nx, n.nx);
        g.tmp.noalias() = Lp.transpose().triangularView<Upper>() * n.dx;
        g.dpi.noalias() = Lp.triangularView<Lower>() * g.tmp;
        g.dpi += n.p;
      }
      recover_stage(k);
    }
  }

  // Largest alpha in (0, 1] keeping t + alpha dt >= 0 and lam + alpha dlam >= 0.
  double max_step() const {
    double a = 1.0;
    for (const Stage& g : st_) {
      for (int i = 0; i < g.nt; ++i) {
        if (g.dt(i) < 0.0) a = std::min(a, -g.t(i) / g.dt(i));
        if (g.dlam(i) < 0.0) a = std::min(a, -g.lam(i) / g.dlam(i));
      }
    }
    return a;
  }

  double mu_after(double a) const {
    double s = 0.0;
    for (const Stage& g : st_)
      s += ((g.lam + a * g.dlam).array() * (g.t + a * g.dt).array()).sum();
    return m_ > 0 ? s / m_ : 0.0;
  }

  void set_rcomp_affine() {
    for (Stage& g : st_) g.rcomp = g.lam.cwiseProduct(g.t);
  }
  void set_rcomp_corrector(double sigma_mu) {
    for (Stage& g : st_)
      g.rcomp = (g.lam.array() * g.t.array() + g.dlam.array() * g.dt.array() -
                 sigma_mu * g.mask.array())
                    .matrix();
  }

  bool step_finite() const {
    for (const Stage& g : st_)
      if (!(g.dx.allFinite() && g.du.allFinite() && g.dsl.allFinite() && g.dsu.allFinite() &&
            g.dpi.allFinite() && g.dlam.allFinite() && g.dt.allFinite()))
        return false;
    return true;
  }

  void update(double a) {
    for (Stage& g : st_) {
      g.x += a * g.dx;
      g.u += a * g.du;
      g.sl += a * g.dsl;
      g.su += a * g.dsu;
      g.pi += a * g.dpi;
      g.lam += a * g.dlam;
      g.t += a * g.dt;
      // Guard the strict interior against rounding (a step to the boundary is never taken).
      for (int i = 0; i < g.nt; ++i) {
        if (g.mask(i) == 0.0) continue;
        g.lam(i) = std::max(g.lam(i), 1e-300);
        g.t(i) = std::max(g.t(i), 1e-300);
      }
    }
  }

  // Uses the residual buffers as scratch (call after the last residuals() only).
  double objective() {
    double f = 0.0;
    for (int k = 0; k <= qp_.dims.N; ++k) {
      Stage& g = st_[k];
      g.rs_x.noalias() = qp_.Q[k].selfadjointView<Lower>() * g.x;
      g.rs_u.noalias() = qp_.R[k].selfadjointView<Lower>() * g.u;
      g.rs_u *= 0.5;
      g.rs_u.noalias() += qp_.S[k] * g.x;
      f += 0.5 * g.x.dot(g.rs_x) + g.u.dot(g.rs_u) + qp_.q[k].dot(g.x) + qp_.r[k].dot(g.u);
      for (int j = 0; j < g.ns; ++j)
        f += 0.5 * qp_.Zl[k](j) * g.sl(j) * g.sl(j) + qp_.zl[k](j) * g.sl(j) +
             0.5 * qp_.Zu[k](j) * g.su(j) * g.su(j) + qp_.zu[k](j) * g.su(j);
    }
    return f;
  }

  void write(OcpQpSolution& sol) const {
    for (int k = 0; k <= qp_.dims.N; ++k) {
      const Stage& g = st_[k];
      sol.x[k] = g.x;
      sol.u[k] = g.u;
      if (k < qp_.dims.N) sol.pi[k] = g.pi;
      sol.lam_lbu[k] = g.lam.segment(g.lo(0), g.nbu);
      sol.lam_lbx[k] = g.lam.segment(g.lo(g.nbu), g.nbx);
      sol.lam_lg[k] = g.lam.segment(g.lo(g.nb), g.ng);
      sol.lam_ubu[k] = g.lam.segment(g.up(0), g.nbu);
      sol.lam_ubx[k] = g.lam.segment(g.up(g.nbu), g.nbx);
      sol.lam_ug[k] = g.lam.segment(g.up(g.nb), g.ng);
      sol.sl[k] = g.sl;
      sol.su[k] = g.su;
      sol.lam_ls[k] = g.lam.segment(g.ls(0), g.ns);
      sol.lam_us[k] = g.lam.segment(g.us(0), g.ns);
    }
  }

  void set_m(int m) { m_ = m; }

 private:
  static double inf_norm(const VectorXd& v) { return v.size() ? v.cwiseAbs().maxCoeff() : 0.0; }

  // fu -= Jbu'(lam_l - lam_u) + D'(..), fx -= Jbx'(..) + C'(..): the multipliers' forces.
  template <class VU, class VX>
  void constraint_forces(int k, VU&& fu, VX&& fx) {
    Stage& g = st_[k];
    g.dl = g.lam.segment(g.lo(0), g.nc) - g.lam.segment(g.up(0), g.nc);
    const VectorXi& ibu = qp_.idxbu[k];
    const VectorXi& ibx = qp_.idxbx[k];
    for (int i = 0; i < g.nbu; ++i) fu(ibu(i)) -= g.dl(i);
    for (int i = 0; i < g.nbx; ++i) fx(ibx(i)) -= g.dl(g.nbu + i);
    if (g.ng > 0) {
      fu.noalias() -= qp_.D[k].transpose() * g.dl.tail(g.ng);
      fx.noalias() -= qp_.C[k].transpose() * g.dl.tail(g.ng);
    }
  }

  // M_k = [R S'; S Q] + reg I + diag/rank-ng constraint weights + [B'; A'] P_{k+1} [B A], in g.L.
  bool factor_stage(int k, double reg, double& dmax) {
    Stage& g = st_[k];
    const int nu = g.nu, nx = g.nx;
    g.L.topLeftCorner(nu, nu) = qp_.R[k];
    g.L.bottomLeftCorner(nx, nu) = qp_.S[k].transpose();
    g.L.bottomRightCorner(nx, nx) = qp_.Q[k];
    g.L.diagonal().array() += reg;
    const VectorXi& ibu = qp_.idxbu[k];
    const VectorXi& ibx = qp_.idxbx[k];
    for (int i = 0; i < g.nbu; ++i) g.L(ibu(i), ibu(i)) += g.wrow(i);
    for (int i = 0; i < g.nbx; ++i) g.L(nu + ibx(i), nu + ibx(i)) += g.wrow(g.nbu + i);
    if (k < qp_.dims.N) {
      const Stage& n = st_[k + 1];
      g.U.leftCols(g.nx1).noalias() =
          g.BAt * n.L.bottomRightCorner(n.nx, n.nx).triangularView<Lower>();
    }
    for (int j = 0; j < g.ng; ++j) {
      const double s = std::sqrt(g.wrow(g.nb + j));
      g.U.col(g.nx1 + j).head(nu) = s * qp_.D[k].row(j).transpose();
      g.U.col(g.nx1 + j).tail(nx) = s * qp_.C[k].row(j).transpose();
    }
    if (g.nz == 0) return true;
    if (g.U.cols() > 0) g.L.selfadjointView<Lower>().rankUpdate(g.U);
    dmax = g.L.diagonal().cwiseAbs().maxCoeff();
    Eigen::LLT<Eigen::Ref<MatrixXd>, Lower> llt(g.L);
    return llt.info() == Eigen::Success;
  }

  void rhs_stage(int k) {
    Stage& g = st_[k];
    g.rho = (g.rcomp + g.lam.cwiseProduct(g.r_ineq)).cwiseQuotient(g.t);
    g.rho.array() *= g.mask.array();
    for (int i = 0; i < g.nc; ++i) g.grow(i) = g.rho(g.lo(i)) - g.rho(g.up(i));
    for (int j = 0; j < g.ns; ++j) {
      const int row = g.srow(j);
      double gr = 0.0;
      if (g.mask(g.ls(j)) != 0.0) {
        g.gsl(j) = g.rs_sl(j) + g.rho(g.lo(row)) + g.rho(g.ls(j));
        gr += g.rho(g.lo(row)) - g.W(g.lo(row)) * g.gsl(j) / g.Dl(j);
      }
      if (g.mask(g.us(j)) != 0.0) {
        g.gsu(j) = g.rs_su(j) + g.rho(g.up(row)) + g.rho(g.us(j));
        gr -= g.rho(g.up(row)) - g.W(g.up(row)) * g.gsu(j) / g.Du(j);
      }
      g.grow(row) = gr;
    }
    auto hu = g.h.head(g.nu);
    auto hx = g.h.tail(g.nx);
    hu = g.rs_u;
    hx = g.rs_x;
    const VectorXi& ibu = qp_.idxbu[k];
    const VectorXi& ibx = qp_.idxbx[k];
    for (int i = 0; i < g.nbu; ++i) hu(ibu(i)) += g.grow(i);
    for (int i = 0; i < g.nbx; ++i) hx(ibx(i)) += g.grow(g.nbu + i);
    if (g.ng > 0) {
      hu.noalias() += qp_.D[k].transpose() * g.grow.tail(g.ng);
      hx.noalias() += qp_.C[k].transpose() * g.grow.tail(g.ng);
    }
  }

  void recover_stage(int k) {
    Stage& g = st_[k];
    g.rows(qp_, k, g.dx, g.du, g.dv);
    for (int j = 0; j < g.ns; ++j) {
      const int row = g.srow(j);
      g.dsl(j) = g.mask(g.ls(j)) != 0.0
                     ? -(g.gsl(j) + g.W(g.lo(row)) * g.dv(row)) / g.Dl(j)
                     : 0.0;
      g.dsu(j) = g.mask(g.us(j)) != 0.0
                     ? -(g.gsu(j) - g.W(g.up(row)) * g.dv(row)) / g.Du(j)
                     : 0.0;
    }
    for (int i = 0; i < g.nc; ++i) {
      const int j = g.soft(i);
      g.dt(g.lo(i)) = g.dv(i) + (j >= 0 ? g.dsl(j) : 0.0) + g.r_ineq(g.lo(i));
      g.dt(g.up(i)) = -g.dv(i) + (j >= 0 ? g.dsu(j) : 0.0) + g.r_ineq(g.up(i));
    }
    g.dt.segment(g.ls(0), g.ns) = g.dsl + g.r_ineq.segment(g.ls(0), g.ns);
    g.dt.segment(g.us(0), g.ns) = g.dsu + g.r_ineq.segment(g.us(0), g.ns);
    g.dt.array() *= g.mask.array();
    g.dlam = -(g.rcomp + g.lam.cwiseProduct(g.dt)).cwiseQuotient(g.t);
    g.dlam.array() *= g.mask.array();
  }

  std::vector<Stage>& st_;
  const OcpQp& qp_;
  const QpSettings& s_;
  int m_ = 0;
};

}  // namespace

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

  Ipm ipm(ws_->st, qp, settings_);
  bool trivially_infeasible = false;
  const int m = ipm.setup(trivially_infeasible);
  if (m < 0) return finish(QpStatus::InvalidInput);
  ipm.set_m(m);
  const bool warm = settings_.warm_start && solution_finite(sol);
  ipm.initialize(warm ? &sol : nullptr);
  if (trivially_infeasible) {
    ipm.write(sol);
    sol.objective = ipm.objective();
    return finish(QpStatus::Infeasible);
  }

  QpStatus status = QpStatus::MaxIterations;
  int it = 0;
  Residuals res;
  for (;; ++it) {
    res = ipm.residuals();
    if (res.stat <= settings_.tol_stat && res.eq <= settings_.tol_eq &&
        res.ineq <= settings_.tol_ineq && res.comp <= settings_.tol_comp) {
      status = QpStatus::Solved;
      break;
    }
#ifdef PCNMPC_QP_DEBUG
    std::fprintf(stderr, "it %2d stat %.2e eq %.2e ineq %.2e comp %.2e mu %.2e y %.2e alpha %.3e\n", it,
                 res.stat, res.eq, res.ineq, res.comp, res.mu, res.ynorm, stats_.alpha);
#endif
    if (it >= settings_.max_iter) break;
    if (ipm.infeasible(res.ynorm)) {
      status = QpStatus::Infeasible;
      break;
    }
    if (!ipm.factorize()) {
      status = QpStatus::NumericalError;
      break;
    }
    double alpha = 1.0;
    if (m > 0) {
      ipm.set_rcomp_affine();
      ipm.newton();
      const double a_aff = ipm.max_step();
      const double mu_aff = ipm.mu_after(a_aff);
      const double sigma = std::clamp(std::pow(mu_aff / std::max(res.mu, 1e-300), 3), 0.0, 1.0);
      // The centring target never goes far below the tolerance: complementarity products much
      // smaller than tol_comp only make W = lam / t badly scaled.
      ipm.set_rcomp_corrector(std::max(sigma * res.mu, 0.1 * settings_.tol_comp));
      ipm.newton();
      const double tau = std::max(settings_.tau, 1.0 - res.mu);
      alpha = std::min(1.0, tau * ipm.max_step());
    } else {
      ipm.set_rcomp_affine();  // all zero
      ipm.newton();
    }
    if (!ipm.step_finite()) {
      status = QpStatus::NumericalError;
      break;
    }
    ipm.update(alpha);
    stats_.alpha = alpha;
    if (alpha < 1e-12) {
      res = ipm.residuals();
      status = ipm.infeasible(res.ynorm) ? QpStatus::Infeasible : QpStatus::NumericalError;
      ++it;
      break;
    }
  }
  stats_.iterations = it;
  stats_.res_stat = res.stat;
  stats_.res_eq = res.eq;
  stats_.res_ineq = res.ineq;
  stats_.res_comp = res.comp;
  stats_.mu = res.mu;
  ipm.write(sol);
  sol.objective = ipm.objective();
  return finish(status);
}

}  // namespace pcnmpc
