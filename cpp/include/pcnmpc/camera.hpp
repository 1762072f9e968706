// Camera geometry of paper Sec. III-C: pinhole projection of a square marker's corners, the
// closed-form Jacobian of the corner pixels w.r.t. the marker pose (eqs. 7-8), the pose covariance
// sigma_c^2 (J^T J)^-1 (eq. 9) and its transport from the camera frame into the body frame.
//
// Frames (design.md, formats.md): camera frame OpenCV (z optical axis, x right, y down); marker
// frame with its origin at the tag centre, z out of the printed face, x right and y up on the
// printed tag. Marker pose in the camera frame: X_C = p_CM + R_CM X_M. Rotation perturbations are
// local: R = R_CM Exp(dtheta). Pixels: (u, v) = (f x / z + cx, f y / z + cy) with
// (cx, cy) = (width / 2, height / 2): pixel (i, j) covers [i, i + 1) x [j, j + 1), as OpenGL
// renders it and as the AprilTag detector reports corners.
#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "pcnmpc/platform.hpp"

namespace pcnmpc {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector8d = Eigen::Matrix<double, 8, 1>;
using Matrix86d = Eigen::Matrix<double, 8, 6>;
using Matrix34d = Eigen::Matrix<double, 3, 4>;
using Matrix23d = Eigen::Matrix<double, 2, 3>;

// Pinhole intrinsics with square pixels and the principal point at the image centre.
struct Intrinsics {
  double f = 1.0;   // fx = fy, px
  double cx = 0.0;  // px
  double cy = 0.0;  // px
  int width = 1;
  int height = 1;

  static Intrinsics from_params(const CameraParams& params);
};

// Corners of a marker of side `size` in its own frame (columns of a 3x4 matrix) in AprilTag's
// detection order: bottom-left, bottom-right, top-right, top-left of the printed tag, i.e.
// (-s/2, -s/2), (s/2, -s/2), (s/2, s/2), (-s/2, s/2). SOLVEPNP_IPPE_SQUARE's object points
// (-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2) are corners 3, 2, 1, 0 of this order.
Matrix34d marker_corners(double size);

enum class CameraStatus {
  kOk = 0,
  kBehindCamera,  // a point (corner) has depth below min_depth
  kDegenerate,    // J^T J not safely invertible (marker vanishingly small, or singular)
  kInvalidInput,  // non-finite pose or non-positive size / sigma
};
const char* to_string(CameraStatus status);

// Measurement of one marker in the body frame with its covariance (paper eq. 9, then Sec. III-C's
// transport into the body frame).
struct MarkerMeasurement {
  CameraStatus status = CameraStatus::kInvalidInput;
  Vector3d p_BM = Vector3d::Zero();                    // marker origin in the body frame
  Eigen::Vector4d q_BM = Eigen::Vector4d(1, 0, 0, 0);  // marker in the body frame, [w x y z]
  Matrix6d cov_B = Matrix6d::Zero();                   // [p_BM, dtheta], q_BM (x) Exp(dtheta)
  Matrix6d cov_C = Matrix6d::Zero();                   // the same in the camera frame
  double min_eigenvalue_information = 0.0;             // smallest eigenvalue of J^T J / sigma^2
};

using GrayImage = Eigen::Matrix<std::uint8_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Corners42 = Eigen::Matrix<double, 4, 2, Eigen::RowMajor>;

// Sub-pixel refinement of a tag's black-square corners (AprilTag order, pixel convention above):
// along each edge, away from the corners, the profile across the edge is sampled bilinearly within
// the black and white rings; the edge point is the centroid of the profile's black-to-white
// gradient; a line is fitted to the points (total least squares) and neighbouring lines are
// intersected. A corner that would move by more than max_shift_px keeps its value. Returns the
// number of corners moved (0 when the tag is too small, about < 8 px per side).
int refine_tag_corners(const Eigen::Ref<const GrayImage>& image, Corners42& corners,
                       double max_shift_px = 1.5);

// Immutable camera model: intrinsics and extrinsics (p_BC, R_BC) of a platform's camera. All
// methods are allocation-free and thread-safe.
class CameraModel {
 public:
  explicit CameraModel(const CameraParams& params, double min_depth = 1e-3);

