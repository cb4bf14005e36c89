#pragma once
// Four-lane float SIMD behind one header: SSE2 on x86-64 (its baseline: always there), NEON on
// aarch64 and on 32-bit ARM built with -mfpu=neon, and a portable scalar backend. Kernels are
// templates over a backend (simd::Scalar or simd::Native) so the same source compiles to
// either; the scalar backend is the reference and the SIMD backends give the same bits:
//  - only correctly rounded IEEE operations (add, sub, mul, div, sqrt) and exact ones
//    (compare, select, negate, truncation to int32, integer add and shift, bit casts);
//  - no fused multiply-add: the project builds with -ffp-contract=off (GCC would otherwise
//    fuse the scalar reference's a * b + c on aarch64) and the backends never call an FMA
//    intrinsic;
//  - min and max are defined as compare + select (a < b ? a : b and a > b ? a : b) on every
//    backend, so NaN and signed zeros behave the same;
//  - horizontal sums are never taken inside a backend: kernels store lanes and add them in a
//    fixed order.
// One caveat, documented in docs/runtime.md: 32-bit ARM NEON (armv7) flushes subnormal floats
// to zero; where a kernel's intermediate is subnormal (below 1.2e-38) its lane can differ from
// the scalar reference there. aarch64 NEON and SSE2 are IEEE-complete.
//
// PALMTREE_SIMD_SCALAR defined at build time makes Native the scalar backend.
#include <cmath>
#include <cstdint>
#include <cstring>

#if !defined(PALMTREE_SIMD_SCALAR) && (defined(__SSE2__) || defined(_M_X64))
#include <emmintrin.h>
#define PALMTREE_SIMD_SSE2 1
#elif !defined(PALMTREE_SIMD_SCALAR) && (defined(__ARM_NEON) || defined(__ARM_NEON__))
#include <arm_neon.h>
#define PALMTREE_SIMD_NEON 1
#if defined(__aarch64__)
#define PALMTREE_SIMD_NEON64 1
#endif
#endif

namespace palmtree::simd {

// ---- the scalar reference -----------------------------------------------------------------
struct Scalar {
  static constexpr const char* name = "scalar";
  static constexpr int kLanes = 4;
  struct f4 {
    float v[4];
  };
  struct i4 {
    std::int32_t v[4];
  };
  struct m4 {
    bool v[4];
  };
  using f = f4;  // the names the lane-generic kernels use (traversal_kernel.h)
  using i = i4;
  using m = m4;

