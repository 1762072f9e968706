// The default closed loop's events in C++ (python/pcnmpc/loop/closed_loop.py, ClosedLoop._advance,
// is the reference and the general path): the crash check and the control cycle every ctrl_every
// physics steps, the physics and IMU batches between two events, and the geometric camera's
// frames at its rate (projection and gates, pixel noise, the pose path and the marker updates),
// or, for any other camera, the frame's time handed to Python (kFrame). It hands back to Python
// whatever Python must do itself: noise to draw from its generators (the streams stay NumPy's, so
// runs repeat seed for seed), a marker newly mapped, a MuJoCo warning, a crash, the end. The logs
// of frames and detections and the camera's counters are kept here until Python takes them.
//
// Model and data apart: the buffers are sized at construction for the scene; advance()
// allocates only when its logs outgrow what was reserved for the whole run.
#pragma once

#include <Eigen/Core>
#include <array>
#include <vector>

#include "pcnmpc/control_cycle.hpp"
#include "pcnmpc/eskf.hpp"
#include "pcnmpc/frame_fusion.hpp"
#include "pcnmpc/geometric_camera.hpp"
#include "pcnmpc/mujoco_stepper.hpp"
#include "pcnmpc/pose_estimator.hpp"

namespace pcnmpc {

struct LoopRunnerSettings {
  int ctrl_every = 10;              // physics steps per control cycle
  double timestep = 1e-3;           // s, physics
  double cam_period = 1.0 / 30.0;   // s
  double max_distance = 100.0;      // m: "left the envelope"
  double max_tilt_deg = 89.0;       // "flipped over"
  double max_estimate_error = 2.0;  // m: "estimate diverged"
  int ground_geom = 0, vehicle_body = 1;
  // The camera: the pixel noise drawn and the pose path's sigma_c (px), the tags' side (m), the
  // gates, the scene's markers (world poses, ids) and each one's slot in the detected mask (-1:
  // none).
  double pixel_noise = 1.0, sigma_c = 1.0;
  double marker_size = 0.2;
  VisibilityGates gates;
  RowsX3d p_WM;
  RowsX9d R_WM;
  Eigen::VectorXi ids, mask_slot;
  int slots = 0;  // entries of the detected mask (the scenario's markers)
  std::vector<std::array<double, 2>> dropouts;  // [start, end) with no image, s
  int frames_hint = 0;                          // frames of the whole run (log room)
};

enum class LoopEvent : int {
  kDone = 0,     // steps() reached the target
  kCrashed,      // crash_reason() says why; the loop stops
  kWarning,      // MuJoCo raised warning(); the loop stops
  kImuNoise,     // the stepper needs noise rows (MujocoStepper::noise_needed) before going on
  kCameraNoise,  // camera_noise_needed() more standard normals before the next frame
  kMapped,       // the filter mapped a marker: call set_mapped() and go on
  kFrame,        // a camera frame is due (frames not in C++): take it, set_detected(), go on
};

enum class CrashReason : int { kNone = 0, kGround, kEnvelope, kFlipped, kDiverged };

class LoopRunner {
 public:
  // The objects must outlive this one (the binding keeps them alive). fusion, pose and camera:
  // the geometric camera's frames in C++, or all null (kFrame at every frame). Throws
  // std::invalid_argument on inconsistent settings.
  LoopRunner(MujocoStepper& stepper, Eskf& filter, ControlCycle& cycle, FrameFusion* fusion,
             const PoseEstimator* pose, const CameraModel* camera,
             const LoopRunnerSettings& settings);

  // Where the Python loop is: physics steps done, the next camera time, the markers whose first
  // mapping it has noted, and whether the frames are taken here (else kFrame; needs the camera
  // objects). A new start (no event pending).
  void start(int steps, double next_cam, int mapped, bool cpp_frames);
  bool frames_in_cpp() const { return fusion_ != nullptr; }
  // Runs up to `target` steps (a control tick ends a run only at the target) or the next event.
  // Call it again after kImuNoise, kCameraNoise, kMapped and kFrame (having done what they ask).
  LoopEvent advance(int target);

