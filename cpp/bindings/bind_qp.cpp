#include "bindings.hpp"

namespace pcnmpc::bindings {
void bind_qp(pybind11::module_& /*m*/) {}
}  // namespace pcnmpc::bindings
