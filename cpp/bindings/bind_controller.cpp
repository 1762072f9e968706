// Bindings of the perception terms and of the RTI N-MPC. Long calls release the GIL.
#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "pcnmpc/perception.hpp"
#include "pcnmpc/rti.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {

using Matrix3X = Eigen::Matrix3Xd;

// Copies a numpy array into preallocated storage of the same shape (no reallocation).
template <typename Dst>
void assign_same_shape(Dst& dst, const MatrixXd& src, const char* what) {
  if (src.rows() != dst.rows() || src.cols() != dst.cols())
    throw py::value_error(std::string(what) + ": expected shape (" + std::to_string(dst.rows()) +
                          ", " + std::to_string(dst.cols()) + "), got (" +
                          std::to_string(src.rows()) + ", " + std::to_string(src.cols()) + ")");
  dst = src;
}

void bind_perception(py::module_& m) {
  py::class_<VisibilitySettings>(m, "VisibilitySettings")
      .def(py::init<>())
      .def_readwrite("nu", &VisibilitySettings::nu)
      .def_readwrite("margin", &VisibilitySettings::margin)
      .def_readwrite("marker_radius", &VisibilitySettings::marker_radius)
      .def_readwrite("margin_sharpness", &VisibilitySettings::margin_sharpness)
      .def_readwrite("nu_z", &VisibilitySettings::nu_z)
      .def_readwrite("z_min", &VisibilitySettings::z_min)
      .def_readwrite("abs_eps", &VisibilitySettings::abs_eps)
      .def_readwrite("depth_floor", &VisibilitySettings::depth_floor)
      .def_readwrite("nu_facing", &VisibilitySettings::nu_facing)
      .def_readwrite("cos_facing", &VisibilitySettings::cos_facing);

  py::class_<CameraGeometry>(m, "CameraGeometry")
      .def(py::init<>())
      .def(py::init<const CameraParams&>())
      .def_readwrite("H", &CameraGeometry::H)
      .def_readwrite("V", &CameraGeometry::V)
      .def_readwrite("R_BC", &CameraGeometry::R_BC)
      .def_readwrite("p_BC", &CameraGeometry::p_BC);

  py::class_<MarkerSet>(m, "MarkerSet")
      .def(py::init<int>(), py::arg("capacity") = 16)
      .def_property_readonly("capacity", &MarkerSet::capacity)
      .def_property_readonly("size", &MarkerSet::size)
      .def(
          "set",
          [](MarkerSet& s, const Matrix3X& positions, const VectorXd& lambdas,
             const Matrix3X& normals) {
            try {
              s.set(positions, lambdas, normals);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
          },
          py::arg("positions"), py::arg("lambdas") = VectorXd(), py::arg("normals") = Matrix3X())
      .def("clear", &MarkerSet::clear)
      .def("set_lambdas_from_traces", &MarkerSet::set_lambdas_from_traces, py::arg("traces"),
           py::arg("mu"))
      .def_property_readonly(
          "positions",
          [](const MarkerSet& s) { return Matrix3X(s.positions().leftCols(s.size())); })
      .def_property_readonly(
          "lambdas", [](const MarkerSet& s) { return VectorXd(s.lambdas().head(s.size())); });

  m.def("sigmoid", &sigmoid, py::arg("x"));
  m.def(
      "visibility",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c) {
        RowVector3d J;
        const double xi = visibility(cam, s, c, &J);
        return py::make_tuple(xi, Vector3d(J.transpose()));
      },
      py::arg("camera"), py::arg("settings"), py::arg("c"),
      "Visibility of a marker at camera-frame position c: (xi, d xi / d c).");
  m.def(
      "visibility_facing",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
         const Vector3d& n_c) {
        RowVector3d Jc, Jn;
        const double xi = visibility(cam, s, c, n_c, &Jc, &Jn);
        return py::make_tuple(xi, Vector3d(Jc.transpose()), Vector3d(Jn.transpose()));
      },
      py::arg("camera"), py::arg("settings"), py::arg("c"), py::arg("n_c"),
      "Visibility with the facing factor: (xi, d xi / d c, d xi / d n_c).");
  m.def(
      "visibility_margin",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c) {
        RowVector3d J;
        const double g = visibility_margin(cam, s, c, &J);
        return py::make_tuple(g, Vector3d(J.transpose()));
      },
      py::arg("camera"), py::arg("settings"), py::arg("c"),
      "Visibility margin (tan units, > 0 inside the FoV) at c: (g, d g / d c).");
  m.def(
      "visibility_margin_facing",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
         const Vector3d& n_c) {
        RowVector3d Jc, Jn;
        const double g = visibility_margin(cam, s, c, n_c, &Jc, &Jn);
        return py::make_tuple(g, Vector3d(Jc.transpose()), Vector3d(Jn.transpose()));
      },
      py::arg("camera"), py::arg("settings"), py::arg("c"), py::arg("n_c"),
      "Margin with the facing term: (g, d g / d c, d g / d n_c).");
  m.def(
      "marker_margin",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const MarkerSet& mk, int i,
         const Matrix3d& R, const Vector3d& p) {
        if (i < 0 || i >= mk.size()) throw py::index_error("marker index out of range");
        RowVector6d J;
        const double g = marker_margin(cam, s, mk, i, R, p, &J);
        return py::make_tuple(g, Eigen::VectorXd(J.transpose()));
      },
      py::arg("camera"), py::arg("settings"), py::arg("markers"), py::arg("i"), py::arg("R_WB"),
      py::arg("p_WB"), "Margin of marker i and its Jacobian w.r.t. [dp, dtheta].");
  m.def(
      "camera_point",
      [](const CameraGeometry& cam, const Matrix3d& R, const Vector3d& p, const Vector3d& pm) {
        Matrix36d J;
        const Vector3d c = camera_point(cam, R, p, pm, &J);
        return py::make_tuple(c, MatrixXd(J));
      },
      py::arg("camera"), py::arg("R_WB"), py::arg("p_WB"), py::arg("p_marker"),
      "Camera-frame marker position and its Jacobian w.r.t. [dp, dtheta] (3x6).");
  m.def(
      "bearing_residual",
      [](const Vector3d& c, double weight) {
        Matrix3d J;
        const Vector3d r = bearing_residual(c, weight, &J);
        return py::make_tuple(r, J);
      },
      py::arg("c"), py::arg("weight"), "sqrt(weight/2) (c/|c| - e_z) and its Jacobian w.r.t. c.");
  m.def(
      "visible_count",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const MarkerSet& mk,
         const Matrix3d& R, const Vector3d& p) {
        RowVector6d J;
        const double n = visible_count(cam, s, mk, R, p, &J);
        return py::make_tuple(n, Eigen::VectorXd(J.transpose()));
      },
      py::arg("camera"), py::arg("settings"), py::arg("markers"), py::arg("R_WB"), py::arg("p_WB"),
      "Smooth visible count and its Jacobian w.r.t. [dp, dtheta].");
  m.def(
      "bearing_residuals",
      [](const CameraGeometry& cam, const MarkerSet& mk, double w, const Matrix3d& R,
         const Vector3d& p) {
        VectorXd r(3 * mk.size());
        MatrixXd J(3 * mk.size(), 6);
        bearing_residuals(cam, mk, w, R, p, r, J);
        return py::make_tuple(r, J);
      },
      py::arg("camera"), py::arg("markers"), py::arg("w"), py::arg("R_WB"), py::arg("p_WB"),
      "Stacked bearing residuals (3m) and their Jacobian (3m x 6) w.r.t. [dp, dtheta].");
  m.def(
      "_bearing_cost",
      [](const CameraGeometry& cam, const MarkerSet& mk, double w, const Matrix3d& R,
         const Vector3d& p, bool plain) {
        Matrix6d H = Matrix6d::Zero();
        Vector6d g = Vector6d::Zero();
        const double cost = plain ? accumulate_bearing_cost_plain(cam, mk, w, R, p, H, g)
                                  : accumulate_bearing_cost(cam, mk, w, R, p, H, g);
        return py::make_tuple(cost, MatrixXd(H), VectorXd(g));
      },
      py::arg("camera"), py::arg("markers"), py::arg("w"), py::arg("R_WB"), py::arg("p_WB"),
      py::arg("plain") = false,
      "Testing hook: the bearing cost's Gauss-Newton terms (cost, J'J, J'r), summed in the body\n"
      "frame by the kernels in use (_perception_kernels) or per marker (plain).");
  m.def(
      "_margins_and_count",
      [](const CameraGeometry& cam, const VisibilitySettings& s, bool count_plain,
         const MarkerSet& mk, const Matrix3d& R, const Vector3d& p, bool plain, int need) {
        VectorXd g(mk.size());
        const double n =
            plain ? marker_margins_and_count_plain(cam, s, count_plain, mk, R, p, g.data())
                  : marker_margins_and_count(cam, s, count_plain, mk, R, p, g.data(), need);
        return py::make_tuple(n, g);
      },
      py::arg("camera"), py::arg("settings"), py::arg("count_plain"), py::arg("markers"),
      py::arg("R_WB"), py::arg("p_WB"), py::arg("plain") = false, py::arg("need") = -1,
      "Testing hook: the margins of all markers and their smooth count in one pass (the kernels\n"
      "in use, or one marker after the other: plain); need >= 0: only the need largest exact.");
  m.def(
      "_margin_jacobians",
      [](const CameraGeometry& cam, const VisibilitySettings& s, const MarkerSet& mk,
         const Matrix3d& R, const Vector3d& p) {
        VectorXd g(mk.size());
        std::vector<MarginPoint> pts(mk.size());
        marker_margins_and_count(cam, s, true, mk, R, p, g.data(), -1, pts.data());
        MatrixXd J(mk.size(), 6);
        for (int i = 0; i < mk.size(); ++i) {
          RowVector6d Ji;
          margin_jacobian(cam, s, mk, i, R, p, pts[i], Ji);
          J.row(i) = Ji;
        }
        return py::make_tuple(g, J);
      },
      py::arg("camera"), py::arg("settings"), py::arg("markers"), py::arg("R_WB"), py::arg("p_WB"),
      "Testing hook: all margins from the one pass and their Jacobians w.r.t. [dp, dtheta] from\n"
      "its points (margin_jacobian), as the count rows use them.");
  m.def("_perception_kernels", &perception_kernels, py::arg("force_generic") = false,
        "Testing hook: the perception kernels in use ('avx2-fma' or 'generic'); True forces "
        "generic.");
}

