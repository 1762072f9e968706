#include <pybind11/eigen.h>
#include <pybind11/numpy.h>

#include <stdexcept>
#include <string>

#include "bindings.hpp"
#include "pcnmpc/frame_fusion.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_frame_fusion(py::module_& m) {
  using Doubles = py::array_t<double, py::array::c_style | py::array::forcecast>;
  using Ints = py::array_t<int, py::array::c_style | py::array::forcecast>;
  py::class_<FrameFusion>(m, "FrameFusion")
      .def(py::init([](int capacity) {
             try {
               return new FrameFusion(capacity);
             } catch (const std::invalid_argument& e) {
               throw py::value_error(e.what());
             }
           }),
           py::arg("capacity"))
      .def_property_readonly("capacity", &FrameFusion::capacity)
      .def(
          "run",
          [](FrameFusion& f, double t, Eskf& filter, const PoseEstimator& estimator,
             const Ints& ids, const Doubles& corners, const Doubles& sigma_c) {
            const py::ssize_t n = ids.size();
            if (corners.size() != 8 * n || sigma_c.size() != n)
              throw py::value_error(
                  "FrameFusion.run: corners must hold 8 values and sigma_c 1 "
                  "per id (" +
                  std::to_string(n) + " ids)");
            if (n > f.capacity())
              throw py::value_error("FrameFusion.run: " + std::to_string(n) + " tags, capacity " +
                                    std::to_string(f.capacity()));
            const Eigen::Map<const RowsX8d> C(corners.data(), n, 8);
            int k = 0;
            {
              py::gil_scoped_release release;
              k = f.run(t, filter, estimator, ids.data(), C, sigma_c.data(), static_cast<int>(n));
            }
            py::array_t<int> reject(n), status(n);
            py::array_t<bool> ambiguous(n);
            for (py::ssize_t i = 0; i < n; ++i) {
              const PoseEstimate& e = f.estimate(static_cast<int>(i));
              reject.mutable_at(i) = static_cast<int>(e.reject);
              ambiguous.mutable_at(i) = e.ambiguous;
              status.mutable_at(i) = static_cast<int>(f.status(static_cast<int>(i)));
            }
            return py::make_tuple(k, reject, ambiguous, status);
          },
          py::arg("t"), py::arg("filter"), py::arg("estimator"), py::arg("ids"), py::arg("corners"),
          py::arg("sigma_c"),
          "The n tags of a frame at t (ids (n,), corners (n, 8) px, sigma_c (n,) px): the "
          "filter's predictions, the pose path, the marker updates (mapped first). Returns "
          "(observations, reject (n,) int PoseReject, ambiguous (n,), status (n,) int "
          "EskfStatus, meaningful where reject is 0).")
      .def(
          "estimates",
          [](const FrameFusion& f, int n) {
            if (n < 0 || n > f.capacity())
              throw py::value_error("FrameFusion.estimates: n out of range");
            return estimates_to_arrays(n ? &f.estimate(0) : nullptr, n);  // contiguous
          },
          py::arg("n"),
          "The last run's first n pose results as PoseEstimator.estimate_frame returns them.");
}

}  // namespace pcnmpc::bindings
