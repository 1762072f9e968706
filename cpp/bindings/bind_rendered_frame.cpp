#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "bindings.hpp"
#include "pcnmpc/rendered_frame.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {

// A 2-D array of `T` with unit inner stride (a view of a larger image is fine); returns its data,
// shape and row stride in elements.
template <class T>
struct View2 {
  T* data;
  int rows, cols, stride;
};

template <class T>
View2<T> view2(const py::array& a, const char* name, bool writable) {
  if (a.ndim() != 2 || !a.dtype().is(py::dtype::of<T>())) {
    throw std::invalid_argument(std::string(name) + ": a 2-D array of " +
                                std::string(py::str(py::dtype::of<T>())) + " expected");
  }
  if (a.strides(1) != static_cast<py::ssize_t>(sizeof(T)) ||
      a.strides(0) % static_cast<py::ssize_t>(sizeof(T)) != 0 || a.strides(0) < 0) {
    throw std::invalid_argument(std::string(name) + ": rows must be contiguous");
  }
  if (writable && !a.writeable()) throw std::invalid_argument(std::string(name) + ": read-only");
  return {static_cast<T*>(const_cast<void*>(a.data())), static_cast<int>(a.shape(0)),
          static_cast<int>(a.shape(1)), static_cast<int>(a.strides(0) / sizeof(T))};
}

// Sub-frames: a C-contiguous (n, h, w) uint8 array.
View2<const std::uint8_t> planes3(const py::array& a, int& n) {
  if (a.ndim() != 3 || !a.dtype().is(py::dtype::of<std::uint8_t>()) ||
      !(a.flags() & py::array::c_style)) {
    throw std::invalid_argument("planes: a C-contiguous (n, h, w) uint8 array expected");
  }
  n = static_cast<int>(a.shape(0));
  if (n < 1) throw std::invalid_argument("planes: at least one sub-frame");
  return {static_cast<const std::uint8_t*>(a.data()), static_cast<int>(a.shape(1)),
          static_cast<int>(a.shape(2)), static_cast<int>(a.shape(2))};
}

template <class A, class B>
void same_shape(const View2<A>& a, const View2<B>& b, const char* what) {
  if (a.rows != b.rows || a.cols != b.cols) {
    throw std::invalid_argument(std::string(what) + ": shapes differ");
  }
}

Rect to_rect(const py::handle& h) {
  const auto t = h.cast<std::vector<int>>();
  if (t.size() != 4) throw std::invalid_argument("a rectangle is (x0, y0, x1, y1)");
  return {t[0], t[1], t[2], t[3]};
}

py::list rects_to_list(const std::vector<Rect>& rects) {
  py::list out;
  for (const Rect& r : rects) out.append(py::make_tuple(r[0], r[1], r[2], r[3]));
  return out;
}

using RowsX3 = Eigen::Matrix<double, -1, 3, Eigen::RowMajor>;
using RowsX4 = Eigen::Matrix<double, -1, 4, Eigen::RowMajor>;
using RowsX8 = Eigen::Matrix<double, -1, 8, Eigen::RowMajor>;
using RowsX36 = Eigen::Matrix<double, -1, 36, Eigen::RowMajor>;

// The tags' (p, q, S) of a prediction's values in id order: (n, 3), (n, 4), (n, 36) (zero S when a
// value has no covariance).
void prediction_arrays(const py::sequence& values, RowsX3& P, RowsX4& Q, RowsX36& S) {
  const auto n = static_cast<Eigen::Index>(py::len(values));
  P.resize(n, 3);
  Q.resize(n, 4);
  S.setZero(n, 36);
  for (Eigen::Index k = 0; k < n; ++k) {
    const py::sequence v = values[static_cast<std::size_t>(k)];
    P.row(k) = v[0].cast<Eigen::Vector3d>().transpose();
    Q.row(k) = v[1].cast<Eigen::Vector4d>().transpose();
    if (py::len(v) > 2) {
      const auto Sk = v[2].cast<Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>();
      S.row(k) = Eigen::Map<const Eigen::Matrix<double, 1, 36>>(Sk.data());
    }
  }
}

// predicted_tag_corners of a prediction's values: corners (n x 8) and sigma_px (n).
void corners_of(const py::sequence& values, double f, double cx, double cy, const Vector3d& p_BC,
                const Matrix3d& R_BC, double size, double near_m, RowsX8& corners,
                Eigen::VectorXd& sigma) {
  RowsX3 P;
  RowsX4 Q;
  RowsX36 S;
  prediction_arrays(values, P, Q, S);
  predicted_tag_corners(P, Q, S, f, cx, cy, p_BC, R_BC, size, near_m, corners, sigma);
}

