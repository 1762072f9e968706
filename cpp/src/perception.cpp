#include "pcnmpc/perception.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "pcnmpc/so3.hpp"
#include "perception_kernels.hpp"

namespace pcnmpc {

namespace {
// |c| is floored at this length (m) in the bearing: a marker at the optical centre has no bearing.
constexpr double kBearingFloor = 1e-3;
constexpr double kInfinity = std::numeric_limits<double>::infinity();
}  // namespace

CameraGeometry::CameraGeometry(const CameraParams& cam)
    : H(cam.tan_half_h()), V(cam.tan_half_v()), R_BC(cam.R_BC), p_BC(cam.p_BC) {}

namespace {
// sigmoid, inline for the marker loops (most of their sigmoids are saturated: no call).
inline double sigmoid_inline(double x) {
  // Above 37, exp(-x) < 2^-53: 1 + exp(-x) rounds to 1, the exact result needs no exp.
  if (x > 37.0) return 1.0;
  if (x >= 0.0) return 1.0 / (1.0 + std::exp(-x));
  const double e = std::exp(x);
  if (x < -37.0) return e;  // 1 + e rounds to 1: e / (1 + e) = e
  return e / (1.0 + e);
}
}  // namespace

double sigmoid(double x) { return sigmoid_inline(x); }

namespace {

// Image coordinates of a camera-frame point as the visibility and the margin both see them.
struct ImagePoint {
  double czf, dczf;     // floored depth and d czf / d cz
  double a, b;          // cx / czf, cy / czf
  double abs_a, abs_b;  // smooth |a|, |b|
  double shrink;        // FoV shrink: margin + marker radius / depth (the whole tag in the image)
};

ImagePoint image_point(const VisibilitySettings& s, const Vector3d& c) {
  // Smooth floor of the depth: czf ~ cz for cz >> f, ~ f^2 / (4 |cz|) > 0 behind the camera, so the
  // ratios stay finite and large (their sigmoids vanish) instead of flipping sign at cz = 0.
  ImagePoint p;
  const double f = s.depth_floor;
  const double dz = c.z() - f;
  const double root = std::sqrt(dz * dz + f * f);
  p.czf = 0.5 * (c.z() + f + root);
  p.dczf = 0.5 * (1.0 + dz / root);
  p.a = c.x() / p.czf;
  p.b = c.y() / p.czf;
  const double eps2 = s.abs_eps * s.abs_eps;
  p.abs_a = std::sqrt(p.a * p.a + eps2);
  p.abs_b = std::sqrt(p.b * p.b + eps2);
  p.shrink = s.margin + s.marker_radius / p.czf;
  return p;
}

// Chain rule from (a, b, cz, shrink) to c for a function g of them.
RowVector3d chain_to_c(const VisibilitySettings& s, const ImagePoint& p, double g_a, double g_b,
                       double g_z, double g_shrink) {
  RowVector3d J;
  J(0) = g_a / p.czf;
  J(1) = g_b / p.czf;
  J(2) = -(g_a * p.a + g_b * p.b) / p.czf * p.dczf + g_z -
         g_shrink * s.marker_radius / (p.czf * p.czf) * p.dczf;
  return J;
}

// Visibility and its gradient w.r.t. c, without the facing factor.
double visibility_core(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                       RowVector3d* J) {
  const ImagePoint p = image_point(s, c);
  const double a = p.a, b = p.b, abs_a = p.abs_a, abs_b = p.abs_b;
  const double s1 = sigmoid(s.nu * (cam.H - p.shrink - abs_a));
  const double s2 = sigmoid(s.nu * (cam.V - p.shrink - abs_b));
  const double s3 = sigmoid(s.nu_z * (c.z() - s.z_min));
  const double xi = s1 * s2 * s3;
  if (J) {
    // d xi / d |a| = -nu s1 (1 - s1) s2 s3, and so on: products, never a division by a sigmoid.
    const double g_a = -s.nu * s1 * (1.0 - s1) * s2 * s3 * (a / abs_a);  // d xi / d a
    const double g_b = -s.nu * s2 * (1.0 - s2) * s1 * s3 * (b / abs_b);  // d xi / d b
    const double g_z = s.nu_z * s3 * (1.0 - s3) * s1 * s2;
    const double g_s =
        -s.nu * (s1 * (1.0 - s1) * s2 + s2 * (1.0 - s2) * s1) * s3;  // d xi / d shrink
    *J = chain_to_c(s, p, g_a, g_b, g_z, g_s);
  }
  return xi;
}

}  // namespace

double visibility(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                  RowVector3d* J_xi_c) {
  return visibility_core(cam, s, c, J_xi_c);
}

double visibility(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                  const Vector3d& n_c, RowVector3d* J_xi_c, RowVector3d* J_xi_n) {
  RowVector3d J0;
  const double xi0 = visibility_core(cam, s, c, J_xi_c ? &J0 : nullptr);
  const double rho = std::sqrt(c.squaredNorm() + kBearingFloor * kBearingFloor);
  const Vector3d bvec = c / rho;
  const double cos_phi = -n_c.dot(bvec);  // the camera lies along -c from the marker
  const double s4 = sigmoid(s.nu_facing * (cos_phi - s.cos_facing));
  if (J_xi_c || J_xi_n) {
    const double g = xi0 * s.nu_facing * s4 * (1.0 - s4);  // d xi / d cos_phi
    if (J_xi_c) {
      // d b / d c = (I - c c^T / rho^2) / rho
      const RowVector3d dcos_dc = -(n_c.transpose() - n_c.dot(bvec) * bvec.transpose()) / rho;
      *J_xi_c = s4 * J0 + g * dcos_dc;
    }
    if (J_xi_n) *J_xi_n = -g * bvec.transpose();
  }
  return xi0 * s4;
}

Vector3d camera_point(const CameraGeometry& cam, const Matrix3d& R_WB, const Vector3d& p_WB,
                      const Vector3d& p_m, Matrix36d* J_c_pose) {
  const Vector3d y = R_WB.transpose() * (p_m - p_WB);
  if (J_c_pose) {
    // R -> R Exp(dtheta): R^T d -> R^T d + [R^T d]x dtheta.
    J_c_pose->leftCols<3>().noalias() = -cam.R_BC.transpose() * R_WB.transpose();
    J_c_pose->rightCols<3>().noalias() = cam.R_BC.transpose() * so3::skew(y);
  }
  return cam.R_BC.transpose() * (y - cam.p_BC);
}

namespace {

// Smooth minimum -log(sum_j exp(-k t_j)) / k of n terms, with its weights d min / d t_j into w
// when given (marker_margins_and_count needs the value alone: no divisions).
template <int n>
double softmin(const double (&t)[n], double k, double* w = nullptr) {
  double m = t[0];
  for (int j = 1; j < n; ++j) m = std::min(m, t[j]);
  double sum = 0.0;
  for (int j = 0; j < n; ++j) {
    // exp(-k 0) = 1 exactly: the smallest term needs no exp.
    const double e = t[j] == m ? 1.0 : std::exp(-k * (t[j] - m));
    sum += e;
    if (w) w[j] = e;
  }
  if (w)
    for (int j = 0; j < n; ++j) w[j] /= sum;
  return m - std::log(sum) / k;
}

}  // namespace

double visibility_margin(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                         RowVector3d* J_g_c) {
  // The same floored depth and smooth |.| as the visibility, so both agree on the FoV.
  const ImagePoint p = image_point(s, c);
  const double t[3] = {cam.H - p.shrink - p.abs_a, cam.V - p.shrink - p.abs_b, c.z() - s.z_min};
  double w[3];
  const double g = softmin(t, s.margin_sharpness, w);
  if (J_g_c) {
    const double g_a = -w[0] * p.a / p.abs_a, g_b = -w[1] * p.b / p.abs_b;  // d g / d a, d g / d b
    *J_g_c = chain_to_c(s, p, g_a, g_b, w[2], -(w[0] + w[1]));
  }
  return g;
}

double visibility_margin(const CameraGeometry& cam, const VisibilitySettings& s, const Vector3d& c,
                         const Vector3d& n_c, RowVector3d* J_g_c, RowVector3d* J_g_n) {
  RowVector3d J0;
  const double g0 = visibility_margin(cam, s, c, J_g_c ? &J0 : nullptr);
  const double rho = std::sqrt(c.squaredNorm() + kBearingFloor * kBearingFloor);
  const Vector3d bvec = c / rho;
  const double t[2] = {g0, -n_c.dot(bvec) - s.cos_facing};
  double w[2];
  const double g = softmin(t, s.margin_sharpness, w);
  if (J_g_c) *J_g_c = w[0] * J0 - w[1] * (n_c.transpose() - n_c.dot(bvec) * bvec.transpose()) / rho;
  if (J_g_n) *J_g_n = -w[1] * bvec.transpose();
  return g;
}

double marker_margin(const CameraGeometry& cam, const VisibilitySettings& s,
                     const MarkerSet& markers, int i, const Matrix3d& R_WB, const Vector3d& p_WB,
                     RowVector6d* J_g_pose) {
  Matrix36d Jc;
  RowVector3d Jgc, Jgn;
  const Vector3d c =
      camera_point(cam, R_WB, p_WB, markers.positions().col(i), J_g_pose ? &Jc : nullptr);
  if (!markers.has_normal(i)) {
    const double g = visibility_margin(cam, s, c, J_g_pose ? &Jgc : nullptr);
    if (J_g_pose) J_g_pose->noalias() = Jgc * Jc;
    return g;
  }
  const Vector3d nb = R_WB.transpose() * markers.normals().col(i);
  const Vector3d n_c = cam.R_BC.transpose() * nb;
  const double g =
      visibility_margin(cam, s, c, n_c, J_g_pose ? &Jgc : nullptr, J_g_pose ? &Jgn : nullptr);
  if (J_g_pose) {
    J_g_pose->noalias() = Jgc * Jc;
    J_g_pose->rightCols<3>().noalias() += Jgn * (cam.R_BC.transpose() * so3::skew(nb));
  }
  return g;
}

double marker_margins_and_count(const CameraGeometry& cam, const VisibilitySettings& s,
                                bool count_plain, const MarkerSet& markers, const Matrix3d& R_WB,
                                const Vector3d& p_WB, double* margins, int need,
                                MarginPoint* points) {
  // c = R_BC^T (R^T (p_m - p) - p_BC) = W (p_m - p) - R_BC^T p_BC (camera_point).
  const Matrix3d W = cam.R_BC.transpose() * R_WB.transpose();
  const Vector3d cB = cam.R_BC.transpose() * cam.p_BC;
  // The margin's terms (visibility_margin) and the count's sigmoids (visibility_core) share the
  // image point; the count's FoV shrink is 0 (count_plain) or the margin's. The algebra runs 4
  // markers at a time (marker_kernels::margin_terms, the same bits), the exp and log here.
  const marker_kernels::MarginParams P{W.data(),
                                       p_WB.data(),
                                       cB.data(),
                                       s.depth_floor,
                                       s.abs_eps * s.abs_eps,
                                       s.margin,
                                       s.marker_radius,
                                       cam.H,
                                       cam.V,
                                       s.z_min,
                                       s.cos_facing,
                                       kBearingFloor * kBearingFloor,
                                       count_plain};
  const marker_kernels::Kernels& K = marker_kernels::kernels();
  marker_kernels::MarginTerms T;
  const int m = markers.size();
  const double k = s.margin_sharpness;
  // Ranked margins (0 <= need <= kMaxNeed): softmin(t) lies in [min t - log(3) / k, min t] (the
  // facing term's in [min - log(2) / k, min]): a marker whose upper bound is below the need-th
  // largest lower bound is not among the need largest; it keeps its upper bound (no exp, no log).
  constexpr int kMaxNeed = 8;
  const bool ranked = margins && need >= 0 && need <= kMaxNeed;
  double top[kMaxNeed + 1];  // the need largest lower bounds, descending
  int ntop = 0;
  // 10 % and 1e-12 |min t| over the bounds' widths: the roundings of the softmins.
  const double w3 = 1.1 * std::log(3.0) / k, w2 = 1.1 * std::log(2.0) / k;
  // Marker j of the block in T (marker i): its margin, and its point for margin_jacobian (the
  // softmin's value is the same with its weights).
  auto margin = [&](int j, int i, bool facing) {
    MarginPoint* pt = points ? points + i : nullptr;
    const double t[3] = {T.t[0][j], T.t[1][j], T.t[2][j]};
    double g = softmin(t, k, pt ? pt->w : nullptr);
    if (facing) {
      const double t2[2] = {g, T.facing[j]};
      g = softmin(t2, k, pt ? pt->wf : nullptr);
    }
    if (pt) pt->c = Vector3d(T.c[0][j], T.c[1][j], T.c[2][j]);
    return g;
  };
  double n = 0.0;
  for (int i0 = 0; i0 < m; i0 += marker_kernels::kMarginBlock) {
    const int nb = std::min(marker_kernels::kMarginBlock, m - i0);
    K.margin_terms(P, i0, (nb + 3) / 4 * 4, markers.lanes(), markers.lane_stride(), T);
    for (int j = 0; j < nb; ++j) {
      const int i = i0 + j;
      const bool facing = markers.has_normal(i);
      const double x1 = s.nu * T.u[0][j], x2 = s.nu * T.u[1][j], x3 = s.nu_z * T.t[2][j];
      const double x4 = facing ? s.nu_facing * T.facing[j] : 0.0;
      double xi = sigmoid_inline(x1) * sigmoid_inline(x2) * sigmoid_inline(x3);
      if (facing) xi *= sigmoid_inline(x4);
      n += xi;
      if (!margins) continue;
      if (!ranked) {
        margins[i] = margin(j, i, facing);
        continue;
      }
      // softmin's minimum, the same std::min sequence
      const double m3 = std::min(std::min(T.t[0][j], T.t[1][j]), T.t[2][j]);
      double up = m3, lo = m3 - (w3 + 1e-12 * std::abs(m3));
      if (facing) {
        up = std::min(m3, T.facing[j]);
        const double l2 = std::min(lo, T.facing[j]);
        lo = l2 - (w2 + 1e-12 * std::abs(l2));
      }
      if (std::isnan(up) || std::isnan(lo)) {
        margins[i] = margin(j, i, facing);  // exact (and again below: the same value)
        continue;
      }
      margins[i] = up;
      // Insert lo into the need largest (descending).
      int q = ntop < need ? ntop++ : need;
      while (q > 0 && top[q - 1] < lo) {
        if (q < need) top[q] = top[q - 1];
        --q;
      }
      if (q < need) top[q] = lo;
    }
  }
  if (!ranked) return n;
  // Exact where the upper bound reaches the need-th largest lower bound (all when fewer bounds).
  const double cut = need == 0 ? kInfinity : ntop < need ? -kInfinity : top[need - 1];
  int held = (m - 1) / marker_kernels::kMarginBlock * marker_kernels::kMarginBlock;
  for (int i0 = 0; i0 < m; i0 += marker_kernels::kMarginBlock) {
    const int nb = std::min(marker_kernels::kMarginBlock, m - i0);
    bool any = false;
    for (int j = 0; j < nb && !any; ++j) any = !(margins[i0 + j] < cut);
    if (!any) continue;
    if (i0 != held) {  // else T still holds this block (the last of the first pass)
      K.margin_terms(P, i0, (nb + 3) / 4 * 4, markers.lanes(), markers.lane_stride(), T);
      held = i0;
    }
    for (int j = 0; j < nb; ++j)
      if (!(margins[i0 + j] < cut)) margins[i0 + j] = margin(j, i0 + j, markers.has_normal(i0 + j));
  }
  return n;
}

void margin_jacobian(const CameraGeometry& cam, const VisibilitySettings& s,
                     const MarkerSet& markers, int i, const Matrix3d& R_WB, const Vector3d& p_WB,
                     const MarginPoint& pt, RowVector6d& J_g_pose) {
  // visibility_margin's chain rule with the pass's weights.
  const Vector3d& c = pt.c;
  const ImagePoint ip = image_point(s, c);
  const double g_a = -pt.w[0] * ip.a / ip.abs_a, g_b = -pt.w[1] * ip.b / ip.abs_b;
  RowVector3d Jgc = chain_to_c(s, ip, g_a, g_b, pt.w[2], -(pt.w[0] + pt.w[1]));
  // J_c_pose = [-R_BC^T R^T, R_BC^T [y]x] (camera_point): with u = R_BC Jgc^T,
  // Jgc J_c_pose = [-(R u)^T, (u x y)^T].
  const Vector3d y = R_WB.transpose() * (markers.positions().col(i) - p_WB);
  Vector3d u;
  if (markers.has_normal(i)) {
    // The facing term (visibility_margin with n_c): d g / d c and d g / d n_c, with
    // n_c = R_BC^T nb, d nb / d dtheta = [nb]x.
    const Vector3d nb = R_WB.transpose() * markers.normals().col(i);
    const Vector3d n_c = cam.R_BC.transpose() * nb;
    const double rho = std::sqrt(c.squaredNorm() + kBearingFloor * kBearingFloor);
    const Vector3d bvec = c / rho;
    Jgc = pt.wf[0] * Jgc - pt.wf[1] * (n_c.transpose() - n_c.dot(bvec) * bvec.transpose()) / rho;
    u.noalias() = cam.R_BC * Jgc.transpose();
    const Vector3d un = cam.R_BC * (-pt.wf[1] * bvec);  // R_BC (d g / d n_c)^T
    J_g_pose.head<3>() = -(R_WB * u).transpose();
    J_g_pose.tail<3>() = (u.cross(y) + un.cross(nb)).transpose();
    return;
  }
  u.noalias() = cam.R_BC * Jgc.transpose();
  J_g_pose.head<3>() = -(R_WB * u).transpose();
  J_g_pose.tail<3>() = u.cross(y).transpose();
}

double marker_margins_and_count_plain(const CameraGeometry& cam, const VisibilitySettings& s,
                                      bool count_plain, const MarkerSet& markers,
                                      const Matrix3d& R_WB, const Vector3d& p_WB, double* margins) {
  const Matrix3d W = cam.R_BC.transpose() * R_WB.transpose();
  const Vector3d cB = cam.R_BC.transpose() * cam.p_BC;
  double n = 0.0;
  for (int i = 0; i < markers.size(); ++i) {
    const Vector3d c = W * (markers.positions().col(i) - p_WB) - cB;
    const ImagePoint ip = image_point(s, c);
    const double shrink_n = count_plain ? 0.0 : ip.shrink;
    double xi = sigmoid(s.nu * (cam.H - shrink_n - ip.abs_a)) *
                sigmoid(s.nu * (cam.V - shrink_n - ip.abs_b)) * sigmoid(s.nu_z * (c.z() - s.z_min));
    const double t[3] = {cam.H - ip.shrink - ip.abs_a, cam.V - ip.shrink - ip.abs_b,
                         c.z() - s.z_min};
    double g = softmin(t, s.margin_sharpness);
    if (markers.has_normal(i)) {
      const Vector3d n_c = W * markers.normals().col(i);
      const double rho = std::sqrt(c.squaredNorm() + kBearingFloor * kBearingFloor);
      const double cos_phi = -n_c.dot(c / rho);
      xi *= sigmoid(s.nu_facing * (cos_phi - s.cos_facing));
      const double t2[2] = {g, cos_phi - s.cos_facing};
      g = softmin(t2, s.margin_sharpness);
    }
    if (margins) margins[i] = g;
    n += xi;
  }
  return n;
}

Vector3d bearing_residual(const Vector3d& c, double weight, Matrix3d* J_r_c) {
  const double k = std::sqrt(0.5 * std::max(weight, 0.0));
  const double rho = std::sqrt(c.squaredNorm() + kBearingFloor * kBearingFloor);
  const Vector3d b = c / rho;
  if (J_r_c) *J_r_c = (k / rho) * (Matrix3d::Identity() - b * b.transpose());
  return k * (b - Vector3d::UnitZ());
}

MarkerSet::MarkerSet(int capacity) {
  if (capacity < 0) throw std::invalid_argument("MarkerSet: negative capacity");
  positions_.setZero(3, capacity);
  normals_.setZero(3, capacity);
  lambdas_.setOnes(capacity);
  has_normal_.setZero(capacity);
  lanes_.setZero(8 * ((capacity + 3) / 4 * 4));
}

void MarkerSet::set_lanes() {
  const int n = lane_stride();
  double* l = lanes_.data();
  for (int i = 0; i < n; ++i) {
    const bool in = i < size_;
    for (int r = 0; r < 3; ++r) {
      l[r * n + i] = in ? positions_(r, i) : 0.0;
      l[(4 + r) * n + i] = in ? normals_(r, i) : 0.0;
    }
    l[3 * n + i] = in ? lambdas_[i] : 0.0;
    l[7 * n + i] = in ? has_normal_[i] : 0.0;
  }
}

void MarkerSet::set(const Eigen::Ref<const Eigen::Matrix3Xd>& positions,
                    const Eigen::Ref<const VectorXd>& lambdas,
                    const Eigen::Ref<const Eigen::Matrix3Xd>& normals) {
  const Index m = positions.cols();
  if (m > capacity())
    throw std::invalid_argument("MarkerSet: " + std::to_string(m) +
                                " markers exceed the capacity " + std::to_string(capacity()));
  if (lambdas.size() != 0 && lambdas.size() != m)
    throw std::invalid_argument("MarkerSet: lambdas and positions differ in length");
  if (normals.cols() != 0 && normals.cols() != m)
    throw std::invalid_argument("MarkerSet: normals and positions differ in length");
  for (Index i = 0; i < m; ++i) {
    positions_.col(i) = positions.col(i);
    lambdas_[i] = lambdas.size() ? lambdas[i] : 1.0;
    const double nn = normals.cols() ? normals.col(i).norm() : 0.0;
    has_normal_[i] = nn > 0.0 ? 1 : 0;
    normals_.col(i) = nn > 0.0 ? Vector3d(normals.col(i) / nn) : Vector3d::Zero();
  }
  size_ = static_cast<int>(m);
  set_lanes();
}

void MarkerSet::set_lambdas_from_traces(const Eigen::Ref<const VectorXd>& traces, double mu) {
  if (traces.size() != size_)
    throw std::invalid_argument("MarkerSet: traces and markers differ in length");
  for (int i = 0; i < size_; ++i) lambdas_[i] = std::exp(-mu * std::max(traces[i], 0.0));
  set_lanes();
}

double visible_count(const CameraGeometry& cam, const VisibilitySettings& s,
                     const MarkerSet& markers, const Matrix3d& R_WB, const Vector3d& p_WB,
                     RowVector6d* J_n_pose) {
  double n = 0.0;
  if (J_n_pose) J_n_pose->setZero();
  Matrix36d Jc;
  RowVector3d Jxc, Jxn;
  for (int i = 0; i < markers.size(); ++i) {
    const Vector3d c =
        camera_point(cam, R_WB, p_WB, markers.positions().col(i), J_n_pose ? &Jc : nullptr);
    if (!markers.has_normal(i)) {
      n += visibility(cam, s, c, J_n_pose ? &Jxc : nullptr);
      if (J_n_pose) J_n_pose->noalias() += Jxc * Jc;
      continue;
    }
    const Vector3d nb = R_WB.transpose() * markers.normals().col(i);
    const Vector3d n_c = cam.R_BC.transpose() * nb;
    n += visibility(cam, s, c, n_c, J_n_pose ? &Jxc : nullptr, J_n_pose ? &Jxn : nullptr);
    if (J_n_pose) {
      J_n_pose->noalias() += Jxc * Jc;
      J_n_pose->rightCols<3>().noalias() += Jxn * (cam.R_BC.transpose() * so3::skew(nb));
    }
  }
  return n;
}

void bearing_residuals(const CameraGeometry& cam, const MarkerSet& markers, double w,
                       const Matrix3d& R_WB, const Vector3d& p_WB, Eigen::Ref<VectorXd> r,
                       Eigen::Ref<MatrixXd> J_r_pose) {
  if (r.size() != 3 * markers.size() || J_r_pose.rows() != 3 * markers.size() ||
      J_r_pose.cols() != 6)
    throw std::invalid_argument("bearing_residuals: output sizes do not match the markers");
  Matrix36d Jc;
  Matrix3d Jrc;
  for (int i = 0; i < markers.size(); ++i) {
    const Vector3d c = camera_point(cam, R_WB, p_WB, markers.positions().col(i), &Jc);
    r.segment<3>(3 * i) = bearing_residual(c, w * markers.lambdas()[i], &Jrc);
    J_r_pose.middleRows<3>(3 * i).noalias() = Jrc * Jc;
  }
}

double accumulate_bearing_cost(const CameraGeometry& cam, const MarkerSet& markers, double w,
                               const Matrix3d& R_WB, const Vector3d& p_WB, Matrix6d& H,
                               Vector6d& g) {
  // J'J and J'r summed in the body frame, rotated once. With y = R^T (p_m - p), d = y - p_BC
  // (c = R_BC^T d), b = d / rho and k^2 = weight / 2, J = (k / rho) R_BC^T (I - b b^T) [-R^T, [y]x]
  // (eq. 18 through camera_point and bearing_residual), so with P = (k / rho)^2 (I - b b^T)^2
  //   = s I - t b b^T (s = k^2 / rho^2, t = s (2 - |b|^2)):
  //   J'J = [R P R^T, -R P [y]x; ., [y]x^T P [y]x],  P [y]x = s [y]x - t b e^T (e = b x y),
  //   [y]x^T P [y]x = s (|y|^2 I - y y^T) - t e e^T,
  //   J'r = [-R h; h x y],  h = (k^2 / rho) (I - b b^T)(b - a) (a = R_BC e_z, the optical axis).
  //   The sums over the markers, 4 at a time: marker_kernels::bearing_sums.
  const Vector3d a = cam.R_BC.col(2);
  marker_kernels::BearingSums S;
  marker_kernels::kernels().bearing_sums(R_WB.data(), p_WB.data(), cam.p_BC.data(), a.data(), w,
                                         (markers.size() + 3) / 4 * 4, markers.lanes(),
                                         markers.lane_stride(), S);
  // The symmetric sums from their lower triangles (00, 10, 20, 11, 21, 22).
  auto sym = [](const double* t) {
    Matrix3d M;
    M << t[0], t[1], t[2], t[1], t[3], t[4], t[2], t[4], t[5];
    return M;
  };
  Matrix3d M1 = -sym(S.bb);
  Matrix3d M2 = -Eigen::Map<const Matrix3d>(S.be);
  Matrix3d M3 = -sym(S.yy_ee);
  M1.diagonal().array() += S.s;
  M2 += so3::skew(Eigen::Map<const Vector3d>(S.sy));
  M3.diagonal().array() += S.s_yy;
  const Vector3d h_sum = Eigen::Map<const Vector3d>(S.h);
  const Vector3d hxy = Eigen::Map<const Vector3d>(S.hxy);
  const double cost = S.cost;
  Matrix6d Hn;
  Hn.topLeftCorner<3, 3>().noalias() = R_WB * M1 * R_WB.transpose();
  Hn.bottomLeftCorner<3, 3>().noalias() = -(R_WB * M2).transpose();
  Hn.bottomRightCorner<3, 3>() = M3;
  // Exactly symmetric: the lower triangle mirrored.
  Hn.triangularView<Eigen::StrictlyUpper>() = Hn.transpose();
  H += Hn;
  g.head<3>().noalias() -= R_WB * h_sum;
  g.tail<3>() += hxy;
  return cost;
}

const char* perception_kernels(bool force_generic) {
  marker_kernels::force_generic(force_generic);
  return marker_kernels::kernels().name;
}

double accumulate_bearing_cost_plain(const CameraGeometry& cam, const MarkerSet& markers, double w,
                                     const Matrix3d& R_WB, const Vector3d& p_WB, Matrix6d& H,
                                     Vector6d& g) {
  double cost = 0.0;
  Matrix36d Jc, J;
  Matrix3d Jrc;
  for (int i = 0; i < markers.size(); ++i) {
    const double weight = w * markers.lambdas()[i];
    if (!(weight > 0.0)) continue;
    const Vector3d c = camera_point(cam, R_WB, p_WB, markers.positions().col(i), &Jc);
    const Vector3d r = bearing_residual(c, weight, &Jrc);
    J.noalias() = Jrc * Jc;
    H.noalias() += J.transpose() * J;
    g.noalias() += J.transpose() * r;
    cost += r.squaredNorm();
  }
  return cost;
}

}  // namespace pcnmpc
