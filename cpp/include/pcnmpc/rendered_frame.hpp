// The rendered camera's per-frame pieces (python/pcnmpc/vision/rendered.py, sensor.py, roi.py) in
// single calls: the AprilTag detection of a frame (the detector's C library called through its
// own function pointers, gates and corner refinement), the sensor model's per-pixel arithmetic,
// the regions of interest around the predicted tags, and the readback of the rendered image.
//
// Each function computes what the Python it replaces computed, in the same order of operations
// where the result is an image or a detection (the sensor model's float32 arithmetic: this file
// is compiled with -ffp-contract=off, no fused multiply-adds), so the camera's images and
// detections are the same bit for bit (tests/test_camera_render.py, test_camera_sensor.py,
// test_camera_roi.py).
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

#include "pcnmpc/camera.hpp"

namespace pcnmpc {

// --- AprilTag detection ------------------------------------------------------------------------

// The entry points of AprilTag 3's C library (libapriltag, loaded by pupil-apriltags) used here.
struct AprilTagApi {
  void* (*image_u8_create)(unsigned int width, unsigned int height) = nullptr;
  void (*image_u8_destroy)(void* image) = nullptr;
  void* (*detector_detect)(void* detector, void* image) = nullptr;  // -> zarray_t*
  void (*detections_destroy)(void* detections) = nullptr;
  bool valid() const {
    return image_u8_create && image_u8_destroy && detector_detect && detections_destroy;
  }
};

using Rect = std::array<int, 4>;  // x0, y0, x1, y1: columns x0 .. x1 - 1, rows y0 .. y1 - 1

struct TagGates {
  int max_hamming = 0;
  double min_decision_margin = 0.0;
  bool check_ids = false;
  std::vector<int> known_ids;  // sorted; used when check_ids
  bool refine = true;
  double max_shift_px = 1.5;  // refine_tag_corners
};

struct TagDetection {
  int id = 0;
  int hamming = 0;
  double decision_margin = 0.0;  // the detector's float
  Corners42 corners = Corners42::Zero();
};

enum class TagReject { kHamming = 0, kDecisionMargin = 1, kUnknownId = 2 };

// The detections of `image` (row-major, `stride` bytes per row) that pass the gates, in the
// detector's order: the whole image when `rects` is empty, else the rectangles in turn (each
// copied into an image of the detector's own, as pupil-apriltags does), a tag found in two
// rectangles kept once (the first), its corners moved to full-image pixels. Corners are refined
// on the whole image (refine_tag_corners) when gates.refine. The rejections, in order, go to
// `rejects`. Returns false (nothing detected) when the library entry points are missing.
bool detect_tags(const AprilTagApi& api, void* detector, const std::uint8_t* image, int width,
                 int height, int stride, const std::vector<Rect>& rects, const TagGates& gates,
                 std::vector<TagDetection>& out, std::vector<TagReject>& rejects);

// --- Sensor model ------------------------------------------------------------------------------

// Shot and read noise, rounding and clipping of sensor.py's _noisy, per pixel in float32:
// e = mean * epl; s = sqrt(e + read_var) * noise; e = ((e + s) * (1 / epl) + 0.5) clipped to
// [0, 255], truncated to uint8. `mean` is the float32 mean image, or (planes) the mean of `n`
// uint8 sub-frames: their sum times float(1 / n) (cv2.accumulate and the scaling). Arrays are
// row-major with the given strides (elements).
void sensor_noise_f32(const float* mean, int mean_stride, const float* noise, int noise_stride,
                      int width, int height, float epl, float read_var, std::uint8_t* out,
                      int out_stride);
void sensor_noise_planes(const std::uint8_t* planes, int n, int plane_stride, const float* noise,
                         int noise_stride, int width, int height, float epl, float read_var,
                         std::uint8_t* out, int out_stride);
// The mean of `n` uint8 sub-frames (sum times float(1 / n)) into float32 `out`.
void planes_mean(const std::uint8_t* planes, int n, int plane_stride, int width, int height,
                 float* out, int out_stride);

// --- Regions of interest -----------------------------------------------------------------------

// roi.py's predicted_corners: corners (4 x 2 per tag, NaN when a corner is nearer than near_m to
// the camera plane) and sigma_px of n predicted tags; p (n x 3), q (n x 4, [w x y z]), S (n x 36,
// row-major 6 x 6; zero: no covariance).
void predicted_tag_corners(
    const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& p,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 4, Eigen::RowMajor>>& q,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 36, Eigen::RowMajor>>& S, double f, double cx,
    double cy, const Vector3d& p_BC, const Matrix3d& R_BC, double size, double near_m,
    Eigen::Matrix<double, -1, 8, Eigen::RowMajor>& corners, Eigen::VectorXd& sigma_px);

// roi.py's _corner_boxes and _aligned: the aligned rectangle of each tag's corners (4 x 2 per row)
// padded by side / black_cells + pads[k], or ok[k] = false when it misses the image or a corner
// is not finite.
void corner_rects(const Eigen::Ref<const Eigen::Matrix<double, -1, 8, Eigen::RowMajor>>& corners,
                  const Eigen::Ref<const Eigen::VectorXd>& pads, double black_cells, int align,
                  int width, int height, std::vector<Rect>& rects, std::vector<bool>& ok);

// roi.py's merge_rects: rectangles that overlap or touch replaced by their bounding box until none
// do, aligned, sorted.
std::vector<Rect> merge_rects(std::vector<Rect> rects, int align, int width, int height);

// --- Rendering -------------------------------------------------------------------------------

// OpenCV's COLOR_RGBA2GRAY (and COLOR_RGB2GRAY) of 8-bit pixels, (9798 R + 19235 G + 3735 B +
// 2^14) >> 15 (OpenCV 4's 15-bit weights; the same grey levels as cv2.cvtColor on all 2^24 colours,
// tests/test_camera_core_paths.py), of `height` rows of `width` RGBA pixels, written with the rows
// in reverse order (OpenGL's bottom row first -> the image's top row first) into `out`.
void rgba_to_gray_flipped(const std::uint8_t* rgba, int width, int height, std::uint8_t* out,
                          int out_stride);

// rendered.py's _FrustumCull.outside: whether every listed geom's box (corners (n x 24: 8 points
// of 3, in the geom's frame)) lies beyond one plane of the camera's frustum (all 8 corners
// n_j . X > d_j, X in OpenCV's camera frame), geoms placed by (geom_xpos, geom_xmat) rows `ids`
// and the camera by (cam_xpos, cam_xmat, MuJoCo's: x right, y up, looking along -z).
bool boxes_outside_frustum(
    const Vector3d& cam_pos, const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>& cam_mat,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& geom_xpos,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 9, Eigen::RowMajor>>& geom_xmat,
    const std::vector<int>& ids,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 24, Eigen::RowMajor>>& corners,
    const Eigen::Ref<const Eigen::Matrix<double, -1, 3, Eigen::RowMajor>>& normals,
    const Eigen::Ref<const Eigen::VectorXd>& offsets);

}  // namespace pcnmpc
