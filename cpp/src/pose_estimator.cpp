#include "pcnmpc/pose_estimator.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "pcnmpc/ippe.hpp"
#include "pcnmpc/so3.hpp"

namespace pcnmpc {

namespace {

using Vector6d = Eigen::Matrix<double, 6, 1>;

constexpr double kChi2_6_99 = 16.812;  // chi-square 99 % quantile, 6 dof (overlap rule)
constexpr double kUndecided = 0.05;    // posterior weight of the corners' favourite kept (overlap)
constexpr double kQuarticRegime = 2.0;  // floor only while tan(phi) < 2 lobe standard deviations
constexpr double kSameModeRad = 1e-5;  // two modes closer than this are one
constexpr double kInf = std::numeric_limits<double>::infinity();

// Rotation vector of R (cv2.Rodrigues in the reference).
Vector3d rotvec(const Matrix3d& R) { return so3::log(Eigen::Quaterniond(R)); }

Matrix6d sym(const Matrix6d& A) { return 0.5 * (A + A.transpose()); }

// Normalised weights of two (or one) log weights, -inf allowed (pose.py _weights).
void weights(const double* lw, int n, double* w) {
  double m = lw[0];
  for (int i = 1; i < n; ++i) m = std::max(m, lw[i]);
  if (!std::isfinite(m)) {
    for (int i = 0; i < n; ++i) w[i] = 1.0 / n;
    return;
  }
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += (w[i] = std::exp(lw[i] - m));
  for (int i = 0; i < n; ++i) w[i] /= s;
}

// Reject reason of a tag's image corners (border, size), or kNone.
PoseReject corner_gates(const Intrinsics& K, const PoseEstimatorSettings& s, const Vector8d& c) {
  if (!c.allFinite()) return PoseReject::kBorder;
  const double b = s.border_px;
  for (int k = 0; k < 4; ++k) {
    const double u = c(2 * k), v = c(2 * k + 1);
    if (u < b || v < b || u > K.width - b || v > K.height - b) return PoseReject::kBorder;
  }
  double min_sq = kInf;
  for (int k = 0; k < 4; ++k) {
    const int j = (k + 1) % 4;
    const double du = c(2 * j) - c(2 * k), dv = c(2 * j + 1) - c(2 * k + 1);
    min_sq = std::min(min_sq, du * du + dv * dv);
  }
  return std::sqrt(min_sq) < s.min_side_px ? PoseReject::kSmall : PoseReject::kNone;
}

// Mean side (px) of a tag's image quadrilateral.
double side_px(const Vector8d& c) {
  double s = 0.0;
  for (int k = 0; k < 4; ++k) {
    const int j = (k + 1) % 4;
    s += std::hypot(c(2 * j) - c(2 * k), c(2 * j + 1) - c(2 * k + 1));
  }
  return 0.25 * s;
}

// Cosine of the angle between the marker normal and the line of sight to the camera.
double view_cosine(const Vector3d& p_CM, const Matrix3d& R_CM) {
  const double d = p_CM.norm();
  return d > 0.0 ? -R_CM.col(2).dot(p_CM) / d : -1.0;
}

// One IPPE mode after refinement and its covariance (pose.py's mode tuple).
struct Mode {
  double err = 0.0;  // RMS corner error, px
  Vector3d p_CM = Vector3d::Zero();
  Matrix3d R_CM = Matrix3d::Identity();
  MarkerMeasurement m;
  bool has_cov = false;
  Matrix6d cov_C = Matrix6d::Zero();  // floored
  Matrix6d cov_B = Matrix6d::Zero();
};

// log N(r; 0, S + R) of a mode against the prediction, r = [p - p_pred, Log(R_pred^T R)].
double log_predictive(const Mode& mode, const PosePrediction& pred) {
  if (!mode.has_cov) return -kInf;
  Vector6d r;
  r.head<3>() = mode.m.p_BM - pred.p_BM;
  const Eigen::Quaterniond qp = so3::quat(pred.q_BM).normalized();
  const Eigen::Quaterniond qm = so3::quat(mode.m.q_BM).normalized();
  r.tail<3>() = rotvec(qp.toRotationMatrix().transpose() * qm.toRotationMatrix());
  const Eigen::LLT<Matrix6d> llt(sym(pred.S + mode.cov_B));
  if (llt.info() != Eigen::Success) return -kInf;
  const Matrix6d L = llt.matrixL();
  if (!(L.diagonal().array() > 0.0).all()) return -kInf;
  const Vector6d z = llt.matrixL().solve(r);
  return -0.5 * z.squaredNorm() - L.diagonal().array().log().sum();
}

// Two modes within each other's 99 % region (near frontal they straddle the truth).
bool overlap(const Mode& a, const Mode& b) {
  if (!a.has_cov || !b.has_cov) return false;
  Vector6d d;
  d.head<3>() = b.p_CM - a.p_CM;
  d.tail<3>() = rotvec(a.R_CM.transpose() * b.R_CM);
  const Matrix6d C = a.cov_C + b.cov_C;
  return d.dot(C.partialPivLu().solve(d)) <= kChi2_6_99;
}

}  // namespace

const char* to_string(PoseReject reason) {
  switch (reason) {
    case PoseReject::kNone:
      return "none";
    case PoseReject::kBorder:
      return "border";
    case PoseReject::kSmall:
      return "small";
    case PoseReject::kBehind:
      return "behind";
    case PoseReject::kOblique:
      return "oblique";
    case PoseReject::kReprojection:
      return "reprojection";
    case PoseReject::kDegenerate:
      return "degenerate";
  }
  return "unknown";
}

PoseEstimator::PoseEstimator(const CameraParams& params, double size,
                             const PoseEstimatorSettings& settings)
    : camera_(params), size_(size), settings_(settings) {
  if (!(std::isfinite(size) && size > 0.0))
    throw std::invalid_argument("PoseEstimator: marker size must be positive");
  const PoseEstimatorSettings& s = settings_;
  if (!(s.border_px >= 0.0) || !(s.min_side_px >= 0.0))
    throw std::invalid_argument("PoseEstimator: border_px and min_side_px must be >= 0");
  if (!(s.cos_max_view >= 0.0 && s.cos_max_view < 1.0))
    throw std::invalid_argument("PoseEstimator: cos_max_view must be in [0, 1)");
  if (!(s.max_reprojection_px > 0.0))
    throw std::invalid_argument("PoseEstimator: max_reprojection_px must be positive");
  // Gauss-Legendre nodes and weights on [-1, 1]: Newton on P_n from the usual first guesses.
  const int n = kNodes;
  for (int i = 0; i < n; ++i) {
    double x = std::cos(M_PI * (i + 0.75) / (n + 0.5));
    double dp = 1.0;
    for (int it = 0; it < 100; ++it) {
      double p0 = 1.0, p1 = x;  // P_0, P_1; then the three-term recurrence up to P_n
      for (int k = 2; k <= n; ++k) {
        const double p2 = ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k;
        p0 = p1;
        p1 = p2;
      }
      dp = n * (x * p1 - p0) / (x * x - 1.0);
      const double dx = p1 / dp;
      x -= dx;
      if (std::abs(dx) < 1e-16) break;
    }
    gl_x_[static_cast<size_t>(i)] = x;
    gl_w_[static_cast<size_t>(i)] = 2.0 / ((1.0 - x * x) * dp * dp);
  }
}

double PoseEstimator::lobe_variance(double a, double phi) const {
  // Support of the lobe: a (cos x - cos phi)^2 <= kLobeSupport (beyond, the weights are below
  // e^-40 of the peak), i.e. cos x within +-delta of cos phi, intersected with [0, pi / 2].
  const double c = std::cos(phi);
  const double delta = a > 0.0 ? std::sqrt(kLobeSupport / a) : 2.0;
  const double lo = std::acos(std::min(1.0, c + delta));
  const double hi = std::acos(std::max(0.0, c - delta));
  const double h = (hi - lo) / kPanels;
  double num = 0.0, den = 0.0;
  for (int p = 0; p < kPanels; ++p) {
    const double mid = lo + (p + 0.5) * h;
    for (int i = 0; i < kNodes; ++i) {
      const double x = mid + 0.5 * h * gl_x_[static_cast<size_t>(i)];
      const double e = std::cos(x) - c;
      const double w = gl_w_[static_cast<size_t>(i)] * std::exp(-a * e * e);
      num += w * (x - phi) * (x - phi);
      den += w;
    }
  }
  return den > 0.0 ? num / den : 0.0;
}

double PoseEstimator::tilt_variance(double side_over_sigma, double cos_view) const {
  const double a = 0.125 * side_over_sigma * side_over_sigma;
  const double phi = std::acos(std::min(1.0, std::max(-1.0, cos_view)));
  // The estimated incidence is itself uncertain by about the lobe's width, and the variance
  // grows towards frontal: take it one standard deviation nearer frontal.
  const double phi_c = std::max(0.0, phi - std::sqrt(lobe_variance(a, phi)));
  const double var = lobe_variance(a, phi_c);
  // Oblique regime: cos is linear over the lobe there and the first-order covariance is exact.
  return std::tan(phi_c) < kQuarticRegime * std::sqrt(var) ? var : 0.0;
}

void PoseEstimator::floored(Matrix6d& cov_C, double side, double cos_view,
                            double sigma_c) const {
  if (!settings_.tilt_floor) return;
  const double floor = tilt_variance(side / sigma_c, cos_view);
  if (!(floor > 0.0)) return;
  const Eigen::Matrix2d B =
      0.5 * (cov_C.block<2, 2>(3, 3) + cov_C.block<2, 2>(3, 3).transpose());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(B);
  const Eigen::Vector2d gap = (floor - eig.eigenvalues().array()).cwiseMax(0.0).matrix();
  const Eigen::Matrix2d extra =
      eig.eigenvectors() * gap.asDiagonal() * eig.eigenvectors().transpose();
  // Widen the tilt's marginal, keep the rest's distribution given the tilt (the first-order
  // one): G = [C_xT C_TT^-1; I] maps the extra tilt variance onto the correlated position.
  const Eigen::Matrix<double, 6, 2> G =
      (B.partialPivLu().solve(cov_C.block<2, 6>(3, 0))).transpose();
  cov_C.noalias() += G * extra * G.transpose();  // PSD: only raises
}

PoseEstimate PoseEstimator::estimate(const Vector8d& corners, double sigma_c,
                                     const PosePrediction* predicted) const {
  PoseEstimate out;
  const PoseEstimatorSettings& s = settings_;
  out.reject = corner_gates(camera_.intrinsics(), s, corners);
  if (out.reject != PoseReject::kNone) return out;
  const double sigma = sigma_c;

  // Both IPPE solutions, the better one first; each polished by Levenberg-Marquardt.
  const Corners42 c42 = Eigen::Map<const Corners42>(corners.data());
  const IppeResult ip = ippe_square(camera_.intrinsics(), size_, c42);
  Mode modes[2];
  int n = 0;
  if (ip.status == CameraStatus::kOk) {
    const IppeSolution* sol[2] = {&ip.first, &ip.second};
    for (const IppeSolution* so : sol) {
      if (so->t.z() <= 0.0) continue;
      Mode& md = modes[n];
      if (s.refine) {
        Vector3d p = so->t;
        Matrix3d R = so->R;
        double rms = kInf;
        if (camera_.refine_pose(size_, corners, p, R, 20, &rms) == CameraStatus::kOk &&
            p.z() > 0.0) {
          md.err = rms;
          md.p_CM = p;
          md.R_CM = R;
          ++n;
          continue;
        }
      }
      md.err = camera_.reprojection_rms(size_, corners, so->t, so->R);
      md.p_CM = so->t;
      md.R_CM = so->R;
      ++n;
    }
  }
  if (n == 0) {
    out.reject = PoseReject::kBehind;
    return out;
  }
  if (n == 2 && modes[1].err < modes[0].err) std::swap(modes[0], modes[1]);
  // Both refined into the same minimum (near frontal the refinement stops in a flat valley,
  // 1e-6 to 1e-5 rad apart).
  if (n == 2 && rotvec(modes[0].R_CM.transpose() * modes[1].R_CM).norm() < kSameModeRad) n = 1;

  const double side = side_px(corners);
  for (int j = 0; j < n; ++j) {
    Mode& md = modes[j];
    md.m = camera_.measure(size_, md.p_CM, md.R_CM, sigma);
    if (md.m.status != CameraStatus::kOk) continue;
    md.cov_C = md.m.cov_C;
    floored(md.cov_C, side, view_cosine(md.p_CM, md.R_CM), sigma);
    camera_.covariance_to_body(md.cov_C, md.cov_B);
    md.has_cov = true;
  }

  // Corner log-likelihood -SSE / (2 sigma^2), SSE = 4 rms^2; then the prediction's density.
  double log_c[2], log_p[2], w_post[2], w_corner[2];
  for (int j = 0; j < n; ++j) {
    log_c[j] = -2.0 * modes[j].err * modes[j].err / (sigma * sigma);
    log_p[j] = log_c[j];
    if (predicted) log_p[j] += log_predictive(modes[j], *predicted);
  }
  int k = (n == 2 && log_p[1] > log_p[0]) ? 1 : 0;
  weights(log_p, n, w_post);
  if (k != 0 && w_post[0] >= kUndecided && overlap(modes[0], modes[1]))
    k = 0;  // the prediction does not decide between overlapping modes: the corners do
  weights(log_c, n, w_corner);
  out.ambiguous = n == 2 && w_post[1 - k] > 0.01;

  const Mode& md = modes[k];
  out.reprojection_error = md.err;
  if (md.err > s.max_reprojection_px) {
    out.reject = PoseReject::kReprojection;
    return out;
  }
  if (view_cosine(md.p_CM, md.R_CM) < s.cos_max_view) {
    out.reject = PoseReject::kOblique;
    return out;
  }
  if (!md.has_cov) {
    out.reject = md.m.status == CameraStatus::kBehindCamera ? PoseReject::kBehind
                                                            : PoseReject::kDegenerate;
    return out;
  }
  out.reject = PoseReject::kNone;
  out.p_BM = md.m.p_BM;
  out.q_BM = md.m.q_BM;
  Matrix6d cov = md.cov_B;
  if (n == 2 && modes[1 - k].has_cov) {
    const Mode& o = modes[1 - k];
    const double w2 = w_post[1 - k];
    if (s.inflate_ambiguous && w2 > 1e-6) {
      // Moments of the two-mode posterior about the chosen mode: cov + w2 d d^T.
      Vector6d d;
      d.head<3>() = o.p_CM - md.p_CM;
      d.tail<3>() = rotvec(md.R_CM.transpose() * o.R_CM);
      Matrix6d inflated = md.cov_C;
      inflated.noalias() += w2 * d * d.transpose();
      camera_.covariance_to_body(inflated, cov);
    }
    out.has_alt = true;
    out.mode_cov = sym(md.cov_B);
    out.alt_p_BM = o.m.p_BM;
    out.alt_q_BM = o.m.q_BM;
    out.alt_cov = sym(o.cov_B);
    out.alt_weight = w2;
    out.alt_corner_weight = w_corner[1 - k];
  }
  out.cov = sym(cov);
  return out;
}

void PoseEstimator::estimate_batch(const Eigen::Ref<const RowsX8d>& corners,
                                   const double* sigma_c, const PosePrediction* const* predicted,
                                   PoseEstimate* out) const {
  for (Eigen::Index i = 0; i < corners.rows(); ++i)
    out[i] = estimate(corners.row(i).transpose(), sigma_c[i], predicted[i]);
}

}  // namespace pcnmpc
