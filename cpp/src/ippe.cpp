// IPPE for squares (Collins and Bartoli, IJCV 2014). Notation of the paper: v is the image of the
// plane point at the origin (here the square's centre), J the 2x2 Jacobian of the homography there,
// R_v the rotation taking the optical axis to the ray through v, B = [I2 | -v] R_v[:, 0:2],
// A = B^-1 J = gamma R22 with R22 the top-left block of R_v^T R and gamma its largest singular
// value. The third row b of R_v^T R's first two columns is fixed up to its sign by R22^T R22 +
// b b^T = I: the two signs are the two solutions.
#include "pcnmpc/ippe.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>

namespace pcnmpc {

namespace {

using Eigen::Matrix2d;
using Eigen::Matrix3d;
using Eigen::Vector2d;
using Eigen::Vector3d;

// Least-squares translation for a rotation (the paper's linear system): minimises
// sum_k |[I2 | -n_k] (R X_k + t)|^2 over the four corners, n_k their normalised image points.
Vector3d translation(const Matrix3d& R, const Matrix34d& X, const Eigen::Matrix<double, 2, 4>& n) {
  Matrix3d AtA = Matrix3d::Zero();
  Vector3d Atb = Vector3d::Zero();
  for (int k = 0; k < 4; ++k) {
    Eigen::Matrix<double, 2, 3> M;
    M << 1.0, 0.0, -n(0, k), 0.0, 1.0, -n(1, k);
    const Vector3d RX = R * X.col(k);
    AtA.noalias() += M.transpose() * M;
    Atb.noalias() -= M.transpose() * (M * RX);
  }
  return AtA.ldlt().solve(Atb);
}

double rms_px(const Intrinsics& K, const Matrix3d& R, const Vector3d& t, const Matrix34d& X,
              const Corners42& c) {
  double sse = 0.0;
  for (int k = 0; k < 4; ++k) {
    const Vector3d Y = R * X.col(k) + t;
    if (!(Y.z() > 0.0)) return std::numeric_limits<double>::infinity();
    const double du = K.f * Y.x() / Y.z() + K.cx - c(k, 0);
    const double dv = K.f * Y.y() / Y.z() + K.cy - c(k, 1);
    sse += du * du + dv * dv;
  }
  return std::sqrt(0.25 * sse);
}

}  // namespace

IppeResult ippe_square(const Intrinsics& K, double size, const Corners42& corners_px) {
  IppeResult out;
  if (!(std::isfinite(size) && size > 0.0 && K.f > 0.0) || !corners_px.allFinite()) return out;
  out.status = CameraStatus::kDegenerate;

  // Normalised image points of the corners (AprilTag order).
  Eigen::Matrix<double, 2, 4> n;
  for (int k = 0; k < 4; ++k) {
    n(0, k) = (corners_px(k, 0) - K.cx) / K.f;
    n(1, k) = (corners_px(k, 1) - K.cy) / K.f;
  }

  // Homography of the unit square (0,0), (1,0), (1,1), (0,1) -> corners 0..3 in closed form; the
  // marker point (x, y) is (sigma, tau) = (x / s + 1/2, y / s + 1/2).
  const double sx = n(0, 0) - n(0, 1) + n(0, 2) - n(0, 3);
  const double sy = n(1, 0) - n(1, 1) + n(1, 2) - n(1, 3);
  const double dx1 = n(0, 1) - n(0, 2), dx2 = n(0, 3) - n(0, 2);
  const double dy1 = n(1, 1) - n(1, 2), dy2 = n(1, 3) - n(1, 2);
  const double den = dx1 * dy2 - dx2 * dy1;
  const double scale = std::max({std::abs(dx1), std::abs(dx2), std::abs(dy1), std::abs(dy2)});
  if (!(std::abs(den) > 1e-14 * scale * scale)) return out;
  const double g = (sx * dy2 - sy * dx2) / den;
  const double h = (dx1 * sy - dy1 * sx) / den;
  const double a = n(0, 1) - n(0, 0) + g * n(0, 1), b = n(0, 3) - n(0, 0) + h * n(0, 3);
  const double d = n(1, 1) - n(1, 0) + g * n(1, 1), e = n(1, 3) - n(1, 0) + h * n(1, 3);
  const double c = n(0, 0), f = n(1, 0);

  // v and J at the centre (sigma, tau) = (1/2, 1/2); d(sigma, tau)/d(x, y) = I / s.
  const double w = 0.5 * (g + h) + 1.0;
  if (!(w > 0.0)) return out;  // the centre would be at or beyond the horizon
  const Vector2d v((0.5 * (a + b) + c) / w, (0.5 * (d + e) + f) / w);
  Matrix2d J;
  J << (a - v.x() * g) / w, (b - v.x() * h) / w, (d - v.y() * g) / w, (e - v.y() * h) / w;
  J /= size;

  // R_v: the smallest rotation taking e3 to the ray p through v (Rodrigues with k = e3 x p,
  // |k| = sin, p.z = cos > 0 always, so 1 + cos never vanishes).
  const Vector3d p = Vector3d(v.x(), v.y(), 1.0).normalized();
  Matrix3d Kx;
  Kx << 0.0, 0.0, p.x(), 0.0, 0.0, p.y(), -p.x(), -p.y(), 0.0;
  const Matrix3d Rv = Matrix3d::Identity() + Kx + Kx * Kx / (1.0 + p.z());

  Matrix2d B;
  for (int j = 0; j < 2; ++j) {
    B(0, j) = Rv(0, j) - v.x() * Rv(2, j);
    B(1, j) = Rv(1, j) - v.y() * Rv(2, j);
  }
  const double detB = B.determinant();
  if (!(std::abs(detB) > 1e-12)) return out;
  const Matrix2d A = B.inverse() * J;

  // gamma = largest singular value of A, in the 2x2 closed form without cancellation (the
  // discriminant form loses half the digits near a frontal view, where both values coincide).
  const double gamma = 0.5 * (std::hypot(A(0, 0) + A(1, 1), A(0, 1) - A(1, 0)) +
                              std::hypot(A(0, 0) - A(1, 1), A(0, 1) + A(1, 0)));
  if (!(gamma > 0.0) || !std::isfinite(gamma)) return out;
  const Matrix2d R22 = A / gamma;
  const Matrix2d Cm = Matrix2d::Identity() - R22.transpose() * R22;
  const Vector2d bvec(std::sqrt(std::max(0.0, Cm(0, 0))),
                      (Cm(0, 1) < 0.0 ? -1.0 : 1.0) * std::sqrt(std::max(0.0, Cm(1, 1))));

  const Matrix34d X = marker_corners(size);
  IppeSolution sol[2];
  for (int s = 0; s < 2; ++s) {
    const double sign = s == 0 ? 1.0 : -1.0;
    Matrix3d Rt;
    Rt.col(0) << R22(0, 0), R22(1, 0), sign * bvec(0);
    Rt.col(1) << R22(0, 1), R22(1, 1), sign * bvec(1);
    Rt.col(2) = Rt.col(0).cross(Rt.col(1));
    sol[s].R.noalias() = Rv * Rt;
    sol[s].t = translation(sol[s].R, X, n);
    sol[s].rms_px = rms_px(K, sol[s].R, sol[s].t, X, corners_px);
  }
  if (!(sol[0].R.allFinite() && sol[0].t.allFinite() && sol[1].R.allFinite() &&
        sol[1].t.allFinite()))
    return out;
  const bool swap = sol[1].rms_px < sol[0].rms_px;
  out.first = sol[swap ? 1 : 0];
  out.second = sol[swap ? 0 : 1];
  out.status = CameraStatus::kOk;
  return out;
}

void ippe_square_batch(
    const Intrinsics& K, double size,
    const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 8, Eigen::RowMajor>>& corners_px,
    IppeResult* out) {
  for (Eigen::Index i = 0; i < corners_px.rows(); ++i) {
    const Corners42 c = Eigen::Map<const Corners42>(corners_px.row(i).data());
    out[i] = ippe_square(K, size, c);
  }
}

}  // namespace pcnmpc
