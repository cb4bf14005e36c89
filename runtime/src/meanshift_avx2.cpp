// meanshift_kernel.h's 8-lane sums. This file is compiled with -mavx2 (runtime/CMakeLists.txt,
// x86-64 only) and called only when the CPU has AVX2; it includes no header with shared inline
// functions of its own (the operations below have internal linkage). No FMA (the project builds
// with -ffp-contract=off and nothing here calls an FMA intrinsic): lane j adds votes j, j + 8,
// j + 16, ... exactly as lane j of meanshift.cpp's shift_sums does with its two 4-lane halves.
#include "meanshift_kernel.h"

#if defined(__AVX2__)
#include <immintrin.h>

namespace palmtree::detail {
namespace {

// exp_neg4 of meanshift.cpp (kExp2Poly, kLog2e) on 8 lanes: the same operations in order.
inline __m256 exp_neg8(__m256 x) {
  const __m256 t = _mm256_mul_ps(x, _mm256_set1_ps(kLog2e));
  const __m256 ti = _mm256_cvtepi32_ps(_mm256_cvttps_epi32(t));
  const __m256 gt = _mm256_cmp_ps(ti, t, _CMP_GT_OQ);
  const __m256 fl = _mm256_blendv_ps(ti, _mm256_sub_ps(ti, _mm256_set1_ps(1.0f)), gt);
  const __m256 f = _mm256_sub_ps(t, fl);
  __m256 p = _mm256_set1_ps(kExp2Poly[0]);
  for (int k = 1; k < 7; ++k) p = _mm256_add_ps(_mm256_mul_ps(p, f), _mm256_set1_ps(kExp2Poly[k]));
  const __m256i e =
      _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvttps_epi32(fl), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(e));
}

}  // namespace

void shift_sums_avx2(const float* votes, int n, float inv, float lim, const float m[3],
                     float sums[4]) {
  const __m256 mx = _mm256_set1_ps(m[0]), my = _mm256_set1_ps(m[1]), mz = _mm256_set1_ps(m[2]);
  const __m256 vinv = _mm256_set1_ps(inv), vlim = _mm256_set1_ps(lim);
  const __m256 floor8 = _mm256_set1_ps(-8.0f), zero = _mm256_setzero_ps();
  const __m256 sign = _mm256_set1_ps(-0.0f);
  __m256 aw = zero, ax = zero, ay = zero, az = zero;
  float pad[32];
  for (int i = 0; i < n; i += 8) {
    const float* p = votes + 4 * i;
    if (i + 8 > n) {
      // The last partial block padded with zero-weight votes at m (they add exact zeros).
      for (int j = 0; j < 8; ++j) {
        const bool real = i + j < n;
        pad[4 * j] = real ? p[4 * j] : m[0];
        pad[4 * j + 1] = real ? p[4 * j + 1] : m[1];
        pad[4 * j + 2] = real ? p[4 * j + 2] : m[2];
        pad[4 * j + 3] = real ? p[4 * j + 3] : 0.0f;
      }
      p = pad;
    }
    // Votes 0-3 in the low halves, 4-7 in the high ones, then a 4x4 transpose in each half:
    // lane j holds vote j.
    const __m256 r0 =
        _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p)), _mm_loadu_ps(p + 16), 1);
    const __m256 r1 =
        _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p + 4)), _mm_loadu_ps(p + 20), 1);
    const __m256 r2 =
        _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p + 8)), _mm_loadu_ps(p + 24), 1);
    const __m256 r3 =
        _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(p + 12)), _mm_loadu_ps(p + 28), 1);
    const __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpackhi_ps(r0, r1);
    const __m256 t2 = _mm256_unpacklo_ps(r2, r3), t3 = _mm256_unpackhi_ps(r2, r3);
    const __m256 px = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0));
    const __m256 py = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
    const __m256 pz = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0));
    const __m256 pw = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
    const __m256 dx = _mm256_sub_ps(px, mx), dy = _mm256_sub_ps(py, my), dz = _mm256_sub_ps(pz, mz);
    const __m256 d2 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                                    _mm256_mul_ps(dz, dz));
    const __m256 e = exp_neg8(_mm256_max_ps(_mm256_mul_ps(_mm256_xor_ps(d2, sign), vinv), floor8));
    const __m256 in = _mm256_cmp_ps(d2, vlim, _CMP_LT_OQ);
    const __m256 w = _mm256_mul_ps(pw, _mm256_blendv_ps(zero, e, in));
    aw = _mm256_add_ps(aw, w);
    ax = _mm256_add_ps(ax, _mm256_mul_ps(w, px));
    ay = _mm256_add_ps(ay, _mm256_mul_ps(w, py));
    az = _mm256_add_ps(az, _mm256_mul_ps(w, pz));
  }
  float lw[8], lx[8], ly[8], lz[8];
  _mm256_storeu_ps(lw, aw);
  _mm256_storeu_ps(lx, ax);
  _mm256_storeu_ps(ly, ay);
  _mm256_storeu_ps(lz, az);
  for (int j = 0; j < 8; ++j) {
    sums[0] += lw[j];
    sums[1] += lx[j];
    sums[2] += ly[j];
    sums[3] += lz[j];
  }
}

}  // namespace palmtree::detail
#endif  // __AVX2__