  const CameraParams& params() const { return params_; }
  const Intrinsics& intrinsics() const { return K_; }
  double min_depth() const { return min_depth_; }

  // Pixel of a camera-frame point. Returns false (uv untouched) when X.z() < min_depth.
  bool project(const Vector3d& X_C, Eigen::Vector2d& uv, Matrix23d* J_uv_X = nullptr) const;

  // The 8 corner pixels [u0 v0 u1 v1 u2 v2 u3 v3] (AprilTag order) of a marker at (p_CM, R_CM), and
  // their Jacobian w.r.t. [dp, dtheta] with R = R_CM Exp(dtheta) (eqs. 7-8):
  // d c_k / dp = Pi_k, d c_k / dtheta = -Pi_k R_CM [o_k]x, Pi_k the 2x3 projection Jacobian.
  CameraStatus project_marker(double size, const Vector3d& p_CM, const Matrix3d& R_CM,
                              Eigen::Ref<Vector8d> corners,
                              Matrix86d* J_corners_pose = nullptr) const;

  // Covariance of [p_CM, dtheta] from Gaussian corner noise of standard deviation sigma_c (px):
  // sigma_c^2 (J^T J)^-1 (eq. 9; the paper's sigma_c is meant as a standard deviation).
  // kDegenerate when the smallest eigenvalue of J^T J is below 1e-12 times its largest.
  CameraStatus pose_covariance(double size, double sigma_c, const Vector3d& p_CM,
                               const Matrix3d& R_CM, Matrix6d& cov_C,
                               Matrix86d* J_corners_pose = nullptr,
                               double* min_eigenvalue_information = nullptr) const;

  // Maximum-likelihood pose from 4 corner pixels (AprilTag order) under i.i.d. Gaussian noise:
  // Levenberg-Marquardt on sum_k |c_k(p, R) - z_k|^2 with the local update R <- R Exp(dtheta),
  // started at (p_CM, R_CM) (e.g. an IPPE solution), both updated in place. Writes the RMS corner
  // error (px) and the iterations used when asked.
  CameraStatus refine_pose(double size, const Vector8d& corners, Vector3d& p_CM, Matrix3d& R_CM,
                           int max_iterations = 20, double* rms = nullptr,
                           int* iterations = nullptr) const;

  // RMS distance (px) between the projected corners of (p_CM, R_CM) and the measured ones;
  // +infinity when a corner is behind the camera.
  double reprojection_rms(double size, const Vector8d& corners, const Vector3d& p_CM,
                          const Matrix3d& R_CM) const;

  // Marker pose in the body frame: p_BM = R_BC p_CM + p_BC, R_BM = R_BC R_CM.
  void pose_to_body(const Vector3d& p_CM, const Matrix3d& R_CM, Vector3d& p_BM,
                    Matrix3d& R_BM) const;

  // Covariance transport to the body frame. With the local perturbation the rotation vector is
  // unchanged (R_BC R_CM Exp(dtheta) = R_BM Exp(dtheta)) and dp_B = R_BC dp_C, so
  // cov_B = T cov_C T^T with T = blkdiag(R_BC, I): position block R_BC S_pp R_BC^T, cross block
  // R_BC S_ptheta, rotation block unchanged. J_B_C = T.
  void covariance_to_body(const Matrix6d& cov_C, Matrix6d& cov_B, Matrix6d* J_B_C = nullptr) const;

  // The whole chain for one marker pose estimated in the camera frame (e.g. by IPPE): pose and
  // covariance in the body frame. sigma_c <= 0 means params().pixel_noise.
  MarkerMeasurement measure(double size, const Vector3d& p_CM, const Matrix3d& R_CM,
                            double sigma_c = -1.0) const;

  // Batch of n markers: p_CM 3 x n, q_CM 4 x n ([w x y z], normalised here). Writes n entries of
  // `out` (resized by the caller's container; no allocation inside the loop).
  void measure_batch(double size, const Eigen::Ref<const Eigen::Matrix3Xd>& p_CM,
                     const Eigen::Ref<const Eigen::Matrix4Xd>& q_CM, double sigma_c,
                     MarkerMeasurement* out) const;

 private:
  CameraParams params_;
  Intrinsics K_;
  double min_depth_;
};

}  // namespace pcnmpc
