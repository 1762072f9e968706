#include "pcnmpc/loop_runner.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "pcnmpc/timing.hpp"

namespace pcnmpc {

LoopRunner::LoopRunner(MujocoStepper& stepper, Eskf& filter, ControlCycle& cycle,
                       FrameFusion* fusion, const PoseEstimator* pose, const CameraModel* camera,
                       const LoopRunnerSettings& settings)
    : stepper_(stepper),
      filter_(filter),
      cycle_(cycle),
      fusion_(fusion),
      pose_(pose),
      camera_(camera),
      settings_(settings) {
  const LoopRunnerSettings& s = settings_;
  const Eigen::Index M = s.p_WM.rows();
  if (s.ctrl_every < 1 || !(s.timestep > 0.0) || !(s.cam_period > 0.0))
    throw std::invalid_argument("LoopRunner: ctrl_every, timestep and cam_period must be > 0");
  if (s.R_WM.rows() != M || s.ids.size() != M || s.mask_slot.size() != M)
    throw std::invalid_argument(
        "LoopRunner: p_WM, R_WM, ids and mask_slot need one row per marker");
  if ((fusion == nullptr) != (pose == nullptr) || (fusion == nullptr) != (camera == nullptr))
    throw std::invalid_argument("LoopRunner: fusion, pose and camera go together (or none)");
  if (fusion != nullptr && M > fusion->capacity())
    throw std::invalid_argument("LoopRunner: the frame fusion holds fewer tags than the scene");
  for (Eigen::Index i = 0; i < M; ++i)
    if (s.mask_slot[i] >= s.slots)
      throw std::invalid_argument("LoopRunner: mask_slot beyond the detected mask's slots");
  x_true_.setZero(stepper.state_size());
  detected_.setConstant(std::max(0, s.slots), false);
  index_.resize(static_cast<size_t>(M));
  ids_.resize(static_cast<size_t>(M));
  corners_.setZero(M, 8);
  sigma_.assign(static_cast<size_t>(M), s.sigma_c);
  last_ids_.resize(static_cast<size_t>(M));
  last_reject_.resize(static_cast<size_t>(M));
  last_C_.resize(static_cast<size_t>(8 * M));
  normals_.reserve(static_cast<size_t>(16 * M + 4096));
  // Room for the whole run's frames and, at up to 8 tags a frame, its detections.
  const size_t frames = static_cast<size_t>(std::max(0, s.frames_hint) + 1);
  frames_.reserve(8 * frames);
  dets_.reserve(10 * frames * static_cast<size_t>(std::min<Eigen::Index>(M, 8)));
}

void LoopRunner::start(int steps, double next_cam, int mapped, bool cpp_frames) {
  if (cpp_frames && fusion_ == nullptr)
    throw std::invalid_argument("LoopRunner.start: no camera objects for frames in C++");
  cpp_frames_ = cpp_frames;
  steps_ = steps;
  next_cam_ = next_cam;
  mapped_ = mapped;
  phase_ = Phase::kTop;
  cycle_step_ = -1;
  pending_n_ = 0;
  pending_warning_ = -1;
  crash_ = CrashReason::kNone;
  warning_ = -1;
}

void LoopRunner::set_detected(const Eigen::Ref<const Eigen::Matrix<bool, Eigen::Dynamic, 1>>& m) {
  if (m.size() != detected_.size())
    throw std::invalid_argument("LoopRunner.set_detected: one entry per scenario marker");
  detected_ = m;
}

int LoopRunner::camera_noise_needed() const {
  const int need = 8 * static_cast<int>(settings_.p_WM.rows()) - camera_noise_left();
  return std::max(0, need);
}

void LoopRunner::add_camera_noise(const double* z, int n) {
  normals_.erase(normals_.begin(), normals_.begin() + static_cast<std::ptrdiff_t>(head_));
  head_ = 0;
  normals_.insert(normals_.end(), z, z + std::max(0, n));
}

void LoopRunner::clear_camera_noise() {
  normals_.clear();
  head_ = 0;
}

void LoopRunner::clear_logs() {
  frames_.clear();
  dets_.clear();
  any_frame_ = false;
}

CrashReason LoopRunner::check_crash() {
  // ClosedLoop._check_crash, the same tests in the same order and arithmetic.
  const LoopRunnerSettings& s = settings_;
  const double* x = x_true_.data();
  bool finite = true;
  for (Eigen::Index i = 0; i < x_true_.size(); ++i) finite = finite && std::isfinite(x[i]);
  if (stepper_.touching(s.ground_geom, s.vehicle_body)) return CrashReason::kGround;
  if (!finite || std::sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) > s.max_distance)
    return CrashReason::kEnvelope;
  const double qw = x[3], qx = x[4], qy = x[5], qz = x[6];
  const double n2 = qw * qw + qx * qx + qy * qy + qz * qz;
  const double c = n2 > 0.0 ? 1.0 - 2.0 * (qx * qx + qy * qy) / n2 : std::nan("");
  const double tilt =
      std::isfinite(c) ? std::acos(std::max(-1.0, std::min(1.0, c))) * (180.0 / M_PI) : HUGE_VAL;
  if (tilt > s.max_tilt_deg) return CrashReason::kFlipped;
  const Eigen::Vector3d& p = filter_.body().p;
  const double ex = p[0] - x[0], ey = p[1] - x[1], ez = p[2] - x[2];
  const double err = std::sqrt(ex * ex + ey * ey + ez * ez);
  if (!std::isfinite(err) || err > s.max_estimate_error) return CrashReason::kDiverged;
  return CrashReason::kNone;
}

