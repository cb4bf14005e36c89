// The SIMD traversals (traversal_kernel.h: the FCRF forests; normal_tree_kernel.h: the normal
// tree) on 8 AVX2 lanes. This file alone is compiled with
// -mavx2 (runtime/CMakeLists.txt, x86-64 only) and is called only when the CPU has AVX2, so
// it includes nothing with shared inline functions (see traversal_kernel.h): the backend
// below has internal linkage. Same operations as simd.h's SSE2 backend, twice as wide: no
// FMA (the project builds with -ffp-contract=off and this file calls no FMA intrinsic),
// min/max as compare + select semantics, ordered comparisons.
#include "normal_tree_kernel.h"
#include "traversal_kernel.h"

#if defined(__AVX2__)
#include <immintrin.h>

namespace palmtree {
namespace {

struct Avx2 {
  static constexpr int kLanes = 8;
  struct f {
    __m256 v;
  };
  struct i {
    __m256i v;
  };
  struct m {
    __m256 v;
  };
  static f load(const float* p) { return {_mm256_loadu_ps(p)}; }
  static f set1(float x) { return {_mm256_set1_ps(x)}; }
  static i set1_i(std::int32_t x) { return {_mm256_set1_epi32(x)}; }
  static i load_i(const std::int32_t* p) {
    return {_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p))};
  }
  static void store_i(std::int32_t* p, i a) {
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p), a.v);
  }
  static f add(f a, f b) { return {_mm256_add_ps(a.v, b.v)}; }
  static f sub(f a, f b) { return {_mm256_sub_ps(a.v, b.v)}; }
  static f mul(f a, f b) { return {_mm256_mul_ps(a.v, b.v)}; }
  static f div(f a, f b) { return {_mm256_div_ps(a.v, b.v)}; }
  static f sqrt(f a) { return {_mm256_sqrt_ps(a.v)}; }
  // VMAXPS returns the second operand unless a > b: exactly a > b ? a : b.
  static f max(f a, f b) { return {_mm256_max_ps(a.v, b.v)}; }
  static m lt(f a, f b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_LT_OQ)}; }
  static m gt(f a, f b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_GT_OQ)}; }
  static m ge(f a, f b) { return {_mm256_cmp_ps(a.v, b.v, _CMP_GE_OQ)}; }
  static m mand(m a, m b) { return {_mm256_and_ps(a.v, b.v)}; }
  static f select(m k, f a, f b) { return {_mm256_blendv_ps(b.v, a.v, k.v)}; }
  static f keep(m k, f a) { return {_mm256_and_ps(k.v, a.v)}; }
  static i trunc(f a) { return {_mm256_cvttps_epi32(a.v)}; }
  static f to_float(i a) { return {_mm256_cvtepi32_ps(a.v)}; }
  static i as_int(f a) { return {_mm256_castps_si256(a.v)}; }
  template <int S>
  static i shl(i a) {
    return {_mm256_slli_epi32(a.v, S)};
  }
  template <int S>
  static i sra(i a) {
    return {_mm256_srai_epi32(a.v, S)};
  }
  static i iadd(i a, i b) { return {_mm256_add_epi32(a.v, b.v)}; }
  static i iand(i a, i b) { return {_mm256_and_si256(a.v, b.v)}; }
  static m ieq(i a, i b) { return {_mm256_castsi256_ps(_mm256_cmpeq_epi32(a.v, b.v))}; }
  static i select_i(m k, i a, i b) {
    return {_mm256_blendv_epi8(b.v, a.v, _mm256_castps_si256(k.v))};
  }
  // Eight 16-byte records at p[l] + off -> their four fields as lanes: rows l and l + 4 share
  // a 256-bit register, then a 4x4 transpose within each 128-bit half.
  static void gather(const float* const* p, int off, f& a, f& b, f& c, f& d) {
    const __m256 r0 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p[0] + off)),
                                           _mm_loadu_ps(p[4] + off), 1);
    const __m256 r1 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p[1] + off)),
                                           _mm_loadu_ps(p[5] + off), 1);
    const __m256 r2 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p[2] + off)),
                                           _mm_loadu_ps(p[6] + off), 1);
    const __m256 r3 = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p[3] + off)),
                                           _mm_loadu_ps(p[7] + off), 1);
    const __m256 t0 = _mm256_unpacklo_ps(r0, r1);  // a0 a1 b0 b1 | a4 a5 b4 b5
    const __m256 t1 = _mm256_unpackhi_ps(r0, r1);  // c0 c1 d0 d1 | ...
    const __m256 t2 = _mm256_unpacklo_ps(r2, r3);  // a2 a3 b2 b3 | ...
    const __m256 t3 = _mm256_unpackhi_ps(r2, r3);
    a.v = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0));
    b.v = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
    c.v = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0));
    d.v = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
  }
};

}  // namespace

namespace detail {

void run_traversal_avx2(const TraversalInput& in, int encoding) {
  if (encoding == kTkDense)
    run_traversal<Avx2, kTkDense>(in);
  else if (encoding == kTkCompact)
    run_traversal<Avx2, kTkCompact>(in);
  else if (encoding == kTkQuantised)
    run_traversal<Avx2, kTkQuantised>(in);
  else
    run_traversal<Avx2, kTkExact>(in);
}

void run_normal_tree_avx2(const NormalTreeInput& in) { run_normal_tree<Avx2>(in); }

}  // namespace detail
}  // namespace palmtree
#endif  // __AVX2__
