// palmtree eval-normals: angular error of a normal estimator against a dataset's exact normals
// (NNNNNN_normals.bin), with coverage and speed (docs/normals.md).
#include <palmtree/normals.h>
#include <palmtree/platform/progress.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/normal_tree_train.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>

#include "command.h"
#include "normal_method.h"

namespace palmtree::cli {
namespace {

// The estimator's mask: valid depth, restricted to hand + forearm labels when the frame has
// labels.
void hand_mask(const train::Frame& f, std::vector<std::uint8_t>& m) {
  m.resize(f.depth.size());
  mask_from_valid_depth(f.view(), m.data());
  if (f.labels.size() == m.size())
    for (std::size_t i = 0; i < m.size(); ++i)
      if (!(part::is_hand(f.labels[i]) || f.labels[i] == part::kForearm)) m[i] = 0;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const std::size_t h = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + h, v.end());
  double m = v[h];
  if (v.size() % 2 == 0) m = (m + *std::max_element(v.begin(), v.begin() + h)) / 2.0;
  return m;
}

struct NormalsEvalArgs {
  std::string dataset, json;
  MethodArgs method;
  std::size_t frames = 0;  // 0 = all
};

int run_eval(const NormalsEvalArgs& a) {
  const train::Dataset ds(a.dataset);
  const std::size_t n = a.frames ? std::min(a.frames, ds.size()) : ds.size();
  if (n == 0) throw train::Error(a.dataset + ": no frames");
  NormalEstimator m;
  int mw = 0, mh = 0;
  std::vector<std::uint8_t> mask;
  std::vector<float> est;
  std::vector<double> errors, ms;
  std::size_t hand_pixels = 0, missing = 0, frames_without_normals = 0;
  platform::Progress progress("eval-normals", n);
  for (std::size_t k = 0; k < n; ++k) {
    const train::Frame f = ds.load(k);
    if (f.normals.size() != 3 * f.depth.size()) {
      ++frames_without_normals;
      progress.tick();
      continue;
    }
    if (f.width() > mw || f.height() > mh) {  // (re)size the estimator for the largest frame
      mw = std::max(mw, f.width());
      mh = std::max(mh, f.height());
      m = make_normal_estimator(a.method, mw, mh, "eval-normals");
    }
    hand_mask(f, mask);
    est.resize(3 * f.depth.size());
    const auto t0 = std::chrono::steady_clock::now();
    const int got = m.compute(f.view(), mask.data(), est.data(), nullptr);
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    if (got < 0) throw train::Error(f.source + ": the estimator refused the frame");
    const bool labelled = f.labels.size() == f.depth.size();
    for (std::size_t i = 0; i < f.depth.size(); ++i) {
      const float* g = &f.normals[3 * i];
      if (!(f.depth[i] > 0.f) || (g[0] == 0.f && g[1] == 0.f && g[2] == 0.f)) continue;
      if (labelled && !part::is_hand(f.labels[i])) continue;
      ++hand_pixels;
      const float* e = &est[3 * i];
      const double dot = double(e[0]) * g[0] + double(e[1]) * g[1] + double(e[2]) * g[2];
      const double le = std::sqrt(double(e[0]) * e[0] + double(e[1]) * e[1] + double(e[2]) * e[2]);
      const double lg = std::sqrt(double(g[0]) * g[0] + double(g[1]) * g[1] + double(g[2]) * g[2]);
      if (!(le > 0.0)) {
        ++missing;
        continue;
      }
      errors.push_back(std::acos(std::clamp(dot / (le * lg), -1.0, 1.0)) * 180.0 / M_PI);
    }
    progress.tick();
  }
  progress.finish();
  if (hand_pixels == 0)
    throw train::Error(a.dataset + ": no hand pixels with exact normals (NNNNNN_normals.bin) in " +
                       std::to_string(n) + " frames");
  double mean = 0.0;
  for (double e : errors) mean += e;
  mean = errors.empty() ? 0.0 : mean / errors.size();
  const double med = median(errors);
  const double miss = static_cast<double>(missing) / hand_pixels;
  const double ms_med = median(ms);
  std::printf(
      "%s: method %s, radius %.1f mm, %zu frames (%zu without normals), %zu hand pixels\n"
      "mean %.2f deg, median %.2f deg, missing %.2f %%, %.3f ms per frame (median)\n",
      a.dataset.c_str(), a.method.method.c_str(), a.method.radius_mm, n, frames_without_normals,
      hand_pixels, mean, med, 100.0 * miss, ms_med);
  if (!a.json.empty()) {
    nlohmann::json j = {{"method", a.method.method},
                        {"radius_mm", a.method.radius_mm},
                        {"frames", n - frames_without_normals},
                        {"hand_pixels", hand_pixels},
                        {"mean_deg", mean},
                        {"median_deg", med},
                        {"missing", miss},
                        {"ms_per_frame", ms_med}};
    std::ofstream out(a.json);
    out << j.dump(2) << "\n";
    if (!out) throw train::Error(a.json + ": write failed");
  }
  return 0;
}

const Registrar reg_eval_normals(
    "eval-normals",
    "Angular error (deg), missing fraction and speed of a normal estimator on a dataset with "
    "exact normals",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<NormalsEvalArgs>();
      sub.add_option(
             "--dataset", a->dataset,
             "MSRA-layout folder or root with NNNNNN_normals.bin (e.g. from palmtree synth)")
          ->required();
      sub.add_option("--method", a->method.method, "Estimator: pca|tree")->capture_default_str();
      sub.add_option("--model", a->method.model, "Normal tree model (--method tree)");
      sub.add_option("--radius", a->method.radius_mm, "Neighbourhood radius in mm (pca: 5-15)")
          ->capture_default_str();
      sub.add_option("--json", a->json,
                     "Write {mean_deg, median_deg, missing, ms_per_frame, ...} to this file");
      sub.add_option("--frames", a->frames, "Evaluate only the first N frames (default all)");
      return [a] { return run_eval(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
