#include <palmtree/meanshift.h>

#include <algorithm>
#include <cmath>

namespace palmtree {
namespace {

bool usable(const Vote& v) {
  return v.weight > 0.0f && std::isfinite(v.weight) && v.pos.allFinite();
}

struct Kernel {
  float inv_two_h2;
  float h2;
  bool flat;
  float operator()(float d2) const {
    if (flat) return d2 < h2 ? 1.0f : 0.0f;
    // Truncated at 4 sigma (weight < 3.4e-4).
    return d2 < 16.0f * h2 ? std::exp(-d2 * inv_two_h2) : 0.0f;
  }
};

// Density-weighted mean of the votes around m; returns false if no vote is in reach.
bool shift(const Vote* votes, int n, const Kernel& k, const Eigen::Vector3f& m,
           Eigen::Vector3f& out, float& density) {
  double sw = 0.0, sx = 0.0, sy = 0.0, sz = 0.0;
  for (int i = 0; i < n; ++i) {
    const Vote& v = votes[i];
    if (!usable(v)) continue;
    const float w = v.weight * k((v.pos - m).squaredNorm());
    sw += w;
    sx += static_cast<double>(w) * v.pos.x();
    sy += static_cast<double>(w) * v.pos.y();
    sz += static_cast<double>(w) * v.pos.z();
  }
  density = static_cast<float>(sw);
  if (!(sw > 0.0)) return false;
  out = Eigen::Vector3f(static_cast<float>(sx / sw), static_cast<float>(sy / sw),
                        static_cast<float>(sz / sw));
  return true;
}

float density_at(const Vote* votes, int n, const Kernel& k, const Eigen::Vector3f& m) {
  double sw = 0.0;
  for (int i = 0; i < n; ++i) {
    if (!usable(votes[i])) continue;
    sw += votes[i].weight * k((votes[i].pos - m).squaredNorm());
  }
  return static_cast<float>(sw);
}

}  // namespace

MeanShiftResult mean_shift(const Vote* votes, int n, const MeanShiftParams& params) {
  MeanShiftResult res;
  if (votes == nullptr || n <= 0) return res;
  double tw = 0.0, mx = 0.0, my = 0.0, mz = 0.0;
  for (int i = 0; i < n; ++i) {
    if (!usable(votes[i])) continue;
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
  bool have = false;
  for (int s = 0; s < ns; ++s) {
    Eigen::Vector3f m = seeds[s];
    int it = 0;
    for (; it < max_iter; ++it) {
      Eigen::Vector3f next;
      float dens = 0.0f;
      if (!shift(votes, n, k, m, next, dens)) break;
      const float step2 = (next - m).squaredNorm();
      m = next;
      if (step2 < tol2) {
        ++it;
        break;
      }
    }
    const float support = density_at(votes, n, k, m);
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
    res.support = density_at(votes, n, k, res.mode);
  }
  return res;
}

}  // namespace palmtree
