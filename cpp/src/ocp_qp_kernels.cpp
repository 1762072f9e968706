// Dense kernels of the OCP-QP solver (declarations and conventions in ocp_qp_kernels.hpp): 4 x 4
// register blocks with GCC vector extensions, on rows padded to a multiple of 4.
#include "pcnmpc/ocp_qp_kernels.hpp"

#include <algorithm>
#include <cmath>

#include "pcnmpc/ocp_qp.hpp"
#include "simd4.hpp"

namespace pcnmpc {
namespace qp_kernels {
namespace {

#if defined(__GNUC__) && !defined(__clang__) && (defined(__x86_64__) || defined(__i386__))
#define PCNMPC_QP_SIMD 1
#endif
#if defined(__GNUC__) || defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"  // 32-byte vectors only cross always-inline calls
// With constant sizes GCC reasons about the (dead) remainder loops and warns falsely.
#pragma GCC diagnostic ignored "-Waggressive-loop-optimizations"
constexpr double kOnes[4] = {1.0, 1.0, 1.0, 1.0};
// v4n, v4p, vload, vstore, hsum (simd4.hpp)
using namespace simd4;
// Lanes of the concatenation [a, b] (GCC's and Clang's spellings of the same shuffle).
#if defined(__clang__)
#define PCNMPC_SHUF4(a, b, i0, i1, i2, i3) __builtin_shufflevector(a, b, i0, i1, i2, i3)
#define PCNMPC_SHUF2(a, b, i0, i1) __builtin_shufflevector(a, b, i0, i1)
#else
#define PCNMPC_SHUF4(a, b, i0, i1, i2, i3) __builtin_shuffle(a, b, v4i{i0, i1, i2, i3})
#define PCNMPC_SHUF2(a, b, i0, i1) __builtin_shuffle(a, b, v2i{i0, i1})
#endif
// [hsum(a), hsum(b), hsum(c), hsum(d)] (the same sums, in one vector: 6 shuffles, 3 adds).
PCNMPC_INLINE v4n hsum4(v4n a, v4n b, v4n c, v4n d) {
  const v4n t0 = PCNMPC_SHUF4(a, b, 0, 4, 2, 6) + PCNMPC_SHUF4(a, b, 1, 5, 3, 7);
  const v4n t1 = PCNMPC_SHUF4(c, d, 0, 4, 2, 6) + PCNMPC_SHUF4(c, d, 1, 5, 3, 7);
  return PCNMPC_SHUF4(t0, t1, 0, 1, 4, 5) + PCNMPC_SHUF4(t0, t1, 2, 3, 6, 7);
}
PCNMPC_INLINE v4p hsum4(v4p a, v4p b, v4p c, v4p d) {
  v4p r;
  r.lo = v2{hsum(a), hsum(b)};
  r.hi = v2{hsum(c), hsum(d)};
  return r;
}
#else
#error "pcnmpc's OCP-QP kernels need GCC or Clang vector extensions"
#endif

// M[i, j] (+/-)= sum_p U[i, p] U[j, p] on the 4 x 4 blocks on and below the diagonal: row blocks
// up to mp (a multiple of 4, U zero below its real rows), column blocks covering j < n.
// lo, hi (null: 0, k): per 4-row block of U, the columns outside [lo, hi) are zero in that block,
// so block (i, j) only sums over the intersection of the two ranges.
// Sp = false: dense (lo, hi not read; the loops keep their compile-time bounds).
template <class V, bool Sub, bool Sp = false>
PCNMPC_INLINE void syrk_impl(int mp, int n, int k, const double* U, int ldu, double* M, int ldm,
                             const int* lo = nullptr, const int* hi = nullptr) {
  for (int j = 0; j < n; j += 4) {
    for (int i = j; i < mp; i += 4) {
      const int p0 = Sp ? std::max(lo[i >> 2], lo[j >> 2]) : 0;
      const int p1 = Sp ? std::min(hi[i >> 2], hi[j >> 2]) : k;
      if (Sp && p0 >= p1) continue;
      double* m0 = M + i + j * ldm;
      V c0 = vload<V>(m0), c1 = vload<V>(m0 + ldm), c2 = vload<V>(m0 + 2 * ldm),
        c3 = vload<V>(m0 + 3 * ldm);
      const double* a = U + i + p0 * ldu;
      const double* b = U + j + p0 * ldu;
      for (int p = p0; p < p1; ++p, a += ldu, b += ldu) {
        const V av = vload<V>(a);
        if (Sub) {
          c0 -= av * b[0];
          c1 -= av * b[1];
          c2 -= av * b[2];
          c3 -= av * b[3];
        } else {
          c0 += av * b[0];
          c1 += av * b[1];
          c2 += av * b[2];
          c3 += av * b[3];
        }
      }
      vstore(m0, c0);
      vstore(m0 + ldm, c1);
      vstore(m0 + 2 * ldm, c2);
      vstore(m0 + 3 * ldm, c3);
    }
  }
}

// Y = X L, L (m x m) lower triangular (its strict upper part is not read), X and Y with mp rows.
// ext (null: m): per 4-row block of X, its columns from ext on are zero, so that Y's are too
// (written as zeros) and the sums stop there.
template <class V, bool Sp>
PCNMPC_INLINE void trmm_impl(int mp, int m, const double* X, int ldx, const double* L, int ldl,
                             double* Y, int ldy, const int* ext) {
  const V zero = {};
  int j = 0;
  for (; j + 4 <= m; j += 4) {
    const double* l0 = L + j * ldl;
    const double *l1 = l0 + ldl, *l2 = l1 + ldl, *l3 = l2 + ldl;
    int i0 = 0;
    if (!Sp && mp % 8 == 0) {
      // Dense: two row blocks per pass share the broadcasts of L's entries (8 x 4 accumulators).
      // Only when the row blocks pair up: with an odd one left (the quadrotor's 20 rows) the
      // fully unrolled 4-row loop costs fewer instructions (callgrind).
      for (; i0 + 8 <= mp; i0 += 8) {
        const double* x = X + i0;
        const V a0 = vload<V>(x + j * ldx), a1 = vload<V>(x + (j + 1) * ldx);
        const V a2 = vload<V>(x + (j + 2) * ldx), a3 = vload<V>(x + (j + 3) * ldx);
        const V e0 = vload<V>(x + 4 + j * ldx), e1 = vload<V>(x + 4 + (j + 1) * ldx);
        const V e2 = vload<V>(x + 4 + (j + 2) * ldx), e3 = vload<V>(x + 4 + (j + 3) * ldx);
        V c0 = a0 * l0[j] + a1 * l0[j + 1] + a2 * l0[j + 2] + a3 * l0[j + 3];
        V c1 = a1 * l1[j + 1] + a2 * l1[j + 2] + a3 * l1[j + 3];
        V c2 = a2 * l2[j + 2] + a3 * l2[j + 3];
        V c3 = a3 * l3[j + 3];
        V d0 = e0 * l0[j] + e1 * l0[j + 1] + e2 * l0[j + 2] + e3 * l0[j + 3];
        V d1 = e1 * l1[j + 1] + e2 * l1[j + 2] + e3 * l1[j + 3];
        V d2 = e2 * l2[j + 2] + e3 * l2[j + 3];
        V d3 = e3 * l3[j + 3];
        for (int p = j + 4; p < m; ++p) {
          const V a = vload<V>(x + p * ldx), b = vload<V>(x + 4 + p * ldx);
          const double s0 = l0[p], s1 = l1[p], s2 = l2[p], s3 = l3[p];
          c0 += a * s0;
          c1 += a * s1;
          c2 += a * s2;
          c3 += a * s3;
          d0 += b * s0;
          d1 += b * s1;
          d2 += b * s2;
          d3 += b * s3;
        }
        vstore(Y + i0 + j * ldy, c0);
        vstore(Y + i0 + (j + 1) * ldy, c1);
        vstore(Y + i0 + (j + 2) * ldy, c2);
        vstore(Y + i0 + (j + 3) * ldy, c3);
        vstore(Y + i0 + 4 + j * ldy, d0);
        vstore(Y + i0 + 4 + (j + 1) * ldy, d1);
        vstore(Y + i0 + 4 + (j + 2) * ldy, d2);
        vstore(Y + i0 + 4 + (j + 3) * ldy, d3);
      }
    }
    for (int i = i0; i < mp; i += 4) {
      const double* x = X + i;
      const int e = Sp ? ext[i >> 2] : m;
      V c0 = zero, c1 = zero, c2 = zero, c3 = zero;
      if (e >= j + 4) {
        // the 4 x 4 triangle of L on the diagonal
        const V a0 = vload<V>(x + j * ldx), a1 = vload<V>(x + (j + 1) * ldx);
        const V a2 = vload<V>(x + (j + 2) * ldx), a3 = vload<V>(x + (j + 3) * ldx);
        c0 = a0 * l0[j] + a1 * l0[j + 1] + a2 * l0[j + 2] + a3 * l0[j + 3];
        c1 = a1 * l1[j + 1] + a2 * l1[j + 2] + a3 * l1[j + 3];
        c2 = a2 * l2[j + 2] + a3 * l2[j + 3];
        c3 = a3 * l3[j + 3];
        for (int p = j + 4; p < e; ++p) {
          const V a = vload<V>(x + p * ldx);
          c0 += a * l0[p];
          c1 += a * l1[p];
          c2 += a * l2[p];
          c3 += a * l3[p];
        }
      } else if (Sp && e > j) {  // the structure ends inside the diagonal triangle
        const V a0 = vload<V>(x + j * ldx);
        c0 = a0 * l0[j];
        if (e > j + 1) {
          const V a1 = vload<V>(x + (j + 1) * ldx);
          c0 += a1 * l0[j + 1];
          c1 = a1 * l1[j + 1];
          if (e > j + 2) {
            const V a2 = vload<V>(x + (j + 2) * ldx);
            c0 += a2 * l0[j + 2];
            c1 += a2 * l1[j + 2];
            c2 = a2 * l2[j + 2];
          }
        }
      }
      vstore(Y + i + j * ldy, c0);
      vstore(Y + i + (j + 1) * ldy, c1);
      vstore(Y + i + (j + 2) * ldy, c2);
      vstore(Y + i + (j + 3) * ldy, c3);
    }
  }
  for (; j < m; ++j) {  // remaining columns: Y[:, j] = sum_{p >= j} X[:, p] L[p, j]
    const double* lj = L + j * ldl;
    for (int i = 0; i < mp; i += 4) {
      const int e = Sp ? ext[i >> 2] : m;
      V c = zero;
      for (int p = j; p < e; ++p) c += vload<V>(X + i + p * ldx) * lj[p];
      vstore(Y + i + j * ldy, c);
    }
  }
}

// The dense Y = X L with NB = mp / 4 row blocks known at compile time, one column of Y at a time:
// each L[p, j] is broadcast once for all the row blocks (trmm_impl broadcasts it per block), and
// every entry sums X[i, p] L[p, j] over p = j..m-1 in the same order as trmm_impl.
template <class V, int NB>
PCNMPC_INLINE void trmm_cols_impl(int m, const double* X, int ldx, const double* L, int ldl,
                                  double* Y, int ldy) {
  for (int j = 0; j < m; ++j) {
    const double* lj = L + j * ldl;
    const double* x = X + j * ldx;
    V c[NB];
    const double s0 = lj[j];
    for (int b = 0; b < NB; ++b) c[b] = vload<V>(x + 4 * b) * s0;
    int p = j + 1;
    for (; p + 2 <= m; p += 2, x += 2 * ldx) {  // two per pass: half the loop's overhead
      const double s = lj[p], t = lj[p + 1];
      for (int b = 0; b < NB; ++b) c[b] += vload<V>(x + ldx + 4 * b) * s;
      for (int b = 0; b < NB; ++b) c[b] += vload<V>(x + 2 * ldx + 4 * b) * t;
    }
    if (p < m) {
      const double s = lj[p];
      for (int b = 0; b < NB; ++b) c[b] += vload<V>(x + ldx + 4 * b) * s;
    }
    for (int b = 0; b < NB; ++b) vstore(Y + j * ldy + 4 * b, c[b]);
  }
}

// ext[b] = 1 + the last column of X (mp x m) with a nonzero entry in rows 4b..4b+3 (0: none).
// NaN counts as nonzero, so a non-finite X keeps the dense extents.
inline void row_block_extents_impl(int mp, int m, const double* X, int ldx, int* ext) {
  for (int i = 0; i < mp; i += 4) {
    int e = m;
    for (; e > 0; --e) {
      const double* c = X + i + (e - 1) * ldx;
      if (c[0] != 0.0 || c[1] != 0.0 || c[2] != 0.0 || c[3] != 0.0) break;
    }
    ext[i >> 2] = e;
  }
}

// The 4-column panel at jb of an in-place lower Cholesky factorisation whose columns left of jb
// are done and whose panel holds its Schur complement: the 4 x 4 diagonal block in scalars, the
// rows below it as 4-row vector blocks (a triangular solve with the diagonal block). False on a
// non-positive (or NaN) pivot.
// What the rows below the diagonal block need of it: the reciprocals of the factor's pivots and
// the multipliers t_ij = a_ij / a_jj of its L D L' form.
struct Pivots {
  double inv[4] = {0.0, 0.0, 0.0, 0.0};
  double t10 = 0.0, t20 = 0.0, t30 = 0.0, t21 = 0.0, t31 = 0.0, t32 = 0.0;
};

// The diagonal block of the panel (split from the rows below so that syrk_potrf can factorise it
// as soon as its block is summed, the pivots' chain overlapping the sums of the rows below).
template <class V>
PCNMPC_INLINE bool panel_diag(int mp, int n, int jb, double* M, int ldm, Pivots& pv) {
  const int w = std::min(4, n - jb);
  double (&inv)[4] = pv.inv;
  double &t10 = pv.t10, &t20 = pv.t20, &t30 = pv.t30, &t21 = pv.t21, &t31 = pv.t31, &t32 = pv.t32;
  if (w == 4) {
    // The diagonal block unrolled (every panel but a narrower last one), as L D L': the pivots'
    // Schur complements need only the reciprocals r of the pivots, so that the chain from one
    // pivot to the next is a division and two multiply-adds; the square roots and the factor's
    // entries (a / sqrt(pivot)) hang off that chain.
    double* d0 = M + jb + jb * ldm;
    double *d1 = d0 + ldm + 1, *d2 = d1 + ldm + 1, *d3 = d2 + ldm + 1;  // the diagonal entries
    const double a00 = d0[0], a10 = d0[1], a20 = d0[2], a30 = d0[3];
    if (!(a00 > 0.0)) return false;
    const double r0 = 1.0 / a00;
    t10 = a10 * r0, t20 = a20 * r0, t30 = a30 * r0;
    const double a11 = d1[0] - a10 * t10;
    double a21 = d1[1], a31 = d1[2], a22 = d2[0], a32 = d2[1], a33 = d3[0];
    a21 -= a20 * t10;
    a31 -= a30 * t10;
    a22 -= a20 * t20;
    a32 -= a30 * t20;
    a33 -= a30 * t30;
    if (!(a11 > 0.0)) return false;
    const double r1 = 1.0 / a11;
    t21 = a21 * r1, t31 = a31 * r1;
    a22 -= a21 * t21;
    a32 -= a31 * t21;
    a33 -= a31 * t31;
    if (!(a22 > 0.0)) return false;
    const double r2 = 1.0 / a22;
    t32 = a32 * r2;
    a33 -= a32 * t32;
    if (!(a33 > 0.0)) return false;
    const double l00 = std::sqrt(a00), l11 = std::sqrt(a11), l22 = std::sqrt(a22),
                 l33 = std::sqrt(a33);
    inv[0] = 1.0 / l00;
    inv[1] = 1.0 / l11;
    inv[2] = 1.0 / l22;
    inv[3] = 1.0 / l33;
    d0[0] = l00, d0[1] = a10 * inv[0], d0[2] = a20 * inv[0], d0[3] = a30 * inv[0];
    d1[0] = l11, d1[1] = a21 * inv[1], d1[2] = a31 * inv[1];
    d2[0] = l22, d2[1] = a32 * inv[2];
    d3[0] = l33;
  }
  for (int c = 0; c < w && w < 4; ++c) {  // the diagonal block, narrower than 4
    const int j = jb + c;
    double* col = M + j * ldm;
    const double d2 = col[j];
    if (!(d2 > 0.0)) return false;
    const double d = std::sqrt(d2);
    inv[c] = 1.0 / d;
    col[j] = d;
    for (int i = j + 1; i < jb + w; ++i) col[i] *= inv[c];
    for (int c2 = c + 1; c2 < w; ++c2) {
      double* o = M + (jb + c2) * ldm;
      const double l = col[jb + c2];
      for (int i = jb + c2; i < jb + w; ++i) o[i] -= col[i] * l;
    }
  }
  if (jb + 4 >= mp) return true;  // w < 4 only on the last panel, which has no rows below
  if (w < 4) {  // (unless mp > pad4(n)) the multipliers from the factor: t_ij = l_ij / l_jj
    const double *f0 = M + jb + jb * ldm, *f1 = f0 + ldm, *f2 = f1 + ldm;
    t10 = f0[1] * inv[0], t20 = f0[2] * inv[0], t30 = f0[3] * inv[0];
    t21 = f1[2] * inv[1], t31 = f1[3] * inv[1], t32 = f2[3] * inv[2];
  }
  return true;
}

// The rows below the panel's diagonal block (panel_diag's pivots), likewise: their Schur
// complements y from the multipliers t (the chain), each scaled by its column's 1 / sqrt(pivot) at
// the end (x1 = (c1 - x0 l10) / l11 = (c1 - c0 t10) / l11, and so on).
template <class V>
PCNMPC_INLINE void panel_below(int mp, int jb, double* M, int ldm, const Pivots& pv) {
  const double (&inv)[4] = pv.inv;
  const double t10 = pv.t10, t20 = pv.t20, t30 = pv.t30, t21 = pv.t21, t31 = pv.t31, t32 = pv.t32;
  double* c0 = M + jb * ldm;
  double *c1 = c0 + ldm, *c2 = c1 + ldm, *c3 = c2 + ldm;
  for (int i = jb + 4; i < mp; i += 4) {
    const V y0 = vload<V>(c0 + i);
    const V y1 = vload<V>(c1 + i) - y0 * t10;
    const V y2 = vload<V>(c2 + i) - y0 * t20 - y1 * t21;
    const V y3 = vload<V>(c3 + i) - y0 * t30 - y1 * t31 - y2 * t32;
    vstore(c0 + i, y0 * inv[0]);
    vstore(c1 + i, y1 * inv[1]);
    vstore(c2 + i, y2 * inv[2]);
    vstore(c3 + i, y3 * inv[3]);
  }
}

template <class V>
PCNMPC_INLINE bool panel_impl(int mp, int n, int jb, double* M, int ldm) {
  Pivots pv;
  if (!panel_diag<V>(mp, n, jb, M, ldm, pv)) return false;
  panel_below<V>(mp, jb, M, ldm, pv);
  return true;
}

// In-place lower Cholesky factor of the leading n x n block (mp padded rows, zero below n):
// right-looking, 4-column panels, each followed by the trailing update. False on a non-positive
// (or NaN) pivot.
template <class V>
PCNMPC_INLINE bool potrf_impl(int mp, int n, double* M, int ldm) {
  for (int jb = 0; jb < n; jb += 4) {
    if (!panel_impl<V>(mp, n, jb, M, ldm)) return false;
    const int r = jb + 4;
    if (r >= mp) break;
    const int w = std::min(4, n - jb);
    if (r < n) syrk_impl<V, true>(mp - r, n - r, w, M + r + jb * ldm, ldm, M + r + r * ldm, ldm);
  }
  return true;
}

// chol(M + U U') in place (syrk_add then potrf in one pass, as HPIPM's dsyrk_dpotrf): left-looking,
// so that each 4 x 4 block of a panel is loaded once, gets its U U' terms (over the ranges lo, hi
// when Sp) and the factor's columns left of the panel in registers, and is stored once.
// The diagonal block's c_j[j] += d[j] (e: the unit vectors).
template <class V>
PCNMPC_INLINE void add_diag(const double (&e)[4][4], const double* d, V& c0, V& c1, V& c2, V& c3) {
  c0 += vload<V>(e[0]) * d[0];
  c1 += vload<V>(e[1]) * d[1];
  c2 += vload<V>(e[2]) * d[2];
  c3 += vload<V>(e[3]) * d[3];
}

template <class V, bool Sp>
PCNMPC_INLINE bool syrk_potrf_impl(int mp, int n, int k, const double* U, int ldu, double* M,
                                   int ldm, const int* lo, const int* hi, const double* H,
                                   const double* dg) {
  const double* src = H ? H : M;  // the blocks of tril(H) (or M) are read where M's are written
  const double e[4][4] = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
  for (int jb = 0; jb < n; jb += 4) {
    int i = jb;
    // The diagonal block is factorised right after the first pass (which holds it), before the
    // passes of the rows below: its pivots' chain of divisions no longer waits for their sums.
    Pivots pv;
    if (((mp - i) >> 2) % 2 == 1 && mp - i >= 12) {
      // An odd number of row blocks (the quadrotor's 5 and 3): the first three in one pass (12 x 4
      // accumulators), so that the rest pair up below instead of leaving a 4-row pass.
      double* m0 = M + i + jb * ldm;
      const double* s0 = src + i + jb * ldm;
      V c0 = vload<V>(s0), c1 = vload<V>(s0 + ldm), c2 = vload<V>(s0 + 2 * ldm),
        c3 = vload<V>(s0 + 3 * ldm);
      V d0 = vload<V>(s0 + 4), d1 = vload<V>(s0 + 4 + ldm), d2 = vload<V>(s0 + 4 + 2 * ldm),
        d3 = vload<V>(s0 + 4 + 3 * ldm);
      V e0 = vload<V>(s0 + 8), e1 = vload<V>(s0 + 8 + ldm), e2 = vload<V>(s0 + 8 + 2 * ldm),
        e3 = vload<V>(s0 + 8 + 3 * ldm);
      if (dg) add_diag<V>(e, dg + jb, c0, c1, c2, c3);  // (i == jb)
      const int b = i >> 2;
      const int p0 = Sp ? std::max(std::min({lo[b], lo[b + 1], lo[b + 2]}), lo[jb >> 2]) : 0;
      const int p1 = Sp ? std::min(std::max({hi[b], hi[b + 1], hi[b + 2]}), hi[jb >> 2]) : k;
      const double* a = U + i + p0 * ldu;
      const double* bb = U + jb + p0 * ldu;
      for (int p = p0; p < p1; ++p, a += ldu, bb += ldu) {
        const V av = vload<V>(a), aw = vload<V>(a + 4), ax = vload<V>(a + 8);
        const double b0 = bb[0], b1 = bb[1], b2 = bb[2], b3 = bb[3];
        c0 += av * b0;
        d0 += aw * b0;
        e0 += ax * b0;
        c1 += av * b1;
        d1 += aw * b1;
        e1 += ax * b1;
        c2 += av * b2;
        d2 += aw * b2;
        e2 += ax * b2;
        c3 += av * b3;
        d3 += aw * b3;
        e3 += ax * b3;
      }
      a = M + i;
      bb = M + jb;
      for (int p = 0; p < jb; ++p, a += ldm, bb += ldm) {
        const V av = vload<V>(a), aw = vload<V>(a + 4), ax = vload<V>(a + 8);
        const double b0 = bb[0], b1 = bb[1], b2 = bb[2], b3 = bb[3];
        c0 -= av * b0;
        d0 -= aw * b0;
        e0 -= ax * b0;
        c1 -= av * b1;
        d1 -= aw * b1;
        e1 -= ax * b1;
        c2 -= av * b2;
        d2 -= aw * b2;
        e2 -= ax * b2;
        c3 -= av * b3;
        d3 -= aw * b3;
        e3 -= ax * b3;
      }
      vstore(m0, c0);
      vstore(m0 + ldm, c1);
      vstore(m0 + 2 * ldm, c2);
      vstore(m0 + 3 * ldm, c3);
      vstore(m0 + 4, d0);
      vstore(m0 + 4 + ldm, d1);
      vstore(m0 + 4 + 2 * ldm, d2);
      vstore(m0 + 4 + 3 * ldm, d3);
      vstore(m0 + 8, e0);
      vstore(m0 + 8 + ldm, e1);
      vstore(m0 + 8 + 2 * ldm, e2);
      vstore(m0 + 8 + 3 * ldm, e3);
      if (!panel_diag<V>(mp, n, jb, M, ldm, pv)) return false;
      i += 12;
    }
    // Two row blocks per pass share the broadcasts of the panel's rows (8 x 4 accumulators): the
    // union of their U ranges is summed (U is zero outside each, so the extra terms are 0).
    for (; i + 8 <= mp; i += 8) {
      double* m0 = M + i + jb * ldm;
      const double* s0 = src + i + jb * ldm;
      V c0 = vload<V>(s0), c1 = vload<V>(s0 + ldm), c2 = vload<V>(s0 + 2 * ldm),
        c3 = vload<V>(s0 + 3 * ldm);
      V d0 = vload<V>(s0 + 4), d1 = vload<V>(s0 + 4 + ldm), d2 = vload<V>(s0 + 4 + 2 * ldm),
        d3 = vload<V>(s0 + 4 + 3 * ldm);
      if (dg && i == jb) add_diag<V>(e, dg + jb, c0, c1, c2, c3);
      const int p0 = Sp ? std::max(std::min(lo[i >> 2], lo[(i >> 2) + 1]), lo[jb >> 2]) : 0;
      const int p1 = Sp ? std::min(std::max(hi[i >> 2], hi[(i >> 2) + 1]), hi[jb >> 2]) : k;
      const double* a = U + i + p0 * ldu;
      const double* b = U + jb + p0 * ldu;
      for (int p = p0; p < p1; ++p, a += ldu, b += ldu) {
        const V av = vload<V>(a), aw = vload<V>(a + 4);
        const double b0 = b[0], b1 = b[1], b2 = b[2], b3 = b[3];
        c0 += av * b0;
        c1 += av * b1;
        c2 += av * b2;
        c3 += av * b3;
        d0 += aw * b0;
        d1 += aw * b1;
        d2 += aw * b2;
        d3 += aw * b3;
      }
      a = M + i;
      b = M + jb;
      for (int p = 0; p < jb; ++p, a += ldm, b += ldm) {
        const V av = vload<V>(a), aw = vload<V>(a + 4);
        const double b0 = b[0], b1 = b[1], b2 = b[2], b3 = b[3];
        c0 -= av * b0;
        c1 -= av * b1;
        c2 -= av * b2;
        c3 -= av * b3;
        d0 -= aw * b0;
        d1 -= aw * b1;
        d2 -= aw * b2;
        d3 -= aw * b3;
      }
      vstore(m0, c0);
      vstore(m0 + ldm, c1);
      vstore(m0 + 2 * ldm, c2);
      vstore(m0 + 3 * ldm, c3);
      vstore(m0 + 4, d0);
      vstore(m0 + 4 + ldm, d1);
      vstore(m0 + 4 + 2 * ldm, d2);
      vstore(m0 + 4 + 3 * ldm, d3);
      if (i == jb && !panel_diag<V>(mp, n, jb, M, ldm, pv)) return false;
    }
    for (; i < mp; i += 4) {
      double* m0 = M + i + jb * ldm;
      const double* s0 = src + i + jb * ldm;
      V c0 = vload<V>(s0), c1 = vload<V>(s0 + ldm), c2 = vload<V>(s0 + 2 * ldm),
        c3 = vload<V>(s0 + 3 * ldm);
      if (dg && i == jb) add_diag<V>(e, dg + jb, c0, c1, c2, c3);
      const int p0 = Sp ? std::max(lo[i >> 2], lo[jb >> 2]) : 0;
      const int p1 = Sp ? std::min(hi[i >> 2], hi[jb >> 2]) : k;
      const double* a = U + i + p0 * ldu;
      const double* b = U + jb + p0 * ldu;
      for (int p = p0; p < p1; ++p, a += ldu, b += ldu) {
        const V av = vload<V>(a);
        c0 += av * b[0];
        c1 += av * b[1];
        c2 += av * b[2];
        c3 += av * b[3];
      }
      a = M + i;
      b = M + jb;
      for (int p = 0; p < jb; ++p, a += ldm, b += ldm) {
        const V av = vload<V>(a);
        c0 -= av * b[0];
        c1 -= av * b[1];
        c2 -= av * b[2];
        c3 -= av * b[3];
      }
      vstore(m0, c0);
      vstore(m0 + ldm, c1);
      vstore(m0 + 2 * ldm, c2);
      vstore(m0 + 3 * ldm, c3);
      if (i == jb && !panel_diag<V>(mp, n, jb, M, ldm, pv)) return false;
    }
    panel_below<V>(mp, jb, M, ldm, pv);
  }
  return true;
}

// ---- BLAS-2 pieces of the Riccati sweeps: 4-row vector blocks, scalar tails ------------------

// Up to this many inputs the sweeps split the input columns of L into the triangle (scalar) and
// the rest (one vectorised gemv), with a stack buffer of this size.
constexpr int kSmallNu = 16;

template <class V>
PCNMPC_INLINE double dot(int n, const double* a, const double* b) {
  V acc = {};
  int i = 0;
  for (; i + 4 <= n; i += 4) acc += vload<V>(a + i) * vload<V>(b + i);
  double s = hsum(acc);
  for (; i < n; ++i) s += a[i] * b[i];
  return s;
}
template <class V>
PCNMPC_INLINE void axpy(int n, double a, const double* x, double* y) {
  int i = 0;
  for (; i + 4 <= n; i += 4) vstore(y + i, vload<V>(y + i) + vload<V>(x + i) * a);
  for (; i < n; ++i) y[i] += a * x[i];
}

// y[0:m] += A x (Sub: -= A x), A m x n.
template <class V, bool Sub = false>
PCNMPC_INLINE void gemv_n(int m, int n, const double* A, int lda, const double* x, double* y) {
  int i = 0;
  for (; i + 8 <= m; i += 8) {
    V y0 = vload<V>(y + i), y1 = vload<V>(y + i + 4);
    const double* a = A + i;
    for (int j = 0; j < n; ++j, a += lda) {
      if (Sub) {
        y0 -= vload<V>(a) * x[j];
        y1 -= vload<V>(a + 4) * x[j];
      } else {
        y0 += vload<V>(a) * x[j];
        y1 += vload<V>(a + 4) * x[j];
      }
    }
    vstore(y + i, y0);
    vstore(y + i + 4, y1);
  }
  for (; i + 4 <= m; i += 4) {
    V y0 = vload<V>(y + i);
    const double* a = A + i;
    for (int j = 0; j < n; ++j, a += lda) {
      if (Sub)
        y0 -= vload<V>(a) * x[j];
      else
        y0 += vload<V>(a) * x[j];
    }
    vstore(y + i, y0);
  }
  for (; i < m; ++i) {
    double yi = y[i];
    for (int j = 0; j < n; ++j) {
      if (Sub)
        yi -= A[i + j * lda] * x[j];
      else
        yi += A[i + j * lda] * x[j];
    }
    y[i] = yi;
  }
}

// y[j] = (add ? y[j] : 0) + A[:, j]' x for j < n, A m x n.
template <class V>
PCNMPC_INLINE void gemv_t(int m, int n, const double* A, int lda, const double* x, double* y,
                          bool add) {
  int j = 0;
  for (; j + 4 <= n; j += 4) {
    const double* a0 = A + j * lda;
    const double *a1 = a0 + lda, *a2 = a1 + lda, *a3 = a2 + lda;
    V c0 = {}, c1 = {}, c2 = {}, c3 = {};
    int i = 0;
    for (; i + 4 <= m; i += 4) {
      const V xv = vload<V>(x + i);
      c0 += vload<V>(a0 + i) * xv;
      c1 += vload<V>(a1 + i) * xv;
      c2 += vload<V>(a2 + i) * xv;
      c3 += vload<V>(a3 + i) * xv;
    }
    if (i == m) {  // no tail: the four sums in one vector
      const V sv = hsum4(c0, c1, c2, c3);
      vstore(y + j, add ? vload<V>(y + j) + sv : sv);
      continue;
    }
    double s0 = hsum(c0), s1 = hsum(c1), s2 = hsum(c2), s3 = hsum(c3);
    for (; i < m; ++i) {
      s0 += a0[i] * x[i];
      s1 += a1[i] * x[i];
      s2 += a2[i] * x[i];
      s3 += a3[i] * x[i];
    }
    if (add) {
      y[j] += s0, y[j + 1] += s1, y[j + 2] += s2, y[j + 3] += s3;
    } else {
      y[j] = s0, y[j + 1] = s1, y[j + 2] = s2, y[j + 3] = s3;
    }
  }
  for (; j < n; ++j) {
    const double sj = dot<V>(m, A + j * lda, x);
    y[j] = add ? y[j] + sj : sj;
  }
}

// y[0:m] += A x + B w (A, B m x n with the same leading dimension): two gemv_n in one pass.
template <class V>
PCNMPC_INLINE void gemv_n2(int m, int n, const double* A, const double* B, int lda, const double* x,
                           const double* w, double* y) {
  int i = 0;
  // The two products in their own accumulators (two chains of n FMAs, not one of 2n; in the
  // backward sweep only B w waits for the previous node), added at the end.
  for (; i + 8 <= m; i += 8) {
    V y0 = vload<V>(y + i), y1 = vload<V>(y + i + 4), z0 = {}, z1 = {};
    const double *a = A + i, *b = B + i;
    for (int j = 0; j < n; ++j, a += lda, b += lda) {
      y0 += vload<V>(a) * x[j];
      y1 += vload<V>(a + 4) * x[j];
      z0 += vload<V>(b) * w[j];
      z1 += vload<V>(b + 4) * w[j];
    }
    vstore(y + i, y0 + z0);
    vstore(y + i + 4, y1 + z1);
  }
  for (; i + 4 <= m; i += 4) {
    V y0 = vload<V>(y + i), z0 = {};
    const double *a = A + i, *b = B + i;
    for (int j = 0; j < n; ++j, a += lda, b += lda) {
      y0 += vload<V>(a) * x[j];
      z0 += vload<V>(b) * w[j];
    }
    vstore(y + i, y0 + z0);
  }
  for (; i < m; ++i) {
    double yi = y[i];
    for (int j = 0; j < n; ++j) yi += A[i + j * lda] * x[j] + B[i + j * lda] * w[j];
    y[i] = yi;
  }
}

// The lanes r >= c of x, the others zero whatever they hold (a bit mask: NaN too): a column of a
// 4 x 4 lower triangle without the strict upper part.
alignas(32) constexpr long long kLanesFrom[4][4] = {
    {-1, -1, -1, -1}, {0, -1, -1, -1}, {0, 0, -1, -1}, {0, 0, 0, -1}};
PCNMPC_INLINE v4n lanes_from(v4n x, int c) {
  return (v4n)((v4i)x & *reinterpret_cast<const v4i*>(kLanesFrom[c]));
}
PCNMPC_INLINE v4p lanes_from(v4p x, int c) {
  const v2i* m = reinterpret_cast<const v2i*>(kLanesFrom[c]);
  return {(v2)((v2i)x.lo & m[0]), (v2)((v2i)x.hi & m[1])};
}

// y = L' x, L lower triangular n x n (strict upper part not read).
template <class V>
PCNMPC_INLINE void trmv_lt(int n, const double* L, int ld, const double* x, double* y) {
  int j = 0;
  for (; j + 4 <= n; j += 4) {
    const double* a0 = L + j * ld;
    const double *a1 = a0 + ld, *a2 = a1 + ld, *a3 = a2 + ld;
    // the 4 x 4 triangle on the diagonal as vectors, its strict upper part masked out
    const V xj = vload<V>(x + j);
    V c0 = vload<V>(a0 + j) * xj, c1 = lanes_from(vload<V>(a1 + j), 1) * xj;
    V c2 = lanes_from(vload<V>(a2 + j), 2) * xj, c3 = lanes_from(vload<V>(a3 + j), 3) * xj;
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int i = j + 4;
    for (; i + 4 <= n; i += 4) {
      const V xv = vload<V>(x + i);
      c0 += vload<V>(a0 + i) * xv;
      c1 += vload<V>(a1 + i) * xv;
      c2 += vload<V>(a2 + i) * xv;
      c3 += vload<V>(a3 + i) * xv;
    }
    if (i == n) {  // no tail: the four sums in one vector
      vstore(y + j, hsum4(c0, c1, c2, c3));
      continue;
    }
    s0 += hsum(c0), s1 += hsum(c1), s2 += hsum(c2), s3 += hsum(c3);
    for (; i < n; ++i) {
      s0 += a0[i] * x[i];
      s1 += a1[i] * x[i];
      s2 += a2[i] * x[i];
      s3 += a3[i] * x[i];
    }
    y[j] = s0, y[j + 1] = s1, y[j + 2] = s2, y[j + 3] = s3;
  }
  for (; j < n; ++j) y[j] = dot<V>(n - j, L + j + j * ld, x + j);
}

// y += L x, L lower triangular n x n (strict upper part not read).
template <class V>
PCNMPC_INLINE void trmv_ln_add(int n, const double* L, int ld, const double* x, double* y) {
  int i = 0;
  for (; i + 4 <= n; i += 4) {
    V acc = vload<V>(y + i);
    const double* a = L + i;
    for (int j = 0; j < i; ++j, a += ld) acc += vload<V>(a) * x[j];
    // the 4 x 4 triangle on the diagonal as vectors, its strict upper part masked out
    const double* d = L + i + i * ld;
    acc += vload<V>(d) * x[i];
    acc += lanes_from(vload<V>(d + ld), 1) * x[i + 1];
    acc += lanes_from(vload<V>(d + 2 * ld), 2) * x[i + 2];
    acc += lanes_from(vload<V>(d + 3 * ld), 3) * x[i + 3];
    vstore(y + i, acc);
  }
  if (i < n && n >= 4) {
    // The r = n - i rows left: the 4-row block ending at row n (in bounds, it overlaps the last
    // full one) summed over the columns left of row i as vectors, its last r lanes kept, then
    // the triangle of those rows in scalars.
    V acc = {};
    const double* a = L + (n - 4);
    for (int j = 0; j < i; ++j, a += ld) acc += vload<V>(a) * x[j];
    double lanes[4];
    vstore(lanes, acc);
    for (int t = i; t < n; ++t) {
      double s = lanes[t - (n - 4)];
      for (int j = i; j <= t; ++j) s += L[t + j * ld] * x[j];
      y[t] += s;
    }
    return;
  }
  for (; i < n; ++i) {
    double s = 0.0;
    for (int j = 0; j <= i; ++j) s += L[i + j * ld] * x[j];
    y[i] += s;
  }
}

// y += H x, H symmetric n x n given by its lower triangle (its strict upper part is not read).
template <class V>
PCNMPC_INLINE void symv_l(int n, const double* H, int ld, const double* x, double* y) {
  int j = 0;
  for (; j + 4 <= n; j += 4) {
    const double* a0 = H + j * ld;
    const double *a1 = a0 + ld, *a2 = a1 + ld, *a3 = a2 + ld;
    const double x0 = x[j], x1 = x[j + 1], x2 = x[j + 2], x3 = x[j + 3];
    // The diagonal 4 x 4 block as vectors (its strict upper part masked out, whatever it holds):
    // its columns times x into y[j:j+4], its strict lower part transposed into the sums c.
    const V xj = vload<V>(x + j);
    const V d0 = vload<V>(a0 + j), d1 = lanes_from(vload<V>(a1 + j), 1);
    const V d2 = lanes_from(vload<V>(a2 + j), 2), d3 = lanes_from(vload<V>(a3 + j), 3);
    const V yj = vload<V>(y + j) + d0 * x0 + d1 * x1 + d2 * x2 + d3 * x3;
    V c0 = lanes_from(d0, 1) * xj, c1 = lanes_from(d1, 2) * xj, c2 = lanes_from(d2, 3) * xj;
    V c3 = {};
    int i = j + 4;
    for (; i + 4 <= n; i += 4) {
      const V b0 = vload<V>(a0 + i), b1 = vload<V>(a1 + i), b2 = vload<V>(a2 + i);
      const V b3 = vload<V>(a3 + i);
      vstore(y + i, vload<V>(y + i) + b0 * x0 + b1 * x1 + b2 * x2 + b3 * x3);
      const V xi = vload<V>(x + i);
      c0 += b0 * xi;
      c1 += b1 * xi;
      c2 += b2 * xi;
      c3 += b3 * xi;
    }
    if (i == n) {  // no tail: the four sums in one vector
      vstore(y + j, yj + hsum4(c0, c1, c2, c3));
      continue;
    }
    double s0 = hsum(c0), s1 = hsum(c1), s2 = hsum(c2), s3 = hsum(c3);
    for (; i < n; ++i) {
      y[i] += a0[i] * x0 + a1[i] * x1 + a2[i] * x2 + a3[i] * x3;
      s0 += a0[i] * x[i];
      s1 += a1[i] * x[i];
      s2 += a2[i] * x[i];
      s3 += a3[i] * x[i];
    }
    vstore(y + j, yj);
    y[j] += s0, y[j + 1] += s1, y[j + 2] += s2, y[j + 3] += s3;
  }
  for (; j < n; ++j) {
    const double* a = H + j * ld;
    double sj = a[j] * x[j];
    for (int i = j + 1; i < n; ++i) {
      y[i] += a[i] * x[j];
      sj += a[i] * x[i];
    }
    y[j] += sj;
  }
}

// out (=|+=) H z [+ g] + BAt pi - [0; pim], H = [R S; S' Q] (lower triangles of R and Q): the
// stationarity of node k for z = [u; x].
template <class V>
PCNMPC_INLINE void stat_impl(int nu, int nx, int nx1, const double* R, const double* S,
                             const double* Q, const double* BAt, int ldb, const double* z,
                             const double* pi, const double* pim, const double* g, double* out,
                             bool acc) {
  const int nz = nu + nx;
  if (!acc) {
    for (int i = 0; i < nz; ++i) out[i] = g ? g[i] : 0.0;
  }
  symv_l<V>(nu, R, nu, z, out);
  if (S) {  // null: S = 0 (the controller's QPs have no cross terms)
    gemv_n<V>(nu, nx, S, nu, z + nu, out);
    gemv_t<V>(nu, nx, S, nu, z, out + nu, true);
  }
  symv_l<V>(nx, Q, nx, z + nu, out + nu);
  gemv_n<V>(nz, nx1, BAt, ldb, pi, out);
  if (pim)
    for (int i = nu; i < nz; ++i) out[i] -= pim[i - nu];
}

// out (=|+=) BAt' z [+ b] - xn: the dynamics residual of node k.
template <class V>
PCNMPC_INLINE void dyn_impl(int nz, int nx1, const double* BAt, int ldb, const double* z,
                            const double* b, const double* xn, double* out, bool acc) {
  if (!acc)
    for (int j = 0; j < nx1; ++j) out[j] = b[j];
  for (int j = 0; j < nx1; ++j) out[j] -= xn[j];
  gemv_t<V>(nz, nx1, BAt, ldb, z, out, true);
}

// Backward Riccati sweep of node k on h (nz): h += BAt (Lp Lp' req + p1), then the first nu
// columns of the forward substitution with L, leaving [lu; p] = [Luu^-1 h_u; h_x - Lxu lu] in h.
// BLp (null: not used) = BAt Lp (the factorisation's product, leading dim ldb): then h += BLp
// (Lp' req) + BAt p1 in one pass, without the product with the triangle Lp.
template <class V>
PCNMPC_INLINE void back_impl(int nz, int nu, const double* L, int ldl, double* h, int nx1,
                             const double* Lp, int ldp, const double* req, const double* p1,
                             const double* BAt, int ldb, double* t1, double* t2,
                             const double* BLp) {
  if (nx1 > 0) {
    trmv_lt<V>(nx1, Lp, ldp, req, t1);
    if (BLp) {
      gemv_n2<V>(nz, nx1, BLp, BAt, ldb, t1, p1, h);
    } else {
      for (int i = 0; i < nx1; ++i) t2[i] = p1[i];
      trmv_ln_add<V>(nx1, Lp, ldp, t1, t2);
      gemv_n<V>(nz, nx1, BAt, ldb, t2, h);
    }
  }
  if (nu > kSmallNu) {
    for (int j = 0; j < nu; ++j) {
      const double* c = L + j * ldl;
      h[j] /= c[j];
      axpy<V>(nz - j - 1, -h[j], c + j + 1, h + j + 1);
    }
    return;
  }
  // h_u = Luu^-1 h_u in the (small) triangle, then h_x -= Lxu h_u in one vectorised pass. The
  // reciprocals of the pivots do not depend on h: their divisions stay off the sweep's chain.
  for (int j = 0; j < nu; ++j) {
    const double* c = L + j * ldl;
    h[j] *= 1.0 / c[j];
    for (int i = j + 1; i < nu; ++i) h[i] -= h[j] * c[i];
  }
  gemv_n<V, true>(nz - nu, nu, L + nu, ldl, h, h + nu);
}

// dpi = Lp Lp' dxn + p1 (the forward sweep's multipliers).
template <class V>
PCNMPC_INLINE void duals_impl(int nx1, const double* Lp, int ldp, const double* dxn,
                              const double* p1, double* dpi, double* t1) {
  trmv_lt<V>(nx1, Lp, ldp, dxn, t1);
  for (int i = 0; i < nx1; ++i) dpi[i] = p1[i];
  trmv_ln_add<V>(nx1, Lp, ldp, t1, dpi);
}

// Forward sweep of node k: du = -Luu^-T (lu + Lxu' dx) from dz = [., dx] and h = [lu; .], then
// dx_{k+1} = BAt' dz + req and dpi = Lp Lp' dx_{k+1} + p1.
template <class V>
PCNMPC_INLINE void fwd_impl(int nz, int nu, const double* L, int ldl, const double* h, double* dz,
                            int nx1, const double* Lp, int ldp, const double* req, const double* p1,
                            const double* BAt, int ldb, double* dxn, double* dpi, double* t1) {
  if (nu > kSmallNu) {
    for (int j = nu - 1; j >= 0; --j) {
      const double* c = L + j * ldl;
      dz[j] = -(h[j] + dot<V>(nz - j - 1, c + j + 1, dz + j + 1)) / c[j];
    }
  } else {
    // t = Lxu' dx in one vectorised pass, then the back substitution in the (small) triangle.
    double t[kSmallNu];
    gemv_t<V>(nz - nu, nu, L + nu, ldl, dz + nu, t, false);
    for (int j = nu - 1; j >= 0; --j) {
      const double* c = L + j * ldl;
      double sj = h[j] + t[j];
      for (int i = j + 1; i < nu; ++i) sj += c[i] * dz[i];
      dz[j] = -sj * (1.0 / c[j]);  // (the division off the chain, as in back_impl)
    }
  }
  if (nx1 > 0) {
    for (int j = 0; j < nx1; ++j) dxn[j] = req[j];
    gemv_t<V>(nz, nx1, BAt, ldb, dz, dxn, true);
    if (!dpi) return;  // the predictor: only the primal step
    duals_impl<V>(nx1, Lp, ldp, dxn, p1, dpi, t1);
  }
}

// The largest a <= 1 with t + a dt >= 0 and lam + a dlam >= 0 (t > 0, lam >= 0; absent sides
// have dt = dlam = 0): branch-free, 4 entries at a time.
PCNMPC_INLINE v4n vsel_ratio(v4n x, v4n dx) {
  const v4n nd = -dx;
  const v4n one = {1.0, 1.0, 1.0, 1.0};
  return nd > 0.0 ? x / nd : one;
}
PCNMPC_INLINE v4n vmin(v4n a, v4n b) { return a < b ? a : b; }
PCNMPC_INLINE v4p vsel_ratio(v4p x, v4p dx) {
  const v2 one = {1.0, 1.0};
  const v2 nlo = -dx.lo, nhi = -dx.hi;
  return {nlo > 0.0 ? x.lo / nlo : one, nhi > 0.0 ? x.hi / nhi : one};
}
PCNMPC_INLINE v4p vmin(v4p a, v4p b) {
  return {a.lo < b.lo ? a.lo : b.lo, a.hi < b.hi ? a.hi : b.hi};
}
// Any lane negative (NaN lanes are not).
PCNMPC_INLINE bool any_neg(v4n x) {
  const v4i c = x < 0.0;
  return ((c[0] | c[1]) | (c[2] | c[3])) != 0;
}
PCNMPC_INLINE bool any_neg(v4p x) {
  const v2i c = (x.lo < 0.0) | (x.hi < 0.0);
  return (c[0] | c[1]) != 0;
}
PCNMPC_INLINE double hmin(v4n v) { return std::min(std::min(v[0], v[1]), std::min(v[2], v[3])); }
PCNMPC_INLINE double hmin(v4p v) {
  return std::min(std::min(v.lo[0], v.lo[1]), std::min(v.hi[0], v.hi[1]));
}
template <class V>
PCNMPC_INLINE V vbroadcast(double s) {
  const double b[4] = {s, s, s, s};
  return vload<V>(b);
}

// The ratios x / -dx are divided out only in the 4-blocks where a side would cross the boundary
// at (a hair more than) the shortest step found so far: a ratio below the current step a makes
// x + a (1 + 1e-12) dx negative whatever the rounding (its error is some 1e-16 a |dx|), so the
// blocks skipped hold no ratio below a, and the result is the minimum over all ratios exactly
// (the same value as dividing every entry, with one multiply-add per entry instead of a
// division in all but a few blocks).
template <class V>
PCNMPC_INLINE double step_impl(int n, const double* t, const double* dt, const double* l,
                               const double* dl) {
  double a = 1.0;
  V at = vbroadcast<V>(a * (1.0 + 1e-12));
  // The exact ratios of entries i0..i0+4b-1 (b 4-blocks) into a.
  auto divide = [&](int i0, int b) {
    for (int i = i0; i < i0 + 4 * b; i += 4)
      a = std::min(a, hmin(vmin(vsel_ratio(vload<V>(t + i), vload<V>(dt + i)),
                                vsel_ratio(vload<V>(l + i), vload<V>(dl + i)))));
    at = vbroadcast<V>(a * (1.0 + 1e-12));
  };
  int i = 0;
  // 16 entries per test (one horizontal test per four blocks), then single blocks.
  for (; i + 16 <= n; i += 16) {
    V v = vmin(vload<V>(t + i) + at * vload<V>(dt + i), vload<V>(l + i) + at * vload<V>(dl + i));
    for (int c = 4; c < 16; c += 4)
      v = vmin(v, vmin(vload<V>(t + i + c) + at * vload<V>(dt + i + c),
                       vload<V>(l + i + c) + at * vload<V>(dl + i + c)));
    if (any_neg(v)) divide(i, 4);
  }
  for (; i + 4 <= n; i += 4)
    if (any_neg(vmin(vload<V>(t + i) + at * vload<V>(dt + i),
                     vload<V>(l + i) + at * vload<V>(dl + i))))
      divide(i, 1);
  for (; i < n; ++i) {
    if (dt[i] < 0.0) a = std::min(a, -t[i] / dt[i]);
    if (dl[i] < 0.0) a = std::min(a, -l[i] / dl[i]);
  }
  return a;
}

// ---- element-wise work of the iteration over the stacked vectors (ocp_qp_kernels.hpp) --------

template <class V>
PCNMPC_INLINE V vmax(V a, V b);
template <>
PCNMPC_INLINE v4n vmax<v4n>(v4n a, v4n b) {
  return a > b ? a : b;
}
template <>
PCNMPC_INLINE v4p vmax<v4p>(v4p a, v4p b) {
  return {a.lo > b.lo ? a.lo : b.lo, a.hi > b.hi ? a.hi : b.hi};
}
PCNMPC_INLINE double hmax(v4n v) { return std::max(std::max(v[0], v[1]), std::max(v[2], v[3])); }
PCNMPC_INLINE double hmax(v4p v) {
  return std::max(std::max(v.lo[0], v.lo[1]), std::max(v.hi[0], v.hi[1]));
}
template <class V>
PCNMPC_INLINE V vabs(V x) {
  return vmax<V>(x, -x);
}

// x += a d; returns the sum of d * 0 (NaN iff d holds a NaN or an inf). The scan's sums are
// 0 or NaN in any order: two accumulators halve its chain of adds.
template <class V>
PCNMPC_INLINE double axpy_scan_impl(int n, double a, const double* d, double* x) {
  V acc0 = {}, acc1 = {};
  double sacc = 0.0;
  int i = 0;
  for (; i + 8 <= n; i += 8) {
    const V d0 = vload<V>(d + i), d1 = vload<V>(d + i + 4);
    acc0 += d0 * 0.0;
    acc1 += d1 * 0.0;
    vstore(x + i, vload<V>(x + i) + d0 * a);
    vstore(x + i + 4, vload<V>(x + i + 4) + d1 * a);
  }
  for (; i + 4 <= n; i += 4) {
    const V dv = vload<V>(d + i);
    acc0 += dv * 0.0;
    vstore(x + i, vload<V>(x + i) + dv * a);
  }
  for (; i < n; ++i) {
    sacc += d[i] * 0.0;
    x[i] += a * d[i];
  }
  return hsum(acc0 + acc1) + sacc;
}

// The sum of x * 0 (four accumulators: see axpy_scan_impl).
template <class V>
PCNMPC_INLINE double scan_impl(int n, const double* x) {
  V a0 = {}, a1 = {}, a2 = {}, a3 = {};
  double sacc = 0.0;
  int i = 0;
  for (; i + 16 <= n; i += 16) {
    a0 += vload<V>(x + i) * 0.0;
    a1 += vload<V>(x + i + 4) * 0.0;
    a2 += vload<V>(x + i + 8) * 0.0;
    a3 += vload<V>(x + i + 12) * 0.0;
  }
  for (; i + 4 <= n; i += 4) a0 += vload<V>(x + i) * 0.0;
  for (; i < n; ++i) sacc += x[i] * 0.0;
  return hsum((a0 + a1) + (a2 + a3)) + sacc;
}

// The step of one block of the inequalities, l + a dl and t + a dt, floored at 1e-300 on the
// present sides (m = 1) and at 0 on the absent ones: update_ineq and comp_after share it, so that
// comp_after predicts update_ineq's products to the bit.
template <class V>
PCNMPC_INLINE void stepped(const double* l, const double* dl, const double* t, const double* dt,
                           const double* m, double a, V& lv, V& tv) {
  const V mv = vload<V>(m) * vbroadcast<V>(1e-300);
  lv = vmax<V>(vload<V>(l) + vload<V>(dl) * a, mv);
  tv = vmax<V>(vload<V>(t) + vload<V>(dt) * a, mv);
}
PCNMPC_INLINE void stepped1(double l, double dl, double t, double dt, double m, double a,
                            double& lv, double& tv) {
  const double mv = 1e-300 * m;
  lv = std::max(l + a * dl, mv);
  tv = std::max(t + a * dt, mv);
}

// The step on the inequalities and the quantities of the next iteration that follow from the new
// l, t alone: l = max(l + a dl, 1e-300 m), t likewise; tinv = 1 / t, W = l tinv, rc = l t;
// out = [max l t, sum l t, max l].
template <class V>
PCNMPC_INLINE void update_ineq_impl(int n, double a, const double* dl, const double* dt,
                                    const double* m, double* l, double* t, double* tinv,
                                    double* W, double* rc, double* out) {
  V vmx = {}, vsum = {}, vlm = {};
  const V one = vbroadcast<V>(1.0);
  int i = 0;
  for (; i + 4 <= n; i += 4) {
    V lv, tv;
    stepped<V>(l + i, dl + i, t + i, dt + i, m + i, a, lv, tv);
    const V ti = one / tv, p = lv * tv;
    vstore(l + i, lv);
    vstore(t + i, tv);
    vstore(tinv + i, ti);
    vstore(W + i, lv * ti);
    vstore(rc + i, p);
    vmx = vmax<V>(vmx, p);
    vsum += p;
    vlm = vmax<V>(vlm, lv);
  }
  double mx = hmax(vmx), sum = hsum(vsum), lm = hmax(vlm);
  for (; i < n; ++i) {
    double lv, tv;
    stepped1(l[i], dl[i], t[i], dt[i], m[i], a, lv, tv);
    l[i] = lv;
    t[i] = tv;
    tinv[i] = 1.0 / tv;
    W[i] = lv * tinv[i];
    rc[i] = lv * tv;
    mx = std::max(mx, rc[i]);
    sum += rc[i];
    lm = std::max(lm, lv);
  }
  out[0] = mx;
  out[1] = sum;
  out[2] = lm;
}

// update_ineq's max(l t) alone (its step, two accumulators: a max is exact in any order).
template <class V>
PCNMPC_INLINE double comp_after_impl(int n, double a, const double* dl, const double* dt,
                                     const double* m, const double* l, const double* t) {
  V mx0 = {}, mx1 = {};
  int i = 0;
  auto prod = [&](int j) {
    V lv, tv;
    stepped<V>(l + j, dl + j, t + j, dt + j, m + j, a, lv, tv);
    return lv * tv;
  };
  for (; i + 8 <= n; i += 8) {
    mx0 = vmax<V>(mx0, prod(i));
    mx1 = vmax<V>(mx1, prod(i + 4));
  }
  for (; i + 4 <= n; i += 4) mx0 = vmax<V>(mx0, prod(i));
  double mx = hmax(vmax<V>(mx0, mx1));
  for (; i < n; ++i) {
    double lv, tv;
    stepped1(l[i], dl[i], t[i], dt[i], m[i], a, lv, tv);
    mx = std::max(mx, lv * tv);
  }
  return mx;
}

// tinv = 1 / t, W = l tinv, rc = l t; out as update_ineq (the same without a step).
template <class V>
PCNMPC_INLINE void ineq_state_impl(int n, const double* l, const double* t, double* tinv,
                                   double* W, double* rc, double* out) {
  V vmx = {}, vsum = {}, vlm = {};
  const V one = vbroadcast<V>(1.0);
  int i = 0;
  for (; i + 4 <= n; i += 4) {
    const V lv = vload<V>(l + i), tv = vload<V>(t + i);
    const V ti = one / tv, p = lv * tv;
    vstore(tinv + i, ti);
    vstore(W + i, lv * ti);
    vstore(rc + i, p);
    vmx = vmax<V>(vmx, p);
    vsum += p;
    vlm = vmax<V>(vlm, vabs<V>(lv));
  }
  double mx = hmax(vmx), sum = hsum(vsum), lm = hmax(vlm);
  for (; i < n; ++i) {
    tinv[i] = 1.0 / t[i];
    W[i] = l[i] * tinv[i];
    rc[i] = l[i] * t[i];
    mx = std::max(mx, rc[i]);
    sum += rc[i];
    lm = std::max(lm, std::abs(l[i]));
  }
  out[0] = mx;
  out[1] = sum;
  out[2] = lm;
}

// out = s (rc + l r) tinv (s = +-1): the Newton step's rho (s = 1, r the primal residual) and
// dlam (s = -1, r = dt).
template <class V>
PCNMPC_INLINE void scaled_comp_impl(int n, double s, const double* rc, const double* l,
                                    const double* r, const double* tinv, double* out) {
  int i = 0;
  for (; i + 4 <= n; i += 4)
    vstore(out + i, (vload<V>(rc + i) + vload<V>(l + i) * vload<V>(r + i)) *
                        (vload<V>(tinv + i) * s));
  for (; i < n; ++i) out[i] = (rc[i] + l[i] * r[i]) * (tinv[i] * s);
}

// sum (l + a dl)(t + a dt): the complementarity after a step of length a (times the count).
template <class V>
PCNMPC_INLINE double mu_after_impl(int n, double a, const double* l, const double* t,
                                   const double* dl, const double* dt) {
  V acc = {};
  double sacc = 0.0;
  int i = 0;
  for (; i + 4 <= n; i += 4)
    acc += (vload<V>(l + i) + vload<V>(dl + i) * a) * (vload<V>(t + i) + vload<V>(dt + i) * a);
  for (; i < n; ++i) sacc += (l[i] + a * dl[i]) * (t[i] + a * dt[i]);
  return hsum(acc) + sacc;
}

// rc += dl dt - target m: the corrector's complementarity from the predictor's (rc = l t).
template <class V>
PCNMPC_INLINE void corrector_impl(int n, double target, const double* dl, const double* dt,
                                  const double* m, double* rc) {
  int i = 0;
  for (; i + 4 <= n; i += 4)
    vstore(rc + i, vload<V>(rc + i) + vload<V>(dl + i) * vload<V>(dt + i) -
                       vload<V>(m + i) * target);
  for (; i < n; ++i) rc[i] = rc[i] + dl[i] * dt[i] - target * m[i];
}

// max |x| (0 for n = 0).
template <class V>
PCNMPC_INLINE double amax_impl(int n, const double* x) {
  V acc = {};
  double m = 0.0;
  int i = 0;
  for (; i + 4 <= n; i += 4) acc = vmax<V>(acc, vabs<V>(vload<V>(x + i)));
  for (; i < n; ++i) m = std::max(m, std::abs(x[i]));
  return std::max(m, hmax(acc));
}

// ---- data copies of the solver's setup, with the NaN/inf scan folded in -----------------------

// The 4 x 4 transpose in registers: r_c holds rows i..i+3 of column c, c_r row r of columns 0..3.
PCNMPC_INLINE void transpose4(v4n r0, v4n r1, v4n r2, v4n r3, v4n& c0, v4n& c1, v4n& c2,
                              v4n& c3) {
  const v4n t0 = PCNMPC_SHUF4(r0, r1, 0, 4, 2, 6);
  const v4n t1 = PCNMPC_SHUF4(r0, r1, 1, 5, 3, 7);
  const v4n t2 = PCNMPC_SHUF4(r2, r3, 0, 4, 2, 6);
  const v4n t3 = PCNMPC_SHUF4(r2, r3, 1, 5, 3, 7);
  c0 = PCNMPC_SHUF4(t0, t2, 0, 1, 4, 5);
  c1 = PCNMPC_SHUF4(t1, t3, 0, 1, 4, 5);
  c2 = PCNMPC_SHUF4(t0, t2, 2, 3, 6, 7);
  c3 = PCNMPC_SHUF4(t1, t3, 2, 3, 6, 7);
}
PCNMPC_INLINE void transpose4(v4p r0, v4p r1, v4p r2, v4p r3, v4p& c0, v4p& c1, v4p& c2,
                              v4p& c3) {
  c0 = {PCNMPC_SHUF2(r0.lo, r1.lo, 0, 2), PCNMPC_SHUF2(r2.lo, r3.lo, 0, 2)};
  c1 = {PCNMPC_SHUF2(r0.lo, r1.lo, 1, 3), PCNMPC_SHUF2(r2.lo, r3.lo, 1, 3)};
  c2 = {PCNMPC_SHUF2(r0.hi, r1.hi, 0, 2), PCNMPC_SHUF2(r2.hi, r3.hi, 0, 2)};
  c3 = {PCNMPC_SHUF2(r0.hi, r1.hi, 1, 3), PCNMPC_SHUF2(r2.hi, r3.hi, 1, 3)};
}

// B = A' (A m x n, B n x m); returns the sum of A * 0: 0, or NaN when A holds a NaN or an inf
// (the input scan rides on the copy's loads).
template <class V>
PCNMPC_INLINE double transpose_impl(int m, int n, const double* A, int lda, double* B, int ldb) {
  V acc = {};
  double sacc = 0.0;
  int i = 0;
  for (; i + 4 <= m; i += 4) {
    int j = 0;
    for (; j + 4 <= n; j += 4) {
      const double* a = A + i + j * lda;
      const V r0 = vload<V>(a), r1 = vload<V>(a + lda), r2 = vload<V>(a + 2 * lda),
              r3 = vload<V>(a + 3 * lda);
      acc += (r0 + r1 + r2 + r3) * 0.0;
      V c0, c1, c2, c3;
      transpose4(r0, r1, r2, r3, c0, c1, c2, c3);
      double* b = B + j + i * ldb;
      vstore(b, c0);
      vstore(b + ldb, c1);
      vstore(b + 2 * ldb, c2);
      vstore(b + 3 * ldb, c3);
    }
    for (; j < n; ++j) {
      const double* a = A + i + j * lda;
      const V r = vload<V>(a);
      acc += r * 0.0;
      B[j + i * ldb] = a[0];
      B[j + (i + 1) * ldb] = a[1];
      B[j + (i + 2) * ldb] = a[2];
      B[j + (i + 3) * ldb] = a[3];
    }
  }
  for (; i < m; ++i)
    for (int j = 0; j < n; ++j) {
      const double a = A[i + j * lda];
      sacc += a * 0.0;
      B[j + i * ldb] = a;
    }
  return hsum(acc) + sacc;
}

// B = A (m x n); returns the sum of A * 0 (see transpose_impl). Two columns at a time, each
// with two accumulators: the scan's chain of adds would otherwise set the copy's pace.
template <class V>
PCNMPC_INLINE double copy_impl(int m, int n, const double* A, int lda, double* B, int ldb) {
  V a0 = {}, a1 = {}, a2 = {}, a3 = {};
  double sacc = 0.0;
  int j = 0;
  for (; j + 2 <= n; j += 2) {
    const double* a = A + j * lda;
    const double* c = a + lda;
    double* b = B + j * ldb;
    double* d = b + ldb;
    int i = 0;
    for (; i + 8 <= m; i += 8) {
      const V r0 = vload<V>(a + i), r1 = vload<V>(a + i + 4);
      const V r2 = vload<V>(c + i), r3 = vload<V>(c + i + 4);
      a0 += r0 * 0.0;
      a1 += r1 * 0.0;
      a2 += r2 * 0.0;
      a3 += r3 * 0.0;
      vstore(b + i, r0);
      vstore(b + i + 4, r1);
      vstore(d + i, r2);
      vstore(d + i + 4, r3);
    }
    for (; i + 4 <= m; i += 4) {
      const V r0 = vload<V>(a + i), r2 = vload<V>(c + i);
      a0 += r0 * 0.0;
      a2 += r2 * 0.0;
      vstore(b + i, r0);
      vstore(d + i, r2);
    }
    for (; i < m; ++i) {
      sacc += a[i] * 0.0 + c[i] * 0.0;
      b[i] = a[i];
      d[i] = c[i];
    }
  }
  for (; j < n; ++j) {
    const double* a = A + j * lda;
    double* b = B + j * ldb;
    int i = 0;
    for (; i + 8 <= m; i += 8) {
      const V r0 = vload<V>(a + i), r1 = vload<V>(a + i + 4);
      a0 += r0 * 0.0;
      a1 += r1 * 0.0;
      vstore(b + i, r0);
      vstore(b + i + 4, r1);
    }
    for (; i + 4 <= m; i += 4) {
      const V r = vload<V>(a + i);
      a0 += r * 0.0;
      vstore(b + i, r);
    }
    for (; i < m; ++i) {
      sacc += a[i] * 0.0;
      b[i] = a[i];
    }
  }
  return hsum((a0 + a1) + (a2 + a3)) + sacc;
}

// B = A on and below the diagonal 4 x 4 blocks of the first n columns (mp rows, leading dim ld).
template <class V>
PCNMPC_INLINE void copy_tril_impl(int mp, int n, const double* A, double* B, int ld) {
  for (int j = 0; j < n; ++j) {
    const int i0 = j & ~3;
    for (int i = i0; i < mp; i += 4) vstore(B + i + j * ld, vload<V>(A + i + j * ld));
  }
}

#define PCNMPC_QP_KERNELS(SUFFIX, ATTR, V)                                                        \
  ATTR void syrk_add_##SUFFIX(int mp, int n, int k, const double* U, int ldu, double* M, int ldm, \
                              const int* lo, const int* hi) {                                     \
    if (lo)                                                                                       \
      syrk_impl<V, false, true>(mp, n, k, U, ldu, M, ldm, lo, hi);                                \
    else                                                                                          \
      syrk_impl<V, false>(mp, n, k, U, ldu, M, ldm);                                              \
  }                                                                                               \
  ATTR void trmm_##SUFFIX(int mp, int m, const double* X, int ldx, const double* L, int ldl,      \
                          double* Y, int ldy, const int* ext) {                                   \
    if (ext)                                                                                      \
      trmm_impl<V, true>(mp, m, X, ldx, L, ldl, Y, ldy, ext);                                     \
    else                                                                                          \
      trmm_impl<V, false>(mp, m, X, ldx, L, ldl, Y, ldy, nullptr);                                \
  }                                                                                               \
  ATTR bool potrf_##SUFFIX(int mp, int n, double* M, int ldm) {                                   \
    return potrf_impl<V>(mp, n, M, ldm);                                                          \
  }                                                                                               \
  ATTR bool syrk_potrf_##SUFFIX(int mp, int n, int k, const double* U, int ldu, double* M,        \
                                int ldm, const int* lo, const int* hi, const double* H,           \
                                const double* dg) {                                               \
    if (lo) return syrk_potrf_impl<V, true>(mp, n, k, U, ldu, M, ldm, lo, hi, H, dg);             \
    return syrk_potrf_impl<V, false>(mp, n, k, U, ldu, M, ldm, nullptr, nullptr, H, dg);          \
  }                                                                                               \
  ATTR double step_##SUFFIX(int n, const double* t, const double* dt, const double* l,            \
                            const double* dl) {                                                   \
    return step_impl<V>(n, t, dt, l, dl);                                                         \
  }                                                                                               \
  ATTR void stat_##SUFFIX(int nu, int nx, int nx1, const double* R, const double* S,              \
                          const double* Q, const double* BAt, int ldb, const double* z,           \
                          const double* pi, const double* pim, const double* g, double* out,      \
                          bool acc) {                                                             \
    stat_impl<V>(nu, nx, nx1, R, S, Q, BAt, ldb, z, pi, pim, g, out, acc);                        \
  }                                                                                               \
  ATTR void dyn_##SUFFIX(int nz, int nx1, const double* BAt, int ldb, const double* z,            \
                         const double* b, const double* xn, double* out, bool acc) {              \
    dyn_impl<V>(nz, nx1, BAt, ldb, z, b, xn, out, acc);                                           \
  }                                                                                               \
  ATTR double transpose_##SUFFIX(int m, int n, const double* A, int lda, double* B, int ldb) {    \
    return transpose_impl<V>(m, n, A, lda, B, ldb);                                               \
  }                                                                                               \
  ATTR double copy_##SUFFIX(int m, int n, const double* A, int lda, double* B, int ldb) {         \
    return copy_impl<V>(m, n, A, lda, B, ldb);                                                    \
  }                                                                                               \
  ATTR void copy_tril_##SUFFIX(int mp, int n, const double* A, double* B, int ld) {              \
    copy_tril_impl<V>(mp, n, A, B, ld);                                                           \
  }                                                                                               \
  ATTR void gemv_n_##SUFFIX(int m, int n, const double* A, int lda, const double* x, double* y) { \
    gemv_n<V>(m, n, A, lda, x, y);                                                                \
  }                                                                                               \
  ATTR void gemv_t_##SUFFIX(int m, int n, const double* A, int lda, const double* x, double* y) { \
    gemv_t<V>(m, n, A, lda, x, y, false);                                                         \
  }                                                                                               \
  ATTR void back_##SUFFIX(int nz, int nu, const double* L, int ldl, double* h, int nx1,           \
                          const double* Lp, int ldp, const double* req, const double* p1,         \
                          const double* BAt, int ldb, double* t1, double* t2,                     \
                          const double* BLp) {                                                    \
    back_impl<V>(nz, nu, L, ldl, h, nx1, Lp, ldp, req, p1, BAt, ldb, t1, t2, BLp);                \
  }                                                                                               \
  ATTR void fwd_##SUFFIX(int nz, int nu, const double* L, int ldl, const double* h, double* dz,   \
                         int nx1, const double* Lp, int ldp, const double* req, const double* p1, \
                         const double* BAt, int ldb, double* dxn, double* dpi, double* t1) {      \
    fwd_impl<V>(nz, nu, L, ldl, h, dz, nx1, Lp, ldp, req, p1, BAt, ldb, dxn, dpi, t1);            \
  }                                                                                               \
  ATTR void duals_##SUFFIX(int nx1, const double* Lp, int ldp, const double* dxn,                 \
                           const double* p1, double* dpi, double* t1) {                           \
    duals_impl<V>(nx1, Lp, ldp, dxn, p1, dpi, t1);                                                \
  }

