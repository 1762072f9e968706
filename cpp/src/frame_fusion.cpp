#include "pcnmpc/frame_fusion.hpp"

#include <stdexcept>
#include <string>

#include "pcnmpc/so3.hpp"

namespace pcnmpc {

FrameFusion::FrameFusion(int capacity) {
  if (capacity < 1) throw std::invalid_argument("FrameFusion: capacity must be >= 1");
  const auto n = static_cast<size_t>(capacity);
  predictions_.resize(n);
  predicted_.assign(n, nullptr);
  estimates_.resize(n);
  status_.assign(n, EskfStatus::Accepted);
  order_.reserve(n);
}

int FrameFusion::run(double t, Eskf& filter, const PoseEstimator& estimator, const int* ids,
                     const Eigen::Ref<const RowsX8d>& corners, const double* sigma_c, int n) {
  if (n > capacity())
    throw std::length_error("FrameFusion.run: " + std::to_string(n) + " tags, capacity " +
                            std::to_string(capacity()));
  if (n <= 0) return 0;
  // The predictions at the filter time, all before any update of this frame.
  MarkerPrediction pr;
  for (int k = 0; k < n; ++k) {
    const auto s = static_cast<size_t>(k);
    predicted_[s] = nullptr;
    if (filter.predict_marker(ids[k], pr)) {
      PosePrediction& p = predictions_[s];
      p.p_BM = pr.p_B;
      p.q_BM = so3::wxyz(pr.q_B);
      p.S = pr.S;
      predicted_[s] = &p;
    }
  }
  estimator.estimate_batch(corners.topRows(n), sigma_c, predicted_.data(), estimates_.data());
  // Mapped markers first, each group in frame order (the map as it was before this frame).
  order_.clear();
  for (int pass = 0; pass < 2; ++pass)
    for (int k = 0; k < n; ++k)
      if (estimates_[static_cast<size_t>(k)].reject == PoseReject::kNone &&
          (filter.slot_of(ids[k]) >= 0) == (pass == 0))
        order_.push_back(k);
  MarkerAlternative alt;
  for (const int k : order_) {
    const PoseEstimate& e = estimates_[static_cast<size_t>(k)];
    const MarkerAlternative* a = nullptr;
    if (e.has_alt) {
      alt.p_B = e.alt_p_BM;
      alt.q_B_wxyz = e.alt_q_BM;
      alt.cov = e.alt_cov;
      alt.cov_chosen = e.mode_cov;
      alt.weight = e.alt_weight;
      alt.corner_weight = e.alt_corner_weight;
      a = &alt;
    }
    status_[static_cast<size_t>(k)] = filter.update_marker(t, ids[k], e.p_BM, e.q_BM, e.cov, a);
  }
  return static_cast<int>(order_.size());
}

}  // namespace pcnmpc
