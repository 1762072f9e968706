#include <pybind11/eigen.h>
#include <pybind11/numpy.h>

#include <vector>

#include "bindings.hpp"
#include "pcnmpc/pose_estimator.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;

void check_rows(const Array& a, py::ssize_t n, py::ssize_t width, const char* name) {
  if (a.size() != n * width)
    throw py::value_error(std::string("PoseEstimator.estimate_frame: ") + name + " must hold " +
                          std::to_string(width) + " values per tag");
}

}  // namespace

py::tuple estimates_to_arrays(const PoseEstimate* res, py::ssize_t n) {
  const py::ssize_t six = 6;
  py::array_t<int> reject(n);
  py::array_t<bool> ambiguous(n), has_alt(n);
  py::array_t<double> err(n), alt_w(n), alt_cw(n);
  py::array_t<double> p({n, py::ssize_t(3)}), q({n, py::ssize_t(4)});
  py::array_t<double> ap({n, py::ssize_t(3)}), aq({n, py::ssize_t(4)});
  py::array_t<double> cov({n, six, six}), mcov({n, six, six}), acov({n, six, six});
  using Rm6 = Eigen::Matrix<double, 6, 6, Eigen::RowMajor>;
  for (py::ssize_t i = 0; i < n; ++i) {
    const PoseEstimate& r = res[i];
    reject.mutable_at(i) = static_cast<int>(r.reject);
    ambiguous.mutable_at(i) = r.ambiguous;
    has_alt.mutable_at(i) = r.has_alt;
    err.mutable_at(i) = r.reprojection_error;
    alt_w.mutable_at(i) = r.alt_weight;
    alt_cw.mutable_at(i) = r.alt_corner_weight;
    Eigen::Map<Vector3d>(p.mutable_data() + 3 * i) = r.p_BM;
    Eigen::Map<Eigen::Vector4d>(q.mutable_data() + 4 * i) = r.q_BM;
    Eigen::Map<Vector3d>(ap.mutable_data() + 3 * i) = r.alt_p_BM;
    Eigen::Map<Eigen::Vector4d>(aq.mutable_data() + 4 * i) = r.alt_q_BM;
    Eigen::Map<Rm6>(cov.mutable_data() + 36 * i) = r.cov;
    Eigen::Map<Rm6>(mcov.mutable_data() + 36 * i) = r.mode_cov;
    Eigen::Map<Rm6>(acov.mutable_data() + 36 * i) = r.alt_cov;
  }
  return py::make_tuple(reject, ambiguous, err, p, q, cov, has_alt, mcov, ap, aq, acov, alt_w,
                        alt_cw);
}

void bind_pose_estimator(py::module_& m) {
  py::enum_<PoseReject>(m, "PoseReject")
      .value("none", PoseReject::kNone)
      .value("border", PoseReject::kBorder)
      .value("small", PoseReject::kSmall)
      .value("behind", PoseReject::kBehind)
      .value("oblique", PoseReject::kOblique)
      .value("reprojection", PoseReject::kReprojection)
      .value("degenerate", PoseReject::kDegenerate);

  py::class_<PoseEstimatorSettings>(m, "PoseEstimatorSettings")
      .def(py::init<>())
      .def_readwrite("border_px", &PoseEstimatorSettings::border_px)
      .def_readwrite("min_side_px", &PoseEstimatorSettings::min_side_px)
      .def_readwrite("cos_max_view", &PoseEstimatorSettings::cos_max_view)
      .def_readwrite("max_reprojection_px", &PoseEstimatorSettings::max_reprojection_px)
      .def_readwrite("inflate_ambiguous", &PoseEstimatorSettings::inflate_ambiguous)
      .def_readwrite("tilt_floor", &PoseEstimatorSettings::tilt_floor)
      .def_readwrite("refine", &PoseEstimatorSettings::refine);

  py::class_<PoseEstimator>(m, "PoseEstimator")
      .def(py::init<const CameraParams&, double, const PoseEstimatorSettings&>(),
           py::arg("params"), py::arg("size"), py::arg("settings"))
      .def_property_readonly("size", &PoseEstimator::size)
      .def_property_readonly("settings", &PoseEstimator::settings)
      .def("tilt_variance", &PoseEstimator::tilt_variance, py::arg("side_over_sigma"),
           py::arg("cos_view"))
      .def("lobe_variance", &PoseEstimator::lobe_variance, py::arg("a"), py::arg("phi"))
      .def(
          "estimate_frame",
          [](const PoseEstimator& est, const Array& corners, const Array& sigma_c,
             const py::array_t<bool, py::array::c_style | py::array::forcecast>& has_pred,
             const Array& p_pred, const Array& q_pred, const Array& S_pred) {
            if (corners.size() % 8 != 0)
              throw py::value_error("PoseEstimator.estimate_frame: corners must hold 8 per tag");
            const py::ssize_t n = corners.size() / 8;
            check_rows(sigma_c, n, 1, "sigma_c");
            if (has_pred.size() != n)
              throw py::value_error("PoseEstimator.estimate_frame: has_pred must hold 1 per tag");
            check_rows(p_pred, n, 3, "p_pred");
            check_rows(q_pred, n, 4, "q_pred");
            check_rows(S_pred, n, 36, "S_pred");
            const Eigen::Map<const RowsX8d> C(corners.data(), n, 8);
            std::vector<PosePrediction> pred(static_cast<size_t>(n));
            std::vector<const PosePrediction*> ptr(static_cast<size_t>(n), nullptr);
            const bool* hp = has_pred.data();
            for (py::ssize_t i = 0; i < n; ++i) {
              if (!hp[i]) continue;
              PosePrediction& p = pred[static_cast<size_t>(i)];
              p.p_BM = Eigen::Map<const Vector3d>(p_pred.data() + 3 * i);
              p.q_BM = Eigen::Map<const Eigen::Vector4d>(q_pred.data() + 4 * i);
              p.S = Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(S_pred.data() +
                                                                                   36 * i);
              ptr[static_cast<size_t>(i)] = &p;
            }
            std::vector<PoseEstimate> res(static_cast<size_t>(n));
            {
              py::gil_scoped_release release;
              est.estimate_batch(C, sigma_c.data(), ptr.data(), res.data());
            }
            return estimates_to_arrays(res.data(), n);
          },
          py::arg("corners"), py::arg("sigma_c"), py::arg("has_pred"), py::arg("p_pred"),
          py::arg("q_pred"), py::arg("S_pred"),
          "All n tags of a frame in one call: corners (n, 8) px AprilTag order, sigma_c (n,) px, "
          "has_pred (n,) bool with the filter's predictions p_pred (n, 3), q_pred (n, 4) [w x y "
          "z], S_pred (n, 6, 6) (rows of tags without one are ignored). Returns (reject (n,) "
          "int PoseReject, ambiguous (n,), reprojection_error (n,), p_B (n, 3), q_B (n, 4), "
          "cov (n, 6, 6), has_alt (n,), mode_cov, alt_p_B, alt_q_B, alt_cov, alt_weight (n,), "
          "alt_corner_weight (n,)).");
}

}  // namespace pcnmpc::bindings
