#include "bindings.hpp"

namespace pcnmpc::bindings {
void bind_eskf(pybind11::module_& /*m*/) {}
}  // namespace pcnmpc::bindings
