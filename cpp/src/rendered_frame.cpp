#include "pcnmpc/rendered_frame.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace pcnmpc {

namespace {

// AprilTag 3's structures (apriltag.h, image_u8.h, zarray.h): the fields read here.
struct ImageU8 {
  std::int32_t width;
  std::int32_t height;
  std::int32_t stride;
  std::uint8_t* buf;
};

struct ZArray {
  std::size_t el_sz;
  int size;
  int alloc;
  char* data;
};

struct AprilTagDetectionC {
  void* family;
  int id;
  int hamming;
  float decision_margin;
  void* H;
  double c[2];
  double p[4][2];
};

// One detector call on the rectangle (x0, y0, x1, y1) of the image, copied into an image of the
// library's own (its stride), as pupil-apriltags' Detector.detect copies its argument.
template <class F>
void detect_in(const AprilTagApi& api, void* detector, const std::uint8_t* image, int stride,
               int x0, int y0, int x1, int y1, F&& each) {
  const int w = x1 - x0, h = y1 - y0;
  auto* im = static_cast<ImageU8*>(
      api.image_u8_create(static_cast<unsigned>(w), static_cast<unsigned>(h)));
  if (im == nullptr) return;
  for (int r = 0; r < h; ++r) {
    std::memcpy(im->buf + static_cast<std::ptrdiff_t>(r) * im->stride,
                image + static_cast<std::ptrdiff_t>(y0 + r) * stride + x0,
                static_cast<std::size_t>(w));
  }
  auto* za = static_cast<ZArray*>(api.detector_detect(detector, im));
  if (za != nullptr) {
    for (int i = 0; i < za->size; ++i) {
      AprilTagDetectionC* det = nullptr;
      std::memcpy(&det, za->data + static_cast<std::size_t>(i) * za->el_sz, sizeof(det));
      if (det != nullptr) each(*det);
    }
    api.detections_destroy(za);
  }
  api.image_u8_destroy(im);
}

inline int floor_aligned(double v, int align) {  // max(0, floor(v / align) * align)
  const double a = std::floor(v / align) * align;
  return a <= 0.0 ? 0 : static_cast<int>(std::min(a, 1e9));
}

inline int ceil_aligned(double v, int align, int limit) {  // min(limit, ceil(v / align) * align)
  const double a = std::ceil(v / align) * align;
  return a >= limit ? limit : static_cast<int>(std::max(a, -1e9));
}

}  // namespace

bool detect_tags(const AprilTagApi& api, void* detector, const std::uint8_t* image, int width,
                 int height, int stride, const std::vector<Rect>& rects, const TagGates& gates,
                 std::vector<TagDetection>& out, std::vector<TagReject>& rejects) {
  out.clear();
  rejects.clear();
  if (!api.valid() || detector == nullptr || image == nullptr) return false;
  struct Raw {
    int id, hamming;
    float margin;
    double p[4][2];
    int dx, dy;
  };
  std::vector<Raw> raw;
  auto keep = [&](const AprilTagDetectionC& d, int dx, int dy) {
    Raw r{d.id, d.hamming, d.decision_margin, {}, dx, dy};
    std::memcpy(r.p, d.p, sizeof(r.p));
    raw.push_back(r);
  };
  if (rects.empty()) {
    detect_in(api, detector, image, stride, 0, 0, width, height,
              [&](const AprilTagDetectionC& d) { keep(d, 0, 0); });
  } else {
    std::vector<int> ids;
    for (const Rect& rc : rects) {
      detect_in(api, detector, image, stride, rc[0], rc[1], rc[2], rc[3],
                [&](const AprilTagDetectionC& d) {
                  if (std::find(ids.begin(), ids.end(), d.id) != ids.end()) return;
                  ids.push_back(d.id);
                  keep(d, rc[0], rc[1]);
                });
    }
  }
  const Eigen::Map<const GrayImage, 0, Eigen::OuterStride<>> full(image, height, width,
                                                                  Eigen::OuterStride<>(stride));
  for (const Raw& r : raw) {
    if (r.hamming > gates.max_hamming) {
      rejects.push_back(TagReject::kHamming);
    } else if (static_cast<double>(r.margin) < gates.min_decision_margin) {
      rejects.push_back(TagReject::kDecisionMargin);
    } else if (gates.check_ids &&
               !std::binary_search(gates.known_ids.begin(), gates.known_ids.end(), r.id)) {
      rejects.push_back(TagReject::kUnknownId);
    } else {
      TagDetection t;
      t.id = r.id;
      t.hamming = r.hamming;
      t.decision_margin = static_cast<double>(r.margin);
      for (int k = 0; k < 4; ++k) {
        t.corners(k, 0) = r.p[k][0];
        t.corners(k, 1) = r.p[k][1];
        if (!rects.empty()) {  // the rectangle's offset, as a float (rendered.py's detect)
          t.corners(k, 0) += static_cast<double>(r.dx);
          t.corners(k, 1) += static_cast<double>(r.dy);
        }
      }
      if (gates.refine) refine_tag_corners(full, t.corners, gates.max_shift_px);
      out.push_back(t);
    }
  }
  return true;
}

