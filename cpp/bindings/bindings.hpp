// One binding file per core module; module.cpp calls each of them.
#pragma once

#include <pybind11/pybind11.h>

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
}  // namespace pcnmpc::bindings
