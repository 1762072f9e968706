#include "pcnmpc/camera.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "pcnmpc/so3.hpp"

namespace pcnmpc {

Intrinsics Intrinsics::from_params(const CameraParams& params) {
  if (!(params.width > 0 && params.height > 0))
    throw std::invalid_argument("CameraParams: width and height must be positive");
  if (!(params.fov_h > 0.0 && params.fov_h < M_PI))
    throw std::invalid_argument("CameraParams: fov_h must be in (0, pi)");
  Intrinsics K;
  K.f = params.focal_px();
  K.cx = 0.5 * static_cast<double>(params.width);
  K.cy = 0.5 * static_cast<double>(params.height);
  K.width = params.width;
  K.height = params.height;
  return K;
}

Matrix34d marker_corners(double size) {
  const double h = 0.5 * size;
  Matrix34d O;
  O << -h, h, h, -h,  //
      -h, -h, h, h,   //
      0, 0, 0, 0;
  return O;
}

const char* to_string(CameraStatus status) {
  switch (status) {
    case CameraStatus::kOk:
      return "ok";
    case CameraStatus::kBehindCamera:
      return "behind_camera";
    case CameraStatus::kDegenerate:
      return "degenerate";
    case CameraStatus::kInvalidInput:
      return "invalid_input";
  }
  return "unknown";
}

namespace {

// Bilinear sample at continuous pixel coordinates (pixel (i, j) covers [i, i + 1) x [j, j + 1)),
// clamped to the border.
double sample(const Eigen::Ref<const GrayImage>& img, double x, double y) {
  const double xs = x - 0.5, ys = y - 0.5;
  const double fx0 = std::floor(xs), fy0 = std::floor(ys);
  const double ax = xs - fx0, ay = ys - fy0;
  const Index W = img.cols(), H = img.rows();
  const auto cl = [](Index v, Index n) { return std::min<Index>(std::max<Index>(v, 0), n - 1); };
  const Index x0 = cl(static_cast<Index>(fx0), W), x1 = cl(static_cast<Index>(fx0) + 1, W);
  const Index y0 = cl(static_cast<Index>(fy0), H), y1 = cl(static_cast<Index>(fy0) + 1, H);
  const double top = (1.0 - ax) * img(y0, x0) + ax * img(y0, x1);
  const double bottom = (1.0 - ax) * img(y1, x0) + ax * img(y1, x1);
  return (1.0 - ay) * top + ay * bottom;
}

}  // namespace

int refine_tag_corners(const Eigen::Ref<const GrayImage>& image, Corners42& corners,
                       double max_shift_px) {
  if (image.rows() < 2 || image.cols() < 2 || !corners.allFinite()) return 0;
  Eigen::Vector2d c[4];
  double len[4];
  for (int k = 0; k < 4; ++k) c[k] = corners.row(k).transpose();
  double min_len = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 4; ++k) {
    len[k] = (c[(k + 1) % 4] - c[k]).norm();
    min_len = std::min(min_len, len[k]);
  }
  const double half = std::min(3.0, 0.8 * min_len / 8.0);  // inside the black and white rings
  if (!(half >= 0.75)) return 0;
  const Eigen::Vector2d centroid = 0.25 * (c[0] + c[1] + c[2] + c[3]);
  const int n_off = std::max(5, static_cast<int>(std::lround(8.0 * half)) | 1);
  const int m = std::max(4, static_cast<int>(0.7 * min_len));
  constexpr int kMaxOff = 25;
  double prof[kMaxOff];
  Eigen::Vector2d mean[4], dir[4];
  for (int k = 0; k < 4; ++k) {
    const Eigen::Vector2d t = (c[(k + 1) % 4] - c[k]) / len[k];
    Eigen::Vector2d n(-t.y(), t.x());
    if (n.dot(0.5 * (c[k] + c[(k + 1) % 4]) - centroid) < 0.0) n = -n;  // black in, white out
    double sw = 0.0, sx = 0.0, sy = 0.0, sxx = 0.0, syy = 0.0, sxy = 0.0;
    for (int j = 0; j < m; ++j) {
      const double frac = 0.15 + 0.7 * j / (m - 1);
      const Eigen::Vector2d base = c[k] + frac * len[k] * t;
      for (int i = 0; i < n_off; ++i) {
        const double o = -half + 2.0 * half * i / (n_off - 1);
        prof[i] = sample(image, base.x() + o * n.x(), base.y() + o * n.y());
      }
      double w = 0.0, wr = 0.0;
      for (int i = 0; i + 1 < n_off; ++i) {
        const double g = std::max(0.0, prof[i + 1] - prof[i]);
        const double mid = -half + 2.0 * half * (i + 0.5) / (n_off - 1);
        w += g;
        wr += g * mid;
      }
      if (w <= 1e-6) continue;
      const Eigen::Vector2d p = base + (wr / w) * n;
      sw += 1.0;
      sx += p.x();
      sy += p.y();
      sxx += p.x() * p.x();
      syy += p.y() * p.y();
      sxy += p.x() * p.y();
    }
    if (sw < 3.0) return 0;
    mean[k] = Eigen::Vector2d(sx / sw, sy / sw);
    const double cxx = sxx / sw - mean[k].x() * mean[k].x();
    const double cyy = syy / sw - mean[k].y() * mean[k].y();
    const double cxy = sxy / sw - mean[k].x() * mean[k].y();
    const double ang = 0.5 * std::atan2(2.0 * cxy, cxx - cyy);  // principal direction
    dir[k] = Eigen::Vector2d(std::cos(ang), std::sin(ang));
  }
  int moved = 0;
  for (int k = 0; k < 4; ++k) {
    // Corner k joins edge k - 1 (ending at it) and edge k (starting at it).
    const int a = (k + 3) % 4;
    Eigen::Matrix2d A;
    A.col(0) = dir[a];
    A.col(1) = -dir[k];
    const double det = A.determinant();
    if (std::abs(det) < 1e-9) continue;
    const Eigen::Vector2d u = A.inverse() * (mean[k] - mean[a]);
    const Eigen::Vector2d x = mean[a] + u[0] * dir[a];
    if ((x - c[k]).norm() <= max_shift_px) {
      corners.row(k) = x.transpose();
      ++moved;
    }
  }
  return moved;
}

