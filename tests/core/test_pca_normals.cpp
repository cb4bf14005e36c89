// PCA normals on analytic scenes with exact normals.
#include <palmtree/normals.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <catch2/catch.hpp>
#include <cstring>
#include <numeric>

#include "scenes.h"

using palmtree::PcaNormalParams;
using palmtree::PcaNormals;
using palmtree::test::angle_deg;
using palmtree::test::Scene;
using palmtree::test::tilted;

namespace {

struct Result {
  std::vector<float> n;
  std::vector<std::uint8_t> edge;
  int count = 0;
  palmtree::NormalStats stats;
};

Result run(const Scene& s, const PcaNormalParams& p = {}, int init_w = 320, int init_h = 240) {
  PcaNormals pca;
  REQUIRE(pca.init(init_w, init_h, p));
  Result r;
  r.n.assign(3 * s.depth.size(), -7.f);
  r.edge.assign(s.depth.size(), 9);
  r.count = pca.compute(s.view(), s.mask.data(), r.n.data(), r.edge.data());
  r.stats = pca.stats();
  return r;
}

// Chebyshev distance of each pixel to the nearest non-mask pixel (or the image border).
std::vector<int> inset(const Scene& s) {
  std::vector<int> d(s.depth.size(), 0);
  for (int v = 0; v < s.H(); ++v)
    for (int u = 0; u < s.W(); ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * s.W() + u;
      if (!s.mask[i]) continue;
      int best = 1000;
      for (int dv = -12; dv <= 12; ++dv)
        for (int du = -12; du <= 12; ++du) {
          const int x = u + du, y = v + dv;
          const bool off = x < 0 || y < 0 || x >= s.W() || y >= s.H() ||
                           !s.mask[static_cast<std::size_t>(y) * s.W() + x];
          if (off) best = std::min(best, std::max(std::abs(du), std::abs(dv)));
        }
      d[i] = best;
    }
  return d;
}

struct ErrStats {
  double mean = 0, max = 0;
  int n = 0, missing = 0;
};

// Error over mask pixels at least `min_inset` from the silhouette.
ErrStats errors(const Scene& s, const Result& r, int min_inset) {
  const auto d = inset(s);
  ErrStats e;
  for (std::size_t i = 0; i < s.depth.size(); ++i) {
    if (!s.mask[i] || d[i] < min_inset) continue;
    const float* n = &r.n[3 * i];
    if (n[0] == 0.f && n[1] == 0.f && n[2] == 0.f) {
      ++e.missing;
      continue;
    }
    const double a = angle_deg(n, &s.normals[3 * i]);
    e.mean += a;
    e.max = std::max(e.max, a);
    ++e.n;
  }
  if (e.n) e.mean /= e.n;
  return e;
}

bool is_zero(const float* n) { return n[0] == 0.f && n[1] == 0.f && n[2] == 0.f; }

auto disc(float cu, float cv, float rad) {
  return [=](int u, int v) { return (u - cu) * (u - cu) + (v - cv) * (v - cv) <= rad * rad; };
}

}  // namespace

TEST_CASE("pca: bad parameters are refused") {
  PcaNormals pca;
  CHECK_FALSE(pca.init(0, 240));
  CHECK_FALSE(pca.init(320, 240, PcaNormalParams{1.f, 15.f, 4}));
  CHECK_FALSE(pca.init(320, 240, PcaNormalParams{10.f, 15.f, 2}));
  CHECK_FALSE(pca.init(320, 240, PcaNormalParams{10.f, -1.f, 4}));
  REQUIRE(pca.init(320, 240));
  CHECK_FALSE(pca.set_params(PcaNormalParams{40.f, 15.f, 4}));
  CHECK(pca.params().radius_mm == PcaNormalParams{}.radius_mm);
  PcaNormalParams bad;
  bad.ray_noise_ratio = -1.f;
  CHECK_FALSE(pca.set_params(bad));
  Scene s;
  std::vector<float> n(3 * s.depth.size());
  CHECK(pca.compute(s.view(), nullptr, n.data()) == -1);
  CHECK(pca.compute(s.view(), s.mask.data(), nullptr) == -1);
  PcaNormals never_init;
  CHECK(never_init.compute(s.view(), s.mask.data(), n.data()) == -1);
}