// pupil-apriltags' detector with the gates of rendered.py's detect.
class TagDetector {
 public:
  TagDetector(std::uintptr_t image_u8_create, std::uintptr_t image_u8_destroy,
              std::uintptr_t detector_detect, std::uintptr_t detections_destroy,
              std::uintptr_t detector, int max_hamming, double min_decision_margin,
              py::object known_ids, bool refine) {
    api_.image_u8_create = reinterpret_cast<void* (*)(unsigned, unsigned)>(image_u8_create);
    api_.image_u8_destroy = reinterpret_cast<void (*)(void*)>(image_u8_destroy);
    api_.detector_detect = reinterpret_cast<void* (*)(void*, void*)>(detector_detect);
    api_.detections_destroy = reinterpret_cast<void (*)(void*)>(detections_destroy);
    if (!api_.valid() || detector == 0) {
      throw std::invalid_argument("TagDetector: null AprilTag entry point or detector");
    }
    detector_ = reinterpret_cast<void*>(detector);
    gates_.max_hamming = max_hamming;
    gates_.min_decision_margin = min_decision_margin;
    gates_.check_ids = !known_ids.is_none();
    if (gates_.check_ids) {
      for (const auto& i : known_ids) gates_.known_ids.push_back(i.cast<int>());
      std::sort(gates_.known_ids.begin(), gates_.known_ids.end());
    }
    gates_.refine = refine;
  }

  // (ids, hamming, decision margins, corners (n, 4, 2), rejections [0 hamming, 1 decision margin,
  // 2 unknown id]) of the whole image (rects None) or of its rectangles.
  py::tuple detect(const py::array& image, const py::object& rects) {
    const auto im = view2<std::uint8_t>(image, "image", false);
    std::vector<Rect> rs;
    if (!rects.is_none()) {
      for (const auto& r : rects) {
        Rect rc = to_rect(r);
        if (rc[0] < 0 || rc[1] < 0) {
          throw std::invalid_argument("TagDetector.detect: a rectangle with x0 or y0 < 0");
        }
        rc[2] = std::min(rc[2], im.cols);  // clipped to the image, as a slice is
        rc[3] = std::min(rc[3], im.rows);
        if (rc[2] > rc[0] && rc[3] > rc[1]) rs.push_back(rc);
      }
      if (rs.empty()) return empty_result();
    }
    std::vector<TagDetection> dets;
    std::vector<TagReject> rejects;
    {
      py::gil_scoped_release release;  // as ctypes releases it around the detector
      detect_tags(api_, detector_, im.data, im.cols, im.rows, im.stride, rs, gates_, dets, rejects);
    }
    const auto n = static_cast<py::ssize_t>(dets.size());
    py::list ids, hamming, margins, reasons;
    py::array_t<double> corners({n, py::ssize_t{4}, py::ssize_t{2}});
    auto c = corners.mutable_unchecked<3>();
    for (py::ssize_t k = 0; k < n; ++k) {
      const TagDetection& d = dets[static_cast<std::size_t>(k)];
      ids.append(d.id);
      hamming.append(d.hamming);
      margins.append(d.decision_margin);
      for (int i = 0; i < 4; ++i) {
        c(k, i, 0) = d.corners(i, 0);
        c(k, i, 1) = d.corners(i, 1);
      }
    }
    for (TagReject r : rejects) reasons.append(static_cast<int>(r));
    return py::make_tuple(ids, hamming, margins, corners, reasons);
  }

 private:
  static py::tuple empty_result() {
    return py::make_tuple(py::list(), py::list(), py::list(),
                          py::array_t<double>({py::ssize_t{0}, py::ssize_t{4}, py::ssize_t{2}}),
                          py::list());
  }

  AprilTagApi api_;
  void* detector_ = nullptr;
  TagGates gates_;
};

}  // namespace

