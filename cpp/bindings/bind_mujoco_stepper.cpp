#include <pybind11/eigen.h>
#include <pybind11/numpy.h>

#include <cstdint>
#include <string>

#include "bindings.hpp"
#include "pcnmpc/mujoco_stepper.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

void bind_mujoco_stepper(py::module_& m) {
  using Doubles = py::array_t<double, py::array::c_style | py::array::forcecast>;
  const auto command = [](MujocoStepper& s, const Doubles& cmd) {
    if (!s.set_command(cmd.data(), static_cast<int>(cmd.size())))
      throw py::value_error("MujocoStepper: the thrust command must have " +
                            std::to_string(s.command().size()) + " entries, got " +
                            std::to_string(cmd.size()));
  };
  py::class_<MujocoStepper>(m, "MujocoStepper")
      .def(py::init([](const std::string& library, std::uintptr_t model, std::uintptr_t data,
                       int gyro_adr, int accel_adr, double imu_period, bool imu_noise,
                       double gyro_noise, double accel_noise, double thrust_min, double thrust_max,
                       int capacity) {
             MujocoStepperSettings s;
             s.gyro_adr = gyro_adr;
             s.accel_adr = accel_adr;
             s.imu_period = imu_period;
             s.imu_noise = imu_noise;
             s.gyro_noise = gyro_noise;
             s.accel_noise = accel_noise;
             s.thrust_min = thrust_min;
             s.thrust_max = thrust_max;
             s.capacity = capacity;
             return new MujocoStepper(library, model, data, s);
           }),
           py::arg("library"), py::arg("model"), py::arg("data"), py::arg("gyro_adr"),
           py::arg("accel_adr"), py::arg("imu_period"), py::arg("imu_noise"), py::arg("gyro_noise"),
           py::arg("accel_noise"), py::arg("thrust_min"), py::arg("thrust_max"),
           py::arg("capacity") = 1024)
      .def("reset", &MujocoStepper::reset)
      .def("clear_noise", &MujocoStepper::clear_noise)
      .def("set_command", command, py::arg("cmd"))
      .def_property_readonly("command", &MujocoStepper::command)
      .def_property_readonly("samples", &MujocoStepper::samples)
      .def_property_readonly("noise_needed", &MujocoStepper::noise_needed)
      .def(
          "step",
          [command](MujocoStepper& s, py::object cmd, int n, Eskf* filter) {
            if (!cmd.is_none()) command(s, cmd.cast<Doubles>());
            int warning = -1;
            {
              py::gil_scoped_release release;
              warning = s.step(n);
              if (filter != nullptr) s.feed(*filter);
            }
            return py::make_tuple(warning, s.noise_needed());
          },
          py::arg("cmd"), py::arg("n"), py::arg("filter") = nullptr,
          "n physics steps with the command cmd (None: the last one), then, given a filter, "
          "the IMU samples into it if their noise is there. Returns (index of the first MuJoCo "
          "warning with a non-zero counter or -1, normals still needed by the held samples).")
      .def(
          "add_noise",
          [](MujocoStepper& s, const Doubles& z) {
            if (z.ndim() != 2 || z.shape(1) != 6)
              throw py::value_error("MujocoStepper.add_noise: z must be (rows, 6)");
            s.add_noise(z.data(), static_cast<int>(z.shape(0)));
          },
          py::arg("z"), "Rows of 6 standard normals for the samples to come, in draw order.")
      .def(
          "feed",
          [](MujocoStepper& s, Eskf& filter) {
            py::gil_scoped_release release;
            return s.feed(filter);
          },
          py::arg("filter"), "The held samples into the filter; False when noise is missing.")
      .def(
          "pop",
          [](MujocoStepper& s) {
            const py::ssize_t k = s.samples();
            py::array_t<double> t(k), g({k, py::ssize_t(3)}), a({k, py::ssize_t(3)});
            if (!s.pop(t.mutable_data(), g.mutable_data(), a.mutable_data()))
              throw py::value_error("MujocoStepper.pop: add_noise first (noise_needed > 0)");
            return py::make_tuple(t, g, a);
          },
          "The held samples with their noise: (t (k,), gyro (k, 3), accel (k, 3)).");
}

}  // namespace pcnmpc::bindings
