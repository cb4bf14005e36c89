// The depth repair (depth_repair.h): flying pixels and projector shadows.
#include <palmtree/depth_repair.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

using palmtree::DepthRepair;
using palmtree::DepthRepairCount;
using palmtree::repair_depth;

namespace {

struct Img {
  int w, h;
  std::vector<float> d;
  Img(int w_, int h_, float z) : w(w_), h(h_), d(static_cast<std::size_t>(w_) * h_, z) {}
  float& at(int u, int v) { return d[static_cast<std::size_t>(v) * w + u]; }
  DepthRepairCount repair(const DepthRepair& p, float fx = 240.f) {
    std::vector<float> rows(palmtree::kRepairScratchRows * static_cast<std::size_t>(w), -7.f);
    return repair_depth(d.data(), w, h, fx, p, rows.data());
  }
};

DepthRepair flying_only() {
  DepthRepair p;
  p.shadow_side = 0;
  return p;
}

DepthRepair shadows_only() {
  DepthRepair p;
  p.shadow_side = 1;
  p.fly_step = 0.f;
  p.fly_empty_step = 0.f;
  return p;
}

}  // namespace

TEST_CASE("depth repair: a flying pixel between two surfaces takes the nearer one's depth",
          "[depth_repair]") {
  // Columns 0-4 a near surface at 400 mm, 6-11 a far one at 700; column 5 mixed.
  Img im(12, 5, 700.f);
  for (int v = 0; v < 5; ++v)
    for (int u = 0; u < 5; ++u) im.at(u, v) = 400.f;
  for (int v = 0; v < 5; ++v) im.at(5, v) = 560.f;
  const DepthRepairCount c = im.repair(flying_only());
  CHECK(c.flying == 3);  // rows 1-3 (the border rows are never changed)
  CHECK(c.shadow == 0);
  CHECK(im.at(5, 0) == 560.f);
  for (int v = 1; v < 4; ++v) CHECK(im.at(5, v) == 400.f);
  CHECK(im.at(5, 4) == 560.f);
  CHECK(im.at(4, 2) == 400.f);
  CHECK(im.at(6, 2) == 700.f);
}

TEST_CASE("depth repair: the tests read the frame as given, not as repaired", "[depth_repair]") {
  // Two flying pixels in a row between 400 and 700: 500 lies between 400 and 600, 600 between
  // 500 and 700; each moves to its nearer neighbour as given (400 and 500), not to the other's
  // repaired depth.
  Img im(8, 3, 700.f);
  for (int v = 0; v < 3; ++v) {
    for (int u = 0; u < 3; ++u) im.at(u, v) = 400.f;
    im.at(3, v) = 500.f;
    im.at(4, v) = 600.f;
  }
  const DepthRepairCount c = im.repair(flying_only());
  CHECK(c.flying == 2);
  CHECK(im.at(3, 1) == 400.f);
  CHECK(im.at(4, 1) == 500.f);
}

TEST_CASE("depth repair: a pixel far behind its only measured neighbour", "[depth_repair]") {
  Img im(7, 3, 0.f);
  for (int v = 0; v < 3; ++v)
    for (int u = 0; u < 3; ++u) im.at(u, v) = 400.f;
  im.at(3, 1) = 470.f;  // 70 mm behind its left neighbour, nothing to its right
  DepthRepair p = flying_only();
  CHECK(im.repair(p).flying == 1);
  CHECK(im.at(3, 1) == 400.f);
  im.at(3, 1) = 440.f;  // 40 mm: within fly_empty_step, a steep edge
  CHECK(im.repair(p).flying == 0);
  CHECK(im.at(3, 1) == 440.f);
  im.at(3, 1) = 470.f;
  p.fly_empty_step = 0.f;  // off
  CHECK(im.repair(p).flying == 0);
  CHECK(im.at(3, 1) == 470.f);
}

