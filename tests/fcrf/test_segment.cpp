// Hand segmentation: synthetic scenes, the real NYU and SR305 frames, the cluttered renderer.
#include <palmtree/segment.h>
#include <palmtree/train/png_io.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

using Eigen::Vector3f;
using palmtree::DepthView;
using palmtree::Intrinsics;
using palmtree::SegmentResult;

namespace {

struct SegFixture {
  std::vector<std::uint8_t> scratch;
  palmtree::Segmenter seg;
  explicit SegFixture(int w, int h, const palmtree::SegmentParams& p = {}) {
    scratch.resize(palmtree::Segmenter::scratch_bytes(w, h) + 8);
    // Deliberately not the vector's own (malloc) alignment: offset by 4 bytes.
    REQUIRE(seg.init(scratch.data() + 4, scratch.size() - 4, w, h, p));
  }
};

// Spheres/capsules as sphere sweeps on a plane-free background (depth 0 = nothing).
struct Blob {
  Vector3f a, b;  // segment end points (a == b: sphere)
  float r;
  int label;
};

void render_blobs(const Intrinsics& K, const std::vector<Blob>& blobs, float wall,
                  std::vector<float>& depth, std::vector<int>& label) {
  depth.assign(static_cast<std::size_t>(K.width) * K.height, wall);
  label.assign(depth.size(), wall > 0 ? 0 : -1);
  for (int v = 0; v < K.height; ++v) {
    for (int u = 0; u < K.width; ++u) {
      const Vector3f d = Vector3f((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0f);
      float best = wall > 0 ? wall : 1e30f;
      int bl = -1;
      for (std::size_t k = 0; k < blobs.size(); ++k) {
        const Blob& bb = blobs[k];
        // Sample the sweep densely: the nearest sphere hit along the segment.
        for (int s = 0; s <= 40; ++s) {
          const Vector3f c = bb.a + (bb.b - bb.a) * (s / 40.0f);
          const float A = d.squaredNorm(), B = -2 * d.dot(c), C = c.squaredNorm() - bb.r * bb.r;
          const float disc = B * B - 4 * A * C;
          if (disc < 0) continue;
          const float t = (-B - std::sqrt(disc)) / (2 * A);
          if (t > 0 && t < best) {
            best = t;
            bl = bb.label;
          }
        }
      }
      const std::size_t i = static_cast<std::size_t>(v) * K.width + u;
      if (bl >= 0) {
        depth[i] = best;
        label[i] = bl;
      }
    }
  }
}

// Pixels of the hand (label 1) and forearm (label 2), and how many of each the mask keeps; other
// labels but the wrist (3) counted when in the mask.
struct MaskCounts {
  int hand = 0, hand_in = 0, arm = 0, arm_in = 0, other_in = 0;
};
MaskCounts count_mask(const std::vector<int>& label, const std::vector<std::uint8_t>& mask) {
  MaskCounts c;
  for (std::size_t i = 0; i < mask.size(); ++i) {
    const int in = mask[i] != 0 ? 1 : 0;
    if (label[i] == 1) {
      ++c.hand;
      c.hand_in += in;
    } else if (label[i] == 2) {
      ++c.arm;
      c.arm_in += in;
    } else if (label[i] != 3) {
      c.other_in += in;
    }
  }
  return c;
}

std::vector<float> nyu_depth(const palmtree::train::PngImage& img) {
  std::vector<float> d(static_cast<std::size_t>(img.width) * img.height);
  for (int v = 0; v < img.height; ++v)
    for (int u = 0; u < img.width; ++u)
      d[static_cast<std::size_t>(v) * img.width + u] =
          static_cast<float>((img.at(u, v, 1) << 8) | img.at(u, v, 2));
  return d;
}

float mask_area_mm2(const std::vector<std::uint8_t>& mask, const std::vector<float>& depth,
                    const Intrinsics& K) {
  double a = 0;
  for (std::size_t i = 0; i < mask.size(); ++i)
    if (mask[i]) a += depth[i] * depth[i] / (K.fx * K.fy);
  return static_cast<float>(a);
}

// Distance in pixels from (u, v) to the nearest mask pixel (searching a small window).
int mask_distance(const std::vector<std::uint8_t>& mask, int w, int h, int u, int v, int r) {
  int best = r + 1;
  for (int dv = -r; dv <= r; ++dv)
    for (int du = -r; du <= r; ++du) {
      const int x = u + du, y = v + dv;
      if (x < 0 || y < 0 || x >= w || y >= h || !mask[static_cast<std::size_t>(y) * w + x])
        continue;
      best = std::min(best, std::max(std::abs(du), std::abs(dv)));
    }
  return best;
}

}  // namespace

TEST_CASE("segmentation of empty frames and bad setups", "[fcrf][segment]") {
  SegFixture f(320, 240);
  const Intrinsics K = Intrinsics::msra();
  std::vector<float> zero(320 * 240, 0.0f);
  std::vector<std::uint8_t> mask(320 * 240, 7);
  const SegmentResult r = f.seg.run(DepthView{zero.data(), K}, mask.data());
  CHECK_FALSE(r.found);
  CHECK(std::all_of(mask.begin(), mask.end(), [](std::uint8_t m) { return m == 0; }));
  // Only specks: no sizeable blob.
  zero[1000] = 500.0f;
  zero[5000] = 600.0f;
  CHECK_FALSE(f.seg.run(DepthView{zero.data(), K}, mask.data()).found);
  // A view larger than the init size is refused.
  std::vector<float> big(640 * 480, 500.0f);
  std::vector<std::uint8_t> bigmask(640 * 480);
  CHECK_FALSE(f.seg.run(DepthView{big.data(), Intrinsics::nyu()}, bigmask.data()).found);
  palmtree::Segmenter s2;
  std::vector<std::uint8_t> small(100);
  CHECK_FALSE(s2.init(small.data(), small.size(), 320, 240));
  CHECK_FALSE(s2.run(DepthView{zero.data(), K}, mask.data()).found);
}

TEST_CASE("segmentation: with no sizeable blob, the largest of at least a fraction of min_area",
          "[fcrf][segment]") {
  // A hand pointing at the camera shows less than min_area (2500 mm^2): here a sphere of about
  // 1500 mm^2 seen from the front at 450 mm, and a speck of 200 mm^2 nearer at 300 mm.
  const Intrinsics K = Intrinsics::msra();
  std::vector<Blob> blobs = {{Vector3f(0, 0, 450), Vector3f(0, 0, 450), 22, 1},
                             {Vector3f(-60, -40, 300), Vector3f(-60, -40, 300), 8, 0}};
  std::vector<float> depth;
  std::vector<int> label;
  render_blobs(K, blobs, 0.0f, depth, label);
  std::vector<std::uint8_t> mask(depth.size());
  palmtree::SegmentParams p;
  REQUIRE(p.small_area_fraction == 0.5f);
  {
    SegFixture f(320, 240, p);
    const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
    REQUIRE(r.found);
    const auto c = count_mask(label, mask);
    const float area = mask_area_mm2(mask, depth, K);
    std::printf("small blob: %d of %d px kept, %.0f mm^2, near %.0f mm\n", c.hand_in, c.hand, area,
                r.near_depth);
    CHECK(area < p.min_area);
    CHECK(area > p.small_area_fraction * p.min_area);
    CHECK(c.hand_in == c.hand);  // the sphere, not the nearer speck
    CHECK(c.other_in == 0);
  }
  // Off (fraction 0), or a fraction whose area the sphere does not reach: no blob, as before.
  for (const float fraction : {0.f, 0.9f}) {
    p.small_area_fraction = fraction;
    SegFixture f(320, 240, p);
    CHECK_FALSE(f.seg.run(DepthView{depth.data(), K}, mask.data()).found);
  }
  // A sizeable blob, even a farther one, wins over the small one (its nearest point 232 mm
  // behind the small one's, within front_margin).
  p = palmtree::SegmentParams{};
  REQUIRE(p.front_margin == 250.f);
  blobs.push_back({Vector3f(0, 60, 700), Vector3f(0, 120, 700), 40, 2});
  render_blobs(K, blobs, 0.0f, depth, label);
  {
    SegFixture f(320, 240, p);
    const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
    REQUIRE(r.found);
    const auto c = count_mask(label, mask);
    CHECK(c.arm_in > 0);
    CHECK(c.hand_in == 0);
  }
  // A scene far behind (a body 400 mm behind the small blob): the small blob in front of it is
  // the hand, unless front_margin is off.
  blobs.back() = {Vector3f(0, 60, 870), Vector3f(0, 120, 870), 40, 2};
  render_blobs(K, blobs, 0.0f, depth, label);
  for (const float margin : {250.f, 0.f}) {
    p.front_margin = margin;
    SegFixture f(320, 240, p);
    const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
    REQUIRE(r.found);
    const auto c = count_mask(label, mask);
    CHECK((c.hand_in == c.hand) == (margin > 0.f));
    CHECK((c.arm_in > 0) == (margin == 0.f));
    CHECK(c.other_in == 0);  // never the speck
  }
  // Tracking (a region given) keeps its own rule: the sizeable blob in the region.
  p = palmtree::SegmentParams{};
  SegFixture f(320, 240, p);
  palmtree::SegmentRoi roi;
  roi.u_min = 0;
  roi.u_max = 319;
  roi.v_min = 0;
  roi.v_max = 239;
  roi.z_min = 0.f;
  roi.z_max = 2000.f;
  REQUIRE(f.seg.run(DepthView{depth.data(), K}, mask.data(), false, &roi).found);
  CHECK(count_mask(label, mask).hand_in == 0);
}

TEST_CASE("segmentation: flying pixels join nothing, and those beside the hand stay in its mask",
          "[fcrf][segment]") {
  // A disc at 450 mm (the hand) before a plane at 690 mm, within the band of 250 mm but not
  // joined to it (a 240 mm step), and a row of flying pixels from the disc's right edge to the
  // plane, each step 48 mm (below max_jump).
  const Intrinsics K = Intrinsics::msra();
  const int w = K.width, h = K.height;
  std::vector<float> depth(static_cast<std::size_t>(w) * h, 690.f);
  std::vector<int> label(depth.size(), 0);
  const int cu = 160, cv = 120, r = 25;
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u)
      if ((u - cu) * (u - cu) + (v - cv) * (v - cv) <= r * r) {
        depth[static_cast<std::size_t>(v) * w + u] = 450.f;
        label[static_cast<std::size_t>(v) * w + u] = 1;
      }
  const std::size_t first = static_cast<std::size_t>(cv) * w + cu + r + 1;
  for (int k = 0; k < 4; ++k) depth[first + k] = 450.f + 48.f * (k + 1);
  std::vector<std::uint8_t> mask(depth.size());
  palmtree::SegmentParams p;
  REQUIRE(p.flying_step == 25.f);
  {
    SegFixture f(w, h, p);
    REQUIRE(f.seg.run(DepthView{depth.data(), K}, mask.data()).found);
    const auto c = count_mask(label, mask);
    CHECK(c.hand_in == c.hand);
    CHECK(c.other_in == 1);  // the flying pixel beside the disc, not the others, not the plane
    CHECK(mask[first] == 1);
    for (int k = 1; k < 4; ++k) CHECK(mask[first + k] == 0);
  }
  // Without the test, the chain joins the plane to the disc.
  p.flying_step = 0.f;
  SegFixture f(w, h, p);
  REQUIRE(f.seg.run(DepthView{depth.data(), K}, mask.data()).found);
  CHECK(count_mask(label, mask).other_in > 100);
}

