// Real-time-iteration N-MPC of paper eq. 19 at motor level, with the perception terms of Sec. IV.
//
// One Gauss-Newton SQP step per control cycle, split in prepare() (shift the previous plan,
// linearise, build the OCP-QP except the x0 terms) and feedback(x0) (embed x0, solve the QP, update
// the plan, return the command). The QP is written in the tangent space of the state manifold:
//   dx = [dp (3), dtheta (3, local: q = q_bar (x) Exp(dtheta)), dv (3), dw (3), dgamma (np)],
// so it has 12 + np states per node; the nodes keep unit quaternions (exact retraction).
// x0 is eliminated (nx[0] = 0): its deviation from the linearisation point enters b_0 in feedback.
//
// Objective (eq. 19a), summed over the nodes k = 0..N (the state terms of node 0 are constant):
//   |p - p_r|^2_Wp + |v - v_r|^2_Wv + |Log(q_r^-1 q)|^2_Wq + |w - w_r|^2_Ww + wg |gamma -
//   gamma_r|^2
//   + wu |u - u_r|^2 + w sum_i lambda_i (1 - cos beta_i)
// plus, per node k >= 1, the soft visible-count constraint n_min <= #visible <= n_max (eq. 19h),
// as rows on the visibility margins (CountModel::Margin, default) or the paper's single row on the
// sum of sigmoids (CountModel::Sigmoid), each with the penalty slack_l1 s + 0.5 slack_l2 s^2. Hard:
// thrust bounds on nodes k >= 1 (eq. 19f), rate bounds on every input (eq. 19g).
//
// Why the default is not the paper's row under RTI (fig4_quadrotor flipped over with it): the
// sigmoids (eq. 15) are ~4/nu wide; outside that band their gradient vanishes (far nodes give the
// constraint up: slack without a pull), inside it one linearised step overshoots the band, and a
// count of 2 is met by partial markers on the edges (2 x 0.5 + 1), so the plan rides the edges of
// the image where one more step flips the count. The margins are smooth, nearly linear, never
// flat, and counted markers are truly inside. With them come the perception-only regularisation
// below (view rate, terminal acceleration, tilt cap, proximal terms): the constraint is sampled at
// the nodes and the horizon ends, and without these the plan buys visibility with attitude
// wiggles between nodes and a tilted, accelerating last node.
//
// Command: the thrust command is gamma_0 + u_0 dt_command, clipped to the thrust bounds. Since
// gamma is piecewise linear in the plan (gamma' = u, u piecewise constant over a shooting interval
// longer than the control period), this is exactly the planned thrust at the next controller tick.
#pragma once

#include <cstdint>

#include <Eigen/Core>
#include <algorithm>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "pcnmpc/helper_thread.hpp"
#include "pcnmpc/ocp_qp.hpp"
#include "pcnmpc/perception.hpp"
#include "pcnmpc/platform.hpp"

