// Error-state Kalman filter SLAM of paper Sec. III: body state, IMU-rate prediction, gyro and
// accelerometer updates, marker pose updates (eqs. 10-12) and a map of marker poses.
//
// Nominal state: body p (world), q (body -> world), v (world), w (body), a (world), then per marker
// slot p_i (world), q_i (marker -> world). Error state, size 15 + 6 n:
//   [dp, dtheta, dv, dw, da, (dp_i, dtheta_i) for each marker], q = q_ref (x) Exp(dtheta).
// Deviation from paper eq. 4: v and a are kept in the world frame. The state is equivalent
// (v_B = R^T v_W), but the constant-acceleration prediction is then linear in p, v, a and the
// controller's layout (world-frame velocity) needs no conversion. The accelerometer still observes
// the specific force R^T (a - g) = a_B - R^T g.
//
// Marker weights (paper eq. 17, lambda_i = exp(-mu tr_i)): tr_i is the trace of the marker's 6x6
// covariance block plus an aging term 6 * marker_aging_noise * max(0, t - t_seen - grace) that
// grows while the marker is not observed. The aging term lives only in the reported trace, not in
// P, so it does not touch the consistency of what is seen, and the map keeps its memory: a marker
// that comes back still corrects the drift of the body.
// Markers are static, but P gets a small marker process noise (marker_process_noise_*): it stands
// for the systematic error of the pose front end (IPPE poses averaged with covariances evaluated
// at the noisy poses are biased by mm and mrad), without which the map grows overconfident over
// time (marker NEES 8 -> 18 in 8 s on the MuJoCo world with the geometric camera; bounded near 9
// with it; the NEES on unbiased measurements stays in its band).
//
// Covariance reset after each injection: to the right-invariant error coordinates of the new
// estimate (see Eskf::inject), which keeps global yaw and translation unobservable, as they are;
// the plain ESKF reset lets the filter gain spurious yaw information and grow overconfident.
//
// Two-mode marker poses (IPPE ambiguity, issue 12): a small or oblique tag's corners fit two poses
// (the true one and its mirror about the line of sight). With a MarkerAlternative the filter
// - maps a new id by confirmed hypothesis: both modes of each confirmation sighting are taken to
//   the world through the body pose; two hypotheses (seeded by the first sighting's modes) are
//   scored by how well later sightings agree with them (the true mode stays fixed in the world,
//   the mirror swings with the viewpoint); confirmation needs a hypothesis every sighting agreed
//   with (Mahalanobis within gate_marker). A tag still ambiguous then is mapped with the better
//   hypothesis, its orientation block inflated by the two-hypothesis moment w d d^T, and is fused
//   on position only (gate_marker_position) while the tracking goes on, until one hypothesis has
//   posterior weight above 1 - marker_hypothesis_resolved (the mapped orientation is then kept or
//   replaced by the other one);
// - recovers a marker mapped on the wrong mode: when its observations are rejected again and again
//   (marker_recovery_rejections in a row) while the position innovation is consistent, the mapped
//   orientation is lost. When it sits near one mode of the observation and far from the other
//   (the mirror case) the marker is re-initialised from the far mode, else from the chosen one,
//   and tracked as ambiguous while the modes differ (EskfStats::markers_reinitialized). A
//   position-inconsistent rejection (an outlier) neither counts nor breaks the count.
//
// Capacity n is fixed at construction; all storage is allocated there. Prediction touches the
// body block and its cross terms only (O(n)); an update costs O((15 + 6 n)^2), except the IMU
// updates with defer_marker_blocks (O(n), the marker blocks brought up to date once per frame).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <vector>