TEST_CASE("depth repair: surfaces and slopes keep their depths", "[depth_repair]") {
  Img im(16, 16, 0.f);
  for (int v = 0; v < 16; ++v)
    for (int u = 0; u < 16; ++u) im.at(u, v) = 300.f + 20.f * static_cast<float>(u);  // 20 mm/px
  im.at(7, 7) = 0.f;  // a hole in it: its neighbours are not flying either
  const std::vector<float> before = im.d;
  DepthRepair p;
  p.shadow_side = 1;
  const DepthRepairCount c = im.repair(p);
  CHECK(c.flying == 0);
  // The hole's ends (420 and 460 mm) differ by 40 mm and 1 px fits a 100 mm baseline, but its
  // near end is on the left: no projector shadow for side +1.
  CHECK(c.shadow == 0);
  CHECK(im.d == before);
}

TEST_CASE("depth repair: a projector shadow left of a near edge is filled", "[depth_repair]") {
  // Far surface at 600 mm, a near one at 400 from column 20; the shadow: columns 14-19 missing.
  // Its width for a 60 mm baseline at f 240: 240 x 60 x (1/400 - 1/600) = 12 px; 6 fits.
  Img im(32, 6, 600.f);
  for (int v = 0; v < 6; ++v) {
    for (int u = 20; u < 32; ++u) im.at(u, v) = 400.f;
    for (int u = 14; u < 20; ++u) im.at(u, v) = 0.f;
  }
  Img side = im;
  const DepthRepairCount c = im.repair(shadows_only());
  CHECK(c.shadow == 5 * 4);  // rows 1-4, the pixel beside the near end left out
  CHECK(c.flying == 0);
  for (int u = 14; u < 19; ++u) {
    CHECK(im.at(u, 2) == 600.f);  // the far end's depth
    CHECK(im.at(u, 0) == 0.f);    // border rows unchanged
  }
  // Beside the near edge the run stays missing: the fill never joins the two surfaces.
  CHECK(im.at(19, 2) == 0.f);
  // The same run mirrored, for a projector at -x.
  Img mir(32, 6, 600.f);
  for (int v = 0; v < 6; ++v)
    for (int u = 0; u < 32; ++u) mir.at(31 - u, v) = side.at(u, v);
  DepthRepair neg = shadows_only();
  neg.shadow_side = -1;
  CHECK(mir.repair(neg).shadow == 5 * 4);
  for (int u = 0; u < 32; ++u) CHECK(mir.at(31 - u, 2) == im.at(u, 2));
  // The projector on the other side (a mirrored frame): this run is no shadow.
  DepthRepair m = shadows_only();
  m.shadow_side = -1;
  CHECK(side.repair(m).shadow == 0);
  // Unknown side (the default): no fill.
  m.shadow_side = 0;
  CHECK(side.repair(m).shadow == 0);
  CHECK(DepthRepair{}.shadow_side == 0);
  // Too wide for the largest baseline: 240 x 100 x (1/400 - 1/600) + 1 = 21 px < 24.
  Img wide(40, 4, 600.f);
  for (int v = 0; v < 4; ++v) {
    for (int u = 30; u < 40; ++u) wide.at(u, v) = 400.f;
    for (int u = 6; u < 30; ++u) wide.at(u, v) = 0.f;
  }
  CHECK(wide.repair(shadows_only()).shadow == 0);
}

TEST_CASE("depth repair: a gap between two surfaces at one depth stays open", "[depth_repair]") {
  // Two fingers at 400 and 405 mm with 3 px of nothing between them; and a gap open at the
  // frame's edge.
  Img im(20, 4, 0.f);
  for (int v = 0; v < 4; ++v) {
    for (int u = 2; u < 8; ++u) im.at(u, v) = 405.f;
    for (int u = 11; u < 17; ++u) im.at(u, v) = 400.f;
  }
  const std::vector<float> before = im.d;
  CHECK(im.repair(shadows_only()).shadow == 0);
  CHECK(im.d == before);
}