namespace pcnmpc {

// How the visible-count constraint n_min <= #visible <= n_max (eq. 14a) enters the QP.
//  Sigmoid: the paper's row, sum_i xi_i (eq. 15) linearised, with one soft slack per node.
//  Margin:  the same Boolean constraint written with the visibility margins g_i (perception.hpp):
//           "at least n_min markers in view" is "the n_min-th largest margin >= 0". Each node gets
//           one soft row g_i + J_i dx >= 0 for each of the ceil(n_min) markers with the largest
//           margins at the linearisation point (and g <= 0 for the (n_max + 1)-th when n_max is
//           finite). A marker more than `reach` outside the FoV both now (node 0) and at the node
//           gets no row (its L1 weight fades to 0 between reach / 2 and reach): an unreachable
//           n_min degrades to keeping the markers within reach, never to chasing markers out of
//           reach; a marker in view now is never given up for being hard to keep.
enum class CountModel { Margin, Sigmoid };

struct RtiWeights {
  Vector3d position = Vector3d::Constant(10.0);
  Vector3d velocity = Vector3d::Constant(1.0);
  Vector3d orientation = Vector3d::Constant(1.0);
  Vector3d angular_velocity = Vector3d::Constant(0.1);
  double thrust = 0.01;
  double input = 0.001;
  double vision = 5.0;  // w of eq. 19a
};

// N, T and max_markers are read at construction; everything else may change between two steps.
struct RtiSettings {
  int N = 25;                // shooting intervals
  double T = 2.0;            // horizon, s
  int max_markers = 16;      // marker capacity
  double dt_command = 0.01;  // controller period, s: the command is the plan at t + dt_command
  bool perception = true;    // false: the same controller without the perception terms
  double n_min = 2.0;        // visible-count bounds (eq. 14a); n_max = +inf: no upper bound
  double n_max = std::numeric_limits<double>::infinity();
  double mu = 1.0;  // lambda_i = exp(-mu tr(P_i)) when traces are given (eq. 17)
  // The controller counts a marker only when its whole tag is in the image (a detector rejects cut
  // tags): marker_radius 0.18 m (half the diagonal of a 0.25 m tag) plus a margin of 0.03 tan units
  // for estimation errors. margin = marker_radius = 0 is the paper's eq. 15.
  VisibilitySettings visibility = default_visibility();
  // Exact (L1) and small quadratic penalties of the count slacks: per marker (sigmoid row) or per
  // tan unit of margin (margin rows).
  double slack_l1 = 1000.0;
  double slack_l2 = 1.0;
  // Proximal (trust-region) weights on the pose step of every node, perception only: RTI has no
  // line search, and a full Gauss-Newton step can jump across the visibility sigmoids (~4/nu wide)
  // or, with the count rows active at the far edge of the image (tan is steep there), into an SQP
  // 2-cycle of attitude steps of 0.5 rad that never converges (an attitude weight of 30 let the
  // vehicle drift away holding its last two markers; 300 converges, see the partial-case test).
  double step_penalty_position = 300.0;
  double step_penalty_attitude = 300.0;
  // Warm start the QP from the last solve's multipliers (primal 0 = the shifted plan). Fewer
  // iterations (hexarotor 8 -> 5) but occasional 50-iteration failures with the present solver
  // (its warm start jams; the rows may refer to other markers from one cycle to the next): off.
  bool warm_start_duals = false;
  // The same without the perception rows (perception off: boxes only, nothing re-assigned between
  // cycles): 2 -> 1.3 QP iterations on the bench loop, never a failure there; on.
  bool warm_start_duals_off = true;
  double replan_defect = 1.0;  // a plan with a shooting gap above this is dropped (restart at x0)
  // Threads of prepare(): 2 shares the nodes' linearisation and cost with one helper thread (the
  // same results bit for bit). It pays when a core is free for the helper; with every core busy
  // (a sweep with one worker per core) it costs: 1 by default (docs/qp_speed.md).
  int prepare_threads = 1;
  CountModel count_model = CountModel::Margin;
  int count_rows = 4;  // margin model: QP rows per node (fixed at construction), >= ceil(n_min)
  double reach = 0.5;  // margin model: markers further outside the FoV (tan units) get no row
  // Margin model: each row holds, to first order, over +-swing * T / N around its node, not only
  // at it: g - swing dt |g'| >= 0, g' = dg/dt = J_g [v; w] the rate of the margin along the node's
  // motion (attitude and position). The nodes are 80 ms apart by default: a pitch of 2.6 rad/s
  // swept a marker held at the image edge out between two nodes. 0.5 covers the midpoints of both
  // neighbouring intervals (the one before node 1 included); 0 = rows at the nodes only.
  double swing = 0.5;
  // Perception only: extra weight on the angular velocity. The count rows are sampled at the
  // nodes (every T / N); without it the plan swings the camera between nodes to catch markers at
  // the sampling instants only (cheap attitude wiggles that the continuous view does not have).
  double view_rate_weight = 1.0;
  // Perception only: weight of the terminal acceleration residual |v'_N - a_ref|^2 +
  // |w'_N|^2 (s^2/m^2 ... per (m/s^2)^2). The count rows hold at the last node too, where nothing
  // follows: without it the plan buys the last nodes' visibility with a tilt (the camera looks
  // back) and an acceleration the horizon cuts off. An end state the vehicle can keep (for a
  // quadrotor: level; a tilted hexarotor may stay tilted) removes that.
  double terminal_accel_weight = 10.0;
  // Perception only: soft tilt cap tilt_weight (cos(tilt_max) - cos(tilt))^2 where the tilt
  // exceeds tilt_max: visibility is never bought with a tilt beyond it (never a flip).
  double tilt_max = 0.6;  // rad (34 deg)
  double tilt_weight = 1e4;
  RtiWeights weights;
  QpSettings qp = default_qp_settings();  // check_input is not used: prepare() scans the data

  static VisibilitySettings default_visibility() {
    VisibilitySettings v;
    v.margin = 0.03;
    v.marker_radius = 0.18;
    return v;
  }

