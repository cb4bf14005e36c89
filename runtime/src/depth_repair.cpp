#include <palmtree/depth_repair.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace palmtree {

namespace {

inline bool measured(float z) { return z > 0.f && z < std::numeric_limits<float>::infinity(); }

// The depth the flying-pixel rule gives z between a and b along one axis (z itself when the
// rule does not apply).
inline float fly_axis(float a, float z, float b, float step, float empty_step) {
  const bool ma = measured(a), mb = measured(b);
  if (ma && mb) {
    if (step > 0.f && (std::min(z - a, b - z) > step || std::max(z - a, b - z) < -step))
      return std::min(a, b);
    return z;
  }
  if (ma != mb && empty_step > 0.f) {
    const float n = ma ? a : b;
    if (z - n > empty_step) return n;
  }
  return z;
}

}  // namespace

DepthRepairCount repair_depth(float* d, int w, int h, float fx, const DepthRepair& p, float* rows) {
  DepthRepairCount c;
  if (d == nullptr || rows == nullptr || w < 3 || h < 3 || !p.enabled) return c;
  const std::size_t W = static_cast<std::size_t>(w);
  if (p.fly_step > 0.f || p.fly_empty_step > 0.f) {
    float* prev = rows;     // row v - 1 as given
    float* cur = rows + W;  // row v as given
    std::memcpy(prev, d, W * sizeof(float));
    for (int v = 1; v + 1 < h; ++v) {
      float* row = d + static_cast<std::size_t>(v) * W;
      const float* next = row + W;  // not changed yet
      std::memcpy(cur, row, W * sizeof(float));
      for (int u = 1; u + 1 < w; ++u) {
        const float z = cur[u];
        if (!measured(z)) continue;
        const float zh = fly_axis(cur[u - 1], z, cur[u + 1], p.fly_step, p.fly_empty_step);
        const float zv = fly_axis(prev[u], z, next[u], p.fly_step, p.fly_empty_step);
        const float r = std::min(zh, zv);
        if (r != z) {
          row[u] = r;
          ++c.flying;
        }
      }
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