namespace pcnmpc {

using Matrix15d = Eigen::Matrix<double, 15, 15>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;
using Vector13d = Eigen::Matrix<double, 13, 1>;

struct EskfSettings {
  // Process noise: densities of the white noise driving the random walks of w and a. With 2, one
  // 500 Hz step allows (1 sigma) 45 rad/s^2 of angular acceleration and 45 m/s^3 of jerk.
  double angular_acceleration_noise = 2.0;  // rad/s^2/sqrt(Hz)
  double jerk_noise = 2.0;                  // m/s^3/sqrt(Hz)
  // Marker process noise, applied to every marker in P (0: exactly static markers). The defaults
  // absorb the front end's pose biases (see the top of this file).
  double marker_process_noise_position = 1e-3;  // m/sqrt(s)
  double marker_process_noise_rotation = 2e-3;  // rad/sqrt(s)
  // Aging of the weight trace of an unobserved marker, per axis and second (m^2/s and rad^2/s).
  // 0.5 with mu = 1: lambda < 0.1 about 0.8 s after the marker was last seen (formats.md mu).
  double marker_aging_noise = 0.5;
  double marker_visibility_grace = 0.05;  // s without observation before aging starts (3 frames)
  // A new id is mapped when it has been seen at this many distinct times within the window
  // (1: at first sighting, as in the paper). 2 keeps one-frame ghosts (a wrong id) off the map.
  int marker_confirmations = 2;
  double marker_confirmation_window = 0.1;  // s
  // IMU white noise per sample (platform imu section).
  double gyro_noise = 0.02;  // rad/s
  double accel_noise = 0.1;  // m/s^2
  double gravity = 9.81;     // m/s^2, world -z
  // Mahalanobis gates on the normalised innovation squared (chi-square 99 %).
  double gate_gyro = 11.345;    // 3 dof
  double gate_accel = 11.345;   // 3 dof
  double gate_marker = 16.812;  // 6 dof
  double gate_marker_position = 11.345;  // 3 dof: position-only updates and the recovery test
  // Marker recovery: consecutive mirror-like rejections before a marker is re-initialised.
  int marker_recovery_rejections = 5;
  // Posterior weight of the other hypothesis below which a marker's orientation counts resolved.
  double marker_hypothesis_resolved = 0.01;
  // Gate lock-out recovery: a spike is one sample, a model gone wrong (an aggressive manoeuvre the
  // random walks did not expect) rejects sample after sample. After this many consecutive gyro or
  // accelerometer rejections the filter trusts the sensor: it inflates the covariance of w or a by
  // the innovation and fuses the sample (counted in EskfStats::*_recoveries).
  int imu_lockout_samples = 5;
  double variance_floor = 1e-12;  // lower bound of every diagonal entry of P
  double max_dt = 0.002;          // longest prediction sub-step, s; longer predictions are split
  // Initial standard deviations at reset().
  double initial_position_sigma = 0.01;          // m
  double initial_attitude_sigma = 0.01;          // rad
  double initial_velocity_sigma = 0.05;          // m/s
  double initial_angular_velocity_sigma = 0.05;  // rad/s
  double initial_acceleration_sigma = 0.5;       // m/s^2
  // Body-only operations (prediction, gyro and accelerometer updates) keep the body block exact
  // and defer their effect on the marker blocks to the next read of them (see Eskf::flush): O(n)
  // instead of O((15 + 6 n)^2) per IMU update. Equal to the direct path up to rounding and terms
  // second order in the IMU updates' marker corrections d: an update with some |d| above
  // defer_max_correction (m, rad; the first samples after a frame) takes the direct path.
  bool defer_marker_blocks = true;
  double defer_max_correction = 1e-6;

