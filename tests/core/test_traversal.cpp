// The flat-forest traversals with the runtime alone (so they also run on armhf under qemu):
// every Traversal on every backend against FlatForestView::evaluate_tree, on hand-built
// random forests (exact and quantised features, both feature kinds, probes off the image and
// behind the camera) over a random scene and its probe texels.
#include <palmtree/flat_forest.h>

#include <Eigen/Geometry>
#include <catch2/catch.hpp>

#include <cstdint>
#include <random>
#include <vector>

#include "../full_tree.h"

using namespace palmtree;

namespace {

// A full pre-order forest of `trees` trees of `depth` split levels, built straight into the
// flat layout (left child next, right child at an offset; leaves deduplicated by nothing).
struct HandForest {
  std::vector<FlatNode> nodes;
  std::vector<std::uint32_t> tree_begin{0};
  std::vector<FlatFeatureF32> exact;
  std::vector<FlatFeature> quant;
  std::vector<LeafVote> leaves;
  float step = 0.01f;
  FlatForestView view(bool quantised) const {
    FlatForestView v;
    v.nodes = nodes.data();
    v.num_nodes = static_cast<std::uint32_t>(nodes.size());
    v.tree_begin = tree_begin.data();
    v.num_trees = static_cast<std::uint32_t>(tree_begin.size() - 1);
    if (quantised) {
      v.features = quant.data();
      v.offset_step = step;
    } else {
      v.features_f32 = exact.data();
    }
    v.num_features = static_cast<std::uint32_t>(exact.size());
    v.leaves = leaves.data();
    v.num_leaves = static_cast<std::uint32_t>(leaves.size());
    v.num_joints = 1;
    return v;
  }
};

HandForest hand_forest(int trees, int depth, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> q(-30000, 30000);
  std::uniform_real_distribution<float> u01(0.f, 1.f), thr_n(-1.f, 2.1f), thr_d(-1200.f, 1200.f);
  HandForest f;
  for (int t = 0; t < trees; ++t) {
    const std::uint32_t base = static_cast<std::uint32_t>(f.nodes.size());
    f.nodes.resize(base + (2u << depth) - 1);
    palmtree::test::for_each_full_tree_node(base, depth, [&](std::uint32_t i, std::uint32_t right) {
      if (right == 0) {
        f.nodes[i] = FlatNode{static_cast<std::uint32_t>(f.leaves.size()), flat::kLeafBit};
        f.leaves.push_back(LeafVote{{u01(rng), u01(rng), u01(rng)}, u01(rng)});
        return;
      }
      const bool depth_kind = u01(rng) < 0.4f;
      // Offsets of up to 300 mm (quantised steps of 0.01 mm), half of them within 15 mm.
      const int scale = u01(rng) < 0.5f ? 20 : 1;
      FlatFeature fq{};
      FlatFeatureF32 fe{};
      for (int c = 0; c < 3; ++c) {
        fq.d1[c] = static_cast<std::int16_t>(q(rng) / scale);
        fq.d2[c] = static_cast<std::int16_t>(q(rng) / scale);
        fe.d1[c] = static_cast<float>(fq.d1[c]) * f.step;
        fe.d2[c] = static_cast<float>(fq.d2[c]) * f.step;
      }
      fe.threshold = fq.threshold = !depth_kind       ? thr_n(rng)
                                    : u01(rng) < 0.5f ? thr_d(rng)
                                                      : -1000.f + 0.05f * thr_d(rng);
      const std::uint32_t kind = static_cast<std::uint32_t>(
          depth_kind ? FeatureKind::kDepthDifference : FeatureKind::kNormalDifference);
      f.nodes[i] =
          FlatNode{static_cast<std::uint32_t>(f.exact.size()), (kind << flat::kKindShift) | right};
      f.exact.push_back(fe);
      f.quant.push_back(fq);
    });
    f.tree_begin.push_back(static_cast<std::uint32_t>(f.nodes.size()));
  }
  return f;
}

}  // namespace

TEST_CASE("traversal: every backend's lock-step traversal gives evaluate_tree's leaves",
          "[core][traversal]") {
  INFO("SIMD traversal backend: " << simd_traversal_name());
  // A 64 x 48 scene: depths 250-650 mm with holes, random unit normals (some zero), a mask.
  Intrinsics K;
  K.width = 64;
  K.height = 48;
  K.fx = K.fy = 60.f;
  K.cx = 31.5f;
  K.cy = 23.5f;
  const std::size_t px = 64 * 48;
  std::mt19937 g(21);
  std::uniform_real_distribution<float> u01(0.f, 1.f), sym(-1.f, 1.f);
  std::vector<float> depth(px), normals(3 * px), texels(4 * px);
  std::vector<std::uint8_t> mask(px);
  for (std::size_t i = 0; i < px; ++i) {
    depth[i] = u01(g) < 0.1f ? 0.f : 250.f + 400.f * u01(g);
    Eigen::Vector3f n(sym(g), sym(g), -1.f - u01(g));
    n = u01(g) < 0.1f ? Eigen::Vector3f::Zero() : Eigen::Vector3f(n.normalized());
    for (int c = 0; c < 3; ++c) normals[3 * i + c] = n[c];
    mask[i] = u01(g) < 0.85f ? 1 : 0;
  }
  const DepthView dv{depth.data(), K};
  FeatureContext ctx = FeatureContext::full(dv, normals.data(), mask.data());
  fill_probe_texels(ctx, texels.data());
  ctx.texels = texels.data();
  // Points in front of the camera with random frames, and a few a few mm from it (probes go
  // behind the camera).
  std::vector<Eigen::Vector3f> p;
  std::vector<Eigen::Matrix3f> R;
  for (int i = 0; i < 150; ++i) {
    const float z = i % 10 == 0 ? 2.f + 3.f * u01(g) : 250.f + 400.f * u01(g);
    p.emplace_back(sym(g) * 0.5f * z, sym(g) * 0.4f * z, z);
    R.push_back(Eigen::Quaternionf(sym(g), sym(g), sym(g), sym(g)).normalized().toRotationMatrix());
  }
  std::size_t compared = 0;
  for (const bool quantised : {false, true}) {
    const HandForest hf = hand_forest(3, 7, quantised ? 5 : 6);
    const FlatForestView fv = hf.view(quantised);
    INFO("quantised " << quantised << ": " << (fv.check() ? fv.check() : "valid"));
    REQUIRE(fv.validate());
    for (const int r_stride : {1, 0})
      for (const Traversal how :
           {Traversal::kLanes, Traversal::kSimd, Traversal::kSimd4, Traversal::kSimdScalar})
        for (const int n : {150, 1, 5, 37}) {
          std::vector<std::uint32_t> got(static_cast<std::size_t>(n) * fv.num_trees, 0xFFFFFFFFu);
          evaluate_batch(fv, ctx, p.data(), R.data(), r_stride, n, got.data(), how);
          for (int i = 0; i < n; ++i)
            for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
              INFO("traversal " << static_cast<int>(how) << ", point " << i << ", tree " << t);
              REQUIRE(got[static_cast<std::size_t>(i) * fv.num_trees + t] ==
                      fv.evaluate_tree(t, ctx, p[i], R[static_cast<std::size_t>(i) * r_stride]));
              ++compared;
            }
        }
  }
  CHECK(compared == 2 * 2 * 4 * (150 + 1 + 5 + 37) * 3);
}
