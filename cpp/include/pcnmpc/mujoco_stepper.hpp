// The physics between two events of the closed loop in one call (python/pcnmpc/sim/world.py,
// World.step, is the reference and the fallback): MuJoCo steps with the thrust command, the IMU
// sampled at its rate and stamped with the time of the state its sensors were computed from
// (after mj_step, the state before the step), the platform's white noise from standard normals
// the caller draws ahead (the Python generator's stream, so runs repeat seed for seed), and the
// samples handed to the filter in one batch.
//
// MuJoCo is reached through its C API in the libmujoco the Python package has loaded (dlopen of
// that file: nothing is linked at build time), with the headers of the same release (checked at
// construction). Built without those headers, the constructor throws and World steps in Python.
//
// Model and data apart: the buffers are sized at construction; step() and feed() allocate only
// when a call produces more samples than they hold.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

#include "pcnmpc/eskf.hpp"

namespace pcnmpc {

struct MujocoStepperSettings {
  int gyro_adr = 0, accel_adr = 0;  // the IMU's offsets in mjData.sensordata
  double imu_period = 0.002;        // s
  bool imu_noise = true;            // add the white noise below (else the samples are exact)
  double gyro_noise = 0.0, accel_noise = 0.0;  // per sample, rad/s and m/s^2
  double thrust_min = 0.0, thrust_max = 0.0;   // N, per motor: the command's bounds
  int capacity = 1024;                         // samples held before a buffer grows
};

class MujocoStepper {
 public:
  // model, data: the addresses of a mujoco.MjModel / MjData (their _address), which must outlive
  // this object. Throws std::runtime_error when libmujoco cannot be attached, its release is not
  // the headers', or pcnmpc was built without them; std::invalid_argument on bad settings.
  MujocoStepper(const std::string& library, std::uintptr_t model, std::uintptr_t data,
                const MujocoStepperSettings& settings);
  ~MujocoStepper();
  MujocoStepper(const MujocoStepper&) = delete;
  MujocoStepper& operator=(const MujocoStepper&) = delete;

  // Next IMU sample due at t = 0, no sample held (World.reset). The normals drawn ahead stay:
  // they are the generator's next ones.
  void reset();
  // Drop the normals drawn ahead (a new generator).
  void clear_noise();
  // The command for the next steps: non-finite entries keep the previous command, then clipped
  // to the thrust bounds; written to mjData.ctrl. Returns false on a wrong size.
  bool set_command(const double* cmd, int n);
  const Eigen::VectorXd& command() const { return cmd_; }

  // n physics steps; returns the index of the first MuJoCo warning whose counter is non-zero
  // after them, or -1.
  int step(int n);

  // Samples held (since the last pop or feed), and the standard normals (rows of 6) still needed
  // to give them their noise.
  int samples() const { return samples_; }
  int noise_needed() const;
  // Rows of 6 standard normals, in the generator's order, for the samples to come.
  void add_noise(const double* z, int rows);

  // The held samples with their noise: t (k), gyro and accel (k x 3, row-major) into the caller's
  // arrays of room k = samples(); then none is held. False when noise_needed() > 0.
  bool pop(double* t, double* gyro, double* accel);
  // The same into the filter (process_imu_batch). False when noise_needed() > 0.
  bool feed(Eskf& filter);

  // What the closed loop reads between batches (python/pcnmpc/sim/world.py is the reference):
  // the simulated time, the ground truth in the controller's layout [p, q (wxyz), v (world),
  // w (body), thrusts] (13 + np: the actuator states with motor lag, else the controls), and
  // whether a geom of `body` touches the geom `ground`.
  double time() const;
  int state_size() const;
  void state(double* out) const;
  bool touching(int ground, int body) const;

 private:
  void noisy(int k);  // noise onto the first k held samples, consuming k rows

  struct Api;
  Api* api_ = nullptr;
  void* model_ = nullptr;
  void* data_ = nullptr;
  MujocoStepperSettings settings_;
  Eigen::VectorXd cmd_;
  double next_imu_ = 0.0;
  int samples_ = 0;
  Eigen::VectorXd t_;                                                       // capacity
  Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> gyro_, accel_;  // capacity x 3
  std::vector<double> noise_;  // rows of 6, consumed from noise_head_
  size_t noise_head_ = 0;
};

}  // namespace pcnmpc