TEST_CASE("pca: tilted planes, noise-free, < 2 deg inside") {
  for (float z : {300.f, 500.f, 800.f})
    for (float tilt : {0.f, 30.f, 60.f})
      for (float about_x : {0.f, 40.f}) {
        Scene s;
        s.plane({0, 0, z}, tilted(tilt, about_x), disc(160, 120, 60));
        const Result r = run(s);
        const ErrStats e = errors(s, r, 2);
        INFO("z " << z << " tilt " << tilt << " about x " << about_x);
        CHECK(e.n > 1000);
        CHECK(e.missing == 0);
        CHECK(e.max < 2.0);
      }
}

TEST_CASE("pca: tilted planes with 1 mm depth noise, < 6 deg mean inside") {
  for (float z : {350.f, 500.f, 700.f})
    for (float tilt : {0.f, 30.f, 60.f}) {
      Scene s;
      s.plane({0, 0, z}, tilted(tilt, 20.f), disc(160, 120, 60));
      s.add_noise(1.f, 3u);
      const Result r = run(s);
      const ErrStats e = errors(s, r, 2);
      INFO("z " << z << " tilt " << tilt << " mean " << e.mean);
      CHECK(e.missing == 0);
      CHECK(e.mean < 6.0);
    }
}

TEST_CASE("pca: spheres, < 5 deg inside") {
  for (float z : {400.f, 600.f}) {
    Scene s;
    s.sphere({10, -5, z}, 60.f);
    const Result r = run(s);
    const ErrStats e = errors(s, r, 3);
    INFO("z " << z << " mean " << e.mean << " max " << e.max);
    CHECK(e.n > 500);
    CHECK(e.missing == 0);
    CHECK(e.mean < 5.0);
    CHECK(e.max < 10.0);
  }
}

TEST_CASE("pca: normals face the camera, and silhouette normals are in-plane and outward") {
  Scene s;
  s.sphere({0, 0, 500}, 50.f);
  s.plane({0, 0, 560}, tilted(20, 10), disc(200, 150, 50));  // partly behind the sphere
  s.add_noise(0.5f, 5u);
  const Result r = run(s);
  int edges = 0;
  for (int v = 0; v < s.H(); ++v)
    for (int u = 0; u < s.W(); ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * s.W() + u;
      const float* n = &r.n[3 * i];
      if (!s.mask[i]) {
        REQUIRE(is_zero(n));
        REQUIRE(r.edge[i] == 0);
        continue;
      }
      const bool sil = palmtree::is_silhouette(s.mask.data(), s.W(), s.H(), u, v);
      REQUIRE(r.edge[i] == (sil ? 1 : 0));
      if (is_zero(n)) continue;
      REQUIRE(std::fabs(std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) - 1.f) < 1e-4f);
      if (sil) {
        ++edges;
        REQUIRE(n[2] == 0.f);
        // Outward: toward an off-mask pixel nearby.
        const int x = u + static_cast<int>(std::lround(2.f * n[0]));
        const int y = v + static_cast<int>(std::lround(2.f * n[1]));
        const bool off = x < 0 || y < 0 || x >= s.W() || y >= s.H() ||
                         !s.mask[static_cast<std::size_t>(y) * s.W() + x];
        CHECK(off);
      } else {
        const Eigen::Vector3f p = s.K.backproject(u, v, s.depth[i]);
        REQUIRE(n[0] * p.x() + n[1] * p.y() + n[2] * p.z() < 0.f);
      }
    }
  CHECK(edges == r.stats.edge_pixels);
  CHECK(edges > 100);
}

TEST_CASE("pca: silhouette normal of a disc points radially outward") {
  Scene s;
  s.plane({0, 0, 500}, tilted(0), disc(160, 120, 40));
  const Result r = run(s);
  int n = 0;
  for (int v = 0; v < s.H(); ++v)
    for (int u = 0; u < s.W(); ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * s.W() + u;
      if (!r.edge[i]) continue;
      const float radial[3] = {u - 160.f, v - 120.f, 0.f};
      CHECK(angle_deg(&r.n[3 * i], radial) < 12.f);
      ++n;
    }
  CHECK(n > 150);
}

