#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <utility>
#include <vector>

#include "bindings.hpp"
#include "pcnmpc/eskf.hpp"
#include "pcnmpc/so3.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {

using Eigen::Vector3d;
using Eigen::Vector4d;
using RowsX3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
using RowsX4 = Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor>;

Eigen::Quaterniond quat_checked(const Vector4d& q_wxyz, const char* what) {
  if (!q_wxyz.allFinite() || q_wxyz.norm() < 1e-6)
    throw py::value_error(std::string(what) + ": quaternion must be finite and non-zero");
  return so3::quat(q_wxyz).normalized();
}

EskfBodyState body_from(const Vector3d& p, const Vector4d& q, const Vector3d& v, const Vector3d& w,
                        const Vector3d& a) {
  EskfBodyState x;
  x.p = p;
  x.q = quat_checked(q, "q");
  x.v = v;
  x.w = w;
  x.a = a;
  return x;
}

// The map in slot order (the single accessors and snapshot).
Eigen::VectorXi marker_ids(const Eskf& f) {
  Eigen::VectorXi ids(f.num_markers());
  for (int i = 0; i < f.num_markers(); ++i) ids[i] = f.marker_id(i);
  return ids;
}

RowsX3 marker_positions(const Eskf& f) {
  RowsX3 out(f.num_markers(), 3);
  for (int i = 0; i < f.num_markers(); ++i) out.row(i) = f.marker_position(i);
  return out;
}

RowsX4 marker_quaternions(const Eskf& f) {
  RowsX4 out(f.num_markers(), 4);
  for (int i = 0; i < f.num_markers(); ++i) out.row(i) = so3::wxyz(f.marker_attitude(i));
  return out;
}

Eigen::VectorXd marker_traces(const Eskf& f) {
  Eigen::VectorXd tr(f.num_markers());
  for (int i = 0; i < f.num_markers(); ++i) tr[i] = f.marker_trace(i);
  return tr;
}

}  // namespace

