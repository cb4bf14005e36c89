#include <palmtree/depth_repair.h>
#include <palmtree/simd.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>

namespace palmtree {

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

inline bool measured(float z) { return z > 0.f && z < kInf; }

// One pixel of the flying-pixel rule: the depth z takes, given its row neighbours a, b and
// column neighbours c, d as given (z itself when no rule applies).
inline float fly_pixel(float z, float a, float b, float c, float d, float step, float empty_step) {
  auto axis = [&](float p, float q) {
    const bool mp = measured(p), mq = measured(q);
    const float lo = z - p, hi = q - z;
    if (mp && mq && ((lo > step && hi > step) || (lo < -step && hi < -step))) return p < q ? p : q;
    const float n = mp ? p : q;
    return mp != mq && z - n > empty_step ? n : z;
  };
  const float h = axis(a, b), v = axis(c, d);
  return h < v ? h : v;
}

// One row of the flying-pixel rule over u in [u0, u1), from the row as given (cur) and the rows
// above and below as given: out[u] (the row itself, holding cur's values) takes a moved
// pixel's depth; returns the pixels moved (a moved pixel only ever moves nearer). Four lanes
// at a time (simd.h), the same values as fly_pixel.
template <class S>
int fly_row(const float* up, const float* cur, const float* down, float* out, int u0, int u1,
            float step, float empty_step) {
  using F = typename S::f;
  using M = typename S::m;
  const F zero = S::set1(0.f), inf = S::set1(kInf), st = S::set1(step), nst = S::set1(-step),
          es = S::set1(empty_step), t0 = S::set1(std::min(step, empty_step));
  int moved = 0, u = u0;
  for (; u + 4 <= u1; u += 4) {
    const F z = S::load(cur + u);
    const M mz = S::mand(S::gt(z, zero), S::lt(z, inf));
    if (!S::any(mz)) continue;  // nothing measured (a hand's background)
    const F pa = S::load(cur + u - 1), pb = S::load(cur + u + 1), pc = S::load(up + u),
            pd = S::load(down + u);
    // A rule can fire only beside a neighbour more than the smaller step away, unmeasured
    // (0, NaN, infinite: never within it) or not: the rest of a surface is skipped here.
    auto far = [&](F q) { return S::mnot(S::le(S::max(S::sub(z, q), S::sub(q, z)), t0)); };
    if (!S::any(S::mand(mz, S::mor(S::mor(far(pa), far(pb)), S::mor(far(pc), far(pd)))))) continue;
    auto axis = [&](F p, F q) {
      const M mp = S::mand(S::gt(p, zero), S::lt(p, inf));
      const M mq = S::mand(S::gt(q, zero), S::lt(q, inf));
      const F lo = S::sub(z, p), hi = S::sub(q, z);
      const M between = S::mand(S::mand(mp, mq), S::mor(S::mand(S::gt(lo, st), S::gt(hi, st)),
                                                        S::mand(S::lt(lo, nst), S::lt(hi, nst))));
      const F n = S::select(mp, p, q);
      const M one = S::mor(S::mand(mp, S::mnot(mq)), S::mand(S::mnot(mp), mq));
      const M beside = S::mand(one, S::gt(S::sub(z, n), es));
      return S::select(between, S::min(p, q), S::select(beside, n, z));
    };
    const F r = S::min(axis(pa, pb), axis(pc, pd));
    const M m = S::mand(mz, S::lt(r, z));
    const int bits = S::bits(m);
    if (bits == 0) continue;
    S::store(out + u, S::select(m, r, z));
    moved += std::popcount(static_cast<unsigned>(bits));
  }
  for (; u < u1; ++u) {
    const float z = cur[u];
    const float r = fly_pixel(z, cur[u - 1], cur[u + 1], up[u], down[u], step, empty_step);
    if (measured(z) && r < z) {
      out[u] = r;
      ++moved;
    }
  }
  return moved;
}

}  // namespace

DepthRepairCount repair_depth(float* d, int w, int h, float fx, const DepthRepair& p, float* rows) {
  DepthRepairCount c;
  if (d == nullptr || rows == nullptr || w < 3 || h < 3 || !p.enabled) return c;
  const std::size_t W = static_cast<std::size_t>(w);
  if (p.fly_step > 0.f || p.fly_empty_step > 0.f) {
    // (A rule that is off never fires: its step is infinite.)
    const float step = p.fly_step > 0.f ? p.fly_step : kInf;
    const float empty_step = p.fly_empty_step > 0.f ? p.fly_empty_step : kInf;
    float* prev = rows;     // row v - 1 as given
    float* cur = rows + W;  // row v as given
    std::memcpy(prev, d, W * sizeof(float));
    for (int v = 1; v + 1 < h; ++v) {
      float* row = d + static_cast<std::size_t>(v) * W;
      std::memcpy(cur, row, W * sizeof(float));
      c.flying += fly_row<simd::Native>(prev, cur, row + W, row, 1, w - 1, step, empty_step);
      std::swap(prev, cur);
    }
  }
  if (p.shadow_baseline_mm > 0.f && p.shadow_side != 0 && fx > 0.f) {
    const float fb = fx * p.shadow_baseline_mm;
    for (int v = 1; v + 1 < h; ++v) {
      float* row = d + static_cast<std::size_t>(v) * W;
      int u = 0;
      while (u < w) {
        if (measured(row[u])) {
          ++u;
          continue;
        }
        const int s = u;
        while (u < w && !measured(row[u])) ++u;
        if (s == 0 || u == w) continue;  // not measured at both ends
        const float zl = row[s - 1], zr = row[u];
        const float zn = std::min(zl, zr), zf = std::max(zl, zr);
        if (!(zf - zn > p.shadow_min_step_mm)) continue;
        if (p.shadow_side > 0 ? !(zr < zl) : !(zl < zr)) continue;  // the near end's side
        const float width = fb * (1.f / zn - 1.f / zf) + 1.f;
        if (static_cast<float>(u - s) > width) continue;
        // The pixel beside the near end stays missing: the fill never joins the near surface
        // to the far one (segmentation's components stay as they were).
        const int a = p.shadow_side > 0 ? s : s + 1, b = p.shadow_side > 0 ? u - 1 : u;
        std::fill(row + a, row + b, zf);
        c.shadow += b - a;
      }
    }
  }
  return c;
}

}  // namespace palmtree