TEST_CASE("pca: holes in the depth do not crash and are counted") {
  Scene s;
  s.plane({0, 0, 500}, tilted(30), [](int, int) { return true; });  // whole frame, borders too
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> U(0.f, 1.f);
  for (float& z : s.depth)
    if (U(rng) < 0.15f) z = 0.f;
  // A mask that still claims the hole pixels: they are not hand pixels.
  const Result r = run(s);
  const int valid = static_cast<int>(
      std::count_if(s.depth.begin(), s.depth.end(), [](float z) { return z > 0; }));
  CHECK(r.stats.mask_pixels == valid);
  CHECK(r.count == r.stats.normals);
  CHECK(r.stats.missing == r.stats.mask_pixels - r.count);
  CHECK(r.count > valid / 2);
  for (std::size_t i = 0; i < s.depth.size(); ++i)
    if (!(s.depth[i] > 0.f)) REQUIRE(is_zero(&r.n[3 * i]));
  // Isolated pixels get no normal and are counted as missing.
  Scene t;
  t.plane({0, 0, 500}, tilted(0), [](int u, int v) { return u % 4 == 0 && v % 4 == 0; });
  const Result q = run(t);
  CHECK(q.stats.mask_pixels > 1000);
  CHECK(q.count == 0);
  CHECK(q.stats.missing == q.stats.mask_pixels);
}

TEST_CASE("pca: a depth jump between overlapping planes does not smear normals") {
  // Front plane (left, tilted +40 deg) over a back plane (tilted -40 deg) 60 mm behind.
  Scene s;
  s.plane({0, 0, 560}, tilted(-40), disc(160, 120, 70));
  s.plane({-20, 0, 500}, tilted(40), [](int u, int v) {
    return u < 150 && (u - 160) * (u - 160) + (v - 120) * (v - 120) <= 70 * 70;
  });
  s.add_noise(0.5f, 21u);
  // Pixels within 4 px of the jump column (u = 149 / 150), away from the silhouette.
  auto near_jump_error = [&](const Result& r, int& missing) {
    const auto d = inset(s);
    double sum = 0;
    int n = 0;
    missing = 0;
    for (int v = 0; v < s.H(); ++v)
      for (int u = 145; u <= 154; ++u) {
        const std::size_t i = static_cast<std::size_t>(v) * s.W() + u;
        if (!s.mask[i] || d[i] < 2) continue;
        if (is_zero(&r.n[3 * i])) {
          ++missing;
          continue;
        }
        sum += angle_deg(&r.n[3 * i], &s.normals[3 * i]);
        ++n;
      }
    REQUIRE(n > 200);
    return sum / n;
  };
  int missing = 0;
  const Result r = run(s);
  const double err = near_jump_error(r, missing);
  CHECK(r.stats.jump_pixels > 100);
  CHECK(err < 10.0);
  CHECK(missing < 20);
  // Without the rule (mask-only windows) the same pixels are far worse: the test is sensitive.
  PcaNormalParams off;
  off.max_depth_jump_mm = 0.f;
  const Result r0 = run(s, off);
  int missing0 = 0;
  const double err0 = near_jump_error(r0, missing0);
  CHECK(r0.stats.jump_pixels == 0);
  CHECK(err0 > 2.0 * err);
  WARN("near-jump mean error: rule " << err << " deg, mask-only " << err0 << " deg");
}

TEST_CASE("pca: empty mask and all-zero frames give zero normals and 0") {
  Scene s;
  s.plane({0, 0, 500}, tilted(0), disc(160, 120, 40));
  std::fill(s.mask.begin(), s.mask.end(), 0);
  Result r = run(s);
  CHECK(r.count == 0);
  CHECK(r.stats.mask_pixels == 0);
  CHECK(std::all_of(r.n.begin(), r.n.end(), [](float x) { return x == 0.f; }));
  CHECK(std::all_of(r.edge.begin(), r.edge.end(), [](std::uint8_t x) { return x == 0; }));
  Scene z;
  palmtree::mask_from_valid_depth(z.view(), z.mask.data());
  CHECK(std::all_of(z.mask.begin(), z.mask.end(), [](std::uint8_t x) { return x == 0; }));
  std::fill(z.mask.begin(), z.mask.end(), 1);  // mask says hand, depth says nothing
  r = run(z);
  CHECK(r.count == 0);
  CHECK(std::all_of(r.n.begin(), r.n.end(), [](float x) { return x == 0.f; }));
}