TEST_CASE("segmentation: a flying pixel beside another blob's pixel is not given back",
          "[fcrf][segment]") {
  // The hand, a disc at 450 mm; left of its box a bar at 600 mm, the frame's first component
  // (step 1's id 0, as the kept blob's id in step 2); between the bar and a lone pixel at 700 mm
  // inside the hand's box, on a row the disc does not reach, a flying pixel at 650 mm. Beside
  // no hand pixel, it stays out of the mask (an id compared across the two steps put it in).
  const Intrinsics K = Intrinsics::msra();
  const int w = K.width, h = K.height;
  std::vector<float> depth(static_cast<std::size_t>(w) * h, 0.f);
  const int cu = 160, cv = 120, r = 30;
  for (int v = 0; v < h; ++v)
    for (int u = 0; u < w; ++u)
      if ((u - cu) * (u - cu) + (v - cv) * (v - cv) <= r * r)
        depth[static_cast<std::size_t>(v) * w + u] = 450.f;
  const int bu0 = cu - r, row = cv - r + 3;  // the box's left column; the disc is far from it
  for (int v = cv - r - 5; v <= row; ++v) depth[static_cast<std::size_t>(v) * w + bu0 - 2] = 600.f;
  const std::size_t fly = static_cast<std::size_t>(row) * w + bu0 - 1;
  depth[fly] = 650.f;
  depth[fly + 1] = 700.f;
  std::vector<std::uint8_t> mask(depth.size());
  SegFixture f(w, h);
  const SegmentResult res = f.seg.run(DepthView{depth.data(), K}, mask.data());
  REQUIRE(res.found);
  CHECK(mask[fly] == 0);
  CHECK(mask[fly + 1] == 0);
  CHECK(mask[static_cast<std::size_t>(cv) * w + cu] == 1);
}

