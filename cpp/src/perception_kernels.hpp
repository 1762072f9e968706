// Marker loops of the perception terms on 4 markers at a time (perception_kernels.cpp), compiled
// twice like the QP's kernels: generic (two SSE2/NEON registers per 4-vector) and AVX2/FMA, the
// latter picked at run time when the CPU has it. Internal: used by perception.cpp.
//
// The markers are read structure-of-arrays (MarkerSet::lanes): x, y, z and lambda of each marker,
// padded with zeros to a multiple of 4 (a zero lambda masks its lane).
#pragma once

namespace pcnmpc::marker_kernels {

// Sums over the markers of accumulate_bearing_cost's per-marker terms (see there): the symmetric
// ones by their lower triangle (00, 10, 20, 11, 21, 22), M2 column-major.
struct BearingSums {
  double s = 0.0, s_yy = 0.0, cost = 0.0;
  double bb[6] = {}, be[9] = {}, yy_ee[6] = {};  // sum t b b', t b e', s y y' + t e e'
  double sy[3] = {}, h[3] = {}, hxy[3] = {};     // sum s y, h, h x y
};

// Inputs of marker_margins_and_count's per-marker terms (see there).
struct MarginParams {
  const double* W;   // R_BC^T R_WB^T, column-major: c = W (p_m - p) - cB
  const double* p;   // p_WB
  const double* cB;  // R_BC^T p_BC
  double f, eps2;    // VisibilitySettings: depth_floor, abs_eps^2
  double margin, radius, H, V, z_min, cos_facing;
  double floor2;     // kBearingFloor^2 (perception.cpp)
  bool count_plain;  // the count's FoV shrink is 0 (else the margin's)
};

constexpr int kMarginBlock = 16;  // markers per call of margin_terms

// Per marker j of a block: the margin's softmin terms t (visibility_margin), the count's FoV terms
// u (the sigmoids' arguments over nu), cos_phi - cos_facing (markers with a normal) and the
// camera point c.
struct MarginTerms {
  double t[3][kMarginBlock], u[2][kMarginBlock], facing[kMarginBlock], c[3][kMarginBlock];
};

struct Kernels {
  // R: R_WB column-major, p: p_WB, p_BC, a: the optical axis R_BC e_z (body); m4: markers rounded
  // up to a multiple of 4; lanes: MarkerSet::lanes(). Per-lane sums added in lane order at the end.
  void (*bearing_sums)(const double* R, const double* p, const double* p_BC, const double* a,
                       double w, int m4, const double* lanes, int stride, BearingSums& out);
  // The terms of markers i0 .. i0 + n4 - 1 (n4 a multiple of 4, at most kMarginBlock), with the
  // same operations in the same order as the scalar expressions (no contraction into FMAs: the
  // AVX2 path is compiled without it), so the same bits.
  void (*margin_terms)(const MarginParams& P, int i0, int n4, const double* lanes, int stride,
                       MarginTerms& out);
  const char* name;
};

// AVX2/FMA when the CPU has it and generic was not forced (pcnmpc::perception_kernels), else
// generic.
const Kernels& kernels();
const Kernels& kernels(bool generic);
void force_generic(bool on);  // pcnmpc::perception_kernels(true): the generic path everywhere

}  // namespace pcnmpc::marker_kernels
