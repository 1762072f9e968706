#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include <limits>
#include <vector>

#include "bindings.hpp"
#include "pcnmpc/camera.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_camera(py::module_& m) {
  py::enum_<CameraStatus>(m, "CameraStatus")
      .value("ok", CameraStatus::kOk)
      .value("behind_camera", CameraStatus::kBehindCamera)
      .value("degenerate", CameraStatus::kDegenerate)
      .value("invalid_input", CameraStatus::kInvalidInput);

  py::class_<Intrinsics>(m, "Intrinsics")
      .def(py::init<>())
      .def_static("from_params", &Intrinsics::from_params, py::arg("params"))
      .def_readonly("f", &Intrinsics::f)
      .def_readonly("cx", &Intrinsics::cx)
      .def_readonly("cy", &Intrinsics::cy)
      .def_readonly("width", &Intrinsics::width)
      .def_readonly("height", &Intrinsics::height);

  m.def("marker_corners", &marker_corners, py::arg("size"),
        "Marker corners (3x4, columns) in the marker frame, AprilTag detection order.");

  m.def(
      "refine_tag_corners",
      [](const Eigen::Ref<const GrayImage>& image, const Corners42& corners, double max_shift_px) {
        Corners42 out = corners;
        const int moved = refine_tag_corners(image, out, max_shift_px);
        return py::make_tuple(out, moved);
      },
      py::arg("image"), py::arg("corners"), py::arg("max_shift_px") = 1.5,
      "Sub-pixel corners (4x2) of a tag's black square by edge line fits; returns (corners, "
      "moved).");

  py::class_<MarkerMeasurement>(m, "MarkerMeasurement")
      .def_readonly("status", &MarkerMeasurement::status)
      .def_readonly("p_BM", &MarkerMeasurement::p_BM)
      .def_readonly("q_BM", &MarkerMeasurement::q_BM)
      .def_readonly("cov_B", &MarkerMeasurement::cov_B)
      .def_readonly("cov_C", &MarkerMeasurement::cov_C)
      .def_readonly("min_eigenvalue_information", &MarkerMeasurement::min_eigenvalue_information);

  py::class_<CameraModel>(m, "CameraModel")
      .def(py::init<const CameraParams&, double>(), py::arg("params"), py::arg("min_depth") = 1e-3)
      .def_property_readonly("params", &CameraModel::params)
      .def_property_readonly("intrinsics", &CameraModel::intrinsics)
      .def_property_readonly("min_depth", &CameraModel::min_depth)
      .def(
          "project",
          [](const CameraModel& c, const Vector3d& X) -> py::object {
            Eigen::Vector2d uv;
            Matrix23d J;
            if (!c.project(X, uv, &J)) return py::none();
            return py::make_tuple(uv, J);
          },
          py::arg("X_C"), "Returns (uv, J_uv_X), or None behind the camera.")
      .def(
          "project_marker",
          [](const CameraModel& c, double size, const Vector3d& p, const Matrix3d& R) {
            Vector8d corners = Vector8d::Zero();
            Matrix86d J = Matrix86d::Zero();
            const CameraStatus st = c.project_marker(size, p, R, corners, &J);
            return py::make_tuple(st, corners, J);
          },
          py::arg("size"), py::arg("p_CM"), py::arg("R_CM"),
          "Returns (status, corners[8] AprilTag order, J_corners_pose 8x6).")
      .def(
          "pose_covariance",
          [](const CameraModel& c, double size, double sigma_c, const Vector3d& p,
             const Matrix3d& R) {
            Matrix6d cov = Matrix6d::Zero();
            const CameraStatus st = c.pose_covariance(size, sigma_c, p, R, cov);
            return py::make_tuple(st, cov);
          },
          py::arg("size"), py::arg("sigma_c"), py::arg("p_CM"), py::arg("R_CM"),
          "Returns (status, cov_C 6x6) of [p_CM, dtheta], sigma_c^2 (J^T J)^-1 (eq. 9).")
      .def(
          "refine_pose",
          [](const CameraModel& c, double size, const Vector8d& corners, const Vector3d& p,
             const Matrix3d& R, int max_iterations) {
            Vector3d p_out = p;
            Matrix3d R_out = R;
            double rms = std::numeric_limits<double>::infinity();
            int it = 0;
            const CameraStatus st =
                c.refine_pose(size, corners, p_out, R_out, max_iterations, &rms, &it);
            return py::make_tuple(st, p_out, R_out, rms, it);
          },
          py::arg("size"), py::arg("corners"), py::arg("p_CM"), py::arg("R_CM"),
          py::arg("max_iterations") = 20,
          "Levenberg-Marquardt pose from 8 corner pixels; returns (status, p, R, rms, iterations).")
      .def("reprojection_rms", &CameraModel::reprojection_rms, py::arg("size"), py::arg("corners"),
           py::arg("p_CM"), py::arg("R_CM"))
      .def(
          "pose_to_body",
          [](const CameraModel& c, const Vector3d& p, const Matrix3d& R) {
            Vector3d pB;
            Matrix3d RB;
            c.pose_to_body(p, R, pB, RB);
            return py::make_tuple(pB, RB);
          },
          py::arg("p_CM"), py::arg("R_CM"), "Returns (p_BM, R_BM).")
      .def(
          "covariance_to_body",
          [](const CameraModel& c, const Matrix6d& cov_C) {
            Matrix6d cov_B, J;
            c.covariance_to_body(cov_C, cov_B, &J);
            return py::make_tuple(cov_B, J);
          },
          py::arg("cov_C"), "Returns (cov_B, J_B_C).")
      .def("measure", &CameraModel::measure, py::arg("size"), py::arg("p_CM"), py::arg("R_CM"),
           py::arg("sigma_c") = -1.0,
           "Pose and covariance in the body frame of a marker pose in the camera frame.")
      .def(
          "measure_batch",
          [](const CameraModel& c, double size, const Eigen::Matrix3Xd& p,
             const Eigen::Matrix4Xd& q, double sigma_c) {
            std::vector<MarkerMeasurement> out(static_cast<size_t>(p.cols()));
            if (p.cols() != q.cols())
              throw std::invalid_argument("measure_batch: p_CM and q_CM differ in length");
            {
              py::gil_scoped_release release;
              c.measure_batch(size, p, q, sigma_c, out.data());
            }
            return out;
          },
          py::arg("size"), py::arg("p_CM"), py::arg("q_CM"), py::arg("sigma_c") = -1.0,
          "Batch of measure(): p_CM 3 x n, q_CM 4 x n [w x y z].");
}

}  // namespace pcnmpc::bindings