namespace {

// _noisy's arithmetic on one row: e = mean * epl; s = sqrt(e + read_var) * noise;
// out = trunc(clip((e + s) * inv + 0.5, 0, 255)), float32 throughout (vectorised: no errno from
// sqrt, -fno-math-errno; the same correctly rounded results).
inline void noise_row(const float* mean, const float* noise, int width, float epl, float read_var,
                      float inv, std::uint8_t* out) {
  for (int x = 0; x < width; ++x) {
    float e = mean[x] * epl;
    float s = e + read_var;
    s = std::sqrt(s);
    s = s * noise[x];
    e = e + s;
    e = e * inv;
    e = e + 0.5f;
    e = e < 0.0f ? 0.0f : e;  // np.clip: maximum, then minimum (no NaN here)
    e = e > 255.0f ? 255.0f : e;
    out[x] = static_cast<std::uint8_t>(static_cast<int>(e));
  }
}

// The mean of n sub-frame rows: ((0 + p_0) + p_1) + ... (cv2.accumulate onto zeros) times scale.
inline void mean_row(const std::uint8_t* planes, int n, std::ptrdiff_t plane, int width,
                     float scale, float* acc) {
  for (int x = 0; x < width; ++x) acc[x] = 0.0f;
  for (int k = 0; k < n; ++k) {
    const std::uint8_t* p = planes + k * plane;
    for (int x = 0; x < width; ++x) acc[x] = acc[x] + static_cast<float>(p[x]);
  }
  for (int x = 0; x < width; ++x) acc[x] = acc[x] * scale;
}

}  // namespace

void sensor_noise_f32(const float* mean, int mean_stride, const float* noise, int noise_stride,
                      int width, int height, float epl, float read_var, std::uint8_t* out,
                      int out_stride) {
  const float inv = 1.0f / epl;
  for (int y = 0; y < height; ++y) {
    noise_row(mean + static_cast<std::ptrdiff_t>(y) * mean_stride,
              noise + static_cast<std::ptrdiff_t>(y) * noise_stride, width, epl, read_var, inv,
              out + static_cast<std::ptrdiff_t>(y) * out_stride);
  }
}

void sensor_noise_planes(const std::uint8_t* planes, int n, int plane_stride, const float* noise,
                         int noise_stride, int width, int height, float epl, float read_var,
                         std::uint8_t* out, int out_stride) {
  const float scale = static_cast<float>(1.0 / n);
  const float inv = 1.0f / epl;
  const std::ptrdiff_t plane = static_cast<std::ptrdiff_t>(plane_stride) * height;
  std::vector<float> acc(static_cast<std::size_t>(width));
  for (int y = 0; y < height; ++y) {
    mean_row(planes + static_cast<std::ptrdiff_t>(y) * plane_stride, n, plane, width, scale,
             acc.data());
    noise_row(acc.data(), noise + static_cast<std::ptrdiff_t>(y) * noise_stride, width, epl,
              read_var, inv, out + static_cast<std::ptrdiff_t>(y) * out_stride);
  }
}

