#include <pybind11/eigen.h>
#include <pybind11/numpy.h>

#include <vector>

#include "bindings.hpp"
#include "pcnmpc/ippe.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {

using Rows8 = Eigen::Matrix<double, Eigen::Dynamic, 8, Eigen::RowMajor>;

py::tuple solution_tuple(const IppeSolution& s) {
  return py::make_tuple(Eigen::Matrix3d(s.R), Eigen::Vector3d(s.t), s.rms_px);
}

}  // namespace

void bind_ippe(py::module_& m) {
  m.def(
      "ippe_square",
      [](const Intrinsics& K, double size, const Corners42& corners) {
        const IppeResult r = ippe_square(K, size, corners);
        return py::make_tuple(r.status, solution_tuple(r.first), solution_tuple(r.second));
      },
      py::arg("intrinsics"), py::arg("size"), py::arg("corners"),
      "IPPE of a square tag from its corners (4x2 px, AprilTag order): (status, (R_CM, p_CM, "
      "rms_px), (R_CM, p_CM, rms_px)), the smaller reprojection error first. Not refined.");

  m.def(
      "ippe_square_batch",
      [](const Intrinsics& K, double size,
         const py::array_t<double, py::array::c_style | py::array::forcecast>& corners) {
        if (corners.size() % 8 != 0)
          throw py::value_error("ippe_square_batch: corners must hold 8 values per tag");
        const py::ssize_t n = corners.size() / 8;
        const Eigen::Map<const Rows8> C(corners.data(), n, 8);
        std::vector<IppeResult> res(static_cast<size_t>(n));
        {
          py::gil_scoped_release release;
          ippe_square_batch(K, size, C, res.data());
        }
        py::array_t<int> status(n);
        py::array_t<double> R({n, py::ssize_t(2), py::ssize_t(3), py::ssize_t(3)});
        py::array_t<double> t({n, py::ssize_t(2), py::ssize_t(3)});
        py::array_t<double> rms({n, py::ssize_t(2)});
        auto st = status.mutable_unchecked<1>();
        auto Rr = R.mutable_unchecked<4>();
        auto tr = t.mutable_unchecked<3>();
        auto er = rms.mutable_unchecked<2>();
        for (py::ssize_t i = 0; i < n; ++i) {
          const IppeResult& r = res[static_cast<size_t>(i)];
          st(i) = static_cast<int>(r.status);
          const IppeSolution* s[2] = {&r.first, &r.second};
          for (int k = 0; k < 2; ++k) {
            for (int a = 0; a < 3; ++a) {
              tr(i, k, a) = s[k]->t(a);
              for (int b = 0; b < 3; ++b) Rr(i, k, a, b) = s[k]->R(a, b);
            }
            er(i, k) = s[k]->rms_px;
          }
        }
        return py::make_tuple(status, R, t, rms);
      },
      py::arg("intrinsics"), py::arg("size"), py::arg("corners"),
      "IPPE of all n tags of a frame in one call: corners (n, 4, 2) or (n, 8) px, AprilTag order. "
      "Returns (status (n,) int, 0 = ok; R_CM (n, 2, 3, 3); p_CM (n, 2, 3); rms_px (n, 2)), "
      "solution 0 the one with the smaller reprojection error.");
}

}  // namespace pcnmpc::bindings
