// Generic multirotor (GTMR) model of paper Sec. II-A.
//
// State x = [p(3), q(4) Hamilton [w x y z], v(3) world, w(3) body, gamma(np)], size 13 + np.
// Input u = d gamma / dt (np). The model is immutable; PlatformData is the workspace.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <vector>

namespace pcnmpc {

using Eigen::Index;
using Eigen::Matrix3d;
using Eigen::MatrixXd;
using Eigen::Vector3d;
using Eigen::VectorXd;

struct CameraParams {
  Vector3d p_BC = Vector3d::Zero();      // camera origin in the body frame
  Matrix3d R_BC = Matrix3d::Identity();  // OpenCV camera frame in the body frame
  double fov_h = 1.5707963267948966;     // horizontal FoV, rad
  int width = 640;
  int height = 480;
  double pixel_noise = 1.0;  // sigma_c, px
  double rate = 60.0;        // Hz

  double tan_half_h() const;  // H of paper eq. 13
  double tan_half_v() const;  // V = H * height / width (square pixels)
  double focal_px() const;    // fx = fy = (width / 2) / H
};

struct PlatformParams {
  std::string name = "platform";
  double mass = 1.0;
  Matrix3d inertia = Matrix3d::Identity();
  double drag_coefficient = 0.0;  // c: reaction moment per newton of thrust, m
  Eigen::Matrix3Xd positions;     // r_i, body frame
  Eigen::Matrix3Xd directions;    // d_i, unit
  Eigen::VectorXd spins;          // s_i in {+1, -1}: +1 spins counter-clockwise about d_i
  double thrust_min = 0.0, thrust_max = 1.0;
  double rate_min = -1.0, rate_max = 1.0;
  double gravity = 9.81;
  CameraParams camera;
};

// Indices into the state vector.
struct StateIndex {
  static constexpr Index p = 0, q = 3, v = 7, w = 10, gamma = 13;
};

struct PlatformCheck {
  bool ok = false;
  std::string message;  // first failing check, empty when ok
  Index rank = 0;       // rank of [Gf; Gt]
};

class Platform;

// Workspace of one Platform: allocated once, reused by every call.
struct PlatformData {
  explicit PlatformData(const Platform& model);
  VectorXd k1, k2, k3, k4, xs;
  MatrixXd K1x, K2x, K3x, K4x, K1u, K2u, K3u, K4u, Jx, Ju;
  MatrixXd Phi;  // rk4_tangent on the dynamic-size path: J_next_x before the tangent map
};

class Platform {
 public:
  explicit Platform(const PlatformParams& params);

  const PlatformParams& params() const { return params_; }
  Index num_propellers() const { return np_; }
  Index nx() const { return 13 + np_; }
  Index nu() const { return np_; }
  const MatrixXd& Gf() const { return Gf_; }  // 3 x np
  const MatrixXd& Gt() const { return Gt_; }  // 3 x np, r_i x d_i - s_i c d_i
  const Matrix3d& inertia_inverse() const { return Jinv_; }

  // Continuous dynamics of paper eq. 2. The quaternion enters through the homogeneous quadratic
  // R(q) = (w^2 - |v|^2) I + 2 v v^T + 2 w [v]x, so the Jacobians are exact off the unit sphere
  // too.
  void dynamics(const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u,
                Eigen::Ref<VectorXd> xdot, MatrixXd* J_xdot_x = nullptr,
                MatrixXd* J_xdot_u = nullptr) const;

  // One explicit RK4 step of length dt with its exact sensitivities (no renormalisation inside).
  void rk4(PlatformData& data, const Eigen::Ref<const VectorXd>& x,
           const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
           MatrixXd* J_next_x = nullptr, MatrixXd* J_next_u = nullptr) const;
  // The same on dynamic sizes (the fallback for other np; rk4 uses fixed sizes for np 4, 6, 8).
  void rk4_generic(PlatformData& data, const Eigen::Ref<const VectorXd>& x,
                   const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
                   MatrixXd* J_next_x = nullptr, MatrixXd* J_next_u = nullptr) const;

  // One RK4 step with its sensitivities w.r.t. the local tangent of x (the QP's state, rti.hpp):
  // x = x_bar (+) dx, dx = [dp, dtheta, dv, dw, dgamma] with q = q_bar (x) Exp(dtheta), so
  // J_next_dx = J_next_x E, E = d (x_bar (+) dx) / d dx at 0 (quaternion rows 0.5 L(q) [0; I3]),
  // nx x (12 + np); J_next_u as in rk4. For np 4, 6, 8 only the columns that are not constant
  // are propagated through the stages (dtheta, dw, dgamma, u: the p and v columns of every stage
  // sensitivity are 0 and [I 0 ...]'); other np: rk4_generic, then E.
  void rk4_tangent(PlatformData& data, const Eigen::Ref<const VectorXd>& x,
                   const Eigen::Ref<const VectorXd>& u, double dt, Eigen::Ref<VectorXd> x_next,
                   Eigen::Ref<MatrixXd> J_next_dx, Eigen::Ref<MatrixXd> J_next_u) const;

  // Thrusts that hold the level body still (q = identity): Gf g = m g e_z, Gt g = 0, within the
  // bounds, closest to the middle of the thrust range. Empty vector when no such thrusts exist.
  VectorXd hover_thrusts() const;

  // Usability: inertia SPD, bounds ordered, rank [Gf; Gt] >= 4, hover feasible.
  PlatformCheck check() const;

 private:
  PlatformParams params_;
  Index np_;
  MatrixXd Gf_, Gt_;
  Matrix3d Jinv_;
};

// Rotation matrix of a (possibly non-unit) quaternion [w x y z] via the homogeneous quadratic.
Matrix3d quat_to_matrix_homogeneous(const Eigen::Ref<const Eigen::Vector4d>& q);

}  // namespace pcnmpc