TEST_CASE("pca: mask_from_valid_depth marks finite positive depths") {
  Scene s;
  s.depth[0] = 500.f;
  s.depth[1] = -3.f;
  s.depth[2] = std::numeric_limits<float>::quiet_NaN();
  s.depth[3] = std::numeric_limits<float>::infinity();
  s.depth[4] = 0.f;
  s.depth[5] = 1.f;
  palmtree::mask_from_valid_depth(s.view(), s.mask.data());
  CHECK(s.mask[0] == 1);
  CHECK(s.mask[1] == 0);
  CHECK(s.mask[2] == 0);
  CHECK(s.mask[3] == 0);
  CHECK(s.mask[4] == 0);
  CHECK(s.mask[5] == 1);
}

TEST_CASE("pca: frames smaller than the init size work, and larger ones are refused") {
  palmtree::Intrinsics k{120.f, 120.f, 50.f, 40.f, 100, 80};
  Scene s(k);
  s.plane({0, 0, 400}, tilted(25, 10), disc(50, 40, 30));
  const Result r = run(s);
  CHECK(r.count > 2000);
  CHECK(errors(s, r, 2).max < 2.0);
  Scene big(palmtree::Intrinsics::nyu());
  std::vector<float> n(3 * big.depth.size());
  PcaNormals pca;
  REQUIRE(pca.init(320, 240));
  CHECK(pca.compute(big.view(), big.mask.data(), n.data()) == -1);
  // And the same object keeps working for a smaller frame after a full-size one.
  Scene full;
  full.plane({0, 0, 500}, tilted(10), [](int, int) { return true; });
  std::vector<float> nf(3 * full.depth.size());
  CHECK(pca.compute(full.view(), full.mask.data(), nf.data()) > 70000);
  std::vector<float> ns(3 * s.depth.size());
  CHECK(pca.compute(s.view(), s.mask.data(), ns.data()) == r.count);
  CHECK(ns == r.n);
}

TEST_CASE("pca: radius 5 and 15 mm") {
  for (float radius : {5.f, 15.f}) {
    Scene s;
    s.plane({0, 0, 500}, tilted(45, 20), disc(160, 120, 60));
    PcaNormalParams p;
    p.radius_mm = radius;
    const Result r = run(s, p);
    CHECK(errors(s, r, 2).max < 2.0);
    s.add_noise(1.f, 4u);
    const Result rn = run(s, p);
    INFO("radius " << radius);
    CHECK(errors(s, rn, 2).mean < (radius < 10.f ? 12.0 : 6.0));
  }
}

TEST_CASE("pca: deterministic") {
  Scene s;
  s.sphere({0, 0, 450}, 45.f);
  s.plane({0, 0, 520}, tilted(30), disc(170, 130, 70));
  s.add_noise(1.f, 8u);
  const Result a = run(s), b = run(s);
  CHECK(a.count == b.count);
  CHECK(std::memcmp(a.n.data(), b.n.data(), a.n.size() * sizeof(float)) == 0);
  // The same instance again, after another frame.
  PcaNormals pca;
  REQUIRE(pca.init(320, 240));
  std::vector<float> n1(a.n.size()), n2(a.n.size());
  pca.compute(s.view(), s.mask.data(), n1.data());
  Scene other;
  other.plane({0, 0, 300}, tilted(60), disc(100, 100, 30));
  pca.compute(other.view(), other.mask.data(), n2.data());
  pca.compute(s.view(), s.mask.data(), n2.data());
  CHECK(std::memcmp(n1.data(), n2.data(), n1.size() * sizeof(float)) == 0);
  CHECK(n1 == a.n);
}