void bind_rendered_frame(py::module_& m) {
  py::class_<TagDetector>(m, "TagDetector")
      .def(py::init<std::uintptr_t, std::uintptr_t, std::uintptr_t, std::uintptr_t, std::uintptr_t,
                    int, double, py::object, bool>(),
           py::arg("image_u8_create"), py::arg("image_u8_destroy"), py::arg("detector_detect"),
           py::arg("detections_destroy"), py::arg("detector"), py::arg("max_hamming"),
           py::arg("min_decision_margin"), py::arg("known_ids"), py::arg("refine"),
           "AprilTag 3's detector (addresses of its C entry points and of the detector, which "
           "the caller keeps alive) with the rendered camera's gates.")
      .def("detect", &TagDetector::detect, py::arg("image"), py::arg("rects") = py::none(),
           "(ids, hamming, decision_margins, corners (n, 4, 2), rejections) of a uint8 image, "
           "whole or in rectangles (x0, y0, x1, y1).");

  m.def(
      "sensor_noise",
      [](const py::array& mean, const py::array& noise, float epl, float read_var, py::array& out) {
        const auto m_ = view2<float>(mean, "mean", false);
        const auto n_ = view2<float>(noise, "noise", false);
        const auto o_ = view2<std::uint8_t>(out, "out", true);
        same_shape(m_, n_, "sensor_noise");
        same_shape(m_, o_, "sensor_noise");
        sensor_noise_f32(m_.data, m_.stride, n_.data, n_.stride, m_.cols, m_.rows, epl, read_var,
                         o_.data, o_.stride);
      },
      py::arg("mean"), py::arg("noise"), py::arg("epl"), py::arg("read_var"), py::arg("out"),
      "Shot and read noise, rounding and clipping of a float32 mean image into uint8 out.");
  m.def(
      "sensor_noise_planes",
      [](const py::array& planes, const py::array& noise, float epl, float read_var,
         py::array& out) {
        int n = 0;
        const auto p_ = planes3(planes, n);
        const auto n_ = view2<float>(noise, "noise", false);
        const auto o_ = view2<std::uint8_t>(out, "out", true);
        same_shape(p_, n_, "sensor_noise_planes");
        same_shape(p_, o_, "sensor_noise_planes");
        sensor_noise_planes(p_.data, n, p_.stride, n_.data, n_.stride, p_.cols, p_.rows, epl,
                            read_var, o_.data, o_.stride);
      },
      py::arg("planes"), py::arg("noise"), py::arg("epl"), py::arg("read_var"), py::arg("out"),
      "sensor_noise of the mean of n uint8 sub-frames (n, h, w).");
  m.def(
      "planes_mean",
      [](const py::array& planes, py::array& out) {
        int n = 0;
        const auto p_ = planes3(planes, n);
        const auto o_ = view2<float>(out, "out", true);
        same_shape(p_, o_, "planes_mean");
        planes_mean(p_.data, n, p_.stride, p_.cols, p_.rows, o_.data, o_.stride);
      },
      py::arg("planes"), py::arg("out"),
      "The mean of n uint8 sub-frames (n, h, w) into float32 out (sum times float(1 / n)).");

  m.def(
      "predicted_tag_corners",
      [](const py::sequence& values, double f, double cx, double cy, const Vector3d& p_BC,
         const Matrix3d& R_BC, double size, double near_m) {
        RowsX8 corners;
        Eigen::VectorXd sigma;
        corners_of(values, f, cx, cy, p_BC, R_BC, size, near_m, corners, sigma);
        return py::make_tuple(corners, sigma);
      },
      py::arg("values"), py::arg("f"), py::arg("cx"), py::arg("cy"), py::arg("p_BC"),
      py::arg("R_BC"), py::arg("size"), py::arg("near_m"),
      "roi.predicted_corners of the prediction's values (p, q[, S]): (corners (n, 8), sigma_px).");
  m.def(
      "predicted_tag_rects",
      [](const py::sequence& values, double f, double cx, double cy, const Vector3d& p_BC,
         const Matrix3d& R_BC, double size, double near_m, double margin_px, double sigmas,
         double blur_px, double black_cells, int align, int width, int height) {
        RowsX8 corners;
        Eigen::VectorXd sigma;
        corners_of(values, f, cx, cy, p_BC, R_BC, size, near_m, corners, sigma);
        Eigen::VectorXd pads(sigma.size());
        for (Eigen::Index k = 0; k < sigma.size(); ++k) {
          pads[k] = margin_px + sigmas * sigma[k] + 0.5 * blur_px;
        }
        std::vector<Rect> rects, kept;
        std::vector<bool> ok;
        corner_rects(corners, pads, black_cells, align, width, height, rects, ok);
        py::list seen;
        for (std::size_t k = 0; k < rects.size(); ++k) {
          if (ok[k]) {
            kept.push_back(rects[k]);
            seen.append(k);
          }
        }
        return py::make_tuple(rects_to_list(merge_rects(kept, align, width, height)), seen);
      },
      py::arg("values"), py::arg("f"), py::arg("cx"), py::arg("cy"), py::arg("p_BC"),
      py::arg("R_BC"), py::arg("size"), py::arg("near_m"), py::arg("margin_px"), py::arg("sigmas"),
      py::arg("blur_px"), py::arg("black_cells"), py::arg("align"), py::arg("width"),
      py::arg("height"),
      "roi.predicted_rects of the prediction's values: (merged rects, indices of the tags with "
      "a rectangle).");
  m.def(
      "corner_rects",
      [](const RowsX8& corners, const Eigen::VectorXd& pads, double black_cells, int align,
         int width, int height) {
        if (pads.size() != corners.rows())
          throw std::invalid_argument("corner_rects: one pad a tag");
        std::vector<Rect> rects;
        std::vector<bool> ok;
        corner_rects(corners, pads, black_cells, align, width, height, rects, ok);
        py::list out;
        for (std::size_t k = 0; k < rects.size(); ++k) {
          if (ok[k]) {
            out.append(py::make_tuple(rects[k][0], rects[k][1], rects[k][2], rects[k][3]));
          } else {
            out.append(py::none());
          }
        }
        return out;
      },
      py::arg("corners"), py::arg("pads"), py::arg("black_cells"), py::arg("align"),
      py::arg("width"), py::arg("height"),
      "roi._corner_boxes and _aligned: an aligned rectangle (or None) for each tag's corners.");
  m.def(
      "merge_rects",
      [](const py::iterable& rects, int align, int width, int height) {
        std::vector<Rect> rs;
        for (const auto& r : rects) rs.push_back(to_rect(r));
        return rects_to_list(merge_rects(std::move(rs), align, width, height));
      },
      py::arg("rects"), py::arg("align"), py::arg("width"), py::arg("height"),
      "roi.merge_rects: overlapping or touching rectangles merged, aligned, sorted.");
  m.def(
      "rgba_to_gray_flipped",
      [](const py::array& rgba, py::array& out) {
        if (rgba.ndim() != 3 || rgba.shape(2) != 4 ||
            !rgba.dtype().is(py::dtype::of<std::uint8_t>()) ||
            !(rgba.flags() & py::array::c_style)) {
          throw std::invalid_argument("rgba: a C-contiguous (h, w, 4) uint8 array expected");
        }
        const auto o_ = view2<std::uint8_t>(out, "out", true);
        if (o_.rows != rgba.shape(0) || o_.cols != rgba.shape(1)) {
          throw std::invalid_argument("rgba_to_gray_flipped: shapes differ");
        }
        rgba_to_gray_flipped(static_cast<const std::uint8_t*>(rgba.data()), o_.cols, o_.rows,
                             o_.data, o_.stride);
      },
      py::arg("rgba"), py::arg("out"),
      "OpenCV's COLOR_RGBA2GRAY of (h, w, 4) uint8 pixels into out (h, w), rows reversed.");
  m.def(
      "boxes_outside_frustum",
      [](const Vector3d& cam_pos, const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>& cam_mat,
         const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& geom_xpos,
         const Eigen::Ref<const Eigen::Matrix<double, -1, 9, Eigen::RowMajor>>& geom_xmat,
         const std::vector<int>& ids,
         const Eigen::Ref<const Eigen::Matrix<double, -1, 24, Eigen::RowMajor>>& corners,
         const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& normals,
         const Eigen::Ref<const Eigen::VectorXd>& offsets) {
        if (corners.rows() != static_cast<Eigen::Index>(ids.size()) ||
            offsets.size() != normals.rows()) {
          throw std::invalid_argument("boxes_outside_frustum: one box a geom, one offset a plane");
        }
        for (int g : ids) {
          if (g < 0 || g >= geom_xpos.rows() || g >= geom_xmat.rows()) {
            throw std::invalid_argument("boxes_outside_frustum: geom id out of range");
          }
        }
        return boxes_outside_frustum(cam_pos, cam_mat, geom_xpos, geom_xmat, ids, corners, normals,
                                     offsets);
      },
      py::arg("cam_pos"), py::arg("cam_mat"), py::arg("geom_xpos"), py::arg("geom_xmat"),
      py::arg("ids"), py::arg("corners"), py::arg("normals"), py::arg("offsets"),
      "rendered._FrustumCull.outside: every geom box beyond a plane of the camera's frustum.");
}

}  // namespace pcnmpc::bindings
