// Waypoint reference sampling: the quintic Hermite segments of python/pcnmpc/control/reference.py
// (zero end accelerations, knot velocities chosen there), evaluated for all node times at once.
#pragma once

#include <Eigen/Core>

namespace pcnmpc {

using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Knots: times t_k (K, strictly increasing), values y_k and velocities v_k (K, d). At each time
// t_j (n): the value Y, its first and second time derivatives V and A (n, d). Before the first
// and after the last knot the trajectory holds the end value (V = A = 0 there, and at the knots
// themselves at the ends). Y, V and A must have n rows and d columns.
void hermite_sample(const Eigen::Ref<const Eigen::VectorXd>& knot_t,
                    const Eigen::Ref<const RowMatrixXd>& knot_y,
                    const Eigen::Ref<const RowMatrixXd>& knot_v,
                    const Eigen::Ref<const Eigen::VectorXd>& t, Eigen::Ref<RowMatrixXd> Y,
                    Eigen::Ref<RowMatrixXd> V, Eigen::Ref<RowMatrixXd> A);

}  // namespace pcnmpc
