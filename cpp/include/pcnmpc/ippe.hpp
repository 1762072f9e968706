// Infinitesimal Plane-based Pose Estimation (IPPE) of a square marker, after Collins and Bartoli,
// "Infinitesimal Plane-based Pose Estimation", IJCV 2014: the homography H of the square's four
// corners, its Jacobian J at the square's centre, the two rotations that explain J exactly (the
// two-fold ambiguity of a small plane) and, for each rotation, the translation that best explains
// all four corners (linear least squares). No refinement here (CameraModel::refine_pose does it).
//
// Pinhole without distortion (camera.hpp's Intrinsics: fx = fy = f). Corners in AprilTag's order
// (bottom-left, bottom-right, top-right, top-left of the printed tag; camera.hpp marker_corners);
// the pose is the marker frame's in the camera frame, X_C = t + R X_M.
#pragma once

#include <Eigen/Core>

#include "pcnmpc/camera.hpp"

namespace pcnmpc {

struct IppeSolution {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  // R_CM
  Eigen::Vector3d t = Eigen::Vector3d::Zero();      // p_CM, m
  double rms_px = 0.0;                              // RMS corner reprojection error, px
};

// Both solutions, the one with the smaller reprojection error first (OpenCV's order for
// solvePnPGeneric(SOLVEPNP_IPPE_SQUARE)).
struct IppeResult {
  CameraStatus status = CameraStatus::kInvalidInput;  // kDegenerate: corners collinear or folded
  IppeSolution first;
  IppeSolution second;
};

// IPPE of one square of side `size` from its corner pixels (AprilTag order, 4 x 2).
IppeResult ippe_square(const Intrinsics& K, double size, const Corners42& corners_px);

// The same for n tags of one frame: corners_px n x 8 (row k: u0 v0 u1 v1 u2 v2 u3 v3 of tag k).
// Writes out[0..n); no allocation.
void ippe_square_batch(const Intrinsics& K, double size,
                       const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 8,
                                                            Eigen::RowMajor>>& corners_px,
                       IppeResult* out);

}  // namespace pcnmpc