  // Throws std::invalid_argument naming the first bad field.
  void validate() const;
};

enum class EskfStatus : int {
  Accepted = 0,       // fused (or, for predict, propagated)
  Initialized,        // first sighting of a marker: the state was augmented
  RejectedGate,       // innovation outside the chi-square gate
  RejectedNonFinite,  // NaN or inf in the time or the measurement
  RejectedInvalid,    // covariance not positive definite, zero quaternion, numerical failure
  Stale,              // timestamp older than the filter time: dropped
  IgnoredCapacity,    // new marker but every slot is taken
  Pending,            // new marker seen, not yet confirmed (marker_confirmations)
  NotInitialized,     // reset() has not been called
};

const char* to_string(EskfStatus s);

struct EskfStats {
  std::int64_t predictions = 0;                       // prediction sub-steps
  std::int64_t gyro_accepted = 0, gyro_rejected = 0;  // rejected: by the gate
  std::int64_t accel_accepted = 0, accel_rejected = 0;
  std::int64_t gyro_recoveries = 0, accel_recoveries = 0;  // gate lock-outs ended
  std::int64_t marker_accepted = 0, marker_rejected = 0;
  std::int64_t markers_initialized = 0, markers_ignored = 0;  // augmented / over capacity
  std::int64_t markers_unconfirmed = 0;  // sightings of not yet confirmed new ids
  std::int64_t markers_ambiguous = 0;    // mapped while both IPPE hypotheses had weight
  std::int64_t markers_resolved = 0;     // ambiguous markers whose orientation resolved
  std::int64_t markers_flipped = 0;      // ... resolved on the other hypothesis than mapped
  std::int64_t markers_reinitialized = 0;      // marker recovery (orientation lock-out ended)
  std::int64_t marker_position_only = 0;       // position-only updates fused (ambiguous markers)
  std::int64_t candidates_restarted = 0;  // confirmation sightings that disagreed: restarted
  std::int64_t imu_updates_deferred = 0;  // defer_marker_blocks: marker blocks deferred
  std::int64_t imu_updates_direct = 0;    // ... applied directly (|d| > defer_max_correction)
  std::int64_t nonfinite = 0, invalid = 0, stale = 0, not_initialized = 0;
  double last_nis_gyro = 0.0, last_nis_accel = 0.0, last_nis_marker = 0.0;
  double last_predict_us = 0.0, total_predict_us = 0.0;  // predict(t) calls that moved time
  double last_update_us = 0.0, total_update_us = 0.0;    // measurement updates (any kind)
};

// What the controller needs, in its layout. Sized for the capacity by Eskf::make_output().
struct EskfOutput {
  double t = 0.0;
  Vector13d x = Vector13d::Zero();                         // p, q [w x y z], v world, w body
  Eigen::Vector3d acceleration = Eigen::Vector3d::Zero();  // world
  Matrix15d P_body = Matrix15d::Zero();
  int num_markers = 0;  // the first num_markers entries below are valid
  Eigen::VectorXi ids;
  Eigen::Matrix3Xd positions;    // world
  Eigen::Matrix4Xd quaternions;  // [w x y z], marker -> world
  Eigen::VectorXd traces;        // weight traces (covariance block + aging)
};

struct EskfBodyState {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
  Eigen::Vector3d v = Eigen::Vector3d::Zero();  // world
  Eigen::Vector3d w = Eigen::Vector3d::Zero();  // body
  Eigen::Vector3d a = Eigen::Vector3d::Zero();  // world
};

// The other IPPE pose of the same corners (the mirror mode) in the body frame, with the
// posterior weight the front end gave it, and the chosen mode's own covariance (the cov passed
// with the chosen pose may carry the two-mode moment inflation; the hypothesis tests need the
// modes' own first-order covariances).
struct MarkerAlternative {
  Eigen::Vector3d p_B = Eigen::Vector3d::Zero();
  Eigen::Vector4d q_B_wxyz = Eigen::Vector4d(1.0, 0.0, 0.0, 0.0);
  Matrix6d cov = Matrix6d::Identity();         // this mode's own covariance
  Matrix6d cov_chosen = Matrix6d::Identity();  // the chosen mode's own covariance
  double weight = 0.0;         // posterior weight of this mode (corners and prediction), [0, 1]
  double corner_weight = 0.0;  // its weight by the corner likelihood alone, [0, 1]
};

// Predicted pose of a mapped marker in the body frame and its predictive covariance H P H^T
// (6x6 of [position, rotation vector], without the measurement noise).
struct MarkerPrediction {
  Eigen::Vector3d p_B = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q_B = Eigen::Quaterniond::Identity();
  Matrix6d S = Matrix6d::Zero();
  bool ambiguous = false;  // mapped, orientation not resolved yet
};

class Eskf {
 public:
  static constexpr int kBody = 15;
  // Offsets of the body blocks in the error state.
  static constexpr int kP = 0, kTheta = 3, kV = 6, kW = 9, kA = 12;

