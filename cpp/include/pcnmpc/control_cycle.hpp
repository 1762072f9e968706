// One control cycle of the closed loop in one call: the filter's estimate and map to the
// controller (eq. 17 weights), the waypoint reference at the plan's nodes, prepare and feedback,
// and the cycle's log row into a buffer allocated once. The Python loop (loop/closed_loop.py)
// keeps the general path (callbacks, policies, ground truth); this is its default case.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "pcnmpc/eskf.hpp"
#include "pcnmpc/reference.hpp"
#include "pcnmpc/rti.hpp"

namespace pcnmpc {

struct ControlCycleSettings {
  // Waypoint knots of the reference (control/reference.py): times (K), [x y z yaw] values and
  // velocities (K x 4).
  Eigen::VectorXd knot_t;
  RowMatrixXd knot_y, knot_v;
  Eigen::VectorXd hover_thrust;  // np: the reference's thrusts at every node (zero rates, spin)
  Eigen::VectorXi marker_ids;  // the scenario's markers, in its order (the log's per-marker columns)
  bool margin_count = false;   // count_slack column: the margin rows' slack (else the sigmoid's)
  int capacity = 0;            // log rows
};

// One entry of the log row: `width` doubles from `offset`, read as an array of `shape`
// (dims 0: a scalar, 1: shape[0] values, 2: shape[0] x shape[1], row-major).
struct CycleLogColumn {
  std::string name;
  int offset = 0, width = 1;
  int dims = 0;
  int shape[2] = {1, 1};
  enum Kind { Float, Int, Bool, Status } kind = Float;
};

class ControlCycle {
 public:
  // eskf and rti must outlive this object (the binding keeps them alive).
  ControlCycle(Eskf& eskf, RtiController& rti, const ControlCycleSettings& settings);

  // The cycle at time t: x_true (13 + np) is the simulator's state (logged only), detected (M)
  // the scenario markers of the latest camera frame. Returns the thrust command (np), finite and
  // within the bounds (the controller's guarantee). Throws std::length_error when the log is full.
  const Eigen::VectorXd& run(double t, const Eigen::Ref<const Eigen::VectorXd>& x_true,
                             const Eigen::Ref<const Eigen::Matrix<bool, Eigen::Dynamic, 1>>& detected);

  int rows() const { return rows_; }
  int capacity() const { return static_cast<int>(log_.rows()); }
  const std::vector<CycleLogColumn>& columns() const { return columns_; }
  // rows() x width, row-major; the columns() give the layout.
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>& log() const {
    return log_;
  }
  // The controller's last cycle time, or NaN before the first (the Python Controller's state).
  double last_time() const { return t_prev_; }
  const EskfOutput& estimate() const { return est_; }

 private:
  int add_column(const char* name, CycleLogColumn::Kind kind, int d0 = -1, int d1 = -1);
  void set_reference(double t);

  Eskf& eskf_;
  RtiController& rti_;
  ControlCycleSettings settings_;
  EskfOutput est_;
  Eigen::VectorXd node_t_, lambdas_, x_full_, cmd_;
  RowMatrixXd Y_, V_, A_;
  Eigen::Matrix3Xd no_normals_;
  double t_prev_;
  std::vector<CycleLogColumn> columns_;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> log_;
  int rows_ = 0, width_ = 0;
  // Column offsets, in the order run() writes them.
  int c_t_, c_true_, c_est_, c_std_, c_cmd_, c_input_, c_known_, c_weights_, c_qp_, c_detected_,
      c_map_p_, c_map_q_, c_plan_, c_revision_;
};

}  // namespace pcnmpc
