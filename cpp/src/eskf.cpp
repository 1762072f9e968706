#include "pcnmpc/eskf.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "pcnmpc/so3.hpp"

namespace pcnmpc {

namespace {

using Eigen::Matrix3d;
using Eigen::Quaterniond;
using Eigen::Vector3d;
using Clock = std::chrono::steady_clock;

// Tolerance on timestamps: equal times (gyro and accel of one sample) are not stale.
constexpr double kTimeEps = 1e-9;

double elapsed_us(Clock::time_point t0) {
  return std::chrono::duration<double, std::micro>(Clock::now() - t0).count();
}

template <typename Derived>
bool all_finite(const Eigen::MatrixBase<Derived>& m) {
  return m.allFinite();
}

// Structured error-state transition of propagate(): F = I except
//   dp += dt dv + dt^2/2 da,  dv += dt da,  dtheta = Rt dtheta + JrDt dw.
struct Transition {
  Matrix3d Rt;    // Exp(w dt)^T
  Matrix3d JrDt;  // Jr(w dt) dt
  double dt;
};

// X <- F X for a 15 x k block, O(k); tmp is a 3 x k workspace. Coefficient-based products:
// GEMM's packing costs more than these 3 x 3 x k ones.
template <typename XT, typename TT>
void apply_transition(const Transition& T, XT&& X, TT&& tmp) {
  const double dt = T.dt, h = 0.5 * dt * dt;
  X.template middleRows<3>(Eskf::kP) +=
      dt * X.template middleRows<3>(Eskf::kV) + h * X.template middleRows<3>(Eskf::kA);
  X.template middleRows<3>(Eskf::kV) += dt * X.template middleRows<3>(Eskf::kA);
  tmp.noalias() = T.Rt.lazyProduct(X.template middleRows<3>(Eskf::kTheta));
  tmp.noalias() += T.JrDt.lazyProduct(X.template middleRows<3>(Eskf::kW));
  X.template middleRows<3>(Eskf::kTheta) = tmp;
}

Transition make_transition(const Vector3d& w, double dt) {
  const Vector3d phi = w * dt;
  Transition T;
  T.Rt = so3::exp(phi).toRotationMatrix().transpose();
  T.JrDt = so3::right_jacobian(phi) * dt;
  T.dt = dt;
  return T;
}

void require(bool ok, const char* field, const char* problem) {
  if (!ok) throw std::invalid_argument(std::string("EskfSettings.") + field + ": " + problem);
}

// Jacobians of a marker's world pose p_i = p + R z_p, q_i = q (x) z_q with respect to the body's
// [dp, dtheta] (Jx) and the body-frame measurement's errors (Jn):
//   dp_i = dp - R [z_p]x dtheta - R n_p,  dtheta_i = R(z_q)^T dtheta - n_theta.
void marker_jacobians(const Matrix3d& R, const Vector3d& p_B, const Quaterniond& q_B, Matrix6d& Jx,
                      Matrix6d& Jn) {
  Jx.setZero();
  Jx.block<3, 3>(0, 0).setIdentity();
  Jx.block<3, 3>(0, 3) = -R * so3::skew(p_B);
  Jx.block<3, 3>(3, 3) = q_B.toRotationMatrix().transpose();
  Jn.setZero();
  Jn.block<3, 3>(0, 0) = -R;
  Jn.block<3, 3>(3, 3) = -Matrix3d::Identity();
}

}  // namespace

const char* to_string(EskfStatus s) {
  switch (s) {
    case EskfStatus::Accepted:
      return "accepted";
    case EskfStatus::Initialized:
      return "initialized";
    case EskfStatus::RejectedGate:
      return "rejected_gate";
    case EskfStatus::RejectedNonFinite:
      return "rejected_nonfinite";
    case EskfStatus::RejectedInvalid:
      return "rejected_invalid";
    case EskfStatus::Stale:
      return "stale";
    case EskfStatus::Pending:
      return "pending";
    case EskfStatus::IgnoredCapacity:
      return "ignored_capacity";
    case EskfStatus::NotInitialized:
      return "not_initialized";
  }
  return "unknown";
}

void EskfSettings::validate() const {
  auto nonneg = [](double x) { return std::isfinite(x) && x >= 0.0; };
  auto pos = [](double x) { return std::isfinite(x) && x > 0.0; };
  require(nonneg(angular_acceleration_noise), "angular_acceleration_noise", "must be >= 0");
  require(nonneg(jerk_noise), "jerk_noise", "must be >= 0");
  require(nonneg(marker_process_noise_position), "marker_process_noise_position", "must be >= 0");
  require(nonneg(marker_process_noise_rotation), "marker_process_noise_rotation", "must be >= 0");
  require(nonneg(marker_aging_noise), "marker_aging_noise", "must be >= 0");
  require(nonneg(marker_visibility_grace), "marker_visibility_grace", "must be >= 0");
  require(marker_confirmations >= 1 && marker_confirmations <= 1000, "marker_confirmations",
          "must be in [1, 1000]");
  require(pos(marker_confirmation_window), "marker_confirmation_window", "must be > 0");
  require(pos(gyro_noise), "gyro_noise", "must be > 0");
  require(pos(accel_noise), "accel_noise", "must be > 0");
  require(pos(gravity), "gravity", "must be > 0");
  require(pos(gate_gyro), "gate_gyro", "must be > 0 (chi-square threshold)");
  require(pos(gate_accel), "gate_accel", "must be > 0 (chi-square threshold)");
  require(imu_lockout_samples >= 1, "imu_lockout_samples", "must be >= 1");
  require(pos(gate_marker), "gate_marker", "must be > 0 (chi-square threshold)");
  require(pos(gate_marker_position), "gate_marker_position", "must be > 0 (chi-square threshold)");
  require(marker_recovery_rejections >= 1, "marker_recovery_rejections", "must be >= 1");
  require(std::isfinite(marker_hypothesis_resolved) && marker_hypothesis_resolved > 0.0 &&
              marker_hypothesis_resolved < 0.5,
          "marker_hypothesis_resolved", "must be in (0, 0.5)");
  require(nonneg(variance_floor), "variance_floor", "must be >= 0");
  require(pos(max_dt), "max_dt", "must be > 0");
  require(!std::isnan(defer_max_correction) && defer_max_correction >= 0.0, "defer_max_correction",
          "must be >= 0");
  require(pos(initial_position_sigma), "initial_position_sigma", "must be > 0");
  require(pos(initial_attitude_sigma), "initial_attitude_sigma", "must be > 0");
  require(pos(initial_velocity_sigma), "initial_velocity_sigma", "must be > 0");
  require(pos(initial_angular_velocity_sigma), "initial_angular_velocity_sigma", "must be > 0");
  require(pos(initial_acceleration_sigma), "initial_acceleration_sigma", "must be > 0");
}

Eskf::Eskf(int capacity, const EskfSettings& settings) : settings_(settings), capacity_(capacity) {
  if (capacity < 0 || capacity > 4096)
    throw std::invalid_argument("Eskf: capacity must be in [0, 4096]");
  settings_.validate();
  const int nmax = kBody + 6 * capacity;
  ids_.assign(capacity, -1);
  mp_.assign(capacity, Vector3d::Zero());
  mq_.assign(capacity, Quaterniond::Identity());
  t_seen_.assign(capacity, 0.0);
  candidates_.assign(8, Candidate());
  trackers_.assign(capacity, Tracker());
  tracking_.assign(capacity, 0);
  mirror_rejections_.assign(capacity, 0);
  P_.setZero(nmax, nmax);
  cross_.setZero(kBody, 6 * capacity);
  PHt_.setZero(nmax, 6);
  K_.setZero(nmax, 6);
  Z1_.setZero(nmax, 12);
  Z2_.setZero(nmax, 12);
  rows3_.setZero(3, nmax);
  cols3_.setZero(nmax, 3);
  reset_C_.assign(capacity, Matrix3d::Zero());
  reset_E_.assign(capacity, Matrix3d::Zero());
  dx_.setZero(nmax);
  Y_.setZero(kBody, 3 * capacity);
  Psi_.setZero(kBody, 3 * capacity);
  Delta_.assign(capacity, Matrix3d::Identity());
  Zf1_.setZero(6 * capacity, 30);
  Zf2_.setZero(6 * capacity, 30);
  HY_.setZero(3, 3 * capacity);
  clear_deferred();
}

void Eskf::set_settings(const EskfSettings& settings) {
  settings.validate();
  flush();  // the deferred terms belong to the old settings' path
  settings_ = settings;
}

void Eskf::reset(double t, const Vector3d& p, const Quaterniond& q, const Vector3d& v,
                 const Vector3d& w) {
  if (!std::isfinite(t) || !p.allFinite() || !q.coeffs().allFinite() || !v.allFinite() ||
      !w.allFinite())
    throw std::invalid_argument("Eskf::reset: non-finite initial state");
  if (q.norm() < 1e-6) throw std::invalid_argument("Eskf::reset: zero quaternion");
  gyro_lockout_ = accel_lockout_ = 0;
  t_ = t;
  x_.p = p;
  x_.q = q.normalized();
  x_.v = v;
  x_.w = w;
  x_.a.setZero();
  n_ = 0;
  std::fill(ids_.begin(), ids_.end(), -1);
  std::fill(candidates_.begin(), candidates_.end(), Candidate());
  std::fill(tracking_.begin(), tracking_.end(), 0);
  std::fill(mirror_rejections_.begin(), mirror_rejections_.end(), 0);
  P_.setZero();
  clear_deferred();
  const EskfSettings& s = settings_;
  auto set_block = [this](int off, double sigma) {
    P_.block<3, 3>(off, off) = sigma * sigma * Matrix3d::Identity();
  };
  set_block(kP, s.initial_position_sigma);
  set_block(kTheta, s.initial_attitude_sigma);
  set_block(kV, s.initial_velocity_sigma);
  set_block(kW, s.initial_angular_velocity_sigma);
  set_block(kA, s.initial_acceleration_sigma);
  initialized_ = true;
}

EskfStatus Eskf::check_time(double t) {
  if (!initialized_) {
    ++stats_.not_initialized;
    return EskfStatus::NotInitialized;
  }
  if (!std::isfinite(t)) {
    ++stats_.nonfinite;
    return EskfStatus::RejectedNonFinite;
  }
  if (t < t_ - kTimeEps) {
    ++stats_.stale;
    return EskfStatus::Stale;
  }
  return EskfStatus::Accepted;
}

// ---------------------------------------------------------------------------------------------
// Models

void Eskf::propagate(const EskfBodyState& x, double dt, EskfBodyState& x_next,
                     Matrix15d* F_next_x) {
  const Vector3d phi = x.w * dt;
  x_next.p = x.p + dt * x.v + 0.5 * dt * dt * x.a;
  x_next.v = x.v + dt * x.a;
  x_next.a = x.a;
  x_next.w = x.w;
  x_next.q = (x.q * so3::exp(phi)).normalized();
  if (F_next_x) {
    Matrix15d& F = *F_next_x;
    F.setIdentity();
    F.block<3, 3>(kP, kV).diagonal().setConstant(dt);
    F.block<3, 3>(kP, kA).diagonal().setConstant(0.5 * dt * dt);
    F.block<3, 3>(kV, kA).diagonal().setConstant(dt);
    // Exp(dth+) = Exp(-w dt) Exp(dth) Exp((w + dw) dt)  =>  dth+ = Exp(w dt)^T dth + Jr dt dw.
    F.block<3, 3>(kTheta, kTheta) = so3::exp(phi).toRotationMatrix().transpose();
    F.block<3, 3>(kTheta, kW) = so3::right_jacobian(phi) * dt;
  }
}

Vector3d Eskf::accel_model(const EskfBodyState& x, double gravity,
                           Eigen::Matrix<double, 3, 15>* H_f_x) {
  const Matrix3d Rt = x.q.toRotationMatrix().transpose();
  const Vector3d f = Rt * (x.a + Vector3d(0.0, 0.0, gravity));
  if (H_f_x) {
    H_f_x->setZero();
    // (R Exp(dth))^T y = Exp(-dth) R^T y ~= f + [f]x dth.
    H_f_x->block<3, 3>(0, kTheta) = so3::skew(f);
    H_f_x->block<3, 3>(0, kA) = Rt;
  }
  return f;
}

void Eskf::marker_model(const Vector3d& p, const Quaterniond& q, const Vector3d& p_i,
                        const Quaterniond& q_i, Vector3d& h_p, Quaterniond& h_q,
                        Eigen::Matrix<double, 6, 12>* H_h_x) {
  const Matrix3d Rt = q.toRotationMatrix().transpose();
  h_p = Rt * (p_i - p);
  h_q = q.conjugate() * q_i;
  if (H_h_x) {
    Eigen::Matrix<double, 6, 12>& H = *H_h_x;
    H.setZero();
    H.block<3, 3>(0, 0) = -Rt;
    H.block<3, 3>(0, 3) = so3::skew(h_p);
    H.block<3, 3>(0, 6) = Rt;
    // Exp(-dth) h_q Exp(dth_i) = h_q Exp(-R(h_q)^T dth + dth_i): eq. 12 with D = I.
    H.block<3, 3>(3, 3) = -h_q.toRotationMatrix().transpose();
    H.block<3, 3>(3, 9) = Matrix3d::Identity();
  }
}

Matrix15d Eskf::process_noise(double dt) const {
  const double qa = settings_.jerk_noise * settings_.jerk_noise;
  const double qw = settings_.angular_acceleration_noise * settings_.angular_acceleration_noise;
  const double dt2 = dt * dt, dt3 = dt2 * dt, dt4 = dt3 * dt, dt5 = dt4 * dt;
  Matrix15d Q = Matrix15d::Zero();
  const Matrix3d I = Matrix3d::Identity();
  // White jerk integrated three times (p, v, a) and white angular acceleration twice (theta, w).
  Q.block<3, 3>(kP, kP) = qa * dt5 / 20.0 * I;
  Q.block<3, 3>(kP, kV) = Q.block<3, 3>(kV, kP) = qa * dt4 / 8.0 * I;
  Q.block<3, 3>(kP, kA) = Q.block<3, 3>(kA, kP) = qa * dt3 / 6.0 * I;
  Q.block<3, 3>(kV, kV) = qa * dt3 / 3.0 * I;
  Q.block<3, 3>(kV, kA) = Q.block<3, 3>(kA, kV) = qa * dt2 / 2.0 * I;
  Q.block<3, 3>(kA, kA) = qa * dt * I;
  Q.block<3, 3>(kTheta, kTheta) = qw * dt3 / 3.0 * I;
  Q.block<3, 3>(kTheta, kW) = Q.block<3, 3>(kW, kTheta) = qw * dt2 / 2.0 * I;
  Q.block<3, 3>(kW, kW) = qw * dt * I;
  return Q;
}

// ---------------------------------------------------------------------------------------------
// Prediction

void Eskf::predict_step(double dt) {
  const Transition T = make_transition(x_.w, dt);
  EskfBodyState next;
  propagate(x_, dt, next);
  x_ = next;

  // Body block: F Pbb F^T = (F (F Pbb)^T)^T; fixed size, no allocation.
  Matrix15d Pbb = P_.topLeftCorner<kBody, kBody>();
  Eigen::Matrix<double, 3, kBody> tmp;
  apply_transition(T, Pbb, tmp);
  Matrix15d A = Pbb.transpose();
  apply_transition(T, A, tmp);
  Pbb = 0.5 * (A + A.transpose()) + process_noise(dt);
  P_.topLeftCorner<kBody, kBody>() = Pbb;

  // Cross terms body-markers: F Pbm, O(n). Markers themselves are static.
  if (n_ > 0 && settings_.defer_marker_blocks) {
    // Deferred: Phi <- F Phi, Y <- F Y (O(1) and O(n)).
    apply_transition(T, Phi_, tmp);
    apply_transition(T, Y_.leftCols(3 * n_), rows3_.leftCols(3 * n_));
    pending_ = true;
  } else if (n_ > 0) {
    const int m = 6 * n_;
    auto X = cross_.leftCols(m);
    X = P_.block(0, kBody, kBody, m);
    apply_transition(T, X, rows3_.leftCols(m));
    P_.block(0, kBody, kBody, m) = X;
    P_.block(kBody, 0, m, kBody) = X.transpose();
  }
  // Marker process noise, on P_mm0 when deferred: it commutes with the deferred operations (the
  // rotation noise is isotropic, the body-only updates do not read P_mm).
  const double qp = settings_.marker_process_noise_position,
               qr = settings_.marker_process_noise_rotation;
  if (n_ > 0 && (qp > 0.0 || qr > 0.0)) {
    for (int i = 0; i < n_; ++i) {
      const int o = kBody + 6 * i;
      for (int k = 0; k < 3; ++k) {
        P_(o + k, o + k) += qp * qp * dt;
        P_(o + 3 + k, o + 3 + k) += qr * qr * dt;
      }
    }
  }
  ++stats_.predictions;
}

EskfStatus Eskf::predict(double t) {
  const EskfStatus st = check_time(t);
  if (st != EskfStatus::Accepted) return st;
  const double dt_total = t - t_;
  if (dt_total <= 0.0) return EskfStatus::Accepted;
  const auto t0 = Clock::now();
  const int steps = std::max(1, static_cast<int>(std::ceil(dt_total / settings_.max_dt - 1e-9)));
  const double dt = dt_total / steps;
  for (int k = 0; k < steps; ++k) predict_step(dt);
  t_ = t;
  stats_.last_predict_us = elapsed_us(t0);
  stats_.total_predict_us += stats_.last_predict_us;
  return EskfStatus::Accepted;
}

// ---------------------------------------------------------------------------------------------
// Updates

// Injects dx_ into the nominal state, then resets the covariance to the new estimate:
// P <- M P M^T with M = T(x_new)^-1 T(x_old), T the map from our error coordinates to
// right-invariant ones (rotation error in the world, R = Exp(phi) R_ref, and every world vector
// x = Exp(phi) x_ref + dx_inv, markers' rotation errors in the world). Global yaw and translation
// are exactly unobservable: in invariant coordinates their directions are constant, F and H
// preserve them, and so does this reset. The plain ESKF reset (Jr(dtheta) on the rotation blocks)
// does not: it leaks information into global yaw and the filter becomes overconfident over time.
// M = I except: rows of every world vector k (p, v, a, p_i) get -[d_k]x R_old times the body
// rotation rows; each rotation block is Exp(-dtheta).
//
// The update and the reset in one: with A = P - G S^-1 G^T (G = P H^T) the posterior is M A M^T.
// Write M = D + U e_theta^T, D block diagonal (Exp(-dtheta) on the rotation blocks, I elsewhere),
// U (N x 3) the C_k = -[d_k]x R_old of the world vectors' rows (0 on the others). Then
//   M A M^T = D P D^T - (D G) S^-1 (D G)^T + W U^T + U W^T + U A_tt U^T,  W = D A e_theta,
// that is D P D^T (3x3 rotations on the rotation blocks only) plus one rank-(M + 6) product
// Z1 Z2^T with Z1 = [D G, W, U], Z2 = [-D G S^-1, U, W + U A_tt], O(N) to form. Only the upper
// triangle is computed, then mirrored: P is walked about three times per update, each pass by
// contiguous columns, instead of five (downdate, the reset's rows, its columns, symmetrize).
template <int M>
void Eskf::inject(int N) {
  constexpr int Z = M + 6;
  const Matrix3d R_old = x_.q.toRotationMatrix();
  x_.p += dx_.segment<3>(kP);
  const Vector3d dth = dx_.segment<3>(kTheta);
  x_.q = (x_.q * so3::exp(dth)).normalized();
  x_.v += dx_.segment<3>(kV);
  x_.w += dx_.segment<3>(kW);
  x_.a += dx_.segment<3>(kA);
  for (int i = 0; i < n_; ++i) {
    const int o = kBody + 6 * i;
    mp_[i] += dx_.segment<3>(o);
    mq_[i] = (mq_[i] * so3::exp(dx_.segment<3>(o + 3))).normalized();
  }
  // The blocks of M: C = -[d]x R_old for the world vectors (p, v, a, then the markers'
  // positions), E = Exp(-dtheta) for the rotations.
  const auto couple = [&](int off) { return Matrix3d(-so3::skew(dx_.segment<3>(off)) * R_old); };
  const auto rotate = [&](int off) {
    return Matrix3d(so3::exp(-dx_.segment<3>(off)).toRotationMatrix());
  };
  const Matrix3d Eb = rotate(kTheta);
  for (int i = 0; i < n_; ++i) {
    const int o = kBody + 6 * i;
    reset_C_[i] = couple(o);
    reset_E_[i] = rotate(o + 3);
  }
  auto G = PHt_.topLeftCorner(N, M);
  auto K = K_.topLeftCorner(N, M);
  auto Z1 = Z1_.topLeftCorner(N, Z);
  auto Z2 = Z2_.topLeftCorner(N, Z);
  // X <- D X on the rows of an N x k block (k <= 12).
  const auto rotate_rows = [&](auto X) {
    Eigen::Matrix<double, 3, Eigen::Dynamic, 0, 3, 12> t(3, X.cols());
    t.noalias() = Eb * X.template middleRows<3>(kTheta);
    X.template middleRows<3>(kTheta) = t;
    for (int i = 0; i < n_; ++i) {
      const int o = kBody + 6 * i + 3;
      t.noalias() = reset_E_[i] * X.template middleRows<3>(o);
      X.template middleRows<3>(o) = t;
    }
  };
  // Z1 = [D G, W, U]; A e_theta = P e_theta - K G_theta^T (before D: A_tt is its theta rows).
  Z1.leftCols(M) = G;
  auto W = Z1.template middleCols<3>(M);
  W = P_.block(0, kTheta, N, 3);
  W.noalias() -= K * G.template middleRows<3>(kTheta).transpose();
  Matrix3d Att = W.template middleRows<3>(kTheta);
  Att = 0.5 * (Att + Att.transpose()).eval();
  rotate_rows(Z1.leftCols(M + 3));
  auto U = Z1.template rightCols<3>();
  U.setZero();
  U.template middleRows<3>(kP) = couple(kP);
  U.template middleRows<3>(kV) = couple(kV);
  U.template middleRows<3>(kA) = couple(kA);
  for (int i = 0; i < n_; ++i) U.template middleRows<3>(kBody + 6 * i) = reset_C_[i];
  // Z2 = [-D G S^-1, U, W + U A_tt]; D G S^-1 = D K.
  Z2.leftCols(M) = K;
  rotate_rows(Z2.leftCols(M));
  Z2.leftCols(M) *= -1.0;
  Z2.template middleCols<3>(M) = U;
  Z2.template rightCols<3>() = W;
  Z2.template rightCols<3>().noalias() += U * Att;

  // Upper triangle of D P D^T, 3 columns at a time (N = 15 + 6 n: a group is a rotation block or
  // one vector's, its columns contiguous): the group's own rotation, then those of the rotation
  // rows above it. A group reads only its own columns, on or above its diagonal block.
  const auto rotation = [&](int o) -> const Matrix3d* {
    if (o == kTheta) return &Eb;
    if (o >= kBody && (o - kBody) % 6 == 3) return &reset_E_[(o - kBody) / 6];
    return nullptr;
  };
  for (int c = 0; c < N; c += 3) {
    auto X = P_.template middleCols<3>(c).topRows(c + 3);
    if (const Matrix3d* E = rotation(c)) {
      auto T = cols3_.topRows(c + 3);
      T.noalias() = X * E->transpose();
      X = T;
    }
    for (int r = kTheta; r <= c; r = r == kTheta ? kBody + 3 : r + 6) {
      const Matrix3d B = *rotation(r) * X.template middleRows<3>(r);
      X.template middleRows<3>(r) = B;
    }
  }
  P_.topLeftCorner(N, N).template triangularView<Eigen::Upper>() += Z1 * Z2.transpose();
  // Lower triangle from the upper one, 3 rows at a time (3 entries per column touched, not 1),
  // and the variance floor.
  const double vfloor = settings_.variance_floor;
  for (int c = 0; c < N; c += 3) {
    for (int j = 0; j < 3; ++j) {
      for (int i = 0; i < j; ++i) P_(c + j, c + i) = P_(c + i, c + j);
      if (P_(c + j, c + j) < vfloor) P_(c + j, c + j) = vfloor;
    }
    P_.block(c, 0, 3, c) = P_.template middleCols<3>(c).topRows(c).transpose();
  }
}

template <int M>
EskfStatus Eskf::gate_innovation(Eigen::Matrix<double, M, M>& S,
                                 const Eigen::Matrix<double, M, 1>& r, double gate, double* nis_out,
                                 Eigen::Matrix<double, M, M>& Sinv) {
  using MatM = Eigen::Matrix<double, M, M>;
  S = 0.5 * (S + S.transpose()).eval();
  Eigen::LLT<MatM> llt(S);
  if (llt.info() != Eigen::Success || !S.allFinite()) {
    ++stats_.invalid;
    return EskfStatus::RejectedInvalid;
  }
  const double nis = r.dot(llt.solve(r));
  *nis_out = nis;
  if (!(nis <= gate)) return EskfStatus::RejectedGate;
  Sinv = llt.solve(MatM::Identity());
  return EskfStatus::Accepted;
}

template <int M>
EskfStatus Eskf::kalman_update(const Eigen::Matrix<double, M, 1>& r,
                               const Eigen::Matrix<double, M, M>& R, const int* offsets,
                               const Eigen::Matrix<double, M, 3>* blocks, int nblocks, double gate,
                               double* nis_out) {
  using MatM = Eigen::Matrix<double, M, M>;
  const int N = dim();
  auto PHt = PHt_.topLeftCorner(N, M);
  auto K = K_.topLeftCorner(N, M);
  // P H^T with H sparse: M x 3 blocks at the given columns.
  PHt.noalias() = P_.block(0, offsets[0], N, 3) * blocks[0].transpose();
  for (int k = 1; k < nblocks; ++k)
    PHt.noalias() += P_.block(0, offsets[k], N, 3) * blocks[k].transpose();
  MatM S = R;
  for (int k = 0; k < nblocks; ++k) S.noalias() += blocks[k] * PHt.middleRows(offsets[k], 3);
  MatM Sinv;
  const EskfStatus st = gate_innovation<M>(S, r, gate, nis_out, Sinv);
  if (st != EskfStatus::Accepted) return st;
  K.noalias() = PHt * Sinv;
  dx_.head(N).noalias() = K * r;
  // P <- M (P - K S K^T) M^T, exactly symmetric, with the floors.
  inject<M>(N);
  return EskfStatus::Accepted;
}

// ---------------------------------------------------------------------------------------------
// Deferred marker blocks (defer_marker_blocks)
//
// With H on body columns only, the update and the reset act on the marker blocks through the
// body block alone: P_bb stays exact and current, and everything the marker side needs is
// carried in body-sized terms since the last flush (time 0), so that
//   P_bm = Phi P_bm0 Delta^T + Y,
//   P_mm = Delta (P_mm0 - P_bm0^T Gamma P_bm0 + P_mb0 Psi + Psi^T P_bm0) Delta^T.
// Prediction (F on the body): Phi <- F Phi, Y <- F Y. Update (K_b = P_bb H^T S^-1):
// Gamma += (H Phi)^T S^-1 H Phi and Psi -= (H Phi)^T S^-1 H Y (the downdate
// P_mb H^T S^-1 H P_bm), then Phi, Y <- (I - K_b H) Phi, Y. The reset M = [M_bb 0; C E_theta D]
// (see inject): Phi, Y <- M_bb Phi, M_bb Y; Delta <- D Delta (D: Exp(-dtheta_i), which commutes
// with the downdates, each of the form Delta (...) Delta^T); and the marker positions' coupling
// C_i = -[dp_i]x R_old to the body rotation: Y += M_bb A_bb E_theta^T C^T on P_bm and
// Psi += (E_theta Phi)^T C^T on P_mm (its term against P_bm0). Y and Psi have the position
// columns only (D is I there). The marker process noise goes on P_mm0 at once (it commutes).
// Left out: the terms second order in the IMU updates' marker corrections d (C A_tt C^T,
// C E_theta Y, Y^T H^T S^-1 H Y; O(n^2) each): ~1e-12 of sqrt(P_ii P_jj) per frame at |d| ~ 1e-6,
// and an update with a larger |d| takes the direct path (defer_max_correction). The marker
// means are corrected at each update, exactly: dx_m = P_mb H^T S^-1 r.

void Eskf::clear_deferred() const {
  pending_ = pending_updates_ = false;
  Phi_.setIdentity();
  Gamma_.setZero();
  Y_.setZero();
  Psi_.setZero();
  std::fill(Delta_.begin(), Delta_.end(), Matrix3d::Identity());
}

template <int M>
EskfStatus Eskf::body_update(const Eigen::Matrix<double, M, 1>& r,
                             const Eigen::Matrix<double, M, M>& R, const int* offsets,
                             const Eigen::Matrix<double, M, 3>* blocks, int nblocks, double gate,
                             double* nis_out) {
  // Fixed sizes and coefficient-based products throughout (GEMM's packing dominates at 15 x 3).
  using MatM = Eigen::Matrix<double, M, M>;
  using MatM15 = Eigen::Matrix<double, M, kBody>;
  using Mat15M = Eigen::Matrix<double, kBody, M>;
  using Vector15d = Eigen::Matrix<double, kBody, 1>;
  using Mat15x3 = Eigen::Matrix<double, kBody, 3>;
  // H X for a 15-row X, H's blocks only.
  const auto H = [&](const auto& X) {
    using XT = std::decay_t<decltype(X)>;
    Eigen::Matrix<double, M, XT::ColsAtCompileTime> HX =
        blocks[0].lazyProduct(X.template middleRows<3>(offsets[0]));
    for (int k = 1; k < nblocks; ++k)
      HX.noalias() += blocks[k].lazyProduct(X.template middleRows<3>(offsets[k]));
    return HX;
  };
  const Matrix15d Pbb = P_.topLeftCorner<kBody, kBody>();
  const Mat15M PHt = H(Pbb).transpose();  // P_bb symmetric
  MatM S = R + H(PHt);
  MatM Sinv;
  const EskfStatus st = gate_innovation<M>(S, r, gate, nis_out, Sinv);
  if (st != EskfStatus::Accepted) return st;
  const Mat15M K = PHt.lazyProduct(Sinv);
  const Vector15d dxb = K * r;
  const int n = n_, m = 6 * n;
  MatM15 HPhi;
  if (n > 0) {
    // Marker corrections P_mb H^T S^-1 r = Delta P_mb0 g + Y^T H^T S^-1 r, g = (H Phi)^T S^-1 r.
    const Eigen::Matrix<double, M, 1> s = Sinv * r;
    HPhi = H(Phi_);
    const Vector15d g = HPhi.transpose() * s;
    dx_.segment(kBody, m).noalias() = P_.block(0, kBody, kBody, m).transpose() * g;
    for (int i = 0; i < n; ++i) {
      const int o = kBody + 6 * i;
      auto HYi = HY_.template middleCols<3>(3 * i);
      HYi = H(Y_.template middleCols<3>(3 * i));
      dx_.template segment<3>(o).noalias() += HYi.transpose() * s;
      dx_.template segment<3>(o + 3) = Delta_[i] * dx_.template segment<3>(o + 3);
    }
    // The left-out terms are O(|d|^2): large corrections (the first samples after a camera
    // frame, a lock-out recovery) take the direct path.
    if (dx_.segment(kBody, m).cwiseAbs().maxCoeff() > settings_.defer_max_correction) {
      flush();
      ++stats_.imu_updates_direct;
      return kalman_update<M>(r, R, offsets, blocks, nblocks, gate, nis_out);
    }
    ++stats_.imu_updates_deferred;
    // The downdate of P_mm, then (I - K_b H) on P_bm's body factors.
    const MatM15 SHPhi = Sinv.lazyProduct(HPhi);
    Gamma_.noalias() += HPhi.transpose().lazyProduct(SHPhi);
    for (int i = 0; i < n; ++i) {
      const auto HYi = HY_.template middleCols<3>(3 * i);
      Psi_.template middleCols<3>(3 * i).noalias() -= SHPhi.transpose().lazyProduct(HYi);
      Y_.template middleCols<3>(3 * i).noalias() -= K.lazyProduct(HYi);
    }
    Phi_.noalias() -= K.lazyProduct(HPhi);
  }
  Matrix15d A = Pbb;
  A.noalias() -= K.lazyProduct(PHt.transpose());
  // Injection (as inject) and the reset's body block M_bb: theta rows Exp(-dtheta), the world
  // vectors' rows p, v, a get -[d_k]x R_old times the theta rows.
  const Matrix3d R_old = x_.q.toRotationMatrix();
  const Vector3d dth = dxb.template segment<3>(kTheta);
  x_.p += dxb.template segment<3>(kP);
  x_.q = (x_.q * so3::exp(dth)).normalized();
  x_.v += dxb.template segment<3>(kV);
  x_.w += dxb.template segment<3>(kW);
  x_.a += dxb.template segment<3>(kA);
  const Matrix3d Eb = so3::exp(-dth).toRotationMatrix();
  const Matrix3d Cp = -so3::skew(dxb.template segment<3>(kP)) * R_old;
  const Matrix3d Cv = -so3::skew(dxb.template segment<3>(kV)) * R_old;
  const Matrix3d Ca = -so3::skew(dxb.template segment<3>(kA)) * R_old;
  const auto reset_rows = [&](auto&& X) {
    using XT = std::decay_t<decltype(X)>;
    const Eigen::Matrix<double, 3, XT::ColsAtCompileTime> t = X.template middleRows<3>(kTheta);
    X.template middleRows<3>(kP).noalias() += Cp.lazyProduct(t);
    X.template middleRows<3>(kV).noalias() += Cv.lazyProduct(t);
    X.template middleRows<3>(kA).noalias() += Ca.lazyProduct(t);
    X.template middleRows<3>(kTheta).noalias() = Eb.lazyProduct(t);
  };
  if (n > 0) {
    // The markers' reset: means, Delta, and the position coupling C_i (before M_bb on Phi).
    Mat15x3 MAEt = A.template middleCols<3>(kTheta);  // A_bb E_theta^T, then M_bb times it
    reset_rows(MAEt);
    const Eigen::Matrix<double, 3, kBody> PhiT = Phi_.template middleRows<3>(kTheta);
    for (int i = 0; i < n; ++i) {
      const int o = kBody + 6 * i;
      const Matrix3d Ct = (-so3::skew(dx_.template segment<3>(o)) * R_old).transpose();
      mp_[i] += dx_.template segment<3>(o);
      const Quaterniond e = so3::exp(dx_.template segment<3>(o + 3));
      mq_[i] = (mq_[i] * e).normalized();
      Delta_[i] = e.toRotationMatrix().transpose() * Delta_[i];  // Exp(-dtheta_i) Delta_i
      Psi_.template middleCols<3>(3 * i).noalias() += PhiT.transpose().lazyProduct(Ct);
      auto Yi = Y_.template middleCols<3>(3 * i);
      reset_rows(Yi);
      Yi.noalias() += MAEt.lazyProduct(Ct);
    }
    reset_rows(Phi_);
    pending_ = pending_updates_ = true;
  }
  // P_bb <- M_bb A M_bb^T = (M_bb (M_bb A)^T)^T, symmetric, with the floor.
  reset_rows(A);
  Matrix15d B = A.transpose();
  reset_rows(B);
  A = 0.5 * (B + B.transpose());
  for (int j = 0; j < kBody; ++j) A(j, j) = std::max(A(j, j), settings_.variance_floor);
  P_.topLeftCorner<kBody, kBody>() = A;
  return EskfStatus::Accepted;
}

void Eskf::marker_blocks(int s, Eigen::Matrix<double, 15, 6>* Pbi, Matrix6d* Pii) const {
  const int o = kBody + 6 * s;
  if (!pending_) {
    if (Pbi) *Pbi = P_.block<kBody, 6>(0, o);
    if (Pii) *Pii = P_.block<6, 6>(o, o);
    return;
  }
  const Eigen::Matrix<double, 15, 6> P0 = P_.block<kBody, 6>(0, o);
  const Matrix3d& D = Delta_[s];
  if (Pbi) {
    Pbi->noalias() = Phi_ * P0;
    Pbi->leftCols<3>() += Y_.middleCols<3>(3 * s);
    Pbi->rightCols<3>() = Pbi->rightCols<3>() * D.transpose();
  }
  if (Pii) {
    Matrix6d X = P_.block<6, 6>(o, o);
    X.noalias() -= P0.transpose() * (Gamma_ * P0);
    const Eigen::Matrix<double, 6, 3> T = P0.transpose() * Psi_.middleCols<3>(3 * s);
    X.leftCols<3>() += T;
    X.topRows<3>() += T.transpose();
    X.bottomRows<3>() = D * X.bottomRows<3>();
    X.rightCols<3>() = X.rightCols<3>() * D.transpose();
    *Pii = 0.5 * (X + X.transpose());
  }
}

// Applies the deferred terms (see above): O(15 (6 n)^2), once per camera frame.
void Eskf::flush() const {
  if (!pending_) return;
  const int n = n_, m = 6 * n, N = dim();
  if (n == 0) {
    clear_deferred();
    return;
  }
  auto Pbm0 = P_.block(0, kBody, kBody, m);
  auto V = cross_.leftCols(m);
  if (!pending_updates_) {  // predictions only: P_bm = Phi P_bm0
    V.noalias() = Phi_ * Pbm0;
    Pbm0 = V;
    P_.block(kBody, 0, m, kBody) = V.transpose();
    Phi_.setIdentity();
    pending_ = false;
    return;
  }
  // P_mm0 - P_bm0^T Gamma P_bm0 + P_mb0 Psi + Psi^T P_bm0 = P_mm0 + P_mb0 V + V^T P_bm0 with
  // V = -Gamma P_bm0 / 2 + Psi: one rank-30 product, upper triangle.
  V.noalias() = -0.5 * Gamma_ * Pbm0;
  for (int i = 0; i < n; ++i) V.middleCols<3>(6 * i) += Psi_.middleCols<3>(3 * i);
  auto Z1 = Zf1_.topRows(m);
  auto Z2 = Zf2_.topRows(m);
  Z1.leftCols<15>() = Pbm0.transpose();
  Z1.rightCols<15>() = V.transpose();
  Z2.leftCols<15>() = V.transpose();
  Z2.rightCols<15>() = Pbm0.transpose();
  P_.block(kBody, kBody, m, m).triangularView<Eigen::Upper>() += Z1 * Z2.transpose();
  V.noalias() = Phi_ * Pbm0;
  for (int i = 0; i < n; ++i) V.middleCols<3>(6 * i) += Y_.middleCols<3>(3 * i);
  Pbm0 = V;
  // Delta on the markers' rotation rows and columns, upper triangle (as in inject).
  for (int c = kBody; c < N; c += 3) {
    auto X = P_.middleCols<3>(c).topRows(c + 3);
    if ((c - kBody) % 6 == 3) {
      auto T = cols3_.topRows(c + 3);
      T.noalias() = X * Delta_[(c - kBody) / 6].transpose();
      X = T;
    }
    for (int r = kBody + 3; r <= c; r += 6) {
      const Matrix3d B = Delta_[(r - kBody) / 6] * X.middleRows<3>(r);
      X.middleRows<3>(r) = B;
    }
  }
  // Lower triangle from the upper one, the variance floor on the markers.
  const double vfloor = settings_.variance_floor;
  for (int c = kBody; c < N; c += 3) {
    for (int j = 0; j < 3; ++j) {
      for (int i = 0; i < j; ++i) P_(c + j, c + i) = P_(c + i, c + j);
      if (P_(c + j, c + j) < vfloor) P_(c + j, c + j) = vfloor;
    }
    P_.block(c, 0, 3, c) = P_.middleCols<3>(c).topRows(c).transpose();
  }
  clear_deferred();
}

EskfStatus Eskf::update_gyro(double t, const Vector3d& w_meas) {
  EskfStatus st = check_time(t);
  if (st != EskfStatus::Accepted) return st;
  if (!w_meas.allFinite()) {
    ++stats_.nonfinite;
    return EskfStatus::RejectedNonFinite;
  }
  predict(t);
  const auto t0 = Clock::now();
  const Vector3d r = w_meas - x_.w;
  const Matrix3d R = settings_.gyro_noise * settings_.gyro_noise * Matrix3d::Identity();
  const int off[1] = {kW};
  const Matrix3d blk[1] = {Matrix3d::Identity()};
  const auto fuse = [&](double gate) {
    return settings_.defer_marker_blocks
               ? body_update<3>(r, R, off, blk, 1, gate, &stats_.last_nis_gyro)
               : kalman_update<3>(r, R, off, blk, 1, gate, &stats_.last_nis_gyro);
  };
  st = fuse(settings_.gate_gyro);
  if (st == EskfStatus::RejectedGate && ++gyro_lockout_ >= settings_.imu_lockout_samples) {
    P_.block<3, 3>(kW, kW) += r * r.transpose();
    st = fuse(std::numeric_limits<double>::infinity());
    ++stats_.gyro_recoveries;
  }
  if (st == EskfStatus::Accepted) {
    ++stats_.gyro_accepted;
    gyro_lockout_ = 0;
  }
  if (st == EskfStatus::RejectedGate) ++stats_.gyro_rejected;
  stats_.last_update_us = elapsed_us(t0);
  stats_.total_update_us += stats_.last_update_us;
  return st;
}

void Eskf::process_imu_batch(
    const Eigen::Ref<const Eigen::VectorXd>& t,
    const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& gyro,
    const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& accel,
    EskfStatus* status_out) {
  if (gyro.rows() != t.size() || accel.rows() != t.size())
    throw std::invalid_argument("Eskf::process_imu_batch: t, gyro and accel need the same rows");
  for (Eigen::Index i = 0; i < t.size(); ++i) {
    const EskfStatus sg = update_gyro(t[i], gyro.row(i).transpose());
    const EskfStatus sa = update_accel(t[i], accel.row(i).transpose());
    if (status_out != nullptr) {
      status_out[2 * i] = sg;
      status_out[2 * i + 1] = sa;
    }
  }
}

EskfStatus Eskf::update_accel(double t, const Vector3d& f_meas) {
  EskfStatus st = check_time(t);
  if (st != EskfStatus::Accepted) return st;
  if (!f_meas.allFinite()) {
    ++stats_.nonfinite;
    return EskfStatus::RejectedNonFinite;
  }
  predict(t);
  const auto t0 = Clock::now();
  Eigen::Matrix<double, 3, 15> H;
  const Vector3d r = f_meas - accel_model(x_, settings_.gravity, &H);
  const Matrix3d R = settings_.accel_noise * settings_.accel_noise * Matrix3d::Identity();
  const int off[2] = {kTheta, kA};
  const Matrix3d blk[2] = {H.block<3, 3>(0, kTheta), H.block<3, 3>(0, kA)};
  const auto fuse = [&](double gate) {
    return settings_.defer_marker_blocks
               ? body_update<3>(r, R, off, blk, 2, gate, &stats_.last_nis_accel)
               : kalman_update<3>(r, R, off, blk, 2, gate, &stats_.last_nis_accel);
  };
  st = fuse(settings_.gate_accel);
  if (st == EskfStatus::RejectedGate && ++accel_lockout_ >= settings_.imu_lockout_samples) {
    const Vector3d da = blk[1].inverse() * r;  // the acceleration change that explains r
    P_.block<3, 3>(kA, kA) += da * da.transpose();
    st = fuse(std::numeric_limits<double>::infinity());
    ++stats_.accel_recoveries;
  }
  if (st == EskfStatus::Accepted) {
    ++stats_.accel_accepted;
    accel_lockout_ = 0;
  }
  if (st == EskfStatus::RejectedGate) ++stats_.accel_rejected;
  stats_.last_update_us = elapsed_us(t0);
  stats_.total_update_us += stats_.last_update_us;
  return st;
}

int Eskf::slot_of(int id) const {
  for (int i = 0; i < n_; ++i)
    if (ids_[i] == id) return i;
  return -1;
}

void Eskf::augment(int id, double t, const Vector3d& p_B, const Quaterniond& q_B,
                   const Matrix6d& cov) {
  const int N = dim();
  const int s = n_;
  const int o = N;
  const Matrix3d R = x_.q.toRotationMatrix();
  Matrix6d Jx, Jn;
  marker_jacobians(R, p_B, q_B, Jx, Jn);
  // New rows: Jx P[body p,theta; :]. Written column-wise into the new block rows and columns.
  for (int c = 0; c < N; c += 1) {
    const Vector6d col = Jx * P_.block<6, 1>(0, c);
    P_.block<6, 1>(o, c) = col;
    P_.block<1, 6>(c, o) = col.transpose();
  }
  const Matrix6d Pii = Jx * P_.block<6, 6>(0, o) + Jn * cov * Jn.transpose();
  P_.block<6, 6>(o, o) = 0.5 * (Pii + Pii.transpose());
  ids_[s] = id;
  mp_[s] = x_.p + R * p_B;
  mq_[s] = (x_.q * q_B).normalized();
  t_seen_[s] = t;
  ++n_;
}

void Eskf::reinitialize(int s, double t, const Vector3d& p_B, const Quaterniond& q_B,
                        const Matrix6d& cov) {
  const int N = dim();
  const int o = kBody + 6 * s;
  const Matrix3d R = x_.q.toRotationMatrix();
  Matrix6d Jx, Jn;
  marker_jacobians(R, p_B, q_B, Jx, Jn);
  // The old estimate is forgotten: cross terms only through the body, as for a new marker.
  for (int c = 0; c < N; ++c) {
    if (c >= o && c < o + 6) continue;
    const Vector6d col = Jx * P_.block<6, 1>(0, c);
    P_.block<6, 1>(o, c) = col;
    P_.block<1, 6>(c, o) = col.transpose();
  }
  const Matrix6d Pii = Jx * P_.block<6, 6>(0, 0) * Jx.transpose() + Jn * cov * Jn.transpose();
  P_.block<6, 6>(o, o) = 0.5 * (Pii + Pii.transpose());
  mp_[s] = x_.p + R * p_B;
  mq_[s] = (x_.q * q_B).normalized();
  t_seen_[s] = t;
}

void Eskf::inflate(int s, double w, const Vector6d& d) {
  const int o = kBody + 6 * s;
  P_.block<6, 6>(o, o).noalias() += w * d * d.transpose();
}

// Body-frame marker pose to the world: p_W = p + R p_B, q_W = q (x) q_B, covariance with the
// Jacobians of augment() (body pose and measurement errors).
void Eskf::to_world(const Vector3d& p_B, const Quaterniond& q_B, const Matrix6d& cov,
                    Vector3d& p_W, Quaterniond& q_W, Matrix6d& cov_W) const {
  const Matrix3d R = x_.q.toRotationMatrix();
  Matrix6d Jx, Jn;
  marker_jacobians(R, p_B, q_B, Jx, Jn);
  p_W = x_.p + R * p_B;
  q_W = (x_.q * q_B).normalized();
  cov_W = Jx * P_.block<6, 6>(0, 0) * Jx.transpose() + Jn * cov * Jn.transpose();
}

void Eskf::make_sighting(const Vector3d& p_B, const Quaterniond& q_B, const Matrix6d& cov,
                         const MarkerAlternative* alt, Sighting& s) const {
  s.n = alt ? 2 : 1;
  const double w = alt ? std::clamp(alt->corner_weight, 0.0, 1.0) : 0.0;
  to_world(p_B, q_B, alt ? alt->cov_chosen : cov, s.p[0], s.q[0], s.cov[0]);
  s.log_w[0] = std::log(std::max(1.0 - w, 1e-300));
  if (alt) {
    to_world(alt->p_B, so3::quat(alt->q_B_wxyz).normalized(), alt->cov, s.p[1], s.q[1], s.cov[1]);
    s.log_w[1] = std::log(std::max(w, 1e-300));
  }
}

void Eskf::seed(Tracker& tr, const Sighting& s) {
  for (int k = 0; k < 2; ++k) {
    Hypothesis& h = tr.h[k];
    h.alive = k < s.n;
    tr.agreed[k] = h.alive ? 1 : 0;
    if (!h.alive) continue;
    h.p = s.p[k];
    h.q = s.q[k];
    h.cov = s.cov[k];
    h.log_w = s.log_w[k];
  }
}

// Each hypothesis takes the sighting's mode that explains it best: its score gains the mode's
// corner log-weight plus the log density of the world-frame difference (the true mode stays put,
// the mirror swings with the viewpoint); a difference within gate_marker is fused into it.
void Eskf::track(Tracker& tr, const Sighting& s, int match[2]) const {
  for (int k = 0; k < 2; ++k) {
    match[k] = -1;
    Hypothesis& h = tr.h[k];
    if (!h.alive) continue;
    double best = -std::numeric_limits<double>::infinity(), best_d2 = 0.0;
    int bj = -1;
    Vector6d br = Vector6d::Zero();
    Matrix6d bS = Matrix6d::Identity();
    for (int j = 0; j < s.n; ++j) {
      Vector6d r;
      r.head<3>() = s.p[j] - h.p;
      r.tail<3>() = so3::log(h.q.conjugate() * s.q[j]);
      const Matrix6d S = h.cov + s.cov[j];
      const Eigen::LLT<Matrix6d> llt(S);
      if (llt.info() != Eigen::Success) continue;
      const double d2 = r.dot(llt.solve(r));
      const double logdet = 2.0 * llt.matrixLLT().diagonal().array().log().sum();
      const double score = s.log_w[j] - 0.5 * d2 - 0.5 * logdet;
      if (score > best) {
        best = score;
        best_d2 = d2;
        bj = j;
        br = r;
        bS = S;
      }
    }
    if (bj < 0) continue;
    h.log_w += best;
    if (!(best_d2 <= settings_.gate_marker)) continue;
    match[k] = bj;
    ++tr.agreed[k];
    const Matrix6d K = h.cov * bS.inverse();
    const Vector6d dx = K * br;
    h.p += dx.head<3>();
    h.q = (h.q * so3::exp(dx.tail<3>())).normalized();
    const Matrix6d C = (Matrix6d::Identity() - K) * h.cov;
    h.cov = 0.5 * (C + C.transpose());
  }
  const double m = std::max(tr.h[0].alive ? tr.h[0].log_w : -1e300,
                            tr.h[1].alive ? tr.h[1].log_w : -1e300);
  for (Hypothesis& h : tr.h)
    if (h.alive) h.log_w -= m;
}

double Eskf::rival_weight(const Tracker& tr, int k) const {
  const Hypothesis &a = tr.h[k], &b = tr.h[1 - k];
  if (!b.alive) return 0.0;
  Vector6d r;
  r.head<3>() = b.p - a.p;
  r.tail<3>() = so3::log(a.q.conjugate() * b.q);
  const Matrix6d S = a.cov + b.cov;
  const Eigen::LLT<Matrix6d> llt(S);
  if (llt.info() == Eigen::Success && r.dot(llt.solve(r)) <= settings_.gate_marker)
    return 0.0;  // the two hypotheses agree: nothing left to resolve
  return 1.0 / (1.0 + std::exp(std::min(a.log_w - b.log_w, 700.0)));
}

// A new id: hypotheses over its confirmation sightings, mapped when one of them agreed with every
// sighting (see the top of eskf.hpp).
EskfStatus Eskf::new_marker(double t, int id, const Vector3d& p_B, const Quaterniond& q_B,
                            const Matrix6d& cov, const MarkerAlternative* alt) {
  Sighting sg;
  make_sighting(p_B, q_B, cov, alt, sg);
  const int need = settings_.marker_confirmations;
  const double window = settings_.marker_confirmation_window;
  Candidate* c = nullptr;
  for (Candidate& k : candidates_)
    if (k.id == id) c = &k;
  if (c && t - c->t_first > window) c->id = -1;  // expired
  int match[2] = {0, 1};
  if (!c || c->id != id) {
    // A free or expired entry, else the oldest.
    c = &candidates_[0];
    for (Candidate& k : candidates_) {
      const bool free = k.id < 0 || t - k.t_first > window;
      if (free || k.t_first < c->t_first) c = &k;
      if (free) break;
    }
    c->id = id;
    c->t_first = c->t_last = t;
    c->count = 1;
    seed(c->tracker, sg);
  } else {
    if (!(t > c->t_last + kTimeEps)) return EskfStatus::Pending;  // same frame again
    Tracker tr = c->tracker;
    track(tr, sg, match);
    if (match[0] < 0 && match[1] < 0) {
      // No hypothesis agrees with this sighting: start again from it (a ghost or a wrong id).
      c->t_first = c->t_last = t;
      c->count = 1;
      seed(c->tracker, sg);
      ++stats_.candidates_restarted;
      return EskfStatus::Pending;
    }
    c->tracker = tr;
    ++c->count;
    c->t_last = t;
  }
  if (c->count < need) return EskfStatus::Pending;
  // The best hypothesis that agreed with every sighting.
  const Tracker& tr = c->tracker;
  int k = -1;
  for (int i = 0; i < 2; ++i)
    if (tr.h[i].alive && tr.agreed[i] == c->count && match[i] >= 0 &&
        (k < 0 || tr.h[i].log_w > tr.h[k].log_w))
      k = i;
  if (k < 0) return EskfStatus::Pending;
  const int j = match[k];
  const bool mode0 = j == 0 || !alt;
  const Vector3d pj = mode0 ? p_B : alt->p_B;
  const Quaterniond qj = mode0 ? q_B : so3::quat(alt->q_B_wxyz).normalized();
  const Matrix6d& Cj = mode0 ? (alt ? alt->cov_chosen : cov) : alt->cov;
  const int slot = n_;
  augment(id, t, pj, qj, Cj);
  tracking_[slot] = 0;
  mirror_rejections_[slot] = 0;
  const double w_rival = rival_weight(tr, k);
  if (w_rival > settings_.marker_hypothesis_resolved) {
    // Still ambiguous: map on position, orientation inflated by the two-hypothesis moment.
    const Hypothesis &a = tr.h[k], &b = tr.h[1 - k];
    Vector6d d;
    d.head<3>() = b.p - a.p;
    d.tail<3>() = so3::log(a.q.conjugate() * b.q);
    inflate(slot, w_rival, d);
    Tracker& mine = trackers_[slot];
    mine.h[0] = a;
    mine.h[1] = b;
    mine.agreed[0] = tr.agreed[k];
    mine.agreed[1] = tr.agreed[1 - k];
    tracking_[slot] = 1;
    ++stats_.markers_ambiguous;
  }
  c->id = -1;
  ++stats_.markers_initialized;
  return EskfStatus::Initialized;
}

// S = H P H^T of marker slot s's pose in the body frame (paper eq. 12), with the prediction.
static void marker_innovation_cov(const Eigen::MatrixXd& P, int o,
                                  const Eigen::Matrix<double, 6, 12>& H, Matrix6d& S) {
  const int off[4] = {Eskf::kP, Eskf::kTheta, o, o + 3};
  Eigen::Matrix<double, 12, 12> Ps;
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b) Ps.block<3, 3>(3 * a, 3 * b) = P.block<3, 3>(off[a], off[b]);
  S.noalias() = H * Ps * H.transpose();
  S = 0.5 * (S + S.transpose()).eval();
}

