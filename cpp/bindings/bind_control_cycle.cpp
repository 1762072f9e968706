#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include <stdexcept>

#include "bindings.hpp"
#include "pcnmpc/control_cycle.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_control_cycle(py::module_& m) {
  using BoolVec = Eigen::Matrix<bool, Eigen::Dynamic, 1>;
  py::class_<ControlCycle>(m, "ControlCycle")
      .def(py::init([](Eskf& eskf, RtiController& rti, const Eigen::VectorXd& knot_t,
                       const RowMatrixXd& knot_y, const RowMatrixXd& knot_v,
                       const Eigen::VectorXd& hover_thrust, const Eigen::VectorXi& marker_ids,
                       bool margin_count, int capacity) {
             ControlCycleSettings s;
             s.knot_t = knot_t;
             s.knot_y = knot_y;
             s.knot_v = knot_v;
             s.hover_thrust = hover_thrust;
             s.marker_ids = marker_ids;
             s.margin_count = margin_count;
             s.capacity = capacity;
             try {
               return new ControlCycle(eskf, rti, s);
             } catch (const std::invalid_argument& e) {
               throw py::value_error(e.what());
             }
           }),
           py::arg("eskf"), py::arg("rti"), py::arg("knot_t"), py::arg("knot_y"),
           py::arg("knot_v"), py::arg("hover_thrust"), py::arg("marker_ids"),
           py::arg("margin_count"), py::arg("capacity"), py::keep_alive<1, 2>(),
           py::keep_alive<1, 3>())
      .def(
          "run",
          [](ControlCycle& c, double t, const Eigen::Ref<const Eigen::VectorXd>& x_true,
             const Eigen::Ref<const BoolVec>& detected) {
            Eigen::VectorXd cmd;
            try {
              py::gil_scoped_release release;
              cmd = c.run(t, x_true, detected);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
            return cmd;
          },
          py::arg("t"), py::arg("x_true"), py::arg("detected"),
          "One control cycle at t (filter -> markers, reference, prepare, feedback, log row); "
          "returns the thrust command (np,).")
      .def_property_readonly("rows", &ControlCycle::rows)
      .def_property_readonly("capacity", &ControlCycle::capacity)
      .def_property_readonly("last_time", &ControlCycle::last_time)
      .def_property_readonly(
          "columns",
          [](const ControlCycle& c) {
            static const char* kinds[] = {"float", "int", "bool", "status"};
            py::list out;
            for (const CycleLogColumn& col : c.columns()) {
              py::tuple shape(col.dims);
              for (int d = 0; d < col.dims; ++d) shape[d] = col.shape[d];
              out.append(py::make_tuple(col.name, col.offset, col.width, shape,
                                        kinds[static_cast<int>(col.kind)]));
            }
            return out;
          },
          "(name, offset, width, shape, kind) of each log entry; kind: float, int, bool or status "
          "(an RtiStatus value).")
      .def(
          "log",
          [](const ControlCycle& c) -> RowMatrixXd { return c.log().topRows(c.rows()); },
          "The rows logged so far, (rows, width), a copy.");
}

}  // namespace pcnmpc::bindings