  // RTI needs no more accuracy than the linearisation offers: at 3e-5 the loop's QPs take
  // 22-24 % fewer iterations than at 1e-6 and the paper's cases fly the same (30 seeds each,
  // paired: tracking within +-1.6 mm, no seed worse in visibility); 1e-4 saved 5-10 % more
  // but sent one fig2_upper seed on a 0.8 m detour (docs/performance.md, session 6).
  static QpSettings default_qp_settings() {
    QpSettings q;
    q.max_iter = 50;
    q.tol_stat = q.tol_eq = q.tol_ineq = q.tol_comp = 3e-5;
    return q;
  }
};

enum class RtiStatus {
  Success,       // QP solved, plan updated
  QpFailure,     // QP status not Solved: previous (shifted) plan kept
  NonFinite,     // NaN/inf in the QP data or solution: previous plan kept
  InvalidInput,  // bad x0 or settings, or feedback without prepare: previous plan kept
};

const char* to_string(RtiStatus s);

struct RtiStats {
  RtiStatus status = RtiStatus::Success;
  QpStatus qp_status = QpStatus::Solved;
  int qp_iterations = 0;
  double prepare_us = 0.0, feedback_us = 0.0;
  int prepare_helper_nodes = 0;  // node items of the last prepare() the helper thread took
  double res_stat = 0.0, res_eq = 0.0, res_ineq = 0.0, res_comp = 0.0;  // QP KKT residuals
  double defect_max = 0.0;        // largest multiple-shooting gap at the linearisation point
  double slack_max = 0.0;         // largest predicted deficit n_min - count over the nodes
  double margin_slack_max = 0.0;  // margin model: largest margin-row slack of the QP (tan units)
  double visible_now = 0.0;       // smooth visible count at x0
  // min over nodes 1..N of the smooth count (eq. 15, FoV itself) of the new plan, linearised
  // (sigmoid model) or at the linearisation points (margin model)
  double visible_predicted_min = 0.0;
  bool fallback = false;  // the command came from the previous plan or hover
  int consecutive_failures = 0;
  int replans = 0;           // plans dropped for their gaps since construction
  const char* message = "";  // why, when status != Success (static string)
};

// Per-node references (column k for node k); filled with hover at the origin by default.
struct RtiReference {
  Eigen::Matrix3Xd position, velocity, angular_velocity;  // 3 x (N+1)
  Eigen::Matrix4Xd orientation;                           // 4 x (N+1), [w x y z]
  MatrixXd thrust;                                        // np x (N+1), default hover thrusts
  MatrixXd input;                                         // np x N, default 0
};

struct RtiSolution {
  MatrixXd x;               // (13 + np) x (N+1): predicted states, node 0 = the last x0
  MatrixXd u;               // np x N: planned thrust rates
  VectorXd u0;              // first input (rate), within the rate bounds
  VectorXd thrust_command;  // within the thrust bounds, always finite
  VectorXd visible;         // N+1: smooth visible count at the linearisation nodes
};

class RtiController {
 public:
  RtiController(const Platform& model, const RtiSettings& settings = {});
  ~RtiController();

  // Tunables (weights, bounds, nu, ...) may be written between two steps. N, T, max_markers must
  // not change (prepare() reports InvalidInput if they do).
  RtiSettings& settings() {
    ++settings_revision_;  // any write goes through here: callers may cache what they derive
    return settings_;
  }
  const RtiSettings& settings() const { return settings_; }
  // Changes with every mutable access to the settings (never when they are only read).
  std::uint64_t settings_revision() const { return settings_revision_; }
  RtiReference& reference() { return ref_; }
  const RtiReference& reference() const { return ref_; }
  MarkerSet& markers() { return markers_; }
  const MarkerSet& markers() const { return markers_; }
  const CameraGeometry& camera() const { return cam_; }

  int N() const { return N_; }
  double dt() const { return dt_; }   // shooting interval T / N
  Index nx() const { return nx_; }    // 13 + np
  Index ndx() const { return ndx_; }  // 12 + np
  Index nu() const { return nu_; }

  // Drop the plan: the next prepare() starts from x0 held still at hover thrusts.
  void reset();
  // Start the plan from x0 held still (thrusts from x0); used by reset-on-first-call too.
  void initialize(const Eigen::Ref<const VectorXd>& x0);

  // Shift the previous plan by dt_shift seconds (0: re-linearise in place, i.e. one more SQP
  // iteration), linearise, build the QP except the x0 terms.
  void prepare(double dt_shift);
  // Embed the measured state (13 + np), solve, update the plan. Returns the thrust command.
  const VectorXd& feedback(const Eigen::Ref<const VectorXd>& x0);

  const RtiSolution& solution() const { return sol_; }
  const RtiStats& stats() const { return stats_; }
  const OcpQp& qp() const;  // the QP of the last prepare()/feedback() (for tests)
  const OcpQpSolution& qp_solution() const;  // its solution (slacks included; for tests)

  // Tangent-space helpers (exposed for tests): x (+) dx and y (-) x.
  void retract(const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& dx,
               Eigen::Ref<VectorXd> out) const;
  void difference(const Eigen::Ref<const VectorXd>& y, const Eigen::Ref<const VectorXd>& x,
                  Eigen::Ref<VectorXd> out) const;
  // Linearised tangent dynamics at (x, u): dx_next = A dx + B du, where x_next_bar is the node
  // the result is expressed at: rk4(x (+) dx, u + du) (-) x_next_bar ~ b + A dx + B du.
  void linearize_dynamics(const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u,
                          const Eigen::Ref<const VectorXd>& x_next_bar, Eigen::Ref<VectorXd> b,
                          Eigen::Ref<MatrixXd> A, Eigen::Ref<MatrixXd> B);

