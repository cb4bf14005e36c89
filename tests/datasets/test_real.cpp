// Real sensor frames (tests/data/real), ICVL round trip, load_frame detection, drawing and the
// `palmtree show` command.
#include <palmtree/platform/draw.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include "../test_util.h"

using namespace palmtree;
using namespace palmtree::train;
namespace fs = std::filesystem;
using palmtree::test::TempDir;

namespace {

const std::string kReal = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";

std::size_t count_in(const Frame& f, float lo, float hi) {
  std::size_t n = 0;
  for (float d : f.depth) n += d >= lo && d <= hi;
  return n;
}

int run(const std::string& args) {
  const std::string cmd = std::string(PALMTREE_CLI) + " " + args + " >/dev/null 2>&1";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

}  // namespace

TEST_CASE("NYU real frame: depth and 14 labels land on the hand", "[datasets][real][nyu]") {
  const LoadedFrame lf = load_frame_labelled(kReal + "depth_1_0000001.png");
  CHECK(lf.format == Format::kNyu);
  const Frame& f = lf.frame;
  REQUIRE(f.width() == 640);
  REQUIRE(f.height() == 480);
  CHECK(f.K == Intrinsics::nyu());
  CHECK_FALSE(f.has_joints);
  REQUIRE(lf.keypoints);  // found gt_test_frame0000001_uvd_14joints.txt next to it
  const Keypoints& kp = *lf.keypoints;
  REQUIRE(kp.size() == 14);
  CHECK(kp.uvd[0].x() == Approx(169.221f));
  CHECK(kp.uvd[13].z() == Approx(778.299f));
  int near = 0;
  for (std::size_t j = 0; j < kp.size(); ++j) {
    const int u = static_cast<int>(std::lround(kp.uvd[j].x()));
    const int v = static_cast<int>(std::lround(kp.uvd[j].y()));
    REQUIRE(u >= 0);
    REQUIRE(u < 640);
    REQUIRE(v >= 0);
    REQUIRE(v < 480);
    const float d = f.depth[static_cast<std::size_t>(v) * 640 + u];
    near += d > 0 && std::fabs(d - kp.uvd[j].z()) < 40.0f;
    // xyz is the backprojection in OUR frame (y down).
    CHECK(kp.xyz[j].z() == Approx(kp.uvd[j].z()));
    const Eigen::Vector2f uv = f.K.project(kp.xyz[j]);
    CHECK(uv.x() == Approx(kp.uvd[j].x()).margin(1e-3));
    CHECK(uv.y() == Approx(kp.uvd[j].y()).margin(1e-3));
  }
  CHECK(near >= 11);
  // Raised hand: fingertips above (smaller y, y down) the palm centre.
  for (int tip : {0, 2, 4, 6}) CHECK(kp.xyz[tip].y() < kp.xyz[13].y() - 40.0f);
  // Mapping: TIP and PIP joints map to MSRA TIP/PIP joints.
  CHECK(kNyuToMsra[0] == kLittleTip);
  CHECK(kNyuToMsra[7] == kIndexPip);
  CHECK(kNyuToMsra[8] == kThumbTip);
  CHECK(kNyuToMsra[13] == -1);
  int direct = 0;
  for (bool b : kNyuDirect) direct += b;
  CHECK(direct == 10);
  // Explicit label files: one line, or the 24-method prediction file is not per-frame.
  LoadOptions lo;
  lo.labels_path = kReal + "gt_test_frame0000001_uvd_14joints.txt";
  CHECK(load_frame_labelled(kReal + "depth_1_0000001.png", Format::kNyu, lo).keypoints);
  const auto preds = read_nyu_labels(kReal + "pred_frame0000001_by_method_uvd.txt");
  CHECK(preds.size() >= 20);
  CHECK_FALSE(preds[0].name.empty());
}

TEST_CASE("SR305 real frames read with unit 0.125 mm", "[datasets][real]") {
  for (const char* name : {"sr305_20210326-230536_30.png", "sr305_20210326-230536_110.png",
                           "sr305_20210326-231615_0.png"}) {
    const Frame f = read_png_depth(kReal + name, sr305_intrinsics(), 0.125f);
    REQUIRE(f.width() == 640);
    const std::size_t plausible = count_in(f, 200.0f, 1500.0f);
    INFO(name << ": " << plausible << " pixels in 200-1500 mm");
    CHECK(plausible > 10000);
    // In raw units (unit 1) the same pixels would be 8x farther: mostly beyond 1.5 m.
    const Frame raw = read_png_depth(kReal + name, sr305_intrinsics(), 1.0f);
    CHECK(count_in(raw, 200.0f, 1500.0f) < plausible);
    // load_frame: 16-bit 640x480 PNG -> generic PNG with the given camera and unit.
    LoadOptions lo;
    lo.K = sr305_intrinsics();
    lo.unit_mm = 0.125f;
    const LoadedFrame lf = load_frame_labelled(kReal + name, Format::kAuto, lo);
    CHECK(lf.format == Format::kPng);
    CHECK(lf.frame.depth == f.depth);
  }
}

TEST_CASE("HANDS2017 real frame reads in mm", "[datasets][real]") {
  const Frame f = read_png_depth(kReal + "hands17_image_D00000030.png", hands17_intrinsics(), 1.0f);
  REQUIRE(f.width() == 640);
  REQUIRE(f.height() == 480);
  CHECK(count_in(f, 200.0f, 1500.0f) > 5000);
  // Auto detection without intrinsics: generic PNG with the default scaled camera.
  const LoadedFrame lf = load_frame_labelled(kReal + "hands17_image_D00000030.png");
  CHECK(lf.format == Format::kPng);
  CHECK(lf.frame.K.width == 640);
  CHECK(lf.frame.K.fx == Approx(482.84f));
  CHECK(lf.frame.depth == f.depth);
  // Wrong-size intrinsics are a clear error.
  LoadOptions lo;
  lo.K = Intrinsics::msra();
  lo.unit_mm = 1.0f;
  CHECK_THROWS_WITH(load_frame(kReal + "hands17_image_D00000030.png", Format::kPng, lo),
                    Catch::Contains("intrinsics are for 320x240"));
}

TEST_CASE("ICVL round trip through a written PNG and label file", "[datasets][icvl]") {
  TempDir tmp("icvl");
  fs::create_directories(tmp.path / "Depth" / "seq");
  std::vector<std::uint16_t> px(320 * 240, 0);
  for (int v = 80; v < 160; ++v)
    for (int u = 120; u < 200; ++u)
      px[v * 320 + u] = static_cast<std::uint16_t>(350 + (u + v) % 50);
  const std::string img = (tmp.path / "Depth" / "seq" / "image_0000.png").string();
  write_png_gray16(img, 320, 240, px);
  const std::string img2 = (tmp.path / "Depth" / "seq" / "image_0001.png").string();
  write_png_gray16(img2, 320, 240, std::vector<std::uint16_t>(320 * 240, 500));
  {
    std::ofstream lab(tmp.path / "labels.txt");
    for (int f = 0; f < 2; ++f) {
      lab << "seq/image_000" << f << ".png";
      for (int j = 0; j < 16; ++j)
        lab << " " << 130 + 4 * j + f << " " << 90 + 3 * j << " " << 360 + j;
      lab << "\n";
    }
    lab << "seq/image_0002.png";  // a frame whose PNG is missing
    for (int j = 0; j < 16; ++j) lab << " 100 100 400";
    lab << "\n";
  }
  IcvlSequence seq((tmp.path / "labels.txt").string(), "", ReadOptions{true, Intrinsics::icvl()});
  REQUIRE(seq.size() == 3);
  const Frame f = seq.load(0);
  REQUIRE(f.depth.size() == px.size());
  for (std::size_t i = 0; i < px.size(); ++i) REQUIRE(f.depth[i] == static_cast<float>(px[i]));
  const IcvlLabel& l = seq.label(1);
  CHECK(l.name == "seq/image_0001.png");
  CHECK(l.uvd[5].x() == 151.0f);
  const Eigen::Vector3f p = Intrinsics::icvl().backproject(151.0f, 105.0f, 365.0f);
  CHECK((l.xyz[5] - p).norm() < 1e-4f);
  CHECK(l.xyz[0].y() < 0);  // v = 90 < cy = 120: above the centre, y down
  Frame out;
  CHECK(seq.try_load(0, out));
  CHECK_FALSE(seq.try_load(2, out));  // missing PNG: skipped and counted
  CHECK(seq.skipped() == 1);
  // Strict mode throws naming the file.
  IcvlSequence strict((tmp.path / "labels.txt").string());
  CHECK_THROWS_WITH(strict.load(2), Catch::Contains("image_0002.png"));

  // load_frame: 16-bit 320x240 -> ICVL; its label line is found by name.
  LoadOptions lo;
  lo.labels_path = (tmp.path / "labels.txt").string();
  const LoadedFrame lf = load_frame_labelled(img2, Format::kAuto, lo);
  CHECK(lf.format == Format::kIcvl);
  REQUIRE(lf.keypoints);
  CHECK(lf.keypoints->uvd[0].x() == 131.0f);
  CHECK(lf.keypoints->to_msra[3] == kThumbTip);
  CHECK(lf.keypoints->to_msra[0] == -1);
  CHECK(kIcvlToMsra[6] == kIndexTip);
  CHECK(kIcvlToMsra[14] == kLittlePip);
}

TEST_CASE("load_frame reads an MSRA frame with its joints and extras", "[datasets][msra]") {
  TempDir tmp("lf");
  Frame f;
  f.resize(Intrinsics::msra());
  f.depth[120 * 320 + 160] = 420.0f;
  f.has_joints = true;
  for (int k = 0; k < kNumJoints; ++k) f.joints[k] = Eigen::Vector3f(float(k), 2.0f * k, 400.0f);
  f.labels.assign(320 * 240, 3);
  {
    MsraWriter w(tmp.path.string());
    w.add(f);
    f.joints[0].x() = 77.0f;
    w.add(f);
  }
  const Frame g = load_frame((tmp.path / "000001_depth.bin").string());
  CHECK(g.has_joints);
  CHECK(g.joints[0].x() == Approx(77.0f));
  CHECK(g.joints[20].y() == Approx(40.0f));
  CHECK(g.labels == f.labels);
  LoadOptions no;
  no.joints = false;
  CHECK_FALSE(load_frame((tmp.path / "000000_depth.bin").string(), Format::kAuto, no).has_joints);
}

TEST_CASE("depth colour map and drawing", "[datasets][draw]") {
  Frame f;
  f.resize(Intrinsics::msra());
  for (int v = 0; v < 240; ++v)
    for (int u = 0; u < 320; ++u)
      f.depth[v * 320 + u] = u < 100 ? 0.0f : (u < 200 ? 300.0f : 700.0f);
  std::array<float, 2> range{};
  platform::RgbImage img = platform::colour_depth(f.view(), {}, &range);
  CHECK(range[0] == 300.0f);
  CHECK(range[1] == 700.0f);
  const auto black = img.at(50, 50), near = img.at(150, 50), far = img.at(250, 50);
  CHECK((black[0] == 0 && black[1] == 0 && black[2] == 0));
  CHECK(near[0] > near[2] + 100);  // warm
  CHECK(far[2] > far[0] + 100);    // cool

  // Joints drawn where they project; bones coloured per finger; hostile joints are harmless.
  Joints j{};
  for (int k = 0; k < kNumJoints; ++k)
    j[k] = Intrinsics::msra().backproject(160.0f, 120.0f, 400.0f);
  j[kIndexTip] = Intrinsics::msra().backproject(160.0f, 40.0f, 400.0f);
  j[kThumbTip] = Eigen::Vector3f(1e30f, -1e30f, 1.0f);
  j[kLittleTip] = Eigen::Vector3f(std::numeric_limits<float>::quiet_NaN(), 0.0f, 400.0f);
  j[kRingTip] = Eigen::Vector3f(0.0f, 0.0f, -400.0f);
  platform::draw_joints(img, Intrinsics::msra(), j);
  CHECK(img.at(160, 80) == platform::finger_colour(kIndex));  // on the index bone
  CHECK(img.at(160, 40) == platform::finger_colour(kIndex));  // the tip dot

  const std::vector<float> normals = {0.0f, 0.0f, -1.0f, 0.0f, 0.0f, 0.0f, 1.0f, -1.0f, 0.0f};
  const platform::RgbImage nm = platform::draw_normals(normals, 3, 1);
  CHECK(nm.at(0, 0) == std::array<std::uint8_t, 3>{128, 128, 0});
  CHECK(nm.at(1, 0) == std::array<std::uint8_t, 3>{0, 0, 0});
  CHECK(nm.at(2, 0) == std::array<std::uint8_t, 3>{255, 0, 128});
}

TEST_CASE("palmtree show draws a real frame into a PNG", "[datasets][cli]") {
  TempDir tmp("show");
  const std::string out = (tmp.path / "nyu.png").string();
  REQUIRE(run("show --input " + kReal + "depth_1_0000001.png --out " + out) == 0);
  const PngImage a = read_png(out);
  CHECK(a.width == 640);
  CHECK(a.height == 480);
  CHECK(a.channels == 3);
  const std::string plain = (tmp.path / "plain.png").string();
  REQUIRE(run("show --no-joints --input " + kReal + "depth_1_0000001.png --out " + plain) == 0);
  const PngImage b = read_png(plain);
  // The labels are drawn: pixels around the palm centre label differ from the plain image.
  int differ = 0;
  for (int v = 262; v <= 274; ++v)
    for (int u = 204; u <= 216; ++u)
      for (int c = 0; c < 3; ++c) differ += a.at(u, v, c) != b.at(u, v, c);
  CHECK(differ > 20);
  int coloured = 0;
  for (int i = 0; i < 640 * 480; ++i) coloured += b.samples[3 * i] + b.samples[3 * i + 2] > 0;
  CHECK(coloured > 100000);

  // SR305 with its camera and unit; an MSRA-style joints override file.
  {
    std::ofstream js(tmp.path / "j.json");
    js << "{\"joints\": [";
    for (int k = 0; k < 21; ++k)
      js << (k ? "," : "") << "[" << 10 * k - 100 << ", " << -5 * k << ", 450]";
    js << "]}";
  }
  CHECK(run("show --input " + kReal +
            "sr305_20210326-230536_30.png --unit 0.125 --intrinsics "
            "476.007,476.007,313.683,242.755,640,480 --joints " +
            (tmp.path / "j.json").string() + " --out " + (tmp.path / "sr.png").string()) == 0);
  CHECK(fs::exists(tmp.path / "sr.png"));
  // Errors exit non-zero.
  CHECK(run("show --input /nonexistent.png --out " + out) != 0);
  CHECK(run("show --input " + kReal + "hands17_image_D00000030.png --intrinsics 1,2,3 --out " +
            out) != 0);
  CHECK(run("show --out " + out) != 0);  // --input is required
  CHECK(run("show --help") == 0);
  // --normals-out needs a frame with normals.
  CHECK(run("show --input " + kReal + "depth_1_0000001.png --out " + out + " --normals-out " +
            (tmp.path / "n.png").string()) != 0);
  {
    Frame f;
    f.resize(Intrinsics::msra());
    f.depth[100 * 320 + 100] = 400.0f;
    f.has_joints = true;
    for (auto& j : f.joints) j = Eigen::Vector3f(0.0f, 0.0f, 400.0f);
    f.normals.assign(3 * 320 * 240, 0.0f);
    f.normals[3 * (100 * 320 + 100) + 2] = -1.0f;
    MsraWriter w((tmp.path / "msra").string());
    w.add(f);
  }
  REQUIRE(run("show --input " + (tmp.path / "msra" / "000000_depth.bin").string() + " --out " +
              out + " --normals-out " + (tmp.path / "n.png").string()) == 0);
  const PngImage n = read_png((tmp.path / "n.png").string());
  REQUIRE(n.width == 320);
  CHECK(n.at(100, 100, 0) == 128);
  CHECK(n.at(100, 100, 2) == 0);
  CHECK(n.at(0, 0, 0) == 0);
}