void LoopRunner::frame(double t) {
  // ClosedLoop._camera_frame with GeometricCamera.fuse (the reference): the frame's true pose to
  // the log, the dropouts, the visible tags, their noisy corners, then the pose path and updates.
  const LoopRunnerSettings& s = settings_;
  ++counters_.frames;
  any_frame_ = true;
  last_t_ = t;
  last_n_ = 0;
  const double* x = x_true_.data();
  frames_.push_back(t);
  frames_.insert(frames_.end(), x, x + 7);
  last_dropped_ = false;
  for (const auto& d : s.dropouts) {
    if (d[0] <= t && t < d[1]) {
      ++counters_.dropped;
      last_dropped_ = true;
      detected_.setConstant(false);
      return;
    }
  }
  Stopwatch clock;
  ++counters_.camera_frames;
  // rotations.quat_to_matrix: q / np.linalg.norm(q) (NumPy sums the squares in order).
  const double nq = std::sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6]);
  const double w = x[3] / nq, qx = x[4] / nq, y = x[5] / nq, z = x[6] / nq;
  Matrix3d R;
  R << 1 - 2 * (y * y + z * z), 2 * (qx * y - w * z), 2 * (qx * z + w * y),   //
      2 * (qx * y + w * z), 1 - 2 * (qx * qx + z * z), 2 * (y * z - w * qx),  //
      2 * (qx * z - w * y), 2 * (y * z + w * qx), 1 - 2 * (qx * qx + y * y);
  const Vector3d p(x[0], x[1], x[2]);
  const int k = visible_marker_corners(*camera_, s.marker_size, s.gates, p, R, s.p_WM, s.R_WM,
                                       index_.data(), corners_);
  // corners + normal(0, sigma): NumPy draws loc + scale z, the same bits as sigma z here.
  const double* zs = normals_.data() + head_;
  for (int i = 0; i < k; ++i) {
    ids_[static_cast<size_t>(i)] = s.ids[index_[static_cast<size_t>(i)]];
    for (int j = 0; j < 8; ++j) {
      const double noise = s.pixel_noise * zs[8 * i + j];
      corners_(i, j) = corners_(i, j) + noise;
    }
  }
  head_ += 8 * static_cast<size_t>(k);
  detect_ms_ = 1e-3 * clock.elapsed_us();
  clock.restart();
  if (k > 0) {
    fusion_->run(t, filter_, *pose_, ids_.data(), corners_.topRows(k), sigma_.data(), k);
  }
  detected_.setConstant(false);
  last_n_ = k;
  for (int i = 0; i < k; ++i) {
    const PoseEstimate& e = fusion_->estimate(i);
    const int code = static_cast<int>(e.reject);
    counters_.ambiguous += e.ambiguous ? 1 : 0;
    last_ids_[static_cast<size_t>(i)] = ids_[static_cast<size_t>(i)];
    last_reject_[static_cast<size_t>(i)] = code;
    for (int j = 0; j < 8; ++j) last_C_[static_cast<size_t>(8 * i + j)] = corners_(i, j);
    if (code != 0) {
      if (code > 0 && code < static_cast<int>(counters_.rejected.size()))
        ++counters_.rejected[static_cast<size_t>(code)];
      continue;
    }
    ++counters_.observations;
    const int slot = s.mask_slot[index_[static_cast<size_t>(i)]];
    if (slot >= 0) detected_[slot] = true;
    dets_.push_back(t);
    dets_.push_back(static_cast<double>(ids_[static_cast<size_t>(i)]));
    for (int j = 0; j < 8; ++j) dets_.push_back(corners_(i, j));
  }
  pose_ms_ = 1e-3 * clock.elapsed_us();
}