  int steps() const { return steps_; }
  double next_cam() const { return next_cam_; }
  void set_mapped(int mapped) { mapped_ = mapped; }
  CrashReason crash_reason() const { return crash_; }
  int warning() const { return warning_; }

  // Standard normals of the camera's pixel noise, drawn ahead by the caller in its generator's
  // order; consumed 8 per visible tag, in the order of the tags of each frame.
  int camera_noise_needed() const;
  void add_camera_noise(const double* z, int n);
  // The normals not consumed yet (handed back when the loop leaves this path).
  int camera_noise_left() const { return static_cast<int>(normals_.size() - head_); }
  const double* camera_noise() const { return normals_.data() + head_; }
  void clear_camera_noise();

  // Since the last clear_logs(): frames (t, p_WB (3), q_WB (4) true) and accepted detections
  // (t, id, corners (8)), row-major.
  int frames_logged() const { return static_cast<int>(frames_.size() / 8); }
  const double* frame_rows() const { return frames_.data(); }
  int detections_logged() const { return static_cast<int>(dets_.size() / 10); }
  const double* detection_rows() const { return dets_.data(); }
  void clear_logs();

  // Counters since the last clear_counters(): frames, frames dropped, frames that reached the
  // camera, tags observed, ambiguous, rejects by PoseReject code.
  struct Counters {
    int frames = 0, dropped = 0, camera_frames = 0, observations = 0, ambiguous = 0;
    std::array<int, 7> rejected{};
  };
  const Counters& counters() const { return counters_; }
  void clear_counters() { counters_ = Counters(); }

  // The last frame: its time, whether it was dropped, its tags (ids, noisy corners n x 8, reject
  // codes), and its timings (noise and gates, pose path and updates, ms).
  double last_frame_time() const { return last_t_; }
  bool last_frame_dropped() const { return last_dropped_; }
  int last_frame_tags() const { return last_n_; }
  const int* last_frame_ids() const { return last_ids_.data(); }
  const double* last_frame_corners() const { return last_C_.data(); }
  const int* last_frame_reject() const { return last_reject_.data(); }
  double last_detect_ms() const { return detect_ms_; }
  double last_pose_ms() const { return pose_ms_; }
  bool any_frame() const { return any_frame_; }
  // The detected mask of the latest frame (the scenario's markers), what the cycle is given.
  const Eigen::Matrix<bool, Eigen::Dynamic, 1>& detected() const { return detected_; }
  void set_detected(const Eigen::Ref<const Eigen::Matrix<bool, Eigen::Dynamic, 1>>& mask);

 private:
  CrashReason check_crash();
  void frame(double t);

  MujocoStepper& stepper_;
  Eskf& filter_;
  ControlCycle& cycle_;
  FrameFusion* fusion_;
  const PoseEstimator* pose_;
  const CameraModel* camera_;
  LoopRunnerSettings settings_;

  enum class Phase { kTop, kFeed, kCamera, kFrameTaken } phase_ = Phase::kTop;
  bool cpp_frames_ = false;
  int steps_ = 0, cycle_step_ = -1, mapped_ = 0, pending_n_ = 0, pending_warning_ = -1;
  double next_cam_ = 0.0;
  CrashReason crash_ = CrashReason::kNone;
  int warning_ = -1;

  Eigen::VectorXd x_true_;
  Eigen::Matrix<bool, Eigen::Dynamic, 1> detected_;
  std::vector<double> normals_;
  size_t head_ = 0;
  std::vector<double> frames_, dets_;
  Counters counters_;
  // The frame's workspaces (the scene's markers at most) and the last frame.
  std::vector<int> index_, ids_;
  RowsX8d corners_;
  std::vector<double> sigma_;
  double last_t_ = 0.0, detect_ms_ = 0.0, pose_ms_ = 0.0;
  bool last_dropped_ = false, any_frame_ = false;
  int last_n_ = 0;
  std::vector<int> last_ids_, last_reject_;
  std::vector<double> last_C_;
};

}  // namespace pcnmpc
