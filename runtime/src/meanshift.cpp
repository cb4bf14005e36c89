#include <palmtree/meanshift.h>
#include <palmtree/simd.h>

#include "meanshift_kernel.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace palmtree {
namespace {

bool usable(const Vote& v) {
  return v.weight > 0.0f && std::isfinite(v.weight) && v.pos.allFinite();
}

// exp(x) for x in [-8, 0] (the kernel's support: d < 4 sigma), in float, without libm so the
// loops vectorise: exp(x) = 2^k * 2^f with k = floor(x log2 e), f in [0, 1), 2^f by a degree-6
// polynomial (relative error < 2e-7, below float's epsilon). Pure float arithmetic in a fixed
// order: the same bits on every platform that rounds IEEE float (the project builds with
// -ffp-contract=off: no fused multiply-add).
// The coefficients of 2^f (detail::kExp2Poly, meanshift_kernel.h), highest degree first;
// exp_neg4 below and the AVX2 kernel use the same ones.
using detail::kExp2Poly;
using detail::kLog2e;

inline float exp_neg(float x) {
  const float t = x * kLog2e;  // log2(e), t in [-11.6, 0]
  // floor(t) by truncation (vectorises on plain SSE2, unlike std::floor).
  const float ti = static_cast<float>(static_cast<std::int32_t>(t));
  const float fl = ti > t ? ti - 1.0f : ti;
  const float f = t - fl;
  float p = kExp2Poly[0];
  for (int k = 1; k < 7; ++k) p = p * f + kExp2Poly[k];
  // 2^fl by building the float's exponent (fl in [-12, 0]).
  const std::int32_t e = static_cast<std::int32_t>(fl) + 127;
  const std::uint32_t bits = static_cast<std::uint32_t>(e) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

// The Gaussian kernel without a branch: exp on the argument clamped to the support, masked.
inline float gauss(float d2, float inv_two_h2, float lim) {
  const float a = -d2 * inv_two_h2;
  const float e = exp_neg(a > -8.0f ? a : -8.0f);  // max as the SIMD backends define it
  return d2 < lim ? e : 0.0f;
}

struct Kernel {
  float inv_two_h2;
  float h2;
  bool flat;
  float operator()(float d2) const {
    if (flat) return d2 < h2 ? 1.0f : 0.0f;
    // Truncated at 4 sigma (weight < 3.4e-4).
    return gauss(d2, inv_two_h2, 16.0f * h2);
  }
};

// exp_neg and gauss over four lanes through a SIMD backend: the same operations in the same
// order as the scalar versions above, so every backend gives their bits.
template <class B>
typename B::f4 exp_neg4(typename B::f4 x) {
  using f4 = typename B::f4;
  const f4 t = B::mul(x, B::set1(kLog2e));
  const f4 ti = B::to_float(B::trunc(t));
  const f4 fl = B::select(B::gt(ti, t), B::sub(ti, B::set1(1.0f)), ti);
  const f4 f = B::sub(t, fl);
  f4 p = B::set1(kExp2Poly[0]);
  for (int k = 1; k < 7; ++k) p = B::add(B::mul(p, f), B::set1(kExp2Poly[k]));
  const f4 scale = B::as_float(B::template shl<23>(B::iadd(B::trunc(fl), 127)));
  return B::mul(p, scale);
}

// Eight lanes as two four-lane halves: lane j of the sums takes votes j, j + 8, j + 16, ...
// The last partial block is padded with zero-weight votes (they add exact zeros), and the lanes
// are summed in a fixed order at the end: the result does not depend on the backend.
template <class B>
void shift_sums(const Vote* votes, int n, float inv, float lim, const Eigen::Vector3f& m, float& sw,
                float& sx, float& sy, float& sz) {
  static_assert(sizeof(Vote) == 4 * sizeof(float), "Vote is four packed floats");
  using f4 = typename B::f4;
  const f4 mx = B::set1(m.x()), my = B::set1(m.y()), mz = B::set1(m.z());
  const f4 vinv = B::set1(inv), vlim = B::set1(lim), floor8 = B::set1(-8.0f), zero = B::set1(0.f);
  f4 aw[2] = {zero, zero}, ax[2] = {zero, zero}, ay[2] = {zero, zero}, az[2] = {zero, zero};
  Vote pad[8];
  for (int i = 0; i < n; i += 8) {
    const Vote* blk = votes + i;
    if (i + 8 > n) {
      for (int j = 0; j < 8; ++j) pad[j] = i + j < n ? votes[i + j] : Vote{m, 0.0f};
      blk = pad;
    }
    const float* p = reinterpret_cast<const float*>(blk);
    for (int h = 0; h < 2; ++h) {
      f4 px, py, pz, pw;
      B::load_aos4(p + 16 * h, px, py, pz, pw);
      const f4 dx = B::sub(px, mx), dy = B::sub(py, my), dz = B::sub(pz, mz);
      const f4 d2 = B::add(B::add(B::mul(dx, dx), B::mul(dy, dy)), B::mul(dz, dz));
      const f4 e = exp_neg4<B>(B::max(B::mul(B::neg(d2), vinv), floor8));
      const f4 w = B::mul(pw, B::select(B::lt(d2, vlim), e, zero));
      aw[h] = B::add(aw[h], w);
      ax[h] = B::add(ax[h], B::mul(w, px));
      ay[h] = B::add(ay[h], B::mul(w, py));
      az[h] = B::add(az[h], B::mul(w, pz));
    }
  }
  float lw[8], lx[8], ly[8], lz[8];
  for (int h = 0; h < 2; ++h) {
    B::store(lw + 4 * h, aw[h]);
    B::store(lx + 4 * h, ax[h]);
    B::store(ly + 4 * h, ay[h]);
    B::store(lz + 4 * h, az[h]);
  }
  for (int j = 0; j < 8; ++j) {
    sw += lw[j];
    sx += lx[j];
    sy += ly[j];
    sz += lz[j];
  }
}

// Density-weighted mean of the votes around m; returns false if no vote is in reach.
// Checked = false when every vote is usable (the common case): the SIMD kernel (or its scalar
// reference, same bits) for the Gaussian kernel.
template <bool Checked>
bool shift(const Vote* votes, int n, const Kernel& k, bool scalar, const Eigen::Vector3f& m,
           Eigen::Vector3f& out, float& density) {
  float sw = 0.0f, sx = 0.0f, sy = 0.0f, sz = 0.0f;
  if (!Checked && !k.flat) {
    const float inv = k.inv_two_h2, lim = 16.0f * k.h2;
    bool avx2 = false;
#if defined(PALMTREE_HAVE_AVX2_KERNEL) && !defined(PALMTREE_SIMD_SCALAR)
    avx2 = !scalar && detail::cpu_has_avx2();
#endif
    if (avx2) {
      static_assert(sizeof(Vote) == 4 * sizeof(float), "Vote is four packed floats");
      const float mm[3] = {m.x(), m.y(), m.z()};
      float s4[4] = {sw, sx, sy, sz};
      detail::shift_sums_avx2(reinterpret_cast<const float*>(votes), n, inv, lim, mm, s4);
      sw = s4[0];
      sx = s4[1];
      sy = s4[2];
      sz = s4[3];
    } else if (scalar) {
      shift_sums<simd::Scalar>(votes, n, inv, lim, m, sw, sx, sy, sz);
    } else {
      shift_sums<simd::Native>(votes, n, inv, lim, m, sw, sx, sy, sz);
    }
  } else {
    for (int i = 0; i < n; ++i) {
      const Vote& v = votes[i];
      if (Checked && !usable(v)) continue;
      const float dx = v.pos.x() - m.x(), dy = v.pos.y() - m.y(), dz = v.pos.z() - m.z();
      const float w = v.weight * k(dx * dx + dy * dy + dz * dz);
      sw += w;
      sx += w * v.pos.x();
      sy += w * v.pos.y();
      sz += w * v.pos.z();
    }
  }
  density = sw;
  if (!(sw > 0.0f)) return false;
  out = Eigen::Vector3f(sx / sw, sy / sw, sz / sw);
  return true;
}

template <bool Checked>
float density_at(const Vote* votes, int n, const Kernel& k, const Eigen::Vector3f& m) {
  float sw = 0.0f;
  for (int i = 0; i < n; ++i) {
    if (Checked && !usable(votes[i])) continue;
    sw += votes[i].weight * k((votes[i].pos - m).squaredNorm());
  }
  return sw;
}

// The support at m: the kernel-weighted sum of the weights, through shift's kernels (the SIMD
// ones when every vote is usable: a fifth of the scalar loop's instructions; the same bits on
// every backend).
float density(const Vote* votes, int n, const Kernel& k, bool scalar, const Eigen::Vector3f& m,
              bool all_usable) {
  Eigen::Vector3f unused;
  float dens = 0.0f;
  if (all_usable)
    shift<false>(votes, n, k, scalar, m, unused, dens);
  else
    shift<true>(votes, n, k, scalar, m, unused, dens);
  return dens;
}

// One seed's climb, m moved in place: mean-shift steps until one is shorter than the tolerance
// (that step counted), no vote is in reach, max_iter steps, or merged(m) says the path reached
// an earlier seed's mode (then true). *iterations: the steps counted.
template <class Merged>
bool climb(const Vote* votes, int n, const Kernel& k, bool scalar, bool all_usable, float tol2,
           int max_iter, Eigen::Vector3f& m, int* iterations, Merged merged) {
  int it = 0;
  bool hit = false;
  for (; it < max_iter; ++it) {
    Eigen::Vector3f next;
    float dens = 0.0f;
    const bool ok = all_usable ? shift<false>(votes, n, k, scalar, m, next, dens)
                               : shift<true>(votes, n, k, scalar, m, next, dens);
    if (!ok) break;
    const float step2 = (next - m).squaredNorm();
    m = next;
    if (merged(m)) {
      hit = true;
      break;
    }
    if (step2 < tol2) {
      ++it;
      break;
    }
  }
  *iterations = it;
  return hit;
}

}  // namespace

MeanShiftResult mean_shift(const Vote* votes, int n, const MeanShiftParams& params) {
  MeanShiftResult res;
  if (votes == nullptr || n <= 0) return res;
  double tw = 0.0, mx = 0.0, my = 0.0, mz = 0.0;
  bool all_usable = true;
  for (int i = 0; i < n; ++i) {
    if (!usable(votes[i])) {
      all_usable = false;
      continue;
    }
    const double w = votes[i].weight;
    tw += w;
    mx += w * votes[i].pos.x();
    my += w * votes[i].pos.y();
    mz += w * votes[i].pos.z();
  }
  if (!(tw > 0.0)) return res;
  res.total_weight = static_cast<float>(tw);

  const float h =
      std::isfinite(params.bandwidth) && params.bandwidth > 1e-3f ? params.bandwidth : 1e-3f;
  const Kernel k{1.0f / (2.0f * h * h), h * h, params.flat_kernel};
  const int num_seeds = std::clamp(params.num_seeds, 1, kMaxMeanShiftSeeds);
  const float tol2 = params.tolerance * params.tolerance;
  const int max_iter = std::max(params.max_iterations, 1);

  // --- seeds -------------------------------------------------------------------------------
  Eigen::Vector3f seeds[kMaxMeanShiftSeeds];
  int ns = 0;
  seeds[ns++] = Eigen::Vector3f(static_cast<float>(mx / tw), static_cast<float>(my / tw),
                                static_cast<float>(mz / tw));
  const int rest = num_seeds - 1;
  const int top = (rest + 1) / 2;
  // Top-weighted votes by insertion into a small sorted list (weight desc, index asc).
  int top_idx[kMaxMeanShiftSeeds];
  int ntop = 0;
  if (top > 0) {
    for (int i = 0; i < n; ++i) {
      if (!usable(votes[i])) continue;
      const float w = votes[i].weight;
      if (ntop == top && !(w > votes[top_idx[ntop - 1]].weight)) continue;
      int j = ntop < top ? ntop++ : ntop - 1;
      while (j > 0 && votes[top_idx[j - 1]].weight < w) {
        top_idx[j] = top_idx[j - 1];
        --j;
      }
      top_idx[j] = i;
    }
    for (int j = 0; j < ntop; ++j) seeds[ns++] = votes[top_idx[j]].pos;
  }
  const int strata = rest - top;
  for (int s = 0; s < strata && ns < kMaxMeanShiftSeeds; ++s) {
    const int b = static_cast<int>(static_cast<long long>(n) * s / strata);
    const int e = static_cast<int>(static_cast<long long>(n) * (s + 1) / strata);
    int best = -1;
    for (int i = b; i < e; ++i) {
      if (usable(votes[i]) && (best < 0 || votes[i].weight > votes[best].weight)) best = i;
    }
    if (best >= 0) seeds[ns++] = votes[best].pos;
  }

  // --- climb ---------------------------------------------------------------------------------
  // A seed whose path comes within merge distance of an earlier seed's mode would climb to the
  // same mode: it stops there and is not counted again (same result, fewer iterations). Half a
  // bandwidth (a tenth until 25 Dec 2026): two modes of a Gaussian density with this bandwidth
  // lie at least about two bandwidths apart (two equal clusters give one mode when nearer), so
  // a point within h / 2 of a mode is in its basin; it saves a twentieth of the frame's
  // instructions and leaves the tuning sets' errors as they were (docs/runtime.md).
  const float merge2 = 0.25f * h * h;  // (h / 2)^2
  Eigen::Vector3f modes[kMaxMeanShiftSeeds];
  int nmodes = 0;
  bool have = false;
  auto near_mode = [&](const Eigen::Vector3f& x) {
    for (int q = 0; q < nmodes; ++q)
      if ((x - modes[q]).squaredNorm() < merge2) return true;
    return false;
  };
  for (int s = 0; s < ns; ++s) {
    Eigen::Vector3f m = seeds[s];
    // A seed that starts within merge distance of a mode is that mode's (no climb).
    if (near_mode(m)) continue;
    int it = 0;
    const bool merged =
        climb(votes, n, k, params.scalar_kernels, all_usable, tol2, max_iter, m, &it, near_mode);
    if (merged) continue;
    modes[nmodes++] = m;
    const float support = density(votes, n, k, params.scalar_kernels, m, all_usable);
    if (!have || support > res.support) {
      res.mode = m;
      res.support = support;
      res.iterations = it;
      have = true;
    }
  }
  res.valid = have && res.support > 0.0f;
  if (!res.valid) {
    // No seed reached any vote (cannot happen with finite votes and a seed on a vote, but be
    // defined): fall back to the weighted mean.
    res.mode = seeds[0];
    res.valid = true;
    res.support = density_at<true>(votes, n, k, res.mode);
  }
  return res;
}

MeanShiftResult mean_shift_from(const Vote* votes, int n, const Eigen::Vector3f& seed,
                                const MeanShiftParams& params) {
  MeanShiftResult res;
  if (votes == nullptr || n <= 0 || !seed.allFinite()) return res;
  double tw = 0.0;
  bool all_usable = true;
  for (int i = 0; i < n; ++i) {
    if (!usable(votes[i])) {
      all_usable = false;
      continue;
    }
    tw += votes[i].weight;
  }
  if (!(tw > 0.0)) return res;
  res.total_weight = static_cast<float>(tw);
  const float h =
      std::isfinite(params.bandwidth) && params.bandwidth > 1e-3f ? params.bandwidth : 1e-3f;
  const Kernel k{1.0f / (2.0f * h * h), h * h, params.flat_kernel};
  const float tol2 = params.tolerance * params.tolerance;
  const int max_iter = std::max(params.max_iterations, 1);
  Eigen::Vector3f m = seed;
  int it = 0;
  climb(votes, n, k, params.scalar_kernels, all_usable, tol2, max_iter, m, &it,
        [](const Eigen::Vector3f&) { return false; });
  res.mode = m;
  res.iterations = it;
  res.support = density(votes, n, k, params.scalar_kernels, m, all_usable);
  res.valid = res.support > 0.0f;
  return res;
}

}  // namespace palmtree
