// Perception terms of the N-MPC (paper Sec. IV): smooth marker visibility (eq. 15 with an in-front
// factor), the visible count (eq. 14a), and the bearing residual of the perception cost (eq. 18).
//
// Pose tangent used by every pose Jacobian here: [dp (world, 3), dtheta (body, local, 3)], the same
// as the MPC's QP state, with R -> R Exp(dtheta) (design.md).
#pragma once

#include <Eigen/Core>

#include "pcnmpc/platform.hpp"

namespace pcnmpc {

using RowVector3d = Eigen::RowVector3d;
using Matrix36d = Eigen::Matrix<double, 3, 6>;
using RowVector6d = Eigen::Matrix<double, 1, 6>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;

// Shape of the smooth visibility xi(c) = sig(nu (H - |cx/cz|)) sig(nu (V - |cy/cz|))
//                                        sig(nu_z (cz - z_min)) [sig(nu_f (cos_phi - cos_f))].
struct VisibilitySettings {
  double nu = 100.0;  // steepness of the FoV sigmoids, per unit of tan (paper: 100)
  // The FoV edges are moved inwards by this (tan units) in the visibility and in the margin: a
  // marker counts when its centre is this far inside, e.g. to have its whole tag in the image.
  double margin = 0.0;
  // Radius (m) of the markers: the FoV also shrinks by marker_radius / depth, so that a counted
  // marker has its whole tag in the image (a detector rejects cut tags).
  double marker_radius = 0.0;
  double margin_sharpness = 30.0;  // k of the smooth min of the margin's terms, 1/tan
  double nu_z = 50.0;              // steepness of the in-front factor, 1/m
  double z_min = 0.1;              // depth (m) where the in-front factor is 1/2
  double abs_eps = 1e-3;           // smooth |x| = sqrt(x^2 + eps^2)
  double depth_floor = 0.02;  // m: cz is smoothly floored here inside cx/cz, cy/cz (finite behind)
  // Facing factor, only for markers with a normal: cos_phi = cosine between the marker normal and
  // the direction from the marker to the camera. Tags seen too obliquely are not detected.
  double nu_facing = 10.0;
  double cos_facing = 0.2;  // ~78 deg off the normal gives 1/2
};

// Camera geometry needed by the perception terms (from CameraParams).
struct CameraGeometry {
  CameraGeometry() = default;
  explicit CameraGeometry(const CameraParams& cam);
  double H = 1.0, V = 0.75;  // tan of the FoV half-angles (eq. 13)
  Matrix3d R_BC = Matrix3d::Identity();
  Vector3d p_BC = Vector3d::Zero();
};

// Numerically safe logistic function and its derivative s (1 - s).
double sigmoid(double x);

// Visibility of one marker from its camera-frame position c (eq. 15 times the in-front factor).
// Bounded gradients everywhere, including cz = 0 and behind the camera.
double visibility(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                  RowVector3d* J_xi_c = nullptr);

// Same with the facing factor; n_c is the marker normal (unit) in the camera frame.
double visibility(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                  const Vector3d& n_c, RowVector3d* J_xi_c, RowVector3d* J_xi_n);

// Visibility margin of a marker at camera-frame position c: how far inside the FoV it is, in tan
// units (> 0 inside, < 0 outside), the smooth minimum of H - margin - |cx/cz|,
// V - margin - |cy/cz| and cz - z_min (the same floored depth and smooth |.| as the visibility).
// Where the visibility is a sigmoid of width ~4/nu whose gradient vanishes outside that band, the
// margin is a smooth, nearly linear function of the pose (gradient ~1/depth): the MPC's
// linearisation of "marker i is in view", margin_i >= 0, stays valid over large steps.
double visibility_margin(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                         RowVector3d* J_g_c = nullptr);

// Same with the facing condition cos_phi >= cos_facing as a fourth term (n_c: unit normal in the
// camera frame).
double visibility_margin(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                         const Vector3d& n_c, RowVector3d* J_g_c, RowVector3d* J_g_n);

// Camera-frame position of the world point p_m seen from the body pose (R_WB, p_WB):
// c = R_BC^T (R^T (p_m - p) - p_BC), with its Jacobian w.r.t. [dp, dtheta].
Vector3d camera_point(const CameraGeometry& cam, const Matrix3d& R_WB, const Vector3d& p_WB,
                      const Vector3d& p_m, Matrix36d* J_c_pose = nullptr);

// Bearing residual r = sqrt(weight / 2) (c / |c| - e_z), so that |r|^2 = weight (1 - cos beta)
// (eq. 18 with weight = w lambda_i). J_r_c is its Jacobian w.r.t. c.
Vector3d bearing_residual(const Vector3d& c, double weight, Matrix3d* J_r_c = nullptr);

// Marker set with a fixed capacity: world positions, optional unit normals (zero = none), and
// quality weights lambda_i (eq. 17). Nothing is allocated after construction.
class MarkerSet {
 public:
  explicit MarkerSet(int capacity = 16);
  int capacity() const { return static_cast<int>(positions_.cols()); }
  int size() const { return size_; }
  // Throws std::invalid_argument when more markers than the capacity or sizes disagree.
  // normals may have 0 columns (no facing factor); lambdas may be empty (all 1).
  void set(const Eigen::Ref<const Eigen::Matrix3Xd>& positions,
           const Eigen::Ref<const VectorXd>& lambdas,
           const Eigen::Ref<const Eigen::Matrix3Xd>& normals);
  void clear() { size_ = 0; }
  // lambda_i = exp(-mu tr(P_i)), eq. 17.
  void set_lambdas_from_traces(const Eigen::Ref<const VectorXd>& traces, double mu);
  bool has_normal(int i) const { return has_normal_[i] != 0; }
  const Eigen::Matrix3Xd& positions() const { return positions_; }
  const Eigen::Matrix3Xd& normals() const { return normals_; }
  const VectorXd& lambdas() const { return lambdas_; }
  // The same structure-of-arrays for the 4-marker kernels: x, y, z, lambda, the normal's x, y, z
  // and 1 for a normal (else 0), each lane_stride() long (the capacity rounded up to 4), zero past
  // size() (a zero lambda masks a lane).
  const double* lanes() const { return lanes_.data(); }
  int lane_stride() const { return static_cast<int>(lanes_.size() / 8); }

