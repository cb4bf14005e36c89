// The flat-forest traversals with the runtime alone (so they also run on armhf under qemu):
// every Traversal on every backend against FlatForestView::evaluate_tree, on hand-built
// random forests (exact and quantised features, all three feature kinds, probes off the image
// and behind the camera) over a random scene and its probe texels; and "comb" forests whose
// thresholds are a point's own feature values, so that a value one ulp off changes the leaf.
#include <palmtree/flat_forest.h>

#include <Eigen/Geometry>
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <random>
#include <string>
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
  // LeafVote itself is 4-byte aligned; the view needs 16 (32-bit targets' malloc gives 8).
  struct alignas(16) Leaf {
    LeafVote v;
  };
  static_assert(sizeof(Leaf) == sizeof(LeafVote));
  std::vector<Leaf> leaves;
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
    v.leaves = &leaves.data()->v;
    v.num_leaves = static_cast<std::uint32_t>(leaves.size());
    v.num_joints = 1;
    return v;
  }
};

// Steps of the compact encoding's grids (forest_train.h repeats them for the trainer).
constexpr float kNormalGrid = 0x1p-13f, kDepthGrid = 0x1p-4f, kVoteGrid = 0x1p-5f;

// kind_only >= 0: every split of that FeatureKind; on_grid: thresholds and leaf votes on the
// compact grids (so the compact layout holds the same forest); byte_grid: offsets in steps of
// 1/64 mm that are multiples of 64 within +-127 mm (so the dense layout's int8 steps of 1 mm
// hold them).
HandForest hand_forest(int trees, int depth, std::uint64_t seed, int kind_only = -1,
                       bool on_grid = false, bool byte_grid = false) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> q(-30000, 30000), q8(-127, 127);
  std::uniform_real_distribution<float> u01(0.f, 1.f), thr_n(-1.f, 2.1f), thr_d(-1200.f, 1200.f);
  HandForest f;
  if (byte_grid) f.step = 1.f / 64.f;
  auto offset = [&](int scale) {
    return static_cast<std::int16_t>(byte_grid ? 64 * (q8(rng) / scale) : q(rng) / scale);
  };
  for (int t = 0; t < trees; ++t) {
    const std::uint32_t base = static_cast<std::uint32_t>(f.nodes.size());
    f.nodes.resize(base + (2u << depth) - 1);
    palmtree::test::for_each_full_tree_node(base, depth, [&](std::uint32_t i, std::uint32_t right) {
      if (right == 0) {
        f.nodes[i] = FlatNode{static_cast<std::uint32_t>(f.leaves.size()), flat::kLeafBit};
        LeafVote v{{u01(rng), u01(rng), u01(rng)}, u01(rng)};
        if (on_grid) {
          for (float& o : v.offset) o = std::nearbyint(300.f * (o - 0.5f) / kVoteGrid) * kVoteGrid;
          v.weight = std::nearbyint(v.weight * 32767.f) / 32767.f;
        }
        f.leaves.push_back({v});
        return;
      }
      const float k = kind_only == 0   ? 0.5f
                      : kind_only == 1 ? 0.f
                      : kind_only == 2 ? 0.9f
                                       : u01(rng);
      const bool depth_kind = k < 0.4f;
      const bool direction_kind = k >= 0.7f;
      // Offsets of up to 300 mm (quantised steps of 0.01 mm), half of them within 15 mm; a
      // few normal directions without a direction (delta2 = 0: a miss).
      const int scale = u01(rng) < 0.5f ? 20 : 1;
      const bool no_direction = direction_kind && u01(rng) < 0.1f;
      FlatFeature fq{};
      FlatFeatureF32 fe{};
      for (int c = 0; c < 3; ++c) {
        fq.d1[c] = offset(scale);
        fq.d2[c] = no_direction ? std::int16_t{0} : offset(scale);
        fe.d1[c] = static_cast<float>(fq.d1[c]) * f.step;
        fe.d2[c] = static_cast<float>(fq.d2[c]) * f.step;
      }
      fe.threshold = fq.threshold = !depth_kind       ? thr_n(rng)
                                    : u01(rng) < 0.5f ? thr_d(rng)
                                                      : -1000.f + 0.05f * thr_d(rng);
      if (on_grid) {
        const float g = depth_kind ? kDepthGrid : kNormalGrid;
        fe.threshold = fq.threshold = std::nearbyint(fe.threshold / g) * g;
      }
      const std::uint32_t kind =
          static_cast<std::uint32_t>(depth_kind       ? FeatureKind::kDepthDifference
                                     : direction_kind ? FeatureKind::kNormalDirection
                                                      : FeatureKind::kNormalDifference);
      f.nodes[i] =
          FlatNode{static_cast<std::uint32_t>(f.exact.size()), (kind << flat::kKindShift) | right};
      f.exact.push_back(fe);
      f.quant.push_back(fq);
    });
    f.tree_begin.push_back(static_cast<std::uint32_t>(f.nodes.size()));
  }
  return f;
}

