// One binding file per core module; module.cpp calls each of them.
#pragma once

#include <pybind11/pybind11.h>

namespace pcnmpc {
struct PoseEstimate;
}

namespace pcnmpc::bindings {
void bind_platform(pybind11::module_& m);
void bind_qp(pybind11::module_& m);
void bind_camera(pybind11::module_& m);
void bind_ippe(pybind11::module_& m);
void bind_pose_estimator(pybind11::module_& m);
void bind_geometric_camera(pybind11::module_& m);
void bind_eskf(pybind11::module_& m);
void bind_controller(pybind11::module_& m);
void bind_reference(pybind11::module_& m);
void bind_control_cycle(pybind11::module_& m);
void bind_frame_fusion(pybind11::module_& m);
void bind_mujoco_stepper(pybind11::module_& m);
void bind_loop_runner(pybind11::module_& m);
void bind_rendered_frame(pybind11::module_& m);

// PoseEstimate rows as arrays (reject, ambiguous, reprojection_error, p_B, q_B, cov, has_alt,
// mode_cov, alt_p_B, alt_q_B, alt_cov, alt_weight, alt_corner_weight): the pose path's frame
// result in Python, from PoseEstimator.estimate_frame and FrameFusion.estimates alike.
pybind11::tuple estimates_to_arrays(const PoseEstimate* estimates, pybind11::ssize_t n);
}  // namespace pcnmpc::bindings
