#include "pcnmpc/rti.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "pcnmpc/so3.hpp"
#include "rk4_fixed.hpp"

namespace pcnmpc {

namespace {

using Clock = std::chrono::steady_clock;
using I = StateIndex;
constexpr double kInf = std::numeric_limits<double>::infinity();

double elapsed_us(Clock::time_point t0) {
  return std::chrono::duration<double, std::micro>(Clock::now() - t0).count();
}

// Left-multiplication matrix: a (x) b = L(a) b for quaternions [w x y z].
Eigen::Matrix4d quat_left(const Eigen::Vector4d& a) {
  Eigen::Matrix4d L;
  L << a[0], -a[1], -a[2], -a[3],  //
      a[1], a[0], -a[3], a[2],     //
      a[2], a[3], a[0], -a[1],     //
      a[3], -a[2], a[1], a[0];
  return L;
}

Eigen::Vector4d normalized_quat(const Eigen::Ref<const VectorXd>& x) {
  const Eigen::Vector4d q = x.segment<4>(I::q);
  const double n = q.norm();
  return n > 0.0 ? Eigen::Vector4d(q / n) : Eigen::Vector4d(1.0, 0.0, 0.0, 0.0);
}

// The shooting defect b = x_next (-) x_next_bar (the integrated quaternion renormalised) and M_q,
// the quaternion rows of d (y (-) x_next_bar) / d y at y = x_next: a change of the (non-unit)
// quaternion mapped to a local rotation, 2 vec(conj(qn) (x) dq) / |y|, then Jr^-1.
Eigen::Matrix<double, 3, 4> tangent_defect(const Eigen::Ref<const VectorXd>& xnext,
                                           const Eigen::Ref<const VectorXd>& x_next_bar,
                                           Eigen::Ref<VectorXd> b) {
  const Index n = xnext.size();
  const Eigen::Vector4d y = xnext.segment<4>(I::q);
  const double ny = y.norm();
  const Eigen::Vector4d qn = y / ny;
  const Eigen::Quaterniond qbar = so3::quat(x_next_bar.segment<4>(I::q));
  const Vector3d theta_d = so3::log(qbar.conjugate() * so3::quat(qn));
  b.segment<3>(0) = xnext.segment<3>(I::p) - x_next_bar.segment<3>(I::p);
  b.segment<3>(3) = theta_d;
  b.tail(n - 7) = xnext.tail(n - 7) - x_next_bar.tail(n - 7);
  Eigen::Vector4d qn_conj(qn[0], -qn[1], -qn[2], -qn[3]);
  return so3::right_jacobian_inverse(theta_d) * (2.0 / ny) * quat_left(qn_conj).bottomRows<3>();
}

// The QP's dynamics (A, B) straight from the compact tangent sensitivities of the fixed-size RK4
// (detail::Rk4Fixed::tangent): the p, v, w and gamma rows are those of J_next_dx, the theta rows
// M_q times its q rows; the constant blocks (dp, dv and dgamma columns) written in closed form.
template <int NP>
void linearize_fixed(const Platform& model, double dt, const Eigen::Ref<const VectorXd>& x,
                     const Eigen::Ref<const VectorXd>& u,
                     const Eigen::Ref<const VectorXd>& x_next_bar, Eigen::Ref<VectorXd> b,
                     Eigen::Ref<MatrixXd> A, Eigen::Ref<MatrixXd> B) {
  using Rk = detail::Rk4Fixed<NP>;
  constexpr int C = Rk::C;
  const Rk rk(model.params(), model.inertia_inverse(), model.Gf(), model.Gt());
  typename Rk::VecX xn;
  typename Rk::Sens S;
  rk.tangent(x, u, dt, xn, S);
  const Eigen::Matrix<double, 3, 4> Mq = tangent_defect(xn, x_next_bar, b);
  // [A_sel B]' on the propagated columns (rows of T: dtheta, dw, dgamma, u) and the rows p,
  // theta, v, w (columns of T).
  Eigen::Matrix<double, C, 12> T;
  T.template leftCols<3>() = S.template leftCols<3>();
  T.template middleCols<3>(3).noalias() =
      S.template middleCols<4>(I::q).lazyProduct(Mq.transpose());
  T.template rightCols<6>() = S.template rightCols<6>();
  A.template leftCols<3>().setZero();
  A.template topLeftCorner<3, 3>().setIdentity();
  A.template block<12, 3>(0, 3) = T.template topRows<3>().transpose();
  A.template block<NP, 3>(12, 3).setZero();
  A.template middleCols<3>(6).setZero();
  // p' = v: dt, as the RK4 weights' sum dt/6 (1 + 2 + 2 + 1) rounds.
  A.template block<3, 3>(0, 6).diagonal().setConstant(dt / 6.0 * 6.0);
  A.template block<3, 3>(6, 6).setIdentity();
  A.template block<12, 3 + NP>(0, 9) = T.template middleRows<3 + NP>(3).transpose();
  A.template block<NP, 3 + NP>(12, 9).setZero();
  A.template block<NP, NP>(12, 12).setIdentity();
  B.template topRows<12>() = T.template bottomRows<NP>().transpose();
  B.template bottomRows<NP>() = dt * Eigen::Matrix<double, NP, NP>::Identity();
}

bool finite_nonneg(double v) { return std::isfinite(v) && v >= 0.0; }
bool finite_nonneg(const Vector3d& v) { return v.allFinite() && (v.array() >= 0.0).all(); }

}  // namespace

const char* to_string(RtiStatus s) {
  switch (s) {
    case RtiStatus::Success:
      return "success";
    case RtiStatus::QpFailure:
      return "qp_failure";
    case RtiStatus::NonFinite:
      return "non_finite";
    case RtiStatus::InvalidInput:
      return "invalid_input";
  }
  return "unknown";
}

RtiController::RtiController(const Platform& model, const RtiSettings& settings)
    : model_(model),
      data_(model_),
      settings_(settings),
      cam_(model.params().camera),
      markers_(settings.max_markers),
      N_(settings.N),
      T_(settings.T) {
  if (N_ < 1) throw std::invalid_argument("RtiController: N must be >= 1");
  if (!(T_ > 0.0) || !std::isfinite(T_))
    throw std::invalid_argument("RtiController: T must be > 0");
  dt_ = T_ / N_;
  np_ = model_.num_propellers();
  nx_ = model_.nx();
  ndx_ = nx_ - 1;
  nu_ = np_;
  hover_ = model_.hover_thrusts();
  if (hover_.size() != np_)
    throw std::invalid_argument(
        "RtiController: the platform cannot hover within its thrust bounds");

  if (settings_.count_rows < 1 || settings_.count_rows > 64)
    throw std::invalid_argument("RtiController: count_rows must be in 1..64");
  rows_ = settings_.count_rows;
  margin0_.setZero(markers_.capacity());
  auto make_dims = [&](bool perception) {
    OcpQpDims d;
    d.N = N_;
    d.nx.assign(N_ + 1, static_cast<int>(ndx_));
    d.nx[0] = 0;  // x0 eliminated
    d.nu.assign(N_ + 1, static_cast<int>(nu_));
    d.nu[N_] = 0;
    d.nbx.assign(N_ + 1, static_cast<int>(np_));
    d.nbx[0] = 0;
    d.nbu.assign(N_ + 1, static_cast<int>(nu_));
    d.nbu[N_] = 0;
    d.ng.assign(N_ + 1, perception ? rows_ : 0);
    d.ng[0] = 0;
    d.ns = d.ng;
    return d;
  };
  dims_on_ = make_dims(true);
  dims_off_ = make_dims(false);
  qp_on_ = std::make_unique<OcpQp>(dims_on_);
  qp_off_ = std::make_unique<OcpQp>(dims_off_);
  qsol_on_ = std::make_unique<OcpQpSolution>(dims_on_);
  qsol_off_ = std::make_unique<OcpQpSolution>(dims_off_);
  solver_on_ = std::make_unique<OcpQpSolver>(dims_on_, settings_.qp);
  solver_off_ = std::make_unique<OcpQpSolver>(dims_off_, settings_.qp);

  // Constant structure of both QPs: box indices, zero cross terms, soft-row indices.
  for (OcpQp* qp : {qp_on_.get(), qp_off_.get()}) {
    const OcpQpDims& d = qp->dims;
    for (int k = 0; k <= N_; ++k) {
      const int nxk = d.nx[k], nuk = d.nu[k], ngk = d.ng[k];
      qp->Q[k].setZero(nxk, nxk);
      qp->q[k].setZero(nxk);
      qp->S[k].setZero(nuk, nxk);
      qp->R[k].setZero(nuk, nuk);
      qp->r[k].setZero(nuk);
      qp->idxbx[k].resize(d.nbx[k]);
      for (int i = 0; i < d.nbx[k]; ++i) qp->idxbx[k][i] = static_cast<int>(12 + i);
      qp->lbx[k].setZero(d.nbx[k]);
      qp->ubx[k].setZero(d.nbx[k]);
      qp->idxbu[k].resize(d.nbu[k]);
      for (int i = 0; i < d.nbu[k]; ++i) qp->idxbu[k][i] = i;
      qp->lbu[k].setZero(d.nbu[k]);
      qp->ubu[k].setZero(d.nbu[k]);
      qp->C[k].setZero(ngk, nxk);
      qp->D[k].setZero(ngk, nuk);
      qp->lg[k].setZero(ngk);
      qp->ug[k].setZero(ngk);
      qp->idxs[k].resize(d.ns[k]);
      for (int i = 0; i < d.ns[k]; ++i) qp->idxs[k][i] = i;
      qp->Zl[k].setZero(d.ns[k]);
      qp->Zu[k].setZero(d.ns[k]);
      qp->zl[k].setZero(d.ns[k]);
      qp->zu[k].setZero(d.ns[k]);
      if (k < N_) {
        qp->A[k].setZero(d.nx[k + 1], nxk);
        qp->B[k].setZero(d.nx[k + 1], nuk);
        qp->b[k].setZero(d.nx[k + 1]);
      }
    }
  }

  ref_.position.setZero(3, N_ + 1);
  ref_.velocity.setZero(3, N_ + 1);
  ref_.angular_velocity.setZero(3, N_ + 1);
  ref_.orientation.setZero(4, N_ + 1);
  ref_.orientation.row(0).setOnes();
  ref_.thrust = hover_.replicate(1, N_ + 1);
  ref_.input.setZero(nu_, N_);

  sol_.x.setZero(nx_, N_ + 1);
  sol_.u.setZero(nu_, N_);
  sol_.u0.setZero(nu_);
  sol_.thrust_command = hover_;
  sol_.visible.setZero(N_ + 1);

  A0_full_.setZero(ndx_, ndx_);
  b0_prep_.setZero(ndx_);
  nbar_.setZero(N_ + 1);
  Jn_.assign(N_ + 1, RowVector6d::Zero());
  xnext_.setZero(nx_);
  xtmp_.setZero(nx_);
  last_x0_.setZero(nx_);
  dx0_.setZero(ndx_);
  dtmp_.setZero(ndx_);
  utmp_.setZero(nu_);
  gamma0_.setZero(np_);
  Jt_.setZero(6, ndx_);
  rt_.setZero(6);
  defect_.setZero(N_);
  for (int t = 0; t < 2; ++t) {  // the second set only serves prepare_threads = 2
    NodeWork w(model_);
    w.xnext.setZero(nx_);
    w.Fx.setZero(nx_, nx_);
    w.Fu.setZero(nx_, nu_);
    w.FxE.setZero(nx_, ndx_);
    w.margin.setZero(markers_.capacity());
    w.Jg.assign(markers_.capacity(), RowVector6d::Zero());
    w.points.assign(markers_.capacity(), MarginPoint());
    w.order.setZero(markers_.capacity());
    work_.push_back(std::move(w));
  }
}

RtiController::~RtiController() = default;

const OcpQp& RtiController::qp() const { return use_on_ ? *qp_on_ : *qp_off_; }
const OcpQpSolution& RtiController::qp_solution() const {
  return use_on_ ? *qsol_on_ : *qsol_off_;
}

void RtiController::reset() {
  have_plan_ = false;
  plan_solved_ = false;
  prepared_ = false;
  prep_ok_ = false;
  have_last_x0_ = false;
  stats_.consecutive_failures = 0;
  sol_.thrust_command = hover_;
}

void RtiController::initialize(const Eigen::Ref<const VectorXd>& x0) {
  if (x0.size() != nx_) throw std::invalid_argument("RtiController::initialize: wrong state size");
  if (!x0.allFinite()) throw std::invalid_argument("RtiController::initialize: non-finite state");
  for (int k = 0; k <= N_; ++k) {
    sol_.x.col(k) = x0;
    sol_.x.col(k).segment<4>(I::q) = normalized_quat(x0);
  }
  sol_.u.setZero();
  have_plan_ = true;
  plan_solved_ = false;
  prepared_ = false;
}

void RtiController::retract(const Eigen::Ref<const VectorXd>& x,
                            const Eigen::Ref<const VectorXd>& dx, Eigen::Ref<VectorXd> out) const {
  const Eigen::Quaterniond q =
      (so3::quat(x.segment<4>(I::q)) * so3::exp(dx.segment<3>(3))).normalized();
  out.segment<3>(I::p) = x.segment<3>(I::p) + dx.segment<3>(0);
  out.segment<4>(I::q) = so3::wxyz(q);
  out.tail(nx_ - 7) = x.tail(nx_ - 7) + dx.tail(ndx_ - 6);
}

void RtiController::difference(const Eigen::Ref<const VectorXd>& y,
                               const Eigen::Ref<const VectorXd>& x,
                               Eigen::Ref<VectorXd> out) const {
  const Eigen::Quaterniond qx = so3::quat(normalized_quat(x));
  const Eigen::Quaterniond qy = so3::quat(normalized_quat(y));
  out.segment<3>(0) = y.segment<3>(I::p) - x.segment<3>(I::p);
  out.segment<3>(3) = so3::log(qx.conjugate() * qy);
  out.tail(ndx_ - 6) = y.tail(nx_ - 7) - x.tail(nx_ - 7);
}

void RtiController::linearize_dynamics(const Eigen::Ref<const VectorXd>& x,
                                       const Eigen::Ref<const VectorXd>& u,
                                       const Eigen::Ref<const VectorXd>& x_next_bar,
                                       Eigen::Ref<VectorXd> b, Eigen::Ref<MatrixXd> A,
                                       Eigen::Ref<MatrixXd> B) {
  linearize_node(work_[0], x, u, x_next_bar, b, A, B);
}

void RtiController::linearize_node(NodeWork& w, const Eigen::Ref<const VectorXd>& x,
                                   const Eigen::Ref<const VectorXd>& u,
                                   const Eigen::Ref<const VectorXd>& x_next_bar,
                                   Eigen::Ref<VectorXd> b, Eigen::Ref<MatrixXd> A,
                                   Eigen::Ref<MatrixXd> B) {
  if (!reference_prepare_) {
    switch (np_) {  // the vehicles we fly: fixed sizes throughout
      case 4:
        return linearize_fixed<4>(model_, dt_, x, u, x_next_bar, b, A, B);
      case 6:
        return linearize_fixed<6>(model_, dt_, x, u, x_next_bar, b, A, B);
      case 8:
        return linearize_fixed<8>(model_, dt_, x, u, x_next_bar, b, A, B);
      default:
        break;
    }
    // Other np: the tangent sensitivities on dynamic sizes (w.FxE = J_next_x E).
    model_.rk4_tangent(w.data, x, u, dt_, w.xnext, w.FxE, w.Fu);
    const Eigen::Matrix<double, 3, 4> Mq = tangent_defect(w.xnext, x_next_bar, b);
    // Coefficient-based products: Eigen's run-time choice sends 3 x 4 x ndx to its GEMM kernel.
    A.topRows<3>() = w.FxE.topRows<3>();
    A.middleRows<3>(3).noalias() = Mq.lazyProduct(w.FxE.middleRows<4>(I::q));
    A.bottomRows(ndx_ - 6) = w.FxE.bottomRows(nx_ - 7);
    B.topRows<3>() = w.Fu.topRows<3>();
    B.middleRows<3>(3).noalias() = Mq.lazyProduct(w.Fu.middleRows<4>(I::q));
    B.bottomRows(ndx_ - 6) = w.Fu.bottomRows(nx_ - 7);
    return;
  }
  // Reference: the full sensitivities times the tangent map E.
  model_.rk4(w.data, x, u, dt_, w.xnext, &w.Fx, &w.Fu);
  const Eigen::Matrix<double, 3, 4> Mq = tangent_defect(w.xnext, x_next_bar, b);
  // E: d (x (+) dx) / d dx at 0; quaternion rows 0.5 L(q) [0; I3].
  const Eigen::Vector4d qx = x.segment<4>(I::q);
  const Eigen::Matrix<double, 4, 3> Eq = 0.5 * quat_left(qx).rightCols<3>();
  w.FxE.leftCols<3>() = w.Fx.leftCols<3>();
  w.FxE.middleCols<3>(3).noalias() = w.Fx.middleCols<4>(I::q) * Eq;
  w.FxE.rightCols(ndx_ - 6) = w.Fx.rightCols(nx_ - 7);
  A.topRows<3>() = w.FxE.topRows<3>();
  A.middleRows<3>(3).noalias() = Mq * w.FxE.middleRows<4>(I::q);
  A.bottomRows(ndx_ - 6) = w.FxE.bottomRows(nx_ - 7);
  B.topRows<3>() = w.Fu.topRows<3>();
  B.middleRows<3>(3).noalias() = Mq * w.Fu.middleRows<4>(I::q);
  B.bottomRows(ndx_ - 6) = w.Fu.bottomRows(nx_ - 7);
}

bool RtiController::settings_valid(const char** why) const {
  const RtiSettings& s = settings_;
  const RtiWeights& w = s.weights;
  auto fail = [&](const char* m) {
    if (why) *why = m;
    return false;
  };
  if (s.N != N_ || s.T != T_ || s.max_markers != markers_.capacity())
    return fail("N, T and max_markers are fixed at construction");
  if (!(s.dt_command > 0.0) || !std::isfinite(s.dt_command)) return fail("dt_command must be > 0");
  if (!finite_nonneg(w.position) || !finite_nonneg(w.velocity) || !finite_nonneg(w.orientation) ||
      !finite_nonneg(w.angular_velocity) || !finite_nonneg(w.thrust) || !finite_nonneg(w.vision))
    return fail("weights must be finite and >= 0");
  if (!(w.input > 0.0) || !std::isfinite(w.input)) return fail("the input weight must be > 0");
  if (!std::isfinite(s.n_min) || std::isnan(s.n_max) || s.n_max < s.n_min)
    return fail("visible-count bounds must satisfy n_min <= n_max, n_min finite");
  if (!finite_nonneg(s.slack_l1) || !finite_nonneg(s.slack_l2))
    return fail("slack penalties must be finite and >= 0");
  if (!finite_nonneg(s.mu)) return fail("mu must be finite and >= 0");
  if (!(s.replan_defect > 0.0)) return fail("replan_defect must be > 0");
  if (s.count_rows != rows_) return fail("count_rows is fixed at construction");
  if (s.prepare_threads < 1 || s.prepare_threads > 2) return fail("prepare_threads must be 1 or 2");
  if (!(s.reach > 0.0) || !std::isfinite(s.reach)) return fail("reach must be > 0");
  if (!finite_nonneg(s.swing)) return fail("swing must be finite and >= 0");
  if (!finite_nonneg(s.view_rate_weight) || !finite_nonneg(s.terminal_accel_weight))
    return fail("view_rate_weight and terminal_accel_weight must be >= 0");
  if (!finite_nonneg(s.tilt_weight) || !(s.tilt_max > 0.0) || !(s.tilt_max < M_PI))
    return fail("tilt_max must be in (0, pi) and tilt_weight >= 0");
  if (!finite_nonneg(s.step_penalty_position) || !finite_nonneg(s.step_penalty_attitude))
    return fail("step penalties must be finite and >= 0");
  const VisibilitySettings& v = s.visibility;
  if (!(v.nu > 0.0) || !(v.nu_z > 0.0) || !(v.abs_eps > 0.0) || !(v.depth_floor > 0.0) ||
      !std::isfinite(v.nu) || !std::isfinite(v.nu_z) || !std::isfinite(v.z_min) ||
      !(v.nu_facing >= 0.0) || !std::isfinite(v.cos_facing) || !finite_nonneg(v.margin) ||
      !finite_nonneg(v.marker_radius) || !(v.margin_sharpness > 0.0) ||
      !std::isfinite(v.margin_sharpness))
    return fail("visibility settings must be finite and positive");
  return true;
}

void RtiController::shift(double dt_shift) {
  if (!(dt_shift > 0.0) || !std::isfinite(dt_shift)) return;
  MatrixXd& X = sol_.x;
  MatrixXd& U = sol_.u;
  const double s = dt_shift / dt_;
  const int j = static_cast<int>(std::min(std::floor(s), static_cast<double>(N_ + 1)));
  const double alpha = s - std::floor(s);
  // Whole intervals: move the plan forward; beyond its end hold the last input and integrate.
  if (j >= 1) {
    for (int k = 0; k <= N_; ++k) {
      if (k + j <= N_) {
        X.col(k) = X.col(k + j);
      } else {
        model_.rk4(data_, X.col(k - 1), U.col(N_ - 1), dt_, xnext_);
        X.col(k) = xnext_;
        X.col(k).segment<4>(I::q) = normalized_quat(xnext_);
      }
    }
    for (int k = 0; k < N_; ++k) U.col(k) = k + j < N_ ? U.col(k + j) : U.col(N_ - 1);
  }
  if (alpha > 0.0) {
    // Fractional part: interpolate between nodes (geodesic for the quaternion).
    model_.rk4(data_, X.col(N_), U.col(N_ - 1), alpha * dt_, xtmp_);
    for (int k = 0; k < N_; ++k) {
      const Eigen::Quaterniond qa = so3::quat(X.col(k).segment<4>(I::q));
      const Eigen::Quaterniond qb = so3::quat(X.col(k + 1).segment<4>(I::q));
      const Eigen::Quaterniond q = qa * so3::exp(alpha * so3::log(qa.conjugate() * qb));
      X.col(k) = (1.0 - alpha) * X.col(k) + alpha * X.col(k + 1);
      X.col(k).segment<4>(I::q) = so3::wxyz(q.normalized());
    }
    X.col(N_) = xtmp_;
    X.col(N_).segment<4>(I::q) = normalized_quat(xtmp_);
    for (int k = 0; k + 1 < N_; ++k) U.col(k) = (1.0 - alpha) * U.col(k) + alpha * U.col(k + 1);
  }
  // Thrusts of the extrapolated tail stay within the box.
  const PlatformParams& pp = model_.params();
  X.bottomRows(np_) = X.bottomRows(np_).cwiseMax(pp.thrust_min).cwiseMin(pp.thrust_max);
}

double RtiController::reach_fade(double g) const {
  const double u = std::clamp((g + settings_.reach) / (0.5 * settings_.reach), 0.0, 1.0);
  return u * u * (3.0 - 2.0 * u);
}

void RtiController::build_count_rows(NodeWork& w, int k, const Matrix3d& R, const Vector3d& p) {
  OcpQp& qp = *qp_on_;
  const RtiSettings& st = settings_;
  // The rows use the shrunk FoV (margin, marker radius); the smooth count reported (nbar_, eq. 14a
  // and 15 as in the paper) is that of the FoV itself.
  VisibilitySettings plain = st.visibility;
  plain.margin = 0.0;
  plain.marker_radius = 0.0;
  qp.C[k].setZero();
  qp.lg[k].setConstant(-kInf);
  qp.ug[k].setConstant(kInf);
  // Rows are scaled by sigma (slack s' = sigma s, penalties divided accordingly): the same
  // problem, but the interior point sees L1 weights of order 10, not 1e3 (fewer iterations).
  const double sigma = row_scale();
  qp.Zl[k].setConstant(st.slack_l2 / (sigma * sigma));
  qp.Zu[k] = qp.Zl[k];
  qp.zl[k].setConstant(st.slack_l1 / sigma);
  qp.zu[k] = qp.zl[k];
  if (st.count_model == CountModel::Sigmoid) {
    nbar_[k] = visible_count(cam_, plain, markers_, R, p, &Jn_[k]);
    RowVector6d J;
    const double n = visible_count(cam_, st.visibility, markers_, R, p, &J);
    qp.C[k].row(0).head<6>() = sigma * J;
    qp.lg[k][0] = sigma * (st.n_min - n);
    // The upper side is also capped at the number of markers (plus half a marker, so that the
    // cap is never nearly active): the linearised count cannot promise more markers than
    // exist, which bounds the step along steep sigmoid gradients.
    const double cap = static_cast<double>(markers_.size()) + 0.5;
    qp.ug[k][0] = sigma * (std::min(st.n_max, cap) - n);
    return;
  }
  // Margin model. One pass without Jacobians: the margins (for the selection) and the reported
  // count (its value at the linearisation point, no prediction); Jacobians only for the markers
  // that get a row.
  const int m = markers_.size();
  const int n_low = std::min(m, static_cast<int>(std::ceil(st.n_min - 1e-9)));
  const bool upper = std::isfinite(st.n_max) && st.n_max < m;
  const int n_up_idx = upper ? static_cast<int>(std::floor(st.n_max + 1e-9)) : -1;  // 0-based
  const int need = std::max(n_low, n_up_idx + 1);
  double n = 0.0;
  if (reference_prepare_) {
    for (int i = 0; i < m; ++i) {
      const Vector3d c = camera_point(cam_, R, p, markers_.positions().col(i));
      if (markers_.has_normal(i)) {
        const Vector3d n_c = cam_.R_BC.transpose() * (R.transpose() * markers_.normals().col(i));
        w.margin[i] = visibility_margin(cam_, st.visibility, c, n_c, nullptr, nullptr);
        n += visibility(cam_, plain, c, n_c, nullptr, nullptr);
      } else {
        w.margin[i] = visibility_margin(cam_, st.visibility, c);
        n += visibility(cam_, plain, c);
      }
    }
  } else {
    // Only the need largest margins are read (the ranking below): the others may be bounds.
    n = marker_margins_and_count(cam_, st.visibility, true, markers_, R, p, w.margin.data(),
                                 need, w.points.data());
  }
  // The selected markers' margin Jacobians: from the pass's points (no camera transform, no exp).
  auto jacobian = [&](int i) {
    if (reference_prepare_)
      marker_margin(cam_, st.visibility, markers_, i, R, p, &w.Jg[i]);
    else
      margin_jacobian(cam_, st.visibility, markers_, i, R, p, w.points[i], w.Jg[i]);
  };
  for (int i = 0; i < m; ++i) w.order[i] = i;
  nbar_[k] = n;
  Jn_[k].setZero();
  // Partial selection sort: only the first `need` places matter (need is small).
  for (int j = 0; j < need; ++j) {
    int best = j;
    for (int i = j + 1; i < m; ++i)
      if (w.margin[w.order[i]] > w.margin[w.order[best]]) best = i;
    std::swap(w.order[j], w.order[best]);
  }
  // Swing of the margins between nodes: the node's velocity (world) and angular velocity (body)
  // along the pose tangent [dp, dtheta] of the row Jacobians.
  const auto xk = sol_.x.col(k);
  Vector6d rate;
  rate.head<3>() = xk.segment<3>(I::v);
  rate.tail<3>() = xk.segment<3>(I::w);
  const double h = st.swing * dt_;
  constexpr double kRateEps = 1e-2;  // tan units / s: smooth |g'| (no kink at g' = 0)
  int row = 0;
  for (int j = 0; j < n_low && row < rows_; ++j) {
    const int i = w.order[j];
    const double g = w.margin[i];
    // A marker is within reach at node k when it is (nearly) in view now or at node k: its L1
    // weight fades from full at reach / 2 outside the FoV to 0 at reach (smoothstep). A marker in
    // view now keeps full weight over the whole horizon (it can always be kept by staying).
    const double fade = std::max(reach_fade(g), reach_fade(margin0_[i]));
    if (!(fade > 0.0)) continue;
    jacobian(i);
    qp.C[k].row(row).head<6>() = sigma * w.Jg[i];
    double g_row = g;
    if (h > 0.0) {
      // g - h |g'| >= 0 with g' = J_g [v; w]; its derivative w.r.t. dv, dw is h sgn(g') J_g (the
      // curvature of g w.r.t. the pose is left out, as in Gauss-Newton). Tangent: dv at 6, dw at 9.
      const double gd = w.Jg[i].dot(rate);
      const double a = std::sqrt(gd * gd + kRateEps * kRateEps);
      const double sgn = gd / a;
      g_row -= h * (a - kRateEps);
      qp.C[k].row(row).segment<3>(6) = -sigma * h * sgn * w.Jg[i].head<3>();
      qp.C[k].row(row).segment<3>(9) = -sigma * h * sgn * w.Jg[i].tail<3>();
    }
    qp.lg[k][row] = sigma * (0.0 - g_row);
    qp.zl[k][row] = fade * st.slack_l1 / sigma;
    qp.Zl[k][row] = fade * st.slack_l2 / (sigma * sigma);
    ++row;
  }
  if (upper && row < rows_) {
    // At most n_max in view: the (n_max + 1)-th largest margin <= 0.
    const int i = w.order[n_up_idx];
    jacobian(i);
    qp.C[k].row(row).head<6>() = sigma * w.Jg[i];
    qp.ug[k][row] = sigma * (0.0 - w.margin[i]);
    ++row;
  }
}

void RtiController::add_terminal_accel_cost(const Matrix3d& R, Eigen::Ref<MatrixXd> Q,
                                            Eigen::Ref<VectorXd> q) {
  // Gauss-Newton on r = [v' - a_ref; w'] at node N, with v' = R Gf gamma / m - g e_z and
  // w' = J^-1 (Gt gamma - w x J w) (eq. 2), a_ref from the last two reference velocities.
  const PlatformParams& pp = model_.params();
  const auto x = sol_.x.col(N_);
  const auto gamma = x.tail(np_);
  const Vector3d w = x.segment<3>(I::w);
  // Products with the run-time-size Gf, Gt: noalias into fixed sizes (no heap temporary).
  Vector3d fB, tau;
  fB.noalias() = model_.Gf() * gamma;
  tau.noalias() = model_.Gt() * gamma;
  const Vector3d a_ref = (ref_.velocity.col(N_) - ref_.velocity.col(N_ - 1)) / dt_;
  const Vector3d Jw = pp.inertia * w;
  const Matrix3d& Ji = model_.inertia_inverse();
  const Vector3d r_v = R * fB / pp.mass - pp.gravity * Vector3d::UnitZ() - a_ref;
  const Vector3d r_w = Ji * (tau - w.cross(Jw));
  // Jacobians w.r.t. the tangent [dp, dtheta, dv, dw, dgamma].
  Jt_.setZero();
  Jt_.block<3, 3>(0, 3).noalias() = -R * so3::skew(fB) / pp.mass;
  Jt_.block(0, 12, 3, np_).noalias() = R * model_.Gf();
  Jt_.block(0, 12, 3, np_) /= pp.mass;
  Jt_.block<3, 3>(3, 9).noalias() = -Ji * (so3::skew(w) * pp.inertia - so3::skew(Jw));
  Jt_.block(3, 12, 3, np_).noalias() = Ji * model_.Gt();
  rt_.head<3>() = r_v;
  rt_.tail<3>() = r_w;
  const double wt = settings_.terminal_accel_weight;
  // Coefficient-based: Eigen's GEMM/GEMV paths for these run-time sizes allocated temporaries.
  Q.noalias() += (2.0 * wt) * Jt_.transpose().lazyProduct(Jt_);
  q.noalias() += (2.0 * wt) * Jt_.transpose().lazyProduct(rt_);
}

void RtiController::build_stage_cost(NodeWork& work, int k) {
  OcpQp& qp = use_on_ ? *qp_on_ : *qp_off_;
  const RtiWeights& w = settings_.weights;
  const auto x = sol_.x.col(k);
  if (k >= 1) {
    Eigen::Ref<MatrixXd> Q = qp.Q[k];
    Eigen::Ref<VectorXd> q = qp.q[k];
    Q.setZero();
    // Objective |r|^2_W: Hessian 2 J^T W J, gradient 2 J^T W r.
    const Vector3d ep = x.segment<3>(I::p) - ref_.position.col(k);
    const Vector3d ev = x.segment<3>(I::v) - ref_.velocity.col(k);
    const Vector3d ew = x.segment<3>(I::w) - ref_.angular_velocity.col(k);
    const Eigen::Quaterniond qr = so3::quat(Eigen::Vector4d(ref_.orientation.col(k)).normalized());
    const Vector3d eq = so3::log(qr.conjugate() * so3::quat(x.segment<4>(I::q)));
    const Matrix3d Jq = so3::right_jacobian_inverse(eq);
    Q.diagonal().segment<3>(0) = 2.0 * w.position;
    Q.diagonal().segment<3>(6) = 2.0 * w.velocity;
    Q.diagonal().segment<3>(9) = 2.0 * w.angular_velocity;
    Q.diagonal().tail(np_).setConstant(2.0 * w.thrust);
    Q.block<3, 3>(3, 3).noalias() = 2.0 * Jq.transpose() * w.orientation.asDiagonal() * Jq;
    q.segment<3>(0) = 2.0 * w.position.cwiseProduct(ep);
    q.segment<3>(3).noalias() = 2.0 * Jq.transpose() * w.orientation.cwiseProduct(eq);
    q.segment<3>(6) = 2.0 * w.velocity.cwiseProduct(ev);
    q.segment<3>(9) = 2.0 * w.angular_velocity.cwiseProduct(ew);
    q.tail(np_) = 2.0 * w.thrust * (x.tail(np_) - ref_.thrust.col(k));

    const Matrix3d R = quat_to_matrix_homogeneous(x.segment<4>(I::q));
    const Vector3d p = x.segment<3>(I::p);
    if (use_on_ && markers_.size() > 0) {
      // Trust region of the steep visibility sigmoids (RTI has no line search): a proximal term on
      // the pose step keeps each iteration within the sigmoid band; it vanishes at a fixed point.
      Q.diagonal().segment<3>(0).array() += 2.0 * settings_.step_penalty_position;
      Q.diagonal().segment<3>(3).array() += 2.0 * settings_.step_penalty_attitude;
      // Angular-rate weight of the perception terms (sampled visibility, see rti.hpp).
      Q.diagonal().segment<3>(9).array() += 2.0 * settings_.view_rate_weight;
      q.segment<3>(9) += 2.0 * settings_.view_rate_weight * x.segment<3>(I::w);
      if (w.vision > 0.0) {
        Matrix6d H = Matrix6d::Zero();
        Vector6d g = Vector6d::Zero();
        if (reference_prepare_)
          accumulate_bearing_cost_plain(cam_, markers_, w.vision, R, p, H, g);
        else
          accumulate_bearing_cost(cam_, markers_, w.vision, R, p, H, g);
        Q.topLeftCorner<6, 6>() += 2.0 * H;
        q.head<6>() += 2.0 * g;
      }
      if (settings_.tilt_weight > 0.0) {
        // Soft tilt cap. cos(tilt) = e_z . R e_z, d cos(tilt) / d dtheta = (e_z x zeta)^T with
        // zeta = R^T e_z (local perturbation); Gauss-Newton on the hinge.
        const Vector3d zeta = R.row(2).transpose();
        const double r = std::cos(settings_.tilt_max) - zeta.z();
        if (r > 0.0) {
          const Vector3d Jt = -Vector3d::UnitZ().cross(zeta);
          Q.block<3, 3>(3, 3).noalias() += 2.0 * settings_.tilt_weight * Jt * Jt.transpose();
          q.segment<3>(3) += 2.0 * settings_.tilt_weight * r * Jt;
        }
      }
      if (k == N_ && settings_.terminal_accel_weight > 0.0) add_terminal_accel_cost(R, Q, q);
      build_count_rows(work, k, R, p);
    } else {
      if (markers_.size() == 0)
        nbar_[k] = 0.0;
      else if (reference_prepare_)
        nbar_[k] = visible_count(cam_, settings_.visibility, markers_, R, p);
      else
        nbar_[k] =
            marker_margins_and_count(cam_, settings_.visibility, false, markers_, R, p, nullptr);
      Jn_[k].setZero();
      if (use_on_) {  // perception on without markers: the rows are absent
        qp.C[k].setZero();
        qp.lg[k].setConstant(-kInf);
        qp.ug[k].setConstant(kInf);
      }
    }
    // Thrust bounds (eq. 19f) on the deviation.
    const PlatformParams& pp = model_.params();
    qp.lbx[k] = (pp.thrust_min - x.tail(np_).array()).matrix();
    qp.ubx[k] = (pp.thrust_max - x.tail(np_).array()).matrix();
  }
  if (k < N_) {
    const auto u = sol_.u.col(k);
    qp.R[k].setZero();
    qp.R[k].diagonal().setConstant(2.0 * w.input);
    qp.r[k] = 2.0 * w.input * (u - ref_.input.col(k));
    const PlatformParams& pp = model_.params();
    qp.lbu[k] = (pp.rate_min - u.array()).matrix();
    qp.ubu[k] = (pp.rate_max - u.array()).matrix();
  }
}

namespace {
// The sum of x * 0 over n entries: 0, or NaN exactly when one is NaN or inf. Four 2-wide
// accumulators (SSE2, the wheel's baseline): their adds run side by side, in any order the same.
double nan_sum(const double* p, Eigen::Index n) {
  typedef double v2 __attribute__((vector_size(16), aligned(8)));
  v2 a0 = {0.0, 0.0}, a1 = a0, a2 = a0, a3 = a0;
  Eigen::Index i = 0;
  for (; i + 8 <= n; i += 8) {
    a0 += *reinterpret_cast<const v2*>(p + i) * 0.0;
    a1 += *reinterpret_cast<const v2*>(p + i + 2) * 0.0;
    a2 += *reinterpret_cast<const v2*>(p + i + 4) * 0.0;
    a3 += *reinterpret_cast<const v2*>(p + i + 6) * 0.0;
  }
  double s = 0.0;
  for (; i < n; ++i) s += p[i] * 0.0;
  const v2 t = (a0 + a1) + (a2 + a3);
  return (t[0] + t[1]) + s;
}
template <class M>
double nan_sum(const M& m) {
  return nan_sum(m.data(), m.size());
}
template <class M>
bool all_finite(const M& m) {
  return std::isfinite(nan_sum(m));
}
}  // namespace

// One sum over every datum (no early exit: the data are finite but in a failure).
bool RtiController::qp_data_finite() const {
  const OcpQp& qp = use_on_ ? *qp_on_ : *qp_off_;
  double s = nan_sum(A0_full_) + nan_sum(b0_prep_);
  bool nan_bound = false;
  for (int k = 0; k <= N_; ++k) {
    s += nan_sum(qp.Q[k]) + nan_sum(qp.q[k]) + nan_sum(qp.R[k]) + nan_sum(qp.r[k]) +
         nan_sum(qp.C[k]) + nan_sum(qp.lbx[k]) + nan_sum(qp.ubx[k]) + nan_sum(qp.lbu[k]) +
         nan_sum(qp.ubu[k]);
    nan_bound = nan_bound || qp.lg[k].hasNaN() || qp.ug[k].hasNaN();
    if (k < N_) s += nan_sum(qp.A[k]) + nan_sum(qp.B[k]) + nan_sum(qp.b[k]);
  }
  return std::isfinite(s) && !nan_bound;
}

template <class F>
void RtiController::for_nodes(int n, F&& f) {
  if (settings_.prepare_threads < 2) {
    for (int k = 0; k < n; ++k) f(work_[0], k);
    return;
  }
  if (!helper_) helper_ = std::make_unique<HelperThread>();  // once, at the first use
  auto item = [&](int t, int k) { f(work_[t], k); };
  stats_.prepare_helper_nodes += helper_->run(n, item);
}

void RtiController::prepare(double dt_shift) {
  const auto t0 = Clock::now();
  prepared_ = false;
  prep_ok_ = false;
  stats_.status = RtiStatus::Success;
  stats_.message = "";
  stats_.prepare_helper_nodes = 0;
  const char* why = "";
  if (!settings_valid(&why)) {
    stats_.status = RtiStatus::InvalidInput;
    stats_.message = why;
    stats_.prepare_us = elapsed_us(t0);
    prepared_ = true;
    return;
  }
  if (!have_plan_) {
    if (have_last_x0_) {
      initialize(last_x0_);
    } else {
      // No state seen yet: hover at the first reference node.
      xtmp_.setZero();
      xtmp_.segment<3>(I::p) = ref_.position.col(0);
      xtmp_.segment<4>(I::q) = ref_.orientation.col(0).normalized();
      xtmp_.tail(np_) = hover_;
      initialize(xtmp_);
    }
  } else {
    shift(dt_shift);
  }
  use_on_ = settings_.perception;
  OcpQp& qp = use_on_ ? *qp_on_ : *qp_off_;
  solver_on_->settings() = settings_.qp;
  solver_off_->settings() = settings_.qp;
  // The data are scanned for NaN/inf here once (qp_data_finite below, and b_0 in feedback): the
  // solver's own scan of the same data would be a second one on the hot path.
  solver_on_->settings().check_input = false;
  solver_off_->settings().check_input = false;

  // Stage 0: its state Jacobian is kept aside for feedback (x0 eliminated).
  double defect = 0.0;
  for (int pass = 0; pass < 2; ++pass) {
    for_nodes(N_, [&](NodeWork& w, int k) {
      if (k == 0) {
        linearize_node(w, sol_.x.col(0), sol_.u.col(0), sol_.x.col(1), b0_prep_, A0_full_,
                       qp.B[0]);
        defect_[0] = b0_prep_.lpNorm<Eigen::Infinity>();
      } else {
        linearize_node(w, sol_.x.col(k), sol_.u.col(k), sol_.x.col(k + 1), qp.b[k], qp.A[k],
                       qp.B[k]);
        defect_[k] = qp.b[k].lpNorm<Eigen::Infinity>();
      }
    });
    defect = defect_[0];  // in node order, as std::max treats NaN: the serial loop's value
    for (int k = 1; k < N_; ++k) defect = std::max(defect, defect_[k]);
    // RTI has no globalisation: a plan whose gaps stay this large (a diverged iterate, e.g. across
    // a flip) is dropped and the plan restarts from the last measured state.
    if (pass == 0 && !(defect <= settings_.replan_defect) && have_last_x0_) {
      initialize(last_x0_);
      ++stats_.replans;
      continue;
    }
    break;
  }
  if (use_on_ && settings_.count_model == CountModel::Margin) {
    // Margins at node 0 (the state the plan starts from): what is within reach now.
    const Matrix3d R0 = quat_to_matrix_homogeneous(sol_.x.col(0).segment<4>(I::q));
    const Vector3d p0 = sol_.x.col(0).segment<3>(I::p);
    if (reference_prepare_) {
      for (int i = 0; i < markers_.size(); ++i)
        margin0_[i] = marker_margin(cam_, settings_.visibility, markers_, i, R0, p0);
    } else {
      marker_margins_and_count(cam_, settings_.visibility, true, markers_, R0, p0,
                               margin0_.data());
    }
  }
  for_nodes(N_ + 1, [&](NodeWork& w, int k) { build_stage_cost(w, k); });
  stats_.defect_max = defect;
  if (!qp_data_finite() || !sol_.x.allFinite() || !sol_.u.allFinite()) {
    stats_.status = RtiStatus::NonFinite;
    stats_.message = "non-finite QP data (check markers, references and the state)";
  } else {
    prep_ok_ = true;
  }
  prepared_ = true;
  stats_.prepare_us = elapsed_us(t0);
}

void RtiController::finish_command(const Eigen::Ref<const VectorXd>& gamma0,
                                   const Eigen::Ref<const VectorXd>& u0) {
  const PlatformParams& pp = model_.params();
  sol_.u0 = u0.cwiseMax(pp.rate_min).cwiseMin(pp.rate_max);
  sol_.thrust_command = gamma0 + settings_.dt_command * sol_.u0;
  for (Index i = 0; i < np_; ++i) {
    double& g = sol_.thrust_command[i];
    if (!std::isfinite(g)) g = hover_[i];
    if (!std::isfinite(sol_.u0[i])) sol_.u0[i] = 0.0;
    g = std::min(std::max(g, pp.thrust_min), pp.thrust_max);
  }
}

void RtiController::fallback_command(const Eigen::Ref<const VectorXd>& gamma0) {
  stats_.fallback = true;
  ++stats_.consecutive_failures;
  if (have_plan_ && plan_solved_ && sol_.u.allFinite() && sol_.x.allFinite()) {
    // The shifted previous plan is the linearisation point: fly its first input.
    finish_command(gamma0, sol_.u.col(0));
    return;
  }
  if (!sol_.u.allFinite() || !sol_.x.allFinite()) have_plan_ = false;
  // No plan: move towards the hover thrusts at a bounded rate.
  utmp_ = (hover_ - gamma0) / settings_.dt_command;
  finish_command(gamma0, utmp_);
}

const VectorXd& RtiController::feedback(const Eigen::Ref<const VectorXd>& x0) {
  const auto t0 = Clock::now();
  if (x0.size() != nx_) throw std::invalid_argument("RtiController::feedback: wrong state size");
  stats_.fallback = false;
  stats_.qp_iterations = 0;
  stats_.slack_max = 0.0;
  stats_.margin_slack_max = 0.0;
  // Thrusts now: measured if finite, else the last command.
  const bool x0_ok = x0.allFinite() && x0.segment<4>(I::q).norm() > 1e-6;
  if (x0_ok) {
    last_x0_ = x0;
    last_x0_.segment<4>(I::q) = normalized_quat(x0);
    have_last_x0_ = true;
    gamma0_ = x0.tail(np_);
  } else {
    gamma0_ = sol_.thrust_command;
  }
  if (!x0_ok || !prepared_) {
    stats_.status = RtiStatus::InvalidInput;
    stats_.message = !x0_ok ? "non-finite measured state" : "feedback() without prepare()";
  }
  if (stats_.status != RtiStatus::Success || !prep_ok_ || !prepared_) {
    prepared_ = false;
    fallback_command(gamma0_);
    stats_.feedback_us = elapsed_us(t0);
    return sol_.thrust_command;
  }
  prepared_ = false;

  OcpQp& qp = use_on_ ? *qp_on_ : *qp_off_;
  OcpQpSolution& qsol = use_on_ ? *qsol_on_ : *qsol_off_;
  OcpQpSolver& solver = use_on_ ? *solver_on_ : *solver_off_;
  difference(last_x0_, sol_.x.col(0), dx0_);
  qp.b[0] = b0_prep_;
  qp.b[0].noalias() += A0_full_ * dx0_;
  if (!all_finite(qp.b[0])) {  // the one datum not scanned in prepare()
    stats_.status = RtiStatus::NonFinite;
    stats_.message = "non-finite QP data (check markers, references and the state)";
    fallback_command(gamma0_);
    stats_.feedback_us = elapsed_us(t0);
    return sol_.thrust_command;
  }

  const bool warm_duals = use_on_ ? settings_.warm_start_duals : settings_.warm_start_duals_off;
  if (warm_duals && plan_solved_) {
    // The QP is in deltas from the shifted plan: the primal guess is 0; the multipliers (and soft
    // slacks) of the last solve are those of nearly the same problem (shifted by < 1 node).
    for (int k = 0; k <= N_; ++k) {
      qsol.x[k].setZero();
      qsol.u[k].setZero();
    }
    solver.settings().warm_start = true;
  } else {
    solver.settings().warm_start = settings_.qp.warm_start;
  }
  const QpStatus qs = solver.solve(qp, qsol);
  const QpStats& qst = solver.stats();
  stats_.qp_status = qs;
  stats_.qp_iterations = qst.iterations;
  stats_.res_stat = qst.res_stat;
  stats_.res_eq = qst.res_eq;
  stats_.res_ineq = qst.res_ineq;
  stats_.res_comp = qst.res_comp;

  bool finite = true;
  for (int k = 0; k <= N_ && finite; ++k) finite = qsol.x[k].allFinite() && qsol.u[k].allFinite();
  if (qs != QpStatus::Solved || !finite) {
    stats_.status = qs != QpStatus::Solved ? RtiStatus::QpFailure : RtiStatus::NonFinite;
    stats_.message = qs != QpStatus::Solved ? "QP not solved" : "non-finite QP solution";
    fallback_command(gamma0_);
    stats_.feedback_us = elapsed_us(t0);
    return sol_.thrust_command;
  }

  // Update the plan: x0 exactly, then retract every node by its QP step.
  sol_.x.col(0) = last_x0_;
  double vis_min = kInf;
  for (int k = 1; k <= N_; ++k) {
    xtmp_ = sol_.x.col(k);
    retract(xtmp_, qsol.x[k], sol_.x.col(k));
    const double nk = nbar_[k] + Jn_[k].dot(qsol.x[k].head<6>());
    sol_.visible[k] = nk;
    vis_min = std::min(vis_min, nk);
    if (use_on_ && markers_.size() > 0) {
      if (settings_.count_model == CountModel::Sigmoid) {
        stats_.slack_max = std::max(stats_.slack_max, qsol.sl[k][0] / row_scale());
        stats_.slack_max = std::max(stats_.slack_max, qsol.su[k][0] / row_scale());
      } else {
        stats_.slack_max = std::max(stats_.slack_max, settings_.n_min - nk);
        for (int j = 0; j < rows_; ++j)
          if (std::isfinite(qp.lg[k][j]) || std::isfinite(qp.ug[k][j]))
            stats_.margin_slack_max = std::max(
                stats_.margin_slack_max, std::max(qsol.sl[k][j], qsol.su[k][j]) / row_scale());
      }
    } else if (use_on_) {
      stats_.slack_max = std::max(stats_.slack_max, settings_.n_min);
    }
  }
  for (int k = 0; k < N_; ++k) sol_.u.col(k) += qsol.u[k];
  const Matrix3d R0 = quat_to_matrix_homogeneous(last_x0_.segment<4>(I::q));
  stats_.visible_now = markers_.size() > 0 ? visible_count(cam_, settings_.visibility, markers_, R0,
                                                           last_x0_.segment<3>(I::p))
                                           : 0.0;
  sol_.visible[0] = stats_.visible_now;
  stats_.visible_predicted_min = vis_min;
  stats_.consecutive_failures = 0;
  have_plan_ = true;
  plan_solved_ = true;
  finish_command(last_x0_.tail(np_), sol_.u.col(0));
  stats_.feedback_us = elapsed_us(t0);
  return sol_.thrust_command;
}

}  // namespace pcnmpc
