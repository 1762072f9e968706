// Marker loops of the perception terms, 4 markers per vector (declarations in
// perception_kernels.hpp).
#include "perception_kernels.hpp"

#include "simd4.hpp"

namespace pcnmpc::marker_kernels {
namespace {

#if defined(__GNUC__) && !defined(__clang__) && (defined(__x86_64__) || defined(__i386__))
#define PCNMPC_PERC_SIMD 1
#endif
#if defined(__GNUC__) || defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"  // 32-byte vectors only cross always-inline calls
// v4n, v4p, vload, vstore, hsum (simd4.hpp)
using namespace simd4;
template <class V>
PCNMPC_INLINE V vset(double s);
template <>
PCNMPC_INLINE v4n vset<v4n>(double s) {
  return v4n{s, s, s, s};
}
template <>
PCNMPC_INLINE v4p vset<v4p>(double s) {
  return {v2{s, s}, v2{s, s}};
}
// Lanes with w > 0 (false for NaN) keep x, the others are 0.
PCNMPC_INLINE v4n where_pos(v4n w, v4n x) {
  return reinterpret_cast<v4n>(reinterpret_cast<v4i>(x) & (w > 0.0));
}
PCNMPC_INLINE v4p where_pos(v4p w, v4p x) {
  return {reinterpret_cast<v2>(reinterpret_cast<v2i>(x.lo) & (w.lo > 0.0)),
          reinterpret_cast<v2>(reinterpret_cast<v2i>(x.hi) & (w.hi > 0.0))};
}
#else
#error "pcnmpc's perception kernels need GCC or Clang vector extensions"
#endif

// Correctly rounded square root per lane (as std::sqrt), by two 2-lane halves (SSE2's sqrtpd, in
// the baseline ISA: the same inline function serves both paths).
PCNMPC_INLINE v2 vsqrt(v2 v) {
#if defined(__SSE2__)
  return __builtin_ia32_sqrtpd(v);
#else
  return v2{__builtin_sqrt(v[0]), __builtin_sqrt(v[1])};
#endif
}
PCNMPC_INLINE v4p vsqrt(v4p v) { return {vsqrt(v.lo), vsqrt(v.hi)}; }
PCNMPC_INLINE v4n vsqrt(v4n v) {
  v4p h;
  __builtin_memcpy(&h, &v, sizeof v);
  h = vsqrt(h);
  __builtin_memcpy(&v, &h, sizeof v);
  return v;
}

// accumulate_bearing_cost's per-marker terms on 4 markers at a time (perception.cpp gives the
// derivation, eq. 18): per-lane sums, added lane by lane at the end.
template <class V>
PCNMPC_INLINE void bearing_sums_impl(const double* R, const double* p, const double* p_BC,
                                     const double* a, double w, int m4, const double* lanes,
                                     int stride, BearingSums& out) {
  const V zero = vset<V>(0.0);
  V s = zero, s_yy = zero, cost = zero;
  V bb[6], be[9], yy_ee[6], sy[3], hs[3], hxy[3];
  for (V& v : bb) v = zero;
  for (V& v : be) v = zero;
  for (V& v : yy_ee) v = zero;
  for (int j = 0; j < 3; ++j) sy[j] = hs[j] = hxy[j] = zero;
  const V floor2 = vset<V>(1e-3 * 1e-3);  // kBearingFloor^2 (perception.cpp)
  for (int i = 0; i < m4; i += 4) {
    const V weight = vset<V>(w) * vload<V>(lanes + 3 * stride + i);
    // Masked lanes (weight <= 0 or NaN, the padding) see their marker at p: finite zero terms.
    const V kk = where_pos(weight, vset<V>(0.5) * weight);
    const V dw[3] = {where_pos(weight, vload<V>(lanes + i) - vset<V>(p[0])),
                     where_pos(weight, vload<V>(lanes + stride + i) - vset<V>(p[1])),
                     where_pos(weight, vload<V>(lanes + 2 * stride + i) - vset<V>(p[2]))};
    V y[3], d[3];
    for (int j = 0; j < 3; ++j) {  // y = R^T (p_m - p), d = y - p_BC
      y[j] =
          vset<V>(R[3 * j]) * dw[0] + vset<V>(R[3 * j + 1]) * dw[1] + vset<V>(R[3 * j + 2]) * dw[2];
      d[j] = y[j] - vset<V>(p_BC[j]);
    }
    const V dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    const V rho2 = dd + floor2;
    const V rho = vsqrt(rho2);
    const V inv_rho = vset<V>(1.0) / rho;  // the one division
    const V inv_rho2 = inv_rho * inv_rho;
    const V b[3] = {d[0] * inv_rho, d[1] * inv_rho, d[2] * inv_rho};
    const V bsq = dd * inv_rho2;
    const V si = kk * inv_rho2, ti = si * (vset<V>(2.0) - bsq);
    const V e[3] = {b[1] * y[2] - b[2] * y[1], b[2] * y[0] - b[0] * y[2],
                    b[0] * y[1] - b[1] * y[0]};
    const V tb[3] = {ti * b[0], ti * b[1], ti * b[2]};
    const V te[3] = {ti * e[0], ti * e[1], ti * e[2]};
    const V ys[3] = {si * y[0], si * y[1], si * y[2]};
    s += si;
    s_yy += ys[0] * y[0] + ys[1] * y[1] + ys[2] * y[2];
    int t = 0;
    for (int c = 0; c < 3; ++c)
      for (int r = c; r < 3; ++r, ++t) {
        bb[t] += tb[r] * b[c];
        yy_ee[t] += ys[r] * y[c] + te[r] * e[c];
      }
    for (int c = 0; c < 3; ++c)
      for (int r = 0; r < 3; ++r) be[3 * c + r] += tb[r] * e[c];
    const V ba = b[0] * vset<V>(a[0]) + b[1] * vset<V>(a[1]) + b[2] * vset<V>(a[2]);
    const V kr = kk * inv_rho, f = vset<V>(1.0) - bsq + ba;
    V h[3], bma2 = zero;
    for (int j = 0; j < 3; ++j) {
      h[j] = kr * (f * b[j] - vset<V>(a[j]));
      const V bma = b[j] - vset<V>(a[j]);
      bma2 += bma * bma;
      sy[j] += ys[j];
      hs[j] += h[j];
    }
    hxy[0] += h[1] * y[2] - h[2] * y[1];
    hxy[1] += h[2] * y[0] - h[0] * y[2];
    hxy[2] += h[0] * y[1] - h[1] * y[0];
    cost += kk * bma2;
  }
  out.s = hsum(s);
  out.s_yy = hsum(s_yy);
  out.cost = hsum(cost);
  for (int t = 0; t < 6; ++t) out.bb[t] = hsum(bb[t]), out.yy_ee[t] = hsum(yy_ee[t]);
  for (int t = 0; t < 9; ++t) out.be[t] = hsum(be[t]);
  for (int j = 0; j < 3; ++j)
    out.sy[j] = hsum(sy[j]), out.h[j] = hsum(hs[j]), out.hxy[j] = hsum(hxy[j]);
}

// Row r of W x (W 3 x 3 column-major) in the order of Eigen's fixed-size product on SSE2: rows 0
// and 1 as one packet accumulated over k, row 2 as a reduction split in halves.
template <class V>
PCNMPC_INLINE V mat3_row(const double* W, int r, const V* x) {
  const V p0 = vset<V>(W[r]) * x[0], p1 = vset<V>(W[r + 3]) * x[1], p2 = vset<V>(W[r + 6]) * x[2];
  return r < 2 ? p0 + p1 + p2 : p0 + (p1 + p2);
}

// marker_margins_and_count's per-marker algebra on 4 markers at a time: each lane computes what
// the scalar code computes, operation by operation (Eigen's 3 x 3 products sum over k in order).
template <class V>
PCNMPC_INLINE void margin_terms_impl(const MarginParams& P, int i0, int n4, const double* lanes,
                                     int stride, MarginTerms& out) {
  const double* W = P.W;
  for (int j = 0; j < n4; j += 4) {
    const int i = i0 + j;
    const V d[3] = {vload<V>(lanes + i) - vset<V>(P.p[0]),
                    vload<V>(lanes + stride + i) - vset<V>(P.p[1]),
                    vload<V>(lanes + 2 * stride + i) - vset<V>(P.p[2])};
    V c[3];
    for (int r = 0; r < 3; ++r) c[r] = mat3_row(W, r, d) - vset<V>(P.cB[r]);
    // image_point (perception.cpp)
    const V f = vset<V>(P.f);
    const V dz = c[2] - f;
    const V root = vsqrt(dz * dz + vset<V>(P.f * P.f));
    const V czf = vset<V>(0.5) * (c[2] + f + root);
    const V a = c[0] / czf, b = c[1] / czf;
    const V abs_a = vsqrt(a * a + vset<V>(P.eps2)), abs_b = vsqrt(b * b + vset<V>(P.eps2));
    const V shrink = vset<V>(P.margin) + vset<V>(P.radius) / czf;
    const V H = vset<V>(P.H), Vv = vset<V>(P.V);
    for (int r = 0; r < 3; ++r) vstore(out.c[r] + j, c[r]);
    vstore(out.t[0] + j, H - shrink - abs_a);
    vstore(out.t[1] + j, Vv - shrink - abs_b);
    vstore(out.t[2] + j, c[2] - vset<V>(P.z_min));
    const V shrink_n = P.count_plain ? vset<V>(0.0) : shrink;
    vstore(out.u[0] + j, H - shrink_n - abs_a);
    vstore(out.u[1] + j, Vv - shrink_n - abs_b);
    const double* has = lanes + 7 * stride + i;
    if (has[0] + has[1] + has[2] + has[3] == 0.0) continue;
    const V nw[3] = {vload<V>(lanes + 4 * stride + i), vload<V>(lanes + 5 * stride + i),
                     vload<V>(lanes + 6 * stride + i)};
    V nc[3];
    for (int r = 0; r < 3; ++r) nc[r] = mat3_row(W, r, nw);
    const V rho = vsqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + vset<V>(P.floor2));
    const V dot = nc[0] * (c[0] / rho) + nc[1] * (c[1] / rho) + nc[2] * (c[2] / rho);
    vstore(out.facing + j, -dot - vset<V>(P.cos_facing));
  }
}

void bearing_sums_generic(const double* R, const double* p, const double* p_BC, const double* a,
                          double w, int m4, const double* lanes, int stride, BearingSums& out) {
  bearing_sums_impl<v4p>(R, p, p_BC, a, w, m4, lanes, stride, out);
}

void margin_terms_generic(const MarginParams& P, int i0, int n4, const double* lanes, int stride,
                          MarginTerms& out) {
  margin_terms_impl<v4p>(P, i0, n4, lanes, stride, out);
}

#ifdef PCNMPC_PERC_SIMD
// AVX2 without FMA: the same roundings as the scalar code.
__attribute__((target("avx2"))) void margin_terms_avx2(const MarginParams& P, int i0, int n4,
                                                       const double* lanes, int stride,
                                                       MarginTerms& out) {
  margin_terms_impl<v4n>(P, i0, n4, lanes, stride, out);
}

__attribute__((target("avx2,fma"))) void bearing_sums_avx2(const double* R, const double* p,
                                                           const double* p_BC, const double* a,
                                                           double w, int m4, const double* lanes,
                                                           int stride, BearingSums& out) {
  bearing_sums_impl<v4n>(R, p, p_BC, a, w, m4, lanes, stride, out);
}
#endif

bool g_force_generic = false;

bool use_avx2() { return cpu_has_avx2_fma() && !g_force_generic; }

}  // namespace

const Kernels& kernels(bool generic) {
  static const Kernels generic_k{bearing_sums_generic, margin_terms_generic, "generic"};
#ifdef PCNMPC_PERC_SIMD
  static const Kernels avx2_k{bearing_sums_avx2, margin_terms_avx2, "avx2-fma"};
  if (!generic && use_avx2()) return avx2_k;
#endif
  return generic_k;
}

const Kernels& kernels() { return kernels(false); }

void force_generic(bool on) { g_force_generic = on; }

}  // namespace pcnmpc::marker_kernels