// A one-kind HandForest in the compact encoding (flat_forest.h: splits of 2 8-byte units,
// leaves of 1 with the vote inline) or the dense one (splits of 3 4-byte words, leaves of 2).
struct PackedForest {
  union alignas(16) Block {
    std::uint16_t u[8];
    std::uint32_t w[4];
  };
  std::vector<Block> blocks;
  std::vector<std::uint32_t> tree_begin;
  bool dense = false;
  std::uint32_t count = 0, nodes = 0, leaves = 0;  // count: units or words
  FeatureKind kind{};
  float step = 0.f, thr_step = 0.f, vote_step = kVoteGrid;
  std::uint16_t* u(std::uint32_t i) { return blocks.data()->u + 4 * static_cast<std::size_t>(i); }
  std::uint32_t* w(std::uint32_t i) { return blocks.data()->w + i; }
  FlatForestView view() const {
    FlatForestView v;
    if (dense) {
      v.words = blocks.data()->w;
      v.num_words = count;
    } else {
      v.units = blocks.data()->u;
      v.num_units = count;
    }
    v.tree_begin = tree_begin.data();
    v.num_trees = static_cast<std::uint32_t>(tree_begin.size() - 1);
    v.num_nodes = nodes;
    v.num_leaves = leaves;
    v.num_joints = 1;
    v.kind = kind;
    v.offset_step = step;
    v.threshold_step = thr_step;
    v.vote_step = vote_step;
    return v;
  }
};

// The header of hf's packed forest (compact: splits of 2 units, leaves of 1; dense: 3 words and
// 2) and each node's first unit or word (pos[i], pos[n] = the count).
std::vector<std::uint32_t> start_packed(const HandForest& hf, FeatureKind kind, bool dense,
                                        PackedForest& c) {
  c.dense = dense;
  c.kind = kind;
  c.step = dense ? 1.f : hf.step;
  c.thr_step = kind == FeatureKind::kDepthDifference ? kDepthGrid : kNormalGrid;
  const std::size_t n = hf.nodes.size();
  std::vector<std::uint32_t> pos(n + 1, 0);
  for (std::size_t i = 0; i < n; ++i)
    pos[i + 1] = pos[i] + (hf.nodes[i].is_leaf() ? 1u : 2u) + (dense ? 1u : 0u);
  c.count = pos[n];
  c.nodes = static_cast<std::uint32_t>(n);
  c.blocks.resize(c.count / (dense ? 4 : 2) + 1);
  return pos;
}

PackedForest to_compact(const HandForest& hf, FeatureKind kind) {
  PackedForest c;
  const std::vector<std::uint32_t> pos = start_packed(hf, kind, false, c);
  const std::size_t n = hf.nodes.size();
  for (std::size_t i = 0; i < n; ++i) {
    const FlatNode& nd = hf.nodes[i];
    std::uint16_t* u = c.u(pos[i]);
    if (nd.is_leaf()) {
      const LeafVote& v = hf.leaves[nd.index].v;
      u[0] = static_cast<std::uint16_t>(0x8000 | std::lround(v.weight * 32767.f));
      for (int k = 0; k < 3; ++k)
        u[1 + k] = static_cast<std::uint16_t>(
            static_cast<std::int16_t>(std::lround(v.offset[k] / kVoteGrid)));
      ++c.leaves;
      continue;
    }
    const FlatFeature& q = hf.quant[nd.index];
    u[0] = static_cast<std::uint16_t>(pos[i + nd.right_offset()] - pos[i]);
    u[1] = static_cast<std::uint16_t>(
        static_cast<std::int16_t>(std::lround(q.threshold / c.thr_step)));
    for (int k = 0; k < 3; ++k) {
      u[2 + k] = static_cast<std::uint16_t>(q.d1[k]);
      u[5 + k] = static_cast<std::uint16_t>(q.d2[k]);
    }
  }
  for (std::uint32_t b : hf.tree_begin) c.tree_begin.push_back(pos[b]);
  return c;
}

