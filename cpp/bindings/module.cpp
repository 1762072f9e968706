#include "bindings.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "pcnmpc private C++ core (use the public pcnmpc package instead)";
  pcnmpc::bindings::bind_platform(m);
  pcnmpc::bindings::bind_qp(m);
  pcnmpc::bindings::bind_camera(m);
  pcnmpc::bindings::bind_ippe(m);
  pcnmpc::bindings::bind_pose_estimator(m);
  pcnmpc::bindings::bind_geometric_camera(m);
  pcnmpc::bindings::bind_eskf(m);
  pcnmpc::bindings::bind_controller(m);
  pcnmpc::bindings::bind_reference(m);
  pcnmpc::bindings::bind_control_cycle(m);
  pcnmpc::bindings::bind_frame_fusion(m);
  pcnmpc::bindings::bind_mujoco_stepper(m);
  pcnmpc::bindings::bind_loop_runner(m);
  pcnmpc::bindings::bind_rendered_frame(m);
}