void bind_rti(py::module_& m) {
  py::enum_<RtiStatus>(m, "RtiStatus")
      .value("Success", RtiStatus::Success)
      .value("QpFailure", RtiStatus::QpFailure)
      .value("NonFinite", RtiStatus::NonFinite)
      .value("InvalidInput", RtiStatus::InvalidInput);

  py::enum_<CountModel>(m, "CountModel")
      .value("Margin", CountModel::Margin)
      .value("Sigmoid", CountModel::Sigmoid);

  py::class_<RtiWeights>(m, "RtiWeights")
      .def(py::init<>())
      .def_readwrite("position", &RtiWeights::position)
      .def_readwrite("velocity", &RtiWeights::velocity)
      .def_readwrite("orientation", &RtiWeights::orientation)
      .def_readwrite("angular_velocity", &RtiWeights::angular_velocity)
      .def_readwrite("thrust", &RtiWeights::thrust)
      .def_readwrite("input", &RtiWeights::input)
      .def_readwrite("vision", &RtiWeights::vision);

  py::class_<RtiSettings>(m, "RtiSettings")
      .def(py::init<>())
      .def_readwrite("N", &RtiSettings::N)
      .def_readwrite("T", &RtiSettings::T)
      .def_readwrite("max_markers", &RtiSettings::max_markers)
      .def_readwrite("dt_command", &RtiSettings::dt_command)
      .def_readwrite("perception", &RtiSettings::perception)
      .def_readwrite("n_min", &RtiSettings::n_min)
      .def_readwrite("n_max", &RtiSettings::n_max)
      .def_readwrite("mu", &RtiSettings::mu)
      .def_readwrite("visibility", &RtiSettings::visibility)
      .def_readwrite("slack_l1", &RtiSettings::slack_l1)
      .def_readwrite("slack_l2", &RtiSettings::slack_l2)
      .def_readwrite("replan_defect", &RtiSettings::replan_defect)
      .def_readwrite("prepare_threads", &RtiSettings::prepare_threads)
      .def_readwrite("warm_start_duals", &RtiSettings::warm_start_duals)
      .def_readwrite("warm_start_duals_off", &RtiSettings::warm_start_duals_off)
      .def_readwrite("count_model", &RtiSettings::count_model)
      .def_readwrite("count_rows", &RtiSettings::count_rows)
      .def_readwrite("reach", &RtiSettings::reach)
      .def_readwrite("swing", &RtiSettings::swing)
      .def_readwrite("tilt_max", &RtiSettings::tilt_max)
      .def_readwrite("tilt_weight", &RtiSettings::tilt_weight)
      .def_readwrite("view_rate_weight", &RtiSettings::view_rate_weight)
      .def_readwrite("terminal_accel_weight", &RtiSettings::terminal_accel_weight)
      .def_readwrite("step_penalty_position", &RtiSettings::step_penalty_position)
      .def_readwrite("step_penalty_attitude", &RtiSettings::step_penalty_attitude)
      .def_readwrite("weights", &RtiSettings::weights)
      .def_readwrite("qp", &RtiSettings::qp);

  py::class_<RtiStats>(m, "RtiStats")
      .def_readonly("status", &RtiStats::status)
      .def_readonly("qp_status", &RtiStats::qp_status)
      .def_property_readonly("status_name",
                             [](const RtiStats& s) { return std::string(to_string(s.status)); })
      .def_property_readonly("qp_status_name",
                             [](const RtiStats& s) { return std::string(to_string(s.qp_status)); })
      .def_readonly("qp_iterations", &RtiStats::qp_iterations)
      .def_readonly("prepare_us", &RtiStats::prepare_us)
      .def_readonly("prepare_helper_nodes", &RtiStats::prepare_helper_nodes)
      .def_readonly("feedback_us", &RtiStats::feedback_us)
      .def_readonly("res_stat", &RtiStats::res_stat)
      .def_readonly("res_eq", &RtiStats::res_eq)
      .def_readonly("res_ineq", &RtiStats::res_ineq)
      .def_readonly("res_comp", &RtiStats::res_comp)
      .def_readonly("defect_max", &RtiStats::defect_max)
      .def_readonly("slack_max", &RtiStats::slack_max)
      .def_readonly("margin_slack_max", &RtiStats::margin_slack_max)
      .def_readonly("visible_now", &RtiStats::visible_now)
      .def_readonly("visible_predicted_min", &RtiStats::visible_predicted_min)
      .def_readonly("fallback", &RtiStats::fallback)
      .def_readonly("consecutive_failures", &RtiStats::consecutive_failures)
      .def_readonly("replans", &RtiStats::replans)
      .def_property_readonly("message", [](const RtiStats& s) { return std::string(s.message); });

  py::class_<RtiController>(m, "RtiController")
      .def(py::init<const Platform&, const RtiSettings&>(), py::arg("model"),
           py::arg("settings") = RtiSettings())
      .def_property_readonly("N", &RtiController::N)
      .def_property_readonly("dt", &RtiController::dt)
      .def_property_readonly("nx", &RtiController::nx)
      .def_property_readonly("ndx", &RtiController::ndx)
      .def_property_readonly("nu", &RtiController::nu)
      .def_property(
          "settings", [](const RtiController& c) { return c.settings(); },
          [](RtiController& c, const RtiSettings& s) { c.settings() = s; },
          "A copy of the settings; assign a modified copy back (validated at the next prepare).")
      .def_property_readonly("camera", &RtiController::camera)
      .def_property_readonly("settings_revision", &RtiController::settings_revision,
                             "Changes whenever the settings are written (not when read).")
      .def("set_weights", [](RtiController& c, const RtiWeights& w) { c.settings().weights = w; })
      .def("set_visibility",
           [](RtiController& c, const VisibilitySettings& v) { c.settings().visibility = v; })
      .def(
          "set_markers",
          [](RtiController& c, const Matrix3X& positions, const VectorXd& lambdas,
             const Matrix3X& normals) {
            try {
              c.markers().set(positions, lambdas, normals);
            } catch (const std::invalid_argument& e) {
              throw py::value_error(e.what());
            }
          },
          py::arg("positions"), py::arg("lambdas") = VectorXd(), py::arg("normals") = Matrix3X())
      .def("clear_markers", [](RtiController& c) { c.markers().clear(); })
      .def_property_readonly("num_markers",
                             [](const RtiController& c) { return c.markers().size(); })
      .def_property_readonly("marker_lambdas",
                             [](const RtiController& c) {
                               return VectorXd(c.markers().lambdas().head(c.markers().size()));
                             })
      .def(
          "set_reference",
          [](RtiController& c, const MatrixXd& position, const MatrixXd& velocity,
             const MatrixXd& orientation, const MatrixXd& angular_velocity, const MatrixXd& thrust,
             const MatrixXd& input) {
            RtiReference& r = c.reference();
            assign_same_shape(r.position, position, "position");
            assign_same_shape(r.velocity, velocity, "velocity");
            assign_same_shape(r.orientation, orientation, "orientation");
            assign_same_shape(r.angular_velocity, angular_velocity, "angular_velocity");
            assign_same_shape(r.thrust, thrust, "thrust");
            assign_same_shape(r.input, input, "input");
          },
          py::arg("position"), py::arg("velocity"), py::arg("orientation"),
          py::arg("angular_velocity"), py::arg("thrust"), py::arg("input"),
          "Per-node references, column k for node k (3/4/np x (N+1); input np x N).")
      .def_property_readonly(
          "reference",
          [](const RtiController& c) {
            const RtiReference& r = c.reference();
            py::dict d;
            d["position"] = MatrixXd(r.position);
            d["velocity"] = MatrixXd(r.velocity);
            d["orientation"] = MatrixXd(r.orientation);
            d["angular_velocity"] = MatrixXd(r.angular_velocity);
            d["thrust"] = r.thrust;
            d["input"] = r.input;
            return d;
          },
          "Copies of the per-node references (columns = nodes).")
      .def_property_readonly(
          "marker_positions",
          [](const RtiController& c) {
            return Matrix3X(c.markers().positions().leftCols(c.markers().size()));
          })
      .def_property_readonly("marker_normals",
                             [](const RtiController& c) {
                               return Matrix3X(c.markers().normals().leftCols(c.markers().size()));
                             })
      .def("reset", &RtiController::reset)
      .def("initialize", &RtiController::initialize, py::arg("x0"))
      .def("prepare", &RtiController::prepare, py::arg("dt_shift"),
           py::call_guard<py::gil_scoped_release>())
      .def(
          "feedback",
          [](RtiController& c, const VectorXd& x0) {
            if (x0.size() != c.nx())
              throw py::value_error("feedback: x0 must have 13 + np entries");
            VectorXd cmd;
            {
              py::gil_scoped_release release;
              cmd = c.feedback(x0);
            }
            return cmd;
          },
          py::arg("x0"), "Embed x0, solve the QP; returns the thrust command.")
      .def_property_readonly("stats", &RtiController::stats)
      .def_property_readonly("states", [](const RtiController& c) { return c.solution().x; })
      .def_property_readonly("inputs", [](const RtiController& c) { return c.solution().u; })
      .def_property_readonly("u0", [](const RtiController& c) { return c.solution().u0; })
      .def_property_readonly("thrust_command",
                             [](const RtiController& c) { return c.solution().thrust_command; })
      .def_property_readonly("visible", [](const RtiController& c) { return c.solution().visible; })
      .def(
          "retract",
          [](const RtiController& c, const VectorXd& x, const VectorXd& dx) {
            VectorXd out(c.nx());
            c.retract(x, dx, out);
            return out;
          },
          py::arg("x"), py::arg("dx"))
      .def(
          "difference",
          [](const RtiController& c, const VectorXd& y, const VectorXd& x) {
            VectorXd out(c.ndx());
            c.difference(y, x, out);
            return out;
          },
          py::arg("y"), py::arg("x"))
      .def(
          "linearize_dynamics",
          [](RtiController& c, const VectorXd& x, const VectorXd& u, const VectorXd& xnb) {
            VectorXd b(c.ndx());
            MatrixXd A(c.ndx(), c.ndx()), B(c.ndx(), c.nu());
            c.linearize_dynamics(x, u, xnb, b, A, B);
            return py::make_tuple(b, A, B);
          },
          py::arg("x"), py::arg("u"), py::arg("x_next_bar"),
          "Tangent-space linearisation (b, A, B) of one shooting interval.")
      .def_property("_reference_prepare", &RtiController::reference_prepare,
                    &RtiController::set_reference_prepare,
                    "Tests: prepare() by the plain (unstructured) evaluation of the same data.")
      .def(
          "qp_stage",
          [](const RtiController& c, int k) {
            const OcpQp& qp = c.qp();
            if (k < 0 || k > c.N()) throw py::index_error("stage out of range");
            py::dict d;
            d["Q"] = qp.Q[k];
            d["q"] = qp.q[k];
            d["R"] = qp.R[k];
            d["r"] = qp.r[k];
            d["C"] = qp.C[k];
            d["lg"] = qp.lg[k];
            d["ug"] = qp.ug[k];
            d["lbx"] = qp.lbx[k];
            d["ubx"] = qp.ubx[k];
            d["idxbx"] = qp.idxbx[k];
            d["lbu"] = qp.lbu[k];
            d["ubu"] = qp.ubu[k];
            d["S"] = qp.S[k];
            d["D"] = qp.D[k];
            d["Zl"] = qp.Zl[k];
            d["Zu"] = qp.Zu[k];
            d["zl"] = qp.zl[k];
            d["zu"] = qp.zu[k];
            if (k < c.N()) {
              d["A"] = qp.A[k];
              d["B"] = qp.B[k];
              d["b"] = qp.b[k];
            }
            return d;
          },
          py::arg("k"), "Data of stage k of the last QP (tests and debugging).")
      .def(
          "qp_copy", [](const RtiController& c) { return OcpQp(c.qp()); },
          "A copy of the last QP (x0 embedded after feedback): recorded for benchmarks.")
      .def(
          "qp_solution_stage",
          [](const RtiController& c, int k) {
            const OcpQpSolution& s = c.qp_solution();
            if (k < 0 || k > c.N()) throw py::index_error("stage out of range");
            py::dict d;
            d["x"] = s.x[k];
            d["u"] = s.u[k];
            d["sl"] = s.sl[k];
            d["su"] = s.su[k];
            return d;
          },
          py::arg("k"), "Solution of stage k of the last QP, slacks included (tests).");
}

}  // namespace

void bind_controller(py::module_& m) {
  bind_perception(m);
  bind_rti(m);
}

}  // namespace pcnmpc::bindings