// The dense encoding of a one-kind HandForest on the byte grid: offsets int8 steps of 1 mm.
PackedForest to_dense(const HandForest& hf, FeatureKind kind) {
  PackedForest c;
  const std::vector<std::uint32_t> pos = start_packed(hf, kind, true, c);
  const std::size_t n = hf.nodes.size();
  const auto u16 = [](long v) {
    return static_cast<std::uint32_t>(static_cast<std::uint16_t>(static_cast<std::int16_t>(v)));
  };
  const auto u8 = [](std::int16_t q, int at) {
    return static_cast<std::uint32_t>(static_cast<std::uint8_t>(static_cast<std::int8_t>(q / 64)))
           << at;
  };
  for (std::size_t i = 0; i < n; ++i) {
    const FlatNode& nd = hf.nodes[i];
    std::uint32_t* w = c.w(pos[i]);
    if (nd.is_leaf()) {
      const LeafVote& v = hf.leaves[nd.index].v;
      w[0] = 0x80000000u | static_cast<std::uint32_t>(std::lround(v.weight * 32767.f)) << 16 |
             u16(std::lround(v.offset[0] / kVoteGrid));
      w[1] = u16(std::lround(v.offset[1] / kVoteGrid)) | u16(std::lround(v.offset[2] / kVoteGrid))
                                                             << 16;
      ++c.leaves;
      continue;
    }
    const FlatFeature& q = hf.quant[nd.index];
    w[0] = pos[i + nd.right_offset()] - pos[i];
    w[1] = u16(std::lround(q.threshold / c.thr_step)) | u8(q.d1[0], 16) | u8(q.d1[1], 24);
    w[2] = u8(q.d1[2], 0) | u8(q.d2[0], 8) | u8(q.d2[1], 16) | u8(q.d2[2], 24);
  }
  for (std::uint32_t b : hf.tree_begin) c.tree_begin.push_back(pos[b]);
  return c;
}

// One tree testing features 0..count-1 of a point against the point's own values: feature 2i
// holds v_i (node A_i goes left, to leaf 1 + 2i, iff f < v_i), feature 2i + 1 the next float
// above v_i (node B_i goes right, to leaf 2 + 2i, iff f >= it); only a traversal whose every
// value equals v_i bit for bit reaches leaf 0. kind[i] is feature i's FeatureKind.
void build_comb(HandForest& f, const std::vector<std::uint32_t>& kind, int i) {
  if (i == static_cast<int>(kind.size())) {
    f.nodes.push_back(FlatNode{0, flat::kLeafBit});
    return;
  }
  const std::uint32_t kbits = kind[static_cast<std::size_t>(i)] << flat::kKindShift;
  const auto u = [](int x) { return static_cast<std::uint32_t>(x); };
  f.nodes.push_back(FlatNode{u(2 * i), kbits | 2u});  // A_i: right child B_i, 2 nodes on
  f.nodes.push_back(FlatNode{u(1 + 2 * i), flat::kLeafBit});
  const std::size_t b = f.nodes.size();
  f.nodes.push_back(FlatNode{u(2 * i + 1), kbits});  // B_i: right offset set below
  build_comb(f, kind, i + 1);
  f.nodes.push_back(FlatNode{u(2 + 2 * i), flat::kLeafBit});
  f.nodes[b].link |= static_cast<std::uint32_t>(f.nodes.size() - 1 - b);
}

// A 64 x 48 scene: depths d0 + span * U(0, 1) with a share of holes, random unit normals
// facing the camera (the same share zero), a mask (mask_share of the pixels usable; 1: all,
// without drawing), and its probe texels.
struct RandomScene {
  Intrinsics K;
  std::vector<float> depth, normals, texels;
  std::vector<std::uint8_t> mask;
  FeatureContext ctx;
  RandomScene(std::mt19937& g, float holes, float d0, float span, float mask_share) {
    K.width = 64;
    K.height = 48;
    K.fx = K.fy = 60.f;
    K.cx = 31.5f;
    K.cy = 23.5f;
    const std::size_t px = 64 * 48;
    std::uniform_real_distribution<float> u01(0.f, 1.f), sym(-1.f, 1.f);
    depth.resize(px);
    normals.resize(3 * px);
    texels.resize(4 * px);
    mask.assign(px, 1);
    for (std::size_t i = 0; i < px; ++i) {
      depth[i] = u01(g) < holes ? 0.f : d0 + span * u01(g);
      Eigen::Vector3f n(sym(g), sym(g), -1.f - u01(g));
      n = u01(g) < holes ? Eigen::Vector3f::Zero() : Eigen::Vector3f(n.normalized());
      for (int c = 0; c < 3; ++c) normals[3 * i + c] = n[c];
      if (mask_share < 1.f) mask[i] = u01(g) < mask_share ? 1 : 0;
    }
    ctx = FeatureContext::full(DepthView{depth.data(), K}, normals.data(), mask.data());
    fill_probe_texels(ctx, texels.data());
    ctx.texels = texels.data();
  }
};

}  // namespace

