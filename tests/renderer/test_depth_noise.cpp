// Depth noise estimation (train/depth_noise.h) and the calibration of the renderer's sensor
// model against the real frames in tests/data/real.
#include <palmtree/segment.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/depth_noise.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <vector>

#include <sys/wait.h>

#include "../test_util.h"

using namespace palmtree;
using namespace palmtree::train;

namespace {

const std::string kReal = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";

// A curved, tilted surface over a 160 x 120 image, with iid Gaussian noise of sd `sd`.
std::vector<float> surface(float sd, unsigned seed, float step_mm = 0.f) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> n(0.f, 1.f);
  std::vector<float> z(160 * 120);
  for (int v = 0; v < 120; ++v)
    for (int u = 0; u < 160; ++u) {
      const float du = static_cast<float>(u - 80), dv = static_cast<float>(v - 60);
      float d =
          500.f + 0.6f * du - 0.3f * dv + 0.01f * du * du + 0.004f * du * dv + 0.02f * dv * dv;
      if (u >= 100) d += step_mm;  // a depth step down the image
      z[static_cast<std::size_t>(v) * 160 + u] = d + sd * n(rng);
    }
  return z;
}

DepthView view_of(const std::vector<float>& z) {
  return DepthView{z.data(), Intrinsics{200.f, 200.f, 80.f, 60.f, 160, 120}};
}

// The renderer's default sensor at depth z for the given scale, as the estimator reads it.
double model_total_sd(double z, float scale) {
  SensorModel sm;
  sm.sigma_scale = scale;
  return sm.measured_sd_at(static_cast<float>(z));
}

DepthNoiseEstimate real_frame_noise(const std::string& file, std::optional<float> unit = {}) {
  LoadOptions lo;
  lo.unit_mm = unit;
  const Frame f = load_frame(kReal + file, Format::kAuto, lo);
  Segmenter seg;
  std::vector<std::uint8_t> scratch(Segmenter::scratch_bytes(f.width(), f.height()) + 8);
  REQUIRE(seg.init(scratch.data(), scratch.size(), f.width(), f.height()));
  std::vector<std::uint8_t> mask(f.depth.size());
  REQUIRE(seg.run(f.view(), mask.data()).found);
  return estimate_depth_noise(f.view(), mask.data());
}

// Runs `palmtree noise ARGS`, stdout and stderr into `out`; the exit code.
int run_noise(const std::string& args, const std::string& out) {
  const std::string cmd = std::string(PALMTREE_CLI) + " noise " + args + " > " + out + " 2>&1";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

std::string slurp(const std::string& p) {
  std::ifstream is(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(is), std::istreambuf_iterator<char>()};
}

}  // namespace

TEST_CASE("depth noise: iid Gaussian noise on a curved surface reads its sd", "[noise]") {
  for (const float sd : {0.25f, 0.5f, 2.0f}) {
    const std::vector<float> z = surface(sd, 7);
    for (const int half : {1, 2, 3}) {
      DepthNoiseParams p;
      p.half = half;
      p.max_range_mm = 100.f;
      const DepthNoiseEstimate e = estimate_depth_noise(view_of(z), nullptr, p);
      INFO("sd " << sd << " half " << half << " windows " << e.windows << " -> " << e.sd_mm);
      REQUIRE(e.ok());
      CHECK(e.sd_mm == Approx(sd).epsilon(0.08));
      CHECK(e.median_depth_mm == Approx(500.0).margin(40.0));
    }
  }
}

TEST_CASE("depth noise: a smooth surface without noise reads zero, steps do not count", "[noise]") {
  const std::vector<float> smooth = surface(0.f, 1);
  CHECK(estimate_depth_noise(view_of(smooth), nullptr).sd_mm < 1e-3);
  // A 20 mm step inside max_range: the windows across it are a minority, the median ignores
  // them; a 40 mm step is skipped outright.
  const std::vector<float> step = surface(0.f, 1, 20.f);
  const DepthNoiseEstimate e = estimate_depth_noise(view_of(step), nullptr);
  CHECK(e.ok());
  CHECK(e.sd_mm < 1e-3);
  const std::vector<float> big = surface(0.f, 1, 40.f);
  const DepthNoiseEstimate b = estimate_depth_noise(view_of(big), nullptr);
  CHECK(b.windows < e.windows);
  CHECK(b.sd_mm < 1e-3);
}

TEST_CASE("depth noise: masks, holes, empty frames and bad parameters", "[noise]") {
  std::vector<float> z = surface(1.f, 3);
  std::vector<std::uint8_t> mask(z.size(), 0);
  CHECK_FALSE(estimate_depth_noise(view_of(z), mask.data()).ok());  // nothing on the mask
  for (int v = 20; v < 60; ++v)
    for (int u = 20; u < 60; ++u) mask[static_cast<std::size_t>(v) * 160 + u] = 1;
  const DepthNoiseEstimate m = estimate_depth_noise(view_of(z), mask.data());
  CHECK(m.windows == 36u * 36u);  // windows wholly inside the 40 x 40 square
  for (std::size_t i = 0; i < z.size(); i += 7) z[i] = 0.f;  // holes: windows touching them skip
  const DepthNoiseEstimate h = estimate_depth_noise(view_of(z), nullptr);
  CHECK(h.windows < 156u * 116u);
  std::vector<float> zero(z.size(), 0.f);
  CHECK_FALSE(estimate_depth_noise(view_of(zero), nullptr).ok());
  DepthNoiseParams bad;
  bad.half = 0;
  CHECK_THROWS_AS(estimate_depth_noise(view_of(z), nullptr, bad), Error);
  bad.half = 2;
  bad.max_range_mm = 0.f;
  CHECK_THROWS_AS(estimate_depth_noise(view_of(z), nullptr, bad), Error);
}

