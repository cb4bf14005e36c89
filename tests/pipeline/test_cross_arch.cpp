// The same joints on every architecture: the bundled default model (models/default.ptm) on a
// fixed set of frames -- the real frames of tests/data/real and synthetic frames stored as
// 16-bit PNGs in tests/data/crossarch -- against the joints an x86-64 (SSE2) build wrote into
// tests/data/crossarch/reference.json. CI runs this test natively and, cross-built, under
// qemu-aarch64 (NEON) and qemu-arm (armv7 NEON): every joint must lie within kBoundMm of the
// reference.
//
// Regenerate after changing the default model or the runtime's arithmetic (on x86-64):
//   PALMTREE_WRITE_CROSSARCH=1 build/release/tests/test_pipeline "[crossarch]"
#include <palmtree/codegen/flatten.h>
#include <palmtree/crc32c.h>
#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/simd.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>
#include <palmtree/train/renderer.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

using namespace palmtree;

namespace {

// Largest joint move allowed between architectures (mm), and the largest mean move over all
// joints of all frames. The kernels give the same bits on every backend; what may differ is
// libm (std::atan2, std::cos, ... in the frames) by an ulp, which can flip a split far down a
// tree and move that joint's votes: measured on aarch64, one fingertip of 210 joints moved
// 2.3 mm and every other joint less than 1 mm. The mean bound catches any systematic drift.
constexpr float kBoundMm = 5.0f;
constexpr float kMeanBoundMm = 0.1f;
constexpr int kSynthFrames = 6;
constexpr float kSynthUnitMm = 0.125f;  // the PNGs' depth unit

const std::string kReal = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";
const std::string kDir = std::string(PALMTREE_TEST_DATA_DIR) + "/crossarch/";

struct Input {
  std::string name;
  train::Frame frame;
};

std::string synth_name(int k) { return "synth_" + std::to_string(k) + ".png"; }

// Renders the synthetic frames and stores them as 16-bit PNGs (x86-64 only, when writing).
void write_synth_frames() {
  const train::SynthGenerator gen(train::SynthConfig{}, 9090);
  for (int k = 0; k < kSynthFrames; ++k) {
    const train::Frame f = gen.render(static_cast<std::uint64_t>(k));
    std::vector<std::uint16_t> px(f.depth.size());
    for (std::size_t i = 0; i < px.size(); ++i) {
      const float z = f.depth[i];
      px[i] = z > 0.f && z < 8000.f ? static_cast<std::uint16_t>(std::lround(z / kSynthUnitMm)) : 0;
    }
    train::write_png_gray16(kDir + synth_name(k), f.width(), f.height(), px);
  }
}

std::vector<Input> inputs() {
  std::vector<Input> in;
  in.push_back({"depth_1_0000001.png", train::load_frame(kReal + "depth_1_0000001.png")});
  in.push_back(
      {"hands17_image_D00000030.png", train::read_png_depth(kReal + "hands17_image_D00000030.png",
                                                            train::hands17_intrinsics(), 1.0f)});
  for (const char* name : {"sr305_20210326-230536_30.png", "sr305_20210326-231615_0.png"})
    in.push_back({name, train::read_png_depth(kReal + name, train::sr305_intrinsics(), 0.125f)});
  for (int k = 0; k < kSynthFrames; ++k)
    in.push_back({synth_name(k),
                  train::read_png_depth(kDir + synth_name(k), Intrinsics::msra(), kSynthUnitMm)});
  return in;
}

}  // namespace

TEST_CASE("pipeline: joints on this architecture match the x86-64 reference", "[crossarch]") {
  const bool write = std::getenv("PALMTREE_WRITE_CROSSARCH") != nullptr;
  if (write) write_synth_frames();
  const train::AlignedVector<std::uint8_t> bytes =
      train::read_aligned_file(std::string(PALMTREE_MODELS_DIR) + "/default.ptm");
  const std::uint32_t crc = crc32c(bytes.data(), bytes.size());
  Model model;
  REQUIRE(model.load(bytes.data(), bytes.size()));
  EstimatorConfig cfg;
  cfg.max_width = 640;
  cfg.max_height = 480;
  cfg.threads = 1;
  Estimator est;
  REQUIRE(est.create(model, cfg) == Status::kOk);

  const std::vector<Input> in = inputs();
  nlohmann::json out = nlohmann::json::object();
  out["model_crc32c"] = crc;
  out["backend"] = simd::kNativeName;
  out["frames"] = nlohmann::json::array();
  std::vector<Estimate> got(in.size());
  int found = 0;
  for (std::size_t i = 0; i < in.size(); ++i) {
    INFO(in[i].name);
    const Status s = est.estimate(in[i].frame.view(), &got[i]);
    REQUIRE((s == Status::kOk || s == Status::kNoHand));
    found += s == Status::kOk;
    nlohmann::json joints = nlohmann::json::array();
    for (const auto& p : got[i].joints) joints.push_back({p.x(), p.y(), p.z()});
    out["frames"].push_back(
        {{"file", in[i].name}, {"found", s == Status::kOk}, {"joints", joints}});
  }
  CHECK(found >= 8);
  if (write) {
    std::ofstream(kDir + "reference.json") << out.dump(1) << "\n";
    WARN("wrote " << kDir << "reference.json (backend " << simd::kNativeName << ")");
    return;
  }
  std::ifstream f(kDir + "reference.json");
  REQUIRE(f.good());
  const nlohmann::json ref = nlohmann::json::parse(f);
  INFO("reference written by the " << ref.at("backend").get<std::string>()
                                   << " backend; this build: " << simd::kNativeName);
  // A different default model needs a new reference (see the comment at the top).
  REQUIRE(ref.at("model_crc32c").get<std::uint32_t>() == crc);
  REQUIRE(ref.at("frames").size() == in.size());
  float worst = 0.f, sum = 0.f;
  int joints = 0;
  for (std::size_t i = 0; i < in.size(); ++i) {
    const nlohmann::json& r = ref.at("frames")[i];
    INFO(in[i].name);
    REQUIRE(r.at("file").get<std::string>() == in[i].name);
    CHECK(r.at("found").get<bool>() == (got[i].status == Status::kOk));
    for (int j = 0; j < kNumJoints; ++j) {
      const auto& a = r.at("joints")[static_cast<std::size_t>(j)];
      const Eigen::Vector3f p(a[0].get<float>(), a[1].get<float>(), a[2].get<float>());
      const float d = (got[i].joints[j] - p).norm();
      worst = std::max(worst, d);
      sum += d;
      ++joints;
      INFO("joint " << j);
      CHECK(d <= kBoundMm);
    }
  }
  const float mean = joints ? sum / static_cast<float>(joints) : 0.f;
  CHECK(mean <= kMeanBoundMm);
  std::printf(
      "crossarch: %zu frames, %d with a hand, joint moves from the reference: largest "
      "%.4f mm (bound %.1f), mean %.5f mm (bound %.2f), backend %s\n",
      in.size(), found, worst, kBoundMm, mean, kMeanBoundMm, simd::kNativeName);
}
