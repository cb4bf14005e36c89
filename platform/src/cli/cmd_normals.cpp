// palmtree normals: per-pixel surface normals of one depth frame (docs/normals.md).
#include <palmtree/normals.h>
#include <palmtree/platform/draw.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/normal_tree_train.h>

#include <chrono>
#include <cstdio>
#include <functional>
#include <memory>

#include "command.h"
#include "normal_method.h"

namespace palmtree::cli {
namespace {

// The estimator's mask: valid depth, restricted to hand + forearm labels when the frame has
// labels.
std::vector<std::uint8_t> hand_mask(const train::Frame& f) {
  std::vector<std::uint8_t> m(f.depth.size());
  mask_from_valid_depth(f.view(), m.data());
  if (f.labels.size() == m.size())
    for (std::size_t i = 0; i < m.size(); ++i)
      if (!(part::is_hand(f.labels[i]) || f.labels[i] == part::kForearm)) m[i] = 0;
  return m;
}

struct NormalsArgs {
  std::string input, out, png, format = "auto", intrinsics;
  float unit = 0.f;
  MethodArgs method;
};

int run_normals(const NormalsArgs& a) {
  train::LoadOptions lo;
  apply_intrinsics(a.intrinsics, lo);
  apply_depth_unit(a.unit, lo);
  const train::LoadedFrame lf =
      train::load_frame_labelled(a.input, train::parse_format(a.format), lo);
  warn_assumed_camera("normals", lf);
  const train::Frame& f = lf.frame;
  const NormalEstimator m = make_normal_estimator(a.method, f.width(), f.height(), "normals");
  const std::vector<std::uint8_t> mask = hand_mask(f);
  std::vector<float> normals(3 * f.depth.size());
  std::vector<std::uint8_t> edge(f.depth.size());
  const auto t0 = std::chrono::steady_clock::now();
  const int got = m.compute(f.view(), mask.data(), normals.data(), edge.data());
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (got < 0) throw train::Error(a.input + ": the estimator refused the frame");
  std::FILE* fp = std::fopen(a.out.c_str(), "wb");
  if (!fp) throw train::Error(a.out + ": cannot open for writing");
  const std::size_t wrote = std::fwrite(normals.data(), sizeof(float), normals.size(), fp);
  if (std::fclose(fp) != 0 || wrote != normals.size()) throw train::Error(a.out + ": write failed");
  if (!a.png.empty())
    platform::write_png(a.png, platform::draw_normals(normals, f.width(), f.height()));
  std::size_t hand = 0, edges = 0;
  for (std::size_t i = 0; i < mask.size(); ++i) {
    hand += mask[i] != 0;
    edges += edge[i] != 0;
  }
  std::printf(
      "%s: %dx%d, method %s, %zu hand pixels, %d normals (%.1f %% missing), %zu silhouette "
      "pixels, %.2f ms -> %s (float32 %d x %d x 3)%s%s\n",
      a.input.c_str(), f.width(), f.height(), a.method.method.c_str(), hand, got,
      hand ? 100.0 * static_cast<double>(hand - static_cast<std::size_t>(got)) / hand : 0.0, edges,
      ms, a.out.c_str(), f.height(), f.width(), a.png.empty() ? "" : ", ", a.png.c_str());
  return 0;
}

const Registrar reg_normals(
    "normals", "Per-pixel surface normals of one depth frame (float32 H x W x 3, camera frame)",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<NormalsArgs>();
      sub.add_option("--input", a->input,
                     "Depth frame: MSRA NNNNNN_depth.bin (labels next to it restrict the mask to "
                     "hand + forearm), ICVL/generic 16-bit PNG, NYU RGB PNG")
          ->required();
      sub.add_option("--format", a->format, "Frame format: auto|msra|icvl|nyu|png")
          ->capture_default_str();
      sub.add_option("--intrinsics", a->intrinsics,
                     "Camera as fx,fy,cx,cy (the frame's size) or fx,fy,cx,cy,w,h (default: the "
                     "format's own; a generic PNG: the MSRA camera scaled to the frame, with a "
                     "warning)");
      sub.add_option("--unit", a->unit, "Depth unit of a generic 16-bit PNG in mm (default 1)");
      sub.add_option("--method", a->method.method, "Estimator: pca|tree")->capture_default_str();
      sub.add_option("--model", a->method.model, "Normal tree model (--method tree)");
      sub.add_option("--radius", a->method.radius_mm, "Neighbourhood radius in mm (pca: 5-15)")
          ->capture_default_str();
      sub.add_option("--out", a->out,
                     "Output: raw float32 normals, H x W x 3 row-major, zero off the hand")
          ->required();
      sub.add_option("--png", a->png, "Also draw the normals as RGB (n + 1) / 2 into this PNG");
      return [a] { return run_normals(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
