// SO(3) and unit-quaternion helpers shared by the whole core.
// Quaternions are Hamilton, [w x y z] when stored in vectors; rotation vectors use the local
// (right) perturbation q = q_ref (x) Exp(dtheta) everywhere (design.md).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

namespace pcnmpc {
namespace so3 {

inline Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return S;
}

// Quaternion from a 4-vector [w x y z] and back.
inline Eigen::Quaterniond quat(const Eigen::Ref<const Eigen::Vector4d>& wxyz) {
  return Eigen::Quaterniond(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
}
inline Eigen::Vector4d wxyz(const Eigen::Quaterniond& q) {
  return Eigen::Vector4d(q.w(), q.x(), q.y(), q.z());
}

inline Eigen::Quaterniond exp(const Eigen::Vector3d& theta) {
  const double a = theta.norm();
  if (a < 1e-8) {
    // Second-order series keeps exp/log consistent near zero.
    Eigen::Quaterniond q(1.0 - a * a / 8.0, 0.5 * theta.x(), 0.5 * theta.y(), 0.5 * theta.z());
    return q.normalized();
  }
  const double s = std::sin(0.5 * a) / a;
  return Eigen::Quaterniond(std::cos(0.5 * a), s * theta.x(), s * theta.y(), s * theta.z());
}

// Log of a unit quaternion, angle in [0, pi] (the double cover is resolved towards w >= 0).
inline Eigen::Vector3d log(const Eigen::Quaterniond& q_in) {
  Eigen::Quaterniond q = q_in;
  if (q.w() < 0.0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d v = q.vec();
  const double n = v.norm();
  if (n < 1e-8) return 2.0 * v / q.w();
  return 2.0 * std::atan2(n, q.w()) * v / n;
}

// Right Jacobian of SO(3): Exp(theta + d) ~= Exp(theta) Exp(Jr(theta) d).
inline Eigen::Matrix3d right_jacobian(const Eigen::Vector3d& theta) {
  const double a = theta.norm();
  const Eigen::Matrix3d S = skew(theta);
  if (a < 1e-6) return Eigen::Matrix3d::Identity() - 0.5 * S + S * S / 6.0;
  return Eigen::Matrix3d::Identity() - (1.0 - std::cos(a)) / (a * a) * S +
         (a - std::sin(a)) / (a * a * a) * S * S;
}

// Inverse of the right Jacobian: Log(Exp(theta) Exp(d)) ~= theta + Jr^-1(theta) d.
inline Eigen::Matrix3d right_jacobian_inverse(const Eigen::Vector3d& theta) {
  const double a = theta.norm();
  const Eigen::Matrix3d S = skew(theta);
  if (a < 1e-6) return Eigen::Matrix3d::Identity() + 0.5 * S + S * S / 12.0;
  return Eigen::Matrix3d::Identity() + 0.5 * S +
         (1.0 / (a * a) - (1.0 + std::cos(a)) / (2.0 * a * std::sin(a))) * S * S;
}

// Rotation R = Rz(yaw) Ry(pitch) Rx(roll), the convention of every rpy_deg field.
inline Eigen::Matrix3d rpy_to_matrix(double roll, double pitch, double yaw) {
  return (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

}  // namespace so3
}  // namespace pcnmpc