  explicit Eskf(int capacity, const EskfSettings& settings = EskfSettings());

  // Clears the map and starts at time t with the initial covariance of the settings (a = 0).
  void reset(double t, const Eigen::Vector3d& p, const Eigen::Quaterniond& q,
             const Eigen::Vector3d& v = Eigen::Vector3d::Zero(),
             const Eigen::Vector3d& w = Eigen::Vector3d::Zero());

  // Propagates to time t with constant w and a, in sub-steps of at most max_dt.
  EskfStatus predict(double t);
  // Each update first predicts to t. Samples older than the filter time are dropped (Stale).
  EskfStatus update_gyro(double t, const Eigen::Vector3d& w_meas);
  EskfStatus update_accel(double t, const Eigen::Vector3d& f_meas);  // specific force, body
  // k IMU samples in time order, each predicted to and fused as update_gyro then update_accel:
  // the per-sample loop in one call (one call per physics batch). t (k), gyro and accel k x 3.
  // Writes the statuses (gyro, accel) of sample i to status_out[2 i], [2 i + 1] when given.
  void process_imu_batch(
      const Eigen::Ref<const Eigen::VectorXd>& t,
      const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& gyro,
      const Eigen::Ref<const Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>>& accel,
      EskfStatus* status_out = nullptr);
  // Pose of marker `id` in the body frame; cov: 6x6 of [position, rotation vector] with the
  // local perturbation q_B (x) Exp(dtheta) (paper eqs. 10-12). First sighting augments the state.
  EskfStatus update_marker(double t, int id, const Eigen::Vector3d& p_B,
                           const Eigen::Vector4d& q_B_wxyz, const Matrix6d& cov);
  // The same with the other IPPE mode of the corners (see the top of this file); alt may be null.
  EskfStatus update_marker(double t, int id, const Eigen::Vector3d& p_B,
                           const Eigen::Vector4d& q_B_wxyz, const Matrix6d& cov,
                           const MarkerAlternative* alt);
  // Prediction of a mapped marker at the filter time (no prediction step); false if unknown.
  bool predict_marker(int id, MarkerPrediction& out) const;
  bool marker_ambiguous(int slot) const { return slot >= 0 && slot < n_ && tracking_[slot] != 0; }

  void set_settings(const EskfSettings& settings);  // validates; keeps the state
  const EskfSettings& settings() const { return settings_; }
  const EskfStats& stats() const { return stats_; }
  void reset_stats() { stats_ = EskfStats(); }

  bool initialized() const { return initialized_; }
  double time() const { return t_; }
  int capacity() const { return capacity_; }
  int num_markers() const { return n_; }
  int dim() const { return kBody + 6 * n_; }

  const EskfBodyState& body() const { return x_; }
  Vector13d controller_state() const;  // p, q [w x y z], v world, w body
  Matrix15d covariance_body() const { return P_.topLeftCorner<kBody, kBody>(); }
  // Active block of the error-state covariance, dim() x dim() (applies the deferred terms).
  Eigen::Block<const Eigen::MatrixXd> covariance() const {
    flush();
    return static_cast<const Eigen::MatrixXd&>(P_).topLeftCorner(dim(), dim());
  }

  int marker_id(int slot) const { return ids_[slot]; }
  int slot_of(int id) const;  // -1 when unknown
  const Eigen::Vector3d& marker_position(int slot) const { return mp_[slot]; }
  const Eigen::Quaterniond& marker_attitude(int slot) const { return mq_[slot]; }
  Matrix6d marker_covariance(int slot) const;
  double marker_last_seen(int slot) const { return t_seen_[slot]; }
  double marker_trace(int slot) const;  // weight trace: covariance block + aging

  EskfOutput make_output() const;      // allocates, once
  void output(EskfOutput& out) const;  // fills preallocated storage, no allocation