LoopEvent LoopRunner::advance(int target) {
  const LoopRunnerSettings& s = settings_;
  for (;;) {
    switch (phase_) {
      case Phase::kTop: {
        if (steps_ >= target) return LoopEvent::kDone;
        if (steps_ % s.ctrl_every == 0 && cycle_step_ != steps_) {
          stepper_.state(x_true_.data());
          if (steps_ > 0) {
            crash_ = check_crash();
            if (crash_ != CrashReason::kNone) return LoopEvent::kCrashed;
          }
          const Eigen::VectorXd& cmd = cycle_.run(stepper_.time(), x_true_, detected_);
          stepper_.set_command(cmd.data(), static_cast<int>(cmd.size()));
          cycle_step_ = steps_;
          if (filter_.num_markers() > mapped_) return LoopEvent::kMapped;
        }
        // To the next event: a control tick or a camera frame (ClosedLoop._advance's arithmetic).
        const int to_ctrl = s.ctrl_every - steps_ % s.ctrl_every;
        const int to_cam = std::max(
            1, static_cast<int>(std::ceil((next_cam_ - stepper_.time()) / s.timestep - 1e-6)));
        pending_n_ = std::min({to_ctrl, to_cam, target - steps_});
        pending_warning_ = stepper_.step(pending_n_);
        phase_ = Phase::kFeed;
      }
        [[fallthrough]];
      case Phase::kFeed: {
        if (!stepper_.feed(filter_)) return LoopEvent::kImuNoise;
        if (pending_warning_ >= 0) {  // after the batch went to the filter, as World.step_into
          warning_ = pending_warning_;
          phase_ = Phase::kTop;
          return LoopEvent::kWarning;
        }
        steps_ += pending_n_;
        if (!(stepper_.time() + 1e-9 >= next_cam_)) {
          phase_ = Phase::kTop;
          break;
        }
        phase_ = Phase::kCamera;
      }
        [[fallthrough]];
      case Phase::kCamera: {
        if (!cpp_frames_) {
          phase_ = Phase::kFrameTaken;
          return LoopEvent::kFrame;
        }
        if (camera_noise_needed() > 0) return LoopEvent::kCameraNoise;
        stepper_.state(x_true_.data());
        frame(stepper_.time());
        next_cam_ += s.cam_period;
        phase_ = Phase::kTop;
        break;
      }
      case Phase::kFrameTaken:  // Python took the frame (and set the detected mask)
        next_cam_ += s.cam_period;
        phase_ = Phase::kTop;
        break;
    }
  }
}

}  // namespace pcnmpc