TEST_CASE("traversal: every backend's lock-step traversal gives evaluate_tree's leaves",
          "[core][traversal]") {
  INFO("SIMD traversal backend: " << simd_traversal_name());
  std::mt19937 g(21);
  std::uniform_real_distribution<float> u01(0.f, 1.f), sym(-1.f, 1.f);
  const RandomScene scene(g, 0.1f, 250.f, 400.f, 0.85f);  // depths 250-650 mm
  const FeatureContext& ctx = scene.ctx;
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

TEST_CASE("traversal: every backend computes each feature kind's value bit for bit",
          "[core][traversal]") {
  INFO("SIMD traversal backend: " << simd_traversal_name());
  std::mt19937 g(33);
  std::uniform_real_distribution<float> u01(0.f, 1.f), sym(-1.f, 1.f);
  std::uniform_int_distribution<int> q(-1500, 1500);    // steps of 0.01 mm: within 15 mm
  const RandomScene scene(g, 0.05f, 300.f, 40.f, 1.f);  // depths 300-340 mm, no mask
  const FeatureContext& ctx = scene.ctx;
  int reached = 0, values = 0, misses = 0;
  for (int pt = 0; pt < 12; ++pt) {
    const Eigen::Vector3f p(sym(g) * 40.f, sym(g) * 30.f, 310.f + 20.f * u01(g));
    const Eigen::Matrix3f R =
        Eigen::Quaternionf(sym(g), sym(g), sym(g), sym(g)).normalized().toRotationMatrix();
    HandForest hf;
    std::vector<std::uint32_t> kind;
    for (int i = 0; i < 40; ++i) {
      const std::uint32_t k = static_cast<std::uint32_t>(i % 3);  // normal, depth, direction
      FlatFeature fq{};
      FlatFeatureF32 fe{};
      for (int c = 0; c < 3; ++c) {
        fq.d1[c] = static_cast<std::int16_t>(i % 7 == 0 ? 0 : q(g));
        fq.d2[c] = static_cast<std::int16_t>(k == 2 && i % 10 == 2 ? 0 : q(g));
        fe.d1[c] = static_cast<float>(fq.d1[c]) * hf.step;
        fe.d2[c] = static_cast<float>(fq.d2[c]) * hf.step;
      }
      const float v = evaluate_feature(ctx, static_cast<FeatureKind>(k), p, R, fe.d1, fe.d2);
      ++values;
      misses += v == kNormalMiss;
      for (const float thr : {v, std::nextafter(v, 1e30f)}) {
        fe.threshold = fq.threshold = thr;
        hf.exact.push_back(fe);
        hf.quant.push_back(fq);
      }
      kind.push_back(k);
    }
    build_comb(hf, kind, 0);
    hf.tree_begin.push_back(static_cast<std::uint32_t>(hf.nodes.size()));
    for (int l = 0; l < 1 + 2 * 40; ++l) hf.leaves.push_back({LeafVote{{0.f, 0.f, 0.f}, 1.f}});
    const std::vector<Eigen::Vector3f> ps(19, p);
    const std::vector<Eigen::Matrix3f> Rs(19, R);
    for (const bool quantised : {false, true}) {
      const FlatForestView fv = hf.view(quantised);
      INFO("point " << pt << ", quantised " << quantised << ": "
                    << (fv.check() ? fv.check() : "valid"));
      REQUIRE(fv.validate());
      REQUIRE(fv.evaluate_tree(0, ctx, p, R) == 0u);
      for (const Traversal how :
           {Traversal::kLanes, Traversal::kSimd, Traversal::kSimd4, Traversal::kSimdScalar}) {
        std::vector<std::uint32_t> got(ps.size(), 0xFFFFFFFFu);
        evaluate_batch(fv, ctx, ps.data(), Rs.data(), 1, static_cast<int>(ps.size()), got.data(),
                       how);
        for (const std::uint32_t leaf : got) {
          INFO("traversal " << static_cast<int>(how) << ": leaf " << leaf
                            << " (1 + 2i: feature i below its value, 2 + 2i: above)");
          REQUIRE(leaf == 0u);
          ++reached;
        }
      }
    }
  }
  CHECK(reached == 12 * 2 * 4 * 19);
  // Real values and misses both among them.
  CHECK(misses > 10);
  CHECK(misses < values / 2);
}

TEST_CASE("traversal: the compact and dense layouts give the same forest's votes on every backend",
          "[core][traversal]") {
  INFO("SIMD traversal backend: " << simd_traversal_name());
  std::mt19937 g(44);
  std::uniform_real_distribution<float> u01(0.f, 1.f), sym(-1.f, 1.f);
  const RandomScene scene(g, 0.1f, 250.f, 400.f, 0.85f);
  const FeatureContext& ctx = scene.ctx;
  std::vector<Eigen::Vector3f> p;
  std::vector<Eigen::Matrix3f> R;
  for (int i = 0; i < 120; ++i) {
    const float z = i % 10 == 0 ? 2.f + 3.f * u01(g) : 250.f + 400.f * u01(g);
    p.emplace_back(sym(g) * 0.5f * z, sym(g) * 0.4f * z, z);
    R.push_back(Eigen::Quaternionf(sym(g), sym(g), sym(g), sym(g)).normalized().toRotationMatrix());
  }
  std::size_t compared = 0, right = 0;
  for (const bool dense : {false, true})
    for (const int kind : {0, 1, 2}) {
      const HandForest hf =
          hand_forest(3, 7, 70 + static_cast<std::uint64_t>(kind) + 10 * dense, kind, true, dense);
      const FlatForestView ref = hf.view(true);
      REQUIRE(ref.validate());
      const PackedForest cf = dense ? to_dense(hf, static_cast<FeatureKind>(kind))
                                    : to_compact(hf, static_cast<FeatureKind>(kind));
      const FlatForestView fv = cf.view();
      INFO("dense " << dense << ", kind " << kind << ": " << (fv.check() ? fv.check() : "valid"));
      REQUIRE(fv.validate());
      REQUIRE(fv.dense() == dense);
      // One joint: 16 (compact) or 12 (dense) bytes a split, 8 a leaf.
      CHECK(static_cast<double>(cf.count) * (dense ? 4.0 : 8.0) / fv.num_nodes <=
            (dense ? 10.01 : 12.01));
      for (const Traversal how :
           {Traversal::kLanes, Traversal::kSimd, Traversal::kSimd4, Traversal::kSimdScalar}) {
        std::vector<std::uint32_t> got(p.size() * fv.num_trees, 0xFFFFFFFFu);
        evaluate_batch(fv, ctx, p.data(), R.data(), 1, static_cast<int>(p.size()), got.data(), how);
        for (std::size_t i = 0; i < p.size(); ++i)
          for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
            INFO("traversal " << static_cast<int>(how) << ", point " << i << ", tree " << t);
            const std::uint32_t unit = fv.evaluate_tree(t, ctx, p[i], R[i]);
            REQUIRE(got[i * fv.num_trees + t] == unit);
            const std::uint32_t leaf = ref.evaluate_tree(t, ctx, p[i], R[i]);
            const LeafVote a = fv.vote(unit, 0);
            const LeafVote b = ref.vote(leaf, 0);
            REQUIRE(a.weight == b.weight);
            for (int c = 0; c < 3; ++c) REQUIRE(a.offset[c] == b.offset[c]);
            // Not all the way down the left spine: right children are reached too.
            right += leaf != ref.nodes[ref.tree_begin[t] + 7].index ? 1 : 0;
            ++compared;
          }
      }
    }
  CHECK(compared == 2 * 3 * 4 * 120 * 3);
  CHECK(right > compared / 2);
}