  static f4 load(const float* p) { return {{p[0], p[1], p[2], p[3]}}; }
  static void store(float* p, f4 a) {
    for (int l = 0; l < 4; ++l) p[l] = a.v[l];
  }
  static f4 set1(float x) { return {{x, x, x, x}}; }
  // Four 16-byte records of four floats (AoS) -> their four fields as lanes (SoA).
  static void load_aos4(const float* p, f4& a, f4& b, f4& c, f4& d) {
    for (int l = 0; l < 4; ++l) {
      a.v[l] = p[4 * l];
      b.v[l] = p[4 * l + 1];
      c.v[l] = p[4 * l + 2];
      d.v[l] = p[4 * l + 3];
    }
  }
  static m4 mask_from(const bool* b) { return {{b[0], b[1], b[2], b[3]}}; }
  static void mask_store(bool* b, m4 m) {
    for (int l = 0; l < 4; ++l) b[l] = m.v[l];
  }
  static bool any(m4 m) { return m.v[0] || m.v[1] || m.v[2] || m.v[3]; }

#define PALMTREE_SIMD_BIN(name, expr)     \
  static f4 name(f4 a, f4 b) {            \
    f4 r;                                 \
    for (int l = 0; l < 4; ++l) {         \
      const float x = a.v[l], y = b.v[l]; \
      r.v[l] = (expr);                    \
    }                                     \
    return r;                             \
  }
  PALMTREE_SIMD_BIN(add, x + y)
  PALMTREE_SIMD_BIN(sub, x - y)
  PALMTREE_SIMD_BIN(mul, x* y)
  PALMTREE_SIMD_BIN(div, x / y)
  PALMTREE_SIMD_BIN(min, x < y ? x : y)
  PALMTREE_SIMD_BIN(max, x > y ? x : y)
#undef PALMTREE_SIMD_BIN
  static f4 neg(f4 a) { return {{-a.v[0], -a.v[1], -a.v[2], -a.v[3]}}; }
  static f4 sqrt(f4 a) {
    return {{std::sqrt(a.v[0]), std::sqrt(a.v[1]), std::sqrt(a.v[2]), std::sqrt(a.v[3])}};
  }

#define PALMTREE_SIMD_CMP(name, op)                        \
  static m4 name(f4 a, f4 b) {                             \
    m4 r;                                                  \
    for (int l = 0; l < 4; ++l) r.v[l] = a.v[l] op b.v[l]; \
    return r;                                              \
  }
  PALMTREE_SIMD_CMP(lt, <)
  PALMTREE_SIMD_CMP(le, <=)
  PALMTREE_SIMD_CMP(gt, >)
  PALMTREE_SIMD_CMP(ge, >=)
#undef PALMTREE_SIMD_CMP
  static m4 mand(m4 a, m4 b) {
    return {{a.v[0] && b.v[0], a.v[1] && b.v[1], a.v[2] && b.v[2], a.v[3] && b.v[3]}};
  }
  static m4 mor(m4 a, m4 b) {
    return {{a.v[0] || b.v[0], a.v[1] || b.v[1], a.v[2] || b.v[2], a.v[3] || b.v[3]}};
  }
  static m4 mnot(m4 a) { return {{!a.v[0], !a.v[1], !a.v[2], !a.v[3]}}; }
  // m ? a : b, lane by lane.
  static f4 select(m4 m, f4 a, f4 b) {
    f4 r;
    for (int l = 0; l < 4; ++l) r.v[l] = m.v[l] ? a.v[l] : b.v[l];
    return r;
  }