  // Models, public for tests and reuse.
  // One prediction step of the nominal body state and its exact error-state transition.
  static void propagate(const EskfBodyState& x, double dt, EskfBodyState& x_next,
                        Matrix15d* F_next_x = nullptr);
  // Specific force R^T (a - g) with its Jacobian w.r.t. the body error state.
  static Eigen::Vector3d accel_model(const EskfBodyState& x, double gravity,
                                     Eigen::Matrix<double, 3, 15>* H_f_x = nullptr);
  // Marker pose in the body frame h = (R^T (p_i - p), q^-1 (x) q_i) and the Jacobian of
  // [h_p; Log(h(x_ref)^-1 (x) h(x))] w.r.t. [dp, dtheta, dp_i, dtheta_i] (paper eq. 12, D = I).
  static void marker_model(const Eigen::Vector3d& p, const Eigen::Quaterniond& q,
                           const Eigen::Vector3d& p_i, const Eigen::Quaterniond& q_i,
                           Eigen::Vector3d& h_p, Eigen::Quaterniond& h_q,
                           Eigen::Matrix<double, 6, 12>* H_h_x = nullptr);
  // Process noise of one step of length dt (body block).
  Matrix15d process_noise(double dt) const;

 private:
  template <int M>
  EskfStatus kalman_update(const Eigen::Matrix<double, M, 1>& r,
                           const Eigen::Matrix<double, M, M>& R, const int* offsets,
                           const Eigen::Matrix<double, M, 3>* blocks, int nblocks, double gate,
                           double* nis_out);
  // S symmetrised, its Cholesky factor, the NIS of r and the gate (the statuses of both
  // updates); S^-1 in Sinv when accepted.
  template <int M>
  EskfStatus gate_innovation(Eigen::Matrix<double, M, M>& S, const Eigen::Matrix<double, M, 1>& r,
                             double gate, double* nis_out, Eigen::Matrix<double, M, M>& Sinv);
  // The gyro and accelerometer updates with defer_marker_blocks (H on body columns only).
  template <int M>
  EskfStatus body_update(const Eigen::Matrix<double, M, 1>& r, const Eigen::Matrix<double, M, M>& R,
                         const int* offsets, const Eigen::Matrix<double, M, 3>* blocks, int nblocks,
                         double gate, double* nis_out);
  // Applies the deferred body-only operations to the marker blocks of P (logically const).
  void flush() const;
  // Marker slot s's cross block with the body and its own block, deferred terms included.
  void marker_blocks(int s, Eigen::Matrix<double, 15, 6>* Pbi, Matrix6d* Pii) const;
  void clear_deferred() const;
  EskfStatus check_time(double t);
  void predict_step(double dt);
  template <int M>
  void inject(int N);
  // World-frame pose hypotheses of one tag (its two IPPE modes), scored over sightings.
  struct Hypothesis {
    Eigen::Vector3d p = Eigen::Vector3d::Zero();
    Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
    Matrix6d cov = Matrix6d::Zero();  // [dp world, dtheta local]
    double log_w = 0.0;
    bool alive = false;
  };
  struct Tracker {
    Hypothesis h[2];
    int agreed[2] = {0, 0};  // sightings each hypothesis agreed with (the seed included)
  };
  struct Sighting {  // the modes of one observation in the world frame
    int n = 0;
    Eigen::Vector3d p[2];
    Eigen::Quaterniond q[2];
    Matrix6d cov[2];
    double log_w[2] = {0.0, 0.0};
  };
  void to_world(const Eigen::Vector3d& p_B, const Eigen::Quaterniond& q_B, const Matrix6d& cov,
                Eigen::Vector3d& p_W, Eigen::Quaterniond& q_W, Matrix6d& cov_W) const;
  void make_sighting(const Eigen::Vector3d& p_B, const Eigen::Quaterniond& q_B,
                     const Matrix6d& cov, const MarkerAlternative* alt, Sighting& s) const;
  static void seed(Tracker& tr, const Sighting& s);
  // Scores and fuses a sighting; returns the mode index each hypothesis matched (-1: disagreed).
  void track(Tracker& tr, const Sighting& s, int match[2]) const;
  // Weight of hypothesis k's rival (0 when it is dead or merged with k).
  double rival_weight(const Tracker& tr, int k) const;
  EskfStatus new_marker(double t, int id, const Eigen::Vector3d& p_B, const Eigen::Quaterniond& q_B,
                        const Matrix6d& cov, const MarkerAlternative* alt);
  EskfStatus ambiguous_update(double t, int slot, const Eigen::Vector3d& p_B,
                              const Eigen::Quaterniond& q_B, const Matrix6d& cov,
                              const MarkerAlternative* alt);
  void augment(int id, double t, const Eigen::Vector3d& p_B, const Eigen::Quaterniond& q_B,
               const Matrix6d& cov);
  // Re-initialises slot s in place from a body-frame pose (as augment, cross terms renewed).
  void reinitialize(int s, double t, const Eigen::Vector3d& p_B, const Eigen::Quaterniond& q_B,
                    const Matrix6d& cov);
  // Inflates slot s's covariance block by w d d^T (two-hypothesis moment).
  void inflate(int s, double w, const Vector6d& d);