namespace {
// A copy of `good` edited by edit(copy, its view) must fail check() with a message naming `what`.
template <class Edit>
void expect_rejected(const PackedForest& good, const char* what, Edit&& edit) {
  PackedForest c = good;
  FlatForestView v = c.view();
  edit(c, v);
  const char* why = v.check();
  INFO(what);
  REQUIRE(why != nullptr);
  CHECK(std::string(why).find(what) != std::string::npos);
}
}  // namespace

TEST_CASE("traversal: hostile compact units are rejected with a reason", "[core][traversal]") {
  const HandForest hf = hand_forest(2, 4, 9, 2, true);
  const PackedForest good = to_compact(hf, FeatureKind::kNormalDirection);
  REQUIRE(good.view().validate());
  auto expect = [&](const char* what, auto&& edit) { expect_rejected(good, what, edit); };
  expect("offset < 3", [](PackedForest& c, FlatForestView&) { c.u(0)[0] = 2; });
  expect("beyond the end", [](PackedForest& c, FlatForestView&) { c.u(0)[0] = 0x7FFF; });
  expect("follow its left subtree", [](PackedForest& c, FlatForestView&) { c.u(0)[0] += 1; });
  expect("-32768", [](PackedForest& c, FlatForestView&) { c.u(0)[3] = 0x8000; });
  expect("node count", [](PackedForest&, FlatForestView& v) { v.num_nodes += 1; });
  expect("unknown feature kind",
         [](PackedForest&, FlatForestView& v) { v.kind = static_cast<FeatureKind>(3); });
  expect("threshold_step", [](PackedForest&, FlatForestView& v) { v.threshold_step = 0.f; });
  expect("vote_step", [](PackedForest&, FlatForestView& v) { v.vote_step = 1.f; });
  expect("vote table", [](PackedForest&, FlatForestView& v) { v.num_joints = 2; });
  expect("together with nodes",
         [&](PackedForest&, FlatForestView& v) { v.nodes = hf.nodes.data(); });
  expect("unit count", [](PackedForest&, FlatForestView& v) { v.num_units = 0; });
  // A leaf where the tree's last unit should be a leaf: the root split made a leaf.
  expect("unreachable", [](PackedForest& c, FlatForestView&) { c.u(0)[0] = 0x8000; });
}