CameraModel::CameraModel(const CameraParams& params, double min_depth)
    : params_(params), K_(Intrinsics::from_params(params)), min_depth_(min_depth) {
  if (!params_.R_BC.allFinite() || !params_.p_BC.allFinite())
    throw std::invalid_argument("CameraParams: non-finite extrinsics");
  if ((params_.R_BC.transpose() * params_.R_BC - Matrix3d::Identity()).norm() > 1e-6 ||
      params_.R_BC.determinant() < 0.0)
    throw std::invalid_argument("CameraParams: R_BC is not a rotation matrix");
  if (!(min_depth_ > 0.0)) throw std::invalid_argument("CameraModel: min_depth must be positive");
}

bool CameraModel::project(const Vector3d& X, Eigen::Vector2d& uv, Matrix23d* J_uv_X) const {
  if (!(X.z() >= min_depth_)) return false;  // also false for NaN
  const double iz = 1.0 / X.z();
  const double x = X.x() * iz, y = X.y() * iz;
  uv << K_.f * x + K_.cx, K_.f * y + K_.cy;
  if (J_uv_X) {
    const double fz = K_.f * iz;
    *J_uv_X << fz, 0.0, -fz * x, 0.0, fz, -fz * y;
  }
  return true;
}

CameraStatus CameraModel::project_marker(double size, const Vector3d& p_CM, const Matrix3d& R_CM,
                                         Eigen::Ref<Vector8d> corners,
                                         Matrix86d* J_corners_pose) const {
  if (!(size > 0.0) || !p_CM.allFinite() || !R_CM.allFinite()) return CameraStatus::kInvalidInput;
  const Matrix34d O = marker_corners(size);
  Eigen::Vector2d uv;
  Matrix23d P;
  for (int k = 0; k < 4; ++k) {
    const Vector3d o = O.col(k);
    const Vector3d X = p_CM + R_CM * o;
    if (!project(X, uv, J_corners_pose ? &P : nullptr)) return CameraStatus::kBehindCamera;
    corners.segment<2>(2 * k) = uv;
    if (J_corners_pose) {
      // X(dp, dtheta) = p + dp + R Exp(dtheta) o ~ X + dp - R [o]x dtheta.
      J_corners_pose->block<2, 3>(2 * k, 0) = P;
      J_corners_pose->block<2, 3>(2 * k, 3).noalias() = -P * R_CM * so3::skew(o);
    }
  }
  return CameraStatus::kOk;
}