PCNMPC_QP_KERNELS(generic, , v4p)
#ifdef PCNMPC_QP_SIMD
PCNMPC_QP_KERNELS(avx2, __attribute__((target("avx2,fma"))), v4n)
#endif
#undef PCNMPC_QP_KERNELS

// Fixed-size sets: the same kernels with one node shape (nu, nx, nx1) as compile-time constants,
// so that the loops unroll; syrk's k (nx1 + ng) stays a run-time size. Any other call (other
// sizes or leading dimensions) takes the run-time-size path.
#define PCNMPC_QP_FIXED(SUFFIX, ATTR, V)                                                          \
  template <int NU, int NX, int NX1>                                                              \
  struct Fixed_##SUFFIX {                                                                         \
    static constexpr int NZ = NU + NX, NP = pad4(NZ);                                             \
    ATTR static void syrk_add(int mp, int n, int k, const double* U, int ldu, double* M,          \
                              int ldm, const int* lo, const int* hi) {                            \
      const bool fixed = mp == NP && n == NZ && ldu == NP && ldm == NP;                           \
      if (fixed && lo)                                                                            \
        syrk_impl<V, false, true>(NP, NZ, k, U, NP, M, NP, lo, hi);                               \
      else if (fixed)                                                                             \
        syrk_impl<V, false>(NP, NZ, k, U, NP, M, NP);                                             \
      else if (lo)                                                                                \
        syrk_impl<V, false, true>(mp, n, k, U, ldu, M, ldm, lo, hi);                              \
      else                                                                                        \
        syrk_impl<V, false>(mp, n, k, U, ldu, M, ldm);                                            \
    }                                                                                             \
    ATTR static void trmm(int mp, int m, const double* X, int ldx, const double* L, int ldl,      \
                          double* Y, int ldy, const int* ext) {                                   \
      const bool fixed = mp == NP && m == NX1 && ldx == NP && ldy == NP;                          \
      if (fixed && ext)                                                                           \
        trmm_impl<V, true>(NP, NX1, X, NP, L, ldl, Y, NP, ext);                                   \
      else if (fixed)                                                                             \
        trmm_cols_impl<V, NP / 4>(NX1, X, NP, L, ldl, Y, NP);                                     \
      else if (ext)                                                                               \
        trmm_impl<V, true>(mp, m, X, ldx, L, ldl, Y, ldy, ext);                                   \
      else                                                                                        \
        trmm_impl<V, false>(mp, m, X, ldx, L, ldl, Y, ldy, nullptr);                              \
    }                                                                                             \
    ATTR static bool potrf(int mp, int n, double* M, int ldm) {                                   \
      if (mp == NP && n == NZ && ldm == NP) return potrf_impl<V>(NP, NZ, M, NP);                  \
      return potrf_impl<V>(mp, n, M, ldm);                                                        \
    }                                                                                             \
    ATTR static bool syrk_potrf(int mp, int n, int k, const double* U, int ldu, double* M,        \
                                int ldm, const int* lo, const int* hi, const double* H,           \
                                const double* dg) {                                               \
      const bool fixed = mp == NP && n == NZ && ldu == NP && ldm == NP;                           \
      if (fixed && lo) return syrk_potrf_impl<V, true>(NP, NZ, k, U, NP, M, NP, lo, hi, H, dg);   \
      if (fixed)                                                                                  \
        return syrk_potrf_impl<V, false>(NP, NZ, k, U, NP, M, NP, nullptr, nullptr, H, dg);       \
      if (lo) return syrk_potrf_impl<V, true>(mp, n, k, U, ldu, M, ldm, lo, hi, H, dg);           \
      return syrk_potrf_impl<V, false>(mp, n, k, U, ldu, M, ldm, nullptr, nullptr, H, dg);        \
    }                                                                                             \
    ATTR static void stat(int nu, int nx, int nx1, const double* R, const double* S,              \
                          const double* Q, const double* BAt, int ldb, const double* z,           \
                          const double* pi, const double* pim, const double* g, double* out,      \
                          bool acc) {                                                             \
      if (nu == NU && nx == NX && nx1 == NX1 && ldb == NP)                                        \
        stat_impl<V>(NU, NX, NX1, R, S, Q, BAt, NP, z, pi, pim, g, out, acc);                     \
      else if (nu == NU && nx == NX && nx1 == 0) /* the objective's H z */                        \
        stat_impl<V>(NU, NX, 0, R, S, Q, BAt, ldb, z, pi, pim, g, out, acc);                      \
      else                                                                                        \
        stat_impl<V>(nu, nx, nx1, R, S, Q, BAt, ldb, z, pi, pim, g, out, acc);                    \
    }                                                                                             \
    ATTR static void dyn(int nz, int nx1, const double* BAt, int ldb, const double* z,            \
                         const double* b, const double* xn, double* out, bool acc) {              \
      if (nz == NZ && nx1 == NX1 && ldb == NP)                                                    \
        dyn_impl<V>(NZ, NX1, BAt, NP, z, b, xn, out, acc);                                        \
      else                                                                                        \
        dyn_impl<V>(nz, nx1, BAt, ldb, z, b, xn, out, acc);                                       \
    }                                                                                             \
    ATTR static void back(int nz, int nu, const double* L, int ldl, double* h, int nx1,           \
                          const double* Lp, int ldp, const double* req, const double* p1,         \
                          const double* BAt, int ldb, double* t1, double* t2,                     \
                          const double* BLp) {                                                    \
      if (nz == NZ && nu == NU && ldl == NP && nx1 == NX1 && ldb == NP)                           \
        back_impl<V>(NZ, NU, L, NP, h, NX1, Lp, ldp, req, p1, BAt, NP, t1, t2, BLp);              \
      else                                                                                        \
        back_impl<V>(nz, nu, L, ldl, h, nx1, Lp, ldp, req, p1, BAt, ldb, t1, t2, BLp);            \
    }                                                                                             \
    ATTR static void fwd(int nz, int nu, const double* L, int ldl, const double* h, double* dz,   \
                         int nx1, const double* Lp, int ldp, const double* req,                   \
                         const double* p1, const double* BAt, int ldb, double* dxn, double* dpi,  \
                         double* t1) {                                                            \
      if (nz == NZ && nu == NU && ldl == NP && nx1 == NX1 && ldb == NP)                           \
        fwd_impl<V>(NZ, NU, L, NP, h, dz, NX1, Lp, ldp, req, p1, BAt, NP, dxn, dpi, t1);          \
      else                                                                                        \
        fwd_impl<V>(nz, nu, L, ldl, h, dz, nx1, Lp, ldp, req, p1, BAt, ldb, dxn, dpi, t1);        \
    }                                                                                             \
    ATTR static void duals(int nx1, const double* Lp, int ldp, const double* dxn,                 \
                           const double* p1, double* dpi, double* t1) {                           \
      if (nx1 == NX1)                                                                             \
        duals_impl<V>(NX1, Lp, ldp, dxn, p1, dpi, t1);                                            \
      else                                                                                        \
        duals_impl<V>(nx1, Lp, ldp, dxn, p1, dpi, t1);                                            \
    }                                                                                             \
    ATTR static double step(int n, const double* t, const double* dt, const double* l,            \
                            const double* dl) {                                                   \
      return step_impl<V>(n, t, dt, l, dl);                                                       \
    }                                                                                             \
    /* The setup's copies of A, B (into BAt), Q, R, q and b on their fixed sizes. */              \
    ATTR static double transpose(int m, int n, const double* A, int lda, double* B, int ldb) {  \
      if (m == NX1 && n == NX && lda == NX1 && ldb == NP)                                         \
        return transpose_impl<V>(NX1, NX, A, NX1, B, NP);                                         \
      if (m == NX1 && n == NU && lda == NX1 && ldb == NP)                                         \
        return transpose_impl<V>(NX1, NU, A, NX1, B, NP);                                         \
      return transpose_impl<V>(m, n, A, lda, B, ldb);                                             \
    }                                                                                             \
    ATTR static double copy(int m, int n, const double* A, int lda, double* B, int ldb) {       \
      if (m == NX && n == NX && lda == NX && ldb == NP)                                           \
        return copy_impl<V>(NX, NX, A, NX, B, NP);                                                \
      if (m == NU && n == NU && lda == NU && ldb == NP)                                           \
        return copy_impl<V>(NU, NU, A, NU, B, NP);                                                \
      if (n == 1 && m == NX) return copy_impl<V>(NX, 1, A, NX, B, NX);                            \
      if (n == 1 && m == NU) return copy_impl<V>(NU, 1, A, NU, B, NU);                            \
      return copy_impl<V>(m, n, A, lda, B, ldb);                                                  \
    }                                                                                             \
    ATTR static void copy_tril(int mp, int n, const double* A, double* B, int ld) {              \
      if (mp == NP && n == NZ && ld == NP)                                                        \
        copy_tril_impl<V>(NP, NZ, A, B, NP);                                                      \
      else                                                                                        \
        copy_tril_impl<V>(mp, n, A, B, ld);                                                       \
    }                                                                                             \
    ATTR static void gemv_n_k(int m, int n, const double* A, int lda, const double* x,          \
                              double* y) {                                                        \
      if (m == NZ && lda == NZ)                                                                   \
        gemv_n<V>(NZ, n, A, NZ, x, y);                                                            \
      else                                                                                        \
        gemv_n<V>(m, n, A, lda, x, y);                                                            \
    }                                                                                             \
    ATTR static void gemv_t_k(int m, int n, const double* A, int lda, const double* x,          \
                              double* y) {                                                        \
      if (m == NZ && lda == NZ)                                                                   \
        gemv_t<V>(NZ, n, A, NZ, x, y, false);                                                     \
      else                                                                                        \
        gemv_t<V>(m, n, A, lda, x, y, false);                                                     \
    }                                                                                             \
    static const DenseKernels& set(const char* name) {                                            \
      static const DenseKernels k{syrk_add, trmm,       potrf,     stat, dyn,                     \
                                  back,     fwd,        duals,     step,                          \
                                  syrk_potrf,                                                     \
                                  transpose, copy,      copy_tril, gemv_n_k,                      \
                                  gemv_t_k,  name};                                               \
      return k;                                                                                   \
    }                                                                                             \
  };