void planes_mean(const std::uint8_t* planes, int n, int plane_stride, int width, int height,
                 float* out, int out_stride) {
  const float scale = static_cast<float>(1.0 / n);
  const std::ptrdiff_t plane = static_cast<std::ptrdiff_t>(plane_stride) * height;
  for (int y = 0; y < height; ++y) {
    mean_row(planes + static_cast<std::ptrdiff_t>(y) * plane_stride, n, plane, width, scale,
             out + static_cast<std::ptrdiff_t>(y) * out_stride);
  }
}

void predicted_tag_corners(
    const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& p,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 4, Eigen::RowMajor>>& q,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 36, Eigen::RowMajor>>& S, double f, double cx,
    double cy, const Vector3d& p_BC, const Matrix3d& R_BC, double size, double near_m,
    Eigen::Matrix<double, -1, 8, Eigen::RowMajor>& corners, Eigen::VectorXd& sigma_px) {
  const Eigen::Index n = p.rows();
  corners.resize(n, 8);
  sigma_px.resize(n);
  const double h = 0.5 * size;
  const double cm[4][3] = {{-h, -h, 0.0}, {h, -h, 0.0}, {h, h, 0.0}, {-h, h, 0.0}};
  const Matrix3d R_CB = R_BC.transpose();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (Eigen::Index k = 0; k < n; ++k) {
    Eigen::Vector4d qk = q.row(k).transpose();
    qk /= qk.norm();
    const double w = qk[0], x = qk[1], y = qk[2], z = qk[3];
    Matrix3d R;
    R << 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),  //
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),   //
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y);
    const Matrix3d R_CM = R_CB * R;
    const Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>> Sk(S.row(k).data());
    bool in_front = true;
    double tr_max = 0.0;
    for (int i = 0; i < 4; ++i) {
      const Vector3d c(cm[i][0], cm[i][1], cm[i][2]);
      const Vector3d X = R_CB * (p.row(k).transpose() + R * c - p_BC);
      const double zz = X[2];
      const double zs = zz > near_m ? zz : 1.0;
      in_front = in_front && zz > near_m;
      corners(k, 2 * i) = f * X[0] / zs + cx;
      corners(k, 2 * i + 1) = f * X[1] / zs + cy;
      Eigen::Matrix<double, 2, 3> Ju;
      Ju << f / zs, 0.0, -f * X[0] / (zs * zs), 0.0, f / zs, -f * X[1] / (zs * zs);
      Matrix3d skew;
      skew << 0.0, -c[2], c[1], c[2], 0.0, -c[0], -c[1], c[0], 0.0;
      Eigen::Matrix<double, 3, 6> Jx;
      Jx.leftCols<3>() = R_CB;
      Jx.rightCols<3>() = -(R_CM * skew);
      const Eigen::Matrix<double, 2, 6> J = Ju * Jx;
      const Eigen::Matrix2d cov = J * Sk * J.transpose();
      tr_max = std::max(tr_max, std::max(cov(0, 0) + cov(1, 1), 0.0));
    }
    if (!in_front) corners.row(k).setConstant(nan);
    sigma_px[k] = std::sqrt(tr_max);
  }
}

void corner_rects(const Eigen::Ref<const Eigen::Matrix<double, -1, 8, Eigen::RowMajor>>& corners,
                  const Eigen::Ref<const Eigen::VectorXd>& pads, double black_cells, int align,
                  int width, int height, std::vector<Rect>& rects, std::vector<bool>& ok) {
  const Eigen::Index n = corners.rows();
  rects.assign(static_cast<std::size_t>(n), Rect{0, 0, 0, 0});
  ok.assign(static_cast<std::size_t>(n), false);
  for (Eigen::Index k = 0; k < n; ++k) {
    const auto c = corners.row(k);
    bool finite = true;
    double side = 0.0;
    for (int i = 0; i < 4; ++i) {
      const int j = (i + 1) % 4;
      finite = finite && std::isfinite(c[2 * i]) && std::isfinite(c[2 * i + 1]);
      const double du = c[2 * j] - c[2 * i], dv = c[2 * j + 1] - c[2 * i + 1];
      side = std::max(side, std::sqrt(du * du + dv * dv));
    }
    if (!finite) continue;
    const double pad = side / black_cells + pads[k];
    double lo[2] = {c[0], c[1]}, hi[2] = {c[0], c[1]};
    for (int i = 1; i < 4; ++i) {
      for (int a = 0; a < 2; ++a) {
        lo[a] = std::min(lo[a], c[2 * i + a]);
        hi[a] = std::max(hi[a], c[2 * i + a]);
      }
    }
    for (int a = 0; a < 2; ++a) {
      lo[a] -= pad;
      hi[a] += pad;
    }
    if (!(hi[0] > 0.0 && hi[1] > 0.0 && lo[0] < width && lo[1] < height)) continue;
    ok[static_cast<std::size_t>(k)] = true;
    rects[static_cast<std::size_t>(k)] = {floor_aligned(lo[0], align), floor_aligned(lo[1], align),
                                          ceil_aligned(hi[0], align, width),
                                          ceil_aligned(hi[1], align, height)};
  }
}

