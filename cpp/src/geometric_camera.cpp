#include "pcnmpc/geometric_camera.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace pcnmpc {

bool corners_pass_gates(const Intrinsics& K, const VisibilityGates& gates,
                        const Vector8d& corners) {
  if (!corners.allFinite()) return false;
  const double b = gates.border_px;
  double min_side2 = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 4; ++k) {
    const double u = corners(2 * k), v = corners(2 * k + 1);
    if (u < b || v < b || u > K.width - b || v > K.height - b) return false;
    const int j = (k + 1) % 4;
    const double du = corners(2 * j) - u, dv = corners(2 * j + 1) - v;
    min_side2 = std::min(min_side2, du * du + dv * dv);
  }
  return std::sqrt(min_side2) >= gates.min_side_px;
}

int visible_marker_corners(const CameraModel& camera, double size, const VisibilityGates& gates,
                           const Vector3d& p_WB, const Matrix3d& R_WB,
                           const Eigen::Ref<const RowsX3d>& p_WM,
                           const Eigen::Ref<const RowsX9d>& R_WM, int* index_out,
                           Eigen::Ref<RowsX8d> corners_out) {
  int k = 0;
  Vector3d p_CM;
  Matrix3d R_CM;
  Vector8d c;
  for (Eigen::Index i = 0; i < p_WM.rows(); ++i) {
    const Matrix3d R = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(
        R_WM.row(i).data());
    marker_pose_in_camera(camera.params(), p_WB, R_WB, p_WM.row(i).transpose(), R, p_CM, R_CM);
    if (camera.project_marker(size, p_CM, R_CM, c) != CameraStatus::kOk) continue;
    if (!corners_pass_gates(camera.intrinsics(), gates, c)) continue;
    // View cosine: the marker normal against the line of sight to the camera.
    const double d = p_CM.norm();
    const double cos_view = d > 0.0 ? -R_CM.col(2).dot(p_CM) / d : -1.0;
    if (cos_view < gates.cos_max) continue;
    index_out[k] = static_cast<int>(i);
    corners_out.row(k) = c.transpose();
    ++k;
  }
  return k;
}

}  // namespace pcnmpc
