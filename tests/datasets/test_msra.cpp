// MSRA-15 writer/reader round trip and box handling.
#include <palmtree/train/datasets.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include "../test_util.h"

using namespace palmtree;
using namespace palmtree::train;
namespace fs = std::filesystem;
using palmtree::test::TempDir;

namespace {

Frame make_frame(std::mt19937& rng, bool extras, int box_l, int box_t, int box_r, int box_b) {
  Frame f;
  f.resize(Intrinsics::msra());
  std::uniform_real_distribution<float> d(300.0f, 600.0f);
  for (int v = box_t; v < box_b; ++v)
    for (int u = box_l; u < box_r; ++u)
      if ((u + v) % 7 != 0) f.depth[static_cast<std::size_t>(v) * 320 + u] = d(rng);
  f.has_joints = true;
  std::uniform_real_distribution<float> j(-100.0f, 100.0f);
  for (auto& p : f.joints) p = Eigen::Vector3f(j(rng), j(rng), 400.0f + j(rng));
  if (extras) {
    f.normals.assign(3 * 320 * 240, 0.0f);
    f.labels.assign(320 * 240, 0);
    for (std::size_t i = 0; i < f.depth.size(); ++i) {
      if (f.depth[i] == 0.0f) continue;
      Eigen::Vector3f n(j(rng), j(rng), -150.0f);
      n.normalize();
      for (int c = 0; c < 3; ++c) f.normals[3 * i + c] = n[c];
      f.labels[i] = static_cast<std::uint8_t>(2 + i % 15);
    }
  }
  return f;
}

std::vector<unsigned char> slurp(const std::string& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

}  // namespace

TEST_CASE("MSRA round trip: depth bit-exact, joints, normals, labels", "[datasets][msra]") {
  TempDir dir("rt");
  std::mt19937 rng(7);
  std::vector<Frame> frames;
  frames.push_back(make_frame(rng, true, 100, 50, 180, 170));
  frames.push_back(make_frame(rng, false, 0, 0, 320, 240));     // box touching every border
  frames.push_back(make_frame(rng, false, 0, 0, 0, 0));         // all zero: empty box
  frames.push_back(make_frame(rng, true, 319, 239, 320, 240));  // a single corner pixel
  frames[3].depth[239 * 320 + 319] = 512.25f;
  {
    MsraWriter w(dir.str());
    for (auto& f : frames) w.add(f);
    CHECK(w.size() == frames.size());
    w.finish();
    w.finish();  // idempotent
  }
  CHECK(fs::exists(dir.path / "000000_depth.bin"));
  CHECK(fs::exists(dir.path / "000000_normals.bin"));
  CHECK(fs::exists(dir.path / "000000_labels.bin"));
  CHECK_FALSE(fs::exists(dir.path / "000001_normals.bin"));
  CHECK(fs::exists(dir.path / "000003_depth.bin"));
  CHECK_FALSE(fs::exists(dir.path / "intrinsics.txt"));  // MSRA camera: pure MSRA layout

  // The empty frame is a 24-byte header with an empty box.
  CHECK(fs::file_size(dir.path / "000002_depth.bin") == 24u);
  // The first frame stores exactly its bounding box of non-zero pixels.
  {
    const auto raw = slurp((dir.path / "000000_depth.bin").string());
    REQUIRE(raw.size() >= 24);
    std::int32_t h[6];
    std::memcpy(h, raw.data(), 24);
    CHECK(h[0] == 320);
    CHECK(h[1] == 240);
    int l = 320, t = 240, r = 0, b = 0;
    for (int v = 0; v < 240; ++v)
      for (int u = 0; u < 320; ++u)
        if (frames[0].depth[v * 320 + u] != 0) {
          l = std::min(l, u), t = std::min(t, v), r = std::max(r, u + 1), b = std::max(b, v + 1);
        }
    CHECK(h[2] == l);
    CHECK(h[3] == t);
    CHECK(h[4] == r);
    CHECK(h[5] == b);
    CHECK(raw.size() == 24u + 4u * (r - l) * (b - t));
  }

  MsraFolder folder(dir.str());
  REQUIRE(folder.size() == frames.size());
  CHECK(folder.skipped() == 0);
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const Frame g = folder.load(i);
    CHECK(g.K == Intrinsics::msra());
    REQUIRE(g.depth.size() == frames[i].depth.size());
    CHECK(std::memcmp(g.depth.data(), frames[i].depth.data(), g.depth.size() * 4) == 0);
    REQUIRE(g.has_joints);
    for (int k = 0; k < kNumJoints; ++k)
      for (int c = 0; c < 3; ++c)
        CHECK(g.joints[k][c] == Approx(frames[i].joints[k][c]).margin(1e-4));
    CHECK(g.normals == frames[i].normals);
    CHECK(g.labels == frames[i].labels);
  }
  // joint.txt uses the MSRA convention: y up, z negative.
  {
    std::ifstream in(dir.path / "joint.txt");
    int n = 0;
    float x, y, z;
    in >> n >> x >> y >> z;
    CHECK(n == 4);
    CHECK(x == Approx(frames[0].joints[0].x()).margin(1e-4));
    CHECK(y == Approx(-frames[0].joints[0].y()).margin(1e-4));
    CHECK(z == Approx(-frames[0].joints[0].z()).margin(1e-4));
    CHECK(z < 0);
  }
  // read_msra_depth alone.
  const Frame d = read_msra_depth((dir.path / "000003_depth.bin").string());
  CHECK(d.depth[239 * 320 + 319] == 512.25f);
  CHECK_FALSE(d.has_joints);
}

TEST_CASE("MSRA writer keeps non-MSRA intrinsics in intrinsics.txt", "[datasets][msra]") {
  TempDir dir("K");
  const Intrinsics K{300.5f, 301.25f, 80.0f, 60.0f, 160, 120};
  Frame f;
  f.resize(K);
  f.depth[60 * 160 + 80] = 400.0f;
  f.has_joints = true;
  for (auto& j : f.joints) j = Eigen::Vector3f(1.0f, 2.0f, 400.0f);
  {
    MsraWriter w(dir.str());
    w.add(f);
    Frame g;
    g.resize(Intrinsics::msra());
    g.has_joints = true;
    g.joints = f.joints;
    CHECK_THROWS_WITH(w.add(g), Catch::Contains("intrinsics differ"));  // one folder, one camera
  }
  MsraFolder folder(dir.str());
  REQUIRE(folder.size() == 1);
  CHECK(folder.intrinsics() == K);
  CHECK(folder.load(0).depth[60 * 160 + 80] == 400.0f);
}

TEST_CASE("MSRA writer rejects frames without joints or with bad buffers", "[datasets][msra]") {
  TempDir dir("rej");
  MsraWriter w(dir.str());
  Frame f;
  f.resize(Intrinsics::msra());
  CHECK_THROWS_AS(w.add(f), Error);  // no joints
  f.has_joints = true;
  for (auto& j : f.joints) j = Eigen::Vector3f(0.0f, 0.0f, 500.0f);
  f.joints[3].x() = 3.0e38f;  // finite but absurd (e.g. uninitialised)
  CHECK_THROWS_WITH(w.add(f), Catch::Contains("1 km"));
  f.joints[3].x() = 0.0f;
  f.normals.assign(10, 0.0f);
  CHECK_THROWS_AS(w.add(f), Error);  // wrong normals size
  f.normals.clear();
  f.depth[5] = std::numeric_limits<float>::quiet_NaN();
  CHECK_THROWS_AS(w.add(f), Error);
  f.depth[5] = 0;
  w.add(f);
  CHECK(w.size() == 1);
}
