#include <pybind11/eigen.h>

#include "bindings.hpp"
#include "pcnmpc/reference.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_reference(py::module_& m) {
  m.def(
      "hermite_sample",
      [](const Eigen::Ref<const Eigen::VectorXd>& knot_t,
         const Eigen::Ref<const RowMatrixXd>& knot_y, const Eigen::Ref<const RowMatrixXd>& knot_v,
         const Eigen::Ref<const Eigen::VectorXd>& t) {
        RowMatrixXd Y(t.size(), knot_y.cols()), V(t.size(), knot_y.cols()),
            A(t.size(), knot_y.cols());
        try {
          hermite_sample(knot_t, knot_y, knot_v, t, Y, V, A);
        } catch (const std::invalid_argument& e) {
          throw py::value_error(e.what());
        }
        return py::make_tuple(Y, V, A);
      },
      py::arg("knot_t"), py::arg("knot_y"), py::arg("knot_v"), py::arg("t"),
      "Quintic Hermite waypoint segments (zero end accelerations) at the times t (n,): knots "
      "t (K,), values and velocities (K, d). Returns (Y, V, A), each (n, d); the end values are "
      "held outside the knots (V = A = 0).");
}

}  // namespace pcnmpc::bindings
