// The shared pose path of both cameras for all tags of a frame (python/pcnmpc/vision/pose.py is
// the reference and documents the method): corner gates -> IPPE, both solutions (ippe.hpp) ->
// Levenberg-Marquardt refinement of each (CameraModel::refine_pose) -> covariance
// sigma_c^2 (J^T J)^-1 of each mode (paper eq. 9) with the tilt floor -> mode posterior (corner
// likelihood times the filter's predictive density) and the overlap rule -> gates -> transport
// into the body frame (Sec. III-C), with the two-mode moment inflation and the other mode.
//
// Model and data apart: the settings and the quadrature of the tilt floor are fixed at
// construction; estimate() works on fixed-size Eigen objects on the stack (no allocation).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>

#include "pcnmpc/camera.hpp"

namespace pcnmpc {

struct PoseEstimatorSettings {
  double border_px = 3.0;         // reject a corner closer than this to the image border
  double min_side_px = 10.0;      // reject a tag whose shortest side is below this
  double cos_max_view = 0.25881904510252074;  // cos(75 deg): reject more oblique views
  double max_reprojection_px = 4.0;           // reject a larger RMS corner error
  bool inflate_ambiguous = true;  // covariance + w2 d d^T (two-mode moment)
  bool tilt_floor = true;         // floor on the in-plane rotation variances near frontal
  bool refine = true;             // Levenberg-Marquardt on the 4 corners for both modes
};

// Why a tag gave no observation (the names of vision.observation.REJECT_REASONS).
enum class PoseReject : int {
  kNone = 0,
  kBorder,
  kSmall,
  kBehind,
  kOblique,
  kReprojection,
  kDegenerate,
};
const char* to_string(PoseReject reason);

// The filter's prediction of a tag in the body frame: p_BM, q_BM [w x y z] and S = H P H^T.
struct PosePrediction {
  Vector3d p_BM = Vector3d::Zero();
  Eigen::Vector4d q_BM = Eigen::Vector4d(1, 0, 0, 0);
  Matrix6d S = Matrix6d::Zero();
};

// One tag's result; the pose fields are meaningful when reject == kNone, the alt_* fields when
// has_alt (the other IPPE mode of the same corners).
struct PoseEstimate {
  PoseReject reject = PoseReject::kDegenerate;
  bool ambiguous = false;  // the other mode keeps posterior weight > 0.01
  bool has_alt = false;
  double reprojection_error = 0.0;  // RMS, px, of the chosen mode
  Vector3d p_BM = Vector3d::Zero();
  Eigen::Vector4d q_BM = Eigen::Vector4d(1, 0, 0, 0);  // [w x y z], w >= 0
  Matrix6d cov = Matrix6d::Zero();        // body frame, with the two-mode inflation
  Matrix6d mode_cov = Matrix6d::Zero();   // the chosen mode's own (body frame)
  Vector3d alt_p_BM = Vector3d::Zero();
  Eigen::Vector4d alt_q_BM = Eigen::Vector4d(1, 0, 0, 0);
  Matrix6d alt_cov = Matrix6d::Zero();
  double alt_weight = 0.0;         // posterior weight of the other mode
  double alt_corner_weight = 0.0;  // its weight by the corner likelihood alone
};

using RowsX8d = Eigen::Matrix<double, Eigen::Dynamic, 8, Eigen::RowMajor>;

class PoseEstimator {
 public:
  // Throws std::invalid_argument on a non-positive size or meaningless settings.
  PoseEstimator(const CameraParams& params, double size, const PoseEstimatorSettings& settings);

  const CameraModel& camera() const { return camera_; }
  const PoseEstimatorSettings& settings() const { return settings_; }
  double size() const { return size_; }

  // One tag from its corners (u0 v0 .. u3 v3, AprilTag order, px) with corner noise sigma_c (px)
  // and the filter's prediction (nullptr: none).
  PoseEstimate estimate(const Vector8d& corners, double sigma_c,
                        const PosePrediction* predicted) const;

  // n tags of a frame: corners n x 8, sigma_c (n), predicted[i] nullptr when tag i has none.
  // Writes out[0..n).
  void estimate_batch(const Eigen::Ref<const RowsX8d>& corners, const double* sigma_c,
                      const PosePrediction* const* predicted, PoseEstimate* out) const;

  // Variance (rad^2) of a tag's tilt from its foreshortening alone (pose.py's tilt_variance):
  // the lobe exp(-(s / sigma_c)^2 (cos phi' - cos phi)^2 / 8) on [0, pi / 2], its variance
  // about phi evaluated one standard deviation nearer frontal; 0 in the first-order regime.
  double tilt_variance(double side_over_sigma, double cos_view) const;

  // The lobe's variance about phi (rad^2) for a = (s / sigma_c)^2 / 8, by Gauss-Legendre
  // quadrature over the lobe's support (where the exponent is above -kLobeSupport).
  double lobe_variance(double a, double phi) const;

  static constexpr int kNodes = 20;   // Gauss-Legendre nodes per panel
  static constexpr int kPanels = 2;   // panels over the lobe's support
  static constexpr double kLobeSupport = 40.0;

 private:
  // Covariance with the in-plane rotation variances raised to the tilt floor (pose.py _floored).
  void floored(Matrix6d& cov_C, double side_px, double cos_view, double sigma_c) const;

  CameraModel camera_;
  double size_;
  PoseEstimatorSettings settings_;
  std::array<double, kNodes> gl_x_{};  // nodes on [-1, 1]
  std::array<double, kNodes> gl_w_{};  // weights
};

}  // namespace pcnmpc
