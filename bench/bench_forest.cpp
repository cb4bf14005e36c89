// bench_forest: tree traversal in ns per pixel per tree, the flattened runtime layout
// (flat_forest.h) against the training-side layout (forest.h ForestView, 36-byte nodes), on the
// same trees and the same hand pixels, side by side; medians of several runs. Also bytes per
// node and the model sizes.
//
//   bench_forest [--runs 7] [--frames 8] [--depth 18] [--model models/default.ptpm]
#include <palmtree/codegen/flatten.h>
#include <palmtree/flat_forest.h>
#include <palmtree/forest.h>
#include <palmtree/pipeline.h>
#include <palmtree/simd.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <functional>
#include <random>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;
using namespace palmtree::codegen;

namespace {

struct Points {
  std::vector<Eigen::Vector3f> p;
  std::vector<Eigen::Matrix3f> R;
};

struct BenchScene {
  Frame frame;
  std::vector<float> normals;
  std::vector<std::uint8_t> mask;
  std::vector<float> texels;  // probe texels (features.h), what the SIMD traversal reads
  Points pts;
  FeatureContext ctx() const {
    FeatureContext c = FeatureContext::full(frame.view(), normals.data(), mask.data());
    c.texels = texels.data();
    return c;
  }
};

// Synthetic hands through the runtime's own preprocessing; every hand pixel with its
// wrist-stage frame (eq. 9), as the wrist stage evaluates them.
std::vector<BenchScene> make_scenes(const PoseModelView& v, int frames) {
  SynthGenerator gen(SynthConfig{}, 31);
  FramePrep prep;
  if (!prep.init(320, 240, v)) throw Error("FramePrep init failed");
  std::vector<BenchScene> out;
  for (int i = 0; i < frames; ++i) {
    BenchScene s;
    s.frame = gen.render(static_cast<std::uint64_t>(i));
    if (!prep.run(s.frame.view())) continue;
    s.normals.resize(3 * 320 * 240);
    prep.copy_normals(s.normals.data(), 320 * 240);
    s.mask.assign(prep.mask(), prep.mask() + 320 * 240);
    s.texels.assign(4 * 320 * 240, 0.f);
    fill_probe_texels(FeatureContext::full(s.frame.view(), s.normals.data(), s.mask.data()),
                      s.texels.data());
    for (int k = 0; k < prep.num_points(); ++k) {
      const LocalFrame f = wrist_point_frame(prep.points()[k]);
      if (!f.valid) continue;
      s.pts.p.push_back(prep.points()[k].p);
      s.pts.R.push_back(f.R);
    }
    out.push_back(std::move(s));
  }
  return out;
}

// A random full tree of the given depth (normal-difference splits, offsets in +-100 mm,
// thresholds in [-1, 1]), pre-order: the stress case of deep trees whose lower levels miss
// the cache.
Forest random_forest(int trees, int depth, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> off(-100.f, 100.f), thr(-0.9f, 1.0f), w(0.f, 1.f);
  Forest f;
  f.num_joints = 1;
  f.tree_begin.push_back(0);
  for (int t = 0; t < trees; ++t) {
    const std::uint32_t base = static_cast<std::uint32_t>(f.nodes.size());
    const std::uint32_t count = (2u << depth) - 1;  // 2^(depth+1) - 1 nodes
    f.nodes.resize(base + count);
    // Recursive pre-order build with an explicit stack: (node index, level).
    std::vector<std::pair<std::uint32_t, int>> stack{{base, 0}};
    while (!stack.empty()) {
      const auto [i, level] = stack.back();
      stack.pop_back();
      ForestNode& n = f.nodes[i];
      n = ForestNode{};
      if (level == depth) {
        n.kind = kLeafNode;
        n.right = static_cast<std::uint32_t>(f.leaves.size());
        f.leaves.push_back(LeafVote{{off(rng), off(rng), off(rng)}, w(rng)});
        continue;
      }
      for (int c = 0; c < 3; ++c) {
        n.delta1[c] = off(rng);
        n.delta2[c] = off(rng);
      }
      n.threshold = thr(rng);
      n.kind = static_cast<std::uint8_t>(FeatureKind::kNormalDifference);
      const std::uint32_t subtree = (2u << (depth - level - 1)) - 1;
      n.right = i + 1 + subtree;
      stack.push_back({n.right, level + 1});
      stack.push_back({i + 1, level + 1});
    }
    f.tree_begin.push_back(static_cast<std::uint32_t>(f.nodes.size()));
  }
  return f;
}

using Clock = std::chrono::steady_clock;

// Each body timed once per round, `runs` rounds; the median per body, in ns.
std::vector<double> interleaved_medians(int runs,
                                        const std::vector<std::function<void()>>& bodies) {
  std::vector<std::vector<double>> t(bodies.size());
  for (int r = 0; r < runs; ++r)
    for (std::size_t b = 0; b < bodies.size(); ++b) {
      const auto t0 = Clock::now();
      bodies[b]();
      t[b].push_back(std::chrono::duration<double, std::nano>(Clock::now() - t0).count());
    }
  std::vector<double> med;
  for (auto& v : t) {
    std::sort(v.begin(), v.end());
    med.push_back(v[v.size() / 2]);
  }
  return med;
}

volatile std::uint64_t g_sink = 0;

// The bundled models: $PALMTREE_MODELS_DIR or the source tree's models/.
std::string models_dir() {
  if (const char* env = std::getenv("PALMTREE_MODELS_DIR")) return env;
  std::string here = __FILE__;  // .../bench/bench_forest.cpp
  const std::size_t slash = here.find_last_of('/');
  here = slash == std::string::npos ? std::string(".") : here.substr(0, slash);
  return here + "/../models";
}

// Splits on the path to each leaf of the training forest (leaf index -> depth).
std::vector<int> leaf_depths(const ForestView& tree) {
  std::vector<int> depth(tree.num_leaves, 0);
  for (std::uint32_t t = 0; t < tree.num_trees; ++t) {
    std::vector<std::pair<std::uint32_t, int>> stack{{tree.tree_begin[t], 0}};
    while (!stack.empty()) {
      const auto [i, d] = stack.back();
      stack.pop_back();
      const ForestNode& n = tree.nodes[i];
      if (n.is_leaf()) {
        if (n.right < depth.size()) depth[n.right] = d;
        continue;
      }
      stack.push_back({n.right, d + 1});
      stack.push_back({i + 1, d + 1});
    }
  }
  return depth;
}

void bench_pair(const char* label, const ForestView& tree, const FlatForestView& flat,
                const std::vector<BenchScene>& scenes, int runs) {
  const std::vector<int> depth_of = leaf_depths(tree);
  double splits = 0;
  std::size_t pixels = 0;
  for (const BenchScene& s : scenes) pixels += s.pts.p.size();
  const double per = static_cast<double>(pixels) * tree.num_trees;
  // Correctness first: both layouts, and every flat traversal, reach the same votes for every
  // pixel and tree.
  std::size_t mismatches = 0;
  std::vector<std::uint32_t> leaves;
  for (const BenchScene& s : scenes) {
    const FeatureContext c = s.ctx();
    const int n = static_cast<int>(s.pts.p.size());
    leaves.resize(static_cast<std::size_t>(n) * flat.num_trees);
    for (Traversal how :
         {Traversal::kLanes, Traversal::kSimd, Traversal::kSimd4, Traversal::kSimdScalar}) {
      std::fill(leaves.begin(), leaves.end(), 0xFFFFFFFFu);  // every leaf must be written
      evaluate_batch(flat, c, s.pts.p.data(), s.pts.R.data(), 1, n, leaves.data(), how);
      for (std::size_t i = 0; i < s.pts.p.size(); ++i)
        for (std::uint32_t t = 0; t < tree.num_trees; ++t) {
          const std::uint32_t ta = tree.evaluate_tree(t, c, s.pts.p[i], s.pts.R[i]);
          if (how == Traversal::kLanes) splits += depth_of[ta];
          const LeafVote* a = tree.leaf(ta);
          const std::uint32_t lb = flat.evaluate_tree(t, c, s.pts.p[i], s.pts.R[i]);
          const std::uint32_t ld = leaves[i * flat.num_trees + t];
          bool same = ld == lb;
          for (std::uint32_t k = 0; same && k < tree.num_joints; ++k) {
            const LeafVote v = flat.vote(lb, k);  // any encoding (compact: the leaf's unit)
            same = std::memcmp(&a[k], &v, sizeof(LeafVote)) == 0;
          }
          if (!same) ++mismatches;
        }
    }
  }
  // The layouts run in interleaved rounds (each once per round, then the median of each), so
  // a drift of the machine's speed during the run affects them alike.
  std::vector<std::function<void()>> bodies;
  bodies.push_back([&] {  // 0: training layout
    std::uint64_t acc = 0;
    for (const BenchScene& s : scenes) {
      const FeatureContext c = s.ctx();
      for (std::size_t i = 0; i < s.pts.p.size(); ++i)
        for (std::uint32_t t = 0; t < tree.num_trees; ++t)
          acc += tree.evaluate_tree(t, c, s.pts.p[i], s.pts.R[i]);
    }
    g_sink = g_sink + acc;
  });
  bodies.push_back([&] {  // 1: flat, one at a time
    std::uint64_t acc = 0;
    for (const BenchScene& s : scenes) {
      const FeatureContext c = s.ctx();
      for (std::size_t i = 0; i < s.pts.p.size(); ++i)
        for (std::uint32_t t = 0; t < flat.num_trees; ++t)
          acc += flat.evaluate_tree(t, c, s.pts.p[i], s.pts.R[i]);
    }
    g_sink = g_sink + acc;
  });
  bodies.push_back([&] {  // 2: flat, one pixel's trees in lanes
    std::uint64_t acc = 0;
    std::uint32_t out[flat::kMaxTrees];
    for (const BenchScene& s : scenes) {
      const FeatureContext c = s.ctx();
      for (std::size_t i = 0; i < s.pts.p.size(); ++i) {
        evaluate_batch(flat, c, &s.pts.p[i], &s.pts.R[i], 1, 1, out, Traversal::kLanes);
        for (std::uint32_t t = 0; t < flat.num_trees; ++t) acc += out[t];
      }
    }
    g_sink = g_sink + acc;
  });
  for (Traversal how :
       {Traversal::kLanes, Traversal::kSimd, Traversal::kSimd4, Traversal::kSimdScalar})
    bodies.push_back([&, how] {  // 3, 4, 5, 6: batches
      std::uint64_t acc = 0;
      for (const BenchScene& s : scenes) {
        const FeatureContext c = s.ctx();
        const int n = static_cast<int>(s.pts.p.size());
        leaves.resize(static_cast<std::size_t>(n) * flat.num_trees);
        evaluate_batch(flat, c, s.pts.p.data(), s.pts.R.data(), 1, n, leaves.data(), how);
        for (std::uint32_t l : leaves) acc += l;
      }
      g_sink = g_sink + acc;
    });
  const std::vector<double> med = interleaved_medians(runs, bodies);
  const double t_tree = med[0], t_flat1 = med[1], t_trees = med[2], t_batch = med[3],
               t_simd = med[4], t_simd4 = med[5], t_simd_scalar = med[6];
  std::printf("\n%s: %u trees, %u nodes, %zu pixels x %u trees, %d runs (median)%s\n", label,
              tree.num_trees, tree.num_nodes, pixels, tree.num_trees, runs,
              mismatches ? "  ** LAYOUTS DISAGREE **" : "  (identical leaves)");
  std::printf("  mean %.1f splits per (pixel, tree) path\n", splits / per);
  std::printf("  %-52s %9s %8s\n", "layout", "ns/px/tree", "speedup");
  std::printf("  %-52s %9.1f %8s\n", "training ForestView (36-byte nodes), one at a time",
              t_tree / per, "1.00x");
  std::printf("  %-52s %9.1f %7.2fx\n", "flat, one pixel and tree at a time", t_flat1 / per,
              t_tree / t_flat1);
  std::printf("  %-52s %9.1f %7.2fx\n", "flat, one pixel, its trees in lock-step lanes",
              t_trees / per, t_tree / t_trees);
  std::printf("  %-52s %9.1f %7.2fx\n", "flat, 16 (pixel, tree) lanes lock-step + prefetch",
              t_batch / per, t_tree / t_batch);
  const std::string simd_row =
      std::string("flat, SIMD lanes over texels (") + simd_traversal_name() + ", the runtime's)";
  std::printf("  %-52s %9.1f %7.2fx\n", simd_row.c_str(), t_simd / per, t_tree / t_simd);
  const std::string simd4_row =
      std::string("flat, the same kernel on 4 lanes (") + simd::kNativeName + ")";
  std::printf("  %-52s %9.1f %7.2fx\n", simd4_row.c_str(), t_simd4 / per, t_tree / t_simd4);
  std::printf("  %-52s %9.1f %7.2fx\n", "flat, the same kernel on the scalar backend",
              t_simd_scalar / per, t_tree / t_simd_scalar);
  if (mismatches) std::printf("  %zu (pixel, tree) pairs disagree\n", mismatches);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"bench_forest: flat vs training forest layout, ns per pixel per tree"};
  int runs = 7, frames = 8, depth = 18;
  std::string model = models_dir() + "/default.ptpm";
  app.add_option("--runs", runs, "timed runs per layout (median)")->capture_default_str();
  app.add_option("--frames", frames, "synthetic frames (all hand pixels)")->capture_default_str();
  app.add_option("--depth", depth, "depth of the random deep forest (0: skip)")
      ->capture_default_str();
  app.add_option("--model", model, "trained pose model (.ptpm)")->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  try {
    if (runs < 1 || frames < 1 || depth < 0 || depth > 22)
      throw Error("--runs and --frames >= 1, --depth in [0, 22]");
    const LoadedPoseModel lm(model);
    const std::vector<BenchScene> scenes = make_scenes(lm.view(), frames);
    if (scenes.empty()) throw Error("no hand found in the synthetic frames");

    // Sizes.
    const FlatPoseModel exact(lm.model());
    FlattenOptions qo;
    qo.quantise = true;
    const FlatPoseModel quant(lm.model(), qo);
    FlattenOptions co;
    co.compact = true;  // exact: forests off the compact grids keep their encoding
    co.dense = false;   // 8-byte units
    const FlatPoseModel comp(lm.model(), co);
    FlattenOptions dno = co;
    dno.dense = true;  // forests on the 1 mm offset grid in 4-byte words, others as comp
    const FlatPoseModel dense(lm.model(), dno);
    std::size_t nodes = 0, flat_bytes = 0, q_bytes = 0, c_bytes = 0, c_forests = 0, tree_bytes = 0,
                d_bytes = 0, d_forests = 0;
    for (std::size_t e = 0; e < exact.entries().size(); ++e) {
      const FlatForest& f = *exact.entries()[e].forest;
      nodes += f.nodes.size();
      flat_bytes += f.bytes();
      q_bytes += quant.entries()[e].forest->bytes();
      c_bytes += comp.entries()[e].forest->bytes();
      c_forests += comp.entries()[e].forest->compact ? 1 : 0;
      d_bytes += dense.entries()[e].forest->bytes();
      d_forests += dense.entries()[e].forest->dense ? 1 : 0;
      const FlatForestView v = f.view();
      tree_bytes += v.num_nodes * sizeof(ForestNode) + (v.num_trees + 1) * 4 +
                    static_cast<std::size_t>(v.num_leaves) * v.num_joints * sizeof(LeafVote);
    }
    const auto ptm_exact = write_ptm(lm.model(), exact);
    const auto ptm_quant = write_ptm(lm.model(), quant);
    const auto ptm_comp = write_ptm(lm.model(), comp);
    const auto ptm_dense = write_ptm(lm.model(), dense);
    std::printf("model %s: %zu nodes in %zu forests\n", model.c_str(), nodes,
                exact.entries().size());
    std::printf("  %-44s %12s %12s\n", "layout", "bytes/node", "total bytes");
    std::printf("  %-44s %12.2f %12zu\n", "training (36-byte nodes + votes)",
                static_cast<double>(tree_bytes) / static_cast<double>(nodes), tree_bytes);
    std::printf("  %-44s %12.2f %12zu\n", "flat exact (8-byte nodes, 32-byte features)",
                static_cast<double>(flat_bytes) / static_cast<double>(nodes), flat_bytes);
    std::printf("  %-44s %12.2f %12zu\n", "flat quantised (8-byte nodes, 16-byte feat.)",
                static_cast<double>(q_bytes) / static_cast<double>(nodes), q_bytes);
    std::printf("  %-44s %12.2f %12zu  (%zu of %zu forests compact)\n",
                "flat compact (16-byte splits, 8-byte leaves)",
                static_cast<double>(c_bytes) / static_cast<double>(nodes), c_bytes, c_forests,
                comp.entries().size());
    std::printf("  %-44s %12.2f %12zu  (%zu of %zu forests dense)\n",
                "flat dense (12-byte splits, int8 offsets)",
                static_cast<double>(d_bytes) / static_cast<double>(nodes), d_bytes, d_forests,
                dense.entries().size());
    std::printf(
        "  .ptpm file %zu bytes, .ptm exact %zu bytes, .ptm quantised %zu bytes, .ptm compact "
        "%zu bytes, .ptm dense %zu bytes\n",
        static_cast<std::size_t>(std::filesystem::file_size(model)), ptm_exact.size(),
        ptm_quant.size(), ptm_comp.size(), ptm_dense.size());
    std::printf(
        "  (nodes: 8 bytes flat vs 36 training; a split adds a feature, a leaf its votes)\n");

    bench_pair("default model, mcp forest (5 joints)", lm.view().mcp.tree, *exact.view().mcp.flat,
               scenes, runs);
    bench_pair("default model, wrist forest", lm.view().wrist.tree, *exact.view().wrist.flat,
               scenes, runs);
    if (comp.wrist()->compact) {
      bench_pair("default model, mcp forest, compact", lm.view().mcp.tree, *comp.view().mcp.flat,
                 scenes, runs);
      bench_pair("default model, wrist forest, compact", lm.view().wrist.tree,
                 *comp.view().wrist.flat, scenes, runs);
    }
    if (dense.wrist()->dense) {
      bench_pair("default model, mcp forest, dense", lm.view().mcp.tree, *dense.view().mcp.flat,
                 scenes, runs);
      bench_pair("default model, wrist forest, dense", lm.view().wrist.tree,
                 *dense.view().wrist.flat, scenes, runs);
    }
    if (depth > 0) {
      const Forest deep = random_forest(2, depth, 5);
      const FlatForest fd = flatten_forest(deep.view(), "deep");
      const std::string label = "random full forest, depth " + std::to_string(depth);
      bench_pair(label.c_str(), deep.view(), fd.view(), scenes, runs);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_forest: %s\n", e.what());
    return 1;
  }
  return 0;
}