CameraStatus CameraModel::pose_covariance(double size, double sigma_c, const Vector3d& p_CM,
                                          const Matrix3d& R_CM, Matrix6d& cov_C,
                                          Matrix86d* J_corners_pose,
                                          double* min_eigenvalue_information) const {
  if (!(sigma_c > 0.0) || !std::isfinite(sigma_c)) return CameraStatus::kInvalidInput;
  Matrix86d J;
  Vector8d corners;
  const CameraStatus st = project_marker(size, p_CM, R_CM, corners, &J);
  if (st != CameraStatus::kOk) return st;
  if (J_corners_pose) *J_corners_pose = J;
  Matrix6d JtJ;
  JtJ.noalias() = J.transpose() * J;
  // Scale position and rotation columns to comparable units before judging the conditioning, so
  // that the verdict does not depend on the choice of metres.
  const double d = p_CM.norm();
  Eigen::Matrix<double, 6, 1> scale;
  scale << 1.0, 1.0, 1.0, d, d, d;
  const Matrix6d A = scale.asDiagonal().inverse() * JtJ * scale.asDiagonal().inverse();
  Eigen::SelfAdjointEigenSolver<Matrix6d> eig(A);
  const auto& ev = eig.eigenvalues();
  if (min_eigenvalue_information) {
    Eigen::SelfAdjointEigenSolver<Matrix6d> eig_raw(JtJ, Eigen::EigenvaluesOnly);
    *min_eigenvalue_information = eig_raw.eigenvalues()[0] / (sigma_c * sigma_c);
  }
  if (!(ev[0] > 1e-12 * ev[5])) return CameraStatus::kDegenerate;
  // (J^T J)^-1 through the eigen-decomposition of the scaled matrix (well conditioned here).
  const Matrix6d Ainv =
      eig.eigenvectors() * ev.cwiseInverse().asDiagonal() * eig.eigenvectors().transpose();
  cov_C = (sigma_c * sigma_c) *
          (scale.asDiagonal().inverse() * Ainv * scale.asDiagonal().inverse()).eval();
  cov_C = 0.5 * (cov_C + cov_C.transpose()).eval();
  if (!cov_C.allFinite()) return CameraStatus::kDegenerate;
  return CameraStatus::kOk;
}

double CameraModel::reprojection_rms(double size, const Vector8d& corners, const Vector3d& p_CM,
                                     const Matrix3d& R_CM) const {
  Vector8d c;
  if (project_marker(size, p_CM, R_CM, c) != CameraStatus::kOk)
    return std::numeric_limits<double>::infinity();
  return std::sqrt((c - corners).squaredNorm() / 4.0);
}

