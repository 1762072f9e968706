// One camera frame into the filter in one call: the filter's prediction of each tag of the frame
// (Eskf::predict_marker, for the two-mode choice), the shared pose path of all tags
// (PoseEstimator::estimate_batch) and the marker updates, the markers already in the map first
// so that new ones are initialised from the corrected body. The closed loop's geometric camera
// takes this path; vision/pose.py and estimation/eskf.py (Estimator.markers) are its reference
// and the general path (callbacks, injected faults, rendered images).
//
// Model and data apart: the per-tag workspaces are sized once for `capacity` tags; run()
// allocates nothing.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "pcnmpc/eskf.hpp"
#include "pcnmpc/pose_estimator.hpp"

namespace pcnmpc {

class FrameFusion {
 public:
  // Throws std::invalid_argument when capacity < 1.
  explicit FrameFusion(int capacity);

  int capacity() const { return static_cast<int>(estimates_.size()); }

  // The n tags of a frame taken at t: ids (n), corners n x 8 (px, AprilTag order) and their
  // corner noise sigma_c (n, px). Returns the number of tags that gave an observation (the
  // filter was given each of them). Throws std::length_error when n > capacity.
  int run(double t, Eskf& filter, const PoseEstimator& estimator, const int* ids,
          const Eigen::Ref<const RowsX8d>& corners, const double* sigma_c, int n);

  // Tag k of the last run: its pose path result and the filter's status of its update (the
  // status is meaningful only when estimate(k).reject == PoseReject::kNone).
  const PoseEstimate& estimate(int k) const { return estimates_[static_cast<size_t>(k)]; }
  EskfStatus status(int k) const { return status_[static_cast<size_t>(k)]; }

 private:
  std::vector<PosePrediction> predictions_;
  std::vector<const PosePrediction*> predicted_;
  std::vector<PoseEstimate> estimates_;
  std::vector<EskfStatus> status_;
  std::vector<int> order_;
};

}  // namespace pcnmpc