// The per-pixel work is one box query on the integral images (no loop over the window): the
// result must equal a brute-force PCA over exactly the same window, for every radius.
// With ray_noise_ratio k > 0 the reference whitens the covariance by M = I + t r r^T
// (t = 1 / sqrt(1 + k) - 1, r the pixel's unit ray) and maps the eigenvector back by M.
// The integral image is a ring of 2 max_half_window + 4 rows: with vertical stripes of mask
// (a few PCA pixels a row, so a batch of pixels spans several rows) and windows clamped to a
// small max_half_window, every window must still find its rows in the ring.
TEST_CASE("pca: integral-image boxes equal brute-force windows at every radius") {
  for (const bool stripes : {false, true})
    for (const int cap : {16, 3}) {
      Scene s;
      s.sphere({0, 0, 420}, 50.f);
      s.add_noise(0.7f, 12u);
      if (stripes)
        for (int v = 0; v < s.H(); ++v)
          for (int u = 0; u < s.W(); ++u)
            if (u % 40 >= 5) s.mask[static_cast<std::size_t>(v) * s.W() + u] = 0;
      const auto d = inset(s);
      for (float kappa : {0.f, 30.f})
        for (float radius : {3.f, 10.f, 25.f}) {
          INFO("radius " << radius << " ray_noise_ratio " << kappa << " stripes " << stripes
                         << " max_half_window " << cap);
          PcaNormalParams p;
          p.radius_mm = radius;
          p.max_depth_jump_mm = 0.f;
          p.ray_noise_ratio = kappa;
          p.max_half_window = cap;
          const Result r = run(s, p);
          if (cap == 16) {
            // No window is clamped here (12 pixels at most): the ring of 36 rows gives the bits
            // of a ring as tall as the frame (the whole integral image).
            PcaNormalParams whole = p;
            whole.max_half_window = 255;
            CHECK(run(s, whole).n == r.n);
          }
          int checked = 0;
          const int step = stripes ? 1 : 3;  // (the stripes' middle columns are few)
          for (int v = 0; v < s.H(); v += step)
            for (int u = 0; u < s.W(); u += step) {
              const std::size_t i = static_cast<std::size_t>(v) * s.W() + u;
              if (!s.mask[i] || d[i] < 2) continue;
              const float z = s.depth[i];
              const int hu = std::min(pca_half_window(radius, s.K.fx, z), cap);
              const int hv = std::min(pca_half_window(radius, s.K.fy, z), cap);
              Eigen::Vector3d mean = Eigen::Vector3d::Zero();
              std::vector<Eigen::Vector3d> pts;
              for (int y = std::max(0, v - hv); y <= std::min(s.H() - 1, v + hv); ++y)
                for (int x = std::max(0, u - hu); x <= std::min(s.W() - 1, u + hu); ++x) {
                  const std::size_t j = static_cast<std::size_t>(y) * s.W() + x;
                  if (!s.mask[j]) continue;
                  pts.push_back(s.K.backproject(x, y, s.depth[j]).cast<double>());
                  mean += pts.back();
                }
              mean /= pts.size();
              Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
              for (auto& q : pts) cov += (q - mean) * (q - mean).transpose();
              const Eigen::Vector3d ray = s.K.backproject(u, v, z).cast<double>().normalized();
              const double t = 1.0 / std::sqrt(1.0 + kappa) - 1.0;
              const Eigen::Matrix3d M = Eigen::Matrix3d::Identity() + t * ray * ray.transpose();
              Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(M * cov * M);
              const Eigen::Vector3f ref = (M * es.eigenvectors().col(0)).normalized().cast<float>();
              const float angle = std::min(angle_deg(&r.n[3 * i], ref.data()),
                                           180.f - angle_deg(&r.n[3 * i], ref.data()));
              // (A 5-pixel stripe under a wide window is a thin strip of points: its plane is
              // less well conditioned, and float covariances err a little more.)
              REQUIRE(angle < (stripes ? 0.25f : 0.05f));
              ++checked;
            }
          CHECK(checked > (stripes ? 20 : 100));
        }
    }
}

