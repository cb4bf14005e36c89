// palmtree train-normals: trains the von Mises normal regression tree (paper 3.4) on synthetic
// frames or an MSRA-layout dataset with exact normals, writes the .ptn model and reports the
// training time and the held-out angular error next to the PCA normals' (docs/normal_tree.md).
#include <palmtree/normal_tree.h>
#include <palmtree/normals.h>
#include <palmtree/platform/progress.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/normal_tree_train.h>
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "command.h"

namespace palmtree::cli {
namespace {

struct Args {
  std::string dataset, out;
  std::size_t synth = 0;
  std::uint64_t seed = 1;
  std::size_t holdout = 0;  // 0 = default (synth: 20 extra frames; dataset: 10 %, at most 200)
  int samples_per_frame = 1000;
  train::NormalTreeTrainOptions opt;
};

using Clock = std::chrono::steady_clock;
double secs(Clock::time_point a) { return std::chrono::duration<double>(Clock::now() - a).count(); }

// The estimators' mask, as eval-normals builds it: a measured depth, restricted to hand and
// forearm labels when the frame has labels.
std::vector<std::uint8_t> eval_mask(const train::Frame& f) {
  std::vector<std::uint8_t> m(f.depth.size());
  mask_from_valid_depth(f.view(), m.data());
  if (f.labels.size() == m.size())
    for (std::size_t i = 0; i < m.size(); ++i)
      if (!(part::is_hand(f.labels[i]) || f.labels[i] == part::kForearm)) m[i] = 0;
  return m;
}

// Frame source: synthetic (rendered on `threads` threads) or a dataset.
class Frames {
 public:
  explicit Frames(const Args& a) {
    if (!a.dataset.empty()) {
      ds_ = std::make_unique<train::Dataset>(a.dataset);
      if (ds_->size() < 2) throw train::Error(a.dataset + ": fewer than 2 frames");
      const std::size_t h =
          a.holdout ? a.holdout : std::clamp<std::size_t>(ds_->size() / 10, 1, 200);
      if (h >= ds_->size()) throw train::Error("--holdout must be smaller than the dataset");
      train_n_ = ds_->size() - h;
      test_n_ = h;
    } else {
      gen_ = std::make_unique<train::SynthGenerator>(train::SynthConfig{}, a.seed);
      train_n_ = a.synth;
      test_n_ = a.holdout ? a.holdout : 20;
    }
  }
  std::size_t train_frames() const { return train_n_; }
  std::size_t test_frames() const { return test_n_; }
  // Training frame i (0 <= i < train_frames()) or held-out frame train_frames() + j.
  train::Frame get(std::size_t i) const {
    // Synthetic held-out frames come after the training indices of the same sequence.
    return ds_ ? ds_->load(i) : gen_->render(i);
  }
  // Frames [first, first + n) loaded on `threads` threads, in order.
  std::vector<train::Frame> batch(std::size_t first, std::size_t n, int threads) const {
    std::vector<train::Frame> out(n);
    std::vector<std::thread> th;
    std::mutex mu;
    std::string error;
    for (int t = 0; t < threads; ++t)
      th.emplace_back([&, t] {
        for (std::size_t k = static_cast<std::size_t>(t); k < n;
             k += static_cast<std::size_t>(threads)) {
          try {
            out[k] = get(first + k);
          } catch (const std::exception& e) {
            std::lock_guard<std::mutex> lock(mu);
            if (error.empty()) error = e.what();
          }
        }
      });
    for (auto& t : th) t.join();
    if (!error.empty()) throw train::Error(error);
    return out;
  }