std::vector<Rect> merge_rects(std::vector<Rect> out, int align, int width, int height) {
  bool merged = true;
  while (merged) {
    merged = false;
    for (std::size_t a = 0; a < out.size() && !merged; ++a) {
      for (std::size_t b = a + 1; b < out.size(); ++b) {
        const Rect ra = out[a], rb = out[b];
        if (ra[0] <= rb[2] && rb[0] <= ra[2] && ra[1] <= rb[3] && rb[1] <= ra[3]) {
          out[a] = {std::min(ra[0], rb[0]), std::min(ra[1], rb[1]), std::max(ra[2], rb[2]),
                    std::max(ra[3], rb[3])};
          out.erase(out.begin() + static_cast<std::ptrdiff_t>(b));
          merged = true;
          break;
        }
      }
    }
  }
  for (Rect& r : out) {
    r = {floor_aligned(r[0], align), floor_aligned(r[1], align), ceil_aligned(r[2], align, width),
         ceil_aligned(r[3], align, height)};
  }
  std::sort(out.begin(), out.end());
  return out;
}

void rgba_to_gray_flipped(const std::uint8_t* rgba, int width, int height, std::uint8_t* out,
                          int out_stride) {
  for (int y = 0; y < height; ++y) {
    const std::uint8_t* p = rgba + static_cast<std::ptrdiff_t>(y) * width * 4;
    std::uint8_t* o = out + static_cast<std::ptrdiff_t>(height - 1 - y) * out_stride;
    for (int x = 0; x < width; ++x) {
      const std::uint32_t v = 9798u * p[4 * x] + 19235u * p[4 * x + 1] + 3735u * p[4 * x + 2];
      o[x] = static_cast<std::uint8_t>((v + (1u << 14)) >> 15);
    }
  }
}

bool boxes_outside_frustum(
    const Vector3d& cam_pos, const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>& cam_mat,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& geom_xpos,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 9, Eigen::RowMajor>>& geom_xmat,
    const std::vector<int>& ids,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 24, Eigen::RowMajor>>& corners,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& normals,
    const Eigen::Ref<const Eigen::VectorXd>& offsets) {
  const Eigen::Index planes = normals.rows();
  for (std::size_t n = 0; n < ids.size(); ++n) {
    const int g = ids[n];
    const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Rg(
        geom_xmat.row(g).data());
    const Vector3d pg = geom_xpos.row(g).transpose();
    bool beyond_one = false;
    for (Eigen::Index j = 0; j < planes && !beyond_one; ++j) {
      bool all = true;
      for (int k = 0; k < 8 && all; ++k) {
        const Vector3d c(corners(static_cast<Eigen::Index>(n), 3 * k),
                         corners(static_cast<Eigen::Index>(n), 3 * k + 1),
                         corners(static_cast<Eigen::Index>(n), 3 * k + 2));
        Vector3d X = cam_mat.transpose() * (pg + Rg * c - cam_pos);
        X[1] = -X[1];  // MuJoCo's camera -> OpenCV's
        X[2] = -X[2];
        all = normals.row(j).dot(X) > offsets[j];
      }
      beyond_one = all;
    }
    if (!beyond_one) return false;
  }
  return true;
}

}  // namespace pcnmpc