PCNMPC_QP_FIXED(generic, , v4p)
#ifdef PCNMPC_QP_SIMD
PCNMPC_QP_FIXED(avx2, __attribute__((target("avx2,fma"))), v4n)
#endif
#undef PCNMPC_QP_FIXED

#define PCNMPC_QP_VECTOR(SUFFIX, ATTR, V)                                                         \
  ATTR double axpy_scan_##SUFFIX(int n, double a, const double* d, double* x) {                  \
    return axpy_scan_impl<V>(n, a, d, x);                                                         \
  }                                                                                               \
  ATTR double comp_after_##SUFFIX(int n, double a, const double* dl, const double* dt,            \
                                  const double* m, const double* l, const double* t) {            \
    return comp_after_impl<V>(n, a, dl, dt, m, l, t);                                             \
  }                                                                                               \
  ATTR double scan_##SUFFIX(int n, const double* x) { return scan_impl<V>(n, x); }              \
  ATTR void update_ineq_##SUFFIX(int n, double a, const double* dl, const double* dt,            \
                                 const double* m, double* l, double* t, double* tinv, double* W,  \
                                 double* rc, double* out) {                                       \
    update_ineq_impl<V>(n, a, dl, dt, m, l, t, tinv, W, rc, out);                                 \
  }                                                                                               \
  ATTR void ineq_state_##SUFFIX(int n, const double* l, const double* t, double* tinv,           \
                                double* W, double* rc, double* out) {                             \
    ineq_state_impl<V>(n, l, t, tinv, W, rc, out);                                                \
  }                                                                                               \
  ATTR void scaled_comp_##SUFFIX(int n, double s, const double* rc, const double* l,             \
                                 const double* r, const double* tinv, double* out) {              \
    scaled_comp_impl<V>(n, s, rc, l, r, tinv, out);                                               \
  }                                                                                               \
  ATTR double mu_after_##SUFFIX(int n, double a, const double* l, const double* t,               \
                                const double* dl, const double* dt) {                             \
    return mu_after_impl<V>(n, a, l, t, dl, dt);                                                  \
  }                                                                                               \
  ATTR void corrector_##SUFFIX(int n, double target, const double* dl, const double* dt,         \
                               const double* m, double* rc) {                                     \
    corrector_impl<V>(n, target, dl, dt, m, rc);                                                  \
  }                                                                                               \
  ATTR double amax_##SUFFIX(int n, const double* x) { return amax_impl<V>(n, x); }              \
  ATTR double step_v_##SUFFIX(int n, const double* t, const double* dt, const double* l,         \
                              const double* dl) {                                                 \
    return step_impl<V>(n, t, dt, l, dl);                                                         \
  }                                                                                               \
  const VectorKernels vector_##SUFFIX{axpy_scan_##SUFFIX,  scan_##SUFFIX,                       \
                                      update_ineq_##SUFFIX, comp_after_##SUFFIX,                 \
                                      ineq_state_##SUFFIX,  scaled_comp_##SUFFIX,                \
                                      mu_after_##SUFFIX,    corrector_##SUFFIX,                  \
                                      amax_##SUFFIX,        step_v_##SUFFIX,                     \
                                      #SUFFIX};

