// `palmtree synth`: MSRA-layout output, identical for any thread count, argument errors.
#include <palmtree/train/datasets.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include <sys/wait.h>
#include <unistd.h>

using namespace palmtree;
using namespace palmtree::train;
namespace fs = std::filesystem;

namespace {

int run(const std::string& args) {
  const std::string cmd = std::string(PALMTREE_CLI) + " synth " + args + " > /dev/null 2>&1";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

std::string slurp(const fs::path& p) {
  std::ifstream is(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(is), std::istreambuf_iterator<char>()};
}

fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() /
                     ("palmtree_test_synth_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  return d;
}

}  // namespace

TEST_CASE("palmtree synth writes an MSRA folder, the same for any thread count",
          "[renderer][cli]") {
  const fs::path a = temp_dir("a"), b = temp_dir("b");
  const std::string common = " --frames 7 --seed 12 --clutter --yaw -30 30 --dist 250 450";
  REQUIRE(run("--out " + a.string() + common + " --threads 1") == 0);
  REQUIRE(run("--out " + b.string() + common + " --threads 3") == 0);
  int files = 0;
  for (const auto& e : fs::directory_iterator(a)) {
    const fs::path other = b / e.path().filename();
    REQUIRE(fs::exists(other));
    CHECK(slurp(e.path()) == slurp(other));
    ++files;
  }
  CHECK(files == 1 + 3 * 7 + 1);  // joint.txt, depth/normals/labels per frame, synth.json

  // Read back: the frames are the generator's, viewpoints inside the requested ranges.
  const MsraFolder folder(a.string());
  REQUIRE(folder.size() == 7);
  SynthConfig cfg;
  cfg.clutter = true;
  cfg.yaw_min = -30;
  cfg.yaw_max = 30;
  cfg.dist_min = 250;
  cfg.dist_max = 450;
  const SynthGenerator gen(cfg, 12);
  for (std::size_t i = 0; i < folder.size(); ++i) {
    const Frame f = folder.load(i);
    const Frame g = gen.render(i);
    CHECK(f.depth == g.depth);
    CHECK(f.labels == g.labels);
    CHECK(f.normals == g.normals);
    for (int j = 0; j < kNumJoints; ++j) CHECK((f.joints[j] - g.joints[j]).norm() < 1e-3f);
    const SynthSample s = gen.sample(i);
    CHECK(s.view.yaw >= -30.0f);
    CHECK(s.view.yaw <= 30.0f);
  }
  fs::remove_all(a);
  fs::remove_all(b);
}

TEST_CASE("palmtree synth rejects bad arguments", "[renderer][cli]") {
  const fs::path d = temp_dir("bad");
  const std::string out = " --out " + d.string();
  CHECK(run("--help") == 0);
  CHECK(run(out + " --frames 0") != 0);
  CHECK(run(out) != 0);  // --frames is required
  CHECK(run(out + " --frames 2 --yaw 10 -10") != 0);
  CHECK(run(out + " --frames 2 --dist 0 100") != 0);
  CHECK(run(out + " --frames 2 --intrinsics 1,2,3") != 0);
  CHECK(run(out + " --frames 2 --intrinsics 240,240,160,120,320,x") != 0);
  CHECK(run(out + " --frames 2 --poses nope") != 0);
  CHECK(run(out + " --frames 2 --threads 0") != 0);
  CHECK_FALSE(fs::exists(d / "joint.txt"));
  // A valid small run with other intrinsics and no noise.
  CHECK(run(out + " --frames 2 --no-noise --poses gestures --intrinsics 300,300,160,120,320,240") ==
        0);
  const MsraFolder folder(d.string());
  REQUIRE(folder.size() == 2);
  const Frame f = folder.load(0);
  CHECK(f.K.fx == 300.0f);
  fs::remove_all(d);
}

TEST_CASE("palmtree synth: the randomised family options", "[renderer][cli][family]") {
  const fs::path d = temp_dir("family");
  const std::string out = " --out " + d.string();
  CHECK(run(out + " --frames 2 --family nope") != 0);
  CHECK(run(out + " --frames 2 --surface cube") != 0);
  CHECK(run(out + " --frames 2 --hand-length 200 150") != 0);
  CHECK(run(out + " --frames 2 --hand-length 150") != 0);
  CHECK(run(out + " --frames 2 --forearm 0 100") != 0);
  CHECK(run(out + " --frames 2 --camera-family") != 0);  // per-frame cameras: not in one folder
  CHECK_FALSE(fs::exists(d / "joint.txt"));
  REQUIRE(run(out + " --frames 4 --seed 3 --family cross --hand-length 150 160 --forearm 30 60") ==
          0);
  SynthConfig cfg;
  REQUIRE(apply_family("cross", cfg));
  cfg.hand_length_min = 150;
  cfg.hand_length_max = 160;
  cfg.forearm_min = 30;
  cfg.forearm_max = 60;
  const SynthGenerator gen(cfg, 3);
  const MsraFolder folder(d.string());
  REQUIRE(folder.size() == 4);
  for (std::size_t i = 0; i < folder.size(); ++i) {
    const Frame f = folder.load(i);
    const Frame g = gen.render(i);
    CHECK(f.depth == g.depth);
    CHECK(f.labels == g.labels);
    const SynthSample s = gen.sample(i);
    CHECK(s.surface == HandSurface::kEllipsoid);
    CHECK(s.shape.hand_length() >= 150.0f - 0.01f);
    CHECK(s.shape.hand_length() <= 160.0f + 0.01f);
  }
  const std::string meta = slurp(d / "synth.json");
  CHECK(meta.find("\"surface\": \"ellipsoid\"") != std::string::npos);
  CHECK(meta.find("\"family\": \"cross\"") != std::string::npos);
  fs::remove_all(d);
  // --surface and --sensor-family alone.
  REQUIRE(run(out + " --frames 2 --surface ellipsoid --sensor-family --proportions") == 0);
  fs::remove_all(d);
}
