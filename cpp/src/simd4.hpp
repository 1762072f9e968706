// Four doubles per vector, the type of the kernels (ocp_qp_kernels.cpp, perception_kernels.cpp):
// one AVX register (v4n), or two SSE2/NEON registers (v4p) for the generic build, where GCC would
// otherwise spill emulated 256-bit vectors to the stack. GCC's and Clang's vector extensions;
// private to cpp/src.
#pragma once

#if !(defined(__GNUC__) || defined(__clang__))
#error "pcnmpc's kernels need GCC or Clang vector extensions"
#endif

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wpsabi"  // 32-byte vectors only cross always-inline calls

#define PCNMPC_INLINE inline __attribute__((always_inline))

namespace pcnmpc::simd4 {

typedef double v4n __attribute__((vector_size(32), aligned(8)));  // aligned(8): unaligned access
typedef double v2 __attribute__((vector_size(16), aligned(8)));
typedef long long v4i __attribute__((vector_size(32)));
typedef long long v2i __attribute__((vector_size(16)));
struct v4p {
  v2 lo, hi;
};
PCNMPC_INLINE v4p operator+(v4p a, v4p b) { return {a.lo + b.lo, a.hi + b.hi}; }
PCNMPC_INLINE v4p operator-(v4p a, v4p b) { return {a.lo - b.lo, a.hi - b.hi}; }
PCNMPC_INLINE v4p operator*(v4p a, v4p b) { return {a.lo * b.lo, a.hi * b.hi}; }
PCNMPC_INLINE v4p operator*(v4p a, double s) { return {a.lo * s, a.hi * s}; }
PCNMPC_INLINE v4p operator/(v4p a, v4p b) { return {a.lo / b.lo, a.hi / b.hi}; }
PCNMPC_INLINE v4p operator-(v4p a) { return {-a.lo, -a.hi}; }
PCNMPC_INLINE v4p& operator+=(v4p& a, v4p b) { return a = a + b; }
PCNMPC_INLINE v4p& operator-=(v4p& a, v4p b) { return a = a - b; }

template <class V>
PCNMPC_INLINE V vload(const double* p);
template <>
PCNMPC_INLINE v4n vload<v4n>(const double* p) {
  return *reinterpret_cast<const v4n*>(p);
}
template <>
PCNMPC_INLINE v4p vload<v4p>(const double* p) {
  return {*reinterpret_cast<const v2*>(p), *reinterpret_cast<const v2*>(p + 2)};
}
PCNMPC_INLINE void vstore(double* p, v4n v) { *reinterpret_cast<v4n*>(p) = v; }
PCNMPC_INLINE void vstore(double* p, v4p v) {
  *reinterpret_cast<v2*>(p) = v.lo;
  *reinterpret_cast<v2*>(p + 2) = v.hi;
}
PCNMPC_INLINE double hsum(v4n v) { return (v[0] + v[1]) + (v[2] + v[3]); }
PCNMPC_INLINE double hsum(v4p v) { return (v.lo[0] + v.lo[1]) + (v.hi[0] + v.hi[1]); }

// The CPU runs AVX2 and FMA (asked once): the kernels' run-time choice of their compiled paths.
inline bool cpu_has_avx2_fma() {
#if defined(__GNUC__) && !defined(__clang__) && (defined(__x86_64__) || defined(__i386__))
  static const bool has = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return has;
#else
  return false;
#endif
}

}  // namespace pcnmpc::simd4

#pragma GCC diagnostic pop