  // Truncation toward zero (inputs within int32's range), int32 -> float, integer add, shift
  // left by a constant, and the bits of an int32 read as a float.
  static i4 trunc(f4 a) {
    i4 r;
    for (int l = 0; l < 4; ++l) r.v[l] = static_cast<std::int32_t>(a.v[l]);
    return r;
  }
  static f4 to_float(i4 a) {
    f4 r;
    for (int l = 0; l < 4; ++l) r.v[l] = static_cast<float>(a.v[l]);
    return r;
  }
  static i4 iadd(i4 a, std::int32_t k) {
    return {{a.v[0] + k, a.v[1] + k, a.v[2] + k, a.v[3] + k}};
  }
  template <int S>
  static i4 shl(i4 a) {
    i4 r;
    for (int l = 0; l < 4; ++l)
      r.v[l] = static_cast<std::int32_t>(static_cast<std::uint32_t>(a.v[l]) << S);
    return r;
  }
  static f4 as_float(i4 a) {
    f4 r;
    std::memcpy(r.v, a.v, sizeof r.v);
    return r;
  }
  static i4 as_int(f4 a) {
    i4 r;
    std::memcpy(r.v, a.v, sizeof r.v);
    return r;
  }
  // Arithmetic shift right by a constant (sign-extending).
  template <int S>
  static i4 sra(i4 a) {
    i4 r;
    for (int l = 0; l < 4; ++l) r.v[l] = a.v[l] >> S;
    return r;
  }
  static void store_i(std::int32_t* p, i4 a) {
    for (int l = 0; l < 4; ++l) p[l] = a.v[l];
  }
  static i4 load_i(const std::int32_t* p) { return {{p[0], p[1], p[2], p[3]}}; }
  // Lane-wise integer add (wrapping) and bitwise and.
  static i4 iadd(i4 a, i4 b) {
    i4 r;
    for (int l = 0; l < 4; ++l)
      r.v[l] = static_cast<std::int32_t>(static_cast<std::uint32_t>(a.v[l]) +
                                         static_cast<std::uint32_t>(b.v[l]));
    return r;
  }
  static i4 iand(i4 a, i4 b) {
    return {{a.v[0] & b.v[0], a.v[1] & b.v[1], a.v[2] & b.v[2], a.v[3] & b.v[3]}};
  }
  // m ? a : +0.0f (one AND on the SIMD backends).
  static f4 keep(m4 m, f4 a) {
    f4 r;
    for (int l = 0; l < 4; ++l) r.v[l] = m.v[l] ? a.v[l] : 0.0f;
    return r;
  }
  // m ? a : b on integer lanes.
  static i4 select_i(m4 m, i4 a, i4 b) {
    i4 r;
    for (int l = 0; l < 4; ++l) r.v[l] = m.v[l] ? a.v[l] : b.v[l];
    return r;
  }
  static m4 ieq(i4 a, i4 b) {
    return {{a.v[0] == b.v[0], a.v[1] == b.v[1], a.v[2] == b.v[2], a.v[3] == b.v[3]}};
  }
  static i4 set1_i(std::int32_t x) { return {{x, x, x, x}}; }
  // Lane l's mask as bit l of the result.
  static int bits(m4 m) {
    return (m.v[0] ? 1 : 0) | (m.v[1] ? 2 : 0) | (m.v[2] ? 4 : 0) | (m.v[3] ? 8 : 0);
  }
  // Four 16-byte records of four floats at four addresses -> their fields as lanes.
  // The records may hold other data than floats (the 16-byte quantised features): every
  // backend reads their bytes (memcpy here; the SIMD loads alias anything).
  // gather4 of p[l] + off, l = 0..3.
  static void gather(const float* const* p, int off, f4& a, f4& b, f4& c, f4& d) {
    gather4(p[0] + off, p[1] + off, p[2] + off, p[3] + off, a, b, c, d);
  }
  static void gather4(const float* p0, const float* p1, const float* p2, const float* p3, f4& a,
                      f4& b, f4& c, f4& d) {
    const float* p[4] = {p0, p1, p2, p3};
    for (int l = 0; l < 4; ++l) {
      std::memcpy(&a.v[l], p[l], 4);
      std::memcpy(&b.v[l], p[l] + 1, 4);
      std::memcpy(&c.v[l], p[l] + 2, 4);
      std::memcpy(&d.v[l], p[l] + 3, 4);
    }
  }
};

#if defined(PALMTREE_SIMD_SSE2)
// ---- SSE2 -----------------------------------------------------------------------------------
struct Sse2 {
  static constexpr const char* name = "sse2";
  static constexpr int kLanes = 4;
  struct f4 {
    __m128 v;
  };
  struct i4 {
    __m128i v;
  };
  struct m4 {
    __m128 v;
  };
  using f = f4;  // the names the lane-generic kernels use (traversal_kernel.h)
  using i = i4;
  using m = m4;

  static f4 load(const float* p) { return {_mm_loadu_ps(p)}; }
  static void store(float* p, f4 a) { _mm_storeu_ps(p, a.v); }
  static f4 set1(float x) { return {_mm_set1_ps(x)}; }
  static void load_aos4(const float* p, f4& a, f4& b, f4& c, f4& d) {
    __m128 r0 = _mm_loadu_ps(p), r1 = _mm_loadu_ps(p + 4), r2 = _mm_loadu_ps(p + 8),
           r3 = _mm_loadu_ps(p + 12);
    _MM_TRANSPOSE4_PS(r0, r1, r2, r3);
    a.v = r0;
    b.v = r1;
    c.v = r2;
    d.v = r3;
  }
  static m4 mask_from(const bool* b) {
    return {_mm_castsi128_ps(
        _mm_set_epi32(b[3] ? -1 : 0, b[2] ? -1 : 0, b[1] ? -1 : 0, b[0] ? -1 : 0))};
  }
  static void mask_store(bool* b, m4 m) {
    const int bits = _mm_movemask_ps(m.v);
    for (int l = 0; l < 4; ++l) b[l] = (bits >> l) & 1;
  }
  static bool any(m4 m) { return _mm_movemask_ps(m.v) != 0; }