TEST_CASE("segmentation finds the near blob and trims the forearm", "[fcrf][segment]") {
  const Intrinsics K = Intrinsics::msra();
  // Hand: palm + 4 fingers at ~450 mm; forearm from the wrist going down and away to the image
  // border and into a body at ~800 mm; a wall at 1200 mm.
  std::vector<Blob> blobs;
  const Vector3f palm(10, -10, 450);
  blobs.push_back({palm + Vector3f(-15, 0, 0), palm + Vector3f(15, 0, 0), 35, 1});
  for (int k = 0; k < 4; ++k) {
    const Vector3f base = palm + Vector3f(-30 + 20.0f * k, -40, 0);
    blobs.push_back({base, base + Vector3f(-6 + 4.0f * k, -65, 5), 8, 1});
  }
  const Vector3f wrist = palm + Vector3f(0, 60, 10);
  blobs.push_back({wrist, wrist + Vector3f(0, 30, 8), 27, 3});  // wrist (allowed either way)
  blobs.push_back({wrist + Vector3f(0, 30, 8), Vector3f(0, 400, 780), 30, 2});   // forearm
  blobs.push_back({Vector3f(-100, 300, 900), Vector3f(150, 300, 900), 200, 0});  // body
  std::vector<float> depth;
  std::vector<int> label;
  render_blobs(K, blobs, 1200.0f, depth, label);
  SegFixture f(320, 240);
  std::vector<std::uint8_t> mask(depth.size());
  const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
  REQUIRE(r.found);
  const auto [hand, hand_in, arm, arm_in, other_in] = count_mask(label, mask);
  std::printf(
      "synthetic near blob: hand %d px (%d in mask), forearm %d px (%d in mask), other in "
      "mask %d, trimmed %d, near %.0f mm\n",
      hand, hand_in, arm, arm_in, other_in, r.trimmed, r.near_depth);
  CHECK(hand_in > 0.97 * hand);
  CHECK(other_in == 0);
  CHECK(arm_in < 0.35 * arm);
  CHECK(r.trimmed);
  CHECK(r.axis.y() < -0.5f);  // toward the fingertips (up in the image)
  CHECK((r.centroid - palm).norm() < 50.0f);
  CHECK(r.near_depth == Approx(450 - 35).margin(10));

  // rerun: the same blob from the other end, as run gives it, without its steps 1 and 2.
  std::vector<std::uint8_t> other(depth.size()), again(depth.size());
  SegFixture g(320, 240);
  const SegmentResult o = g.seg.run(DepthView{depth.data(), K}, other.data(), true);
  REQUIRE(o.found);
  CHECK(other != mask);  // the other end is another mask
  const SegmentResult a = f.seg.rerun(DepthView{depth.data(), K}, again.data(), true);
  REQUIRE(a.found);
  CHECK(again == other);
  CHECK(a.pixels == o.pixels);
  CHECK(a.blob_pixels == o.blob_pixels);
  CHECK(a.near_depth == o.near_depth);
  CHECK(a.trimmed == o.trimmed);
  CHECK((a.centroid - o.centroid).norm() == 0.f);
  CHECK((a.axis - o.axis).norm() == 0.f);
  CHECK(f.seg.rerun(DepthView{depth.data(), K}, again.data(), false).pixels == r.pixels);
  // Another frame's buffer, or no run before: refused.
  std::vector<float> copy = depth;
  CHECK_FALSE(f.seg.rerun(DepthView{copy.data(), K}, again.data(), true).found);
  SegFixture fresh(320, 240);
  CHECK_FALSE(fresh.seg.rerun(DepthView{depth.data(), K}, again.data(), true).found);
  CHECK(std::all_of(again.begin(), again.end(), [](std::uint8_t m) { return m == 0; }));
}