PCNMPC_QP_VECTOR(generic, , v4p)
#ifdef PCNMPC_QP_SIMD
PCNMPC_QP_VECTOR(avx2, __attribute__((target("avx2,fma"))), v4n)
#endif
#undef PCNMPC_QP_VECTOR

bool g_force_generic = false;

bool use_avx2() { return cpu_has_avx2_fma() && !g_force_generic; }

}  // namespace

void row_block_extents(int mp, int m, const double* X, int ldx, int* ext) {
  row_block_extents_impl(mp, m, X, ldx, ext);
}

const DenseKernels& generic_kernels() {
  static const DenseKernels generic{syrk_add_generic, trmm_generic, potrf_generic,
                                    stat_generic,     dyn_generic,  back_generic,
                                    fwd_generic,      duals_generic, step_generic, syrk_potrf_generic,
                                    transpose_generic, copy_generic, copy_tril_generic,
                                    gemv_n_generic,   gemv_t_generic, "generic"};
  return generic;
}

const DenseKernels& dense_kernels() {
#ifdef PCNMPC_QP_SIMD
  static const DenseKernels avx2{syrk_add_avx2, trmm_avx2, potrf_avx2, stat_avx2,
                                 dyn_avx2,      back_avx2, fwd_avx2,   duals_avx2, step_avx2,
                                 syrk_potrf_avx2, transpose_avx2, copy_avx2, copy_tril_avx2,
                                 gemv_n_avx2,   gemv_t_avx2, "avx2-fma"};
  if (use_avx2()) return avx2;
#endif
  return generic_kernels();
}