TEST_CASE("depth repair: missing, NaN and infinite depths; off; degenerate frames",
          "[depth_repair]") {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  Img im(6, 5, 400.f);
  im.at(2, 2) = nan;
  im.at(3, 2) = inf;
  im.at(2, 1) = -5.f;
  const DepthRepairCount c = im.repair(DepthRepair{});
  CHECK(c.flying == 0);
  CHECK(std::isnan(im.at(2, 2)));  // not measured: never a flying pixel, never a run's end
  CHECK(std::isinf(im.at(3, 2)));
  DepthRepair off;
  off.enabled = false;
  Img f(12, 5, 700.f);
  for (int v = 0; v < 5; ++v) f.at(5, v) = 560.f;
  for (int v = 0; v < 5; ++v)
    for (int u = 0; u < 5; ++u) f.at(u, v) = 400.f;
  const std::vector<float> before = f.d;
  CHECK(f.repair(off).flying == 0);
  CHECK(f.d == before);
  std::vector<float> rows(palmtree::kRepairScratchRows * 4);
  CHECK(repair_depth(nullptr, 4, 4, 240.f, DepthRepair{}, rows.data()).flying == 0);
  std::vector<float> two(2 * 2, 400.f);
  CHECK(repair_depth(two.data(), 2, 2, 240.f, DepthRepair{}, rows.data()).flying == 0);
}

TEST_CASE("depth repair: random frames against a pixel-by-pixel reference", "[depth_repair]") {
  // The reference: every interior pixel against its neighbours in the frame as given.
  auto measured = [](float z) { return z > 0.f && z < std::numeric_limits<float>::infinity(); };
  auto reference = [&](const std::vector<float>& in, int w, int h, const DepthRepair& p) {
    std::vector<float> out = in;
    for (int v = 1; v + 1 < h; ++v)
      for (int u = 1; u + 1 < w; ++u) {
        const float z = in[static_cast<std::size_t>(v) * w + u];
        if (!measured(z)) continue;
        float r = z;
        const float nb[2][2] = {{in[static_cast<std::size_t>(v) * w + u - 1],
                                 in[static_cast<std::size_t>(v) * w + u + 1]},
                                {in[static_cast<std::size_t>(v - 1) * w + u],
                                 in[static_cast<std::size_t>(v + 1) * w + u]}};
        for (const auto& ab : nb) {
          const float a = ab[0], b = ab[1];
          if (measured(a) && measured(b)) {
            const bool between = (z - a > p.fly_step && b - z > p.fly_step) ||
                                 (a - z > p.fly_step && z - b > p.fly_step);
            if (p.fly_step > 0.f && between) r = std::min(r, std::min(a, b));
          } else if (measured(a) != measured(b) && p.fly_empty_step > 0.f) {
            const float n = measured(a) ? a : b;
            if (z - n > p.fly_empty_step) r = std::min(r, n);
          }
        }
        out[static_cast<std::size_t>(v) * w + u] = r;
      }
    return out;
  };
  std::uint32_t s = 12345;
  auto rnd = [&s]() {
    s = s * 1664525u + 1013904223u;
    return static_cast<float>(s >> 8) / 16777216.f;
  };
  for (int trial = 0; trial < 40; ++trial) {
    const int w = 5 + trial % 23, h = 3 + trial % 11;
    Img im(w, h, 0.f);
    for (float& z : im.d) {
      const float q = rnd();
      z = q < 0.25f  ? 0.f
          : q < 0.6f ? 400.f + 10.f * rnd()
          : q < 0.8f ? 700.f
                     : 400.f + 400.f * rnd();
    }
    if (trial % 5 == 0)
      im.d[static_cast<std::size_t>(w + 1)] = std::numeric_limits<float>::quiet_NaN();
    DepthRepair p = flying_only();
    if (trial % 3 == 1) p.fly_empty_step = 0.f;
    if (trial % 3 == 2) p.fly_step = 0.f;
    const std::vector<float> want = reference(im.d, w, h, p);
    int moved = 0;
    for (std::size_t i = 0; i < want.size(); ++i)
      moved += measured(im.d[i]) && want[i] != im.d[i] ? 1 : 0;
    INFO("trial " << trial << " (" << w << " x " << h << ")");
    const DepthRepairCount c = im.repair(p);
    CHECK(c.flying == moved);
    for (std::size_t i = 0; i < want.size(); ++i)
      CHECK((im.d[i] == want[i] || (std::isnan(im.d[i]) && std::isnan(want[i]))));
  }
}