bool Eskf::predict_marker(int id, MarkerPrediction& out) const {
  const int slot = slot_of(id);
  if (slot < 0 || !initialized_) return false;
  Eigen::Matrix<double, 6, 12> H;
  marker_model(x_.p, x_.q, mp_[slot], mq_[slot], out.p_B, out.q_B, &H);
  if (pending_) {  // the blocks it needs, without flushing the whole map
    Eigen::Matrix<double, 15, 6> Pbi;
    Matrix6d Pii;
    marker_blocks(slot, &Pbi, &Pii);
    Eigen::Matrix<double, 12, 12> Ps;
    Ps.topLeftCorner<6, 6>() = P_.topLeftCorner<6, 6>();
    Ps.topRightCorner<6, 6>() = Pbi.topRows<6>();
    Ps.bottomLeftCorner<6, 6>() = Pbi.topRows<6>().transpose();
    Ps.bottomRightCorner<6, 6>() = Pii;
    out.S.noalias() = H * Ps * H.transpose();
    out.S = 0.5 * (out.S + out.S.transpose()).eval();
  } else {
    marker_innovation_cov(P_, kBody + 6 * slot, H, out.S);
  }
  out.ambiguous = tracking_[slot] != 0;
  return true;
}

// A mapped marker whose orientation is not resolved: track both hypotheses, fuse the position.
EskfStatus Eskf::ambiguous_update(double t, int slot, const Vector3d& p_B, const Quaterniond& q_B,
                                  const Matrix6d& cov, const MarkerAlternative* alt) {
  Sighting sg;
  make_sighting(p_B, q_B, cov, alt, sg);
  Tracker tr = trackers_[slot];
  int match[2];
  track(tr, sg, match);
  if (match[0] >= 0 || match[1] >= 0) trackers_[slot] = tr;  // else an outlier: not scored
  const double thr = settings_.marker_hypothesis_resolved;
  const Tracker& T = trackers_[slot];
  if (rival_weight(T, 0) < thr) {
    tracking_[slot] = 0;  // resolved on the mapped hypothesis: full updates from now on
    ++stats_.markers_resolved;
    return EskfStatus::Accepted;  // caller goes on with the full update
  }
  if (rival_weight(T, 1) < thr && match[1] >= 0) {
    // Resolved on the other hypothesis: the marker is re-initialised on it.
    const bool mode0 = match[1] == 0 || !alt;
    const Vector3d pj = mode0 ? p_B : alt->p_B;
    const Quaterniond qj = mode0 ? q_B : so3::quat(alt->q_B_wxyz).normalized();
    reinitialize(slot, t, pj, qj, mode0 ? (alt ? alt->cov_chosen : cov) : alt->cov);
    tracking_[slot] = 0;
    mirror_rejections_[slot] = 0;
    ++stats_.markers_resolved;
    ++stats_.markers_flipped;
    return EskfStatus::Initialized;
  }
  // Position-only update (the rows of eq. 12 for h_p).
  Vector3d h_p;
  Quaterniond h_q;
  Eigen::Matrix<double, 6, 12> H;
  marker_model(x_.p, x_.q, mp_[slot], mq_[slot], h_p, h_q, &H);
  const Vector3d r = p_B - h_p;
  const Matrix3d R = cov.topLeftCorner<3, 3>();
  const int o = kBody + 6 * slot;
  const int off[3] = {kP, kTheta, o};
  const Eigen::Matrix<double, 3, 3> blk[3] = {H.block<3, 3>(0, 0), H.block<3, 3>(0, 3),
                                              H.block<3, 3>(0, 6)};
  double nis = 0.0;
  const EskfStatus st =
      kalman_update<3>(r, R, off, blk, 3, settings_.gate_marker_position, &nis);
  stats_.last_nis_marker = nis;
  if (st == EskfStatus::Accepted) ++stats_.marker_position_only;
  return st == EskfStatus::Accepted ? EskfStatus::Pending : st;  // Pending: fused, not full
}

