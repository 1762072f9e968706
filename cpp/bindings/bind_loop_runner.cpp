#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <array>
#include <stdexcept>
#include <string>
#include <vector>

#include "bindings.hpp"
#include "pcnmpc/loop_runner.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {
py::array_t<double> rows_copy(const double* data, int rows, int width) {
  py::array_t<double> out({static_cast<py::ssize_t>(rows), static_cast<py::ssize_t>(width)});
  std::copy(data, data + static_cast<size_t>(rows) * static_cast<size_t>(width),
            out.mutable_data());
  return out;
}
}  // namespace

void bind_loop_runner(py::module_& m) {
  using Doubles = py::array_t<double, py::array::c_style | py::array::forcecast>;
  using BoolVec = Eigen::Matrix<bool, Eigen::Dynamic, 1>;
  py::enum_<LoopEvent>(m, "LoopEvent")
      .value("done", LoopEvent::kDone)
      .value("crashed", LoopEvent::kCrashed)
      .value("warning", LoopEvent::kWarning)
      .value("imu_noise", LoopEvent::kImuNoise)
      .value("camera_noise", LoopEvent::kCameraNoise)
      .value("mapped", LoopEvent::kMapped)
      .value("frame", LoopEvent::kFrame);
  py::enum_<CrashReason>(m, "CrashReason")
      .value("none", CrashReason::kNone)
      .value("ground", CrashReason::kGround)
      .value("envelope", CrashReason::kEnvelope)
      .value("flipped", CrashReason::kFlipped)
      .value("diverged", CrashReason::kDiverged);
  py::class_<LoopRunner>(m, "LoopRunner")
      .def(py::init([](MujocoStepper& stepper, Eskf& filter, ControlCycle& cycle,
                       FrameFusion* fusion, const PoseEstimator* pose, const CameraModel* camera,
                       int ctrl_every, double timestep, double cam_period, double max_distance,
                       double max_tilt_deg, double max_estimate_error, int ground_geom,
                       int vehicle_body, double pixel_noise, double sigma_c, double marker_size,
                       const VisibilityGates& gates, const RowsX3d& p_WM, const RowsX9d& R_WM,
                       const Eigen::VectorXi& ids, const Eigen::VectorXi& mask_slot,
                       const std::vector<std::array<double, 2>>& dropouts, int frames_hint,
                       int slots) {
             LoopRunnerSettings s;
             s.ctrl_every = ctrl_every;
             s.timestep = timestep;
             s.cam_period = cam_period;
             s.max_distance = max_distance;
             s.max_tilt_deg = max_tilt_deg;
             s.max_estimate_error = max_estimate_error;
             s.ground_geom = ground_geom;
             s.vehicle_body = vehicle_body;
             s.pixel_noise = pixel_noise;
             s.sigma_c = sigma_c;
             s.marker_size = marker_size;
             s.gates = gates;
             s.p_WM = p_WM;
             s.R_WM = R_WM;
             s.ids = ids;
             s.mask_slot = mask_slot;
             s.dropouts = dropouts;
             s.frames_hint = frames_hint;
             s.slots = slots;
             try {
               return new LoopRunner(stepper, filter, cycle, fusion, pose, camera, s);
             } catch (const std::invalid_argument& e) {
               throw py::value_error(e.what());
             }
           }),
           py::arg("stepper"), py::arg("filter"), py::arg("cycle"), py::arg("fusion"),
           py::arg("pose"), py::arg("camera"), py::kw_only(), py::arg("ctrl_every"),
           py::arg("timestep"), py::arg("cam_period"), py::arg("max_distance"),
           py::arg("max_tilt_deg"), py::arg("max_estimate_error"), py::arg("ground_geom"),
           py::arg("vehicle_body"), py::arg("pixel_noise"), py::arg("sigma_c"),
           py::arg("marker_size"), py::arg("gates"), py::arg("p_WM"), py::arg("R_WM"),
           py::arg("ids"), py::arg("mask_slot"), py::arg("dropouts"), py::arg("frames_hint"),
           py::arg("slots"), py::keep_alive<1, 2>(), py::keep_alive<1, 3>(), py::keep_alive<1, 4>(),
           py::keep_alive<1, 5>(), py::keep_alive<1, 6>(), py::keep_alive<1, 7>())
      .def(
          "start",
          [](LoopRunner& r, int steps, double next_cam, int mapped, bool cpp_frames) {
            try {
              r.start(steps, next_cam, mapped, cpp_frames);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
          },
          py::arg("steps"), py::arg("next_cam"), py::arg("mapped"), py::arg("cpp_frames"),
          "Where the Python loop is: steps done, next camera time, first mappings noted, and "
          "whether the geometric frames are taken in C++ (else the frame event).")
      .def_property_readonly("frames_in_cpp", &LoopRunner::frames_in_cpp)
      .def(
          "advance",
          [](LoopRunner& r, int target) {
            try {
              py::gil_scoped_release release;
              return r.advance(target);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
          },
          py::arg("target"),
          "Up to target physics steps or the next event (a LoopEvent); call again after "
          "imu_noise, camera_noise and mapped.")
      .def_property_readonly("steps", &LoopRunner::steps)
      .def_property_readonly("next_cam", &LoopRunner::next_cam)
      .def("set_mapped", &LoopRunner::set_mapped, py::arg("mapped"))
      .def_property_readonly("crash_reason", &LoopRunner::crash_reason)
      .def_property_readonly("warning", &LoopRunner::warning)
      .def_property_readonly("camera_noise_needed", &LoopRunner::camera_noise_needed)
      .def(
          "add_camera_noise",
          [](LoopRunner& r, const Doubles& z) {
            r.add_camera_noise(z.data(), static_cast<int>(z.size()));
          },
          py::arg("z"), "Standard normals of the pixel noise, in draw order.")
      .def(
          "take_camera_noise",
          [](LoopRunner& r) {
            const int n = r.camera_noise_left();
            py::array_t<double> z(n);
            std::copy(r.camera_noise(), r.camera_noise() + n, z.mutable_data());
            r.clear_camera_noise();
            return z;
          },
          "The normals drawn ahead and not used (then none is held).")
      .def(
          "take_logs",
          [](LoopRunner& r) {
            py::tuple out =
                py::make_tuple(rows_copy(r.frame_rows(), r.frames_logged(), 8),
                               rows_copy(r.detection_rows(), r.detections_logged(), 10));
            r.clear_logs();
            return out;
          },
          "Since the last call: frames (k, 8: t, p_WB, q_WB true) and accepted detections "
          "(m, 10: t, id, corners); then both are cleared.")
      .def(
          "take_counters",
          [](LoopRunner& r) {
            const LoopRunner::Counters& c = r.counters();
            py::dict d;
            d["frames"] = c.frames;
            d["dropped"] = c.dropped;
            d["camera_frames"] = c.camera_frames;
            d["observations"] = c.observations;
            d["ambiguous"] = c.ambiguous;
            d["rejected"] = std::vector<int>(c.rejected.begin(), c.rejected.end());
            r.clear_counters();
            return d;
          },
          "Counters since the last call (rejected: by PoseReject code); then cleared.")
      .def(
          "last_frame",
          [](const LoopRunner& r) -> py::object {
            if (!r.any_frame()) return py::none();
            const int n = r.last_frame_tags();
            py::array_t<int> ids(n), reject(n);
            py::array_t<double> C({static_cast<py::ssize_t>(n), py::ssize_t(4), py::ssize_t(2)});
            std::copy(r.last_frame_ids(), r.last_frame_ids() + n, ids.mutable_data());
            std::copy(r.last_frame_reject(), r.last_frame_reject() + n, reject.mutable_data());
            std::copy(r.last_frame_corners(), r.last_frame_corners() + 8 * n, C.mutable_data());
            return py::make_tuple(r.last_frame_time(), r.last_frame_dropped(), ids, C, reject,
                                  r.last_detect_ms(), r.last_pose_ms());
          },
          "(t, dropped, ids (n,), corners (n, 4, 2), reject (n,), detect_ms, pose_ms) of the "
          "last frame since take_logs, or None.")
      .def_property(
          "detected", [](const LoopRunner& r) { return BoolVec(r.detected()); },
          [](LoopRunner& r, const Eigen::Ref<const BoolVec>& m) {
            try {
              r.set_detected(m);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
          },
          "The detected mask of the latest frame (what the control cycle is given).");
}

}  // namespace pcnmpc::bindings
