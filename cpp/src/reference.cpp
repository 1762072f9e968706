#include "pcnmpc/reference.hpp"

#include <algorithm>
#include <stdexcept>

namespace pcnmpc {

void hermite_sample(const Eigen::Ref<const Eigen::VectorXd>& knot_t,
                    const Eigen::Ref<const RowMatrixXd>& knot_y,
                    const Eigen::Ref<const RowMatrixXd>& knot_v,
                    const Eigen::Ref<const Eigen::VectorXd>& t, Eigen::Ref<RowMatrixXd> Y,
                    Eigen::Ref<RowMatrixXd> V, Eigen::Ref<RowMatrixXd> A) {
  const Eigen::Index K = knot_t.size(), d = knot_y.cols(), n = t.size();
  if (K < 1 || knot_y.rows() != K || knot_v.rows() != K || knot_v.cols() != d)
    throw std::invalid_argument("hermite_sample: knots need K >= 1 times and (K, d) values");
  if (Y.rows() != n || V.rows() != n || A.rows() != n || Y.cols() != d || V.cols() != d ||
      A.cols() != d)
    throw std::invalid_argument("hermite_sample: outputs must be (n, d)");
  const double* T = knot_t.data();
  for (Eigen::Index j = 0; j < n; ++j) {
    const double tj = t(j);
    if (K == 1 || tj <= T[0] || tj >= T[K - 1]) {  // the hold
      Y.row(j) = (K == 1 || tj <= T[0]) ? knot_y.row(0) : knot_y.row(K - 1);
      V.row(j).setZero();
      A.row(j).setZero();
      continue;
    }
    const Eigen::Index i =
        std::clamp<Eigen::Index>(std::upper_bound(T, T + K, tj) - T - 1, 0, K - 2);
    const double h = T[i + 1] - T[i];
    const double s = std::clamp((tj - T[i]) / h, 0.0, 1.0);
    const double s2 = s * s, s3 = s2 * s, s4 = s3 * s, s5 = s4 * s;
    // Quintic Hermite basis with zero end accelerations and its s-derivatives.
    const double h00 = 1 - 10 * s3 + 15 * s4 - 6 * s5;
    const double h10 = s - 6 * s3 + 8 * s4 - 3 * s5;
    const double h11 = -4 * s3 + 7 * s4 - 3 * s5;
    const double d00 = -30 * s2 + 60 * s3 - 30 * s4;
    const double d10 = 1 - 18 * s2 + 32 * s3 - 15 * s4;
    const double d11 = -12 * s2 + 28 * s3 - 15 * s4;
    const double a00 = -60 * s + 180 * s2 - 120 * s3;
    const double a10 = -36 * s + 96 * s2 - 60 * s3;
    const double a11 = -24 * s + 84 * s2 - 60 * s3;
    for (Eigen::Index c = 0; c < d; ++c) {
      const double y0 = knot_y(i, c), y1 = knot_y(i + 1, c);
      const double v0 = knot_v(i, c) * h, v1 = knot_v(i + 1, c) * h;  // in segment units
      const double dy = y0 - y1;
      Y(j, c) = y1 + h00 * dy + h10 * v0 + h11 * v1;
      V(j, c) = (d00 * dy + d10 * v0 + d11 * v1) / h;
      A(j, c) = (a00 * dy + a10 * v0 + a11 * v1) / (h * h);
    }
  }
}

}  // namespace pcnmpc
