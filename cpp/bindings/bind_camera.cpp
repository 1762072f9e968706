#include "bindings.hpp"

namespace pcnmpc::bindings {
void bind_camera(pybind11::module_& /*m*/) {}
}  // namespace pcnmpc::bindings