EskfStatus Eskf::update_marker(double t, int id, const Vector3d& p_B,
                               const Eigen::Vector4d& q_B_wxyz, const Matrix6d& cov) {
  return update_marker(t, id, p_B, q_B_wxyz, cov, nullptr);
}

EskfStatus Eskf::update_marker(double t, int id, const Vector3d& p_B,
                               const Eigen::Vector4d& q_B_wxyz, const Matrix6d& cov,
                               const MarkerAlternative* alt) {
  EskfStatus st = check_time(t);
  if (st != EskfStatus::Accepted) return st;
  if (!p_B.allFinite() || !q_B_wxyz.allFinite() || !cov.allFinite()) {
    ++stats_.nonfinite;
    return EskfStatus::RejectedNonFinite;
  }
  const double qn = q_B_wxyz.norm();
  const Matrix6d C = 0.5 * (cov + cov.transpose());
  auto bad_cov = [](const Matrix6d& M) {
    return (M - M.transpose()).cwiseAbs().maxCoeff() >
               1e-9 * std::max(1.0, M.cwiseAbs().maxCoeff()) ||
           Eigen::LLT<Matrix6d>(0.5 * (M + M.transpose())).info() != Eigen::Success;
  };
  if (qn < 0.5 || qn > 1.5 || bad_cov(cov)) {
    ++stats_.invalid;
    return EskfStatus::RejectedInvalid;
  }
  if (alt) {
    const double an = alt->q_B_wxyz.norm();
    if (!alt->p_B.allFinite() || !alt->q_B_wxyz.allFinite() || !alt->cov.allFinite() ||
        !alt->cov_chosen.allFinite() || !std::isfinite(alt->weight) ||
        !std::isfinite(alt->corner_weight)) {
      ++stats_.nonfinite;
      return EskfStatus::RejectedNonFinite;
    }
    if (an < 0.5 || an > 1.5 || bad_cov(alt->cov) || bad_cov(alt->cov_chosen)) {
      ++stats_.invalid;
      return EskfStatus::RejectedInvalid;
    }
  }
  predict(t);
  flush();
  const auto t0 = Clock::now();
  const Quaterniond z_q = so3::quat(q_B_wxyz / qn);
  const int slot = slot_of(id);
  auto finish = [&](EskfStatus s) {
    stats_.last_update_us = elapsed_us(t0);
    stats_.total_update_us += stats_.last_update_us;
    return s;
  };
  if (slot < 0) {
    if (n_ >= capacity_) {
      ++stats_.markers_ignored;
      return EskfStatus::IgnoredCapacity;
    }
    st = new_marker(t, id, p_B, z_q, C, alt);
    if (st == EskfStatus::Pending) ++stats_.markers_unconfirmed;
    return finish(st);
  }
  if (tracking_[slot]) {
    st = ambiguous_update(t, slot, p_B, z_q, C, alt);
    if (st == EskfStatus::Pending || st == EskfStatus::Accepted) t_seen_[slot] = t;
    if (st == EskfStatus::Pending) {
      ++stats_.marker_accepted;
      return finish(EskfStatus::Accepted);
    }
    if (st == EskfStatus::RejectedGate) ++stats_.marker_rejected;
    if (st != EskfStatus::Accepted) return finish(st);
    // resolved on the mapped hypothesis: the full update below
  }
  Vector3d h_p;
  Quaterniond h_q;
  Eigen::Matrix<double, 6, 12> H;
  marker_model(x_.p, x_.q, mp_[slot], mq_[slot], h_p, h_q, &H);
  Vector6d r;
  r.head<3>() = p_B - h_p;
  r.tail<3>() = so3::log(h_q.conjugate() * z_q);  // paper eq. 11
  const int o = kBody + 6 * slot;
  const int off[4] = {kP, kTheta, o, o + 3};
  const Eigen::Matrix<double, 6, 3> blk[4] = {H.middleCols<3>(0), H.middleCols<3>(3),
                                              H.middleCols<3>(6), H.middleCols<3>(9)};
  Matrix6d S;  // predictive covariance before the update, for the recovery test
  marker_innovation_cov(P_, o, H, S);
  st = kalman_update<6>(r, C, off, blk, 4, settings_.gate_marker, &stats_.last_nis_marker);
  if (st == EskfStatus::Accepted) {
    ++stats_.marker_accepted;
    t_seen_[slot] = t;
    mirror_rejections_[slot] = 0;
  }
  if (st == EskfStatus::RejectedGate) {
    ++stats_.marker_rejected;
    // Recovery: the position innovation is consistent, the orientation is not (again and again):
    // the mapped orientation is lost, typically on the mirror mode (near one mode of the
    // observation and far from the other). Re-initialise on the far mode (else the chosen one)
    // and track both modes as for a new ambiguous marker.
    const Matrix6d& Cc = alt ? alt->cov_chosen : C;
    const Matrix3d Spp = S.topLeftCorner<3, 3>() + Cc.topLeftCorner<3, 3>();
    const Vector3d rp = r.head<3>();
    const bool pos_ok = rp.dot(Spp.ldlt().solve(rp)) <= settings_.gate_marker_position;
    if (pos_ok && ++mirror_rejections_[slot] >= settings_.marker_recovery_rejections) {
      bool far_chosen = true;
      Quaterniond a_q = z_q;
      if (alt) {
        a_q = so3::quat(alt->q_B_wxyz).normalized();
        const double ang_c = so3::log(h_q.conjugate() * z_q).norm();
        const double ang_a = so3::log(h_q.conjugate() * a_q).norm();
        const bool mirror = std::min(ang_c, ang_a) < 0.5 * std::max(ang_c, ang_a);
        far_chosen = !mirror || ang_c > ang_a;
      }
      const Vector3d pf = far_chosen || !alt ? p_B : alt->p_B;
      const Quaterniond qf = far_chosen ? z_q : a_q;
      const Matrix6d& Cf = far_chosen ? Cc : alt->cov;
      reinitialize(slot, t, pf, qf, Cf);
      mirror_rejections_[slot] = 0;
      ++stats_.markers_reinitialized;
      st = EskfStatus::Initialized;
      if (alt) {
        const Vector3d pn = far_chosen ? alt->p_B : p_B;
        const Quaterniond qn_ = far_chosen ? a_q : z_q;
        const Matrix6d& Cn = far_chosen ? alt->cov : Cc;
        Tracker& tr = trackers_[slot];
        to_world(pf, qf, Cf, tr.h[0].p, tr.h[0].q, tr.h[0].cov);
        to_world(pn, qn_, Cn, tr.h[1].p, tr.h[1].q, tr.h[1].cov);
        tr.h[0].log_w = tr.h[1].log_w = 0.0;
        tr.h[0].alive = tr.h[1].alive = true;
        tr.agreed[0] = tr.agreed[1] = 1;
        if (rival_weight(tr, 0) > 0.0) {
          Vector6d d;
          d.head<3>() = tr.h[1].p - tr.h[0].p;
          d.tail<3>() = so3::log(tr.h[0].q.conjugate() * tr.h[1].q);
          inflate(slot, 0.5, d);
          tracking_[slot] = 1;
        }
      }
    }
  }
  return finish(st);
}

