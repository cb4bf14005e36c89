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

namespace palmtree::cli {
namespace {

// A normal estimator selected by --method. compute() has the PcaNormals::compute contract:
// 3 floats per pixel (zero off the mask), optional edge mask, returns the normals written.
struct NormalMethod {
  std::function<int(const DepthView&, const std::uint8_t* mask, float* normals, std::uint8_t* edge)>
      compute;
};

struct MethodArgs {
  std::string method = "pca";
  std::string model;
  float radius_mm = 10.0f;
};

// One branch per method.
NormalMethod make_method(const MethodArgs& a, int width, int height) {
  if (a.method == "pca") {
    if (!a.model.empty()) std::fprintf(stderr, "palmtree normals: --model is ignored by pca\n");
    auto pca = std::make_shared<PcaNormals>();
    PcaNormalParams p;
    p.radius_mm = a.radius_mm;
    if (!pca->init(width, height, p))
      throw train::Error("pca: --radius " + std::to_string(a.radius_mm) +
                         " mm is out of range (2-30 mm)");
    return {[pca](const DepthView& d, const std::uint8_t* m, float* n, std::uint8_t* e) {
      return pca->compute(d, m, n, e);
    }};
  }
  if (a.method == "tree") {  // the normal tree (docs/normal_tree.md); --radius comes from the model
    const std::string path = a.model.empty() ? models_dir() + "/normal_tree.ptn" : a.model;
    auto tree = std::make_shared<train::NormalTreeHandle>(path);
    if (!tree->tree().init(width, height))
      throw train::Error(path + ": cannot size the normal tree for " + std::to_string(width) +
                         " x " + std::to_string(height));
    return {[tree](const DepthView& d, const std::uint8_t* m, float* n, std::uint8_t* e) {
      return tree->tree().compute(d, m, n, e);
    }};
  }
  throw train::Error("unknown --method '" + a.method + "' (known: pca, tree)");
}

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
  std::string input, out, png;
  MethodArgs method;
};

int run_normals(const NormalsArgs& a) {
  const train::Frame f = train::load_frame(a.input);
  const NormalMethod m = make_method(a.method, f.width(), f.height());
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

const Registrar reg(
    "normals", "Per-pixel surface normals of one depth frame (float32 H x W x 3, camera frame)",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<NormalsArgs>();
      sub.add_option("--input", a->input,
                     "Depth frame: MSRA NNNNNN_depth.bin (labels next to it restrict the mask to "
                     "hand + forearm), ICVL/generic 16-bit PNG, NYU RGB PNG")
          ->required();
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
