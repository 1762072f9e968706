#include "bindings.hpp"

namespace pcnmpc::bindings {
void bind_controller(pybind11::module_& /*m*/) {}
}  // namespace pcnmpc::bindings