// ---------------------------------------------------------------------------------------------
// Outputs

Vector13d Eskf::controller_state() const {
  Vector13d x;
  x.segment<3>(0) = x_.p;
  x.segment<4>(3) = so3::wxyz(x_.q);
  x.segment<3>(7) = x_.v;
  x.segment<3>(10) = x_.w;
  return x;
}

Matrix6d Eskf::marker_covariance(int slot) const {
  Matrix6d C;
  marker_blocks(slot, nullptr, &C);
  return C;
}

double Eskf::marker_trace(int slot) const {
  const double age = std::max(0.0, t_ - t_seen_[slot] - settings_.marker_visibility_grace);
  return marker_covariance(slot).trace() + 6.0 * settings_.marker_aging_noise * age;
}

EskfOutput Eskf::make_output() const {
  EskfOutput out;
  out.ids.setConstant(capacity_, -1);
  out.positions.setZero(3, capacity_);
  out.quaternions.setZero(4, capacity_);
  out.traces.setZero(capacity_);
  output(out);
  return out;
}

void Eskf::output(EskfOutput& out) const {
  out.t = t_;
  out.x = controller_state();
  out.acceleration = x_.a;
  out.P_body = covariance_body();
  out.num_markers = n_;
  for (int i = 0; i < n_ && i < out.ids.size(); ++i) {
    out.ids[i] = ids_[i];
    out.positions.col(i) = mp_[i];
    out.quaternions.col(i) = so3::wxyz(mq_[i]);
    out.traces[i] = marker_trace(i);
  }
}

}  // namespace pcnmpc