TEST_CASE("segmentation: a close hand's fingertips on the border do not make them the arm",
          "[fcrf][segment]") {
  const Intrinsics K = Intrinsics::msra();
  // Hand at ~200 mm, fingers up past the top of the image (at 200 mm the top row is 100 mm
  // above the optical axis); forearm down and away to 520 mm, ending inside the image: it
  // leaves the view only through the depth band (nearest point + 250 mm). The rule before
  // 18 Dec 2026 took the end touching the border for the arm and kept the forearm (on 22 of
  // 1,602 trimmed synthetic test frames). Both ends leave the view here (border, band), so the
  // farther one is the arm.
  std::vector<Blob> blobs;
  const Vector3f palm(0, -10, 205);
  blobs.push_back({palm + Vector3f(-12, 0, 0), palm + Vector3f(12, 0, 0), 30, 1});
  for (int k = 0; k < 4; ++k) {
    const Vector3f base = palm + Vector3f(-27 + 18.0f * k, -35, 0);
    blobs.push_back({base, base + Vector3f(-4 + 3.0f * k, -85, -5), 8, 1});
  }
  const Vector3f wrist = palm + Vector3f(0, 50, 15);
  blobs.push_back({wrist, wrist + Vector3f(0, 20, 15), 24, 3});  // wrist (allowed either way)
  blobs.push_back({wrist + Vector3f(0, 20, 15), Vector3f(0, 215, 520), 28, 2});  // forearm
  std::vector<float> depth;
  std::vector<int> label;
  render_blobs(K, blobs, 0.0f, depth, label);
  int top = 0, bottom = 0;
  for (int u = 0; u < K.width; ++u) {
    top += depth[static_cast<std::size_t>(u)] > 0;
    bottom += depth[static_cast<std::size_t>(K.height - 1) * K.width + u] > 0;
  }
  REQUIRE(top >= 3);     // the fingertips leave the image
  REQUIRE(bottom == 0);  // the forearm does not
  SegFixture f(320, 240);
  std::vector<std::uint8_t> mask(depth.size());
  const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
  REQUIRE(r.found);
  const MaskCounts c = count_mask(label, mask);
  const int hand = c.hand, hand_in = c.hand_in, arm = c.arm, arm_in = c.arm_in;
  std::printf(
      "close hand, tips on the border: hand %d px (%d in mask), forearm %d px (%d in "
      "mask), trimmed %d\n",
      hand, hand_in, arm, arm_in, r.trimmed);
  CHECK(r.trimmed);
  CHECK(hand_in > 0.95 * hand);
  CHECK(arm_in < 0.5 * arm);
  CHECK(r.axis.y() < -0.5f);  // toward the fingertips (up in the image)
}

