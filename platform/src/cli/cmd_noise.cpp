// palmtree noise: the depth noise of a frame's hand surface (train/depth_noise.h), next to the
// renderer's sensor model at the same depth; how the synthetic noise was calibrated
// (docs/renderer.md).
#include <palmtree/segment.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/depth_noise.h>
#include <palmtree/train/renderer.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>

#include "command.h"

namespace palmtree::cli {
namespace {

struct NoiseArgs {
  std::string input, format = "auto";
  float unit = 0.f;
  int half = 2;
  float max_range = 30.f;
  bool json = false;
};

// Hand + forearm labels when the frame has them (synthetic), else the runtime's segmentation
// (the nearest sizeable blob, forearm trimmed), as the pose pipeline sees the frame.
std::vector<std::uint8_t> noise_mask(const train::Frame& f, const std::string& path,
                                     const char** how) {
  std::vector<std::uint8_t> m(f.depth.size(), 0);
  if (f.labels.size() == m.size()) {
    for (std::size_t i = 0; i < m.size(); ++i)
      m[i] = part::is_hand(f.labels[i]) || f.labels[i] == part::kForearm;
    *how = "hand labels";
    return m;
  }
  Segmenter seg;
  std::vector<std::uint8_t> scratch(Segmenter::scratch_bytes(f.width(), f.height()) + 8);
  if (!seg.init(scratch.data(), scratch.size(), f.width(), f.height()))
    throw train::Error(path + ": cannot set up the segmentation for this frame size");
  if (!seg.run(f.view(), m.data()).found)
    throw train::Error(path + ": no hand found (no sizeable blob within the depth band)");
  *how = "segmented hand";
  return m;
}

int run_noise(const NoiseArgs& a) {
  train::LoadOptions lo;
  apply_depth_unit(a.unit, lo);
  const train::LoadedFrame lf =
      train::load_frame_labelled(a.input, train::parse_format(a.format), lo);
  const train::Frame& f = lf.frame;
  const char* how = "";
  const std::vector<std::uint8_t> mask = noise_mask(f, a.input, &how);
  train::DepthNoiseParams p;
  p.half = a.half;
  p.max_range_mm = a.max_range;
  const train::DepthNoiseEstimate e = train::estimate_depth_noise(f.view(), mask.data(), p);
  if (!e.ok())
    throw train::Error(a.input + ": no " + std::to_string(2 * a.half + 1) + "x" +
                       std::to_string(2 * a.half + 1) + " window lies wholly on the hand");
  // The renderer's default sensor at the same depth, for the smallest and largest scale, as
  // the estimator reads it (quantisation included).
  const train::SynthConfig cfg;
  auto model_sd = [](double z, float scale) {
    train::SensorModel sm;
    sm.sigma_scale = scale;
    return sm.measured_sd_at(static_cast<float>(z));
  };
  const train::SensorModel sm;
  const double z = e.median_depth_mm;
  const double lo_sd = model_sd(z, cfg.sigma_scale_min), hi_sd = model_sd(z, cfg.sigma_scale_max);
  if (a.json) {
    nlohmann::json j;
    j["input"] = a.input;
    j["mask"] = how;
    j["window"] = 2 * a.half + 1;
    j["windows"] = e.windows;
    j["median_depth_mm"] = z;
    j["sd_mm"] = e.sd_mm;
    j["renderer_sd_mm"] = {lo_sd, hi_sd};
    nlohmann::json bins = nlohmann::json::array();
    for (const train::DepthNoiseBin& b : e.bins)
      bins.push_back({{"z_mm", {b.z_lo, b.z_hi}}, {"windows", b.windows}, {"sd_mm", b.sd_mm}});
    j["bins"] = bins;
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("%s: %s, %zu windows of %dx%d, median depth %.0f mm: noise sd %.3f mm\n",
              a.input.c_str(), how, e.windows, 2 * a.half + 1, 2 * a.half + 1, z, e.sd_mm);
  std::printf(
      "  renderer's sensor model at %.0f mm: sd %.3f-%.3f mm (sigma_scale %.2f-%.2f, "
      "with its %.0f mm quantisation)\n",
      z, lo_sd, hi_sd, static_cast<double>(cfg.sigma_scale_min),
      static_cast<double>(cfg.sigma_scale_max), static_cast<double>(sm.quantum));
  for (const train::DepthNoiseBin& b : e.bins)
    std::printf("  %4.0f-%4.0f mm: %7zu windows, sd %.3f mm\n", static_cast<double>(b.z_lo),
                static_cast<double>(b.z_hi), b.windows, b.sd_mm);
  return 0;
}

const Registrar reg_noise(
    "noise",
    "Measure a frame's depth noise on the hand (quadratic-fit residuals) next to the renderer's "
    "sensor model",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<NoiseArgs>();
      sub.add_option("--input", a->input,
                     "Depth frame: MSRA NNNNNN_depth.bin (its labels give the hand), ICVL/generic "
                     "16-bit PNG, NYU RGB PNG (segmented)")
          ->required();
      sub.add_option("--format", a->format, "Frame format: auto|msra|icvl|nyu|png")
          ->check(CLI::IsMember({"auto", "msra", "icvl", "nyu", "png"}))
          ->capture_default_str();
      sub.add_option("--unit", a->unit, "Depth unit of a generic 16-bit PNG in mm (SR305: 0.125)");
      sub.add_option("--half", a->half, "Window half-size (1-4)")
          ->check(CLI::Range(1, 4))
          ->capture_default_str();
      sub.add_option("--max-range", a->max_range,
                     "Skip windows whose depths span more than this (mm): depth steps")
          ->check(CLI::PositiveNumber)
          ->capture_default_str();
      sub.add_flag("--json", a->json,
                   "Print JSON: windows, median_depth_mm, sd_mm, renderer_sd_mm, bins");
      return [a] { return run_noise(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
