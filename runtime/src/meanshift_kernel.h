// The mean shift's weighted sums on 8 AVX2 lanes (meanshift_avx2.cpp, x86-64 only, built with
// -mavx2, PALMTREE_HAVE_AVX2_KERNEL): the same lanes, operations and final order as
// meanshift.cpp's shift_sums on two 4-lane halves, so the same bits. Call only when the CPU has
// AVX2 (cpu_has_avx2(), traversal_kernel.h).
// It includes nothing with inline functions (no Eigen): the -mavx2 translation unit must not
// emit a copy of a shared inline function that another translation unit could link to.
#pragma once

namespace palmtree::detail {

// exp(x) = 2^(x log2 e), 2^f on [0, 1) by a degree-6 polynomial: its coefficients, highest
// degree first (meanshift.cpp's exp_neg and exp_neg4, meanshift_avx2.cpp's exp_neg8).
inline constexpr float kExp2Poly[7] = {1.53533092e-4f,
                                       1.33989179e-3f,
                                       9.61844921e-3f,
                                       5.55033460e-2f,
                                       2.40226343e-1f,
                                       6.93147182e-1f,
                                       1.0f};
inline constexpr float kLog2e = 1.44269504f;

// Adds to sums[0..3] (weight, weighted x, y, z) the Gaussian-weighted votes around m (inv =
// 1 / (2 h^2), lim = the support's d^2). votes: n Votes as 4 floats each (x, y, z, weight).
void shift_sums_avx2(const float* votes, int n, float inv, float lim, const float m[3],
                     float sums[4]);
bool cpu_has_avx2();  // (flat_forest.cpp)

}  // namespace palmtree::detail