  static f4 add(f4 a, f4 b) { return {_mm_add_ps(a.v, b.v)}; }
  static f4 sub(f4 a, f4 b) { return {_mm_sub_ps(a.v, b.v)}; }
  static f4 mul(f4 a, f4 b) { return {_mm_mul_ps(a.v, b.v)}; }
  static f4 div(f4 a, f4 b) { return {_mm_div_ps(a.v, b.v)}; }
  // MINPS/MAXPS return the second operand unless the comparison holds: exactly x < y ? x : y.
  static f4 min(f4 a, f4 b) { return {_mm_min_ps(a.v, b.v)}; }
  static f4 max(f4 a, f4 b) { return {_mm_max_ps(a.v, b.v)}; }
  static f4 neg(f4 a) { return {_mm_xor_ps(a.v, _mm_set1_ps(-0.0f))}; }
  static f4 sqrt(f4 a) { return {_mm_sqrt_ps(a.v)}; }
  static m4 lt(f4 a, f4 b) { return {_mm_cmplt_ps(a.v, b.v)}; }
  static m4 le(f4 a, f4 b) { return {_mm_cmple_ps(a.v, b.v)}; }
  static m4 gt(f4 a, f4 b) { return {_mm_cmpgt_ps(a.v, b.v)}; }
  static m4 ge(f4 a, f4 b) { return {_mm_cmpge_ps(a.v, b.v)}; }
  static m4 mand(m4 a, m4 b) { return {_mm_and_ps(a.v, b.v)}; }
  static m4 mor(m4 a, m4 b) { return {_mm_or_ps(a.v, b.v)}; }
  static m4 mnot(m4 a) { return {_mm_xor_ps(a.v, _mm_castsi128_ps(_mm_set1_epi32(-1)))}; }
  static f4 select(m4 m, f4 a, f4 b) {
    return {_mm_or_ps(_mm_and_ps(m.v, a.v), _mm_andnot_ps(m.v, b.v))};
  }
  static i4 trunc(f4 a) { return {_mm_cvttps_epi32(a.v)}; }
  static f4 to_float(i4 a) { return {_mm_cvtepi32_ps(a.v)}; }
  static i4 iadd(i4 a, std::int32_t k) { return {_mm_add_epi32(a.v, _mm_set1_epi32(k))}; }
  template <int S>
  static i4 shl(i4 a) {
    return {_mm_slli_epi32(a.v, S)};
  }
  static f4 as_float(i4 a) { return {_mm_castsi128_ps(a.v)}; }
  static i4 as_int(f4 a) { return {_mm_castps_si128(a.v)}; }
  template <int S>
  static i4 sra(i4 a) {
    return {_mm_srai_epi32(a.v, S)};
  }
  static void store_i(std::int32_t* p, i4 a) {
    _mm_storeu_si128(reinterpret_cast<__m128i*>(p), a.v);
  }
  static i4 load_i(const std::int32_t* p) {
    return {_mm_loadu_si128(reinterpret_cast<const __m128i*>(p))};
  }
  static i4 iadd(i4 a, i4 b) { return {_mm_add_epi32(a.v, b.v)}; }
  static i4 iand(i4 a, i4 b) { return {_mm_and_si128(a.v, b.v)}; }
  static f4 keep(m4 m, f4 a) { return {_mm_and_ps(m.v, a.v)}; }
  static i4 select_i(m4 m, i4 a, i4 b) {
    const __m128i k = _mm_castps_si128(m.v);
    return {_mm_or_si128(_mm_and_si128(k, a.v), _mm_andnot_si128(k, b.v))};
  }
  static m4 ieq(i4 a, i4 b) { return {_mm_castsi128_ps(_mm_cmpeq_epi32(a.v, b.v))}; }
  static i4 set1_i(std::int32_t x) { return {_mm_set1_epi32(x)}; }
  static int bits(m4 m) { return _mm_movemask_ps(m.v); }
  // gather4 of p[l] + off, l = 0..3.
  static void gather(const float* const* p, int off, f4& a, f4& b, f4& c, f4& d) {
    gather4(p[0] + off, p[1] + off, p[2] + off, p[3] + off, a, b, c, d);
  }
  static void gather4(const float* p0, const float* p1, const float* p2, const float* p3, f4& a,
                      f4& b, f4& c, f4& d) {
    __m128 r0 = _mm_loadu_ps(p0), r1 = _mm_loadu_ps(p1), r2 = _mm_loadu_ps(p2),
           r3 = _mm_loadu_ps(p3);
    _MM_TRANSPOSE4_PS(r0, r1, r2, r3);
    a.v = r0;
    b.v = r1;
    c.v = r2;
    d.v = r3;
  }
};
using Native = Sse2;

#elif defined(PALMTREE_SIMD_NEON)
// ---- NEON -----------------------------------------------------------------------------------
struct Neon {
  static constexpr const char* name = "neon";
  static constexpr int kLanes = 4;
  struct f4 {
    float32x4_t v;
  };
  struct i4 {
    int32x4_t v;
  };
  struct m4 {
    uint32x4_t v;
  };
  using f = f4;  // the names the lane-generic kernels use (traversal_kernel.h)
  using i = i4;
  using m = m4;