TEST_CASE("segmentation on the real NYU frame keeps the labelled hand", "[fcrf][segment]") {
  const std::string dir = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";
  const palmtree::train::PngImage img = palmtree::train::read_png(dir + "depth_1_0000001.png");
  REQUIRE(img.width == 640);
  REQUIRE(img.channels >= 3);
  const std::vector<float> depth = nyu_depth(img);
  const Intrinsics K = Intrinsics::nyu();
  SegFixture f(640, 480);
  std::vector<std::uint8_t> mask(depth.size());
  const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
  REQUIRE(r.found);
  std::ifstream in(dir + "gt_test_frame0000001_uvd_14joints.txt");
  REQUIRE(in.good());
  float uvd[14][3];
  for (auto& j : uvd) in >> j[0] >> j[1] >> j[2];
  REQUIRE(in.good());
  int fingers_ok = 0, all_ok = 0;
  for (int j = 0; j < 14; ++j) {
    const int d = mask_distance(mask, 640, 480, static_cast<int>(std::lround(uvd[j][0])),
                                static_cast<int>(std::lround(uvd[j][1])), 3);
    if (d <= 3) {
      ++all_ok;
      if (j < 10) ++fingers_ok;
    }
  }
  const float area = mask_area_mm2(mask, depth, K);
  std::printf(
      "NYU frame 1: mask %d px (blob %d before trimming, trimmed %d), area %.0f mm^2, "
      "near %.0f mm, finger joints in/near mask %d/10, all joints %d/14\n",
      r.pixels, r.blob_pixels, r.trimmed, area, r.near_depth, fingers_ok, all_ok);
  CHECK(fingers_ok >= 8);
  CHECK(all_ok >= 11);
  CHECK(area > 8000.0f);   // an open hand seen frontally is ~15000 mm^2
  CHECK(area < 40000.0f);  // hand + wrist, not the arm or the body
}