const VectorKernels& vector_kernels(bool generic) {
#ifdef PCNMPC_QP_SIMD
  if (!generic && use_avx2()) return vector_avx2;
#endif
  return vector_generic;
}

const DenseKernels& kernels_for(int nu, int nx, int nx1, bool generic) {
  const bool avx2 = !generic && use_avx2();
  // The inner nodes of the vehicles we fly: quadrotor, hexarotor, octorotor (nx = 12 + np).
#ifdef PCNMPC_QP_SIMD
#define PCNMPC_QP_SHAPE(NU, NX)                                                                  \
  if (nu == NU && nx == NX && nx1 == NX) {                                                       \
    if (avx2) return Fixed_avx2<NU, NX, NX>::set("avx2-fma/" #NU "x" #NX);                       \
    return Fixed_generic<NU, NX, NX>::set("generic/" #NU "x" #NX);                               \
  }
#else
#define PCNMPC_QP_SHAPE(NU, NX)                                                                  \
  if (nu == NU && nx == NX && nx1 == NX) return Fixed_generic<NU, NX, NX>::set("generic/" #NU "x" #NX);
#endif
  PCNMPC_QP_SHAPE(4, 16)
  PCNMPC_QP_SHAPE(6, 18)
  PCNMPC_QP_SHAPE(8, 20)
#undef PCNMPC_QP_SHAPE
  return avx2 ? dense_kernels() : generic_kernels();
}

}  // namespace qp_kernels

const char* ocp_qp_kernels(bool force_generic) {
  qp_kernels::g_force_generic = force_generic;
  return qp_kernels::dense_kernels().name;
}

}  // namespace pcnmpc