void bind_eskf(py::module_& m) {
  py::enum_<EskfStatus>(m, "EskfStatus")
      .value("Accepted", EskfStatus::Accepted)
      .value("Initialized", EskfStatus::Initialized)
      .value("RejectedGate", EskfStatus::RejectedGate)
      .value("RejectedNonFinite", EskfStatus::RejectedNonFinite)
      .value("RejectedInvalid", EskfStatus::RejectedInvalid)
      .value("Stale", EskfStatus::Stale)
      .value("IgnoredCapacity", EskfStatus::IgnoredCapacity)
      .value("Pending", EskfStatus::Pending)
      .value("NotInitialized", EskfStatus::NotInitialized)
      .def("__str__", [](EskfStatus s) { return std::string(to_string(s)); });

  py::class_<EskfSettings>(m, "EskfSettings")
      .def(py::init<>())
      .def_readwrite("angular_acceleration_noise", &EskfSettings::angular_acceleration_noise)
      .def_readwrite("jerk_noise", &EskfSettings::jerk_noise)
      .def_readwrite("marker_process_noise_position", &EskfSettings::marker_process_noise_position)
      .def_readwrite("marker_process_noise_rotation", &EskfSettings::marker_process_noise_rotation)
      .def_readwrite("marker_aging_noise", &EskfSettings::marker_aging_noise)
      .def_readwrite("marker_visibility_grace", &EskfSettings::marker_visibility_grace)
      .def_readwrite("marker_confirmations", &EskfSettings::marker_confirmations)
      .def_readwrite("marker_confirmation_window", &EskfSettings::marker_confirmation_window)
      .def_readwrite("gyro_noise", &EskfSettings::gyro_noise)
      .def_readwrite("accel_noise", &EskfSettings::accel_noise)
      .def_readwrite("gravity", &EskfSettings::gravity)
      .def_readwrite("gate_gyro", &EskfSettings::gate_gyro)
      .def_readwrite("gate_accel", &EskfSettings::gate_accel)
      .def_readwrite("imu_lockout_samples", &EskfSettings::imu_lockout_samples)
      .def_readwrite("gate_marker", &EskfSettings::gate_marker)
      .def_readwrite("gate_marker_position", &EskfSettings::gate_marker_position)
      .def_readwrite("marker_recovery_rejections", &EskfSettings::marker_recovery_rejections)
      .def_readwrite("marker_hypothesis_resolved", &EskfSettings::marker_hypothesis_resolved)
      .def_readwrite("variance_floor", &EskfSettings::variance_floor)
      .def_readwrite("max_dt", &EskfSettings::max_dt)
      .def_readwrite("initial_position_sigma", &EskfSettings::initial_position_sigma)
      .def_readwrite("initial_attitude_sigma", &EskfSettings::initial_attitude_sigma)
      .def_readwrite("initial_velocity_sigma", &EskfSettings::initial_velocity_sigma)
      .def_readwrite("initial_angular_velocity_sigma",
                     &EskfSettings::initial_angular_velocity_sigma)
      .def_readwrite("initial_acceleration_sigma", &EskfSettings::initial_acceleration_sigma)
      .def_readwrite("defer_marker_blocks", &EskfSettings::defer_marker_blocks)
      .def_readwrite("defer_max_correction", &EskfSettings::defer_max_correction)
      .def("validate", &EskfSettings::validate);

  py::class_<EskfStats>(m, "EskfStats")
      .def_readonly("predictions", &EskfStats::predictions)
      .def_readonly("gyro_accepted", &EskfStats::gyro_accepted)
      .def_readonly("gyro_rejected", &EskfStats::gyro_rejected)
      .def_readonly("accel_accepted", &EskfStats::accel_accepted)
      .def_readonly("accel_rejected", &EskfStats::accel_rejected)
      .def_readonly("gyro_recoveries", &EskfStats::gyro_recoveries)
      .def_readonly("accel_recoveries", &EskfStats::accel_recoveries)
      .def_readonly("marker_accepted", &EskfStats::marker_accepted)
      .def_readonly("marker_rejected", &EskfStats::marker_rejected)
      .def_readonly("markers_initialized", &EskfStats::markers_initialized)
      .def_readonly("markers_ignored", &EskfStats::markers_ignored)
      .def_readonly("markers_unconfirmed", &EskfStats::markers_unconfirmed)
      .def_readonly("markers_ambiguous", &EskfStats::markers_ambiguous)
      .def_readonly("markers_resolved", &EskfStats::markers_resolved)
      .def_readonly("markers_flipped", &EskfStats::markers_flipped)
      .def_readonly("markers_reinitialized", &EskfStats::markers_reinitialized)
      .def_readonly("marker_position_only", &EskfStats::marker_position_only)
      .def_readonly("candidates_restarted", &EskfStats::candidates_restarted)
      .def_readonly("imu_updates_deferred", &EskfStats::imu_updates_deferred)
      .def_readonly("imu_updates_direct", &EskfStats::imu_updates_direct)
      .def_readonly("nonfinite", &EskfStats::nonfinite)
      .def_readonly("invalid", &EskfStats::invalid)
      .def_readonly("stale", &EskfStats::stale)
      .def_readonly("not_initialized", &EskfStats::not_initialized)
      .def_readonly("last_nis_gyro", &EskfStats::last_nis_gyro)
      .def_readonly("last_nis_accel", &EskfStats::last_nis_accel)
      .def_readonly("last_nis_marker", &EskfStats::last_nis_marker)
      .def_readonly("last_predict_us", &EskfStats::last_predict_us)
      .def_readonly("total_predict_us", &EskfStats::total_predict_us)
      .def_readonly("last_update_us", &EskfStats::last_update_us)
      .def_readonly("total_update_us", &EskfStats::total_update_us);

  py::class_<MarkerAlternative>(m, "MarkerAlternative")
      .def(py::init<>())
      .def_readwrite("p_B", &MarkerAlternative::p_B)
      .def_readwrite("q_B_wxyz", &MarkerAlternative::q_B_wxyz)
      .def_readwrite("cov", &MarkerAlternative::cov)
      .def_readwrite("cov_chosen", &MarkerAlternative::cov_chosen)
      .def_readwrite("weight", &MarkerAlternative::weight)
      .def_readwrite("corner_weight", &MarkerAlternative::corner_weight);

  py::class_<Eskf>(m, "Eskf")
      .def(py::init<int, const EskfSettings&>(), py::arg("capacity"),
           py::arg("settings") = EskfSettings())
      .def(
          "reset",
          [](Eskf& f, double t, const Vector3d& p, const Vector4d& q, const Vector3d& v,
             const Vector3d& w) { f.reset(t, p, quat_checked(q, "reset"), v, w); },
          py::arg("t"), py::arg("p"), py::arg("q_wxyz"), py::arg("v"), py::arg("w"))
      .def("predict", &Eskf::predict, py::arg("t"))
      .def("update_gyro", &Eskf::update_gyro, py::arg("t"), py::arg("w_meas"))
      .def("update_accel", &Eskf::update_accel, py::arg("t"), py::arg("f_meas"))
      .def(
          "update_marker",
          [](Eskf& f, double t, int id, const Vector3d& p_B, const Vector4d& q_B,
             const Matrix6d& cov, const MarkerAlternative* alt) {
            return f.update_marker(t, id, p_B, q_B, cov, alt);
          },
          py::arg("t"), py::arg("id"), py::arg("p_B"), py::arg("q_B_wxyz"), py::arg("cov"),
          py::arg("alt") = nullptr)
      .def(
          "predict_marker",
          [](const Eskf& f, int id) -> py::object {
            MarkerPrediction pr;
            if (!f.predict_marker(id, pr)) return py::none();
            return py::make_tuple(pr.p_B, Vector4d(so3::wxyz(pr.q_B)), pr.S, pr.ambiguous);
          },
          py::arg("id"),
          "(p_B, q_B [w x y z], S = H P H^T (6, 6), ambiguous) of a mapped marker, else None.")
      .def(
          "predict_markers",
          [](const Eskf& f) {
            // predict_marker of every mapped marker in slot order, those it predicts: one call.
            std::vector<std::pair<int, MarkerPrediction>> got;
            got.reserve(static_cast<size_t>(f.num_markers()));
            MarkerPrediction pr;
            for (int i = 0; i < f.num_markers(); ++i)
              if (f.predict_marker(f.marker_id(i), pr)) got.emplace_back(f.marker_id(i), pr);
            const py::ssize_t k = static_cast<py::ssize_t>(got.size());
            Eigen::VectorXi ids(k);
            RowsX3 P(k, 3);
            RowsX4 Q(k, 4);
            py::array_t<double> S({k, py::ssize_t(6), py::ssize_t(6)});
            auto s = S.mutable_unchecked<3>();
            for (py::ssize_t r = 0; r < k; ++r) {
              const MarkerPrediction& m = got[static_cast<size_t>(r)].second;
              ids[r] = got[static_cast<size_t>(r)].first;
              P.row(r) = m.p_B;
              Q.row(r) = so3::wxyz(m.q_B);
              for (int a = 0; a < 6; ++a)
                for (int b = 0; b < 6; ++b) s(r, a, b) = m.S(a, b);
            }
            return py::make_tuple(ids, P, Q, S);
          },
          "(ids (k,), p_B (k, 3), q_B [w x y z] (k, 4), S (k, 6, 6)) of the mapped markers that "
          "predict_marker predicts, in slot order.")
      .def("marker_ambiguous", &Eskf::marker_ambiguous, py::arg("slot"))
      .def(
          "process_imu",
          [](Eskf& f, double t, const Vector3d& gyro, const Vector3d& accel) {
            // One IMU sample: predict to t, then the gyro and the accelerometer updates.
            const EskfStatus sg = f.update_gyro(t, gyro);
            const EskfStatus sa = f.update_accel(t, accel);
            return std::make_pair(sg, sa);
          },
          py::arg("t"), py::arg("gyro"), py::arg("accel"),
          "predict(t), update_gyro, update_accel; returns both statuses.")
      .def(
          "process_imu_batch",
          [](Eskf& f, const Eigen::Ref<const Eigen::VectorXd>& t,
             const Eigen::Ref<const RowsX3>& gyro, const Eigen::Ref<const RowsX3>& accel) {
            if (gyro.rows() != t.size() || accel.rows() != t.size())
              throw py::value_error("process_imu_batch: t (k,), gyro and accel (k, 3) expected");
            std::vector<EskfStatus> st(static_cast<size_t>(2 * t.size()));
            {
              py::gil_scoped_release release;
              f.process_imu_batch(t, gyro, accel, st.data());
            }
            py::array_t<int> status({static_cast<py::ssize_t>(t.size()), py::ssize_t(2)});
            int* out = status.mutable_data();
            for (size_t i = 0; i < st.size(); ++i) out[i] = static_cast<int>(st[i]);
            return status;
          },
          py::arg("t"), py::arg("gyro"), py::arg("accel"),
          "process_imu for k samples in one call: t (k,), gyro and accel (k, 3); returns the "
          "statuses (k, 2) as ints (gyro, accel).")
      // Copies: a settings object is validated on assignment, a stats object is a snapshot.
      .def_property(
          "settings", [](const Eskf& f) { return f.settings(); }, &Eskf::set_settings)
      .def_property_readonly("stats", [](const Eskf& f) { return f.stats(); })
      .def("reset_stats", &Eskf::reset_stats)
      .def_property_readonly("initialized", &Eskf::initialized)
      .def_property_readonly("time", &Eskf::time)
      .def_property_readonly("capacity", &Eskf::capacity)
      .def_property_readonly("num_markers", &Eskf::num_markers)
      .def_property_readonly("dim", &Eskf::dim)
      .def("controller_state", &Eskf::controller_state)
      .def("acceleration", [](const Eskf& f) -> Vector3d { return f.body().a; })
      .def("covariance_body", &Eskf::covariance_body)
      .def("covariance", [](const Eskf& f) -> Eigen::MatrixXd { return f.covariance(); })
      .def("process_noise", &Eskf::process_noise, py::arg("dt"))
      .def("marker_ids", &marker_ids)
      .def("marker_positions", &marker_positions)
      .def("marker_quaternions", &marker_quaternions)
      .def("marker_covariances",
           [](const Eskf& f) {
             const py::ssize_t n = f.num_markers();
             py::array_t<double> out({n, py::ssize_t(6), py::ssize_t(6)});
             auto r = out.mutable_unchecked<3>();
             for (py::ssize_t i = 0; i < n; ++i) {
               const Matrix6d C = f.marker_covariance(static_cast<int>(i));
               for (int a = 0; a < 6; ++a)
                 for (int b = 0; b < 6; ++b) r(i, a, b) = C(a, b);
             }
             return out;
           })
      .def("marker_traces", &marker_traces)
      .def("marker_last_seen",
           [](const Eskf& f) {
             Eigen::VectorXd ts(f.num_markers());
             for (int i = 0; i < f.num_markers(); ++i) ts[i] = f.marker_last_seen(i);
             return ts;
           })
      .def("slot_of", &Eskf::slot_of, py::arg("id"))
      .def(
          "snapshot",
          [](const Eskf& f) {
            const Eigen::Matrix<double, 15, 1> sd =
                f.covariance_body().diagonal().cwiseMax(0.0).cwiseSqrt();
            return py::make_tuple(f.controller_state(), marker_ids(f), marker_positions(f),
                                  marker_quaternions(f), marker_traces(f), sd);
          },
          "(controller_state, marker_ids, marker_positions, marker_quaternions, marker_traces, "
          "standard deviations of the 15 body errors): what a control cycle reads, in one call.");

  // Models, for tests and reuse.
  m.def(
      "eskf_propagate",
      [](const Vector3d& p, const Vector4d& q, const Vector3d& v, const Vector3d& w,
         const Vector3d& a, double dt) {
        const EskfBodyState x = body_from(p, q, v, w, a);
        EskfBodyState xn;
        Matrix15d F;
        Eskf::propagate(x, dt, xn, &F);
        Eigen::Matrix<double, 16, 1> out;
        out << xn.p, so3::wxyz(xn.q), xn.v, xn.w, xn.a;
        return py::make_tuple(out, F);
      },
      py::arg("p"), py::arg("q_wxyz"), py::arg("v"), py::arg("w"), py::arg("a"), py::arg("dt"),
      "One nominal prediction step: returns ([p, q, v, w, a] (16,), F (15, 15)).");
  m.def(
      "eskf_accel_model",
      [](const Vector4d& q, const Vector3d& a, double gravity) {
        EskfBodyState x;
        x.q = quat_checked(q, "q");
        x.a = a;
        Eigen::Matrix<double, 3, 15> H;
        const Vector3d f = Eskf::accel_model(x, gravity, &H);
        return py::make_tuple(f, H);
      },
      py::arg("q_wxyz"), py::arg("a"), py::arg("gravity") = 9.81,
      "Specific force R^T (a - g) and its Jacobian (3, 15) w.r.t. the body error state.");
  m.def(
      "eskf_marker_model",
      [](const Vector3d& p, const Vector4d& q, const Vector3d& p_i, const Vector4d& q_i) {
        Vector3d h_p;
        Eigen::Quaterniond h_q;
        Eigen::Matrix<double, 6, 12> H;
        Eskf::marker_model(p, quat_checked(q, "q"), p_i, quat_checked(q_i, "q_i"), h_p, h_q, &H);
        return py::make_tuple(h_p, Vector4d(so3::wxyz(h_q)), H);
      },
      py::arg("p"), py::arg("q_wxyz"), py::arg("p_i"), py::arg("q_i_wxyz"),
      "Marker pose in the body frame (h_p, h_q [w x y z]) and the Jacobian (6, 12) of "
      "[h_p; Log(h_ref^-1 h)] w.r.t. [dp, dtheta, dp_i, dtheta_i].");
}

}  // namespace pcnmpc::bindings
