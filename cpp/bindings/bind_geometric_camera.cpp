#include <pybind11/eigen.h>
#include <pybind11/numpy.h>

#include <vector>

#include "bindings.hpp"
#include "pcnmpc/geometric_camera.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_geometric_camera(py::module_& m) {
  py::class_<VisibilityGates>(m, "VisibilityGates")
      .def(py::init<>())
      .def(py::init([](double border_px, double min_side_px, double cos_max) {
             return VisibilityGates{border_px, min_side_px, cos_max};
           }),
           py::arg("border_px"), py::arg("min_side_px"), py::arg("cos_max"))
      .def_readwrite("border_px", &VisibilityGates::border_px)
      .def_readwrite("min_side_px", &VisibilityGates::min_side_px)
      .def_readwrite("cos_max", &VisibilityGates::cos_max);

  m.def(
      "visible_marker_corners",
      [](const CameraModel& camera, double size, const VisibilityGates& gates,
         const Vector3d& p_WB, const Matrix3d& R_WB, const Eigen::Ref<const RowsX3d>& p_WM,
         const Eigen::Ref<const RowsX9d>& R_WM) {
        if (p_WM.rows() != R_WM.rows())
          throw py::value_error("visible_marker_corners: p_WM (n, 3) and R_WM (n, 9) expected");
        const Eigen::Index n = p_WM.rows();
        std::vector<int> idx(static_cast<size_t>(n));
        RowsX8d corners(n, 8);
        int k = 0;
        {
          py::gil_scoped_release release;
          k = visible_marker_corners(camera, size, gates, p_WB, R_WB, p_WM, R_WM, idx.data(),
                                     corners);
        }
        py::array_t<int> index(k);
        for (int i = 0; i < k; ++i) index.mutable_at(i) = idx[static_cast<size_t>(i)];
        return py::make_tuple(index, RowsX8d(corners.topRows(k)));
      },
      py::arg("camera"), py::arg("size"), py::arg("gates"), py::arg("p_WB"), py::arg("R_WB"),
      py::arg("p_WM"), py::arg("R_WM"),
      "Noise-free corners of the markers that pass the visibility gates: (indices (k,) into the "
      "marker rows, corners (k, 8) px AprilTag order). p_WM (n, 3), R_WM (n, 9) row-major.");
}

}  // namespace pcnmpc::bindings