// prepare() once, then compute_rows() over disjoint row ranges (as two threads would): the
// output equals compute()'s bit for bit, whatever the split, including splits through rows
// with depth-jump pixels (whose normals come from neighbours in the adjacent rows).
TEST_CASE("pca: row ranges after prepare() equal the whole frame") {
  Scene s;
  s.plane({0, 0, 560}, tilted(20), disc(160, 120, 90));
  s.plane({0, 0, 480}, tilted(35, 10), [](int u, int v) { return u > 140 && u < 200 && v > 60; });
  s.sphere({-40, -30, 430}, 30.f);
  s.add_noise(1.5f, 21u);
  PcaNormals pca;
  REQUIRE(pca.init(320, 240));
  std::vector<float> whole(3 * s.depth.size(), -1.f);
  std::vector<std::uint8_t> whole_edge(s.depth.size(), 7);
  const int got = pca.compute(s.view(), s.mask.data(), whole.data(), whole_edge.data());
  REQUIRE(got > 1000);
  REQUIRE(pca.stats().jump_pixels > 20);
  const palmtree::NormalStats st = pca.stats();
  for (int split : {1, 60, 61, 97, 119, 120, 121, 150, 239}) {
    INFO("split at row " << split);
    std::vector<float> parts(3 * s.depth.size(), -1.f);
    std::vector<std::uint8_t> parts_edge(s.depth.size(), 7);
    REQUIRE(pca.prepare(s.view(), s.mask.data()));
    CHECK(pca.stats().jump_pixels == st.jump_pixels);
    CHECK(pca.stats().edge_pixels == st.edge_pixels);
    // The second half first: the order must not matter either.
    const int b = pca.compute_rows(split, s.H(), parts.data(), parts_edge.data());
    const int a = pca.compute_rows(0, split, parts.data(), parts_edge.data());
    CHECK(a + b == got);
    CHECK(std::memcmp(parts.data(), whole.data(), whole.size() * sizeof(float)) == 0);
    CHECK(parts_edge == whole_edge);
  }
  // Three ranges, one empty.
  std::vector<float> parts(3 * s.depth.size(), -1.f);
  REQUIRE(pca.prepare(s.view(), s.mask.data()));
  CHECK(pca.compute_rows(0, 80, parts.data()) + pca.compute_rows(80, 80, parts.data()) +
            pca.compute_rows(80, 240, parts.data()) ==
        got);
  CHECK(std::memcmp(parts.data(), whole.data(), whole.size() * sizeof(float)) == 0);
  // Bad ranges and use before prepare().
  CHECK(pca.compute_rows(-1, 10, parts.data()) == -1);
  CHECK(pca.compute_rows(10, 241, parts.data()) == -1);
  CHECK(pca.compute_rows(20, 10, parts.data()) == -1);
  CHECK(pca.compute_rows(0, 10, nullptr) == -1);
  PcaNormals fresh;
  REQUIRE(fresh.init(320, 240));
  CHECK(fresh.compute_rows(0, 10, parts.data()) == -1);
  CHECK_FALSE(fresh.prepare(s.view(), nullptr));
}

// Depth noise moves points along their rays. Plain PCA (isotropic total least squares) then
// tilts the normals of oblique surfaces toward the camera; the ray-whitened fit does not.
TEST_CASE("pca: ray-noise whitening removes the bias of depth noise on oblique planes") {
  for (float tilt : {45.f, 60.f}) {
    Scene s;
    s.plane({0, 0, 450}, tilted(tilt, 15), disc(160, 120, 80));
    s.add_noise(2.f, 5u);
    // 2 mm is four times the real sensors' noise (docs/renderer.md): at that noise the default
    // 5 mm step rule splits the plane, so both fits use a 10 mm one here.
    PcaNormalParams whitened;
    whitened.max_depth_jump_mm = 10.f;
    PcaNormalParams plain = whitened;
    plain.ray_noise_ratio = 0.f;
    const ErrStats e0 = errors(s, run(s, plain), 3);
    const ErrStats e1 = errors(s, run(s, whitened), 3);
    INFO("tilt " << tilt << ": plain " << e0.mean << " deg, whitened " << e1.mean << " deg");
    CHECK(e1.mean < 0.75 * e0.mean);
    CHECK(e1.missing == 0);
  }
}