CameraStatus CameraModel::refine_pose(double size, const Vector8d& corners, Vector3d& p_CM,
                                      Matrix3d& R_CM, int max_iterations, double* rms,
                                      int* iterations) const {
  if (!corners.allFinite()) return CameraStatus::kInvalidInput;
  Vector8d c, r;
  Matrix86d J;
  CameraStatus st = project_marker(size, p_CM, R_CM, c, &J);
  if (st != CameraStatus::kOk) return st;
  r = c - corners;
  double cost = r.squaredNorm();
  double lambda = 1e-6;
  int it = 0;
  bool done = false;
  while (!done && it < max_iterations) {
    ++it;
    const Matrix6d JtJ = J.transpose() * J;
    const Eigen::Matrix<double, 6, 1> g = J.transpose() * r;
    bool improved = false;
    for (int tries = 0; tries < 10 && !improved; ++tries) {
      Matrix6d A = JtJ;
      A.diagonal() += lambda * (JtJ.diagonal().array() + 1e-12).matrix();
      const Eigen::Matrix<double, 6, 1> delta = -A.ldlt().solve(g);
      if (!delta.allFinite()) return CameraStatus::kDegenerate;
      const Vector3d p_new = p_CM + delta.head<3>();
      const Matrix3d R_new = R_CM * so3::exp(delta.tail<3>()).toRotationMatrix();
      Vector8d c_new;
      Matrix86d J_new;
      if (project_marker(size, p_new, R_new, c_new, &J_new) == CameraStatus::kOk) {
        const double cost_new = (c_new - corners).squaredNorm();
        if (cost_new <= cost) {
          done = cost - cost_new <= 1e-14 * (1.0 + cost) ||
                 delta.norm() <= 1e-12 * (1.0 + p_CM.norm());
          p_CM = p_new;
          R_CM = R_new;
          J = J_new;
          r = c_new - corners;
          cost = cost_new;
          lambda = std::max(lambda * 0.1, 1e-12);
          improved = true;
          continue;
        }
      }
      lambda *= 10.0;
    }
    if (!improved) done = true;  // no descent left: at a minimum up to rounding
  }
  // Re-orthonormalise (the Exp updates keep R orthonormal up to rounding).
  const Eigen::Quaterniond q(R_CM);
  R_CM = q.normalized().toRotationMatrix();
  if (rms) *rms = std::sqrt(cost / 4.0);
  if (iterations) *iterations = it;
  return CameraStatus::kOk;
}

void CameraModel::pose_to_body(const Vector3d& p_CM, const Matrix3d& R_CM, Vector3d& p_BM,
                               Matrix3d& R_BM) const {
  p_BM.noalias() = params_.R_BC * p_CM;
  p_BM += params_.p_BC;
  R_BM.noalias() = params_.R_BC * R_CM;
}

void CameraModel::covariance_to_body(const Matrix6d& cov_C, Matrix6d& cov_B,
                                     Matrix6d* J_B_C) const {
  const Matrix3d& R = params_.R_BC;
  cov_B.topLeftCorner<3, 3>().noalias() = R * cov_C.topLeftCorner<3, 3>() * R.transpose();
  cov_B.topRightCorner<3, 3>().noalias() = R * cov_C.topRightCorner<3, 3>();
  cov_B.bottomLeftCorner<3, 3>() = cov_B.topRightCorner<3, 3>().transpose();
  cov_B.bottomRightCorner<3, 3>() = cov_C.bottomRightCorner<3, 3>();
  if (J_B_C) {
    J_B_C->setZero();
    J_B_C->topLeftCorner<3, 3>() = R;
    J_B_C->bottomRightCorner<3, 3>().setIdentity();
  }
}

MarkerMeasurement CameraModel::measure(double size, const Vector3d& p_CM, const Matrix3d& R_CM,
                                       double sigma_c) const {
  MarkerMeasurement m;
  const double sigma = sigma_c > 0.0 ? sigma_c : params_.pixel_noise;
  m.status =
      pose_covariance(size, sigma, p_CM, R_CM, m.cov_C, nullptr, &m.min_eigenvalue_information);
  if (m.status != CameraStatus::kOk) return m;
  Matrix3d R_BM;
  pose_to_body(p_CM, R_CM, m.p_BM, R_BM);
  Eigen::Quaterniond q(R_BM);
  q.normalize();
  if (q.w() < 0.0) q.coeffs() = -q.coeffs();
  m.q_BM = so3::wxyz(q);
  covariance_to_body(m.cov_C, m.cov_B);
  return m;
}

void CameraModel::measure_batch(double size, const Eigen::Ref<const Eigen::Matrix3Xd>& p_CM,
                                const Eigen::Ref<const Eigen::Matrix4Xd>& q_CM, double sigma_c,
                                MarkerMeasurement* out) const {
  if (p_CM.cols() != q_CM.cols())
    throw std::invalid_argument("measure_batch: p_CM and q_CM differ in length");
  for (Index i = 0; i < p_CM.cols(); ++i) {
    const Eigen::Vector4d qv = q_CM.col(i);
    const double n = qv.norm();
    if (!(n > 1e-9) || !std::isfinite(n)) {
      out[i] = MarkerMeasurement();
      continue;
    }
    const Matrix3d R = so3::quat(qv / n).toRotationMatrix();
    out[i] = measure(size, p_CM.col(i), R, sigma_c);
  }
}

}  // namespace pcnmpc