  static f4 load(const float* p) { return {vld1q_f32(p)}; }
  static void store(float* p, f4 a) { vst1q_f32(p, a.v); }
  static f4 set1(float x) { return {vdupq_n_f32(x)}; }
  static void load_aos4(const float* p, f4& a, f4& b, f4& c, f4& d) {
    const float32x4x4_t r = vld4q_f32(p);
    a.v = r.val[0];
    b.v = r.val[1];
    c.v = r.val[2];
    d.v = r.val[3];
  }
  static m4 mask_from(const bool* b) {
    const std::uint32_t w[4] = {b[0] ? ~0u : 0u, b[1] ? ~0u : 0u, b[2] ? ~0u : 0u, b[3] ? ~0u : 0u};
    return {vld1q_u32(w)};
  }
  static void mask_store(bool* b, m4 m) {
    std::uint32_t w[4];
    vst1q_u32(w, m.v);
    for (int l = 0; l < 4; ++l) b[l] = w[l] != 0;
  }
  static bool any(m4 m) {
    const uint32x2_t o = vorr_u32(vget_low_u32(m.v), vget_high_u32(m.v));
    return (vget_lane_u32(o, 0) | vget_lane_u32(o, 1)) != 0;
  }

  static f4 add(f4 a, f4 b) { return {vaddq_f32(a.v, b.v)}; }
  static f4 sub(f4 a, f4 b) { return {vsubq_f32(a.v, b.v)}; }
  static f4 mul(f4 a, f4 b) { return {vmulq_f32(a.v, b.v)}; }
#if defined(PALMTREE_SIMD_NEON64)
  static f4 div(f4 a, f4 b) { return {vdivq_f32(a.v, b.v)}; }
  static f4 sqrt(f4 a) { return {vsqrtq_f32(a.v)}; }
#else
  // armv7 NEON has neither a division nor a square root: lane by lane on the VFP (IEEE).
  static f4 div(f4 a, f4 b) {
    float x[4], y[4];
    vst1q_f32(x, a.v);
    vst1q_f32(y, b.v);
    for (int l = 0; l < 4; ++l) x[l] /= y[l];
    return {vld1q_f32(x)};
  }
  static f4 sqrt(f4 a) {
    float x[4];
    vst1q_f32(x, a.v);
    for (int l = 0; l < 4; ++l) x[l] = std::sqrt(x[l]);
    return {vld1q_f32(x)};
  }
#endif
  // FMIN/FMAX differ from x < y ? x : y on NaN and signed zeros: compare + select instead.
  static f4 min(f4 a, f4 b) { return {vbslq_f32(vcltq_f32(a.v, b.v), a.v, b.v)}; }
  static f4 max(f4 a, f4 b) { return {vbslq_f32(vcgtq_f32(a.v, b.v), a.v, b.v)}; }
  static f4 neg(f4 a) { return {vnegq_f32(a.v)}; }
  static m4 lt(f4 a, f4 b) { return {vcltq_f32(a.v, b.v)}; }
  static m4 le(f4 a, f4 b) { return {vcleq_f32(a.v, b.v)}; }
  static m4 gt(f4 a, f4 b) { return {vcgtq_f32(a.v, b.v)}; }
  static m4 ge(f4 a, f4 b) { return {vcgeq_f32(a.v, b.v)}; }
  static m4 mand(m4 a, m4 b) { return {vandq_u32(a.v, b.v)}; }
  static m4 mor(m4 a, m4 b) { return {vorrq_u32(a.v, b.v)}; }
  static m4 mnot(m4 a) { return {vmvnq_u32(a.v)}; }
  static f4 select(m4 m, f4 a, f4 b) { return {vbslq_f32(m.v, a.v, b.v)}; }
  static i4 trunc(f4 a) { return {vcvtq_s32_f32(a.v)}; }
  static f4 to_float(i4 a) { return {vcvtq_f32_s32(a.v)}; }
  static i4 iadd(i4 a, std::int32_t k) { return {vaddq_s32(a.v, vdupq_n_s32(k))}; }
  template <int S>
  static i4 shl(i4 a) {
    return {vshlq_n_s32(a.v, S)};
  }
  static f4 as_float(i4 a) { return {vreinterpretq_f32_s32(a.v)}; }
  static i4 as_int(f4 a) { return {vreinterpretq_s32_f32(a.v)}; }
  template <int S>
  static i4 sra(i4 a) {
    return {vshrq_n_s32(a.v, S)};
  }
  static void store_i(std::int32_t* p, i4 a) { vst1q_s32(p, a.v); }
  static i4 load_i(const std::int32_t* p) { return {vld1q_s32(p)}; }
  static i4 iadd(i4 a, i4 b) { return {vaddq_s32(a.v, b.v)}; }
  static i4 iand(i4 a, i4 b) { return {vandq_s32(a.v, b.v)}; }
  static f4 keep(m4 m, f4 a) {
    return {vreinterpretq_f32_u32(vandq_u32(m.v, vreinterpretq_u32_f32(a.v)))};
  }
  static i4 select_i(m4 m, i4 a, i4 b) { return {vbslq_s32(m.v, a.v, b.v)}; }
  static m4 ieq(i4 a, i4 b) { return {vceqq_s32(a.v, b.v)}; }
  static i4 set1_i(std::int32_t x) { return {vdupq_n_s32(x)}; }
  static int bits(m4 m) {
    static const std::uint32_t kBit[4] = {1u, 2u, 4u, 8u};
    const uint32x4_t b = vandq_u32(m.v, vld1q_u32(kBit));
    const uint32x2_t s = vadd_u32(vget_low_u32(b), vget_high_u32(b));
    return static_cast<int>(vget_lane_u32(s, 0) + vget_lane_u32(s, 1));
  }
  // gather4 of p[l] + off, l = 0..3.
  static void gather(const float* const* p, int off, f4& a, f4& b, f4& c, f4& d) {
    gather4(p[0] + off, p[1] + off, p[2] + off, p[3] + off, a, b, c, d);
  }
  static void gather4(const float* p0, const float* p1, const float* p2, const float* p3, f4& a,
                      f4& b, f4& c, f4& d) {
    // rows r0..r3 -> columns: zip pairs of rows, then combine halves.
    const float32x4x2_t t01 = vzipq_f32(vld1q_f32(p0), vld1q_f32(p1));  // a0 a1 b0 b1 | c0 c1 d0 d1
    const float32x4x2_t t23 = vzipq_f32(vld1q_f32(p2), vld1q_f32(p3));  // a2 a3 b2 b3 | c2 c3 d2 d3
    a.v = vcombine_f32(vget_low_f32(t01.val[0]), vget_low_f32(t23.val[0]));
    b.v = vcombine_f32(vget_high_f32(t01.val[0]), vget_high_f32(t23.val[0]));
    c.v = vcombine_f32(vget_low_f32(t01.val[1]), vget_low_f32(t23.val[1]));
    d.v = vcombine_f32(vget_high_f32(t01.val[1]), vget_high_f32(t23.val[1]));
  }
};
using Native = Neon;

#else
using Native = Scalar;
#endif

// The name of the backend this build uses ("sse2", "neon" or "scalar").
inline constexpr const char* kNativeName = Native::name;

}  // namespace palmtree::simd
