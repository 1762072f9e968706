// The geometric camera's projection and visibility gates (the fast camera mode of tests and
// sweeps): the true corners of every marker of a scene for a body pose, and which of them pass
// the gates of the shared pose path (python/pcnmpc/vision/pose.py PoseSettings): all corners in
// front of the camera by min_depth, inside the image by border_px, shortest side >= min_side_px,
// view cosine (marker normal against the line of sight) >= cos_max. The pixel noise is added by
// the caller (its random stream stays the Python generator's, so runs repeat seed for seed).
#pragma once

#include <Eigen/Core>

#include "pcnmpc/camera.hpp"

namespace pcnmpc {

struct VisibilityGates {
  double border_px = 3.0;
  double min_side_px = 10.0;
  double cos_max = 0.25881904510252074;  // cos(75 deg)
};

using RowsX3d = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using RowsX8d = Eigen::Matrix<double, Eigen::Dynamic, 8, Eigen::RowMajor>;
using RowsX9d = Eigen::Matrix<double, Eigen::Dynamic, 9, Eigen::RowMajor>;

// Marker poses in the camera frame of a body at (p_WB, R_WB): p_CM = R_WC^T (p_WM - p_WC),
// R_CM = R_WC^T R_WM with R_WC = R_WB R_BC, p_WC = p_WB + R_WB p_BC.
inline void marker_pose_in_camera(const CameraParams& cam, const Vector3d& p_WB,
                                  const Matrix3d& R_WB, const Vector3d& p_WM,
                                  const Matrix3d& R_WM, Vector3d& p_CM, Matrix3d& R_CM) {
  const Matrix3d R_WC = R_WB * cam.R_BC;
  const Vector3d p_WC = p_WB + R_WB * cam.p_BC;
  p_CM.noalias() = R_WC.transpose() * (p_WM - p_WC);
  R_CM.noalias() = R_WC.transpose() * R_WM;
}

// Whether a tag's corner pixels (AprilTag order) pass the border and size gates.
bool corners_pass_gates(const Intrinsics& K, const VisibilityGates& gates, const Vector8d& corners);

// The visible markers of n (world poses: p_WM n x 3, R_WM n x 9 row-major 3x3 each): writes their
// indices to index_out[0..k) in marker order and their noise-free corners to the first k rows of
// corners_out (n x 8, preallocated by the caller); returns k. `camera` carries min_depth.
int visible_marker_corners(const CameraModel& camera, double size, const VisibilityGates& gates,
                           const Vector3d& p_WB, const Matrix3d& R_WB,
                           const Eigen::Ref<const RowsX3d>& p_WM,
                           const Eigen::Ref<const RowsX9d>& R_WM, int* index_out,
                           Eigen::Ref<RowsX8d> corners_out);

}  // namespace pcnmpc
