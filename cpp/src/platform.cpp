#include "pcnmpc/platform.hpp"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/QR>
#include <cmath>
#include <stdexcept>

#include "pcnmpc/so3.hpp"
#include "rk4_fixed.hpp"

namespace pcnmpc {

double CameraParams::tan_half_h() const { return std::tan(0.5 * fov_h); }
double CameraParams::tan_half_v() const {
  return tan_half_h() * static_cast<double>(height) / static_cast<double>(width);
}
double CameraParams::focal_px() const { return 0.5 * static_cast<double>(width) / tan_half_h(); }

Matrix3d quat_to_matrix_homogeneous(const Eigen::Ref<const Eigen::Vector4d>& q) {
  const double w = q[0];
  const Vector3d v = q.tail<3>();
  return (w * w - v.squaredNorm()) * Matrix3d::Identity() + 2.0 * v * v.transpose() +
         2.0 * w * so3::skew(v);
}

PlatformData::PlatformData(const Platform& model) {
  const Index nx = model.nx(), nu = model.nu();
  for (VectorXd* k : {&k1, &k2, &k3, &k4, &xs}) k->setZero(nx);
  for (MatrixXd* K : {&K1x, &K2x, &K3x, &K4x, &Jx, &Phi}) K->setZero(nx, nx);
  for (MatrixXd* K : {&K1u, &K2u, &K3u, &K4u, &Ju}) K->setZero(nx, nu);
}

Platform::Platform(const PlatformParams& params) : params_(params) {
  np_ = params_.positions.cols();
  if (params_.directions.cols() != np_ || params_.spins.size() != np_)
    throw std::invalid_argument("Platform: positions, directions and spins differ in length");
  Gf_.resize(3, np_);
  Gt_.resize(3, np_);
  for (Index i = 0; i < np_; ++i) {
    const Vector3d d = params_.directions.col(i).normalized();
    const Vector3d r = params_.positions.col(i);
    Gf_.col(i) = d;
    // A propeller spinning counter-clockwise about d_i (s_i = +1) drags the body clockwise.
    Gt_.col(i) = r.cross(d) - params_.spins[i] * params_.drag_coefficient * d;
  }
  Jinv_ = params_.inertia.inverse();
}

void Platform::dynamics(const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u,
                        Eigen::Ref<VectorXd> xdot, MatrixXd* J_xdot_x, MatrixXd* J_xdot_u) const {
  using I = StateIndex;
  const Eigen::Vector4d q = x.segment<4>(I::q);
  const double qw = q[0];
  const Vector3d qv = q.tail<3>();
  const Vector3d v = x.segment<3>(I::v);
  const Vector3d w = x.segment<3>(I::w);
  const auto gamma = x.segment(I::gamma, np_);
  const Matrix3d& J = params_.inertia;
  const double m = params_.mass;

  const Vector3d f = Gf_ * gamma;  // body-frame force, eq. 2c
  const Vector3d tau = Gt_ * gamma;
  const Matrix3d R = quat_to_matrix_homogeneous(q);
  const Vector3d Jw = J * w;

  xdot.segment<3>(I::p) = v;
  xdot[I::q] = -0.5 * qv.dot(w);  // eq. 2b: q (x) [0, w] / 2
  xdot.segment<3>(I::q + 1) = 0.5 * (qw * w + qv.cross(w));
  xdot.segment<3>(I::v) = R * f / m - Vector3d(0.0, 0.0, params_.gravity);
  xdot.segment<3>(I::w) = Jinv_ * (tau - w.cross(Jw));
  xdot.segment(I::gamma, np_) = u;

  if (J_xdot_x) {
    MatrixXd& A = *J_xdot_x;
    A.setZero(nx(), nx());
    A.block<3, 3>(I::p, I::v).setIdentity();
    // d qdot / d q and d qdot / d w
    A(I::q, I::q + 1) = -0.5 * w.x();
    A(I::q, I::q + 2) = -0.5 * w.y();
    A(I::q, I::q + 3) = -0.5 * w.z();
    A.block<3, 1>(I::q + 1, I::q) = 0.5 * w;
    A.block<3, 3>(I::q + 1, I::q + 1) = -0.5 * so3::skew(w);
    A.block<1, 3>(I::q, I::w) = -0.5 * qv.transpose();
    A.block<3, 3>(I::q + 1, I::w) = 0.5 * (qw * Matrix3d::Identity() + so3::skew(qv));
    // d (R(q) f) / d q
    const Vector3d dRf_dw = 2.0 * qw * f + 2.0 * qv.cross(f);
    const Matrix3d dRf_dv = -2.0 * f * qv.transpose() + 2.0 * qv.dot(f) * Matrix3d::Identity() +
                            2.0 * qv * f.transpose() - 2.0 * qw * so3::skew(f);
    A.block<3, 1>(I::v, I::q) = dRf_dw / m;
    A.block<3, 3>(I::v, I::q + 1) = dRf_dv / m;
    A.block(I::v, I::gamma, 3, np_).noalias() = R * Gf_ / m;
    A.block<3, 3>(I::w, I::w) = Jinv_ * (so3::skew(Jw) - so3::skew(w) * J);
    A.block(I::w, I::gamma, 3, np_).noalias() = Jinv_ * Gt_;
  }
  if (J_xdot_u) {
    J_xdot_u->setZero(nx(), np_);
    J_xdot_u->bottomRows(np_).setIdentity();
  }
}

namespace {

// out = J * K for the sparsity of J_xdot_x (eq. 2): p depends on v; q on (q, w); v on (q, gamma);
// w on (w, gamma); gamma on nothing. About 4x fewer flops than the dense product.
void structured_product(const MatrixXd& J, const MatrixXd& K, Index np, MatrixXd& out) {
  using I = StateIndex;
  out.middleRows<3>(I::p) = K.middleRows<3>(I::v);
  out.middleRows<4>(I::q).noalias() = J.block<4, 4>(I::q, I::q) * K.middleRows<4>(I::q);
  out.middleRows<4>(I::q).noalias() += J.block<4, 3>(I::q, I::w) * K.middleRows<3>(I::w);
  out.middleRows<3>(I::v).noalias() = J.block<3, 4>(I::v, I::q) * K.middleRows<4>(I::q);
  out.middleRows<3>(I::v).noalias() += J.block(I::v, I::gamma, 3, np) * K.middleRows(I::gamma, np);
  out.middleRows<3>(I::w).noalias() = J.block<3, 3>(I::w, I::w) * K.middleRows<3>(I::w);
  out.middleRows<3>(I::w).noalias() += J.block(I::w, I::gamma, 3, np) * K.middleRows(I::gamma, np);
  out.middleRows(I::gamma, np).setZero();
}

}  // namespace

void Platform::rk4_generic(PlatformData& d, const Eigen::Ref<const VectorXd>& x,
                   const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
                   MatrixXd* J_next_x, MatrixXd* J_next_u) const {
  const bool sens = J_next_x != nullptr || J_next_u != nullptr;
  const double h2 = 0.5 * dt;
  MatrixXd* Jx = sens ? &d.Jx : nullptr;

  // Stage sensitivities: K_{i+1} = J(x_{i+1}) (I + c h K_i) in x, J(x_{i+1}) c h K_i + B in u,
  // where B = d xdot / d u = [0; I] is constant and added by hand.
  auto stage = [&](MatrixXd& Kx_prev, MatrixXd& Ku_prev, double ch, MatrixXd& Kx, MatrixXd& Ku) {
    structured_product(d.Jx, Kx_prev, np_, Kx);
    Kx *= ch;
    Kx += d.Jx;
    structured_product(d.Jx, Ku_prev, np_, Ku);
    Ku *= ch;
    Ku.bottomRows(np_).diagonal().array() += 1.0;
  };

  dynamics(x, u, d.k1, Jx, nullptr);
  if (sens) {
    d.K1x = d.Jx;
    d.K1u.setZero();
    d.K1u.bottomRows(np_).setIdentity();
  }
  d.xs = x + h2 * d.k1;
  dynamics(d.xs, u, d.k2, Jx, nullptr);
  if (sens) stage(d.K1x, d.K1u, h2, d.K2x, d.K2u);
  d.xs = x + h2 * d.k2;
  dynamics(d.xs, u, d.k3, Jx, nullptr);
  if (sens) stage(d.K2x, d.K2u, h2, d.K3x, d.K3u);
  d.xs = x + dt * d.k3;
  dynamics(d.xs, u, d.k4, Jx, nullptr);
  if (sens) stage(d.K3x, d.K3u, dt, d.K4x, d.K4u);
  x_next = x + (dt / 6.0) * (d.k1 + 2.0 * d.k2 + 2.0 * d.k3 + d.k4);
  if (J_next_x) {
    J_next_x->setIdentity(nx(), nx());
    *J_next_x += (dt / 6.0) * (d.K1x + 2.0 * d.K2x + 2.0 * d.K3x + d.K4x);
  }
  if (J_next_u) *J_next_u = (dt / 6.0) * (d.K1u + 2.0 * d.K2u + 2.0 * d.K3u + d.K4u);
}

namespace {

using detail::Rk4Fixed;

template <int NP>
void rk4_fixed(const PlatformParams& prm, const Matrix3d& Jinv, const MatrixXd& Gf,
               const MatrixXd& Gt, const Eigen::Ref<const VectorXd>& x,
               const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
               MatrixXd* J_next_x, MatrixXd* J_next_u) {
  const Rk4Fixed<NP> r(prm, Jinv, Gf, Gt);
  r.run(x, u, dt, x_next, J_next_x, J_next_u);
}

template <int NP>
void rk4_tangent_fixed(const PlatformParams& prm, const Matrix3d& Jinv, const MatrixXd& Gf,
                       const MatrixXd& Gt, const Eigen::Ref<const VectorXd>& x,
                       const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
                       Eigen::Ref<MatrixXd> Jdx, Eigen::Ref<MatrixXd> Ju) {
  const Rk4Fixed<NP> r(prm, Jinv, Gf, Gt);
  typename Rk4Fixed<NP>::VecX xn;
  typename Rk4Fixed<NP>::Sens S;
  r.tangent(x, u, dt, xn, S);
  x_next = xn;
  Rk4Fixed<NP>::write_tangent(S, dt, Jdx, Ju);
}

}  // namespace

void Platform::rk4(PlatformData& d, const Eigen::Ref<const VectorXd>& x,
                   const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
                   MatrixXd* J_next_x, MatrixXd* J_next_u) const {
  switch (np_) {  // the vehicles we fly; any other np takes the dynamic-size path
    case 4:
      return rk4_fixed<4>(params_, Jinv_, Gf_, Gt_, x, u, dt, x_next, J_next_x, J_next_u);
    case 6:
      return rk4_fixed<6>(params_, Jinv_, Gf_, Gt_, x, u, dt, x_next, J_next_x, J_next_u);
    case 8:
      return rk4_fixed<8>(params_, Jinv_, Gf_, Gt_, x, u, dt, x_next, J_next_x, J_next_u);
    default:
      return rk4_generic(d, x, u, dt, x_next, J_next_x, J_next_u);
  }
}

void Platform::rk4_tangent(PlatformData& d, const Eigen::Ref<const VectorXd>& x,
                           const Eigen::Ref<const VectorXd>& u, double dt,
                           Eigen::Ref<VectorXd> x_next, Eigen::Ref<MatrixXd> J_next_dx,
                           Eigen::Ref<MatrixXd> J_next_u) const {
  if (J_next_dx.rows() != nx() || J_next_dx.cols() != nx() - 1 || J_next_u.rows() != nx() ||
      J_next_u.cols() != nu())
    throw std::invalid_argument("Platform::rk4_tangent: output sizes do not match the model");
  switch (np_) {
    case 4:
      return rk4_tangent_fixed<4>(params_, Jinv_, Gf_, Gt_, x, u, dt, x_next, J_next_dx, J_next_u);
    case 6:
      return rk4_tangent_fixed<6>(params_, Jinv_, Gf_, Gt_, x, u, dt, x_next, J_next_dx, J_next_u);
    case 8:
      return rk4_tangent_fixed<8>(params_, Jinv_, Gf_, Gt_, x, u, dt, x_next, J_next_dx, J_next_u);
    default:
      break;
  }
  using I = StateIndex;
  rk4_generic(d, x, u, dt, x_next, &d.Phi, &d.Ju);
  J_next_u = d.Ju;
  const Eigen::Vector4d q = x.segment<4>(I::q);
  Eigen::Matrix<double, 4, 3> E;
  E << -q[1], -q[2], -q[3], q[0], -q[3], q[2], q[3], q[0], -q[1], -q[2], q[1], q[0];
  E *= 0.5;
  J_next_dx.leftCols<3>() = d.Phi.leftCols<3>();
  J_next_dx.middleCols<3>(3).noalias() = d.Phi.middleCols<4>(I::q).lazyProduct(E);
  J_next_dx.rightCols(nx() - 7) = d.Phi.rightCols(nx() - 7);
}

VectorXd Platform::hover_thrusts() const {
  // Projection of the mid-range thrust onto {A g = b} intersected with the box, by Dykstra's
  // alternating projections: the exact minimiser of |g - g_mid| on the intersection, when not
  // empty.
  MatrixXd A(6, np_);
  A.topRows(3) = Gf_;
  A.bottomRows(3) = Gt_;
  Eigen::Matrix<double, 6, 1> b;
  b << 0.0, 0.0, params_.mass * params_.gravity, 0.0, 0.0, 0.0;
  const Eigen::CompleteOrthogonalDecomposition<MatrixXd> cod(A);
  const VectorXd lo = VectorXd::Constant(np_, params_.thrust_min);
  const VectorXd hi = VectorXd::Constant(np_, params_.thrust_max);
  const VectorXd mid = 0.5 * (lo + hi);
  auto project_affine = [&](const VectorXd& g) -> VectorXd { return g - cod.solve(A * g - b); };
  // The affine set must be reachable at all (b in the range of A).
  const VectorXd g_ls = project_affine(mid);
  if ((A * g_ls - b).norm() > 1e-8 * (1.0 + b.norm())) return VectorXd();

  VectorXd p = VectorXd::Zero(np_), q = VectorXd::Zero(np_), z = mid;
  for (int it = 0; it < 20000; ++it) {
    const VectorXd a = project_affine(z + p);
    p = z + p - a;
    const VectorXd znew = (a + q).cwiseMax(lo).cwiseMin(hi);
    q = a + q - znew;
    const double change = (znew - z).norm();
    z = znew;
    if (change < 1e-13 && (A * z - b).norm() < 1e-9 * (1.0 + b.norm())) break;
  }
  if ((A * z - b).norm() > 1e-6 * (1.0 + b.norm())) return VectorXd();
  return z;
}

PlatformCheck Platform::check() const {
  PlatformCheck c;
  MatrixXd A(6, np_);
  A.topRows(3) = Gf_;
  A.bottomRows(3) = Gt_;
  Eigen::FullPivLU<MatrixXd> lu(A);
  lu.setThreshold(1e-9);
  c.rank = lu.rank();
  const Eigen::LLT<Matrix3d> llt(params_.inertia);
  if (np_ < 4) {
    c.message = "fewer than 4 propellers";
  } else if (!params_.inertia.isApprox(params_.inertia.transpose(), 1e-12) ||
             llt.info() != Eigen::Success) {
    c.message = "inertia is not symmetric positive definite";
  } else if (!(params_.mass > 0.0)) {
    c.message = "mass must be positive";
  } else if (!(params_.thrust_min < params_.thrust_max)) {
    c.message = "thrust bounds not ordered (min >= max)";
  } else if (!(params_.rate_min < 0.0 && params_.rate_max > 0.0)) {
    c.message = "thrust rate bounds must satisfy rate_min < 0 < rate_max";
  } else if (c.rank < 4) {
    c.message = "allocation [Gf; Gt] has rank " + std::to_string(c.rank) + " < 4";
  } else if (hover_thrusts().size() == 0) {
    c.message = "hover infeasible within the thrust bounds";
  } else {
    c.ok = true;
  }
  return c;
}

}  // namespace pcnmpc
