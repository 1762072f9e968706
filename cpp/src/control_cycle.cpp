#include "pcnmpc/control_cycle.hpp"

#include <cmath>
#include <limits>
#include <stdexcept>
#include <utility>

namespace pcnmpc {

namespace {
constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;
}

ControlCycle::ControlCycle(Eskf& eskf, RtiController& rti, const ControlCycleSettings& settings)
    : eskf_(eskf),
      rti_(rti),
      settings_(settings),
      est_(eskf.make_output()),
      t_prev_(std::numeric_limits<double>::quiet_NaN()) {
  const int K = static_cast<int>(settings.knot_t.size());
  if (K < 1 || settings.knot_y.rows() != K || settings.knot_v.rows() != K ||
      settings.knot_y.cols() != 4 || settings.knot_v.cols() != 4)
    throw std::invalid_argument("ControlCycle: knots need K times and K x 4 values and velocities");
  if (settings.hover_thrust.size() != rti.nu())
    throw std::invalid_argument("ControlCycle: hover_thrust needs np entries");
  if (settings.capacity < 0) throw std::invalid_argument("ControlCycle: capacity must be >= 0");
  if (eskf.capacity() > rti.markers().capacity())
    throw std::invalid_argument("ControlCycle: the controller holds fewer markers than the filter");
  const int N = rti.N(), np = static_cast<int>(rti.nu()), M = settings.marker_ids.size();
  node_t_.resize(N + 1);
  Y_.resize(N + 1, 4);
  V_.resize(N + 1, 4);
  A_.resize(N + 1, 4);
  lambdas_.resize(eskf.capacity());
  x_full_.resize(rti.nx());
  cmd_.resize(np);
  using K_ = CycleLogColumn;
  // The Python loop's column names and order (closed_loop._control).
  c_t_ = add_column("t", K_::Float);
  c_true_ = add_column("p_true", K_::Float, 3);
  add_column("q_true", K_::Float, 4);
  add_column("v_true", K_::Float, 3);
  add_column("w_true", K_::Float, 3);
  add_column("thrust_true", K_::Float, np);
  c_est_ = add_column("p_est", K_::Float, 3);
  c_std_ = add_column("p_est_std", K_::Float);
  add_column("p_est_std_xyz", K_::Float, 3);
  add_column("theta_est_std_deg", K_::Float, 3);
  add_column("q_est", K_::Float, 4);
  add_column("v_est", K_::Float, 3);
  add_column("w_est", K_::Float, 3);
  c_cmd_ = add_column("thrust_cmd", K_::Float, np);
  c_input_ = add_column("input", K_::Float, np);
  c_known_ = add_column("markers_known", K_::Int);
  c_weights_ = add_column("marker_weights", K_::Float, M);
  c_qp_ = add_column("qp_ok", K_::Bool);
  add_column("qp_status", K_::Status);
  add_column("qp_iterations", K_::Int);
  add_column("fallback", K_::Bool);
  add_column("solve_us", K_::Float);
  add_column("prepare_us", K_::Float);
  add_column("feedback_us", K_::Float);
  add_column("slack", K_::Float);
  add_column("count_slack", K_::Float);
  add_column("visible_predicted_min", K_::Float);
  c_detected_ = add_column("detected_mask", K_::Bool, M);
  c_map_p_ = add_column("marker_p_est", K_::Float, M, 3);
  c_map_q_ = add_column("marker_q_est", K_::Float, M, 4);
  c_plan_ = add_column("plan_p", K_::Float, N + 1, 3);
  c_revision_ = add_column("settings_revision", K_::Int);
  log_.setZero(settings.capacity, width_);
}

int ControlCycle::add_column(const char* name, CycleLogColumn::Kind kind, int d0, int d1) {
  CycleLogColumn c;
  c.name = name;
  c.offset = width_;
  c.dims = d0 < 0 ? 0 : (d1 < 0 ? 1 : 2);
  c.shape[0] = c.dims >= 1 ? d0 : 1;
  c.shape[1] = c.dims == 2 ? d1 : 1;
  c.width = c.shape[0] * c.shape[1];
  c.kind = kind;
  columns_.push_back(c);
  width_ += c.width;
  return c.offset;
}

// The waypoint reference at the N + 1 node times (Controller._apply_reference_function):
// positions and velocities of the Hermite segments, pure-yaw orientations, the default (zero)
// angular velocities and inputs and hover thrusts the controller was built with.
void ControlCycle::set_reference(double t) {
  const double h = rti_.dt();
  for (int k = 0; k < node_t_.size(); ++k) node_t_[k] = t + h * k;
  hermite_sample(settings_.knot_t, settings_.knot_y, settings_.knot_v, node_t_, Y_, V_, A_);
  RtiReference& r = rti_.reference();
  r.angular_velocity.setZero();
  r.thrust = settings_.hover_thrust.replicate(1, node_t_.size());
  r.input.setZero();
  r.position = Y_.leftCols<3>().transpose();
  r.velocity = V_.leftCols<3>().transpose();
  for (int k = 0; k < node_t_.size(); ++k) {
    const double y = Y_(k, 3);
    r.orientation.col(k) << std::cos(0.5 * y), 0.0, 0.0, std::sin(0.5 * y);
  }
}

const Eigen::VectorXd& ControlCycle::run(
    double t, const Eigen::Ref<const Eigen::VectorXd>& x_true,
    const Eigen::Ref<const Eigen::Matrix<bool, Eigen::Dynamic, 1>>& detected) {
  const int N = rti_.N(), np = static_cast<int>(rti_.nu()), M = settings_.marker_ids.size();
  if (x_true.size() != 13 + np)
    throw std::invalid_argument("ControlCycle.run: x_true must have 13 + np entries");
  if (detected.size() != M)
    throw std::invalid_argument("ControlCycle.run: detected needs one entry per scenario marker");
  if (rows_ >= log_.rows()) throw std::length_error("ControlCycle.run: the log is full");

  // The filter's estimate and map (eq. 17 weights from the covariance traces).
  eskf_.output(est_);
  const int n = est_.num_markers;
  const double mu = std::as_const(rti_).settings().mu;  // the const read: no revision bump
  for (int i = 0; i < n; ++i) lambdas_[i] = std::exp(-mu * est_.traces[i]);
  rti_.markers().set(est_.positions.leftCols(n), lambdas_.head(n), no_normals_);

  // The thrusts are not measured: the last command completes the state (the paper's choice).
  x_full_.head<13>() = est_.x;
  x_full_.tail(np) = rti_.solution().thrust_command;
  const bool first = std::isnan(t_prev_);
  if (first && x_full_.allFinite()) rti_.initialize(x_full_);
  set_reference(t);
  rti_.prepare(first ? 0.0 : std::max(t - t_prev_, 0.0));
  t_prev_ = t;
  cmd_ = rti_.feedback(x_full_);

  // The log row.
  auto row = log_.row(rows_);
  const RtiStats& st = rti_.stats();
  row[c_t_] = t;
  row.segment(c_true_, 13 + np) = x_true.transpose();
  row.segment<3>(c_est_) = est_.x.head<3>().transpose();
  const Eigen::Matrix<double, 15, 1> sd = est_.P_body.diagonal().cwiseMax(0.0).cwiseSqrt();
  const double a = sd[0], b = sd[1], c = sd[2];
  row[c_std_] = std::sqrt((a * a + b * b + c * c) / 3.0);
  row.segment<3>(c_std_ + 1) = sd.head<3>().transpose();
  row.segment<3>(c_std_ + 4) = (sd.segment<3>(3) * kRadToDeg).transpose();
  row.segment<10>(c_std_ + 7) = est_.x.segment<10>(3).transpose();  // q, v, w
  row.segment(c_cmd_, np) = cmd_.transpose();
  row.segment(c_input_, np) = rti_.solution().u0.transpose();
  row[c_known_] = n;
  // Per scenario marker: its slot in the filter's map (ids are few: a linear search).
  for (int j = 0; j < M; ++j) {
    int s = -1;
    for (int i = 0; i < n; ++i)
      if (est_.ids[i] == settings_.marker_ids[j]) s = i;
    row[c_weights_ + j] = s >= 0 ? lambdas_[s] : 0.0;
    row[c_detected_ + j] = detected[j] ? 1.0 : 0.0;
    const double nan = std::numeric_limits<double>::quiet_NaN();
    for (int k = 0; k < 3; ++k) row[c_map_p_ + 3 * j + k] = s >= 0 ? est_.positions(k, s) : nan;
    for (int k = 0; k < 4; ++k) row[c_map_q_ + 4 * j + k] = s >= 0 ? est_.quaternions(k, s) : nan;
  }
  row[c_qp_] = st.status == RtiStatus::Success ? 1.0 : 0.0;
  row[c_qp_ + 1] = static_cast<double>(st.status);
  row[c_qp_ + 2] = st.qp_iterations;
  row[c_qp_ + 3] = st.fallback ? 1.0 : 0.0;
  row[c_qp_ + 4] = st.prepare_us + st.feedback_us;
  row[c_qp_ + 5] = st.prepare_us;
  row[c_qp_ + 6] = st.feedback_us;
  row[c_qp_ + 7] = st.slack_max;
  row[c_qp_ + 8] = settings_.margin_count ? st.margin_slack_max : st.slack_max;
  row[c_qp_ + 9] = st.visible_predicted_min;
  const Eigen::MatrixXd& X = rti_.solution().x;
  for (int k = 0; k <= N; ++k) row.segment<3>(c_plan_ + 3 * k) = X.col(k).head<3>().transpose();
  row[c_revision_] = static_cast<double>(rti_.settings_revision());
  ++rows_;
  return cmd_;
}

}  // namespace pcnmpc