TEST_CASE("segmentation on the SR305 frames finds a blob", "[fcrf][segment]") {
  const std::string dir = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";
  Intrinsics K{476.007f, 476.007f, 313.683f, 242.755f, 640, 480};
  SegFixture f(640, 480);
  for (const char* name : {"sr305_20210326-230536_110.png", "sr305_20210326-230536_30.png",
                           "sr305_20210326-231615_0.png"}) {
    const palmtree::train::PngImage img = palmtree::train::read_png(dir + name);
    REQUIRE(img.width == 640);
    REQUIRE(img.bit_depth == 16);
    std::vector<float> depth(static_cast<std::size_t>(640) * 480);
    for (int v = 0; v < 480; ++v)
      for (int u = 0; u < 640; ++u)
        depth[static_cast<std::size_t>(v) * 640 + u] = img.at(u, v) * 0.125f;
    std::vector<std::uint8_t> mask(depth.size());
    const SegmentResult r = f.seg.run(DepthView{depth.data(), K}, mask.data());
    const float area = mask_area_mm2(mask, depth, K);
    std::printf(
        "SR305 %s: found %d, %d px, area %.0f mm^2, near %.0f mm, centroid (%.0f %.0f %.0f), "
        "trimmed %d\n",
        name, r.found, r.pixels, area, r.near_depth, r.centroid.x(), r.centroid.y(), r.centroid.z(),
        r.trimmed);
    CHECK(r.found);
    CHECK(area > 3000.0f);
    CHECK(area < 40000.0f);
  }
}

TEST_CASE("segmentation recovers the hand in cluttered synthetic frames", "[fcrf][segment]") {
  palmtree::train::SynthConfig cfg;
  cfg.clutter = true;
  const palmtree::train::SynthGenerator gen(cfg, 2024);
  SegFixture f(cfg.K.width, cfg.K.height);
  const int frames = 40;
  int good = 0;
  std::vector<double> ious;
  for (int i = 0; i < frames; ++i) {
    const palmtree::train::Frame fr = gen.render(static_cast<std::uint64_t>(i));
    REQUIRE(fr.labels.size() == fr.depth.size());
    std::vector<std::uint8_t> mask(fr.depth.size());
    const SegmentResult r = f.seg.run(fr.view(), mask.data());
    int inter = 0, uni = 0;
    for (std::size_t p = 0; p < mask.size(); ++p) {
      const bool h = palmtree::part::is_hand(fr.labels[p]);
      const bool m = mask[p] != 0;
      inter += h && m;
      uni += h || m;
    }
    const double iou = uni ? static_cast<double>(inter) / uni : 0.0;
    ious.push_back(iou);
    good += r.found && iou > 0.8;
  }
  std::sort(ious.begin(), ious.end());
  std::printf(
      "cluttered synthetic frames: IoU > 0.8 on %d/%d, IoU min %.2f, 10th pct %.2f, "
      "median %.2f\n",
      good, frames, ious.front(), ious[frames / 10], ious[frames / 2]);
  CHECK(good >= 0.7 * frames);
}