 private:
  std::unique_ptr<train::Dataset> ds_;
  std::unique_ptr<train::SynthGenerator> gen_;
  std::size_t train_n_ = 0, test_n_ = 0;
};

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

int run(Args& a) {
  if (a.dataset.empty() == (a.synth == 0))
    throw train::Error("give exactly one of --dataset DIR and --synth N (N > 0)");
  if (a.samples_per_frame < 1) throw train::Error("--samples-per-frame must be >= 1");
  if (a.opt.threads < 1) throw train::Error("--threads must be >= 1");
  a.opt.seed = a.seed;
  const Frames frames(a);
  const int threads = a.opt.threads;

  // 1. Samples.
  const auto t_load = Clock::now();
  train::NormalTreeTrainSet set;
  std::size_t without_normals = 0;
  {
    platform::Progress bar(a.dataset.empty() ? "render" : "load", frames.train_frames());
    const std::size_t chunk = 32;
    for (std::size_t first = 0; first < frames.train_frames(); first += chunk) {
      const std::size_t n = std::min(chunk, frames.train_frames() - first);
      const std::vector<train::Frame> fs = frames.batch(first, n, threads);
      for (std::size_t k = 0; k < n; ++k) {
        if (fs[k].normals.size() != 3 * fs[k].depth.size()) {
          ++without_normals;
        } else {
          set.add_frame(fs[k], a.samples_per_frame, a.seed * 1000003u + first + k);
        }
        bar.tick();
      }
    }
  }
  if (set.samples() == 0)
    throw train::Error("no training samples (frames need exact normals, NNNNNN_normals.bin)");
  std::printf("%zu training frames (%zu without normals skipped), %zu samples, %.1f s\n",
              set.frames(), without_normals, set.samples(), secs(t_load));

  // 2. Training, with a bar created on the first report (the total is known then).
  std::unique_ptr<platform::Progress> bar;
  std::once_flag once;
  const auto t_train = Clock::now();
  const train::NormalTreeModel model =
      train::train_normal_tree(set, a.opt, [&](std::uint64_t n, std::uint64_t total) {
        std::call_once(once,
                       [&] { bar = std::make_unique<platform::Progress>("train-normals", total); });
        bar->tick(n);
      });
  if (bar) bar->finish();
  const double train_s = secs(t_train);
  train::save_normal_tree(a.out, model);
  const train::NormalTreeHandle handle(a.out);  // what was written, reloaded and verified
  std::printf(
      "trained %zu tree(s) in %.1f s: %zu nodes, %zu leaves, depth %u (max %u, theta %u), "
      "%zu bytes -> %s\n",
      model.tree_sizes.size(), train_s, model.nodes.size(), model.leaf_count(),
      model.actual_depth(), model.max_depth, model.theta_levels, handle.bytes(), a.out.c_str());

  // 3. Held-out error and speed, next to PCA on the same frames.
  const auto test = frames.batch(frames.train_frames(), frames.test_frames(), threads);
  int mw = 0, mh = 0;
  for (const auto& f : test) {
    mw = std::max(mw, f.width());
    mh = std::max(mh, f.height());
  }
  NormalTree tree = handle.tree();
  PcaNormals pca;
  if (!tree.init(mw, mh) || !pca.init(mw, mh)) throw train::Error("cannot size the estimators");
  train::NormalErrorStats tree_err, pca_err;
  std::vector<double> tree_ms, pca_ms;
  std::vector<float> normals;
  std::vector<std::uint8_t> edge;
  std::size_t used = 0;
  for (const auto& f : test) {
    if (f.normals.size() != 3 * f.depth.size()) continue;
    ++used;
    const std::vector<std::uint8_t> mask = eval_mask(f);
    normals.assign(3 * f.depth.size(), 0.0f);
    edge.assign(f.depth.size(), 0);
    auto t0 = Clock::now();
    if (tree.compute(f.view(), mask.data(), normals.data(), edge.data()) < 0)
      throw train::Error(f.source + ": the tree refused the frame");
    tree_ms.push_back(secs(t0) * 1e3);
    tree_err.add(f, normals.data(), edge.data());
    t0 = Clock::now();
    if (pca.compute(f.view(), mask.data(), normals.data(), edge.data()) < 0)
      throw train::Error(f.source + ": PCA refused the frame");
    pca_ms.push_back(secs(t0) * 1e3);
    pca_err.add(f, normals.data(), edge.data());
  }
  if (used == 0 || tree_err.pixels() == 0) {
    std::printf("held-out: no frames with exact normals\n");
    return 0;
  }
  std::printf("held-out %zu frames, %zu hand pixels (%zu interior):\n", used, tree_err.pixels(),
              tree_err.interior_pixels());
  std::printf("  tree: mean %.2f deg (interior %.2f), median %.2f, missing %zu px, %.3f ms/frame\n",
              tree_err.mean_deg(), tree_err.interior_mean_deg(), tree_err.median_deg(),
              tree_err.missing(), median(tree_ms));
  std::printf("  pca:  mean %.2f deg (interior %.2f), median %.2f, missing %zu px, %.3f ms/frame\n",
              pca_err.mean_deg(), pca_err.interior_mean_deg(), pca_err.median_deg(),
              pca_err.missing(), median(pca_ms));
  return 0;
}

const Registrar reg_train_normals{
    "train-normals", "Train the von Mises normal regression tree (.ptn)", [](CLI::App& sub) {
      auto a = std::make_shared<Args>();
      auto* src = sub.add_option_group("source", "training frames");
      src->add_option("--dataset", a->dataset, "MSRA-layout folder/root with NNNNNN_normals.bin");
      src->add_option("--synth", a->synth, "render N synthetic frames (renderer's SynthGenerator)");
      src->require_option(1);
      sub.add_option("--out", a->out, "model file to write (.ptn)")->required();
      sub.add_option("--seed", a->seed, "seed of the frames, samples and features")
          ->capture_default_str();
      sub.add_option("--trees", a->opt.trees, "number of trees (paper: 1)")->capture_default_str();
      sub.add_option("--depth", a->opt.max_depth, "split levels (paper: 20)")
          ->capture_default_str();
      sub.add_option("--theta-levels", a->opt.theta_levels, "levels splitting on theta (paper: 10)")
          ->capture_default_str();
      sub.add_option("--samples-per-frame", a->samples_per_frame, "hand pixels sampled per frame")
          ->capture_default_str();
      sub.add_option("--features", a->opt.features, "candidate offset pairs per node")
          ->capture_default_str();
      sub.add_option("--min-leaf", a->opt.min_samples_leaf, "minimum samples per leaf")
          ->capture_default_str();
      sub.add_option("--radius", a->opt.radius_mm, "probe radius, mm (PCA's neighbourhood)")
          ->capture_default_str();
      sub.add_option("--threads", a->opt.threads, "worker threads")->capture_default_str();
      sub.add_option("--holdout", a->holdout,
                     "held-out frames (synth: extra frames, default 20; dataset: the last ones, "
                     "default 10 %)");
      return [a] { return run(*a); };
    }};

}  // namespace
}  // namespace palmtree::cli