  // Tests: prepare() (and linearize_dynamics) by the plain evaluation of the same QP data, as it
  // was before the structured one (full RK4 sensitivities times the tangent map, the bearing
  // cost's J'J per marker, every perception term on its own). Equal up to rounding.
  void set_reference_prepare(bool on) { reference_prepare_ = on; }
  bool reference_prepare() const { return reference_prepare_; }

 private:
  bool settings_valid(const char** why) const;  // why: a static string
  void shift(double dt_shift);
  // Workspaces of one thread of prepare() (everything else a node writes is its own QP data).
  struct NodeWork {
    explicit NodeWork(const Platform& model) : data(model) {}
    PlatformData data;
    VectorXd xnext;
    MatrixXd Fx, Fu, FxE;
    VectorXd margin;                  // margins of the markers at one node
    std::vector<RowVector6d> Jg;      // their pose Jacobians
    std::vector<MarginPoint> points;  // what the Jacobians need (marker_margins_and_count)
    Eigen::VectorXi order;            // marker indices by decreasing margin
  };
  void linearize_node(NodeWork& w, const Eigen::Ref<const VectorXd>& x,
                      const Eigen::Ref<const VectorXd>& u, const Eigen::Ref<const VectorXd>& xnb,
                      Eigen::Ref<VectorXd> b, Eigen::Ref<MatrixXd> A, Eigen::Ref<MatrixXd> B);
  // Items 0..n-1 of f(work, item) on the threads of settings_.prepare_threads.
  template <class F>
  void for_nodes(int n, F&& f);
  void build_stage_cost(NodeWork& w, int k);
  void build_count_rows(NodeWork& w, int k, const Matrix3d& R, const Vector3d& p);
  double reach_fade(double g) const;
  void add_terminal_accel_cost(const Matrix3d& R, Eigen::Ref<MatrixXd> Q, Eigen::Ref<VectorXd> q);
  bool qp_data_finite() const;
  double row_scale() const { return std::max(1.0, settings_.slack_l1 / 10.0); }
  void fallback_command(const Eigen::Ref<const VectorXd>& gamma0);
  void finish_command(const Eigen::Ref<const VectorXd>& gamma0,
                      const Eigen::Ref<const VectorXd>& u0);

  Platform model_;
  PlatformData data_;
  RtiSettings settings_;
  std::uint64_t settings_revision_ = 0;
  CameraGeometry cam_;
  MarkerSet markers_;
  RtiReference ref_;
  int N_;
  double T_, dt_;
  Index np_, nx_, ndx_, nu_;
  VectorXd hover_;

  // QPs with (perception) and without (baseline) the visible-count rows: same sizes otherwise.
  OcpQpDims dims_on_, dims_off_;
  std::unique_ptr<OcpQp> qp_on_, qp_off_;
  std::unique_ptr<OcpQpSolution> qsol_on_, qsol_off_;
  std::unique_ptr<OcpQpSolver> solver_on_, solver_off_;
  bool use_on_ = true;  // which QP the last prepare() built
  bool reference_prepare_ = false;

  // The plan (linearisation point) lives in sol_.x / sol_.u.
  bool have_plan_ = false, prepared_ = false, prep_ok_ = false;
  bool plan_solved_ = false;  // the plan came from a solved QP (else: no plan to fall back on)
  VectorXd last_x0_;          // last finite measured state (normalised quaternion)
  bool have_last_x0_ = false;
  MatrixXd A0_full_;             // ndx x ndx: the stage-0 state Jacobian eliminated from the QP
  VectorXd b0_prep_;             // stage-0 defect before the x0 term
  VectorXd nbar_;                // N+1 visible counts at the nodes
  std::vector<RowVector6d> Jn_;  // their pose Jacobians
  int rows_;                     // general rows per node of the perception QP
  VectorXd margin0_;             // margins at node 0 (reach)
  VectorXd defect_;              // N: per-node shooting gaps of the last linearisation
  std::vector<NodeWork> work_;   // [0] the calling thread, [1] the helper of prepare_threads 2
  std::unique_ptr<HelperThread> helper_;  // started by the first prepare() with 2 threads

  // Workspaces.
  VectorXd xnext_, xtmp_, dx0_, dtmp_, utmp_, gamma0_;
  MatrixXd Jt_;  // 6 x ndx: terminal acceleration residual Jacobian
  VectorXd rt_;
  RtiSolution sol_;
  RtiStats stats_;
};

}  // namespace pcnmpc