 private:
  void set_lanes();
  Eigen::Matrix3Xd positions_, normals_;
  VectorXd lambdas_, lanes_;
  Eigen::VectorXi has_normal_;
  int size_ = 0;
};

// Smooth visible count n = sum_i xi_i at the body pose, with its Jacobian w.r.t. [dp, dtheta].
double visible_count(const CameraGeometry& cam, const VisibilitySettings& s,
                     const MarkerSet& markers, const Matrix3d& R_WB, const Vector3d& p_WB,
                     RowVector6d* J_n_pose = nullptr);

// Margin of marker i of the set seen from the body pose, with its Jacobian w.r.t. [dp, dtheta].
double marker_margin(const CameraGeometry& cam, const VisibilitySettings& s,
                     const MarkerSet& markers, int i, const Matrix3d& R_WB, const Vector3d& p_WB,
                     RowVector6d* J_g_pose = nullptr);

// The margins of all markers (marker_margin, FoV shrunk by s) and their smooth visible count
// (visible_count) at one body pose, in one pass: the camera transform once per pose, the image
// point and the bearing once per marker for both. The count is that of the FoV itself (s without
// its margin and marker radius, the paper's eq. 15) when count_plain, else of s. margins
// (markers.size() entries) may be null: the count only. need (0..8; -1: all) asks only for the
// need largest margins: the others may hold an upper bound of theirs that is below all of those
// (their ranking, a selection of the need largest, and their values are the same).
// points (markers.size() entries, may be null) receive, for every marker whose margin is exact,
// what margin_jacobian needs.
struct MarginPoint;
double marker_margins_and_count(const CameraGeometry& cam, const VisibilitySettings& s,
                                bool count_plain, const MarkerSet& markers, const Matrix3d& R_WB,
                                const Vector3d& p_WB, double* margins, int need = -1,
                                MarginPoint* points = nullptr);

// What the margins pass keeps of a marker for margin_jacobian: its camera point (the pass's
// c = W (p_m - p) - R_BC^T p_BC) and the weights of the margin's softmin terms (and of the
// facing term's softmin).
struct MarginPoint {
  Vector3d c = Vector3d::Zero();
  double w[3] = {0.0, 0.0, 0.0}, wf[2] = {0.0, 0.0};
};

// marker_margin's Jacobian w.r.t. [dp, dtheta] of marker i from the pass's point (the same up to
// rounding: no camera transform, no exp).
void margin_jacobian(const CameraGeometry& cam, const VisibilitySettings& s,
                     const MarkerSet& markers, int i, const Matrix3d& R_WB, const Vector3d& p_WB,
                     const MarginPoint& point, RowVector6d& J_g_pose);
// The same one marker after the other (the scalar code the kernels replaced): the reference of
// tests, the same bits.
double marker_margins_and_count_plain(const CameraGeometry& cam, const VisibilitySettings& s,
                                      bool count_plain, const MarkerSet& markers,
                                      const Matrix3d& R_WB, const Vector3d& p_WB, double* margins);

// Testing hook: the perception kernels in use ("avx2-fma" or "generic"); force_generic = true
// selects the generic ones everywhere (false: the CPU's best again).
const char* perception_kernels(bool force_generic = false);

// Stacked bearing residuals of all markers (3 m rows, weights w lambda_i) and their Jacobian
// (3 m x 6). r and J must have 3 * markers.size() rows.
void bearing_residuals(const CameraGeometry& cam, const MarkerSet& markers, double w,
                       const Matrix3d& R_WB, const Vector3d& p_WB, Eigen::Ref<VectorXd> r,
                       Eigen::Ref<MatrixXd> J_r_pose);

// Gauss-Newton terms of the perception cost |r|^2 = w sum_i lambda_i (1 - cos beta_i) at a pose:
// adds J^T J to H and J^T r to g (the caller scales by 2 for the Hessian and gradient of |r|^2),
// returns |r|^2.
// The products are summed in the body frame over the markers and rotated once (about 4x fewer
// flops than J'J per marker), 4 markers at a time (perception_kernels.cpp); H's increment is
// exactly symmetric.
double accumulate_bearing_cost(const CameraGeometry& cam, const MarkerSet& markers, double w,
                               const Matrix3d& R_WB, const Vector3d& p_WB, Matrix6d& H,
                               Vector6d& g);
// The same by J_i'J_i and J_i'r_i per marker (J_i from camera_point and bearing_residual): the
// reference of tests and of RtiController's reference_prepare.
double accumulate_bearing_cost_plain(const CameraGeometry& cam, const MarkerSet& markers, double w,
                                     const Matrix3d& R_WB, const Vector3d& p_WB, Matrix6d& H,
                                     Vector6d& g);

}  // namespace pcnmpc