  EskfSettings settings_;
  EskfStats stats_;
  int capacity_;
  int n_ = 0;
  int gyro_lockout_ = 0, accel_lockout_ = 0;  // consecutive gate rejections
  bool initialized_ = false;
  double t_ = 0.0;
  EskfBodyState x_;
  std::vector<int> ids_;
  std::vector<Eigen::Vector3d> mp_;
  std::vector<Eigen::Quaterniond> mq_;
  std::vector<double> t_seen_;
  struct Candidate {
    int id = -1;
    double t_first = 0.0, t_last = 0.0;
    int count = 0;
    Tracker tracker;
  };
  std::vector<Tracker> trackers_;  // per slot: hypotheses of an ambiguous marker
  std::vector<char> tracking_;     // per slot: orientation not resolved yet
  std::vector<int> mirror_rejections_;  // per slot: orientation-only rejections since accepted
  std::vector<Candidate> candidates_;                 // new ids awaiting confirmation, fixed size
  // (15 + 6 cap)^2, active block top-left. Mutable: const readers flush the deferred terms.
  mutable Eigen::MatrixXd P_;
  mutable Eigen::Matrix<double, 15, Eigen::Dynamic> cross_;  // workspace, 15 x 6 cap
  // Deferred marker blocks (defer_marker_blocks; P_'s marker rows hold their values at the last
  // flush, time 0): P_bm = Phi P_bm0 Delta^T + [Y on the position columns],
  // P_mm = Delta (P_mm0 - P_bm0^T Gamma P_bm0 + P_mb0 Psi + Psi^T P_bm0) Delta^T, Psi on the
  // position columns. See Eskf::flush.
  mutable bool pending_ = false;          // Phi != I
  mutable bool pending_updates_ = false;  // Gamma, Psi, Y, Delta too
  mutable Matrix15d Phi_, Gamma_;
  mutable Eigen::Matrix<double, 15, Eigen::Dynamic> Y_, Psi_;    // 15 x 3 cap
  mutable std::vector<Eigen::Matrix3d> Delta_;                   // per marker rotation, cap
  mutable Eigen::Matrix<double, Eigen::Dynamic, 30> Zf1_, Zf2_;  // flush workspaces, 6 cap x 30
  Eigen::Matrix<double, 3, Eigen::Dynamic> HY_;                  // workspace, 3 x 3 cap
  Eigen::Matrix<double, Eigen::Dynamic, 6> PHt_, K_;  // workspaces, N x M
  Eigen::Matrix<double, Eigen::Dynamic, 12> Z1_, Z2_;  // workspaces, N x (M + 6): the update
  mutable Eigen::Matrix<double, 3, Eigen::Dynamic> rows3_;  // workspace for the prediction
  mutable Eigen::Matrix<double, Eigen::Dynamic, 3> cols3_;  // workspace for the rotations
  std::vector<Eigen::Matrix3d> reset_C_, reset_E_;    // per marker blocks of the reset, cap
  Eigen::VectorXd dx_;
};

}  // namespace pcnmpc