// The SIMD kernel (simd.h, the native backend of this build) against its scalar reference.
TEST_CASE("pca: SIMD and scalar kernels give the same normals bit for bit") {
  Scene s;
  s.plane({0, 0, 560}, tilted(20), disc(160, 120, 90));
  s.plane({0, 0, 480}, tilted(35, 10), [](int u, int v) { return u > 140 && u < 200 && v > 60; });
  s.sphere({-40, -30, 430}, 30.f);
  s.sphere({60, 40, 380}, 12.f);
  s.add_noise(2.f, 7u);
  for (float ratio : {0.f, 30.f}) {
    PcaNormalParams p;
    p.ray_noise_ratio = ratio;
    const Result a = run(s, p);
    p.scalar_kernels = true;
    const Result b = run(s, p);
    INFO("ray_noise_ratio " << ratio);
    REQUIRE(a.count > 1000);
    CHECK(a.count == b.count);
    CHECK(std::memcmp(a.n.data(), b.n.data(), a.n.size() * sizeof(float)) == 0);
    CHECK(a.edge == b.edge);
  }
}

// Into probe texels (stride 4, as FramePrep writes them): the same normals bit for bit, the
// fourth float zeroed; other strides are refused.
TEST_CASE("pca: normals into a stride-4 buffer equal the packed ones") {
  Scene s;
  s.sphere({0, 0, 450}, 45.f);
  s.plane({0, 0, 520}, tilted(30), disc(170, 130, 70));
  s.add_noise(1.f, 8u);
  const Result a = run(s);
  PcaNormals pca;
  REQUIRE(pca.init(320, 240));
  std::vector<float> t(4 * s.depth.size(), 5.f);
  CHECK(pca.compute(s.view(), s.mask.data(), t.data(), nullptr, 4) == a.count);
  for (std::size_t i = 0; i < s.depth.size(); ++i) {
    REQUIRE(std::memcmp(&t[4 * i], &a.n[3 * i], 3 * sizeof(float)) == 0);
    REQUIRE(t[4 * i + 3] == 0.f);
  }
  CHECK(pca.compute(s.view(), s.mask.data(), t.data(), nullptr, 2) == -1);
}

// prepare()'s row hint (the mask is zero outside [row0, row1)): the frame-wide pass reads only
// those rows and clears the flags the last frame set elsewhere. Over a sequence of masks in
// other rows and frames of other widths, one object with hints gives a fresh object's normals.
TEST_CASE("pca: the row hint gives the same normals, frame after frame") {
  PcaNormals hinted;
  REQUIRE(hinted.init(320, 240));
  struct Shot {
    int v0, v1, u0, u1;
    bool narrow;
  };
  const Shot shots[] = {{20, 200, 40, 300, false}, {150, 239, 10, 200, false},
                        {0, 60, 100, 319, false},  {30, 90, 20, 150, true},
                        {100, 140, 0, 319, false}, {0, 240, 0, 320, false}};
  for (const Shot& sh : shots) {
    INFO("rows " << sh.v0 << "-" << sh.v1 << (sh.narrow ? " narrow" : ""));
    Intrinsics K = Intrinsics::msra();
    if (sh.narrow) {  // a narrower frame: the rows lie at other offsets
      K.width = 200;
      K.cx = 100.f;
    }
    Scene s(K);
    s.sphere({0, 0, 430}, 60.f);
    s.plane({0, 0, 520}, tilted(25), disc(160, 120, 150));
    s.add_noise(0.8f, 3u);
    for (int v = 0; v < s.H(); ++v)
      for (int u = 0; u < s.W(); ++u)
        if (v < sh.v0 || v >= sh.v1 || u < sh.u0 || u >= sh.u1)
          s.mask[static_cast<std::size_t>(v) * s.W() + u] = 0;
    std::vector<float> a(3 * s.depth.size(), 7.f), b(3 * s.depth.size(), 7.f);
    REQUIRE(hinted.prepare(s.view(), s.mask.data(), sh.v0, sh.v1));
    const int na = hinted.compute_rows(0, s.H(), a.data());
    PcaNormals fresh;
    REQUIRE(fresh.init(320, 240));
    const int nb = fresh.compute(s.view(), s.mask.data(), b.data());
    CHECK(na == nb);
    CHECK(na > 100);
    CHECK(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
  }
}