TEST_CASE("depth noise: the renderer's sensor model reads as specified", "[noise][renderer]") {
  SynthConfig c;
  c.dist_min = c.dist_max = 400.f;
  c.yaw_min = c.yaw_max = 0.f;
  c.pitch_min = c.pitch_max = 0.f;
  const SynthGenerator g(c, 5);
  for (const float scale : {0.1f, 1.0f}) {
    SynthSample s = g.sample(0);
    s.gesture = -1;
    s.sensor.sigma_scale = scale;
    const Frame f = g.render(s);
    std::vector<std::uint8_t> mask(f.depth.size());
    for (std::size_t i = 0; i < mask.size(); ++i) mask[i] = part::is_hand(f.labels[i]);
    const DepthNoiseEstimate e = estimate_depth_noise(f.view(), mask.data());
    REQUIRE(e.ok());
    const double expected = model_total_sd(e.median_depth_mm, scale);
    INFO("scale " << scale << " at " << e.median_depth_mm << " mm: " << e.sd_mm << " vs "
                  << expected);
    CHECK(e.sd_mm == Approx(expected).epsilon(0.2));
  }
}

// The calibration itself: at each real frame's depth, the default generator's noise spans the
// measured noise (its largest scale is noisier than the sensor) without being wildly noisier
// (at most 4 times). The frames: NYU (Kinect v1, ~750 mm), HANDS2017 (~570 mm), SR305.
TEST_CASE("depth noise: the renderer's default noise is calibrated to the real frames",
          "[noise][renderer][real]") {
  const SynthConfig cfg;
  struct Real {
    const char* file;
    std::optional<float> unit;
    double lo, hi;  // the measured sd must lie here (mm): a guard on the estimator itself
  };
  for (const Real& r : {Real{"depth_1_0000001.png", {}, 0.3, 1.0},
                        Real{"hands17_image_D00000030.png", {}, 0.15, 0.6},
                        Real{"sr305_20210326-231615_0.png", 0.125f, 0.01, 0.3}}) {
    const DepthNoiseEstimate e = real_frame_noise(r.file, r.unit);
    REQUIRE(e.ok());
    const double hi_model = model_total_sd(e.median_depth_mm, cfg.sigma_scale_max);
    const double lo_model = model_total_sd(e.median_depth_mm, cfg.sigma_scale_min);
    INFO(r.file << ": " << e.windows << " windows at " << e.median_depth_mm << " mm, sd " << e.sd_mm
                << "; renderer " << lo_model << "-" << hi_model);
    CHECK(e.windows > 1000u);
    CHECK(e.sd_mm > r.lo);
    CHECK(e.sd_mm < r.hi);
    CHECK(e.sd_mm < hi_model);
    if (e.sd_mm > 0.2) CHECK(hi_model < 4.0 * e.sd_mm);  // the two Kinect-class sensors
  }
}

TEST_CASE("palmtree noise: real and synthetic frames, JSON, errors", "[noise][cli]") {
  const test::TempDir dir("noise_cli");
  const std::string out = dir.file("out.txt");
  REQUIRE(run_noise("--input " + kReal + "depth_1_0000001.png --json", out) == 0);
  const nlohmann::json j = nlohmann::json::parse(slurp(out));
  CHECK(j["mask"] == "segmented hand");
  CHECK(j["windows"].get<int>() > 1000);
  CHECK(j["sd_mm"].get<double>() > 0.3);
  CHECK(j["sd_mm"].get<double>() < 1.0);
  CHECK(j["renderer_sd_mm"][1].get<double>() > j["sd_mm"].get<double>());
  CHECK(j["bins"].size() >= 1u);
  // A synthetic frame: its labels are the mask.
  const std::string synth = std::string(PALMTREE_CLI) + " synth --out " + dir.file("s") +
                            " --frames 1 --seed 3 > /dev/null 2>&1";
  REQUIRE(std::system(synth.c_str()) == 0);
  REQUIRE(run_noise("--input " + dir.file("s/000000_depth.bin"), out) == 0);
  CHECK(test::contains(slurp(out), "hand labels"));
  CHECK(test::contains(slurp(out), "noise sd"));
  // Errors name the file or the option.
  CHECK(run_noise("--input " + dir.file("missing.png"), out) != 0);
  CHECK(test::contains(slurp(out), "missing.png"));
  CHECK(run_noise("--input " + kReal + "depth_1_0000001.png --half 9", out) != 0);
  // No hand: an all-background 16-bit PNG would need a writer; an SR305 frame read in metres
  // puts everything beyond the segmentation's depth range.
  CHECK(run_noise("--input " + kReal + "sr305_20210326-231615_0.png --unit 100", out) != 0);
  CHECK(test::contains(slurp(out), "no hand found"));
}