TEST_CASE("traversal: hostile dense words are rejected with a reason", "[core][traversal]") {
  const HandForest hf = hand_forest(2, 4, 9, 2, true, true);
  const PackedForest good = to_dense(hf, FeatureKind::kNormalDirection);
  REQUIRE(good.view().validate());
  auto expect = [&](const char* what, auto&& edit) { expect_rejected(good, what, edit); };
  expect("offset < 4", [](PackedForest& c, FlatForestView&) { c.w(0)[0] = 3; });
  expect("beyond the end", [](PackedForest& c, FlatForestView&) { c.w(0)[0] = 0x0FFFFFFF; });
  expect("follow its left subtree", [](PackedForest& c, FlatForestView&) { c.w(0)[0] += 1; });
  expect("-128", [](PackedForest& c, FlatForestView&) {
    c.w(0)[1] = (c.w(0)[1] & 0x00FFFFFF) | 0x80000000u;
  });
  expect("-128",
         [](PackedForest& c, FlatForestView&) { c.w(0)[2] = (c.w(0)[2] & 0xFFFF00FF) | 0x8000u; });
  expect("-32768", [](PackedForest& c, FlatForestView&) { c.w(3 * 4)[1] = 0x8000u; });
  expect("node count", [](PackedForest&, FlatForestView& v) { v.num_nodes += 1; });
  expect("leaf count", [](PackedForest&, FlatForestView& v) { v.num_leaves += 1; });
  expect("unknown feature kind",
         [](PackedForest&, FlatForestView& v) { v.kind = static_cast<FeatureKind>(3); });
  expect("offset_step not in [2^-60, 1000 / 127]",
         [](PackedForest&, FlatForestView& v) { v.offset_step = 8.f; });
  expect("vote table", [](PackedForest&, FlatForestView& v) { v.num_joints = 2; });
  expect("together with", [&](PackedForest&, FlatForestView& v) { v.nodes = hf.nodes.data(); });
  expect("word count", [](PackedForest&, FlatForestView& v) { v.num_words = 0; });
  expect("unreachable", [](PackedForest& c, FlatForestView&) { c.w(0)[0] = 0x80000000u; });
  // The last leaf's second word cut off: the tree ends inside a leaf.
  expect("end", [](PackedForest& c, FlatForestView& v) {
    v.num_words -= 1;
    c.tree_begin.back() -= 1;
  });
}
