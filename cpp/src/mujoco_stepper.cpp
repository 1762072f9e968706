#include "pcnmpc/mujoco_stepper.hpp"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <stdexcept>

#ifdef PCNMPC_WITH_MUJOCO
#include <dlfcn.h>
#include <mujoco/mujoco.h>
#endif

namespace pcnmpc {

#ifdef PCNMPC_WITH_MUJOCO

struct MujocoStepper::Api {
  void* handle = nullptr;
  void (*step)(const mjModel*, mjData*) = nullptr;
};

namespace {
const mjModel* M(void* p) { return static_cast<const mjModel*>(p); }
mjData* D(void* p) { return static_cast<mjData*>(p); }
}  // namespace

MujocoStepper::MujocoStepper(const std::string& library, std::uintptr_t model, std::uintptr_t data,
                             const MujocoStepperSettings& settings)
    : settings_(settings) {
  if (model == 0 || data == 0) throw std::invalid_argument("MujocoStepper: null model or data");
  if (!(settings.imu_period > 0.0) || settings.capacity < 1 ||
      !(settings.thrust_min <= settings.thrust_max))
    throw std::invalid_argument("MujocoStepper: imu_period, capacity or thrust bounds invalid");
  // The instance the Python package loaded (RTLD_NOLOAD), or the file itself.
  void* h = dlopen(library.c_str(), RTLD_NOW | RTLD_LOCAL | RTLD_NOLOAD);
  if (h == nullptr) h = dlopen(library.c_str(), RTLD_NOW | RTLD_LOCAL);
  if (h == nullptr) throw std::runtime_error("MujocoStepper: cannot load " + library);
  auto version = reinterpret_cast<int (*)()>(dlsym(h, "mj_version"));
  auto step = reinterpret_cast<void (*)(const mjModel*, mjData*)>(dlsym(h, "mj_step"));
  if (version == nullptr || step == nullptr || version() != mjVERSION_HEADER) {
    const int v = version ? version() : -1;
    dlclose(h);
    throw std::runtime_error("MujocoStepper: " + library + " is MuJoCo " + std::to_string(v) +
                             ", pcnmpc was built with the headers of " +
                             std::to_string(mjVERSION_HEADER));
  }
  api_ = new Api{h, step};
  model_ = reinterpret_cast<void*>(model);
  data_ = reinterpret_cast<void*>(data);
  const mjModel* m = M(model_);
  if (settings.gyro_adr < 0 || settings.gyro_adr + 3 > m->nsensordata || settings.accel_adr < 0 ||
      settings.accel_adr + 3 > m->nsensordata) {
    dlclose(h);
    delete api_;
    api_ = nullptr;
    throw std::invalid_argument("MujocoStepper: IMU sensor addresses outside sensordata");
  }
  cmd_ = Eigen::Map<const Eigen::VectorXd>(D(data_)->ctrl, m->nu);
  t_.setZero(settings.capacity);
  gyro_.setZero(settings.capacity, 3);
  accel_.setZero(settings.capacity, 3);
  noise_.reserve(6 * static_cast<size_t>(settings.capacity));
}

MujocoStepper::~MujocoStepper() {
  if (api_ != nullptr) {
    dlclose(api_->handle);
    delete api_;
  }
}

bool MujocoStepper::set_command(const double* cmd, int n) {
  if (n != cmd_.size()) return false;
  for (int i = 0; i < n; ++i) {
    const double c = std::isfinite(cmd[i]) ? cmd[i] : cmd_[i];  // World.step: np.where, np.clip
    cmd_[i] = std::min(std::max(c, settings_.thrust_min), settings_.thrust_max);
  }
  Eigen::Map<Eigen::VectorXd>(D(data_)->ctrl, cmd_.size()) = cmd_;
  return true;
}

int MujocoStepper::step(int n) {
  const mjModel* m = M(model_);
  mjData* d = D(data_);
  Eigen::Map<Eigen::VectorXd>(d->ctrl, cmd_.size()) = cmd_;
  const double* s = d->sensordata;
  for (int i = 0; i < n; ++i) {
    const double t_before = d->time;
    api_->step(m, d);
    if (t_before + 1e-9 >= next_imu_) {
      if (samples_ == t_.size()) {  // more samples than a call usually makes: grow
        const int cap = 2 * samples_;
        t_.conservativeResize(cap);
        gyro_.conservativeResize(cap, 3);
        accel_.conservativeResize(cap, 3);
      }
      t_[samples_] = t_before;
      for (int k = 0; k < 3; ++k) {
        gyro_(samples_, k) = s[settings_.gyro_adr + k];
        accel_(samples_, k) = s[settings_.accel_adr + k];
      }
      ++samples_;
      next_imu_ += settings_.imu_period;
      if (next_imu_ <= t_before) next_imu_ = t_before + settings_.imu_period;  // never behind
    }
  }
  for (int i = 0; i < mjNWARNING; ++i)
    if (d->warning[i].number > 0) return i;
  return -1;
}

double MujocoStepper::time() const { return D(data_)->time; }

int MujocoStepper::state_size() const {
  const mjModel* m = M(model_);
  return 13 + (m->na ? m->na : m->nu);
}

void MujocoStepper::state(double* out) const {
  const mjModel* m = M(model_);
  const mjData* d = D(data_);
  std::copy(d->qpos, d->qpos + 7, out);
  std::copy(d->qvel, d->qvel + 6, out + 7);
  const double* g = m->na ? d->act : d->ctrl;  // World.state
  std::copy(g, g + (m->na ? m->na : m->nu), out + 13);
}

bool MujocoStepper::touching(int ground, int body) const {
  const mjModel* m = M(model_);
  const mjData* d = D(data_);
  for (int i = 0; i < d->ncon; ++i) {
    const int g1 = d->contact[i].geom[0], g2 = d->contact[i].geom[1];
    if (g1 != ground && g2 != ground) continue;
    const int other = g1 == ground ? g2 : g1;
    if (other >= 0 && other < m->ngeom && m->geom_bodyid[other] == body) return true;
  }
  return false;
}

#else  // built without MuJoCo's headers: World steps in Python

struct MujocoStepper::Api {};

MujocoStepper::MujocoStepper(const std::string&, std::uintptr_t, std::uintptr_t,
                             const MujocoStepperSettings& settings)
    : settings_(settings) {
  throw std::runtime_error("MujocoStepper: pcnmpc was built without MuJoCo's headers");
}
MujocoStepper::~MujocoStepper() = default;
bool MujocoStepper::set_command(const double*, int) { return false; }
int MujocoStepper::step(int) { return -1; }
double MujocoStepper::time() const { return 0.0; }
int MujocoStepper::state_size() const { return 13; }
void MujocoStepper::state(double*) const {}
bool MujocoStepper::touching(int, int) const { return false; }

#endif

void MujocoStepper::reset() {
  next_imu_ = 0.0;
  samples_ = 0;
}

void MujocoStepper::clear_noise() {
  noise_.clear();
  noise_head_ = 0;
}

int MujocoStepper::noise_needed() const {
  if (!settings_.imu_noise) return 0;
  const int have = static_cast<int>((noise_.size() - noise_head_) / 6);
  return std::max(0, samples_ - have);
}

void MujocoStepper::add_noise(const double* z, int rows) {
  noise_.erase(noise_.begin(), noise_.begin() + static_cast<std::ptrdiff_t>(noise_head_));
  noise_head_ = 0;
  noise_.insert(noise_.end(), z, z + 6 * static_cast<size_t>(rows));
}

void MujocoStepper::noisy(int k) {
  if (!settings_.imu_noise) return;
  const double* z = noise_.data() + noise_head_;
  for (int i = 0; i < k; ++i, z += 6) {
    // World.pop_imu_arrays: noise = z * sigma, then data += noise (the same two roundings).
    for (int a = 0; a < 3; ++a) {
      const double g = z[a] * settings_.gyro_noise;
      const double f = z[3 + a] * settings_.accel_noise;
      gyro_(i, a) += g;
      accel_(i, a) += f;
    }
  }
  noise_head_ += 6 * static_cast<size_t>(k);
}

bool MujocoStepper::pop(double* t, double* gyro, double* accel) {
  if (noise_needed() > 0) return false;
  const int k = samples_;
  noisy(k);
  for (int i = 0; i < k; ++i) {
    t[i] = t_[i];
    for (int a = 0; a < 3; ++a) {
      gyro[3 * i + a] = gyro_(i, a);
      accel[3 * i + a] = accel_(i, a);
    }
  }
  samples_ = 0;
  return true;
}

bool MujocoStepper::feed(Eskf& filter) {
  if (noise_needed() > 0) return false;
  const int k = samples_;
  if (k == 0) return true;
  noisy(k);
  filter.process_imu_batch(t_.head(k), gyro_.topRows(k), accel_.topRows(k));
  samples_ = 0;
  return true;
}

}  // namespace pcnmpc
