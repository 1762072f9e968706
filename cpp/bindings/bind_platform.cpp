#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "pcnmpc/platform.hpp"
#include "pcnmpc/timing.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_platform(py::module_& m) {
  py::class_<CameraParams>(m, "CameraParams")
      .def(py::init<>())
      .def_readwrite("p_BC", &CameraParams::p_BC)
      .def_readwrite("R_BC", &CameraParams::R_BC)
      .def_readwrite("fov_h", &CameraParams::fov_h)
      .def_readwrite("width", &CameraParams::width)
      .def_readwrite("height", &CameraParams::height)
      .def_readwrite("pixel_noise", &CameraParams::pixel_noise)
      .def_readwrite("rate", &CameraParams::rate)
      .def("tan_half_h", &CameraParams::tan_half_h)
      .def("tan_half_v", &CameraParams::tan_half_v)
      .def("focal_px", &CameraParams::focal_px);

  py::class_<PlatformParams>(m, "PlatformParams")
      .def(py::init<>())
      .def_readwrite("name", &PlatformParams::name)
      .def_readwrite("mass", &PlatformParams::mass)
      .def_readwrite("inertia", &PlatformParams::inertia)
      .def_readwrite("drag_coefficient", &PlatformParams::drag_coefficient)
      .def_readwrite("positions", &PlatformParams::positions)
      .def_readwrite("directions", &PlatformParams::directions)
      .def_readwrite("spins", &PlatformParams::spins)
      .def_readwrite("thrust_min", &PlatformParams::thrust_min)
      .def_readwrite("thrust_max", &PlatformParams::thrust_max)
      .def_readwrite("rate_min", &PlatformParams::rate_min)
      .def_readwrite("rate_max", &PlatformParams::rate_max)
      .def_readwrite("gravity", &PlatformParams::gravity)
      .def_readwrite("camera", &PlatformParams::camera);

  py::class_<PlatformCheck>(m, "PlatformCheck")
      .def_readonly("ok", &PlatformCheck::ok)
      .def_readonly("message", &PlatformCheck::message)
      .def_readonly("rank", &PlatformCheck::rank);

  py::class_<PlatformData>(m, "PlatformData").def(py::init<const Platform&>());

  py::class_<Platform>(m, "Platform")
      .def(py::init<const PlatformParams&>())
      .def_property_readonly("params", &Platform::params)
      .def_property_readonly("num_propellers", &Platform::num_propellers)
      .def_property_readonly("nx", &Platform::nx)
      .def_property_readonly("nu", &Platform::nu)
      .def_property_readonly("Gf", &Platform::Gf)
      .def_property_readonly("Gt", &Platform::Gt)
      .def(
          "dynamics",
          [](const Platform& p, const VectorXd& x, const VectorXd& u) {
            VectorXd xdot(p.nx());
            MatrixXd Jx, Ju;
            p.dynamics(x, u, xdot, &Jx, &Ju);
            return py::make_tuple(xdot, Jx, Ju);
          },
          py::arg("x"), py::arg("u"), "Returns (xdot, J_xdot_x, J_xdot_u).")
      .def(
          "rk4",
          [](const Platform& p, PlatformData& d, const VectorXd& x, const VectorXd& u, double dt) {
            VectorXd xn(p.nx());
            MatrixXd Jx, Ju;
            p.rk4(d, x, u, dt, xn, &Jx, &Ju);
            return py::make_tuple(xn, Jx, Ju);
          },
          py::arg("data"), py::arg("x"), py::arg("u"), py::arg("dt"),
          "Returns (x_next, J_next_x, J_next_u).")
      .def(
          "rk4_tangent",
          [](const Platform& p, PlatformData& d, const VectorXd& x, const VectorXd& u, double dt) {
            VectorXd xn(p.nx());
            MatrixXd Jdx(p.nx(), p.nx() - 1), Ju(p.nx(), p.nu());
            p.rk4_tangent(d, x, u, dt, xn, Jdx, Ju);
            return py::make_tuple(xn, Jdx, Ju);
          },
          py::arg("data"), py::arg("x"), py::arg("u"), py::arg("dt"),
          "Returns (x_next, J_next_dx, J_next_u), dx the local tangent of x (12 + np).")
      .def(
          "_rk4_generic",
          [](const Platform& p, PlatformData& d, const VectorXd& x, const VectorXd& u, double dt) {
            VectorXd xn(p.nx());
            MatrixXd Jx, Ju;
            p.rk4_generic(d, x, u, dt, xn, &Jx, &Ju);
            return py::make_tuple(xn, Jx, Ju);
          },
          py::arg("data"), py::arg("x"), py::arg("u"), py::arg("dt"),
          "Testing hook: rk4 on the dynamic-size path (the fixed-size one serves np 4, 6, 8).")
      .def(
          "benchmark",
          [](const Platform& p, const std::string& what, int samples, int batch, double dt) {
            // Times in C++ (no Python call overhead): one sample = mean of `batch` calls, in us.
            PlatformData d(p);
            VectorXd x = VectorXd::Zero(p.nx()), u = VectorXd::Zero(p.nu()), y(p.nx());
            x[StateIndex::q] = 1.0;
            x.tail(p.nu()).setConstant(0.5 * (p.params().thrust_min + p.params().thrust_max));
            MatrixXd Jx(p.nx(), p.nx()), Ju(p.nx(), p.nu());
            std::vector<double> out;
            out.reserve(samples);
            py::gil_scoped_release release;
            for (int s = 0; s < samples; ++s) {
              Stopwatch sw;
              for (int b = 0; b < batch; ++b) {
                x[0] += 1e-12;  // keep the compiler from hoisting the call
                if (what == "dynamics") {
                  p.dynamics(x, u, y);
                } else if (what == "dynamics_jacobians") {
                  p.dynamics(x, u, y, &Jx, &Ju);
                } else if (what == "rk4") {
                  p.rk4(d, x, u, dt, y);
                } else {
                  p.rk4(d, x, u, dt, y, &Jx, &Ju);
                }
              }
              out.push_back(sw.elapsed_us() / batch);
            }
            return out;
          },
          py::arg("what"), py::arg("samples") = 200, py::arg("batch") = 50, py::arg("dt") = 0.08,
          "Per-call times (us) of 'dynamics', 'dynamics_jacobians', 'rk4' or 'rk4_sensitivities'.")
      .def("hover_thrusts", &Platform::hover_thrusts)
      .def("check", &Platform::check);
}

}  // namespace pcnmpc::bindings
