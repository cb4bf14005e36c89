// Pose accuracy benchmark: the normal difference feature against the depth difference baseline
// (the paper's central claim), forests that may split on either kind (--feature mixed) and the
// normal direction feature (--feature direction),
// trained on the same synthetic frames with the same budget and
// evaluated on the same held-out frames (other seed: other hands, poses and views), side by
// side; and the in-plane rotation test (frames rotated by 0, 90, 180, 270 deg, no rotation
// augmentation in training). Optionally evaluates saved models instead of training. Every model
// is also measured on the cross-model set (the renderer's "cross" family: the ellipsoid hand
// surface held out of training, hand lengths 140-235 mm, randomised proportions, forearms and
// sensors; docs/renderer.md), next to the in-model figures, with its error per hand length.
//
//   bench_pose [--train N] [--test M] [--trees T] [--depth D] [--threads 2]
//   bench_pose --model A.ptpm --model B.ptpm [--test M]
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/metrics.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

struct Row {
  std::string name;
  PoseMetrics m[4];   // rotations 0, 90, 180, 270
  PoseMetrics cross;  // the cross-model set, not rotated
  double train_s = 0;
};

void evaluate(const PoseModelView& view, const SynthGenerator& gen, int frames, Row& row) {
  PosePipeline pipes[2];
  int sizes[2][2] = {{0, 0}, {0, 0}};
  for (int i = 0; i < frames; ++i) {
    const Frame f0 = gen.render(static_cast<std::uint64_t>(i));
    for (int q = 0; q < 4; ++q) {
      const Frame f = rotate_frame_90(f0, q);
      const int k = q % 2;
      if (sizes[k][0] != f.width()) {
        if (!pipes[k].init(view, f.width(), f.height()))
          throw Error("cannot initialise the pipeline");
        sizes[k][0] = f.width();
        sizes[k][1] = f.height();
      }
      const PoseResult r = pipes[k].estimate(f.view());
      row.m[q].add(r.joints, f.joints, r.total_us / 1000.0);
      if (f0.gesture >= 0 && view.has_gesture()) row.m[q].add_gesture(f0.gesture, r.gesture);
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Pose accuracy: normal vs depth difference feature, and in-plane rotations"};
  int train_frames = 400, test_frames = 100, trees = 2, depth = 14, threads = 2;
  std::uint64_t seed = 7, test_seed = 4242;
  std::vector<std::string> models;
  std::vector<int> passes;
  std::vector<float> mcp_bw;
  app.add_option("--train", train_frames, "Synthetic training frames per model");
  app.add_option("--test", test_frames, "Held-out synthetic frames");
  app.add_option("--trees", trees, "Trees per stage");
  app.add_option("--depth", depth, "Tree depth");
  app.add_option("--threads", threads, "Training threads");
  app.add_option("--seed", seed, "Training seed");
  app.add_option("--test-seed", test_seed, "Held-out seed");
  app.add_option("--model", models, "Evaluate these saved models instead of training");
  app.add_option("--refine-passes", passes,
                 "With --model: each model once per palm refinement pass count given (1-4), "
                 "side by side (default: the runtime's)")
      ->check(CLI::Range(1, PoseModelView::kMaxRefinePasses));
  app.add_option("--mcp-bandwidth", mcp_bw,
                 "With --model: each model (and pass count) once per MCP bandwidth factor given "
                 "(0.5-4), side by side (default: the runtime's)")
      ->check(
          CLI::Range(PoseModelView::kMinMcpBandwidthFactor, PoseModelView::kMaxMcpBandwidthFactor));
  CLI11_PARSE(app, argc, argv);
  if ((!passes.empty() || !mcp_bw.empty()) && models.empty()) {
    std::fprintf(stderr, "bench_pose: --refine-passes and --mcp-bandwidth need --model\n");
    return 2;
  }

  const SynthConfig views;  // MSRA-like viewpoints
  std::vector<Row> rows;
  std::vector<std::unique_ptr<LoadedPoseModel>> loaded;
  std::vector<PoseModelView> row_views;  // per row: its model's view, with its settings
  if (models.empty()) {
    for (SplitFeatures kind : {SplitFeatures::kNormal, SplitFeatures::kDepth, SplitFeatures::kMixed,
                               SplitFeatures::kDirection, SplitFeatures::kDirectionDepth}) {
      PoseTrainConfig cfg;
      cfg.feature = kind;
      cfg.forest.num_trees = trees;
      cfg.forest.max_depth = depth;
      cfg.forest.candidate_features = 150;
      cfg.threads = threads;
      cfg.seed = seed;
      SynthGenerator gen(views, seed);
      FrameSource src{static_cast<std::size_t>(train_frames),
                      [&](std::size_t i) { return gen.render(i); }};
      const auto t0 = std::chrono::steady_clock::now();
      loaded.push_back(std::make_unique<LoadedPoseModel>(train_pose_model(cfg, src)));
      row_views.push_back(loaded.back()->view());
      Row r;
      r.name = kind == SplitFeatures::kNormal      ? "normal difference"
               : kind == SplitFeatures::kDepth     ? "depth difference"
               : kind == SplitFeatures::kDirection ? "normal direction"
               : kind == SplitFeatures::kMixed     ? "mixed (normal, depth)"
                                                   : "direction or depth";
      r.train_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      rows.push_back(std::move(r));
    }
  } else {
    for (const std::string& m : models) {
      loaded.push_back(std::make_unique<LoadedPoseModel>(m));
      for (int p : passes.empty() ? std::vector<int>{0} : passes) {
        for (float bw : mcp_bw.empty() ? std::vector<float>{0.f} : mcp_bw) {
          PoseModelView v = loaded.back()->view();
          Row r;
          r.name = m;
          std::string how;
          if (p > 0) {
            v.refine_passes = p;
            how = std::to_string(p) + (p == 1 ? " pass" : " passes");
          }
          if (bw > 0.f) {
            v.mcp_bandwidth_factor = bw;
            char b[32];
            std::snprintf(b, sizeof b, "%smcp bw x%.2g", how.empty() ? "" : ", ", bw);
            how += b;
          }
          if (!how.empty()) r.name += " (" + how + ")";
          row_views.push_back(v);
          rows.push_back(std::move(r));
        }
      }
    }
  }
  const SynthGenerator test_gen(views, test_seed);
  SynthConfig cross_views;
  apply_family("cross", cross_views);
  const SynthGenerator cross_gen(cross_views, test_seed);
  for (std::size_t k = 0; k < rows.size(); ++k) {
    evaluate(row_views[k], test_gen, test_frames, rows[k]);
    evaluate_synthetic(row_views[k], cross_gen, test_frames, rows[k].cross);
  }

  std::printf(
      "held-out synthetic frames: %d (seed %llu), MSRA-like viewpoints; cross-model: the same "
      "seed and count from the cross family (ellipsoid surface held out of training)\n",
      test_frames, static_cast<unsigned long long>(test_seed));
  if (models.empty())
    std::printf("training: %d frames (seed %llu), %d trees, depth %d, same for all\n\n",
                train_frames, static_cast<unsigned long long>(seed), trees, depth);
  std::printf("%-22s %10s %10s %10s %10s %10s | %10s %10s %10s\n", "model", "mean mm", "<=40mm",
              "<=20mm", "ms/frame", "train s", "cross mm", "<=40mm", ">80mm");
  for (const Row& r : rows)
    std::printf("%-22s %10.2f %9.1f%% %9.1f%% %10.2f %10.1f | %10.2f %9.1f%% %9.1f%%\n",
                r.name.c_str(), r.m[0].mean_error_mm(), 100 * r.m[0].success_rate(40),
                100 * r.m[0].success_rate(20), r.m[0].median_ms(), r.train_s,
                r.cross.mean_error_mm(), 100 * r.cross.success_rate(40),
                100 * r.cross.beyond_rate(80));
  std::printf("\ncross-model set by hand length (mean mm, within 40 mm, frames)\n");
  for (const Row& r : rows) {
    std::printf("%-22s", r.name.c_str());
    double best = 1e9, worst = 0;
    for (const PoseMetrics::LengthBin& b : r.cross.error_by_hand_length()) {
      std::printf(" %.0f-%.0f: %.1f %.0f%% (%d)", b.from_mm, b.from_mm + 20, b.mean_mm,
                  100 * b.within40, b.frames);
      best = std::min(best, b.mean_mm);
      worst = std::max(worst, b.mean_mm);
    }
    std::printf("  worst/best %.2f\n", best > 0 ? worst / best : 0.0);
  }
  std::printf("\nin-plane rotation (mean joint error, mm)\n%-22s %8s %8s %8s %8s %12s\n", "model",
              "0", "90", "180", "270", "max/min-1");
  for (const Row& r : rows) {
    double lo = 1e9, hi = 0;
    for (const auto& m : r.m) {
      lo = std::min(lo, m.mean_error_mm());
      hi = std::max(hi, m.mean_error_mm());
    }
    std::printf("%-22s %8.2f %8.2f %8.2f %8.2f %11.1f%%\n", r.name.c_str(), r.m[0].mean_error_mm(),
                r.m[1].mean_error_mm(), r.m[2].mean_error_mm(), r.m[3].mean_error_mm(),
                100 * (hi / lo - 1));
  }
  std::printf(
      "\ngestures (the sets' jittered gesture frames, about half; target: 90 %% cross-model)\n"
      "%-22s %12s %12s %12s\n",
      "model", "in-model", "cross-model", "frames");
  for (const Row& r : rows) {
    if (r.cross.gesture_frames() == 0) {
      std::printf("%-22s %12s %12s %12s\n", r.name.c_str(), "-", "-", "no gestures");
      continue;
    }
    std::printf("%-22s %11.1f%% %11.1f%% %6d / %d\n", r.name.c_str(),
                100 * r.m[0].gesture_accuracy(), 100 * r.cross.gesture_accuracy(),
                r.m[0].gesture_frames(), r.cross.gesture_frames());
  }
  std::printf("\nerror by yaw / pitch of the first model:\n%s", rows[0].m[0].to_text().c_str());
  return 0;
}
