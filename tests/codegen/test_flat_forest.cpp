// The flattened forest layout: exact equivalence with the training-side layout (with the
// dequantised offsets), the lock-step paths, the flattener's limits and the semantic checks.
#include <palmtree/codegen/flatten.h>
#include <palmtree/flat_forest.h>
#include <palmtree/model.h>
#include <palmtree/palmtree_generated.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/forest_train.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include "../full_tree.h"

#include <cmath>
#include <cstring>
#include <memory>
#include <random>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;
using namespace palmtree::codegen;

namespace {

const LoadedPoseModel& default_model() {
  static std::unique_ptr<LoadedPoseModel> m =
      std::make_unique<LoadedPoseModel>(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  return *m;
}

// Hand points and their feature context for a few synthetic frames.
struct PreparedFrame {
  Frame frame;
  std::vector<HandPoint> points;
  std::vector<float> normals;
  std::vector<std::uint8_t> mask;
  FeatureContext ctx() const {
    return FeatureContext::full(frame.view(), normals.data(), mask.data());
  }
  // Every step-th hand point with a valid wrist frame, and that frame.
  void wrist_points(std::size_t step, std::vector<Eigen::Vector3f>& p,
                    std::vector<Eigen::Matrix3f>& R) const {
    for (std::size_t i = 0; i < points.size(); i += step) {
      const LocalFrame lf = wrist_point_frame(points[i]);
      if (!lf.valid) continue;
      p.push_back(points[i].p);
      R.push_back(lf.R);
    }
  }
};

std::vector<PreparedFrame> prepared_frames(int n) {
  const PoseModelView& v = default_model().view();
  SynthGenerator gen(SynthConfig{}, 99);
  FramePrep prep;
  REQUIRE(prep.init(320, 240, v));
  std::vector<PreparedFrame> out;
  for (int i = 0; i < n; ++i) {
    PreparedFrame f;
    f.frame = gen.render(static_cast<std::uint64_t>(i));
    if (!prep.run(f.frame.view())) continue;
    f.points.assign(prep.points(), prep.points() + prep.num_points());
    f.normals.resize(3 * 320 * 240);
    prep.copy_normals(f.normals.data(), 320 * 240);
    f.mask.assign(prep.mask(), prep.mask() + 320 * 240);
    out.push_back(std::move(f));
  }
  return out;
}

// A small hand-made forest: tree 0 = split(leaf 0, leaf 1), tree 1 = leaf 2.
Forest tiny_forest() {
  Forest f;
  f.num_joints = 1;
  ForestNode split{};
  split.delta1[0] = 10.3f;  // off the training grid: flattens to float32 features
  split.delta2[1] = -20.f;
  split.threshold = 0.5f;
  split.right = 2;
  split.kind = static_cast<std::uint8_t>(FeatureKind::kNormalDifference);
  ForestNode leaf{};
  leaf.kind = kLeafNode;
  f.nodes = {split, leaf, leaf, leaf};
  f.nodes[1].right = 0;
  f.nodes[2].right = 1;
  f.nodes[3].right = 2;
  f.tree_begin = {0, 3, 4};
  f.leaves = {LeafVote{{1.f, 2.f, 3.f}, 0.5f}, LeafVote{{4.f, 5.f, 6.f}, 1.f},
              LeafVote{{1.f, 2.f, 3.f}, 0.5f}};
  return f;
}

}  // namespace

TEST_CASE("flat forest: evaluates exactly like the dequantised training layout", "[codegen]") {
  const PoseModel& pm = default_model().model();
  const auto frames = prepared_frames(4);
  REQUIRE(frames.size() >= 3);
  const Forest* forests[] = {&pm.wrist, &pm.mcp, &pm.pip[1], &pm.dip[2], &pm.tip[4]};
  for (const bool quantise : {false, true}) {
    std::size_t compared = 0, differ_from_float = 0;
    for (const Forest* src : forests) {
      REQUIRE(src->num_trees() > 0);
      FlattenStats st;
      FlattenOptions opts;
      opts.quantise = quantise;
      const FlatForest ff = flatten_forest(src->view(), "test forest", &st, opts);
      const FlatForestView fv = ff.view();
      REQUIRE(fv.validate());
      // Float32 features unless quantised, or the offsets are on the training grid (then int16
      // on that grid, exact as well: max_offset_error_mm 0 below).
      bool grid = true;
      for (const ForestNode& n : src->nodes) {
        std::int16_t q[6];
        grid = grid && (n.is_leaf() || offsets_on_grid(n, q));
      }
      REQUIRE(fv.exact() == (!quantise && !grid));
      if (!quantise && grid) CHECK(st.offset_step == kOffsetGridMm);
      CHECK(st.max_offset_error_mm <= 0.5f * st.offset_step + 2.4e-7f * st.max_offset_abs);
      if (!quantise) CHECK(st.max_offset_error_mm == 0.f);
      CHECK(st.leaves_out <= st.leaves_in);
      const Forest dq = dequantised_forest(ff);
      const ForestView dv = dq.view();
      REQUIRE(dv.validate());
      const ForestView orig = src->view();
      for (const PreparedFrame& f : frames) {
        const FeatureContext ctx = f.ctx();
        std::vector<Eigen::Vector3f> p;
        std::vector<Eigen::Matrix3f> R;
        f.wrist_points(7, p, R);
        const int n = static_cast<int>(p.size());
        REQUIRE(n > 10);
        std::vector<std::uint32_t> batch(static_cast<std::size_t>(n) * fv.num_trees);
        evaluate_batch(fv, ctx, p.data(), R.data(), 1, n, batch.data());
        std::vector<std::uint32_t> shared(static_cast<std::size_t>(n) * fv.num_trees);
        evaluate_batch(fv, ctx, p.data(), R.data(), 0, n, shared.data());
        for (int i = 0; i < n; ++i) {
          for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
            const std::uint32_t a = fv.evaluate_tree(t, ctx, p[i], R[i]);
            const std::uint32_t b = dv.evaluate_tree(t, ctx, p[i], R[i]);
            // Leaves are deduplicated: compare the votes, not the indices.
            REQUIRE(std::memcmp(fv.leaf(a), dv.leaf(b), sizeof(LeafVote) * fv.num_joints) == 0);
            REQUIRE(batch[static_cast<std::size_t>(i) * fv.num_trees + t] == a);
            REQUIRE(shared[static_cast<std::size_t>(i) * fv.num_trees + t] ==
                    fv.evaluate_tree(t, ctx, p[i], R[0]));
            const std::uint32_t c = orig.evaluate_tree(t, ctx, p[i], R[i]);
            if (std::memcmp(fv.leaf(a), orig.leaf(c), sizeof(LeafVote) * fv.num_joints) != 0)
              ++differ_from_float;
            ++compared;
          }
        }
        // add_votes (per point, trees in lock-step) and add_votes_batch push the same votes in
        // the same order as the training layout's add_votes.
        const std::uint32_t J = fv.num_joints;
        const int cap = n * static_cast<int>(fv.num_trees);
        std::vector<Vote> s1(static_cast<std::size_t>(J) * cap), s2(s1.size()), s3(s1.size());
        std::vector<VoteBuffer> b1, b2, b3;
        for (std::uint32_t k = 0; k < J; ++k) {
          b1.emplace_back(s1.data() + k * cap, cap);
          b2.emplace_back(s2.data() + k * cap, cap);
          b3.emplace_back(s3.data() + k * cap, cap);
        }
        int n1 = 0, n2 = 0, n3 = 0;
        for (int i = 0; i < n; ++i) {
          n1 += add_votes(dv, ctx, p[i], R[i], b1.data(), 0.7f, 0.1f);
          n2 += add_votes(fv, ctx, p[i], R[i], b2.data(), 0.7f, 0.1f);
        }
        n3 = add_votes_batch(fv, ctx, p.data(), R.data(), 1, n, b3.data(), 0.7f, 0.1f);
        REQUIRE(n1 > 0);
        REQUIRE(n1 == n2);
        REQUIRE(n1 == n3);
        for (std::uint32_t k = 0; k < J; ++k) {
          REQUIRE(b1[k].count == b2[k].count);
          REQUIRE(b1[k].count == b3[k].count);
          for (int v = 0; v < b1[k].count; ++v) {
            REQUIRE(b1[k].data[v].pos == b2[k].data[v].pos);
            REQUIRE(b1[k].data[v].weight == b2[k].data[v].weight);
            REQUIRE(b1[k].data[v].pos == b3[k].data[v].pos);
          }
        }
      }
    }
    CHECK(compared > 1000);
    if (quantise) {
      // Quantising the offsets changes the leaf of only a small fraction of (point, tree) pairs.
      CHECK(differ_from_float * 200 < compared);
      WARN("quantised: leaves differing from the float offsets: " << differ_from_float << " of "
                                                                  << compared);
    } else {
      CHECK(differ_from_float == 0);  // exact encoding: the trained forest itself
    }
  }
}

namespace {
// A copy of forest `f` with its thresholds and leaf votes on the compact grids (what the trainer
// gives since 24 Dec 2026, forest_train.h).
Forest on_compact_grid(const Forest& f) {
  Forest g = f;
  for (ForestNode& n : g.nodes)
    if (!n.is_leaf())
      n.threshold = snap_to_grid(n.threshold,
                                 n.kind == static_cast<std::uint8_t>(FeatureKind::kDepthDifference)
                                     ? kDepthThresholdGridMm
                                     : kNormalThresholdGrid);
  snap_leaves(g);
  return g;
}
// The same with the probe offsets on the trainer's 1 mm grid too (forests trained since 25 Dec
// 2026: the dense encoding holds them).
Forest on_dense_grid(const Forest& f) {
  Forest g = on_compact_grid(f);
  for (ForestNode& n : g.nodes)
    if (!n.is_leaf())
      for (int c = 0; c < 3; ++c) {
        n.delta1[c] = std::nearbyint(n.delta1[c]) + 0.0f;
        n.delta2[c] = std::nearbyint(n.delta2[c]) + 0.0f;
      }
  return g;
}
// The bundled pose model with every pose forest (not the gesture forest) passed through `snap`.
PoseModel snapped_model(Forest (*snap)(const Forest&)) {
  PoseModel m = default_model().model();
  for (Forest* f : {&m.wrist, &m.mcp, &m.scale, &m.hand_class}) *f = snap(*f);
  for (int k = 0; k < 5; ++k)
    for (Forest* f : {&m.pip[k], &m.dip[k], &m.tip[k]}) *f = snap(*f);
  for (Forest& f : m.refine) f = snap(f);
  return m;
}
// The load error of `img` re-sealed with its schema version `from` (checked) claimed as `to`.
std::string error_as_version(const AlignedVector<std::uint8_t>& img, std::uint8_t from,
                             std::uint8_t to) {
  AlignedVector<std::uint8_t> v = img;
  const auto* root = flatbuffers::GetRoot<flatbuffers::Table>(v.data() + ptm::kHeaderBytes);
  const std::size_t at =
      static_cast<std::size_t>(root->GetAddressOf(fb::Model::VT_SCHEMA_VERSION) - v.data());
  if (v[at] != from) return "schema version is not " + std::to_string(from);
  v[at] = to;
  seal_ptm(v);
  Model m;
  if (m.load(v.data(), v.size())) return "loaded";
  return m.error();
}
}  // namespace

TEST_CASE("flat forest: the compact layout is exact on the compact grids, 12 bytes a node",
          "[codegen]") {
  const PoseModel& pm = default_model().model();
  const auto frames = prepared_frames(3);
  REQUIRE(frames.size() >= 2);
  FlattenOptions compact;
  compact.compact = true;
  std::size_t compared = 0;
  for (const Forest* src : {&pm.wrist, &pm.mcp, &pm.tip[3], &pm.hand_class}) {
    REQUIRE(src->num_trees() > 0);
    // A forest off the grids (as those trained before 24 Dec 2026: here its thresholds moved
    // by an ulp) stays in its encoding, saying why.
    Forest off = *src;
    for (ForestNode& n : off.nodes)
      if (!n.is_leaf()) n.threshold = std::nextafter(n.threshold, 1e30f);
    FlattenStats st0;
    const FlatForest old = flatten_forest(off.view(), "old forest", &st0, compact);
    CHECK_FALSE(old.compact);
    CHECK(st0.not_compact.find("compact grid") != std::string::npos);
    // Lossy (--quantise): rounded onto the grids, within half a step.
    FlattenOptions lossy = compact;
    lossy.quantise = true;
    FlattenStats stl;
    const FlatForest rounded = flatten_forest(off.view(), "lossy forest", &stl, lossy);
    REQUIRE(rounded.compact);
    CHECK(stl.max_threshold_error <= 0.5f * rounded.threshold_step);
    CHECK(stl.max_vote_error_mm <= 0.5f * rounded.vote_step);

    const Forest grid = on_compact_grid(*src);
    FlattenStats st;
    const FlatForest ff = flatten_forest(grid.view(), "grid forest", &st, compact);
    INFO(st.not_compact);
    REQUIRE(ff.compact);
    REQUIRE(st.compact);
    CHECK(st.max_threshold_error == 0.f);
    CHECK(st.max_vote_error_mm == 0.f);
    const FlatForestView fv = ff.view();
    REQUIRE(fv.validate());
    REQUIRE(fv.compact());
    CHECK(fv.num_nodes == grid.nodes.size());
    // Bytes a node: (16 a split + 8 a leaf) / 2 with one joint; the tables' votes on top.
    const double per_node = static_cast<double>(ff.bytes()) / fv.num_nodes;
    if (fv.num_joints == 1)
      CHECK(per_node <= 12.01);
    else
      CHECK(per_node <= 12.01 + 8.0 * fv.num_joints / 2.0 + 0.01);
    const ForestView tv = grid.view();
    const Forest dq = dequantised_forest(ff);
    const ForestView dv = dq.view();
    REQUIRE(dv.validate());
    for (const PreparedFrame& f : frames) {
      const FeatureContext ctx = f.ctx();
      std::vector<Eigen::Vector3f> p;
      std::vector<Eigen::Matrix3f> R;
      f.wrist_points(5, p, R);
      const int n = static_cast<int>(p.size());
      REQUIRE(n > 10);
      std::vector<std::uint32_t> batch(static_cast<std::size_t>(n) * fv.num_trees);
      for (const Traversal how : {Traversal::kAuto, Traversal::kLanes, Traversal::kSimdScalar}) {
        evaluate_batch(fv, ctx, p.data(), R.data(), 1, n, batch.data(), how);
        for (int i = 0; i < n; ++i)
          for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
            const std::uint32_t a = fv.evaluate_tree(t, ctx, p[i], R[i]);
            REQUIRE(batch[static_cast<std::size_t>(i) * fv.num_trees + t] == a);
            const std::uint32_t b = tv.evaluate_tree(t, ctx, p[i], R[i]);
            const std::uint32_t c = dv.evaluate_tree(t, ctx, p[i], R[i]);
            for (std::uint32_t k = 0; k < fv.num_joints; ++k) {
              const LeafVote va = fv.vote(a, k), vb = tv.leaf(b)[k], vc = dv.leaf(c)[k];
              REQUIRE(std::memcmp(&va, &vb, sizeof(LeafVote)) == 0);
              REQUIRE(std::memcmp(&va, &vc, sizeof(LeafVote)) == 0);
            }
            ++compared;
          }
      }
    }
  }
  CHECK(compared > 1000);
}

TEST_CASE("flat forest: a compact pose model is written as schema version 2, gives the same poses",
          "[codegen]") {
  const PoseModel m = snapped_model(on_compact_grid);
  FlattenOptions opts;
  opts.compact = true;
  opts.dense = false;  // the gesture forest (1 mm grid) too in 8-byte units
  const FlatPoseModel flat(m, opts);
  for (const auto& e : flat.entries()) {
    INFO(e.name << ": " << e.stats.not_compact);
    CHECK(e.forest->compact);
  }
  const AlignedVector<std::uint8_t> img = write_ptm(m, flat);
  Model rt;
  INFO(rt.error());
  REQUIRE(rt.load(img.data(), img.size()));
  const PoseComparison c = compare_pipelines(m.view(), rt.view(), 6, 31);
  CHECK(c.found >= 4);
  CHECK(c.within(0.f));
  // The same image claiming schema version 1 is refused, naming the forest.
  CHECK_THAT(error_as_version(img, 2, 1), Catch::Contains("needs version 2"));
}

namespace {
// Largest joint distance between two pipelines over `frames` synthetic frames.
float worst_move(const PoseModelView& va, const PoseModelView& vb, int frames, int* found) {
  PosePipeline a, b;
  REQUIRE(a.init(va, 320, 240));
  REQUIRE(b.init(vb, 320, 240));
  SynthGenerator gen(SynthConfig{}, 4242);
  float worst = 0.f;
  *found = 0;
  for (int i = 0; i < frames; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult ra = a.estimate(f.view());
    const PoseResult rb = b.estimate(f.view());
    REQUIRE(ra.found == rb.found);
    if (!ra.found) continue;
    ++*found;
    for (int j = 0; j < kNumJoints; ++j)
      worst = std::max(worst, (ra.joints[j] - rb.joints[j]).norm());
  }
  return worst;
}
}  // namespace

TEST_CASE("flat forest: the exact flat layout gives the trained model's poses", "[codegen]") {
  const LoadedPoseModel& tm = default_model();
  const FlatPoseModel fm(tm.model());
  REQUIRE(fm.view().validate());
  // wrist, mcp, 5 x (pip, dip, tip), the palm refinement's 6 and the fingertip refinement's 5,
  // the hand-scale forest, the hand classifier and the gesture forest, when the model has them.
  const std::size_t forests =
      2 + 5 * 3 + (tm.view().has_refine() ? 6u : 0u) + (tm.view().has_tip_refine() ? 5u : 0u) +
      (tm.view().scale_norm ? 1u : 0u) + (tm.view().has_hand_class() ? 1u : 0u) +
      (tm.view().has_gesture() ? 1u : 0u);
  REQUIRE(fm.entries().size() == forests);
  int found = 0;
  CHECK(worst_move(tm.view(), fm.view(), 10, &found) == 0.f);  // bound 0: bit-identical
  CHECK(found >= 7);
}

TEST_CASE("flat forest: quantised layout = the training layout with dequantised offsets",
          "[codegen]") {
  const LoadedPoseModel& tm = default_model();
  FlattenOptions q;
  q.quantise = true;
  const FlatPoseModel fm(tm.model(), q);
  REQUIRE(fm.view().validate());
  // The same trees in the training layout with the dequantised offsets.
  PoseModel dq = tm.model();
  Forest* dst[] = {&dq.wrist, &dq.mcp};
  *dst[0] = dequantised_forest(*fm.entries()[0].forest);
  *dst[1] = dequantised_forest(*fm.entries()[1].forest);
  for (std::size_t e = 2; e < fm.entries().size(); ++e) {
    const std::string& n = fm.entries()[e].name;
    if (n == "scale" || n == "hand_class" || n == "gesture") {
      (n == "scale"        ? dq.scale
       : n == "hand_class" ? dq.hand_class
                           : dq.gesture) = dequantised_forest(*fm.entries()[e].forest);
      continue;
    }
    const int k = n.back() - '0';
    Forest& f = n.rfind("tip_refine", 0) == 0 ? dq.tip_refine[static_cast<std::size_t>(k)]
                : n.rfind("pip", 0) == 0      ? dq.pip[k]
                : n.rfind("dip", 0) == 0      ? dq.dip[k]
                : n.rfind("tip", 0) == 0      ? dq.tip[k]
                : n.rfind("refine", 0) == 0   ? dq.refine[static_cast<std::size_t>(k)]
                                              : dq.finger.at(static_cast<std::size_t>(k));
    f = dequantised_forest(*fm.entries()[e].forest);
  }
  const LoadedPoseModel dqm(std::move(dq));
  int found = 0;
  CHECK(worst_move(dqm.view(), fm.view(), 10, &found) == 0.f);  // the layout changes nothing
  CHECK(found >= 7);
  // The quantisation itself moves joints (the cascade amplifies rare flipped probes): report.
  const float q_move = worst_move(tm.view(), fm.view(), 10, &found);
  WARN("quantised offsets: largest joint move over 10 frames " << q_move << " mm");
}

TEST_CASE("flat forest: hostile flat forests are rejected with a reason", "[codegen]") {
  const FlatForest good = flatten_forest(tiny_forest().view());
  REQUIRE(good.num_leaves() == 2);  // leaves 0 and 2 are identical: deduplicated
  REQUIRE(good.view().check() == nullptr);
  auto reason = [](FlatForest f, auto&& mutate) {
    mutate(f);
    const char* r = f.view().check();
    return std::string(r ? r : "accepted");
  };
  CHECK_THAT(reason(good, [](FlatForest& f) { f.nodes[0].link = 1; }),
             Catch::Contains("not forward"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.nodes[0].link = 7; }),
             Catch::Contains("beyond the end"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.nodes[1].index = 9; }),
             Catch::Contains("leaf index out of range"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.nodes[0].index = 5; }),
             Catch::Contains("feature index"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.nodes[0].link |= 3u << flat::kKindShift; }),
             Catch::Contains("unknown feature kind"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.offset_step = 1.0f; }),
             Catch::Contains("offset_step"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.features_f32[0].threshold = 1e30f; }),
             Catch::Contains("threshold"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.leaves[0].weight = -1.f; }),
             Catch::Contains("weight"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.leaves[1].offset[2] = NAN; }),
             Catch::Contains("offset"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.features_f32[0].d2[1] = 5000.f; }),
             Catch::Contains("feature offset"));
  CHECK_THAT(reason(good, [](FlatForest& f) { f.features_f32[0].reserved = 1; }),
             Catch::Contains("reserved"));
  // A tiny nonzero offset (its square would be subnormal: flushed to 0 on armv7 NEON only).
  CHECK_THAT(reason(good, [](FlatForest& f) { f.features_f32[0].d2[2] = 1e-20f; }),
             Catch::Contains("2^-60"));
  CHECK(reason(good, [](FlatForest& f) { f.features_f32[0].d2[2] = 0x1p-60f; }) == "accepted");
  FlattenOptions q;
  q.quantise = true;
  const FlatForest gq = flatten_forest(tiny_forest().view(), "q", nullptr, q);
  REQUIRE(gq.view().check() == nullptr);
  CHECK_THAT(reason(gq, [](FlatForest& f) { f.offset_step = 1.0f; }),
             Catch::Contains("offset_step not in"));
  // A subnormal step (armv7 NEON would flush the dequantised offsets to zero).
  CHECK_THAT(reason(gq, [](FlatForest& f) { f.offset_step = 1e-40f; }),
             Catch::Contains("offset_step not in"));
  CHECK_THAT(reason(gq, [](FlatForest& f) { f.features[0].d1[0] = -32768; }),
             Catch::Contains("-32768"));
  // A forest whose offsets are on the training grid flattens losslessly to int16 features.
  Forest on = tiny_forest();
  on.nodes[0].delta1[0] = 10.25f;  // 656 steps of 1/64 mm
  FlattenStats gs;
  const FlatForest gg = flatten_forest(on.view(), "grid", &gs);
  REQUIRE(gg.view().check() == nullptr);
  CHECK_FALSE(gg.exact);
  CHECK(gs.offset_step == kOffsetGridMm);
  CHECK(gs.max_offset_error_mm == 0.f);
  REQUIRE(gg.features.size() == 1);
  CHECK(gg.features[0].d1[0] == 656);
  CHECK(gg.features[0].d2[1] == -1280);
  CHECK(dequantised_forest(gg).nodes[0].delta1[0] == 10.25f);
  CHECK_THAT(reason(good, [](FlatForest& f) { f.tree_begin[1] = 2; }),
             Catch::Contains("beyond the end"));
  CHECK_THAT(reason(good,
                    [](FlatForest& f) {
                      f.tree_begin = {0, 4};
                    }),
             Catch::Contains("after the end"));
}

TEST_CASE("flat forest: the flattener checks its limits and never truncates", "[codegen]") {
  Forest f = tiny_forest();
  f.nodes[0].delta1[2] = 1500.f;
  CHECK_THROWS_WITH(flatten_forest(f.view(), "big"), Catch::Contains("exceeds the limit"));
  f = tiny_forest();
  f.nodes[0].threshold = INFINITY;
  CHECK_THROWS_WITH(flatten_forest(f.view(), "inf"), Catch::Contains("threshold"));
  // A chain of 70 splits exceeds the depth limit.
  Forest deep;
  deep.num_joints = 1;
  const int levels = 70;
  for (int i = 0; i < levels; ++i) {
    ForestNode s{};
    s.kind = 0;
    s.threshold = 0.f;
    s.right = static_cast<std::uint32_t>(2 * levels - i);  // a leaf at the end (reverse order)
    deep.nodes.push_back(s);
  }
  for (int i = 0; i <= levels; ++i) {
    ForestNode l{};
    l.kind = kLeafNode;
    l.right = 0;
    deep.nodes.push_back(l);
  }
  deep.tree_begin = {0, static_cast<std::uint32_t>(deep.nodes.size())};
  deep.leaves = {LeafVote{{0, 0, 0}, 1.f}};
  REQUIRE(deep.view().validate());
  CHECK_THROWS_WITH(flatten_forest(deep.view(), "deep"), Catch::Contains("deeper than"));
}

namespace {

// A random full forest with all three feature kinds and wide offsets (probes leave the image
// and go behind the camera; a few normal directions have delta2 = 0, which misses), `trees`
// trees of `depth` levels, pre-order.
Forest random_mixed_forest(int trees, int depth, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> off(-400.f, 400.f), thr_n(-1.f, 2.1f),
      thr_d(-1200.f, 1200.f), w(0.f, 1.f), coin(0.f, 1.f);
  Forest f;
  f.num_joints = 2;
  f.tree_begin.push_back(0);
  for (int t = 0; t < trees; ++t) {
    const std::uint32_t base = static_cast<std::uint32_t>(f.nodes.size());
    f.nodes.resize(base + (2u << depth) - 1);
    palmtree::test::for_each_full_tree_node(base, depth, [&](std::uint32_t i, std::uint32_t right) {
      ForestNode& n = f.nodes[i];
      n = ForestNode{};
      if (right == 0) {
        n.kind = kLeafNode;
        n.right = static_cast<std::uint32_t>(f.leaves.size() / 2);
        f.leaves.push_back(LeafVote{{off(rng), off(rng), off(rng)}, w(rng)});
        f.leaves.push_back(LeafVote{{off(rng), off(rng), off(rng)}, w(rng)});
        return;
      }
      const float k = coin(rng);
      const bool depth_kind = k < 0.4f;
      const bool direction_kind = k >= 0.7f;
      // Offsets at any scale: some stay near the point, some reach far off the hand.
      const float scale = coin(rng) < 0.5f ? 0.05f : 1.f;
      const bool no_direction = direction_kind && coin(rng) < 0.05f;
      for (int c = 0; c < 3; ++c) {
        n.delta1[c] = scale * off(rng);
        n.delta2[c] = no_direction ? 0.f : scale * off(rng);
      }
      n.kind = static_cast<std::uint8_t>(depth_kind       ? FeatureKind::kDepthDifference
                                         : direction_kind ? FeatureKind::kNormalDirection
                                                          : FeatureKind::kNormalDifference);
      // Depth thresholds: some near -1000 mm, where one probe on the hand and one off it
      // (the background at p.z + 1000) compare.
      n.threshold = !depth_kind        ? thr_n(rng)
                    : coin(rng) < 0.5f ? thr_d(rng)
                                       : -1000.f + 0.05f * thr_d(rng);
      n.right = i + right;
    });
    f.tree_begin.push_back(static_cast<std::uint32_t>(f.nodes.size()));
  }
  return f;
}

// Every traversal of fv over n points gives evaluate_tree's leaf for each (point, tree).
void check_traversals(const FlatForestView& fv, const FeatureContext& ctx,
                      const std::vector<Eigen::Vector3f>& p, const std::vector<Eigen::Matrix3f>& R,
                      std::size_t* compared) {
  const int n = static_cast<int>(p.size());
  for (const int r_stride : {1, 0}) {
    for (const Traversal how : {Traversal::kAuto, Traversal::kLanes, Traversal::kSimd,
                                Traversal::kSimd4, Traversal::kSimdScalar}) {
      // All points, and short batches that leave lanes idle.
      for (const int m : {n, 1, 3, 17}) {
        if (m > n) continue;
        INFO("traversal " << static_cast<int>(how) << ", " << m << " points, r_stride "
                          << r_stride);
        std::vector<std::uint32_t> got(static_cast<std::size_t>(m) * fv.num_trees, 0xFFFFFFFFu);
        evaluate_batch(fv, ctx, p.data(), R.data(), r_stride, m, got.data(), how);
        for (int i = 0; i < m; ++i)
          for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
            const Eigen::Matrix3f& Ri = R[static_cast<std::size_t>(i) * r_stride];
            REQUIRE(got[static_cast<std::size_t>(i) * fv.num_trees + t] ==
                    fv.evaluate_tree(t, ctx, p[i], Ri));
            ++*compared;
          }
      }
    }
  }
}

}  // namespace

TEST_CASE("flat forest: the SIMD traversal over probe texels gives evaluate_tree's leaves",
          "[codegen]") {
  const PoseModel& pm = default_model().model();
  const auto frames = prepared_frames(3);
  REQUIRE(frames.size() >= 2);
  const Forest mixed = random_mixed_forest(3, 9, 77);
  const Forest* forests[] = {&pm.wrist, &pm.mcp, &pm.tip[1], &mixed};
  std::size_t compared = 0;
  for (const bool quantise : {false, true}) {
    for (const Forest* src : forests) {
      FlattenOptions opts;
      opts.quantise = quantise;
      const FlatForest ff = flatten_forest(src->view(), "test forest", nullptr, opts);
      const FlatForestView fv = ff.view();
      REQUIRE(fv.validate());
      for (const PreparedFrame& f : frames) {
        FeatureContext ctx = f.ctx();
        std::vector<float> texels(4 * static_cast<std::size_t>(ctx.width) * ctx.height, -1.f);
        fill_probe_texels(ctx, texels.data());
        ctx.texels = texels.data();
        std::vector<Eigen::Vector3f> p;
        std::vector<Eigen::Matrix3f> R;
        f.wrist_points(11, p, R);
        // Points close to the camera: wide offsets put probes behind it (q.z < 1 mm).
        for (int k = 0; k < 6; ++k) {
          p.push_back(Eigen::Vector3f(5.f * k - 10.f, 3.f, 2.f + 40.f * k));
          R.push_back(R[static_cast<std::size_t>(k)]);
        }
        REQUIRE(p.size() > 40);
        check_traversals(fv, ctx, p, R, &compared);
        // A crop of the buffers (origin inside the image): the same rules on the sub-buffer.
        FeatureContext crop = ctx;
        crop.u0 = 40;
        crop.v0 = 30;
        crop.width = 200;
        crop.height = 150;
        const std::size_t cpx = static_cast<std::size_t>(crop.width) * crop.height;
        std::vector<float> cn(3 * cpx), cd(cpx), ct(4 * cpx);
        std::vector<std::uint8_t> cm(cpx);
        for (int v = 0; v < crop.height; ++v)
          for (int u = 0; u < crop.width; ++u) {
            const std::size_t src_i =
                static_cast<std::size_t>(v + crop.v0) * ctx.width + u + crop.u0;
            const std::size_t dst_i = static_cast<std::size_t>(v) * crop.width + u;
            for (int c = 0; c < 3; ++c) cn[3 * dst_i + c] = f.normals[3 * src_i + c];
            cd[dst_i] = ctx.depth[src_i];
            cm[dst_i] = f.mask[src_i];
          }
        crop.normals = cn.data();
        crop.depth = cd.data();
        crop.mask = cm.data();
        crop.texels = nullptr;
        fill_probe_texels(crop, ct.data());
        crop.texels = ct.data();
        check_traversals(fv, crop, p, R, &compared);
      }
    }
  }
  CHECK(compared > 100000);
  WARN("SIMD traversal backend: " << simd_traversal_name());
}

TEST_CASE("flat forest: FramePrep's probe texels are the frame's, cleared between frames",
          "[codegen]") {
  const PoseModelView& v = default_model().view();
  SynthGenerator gen(SynthConfig{}, 5);
  FramePrep prep;
  REQUIRE(prep.init(320, 240, v));
  int checked = 0;
  for (int i = 0; i < 4; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    if (!prep.run(f.view())) continue;
    const FeatureContext ctx = prep.context(f.view());
    REQUIRE(ctx.texels != nullptr);
    std::vector<float> want(4 * 320 * 240);
    FeatureContext plain = ctx;
    plain.texels = nullptr;
    fill_probe_texels(plain, want.data());
    // Every texel, including the ones the previous frame's hand had set.
    REQUIRE(std::memcmp(want.data(), ctx.texels, want.size() * sizeof(float)) == 0);
    ++checked;
  }
  CHECK(checked >= 3);
}

TEST_CASE("flat forest: the dense layout holds forests on the 1 mm grid exactly, 10 bytes a node",
          "[codegen]") {
  const PoseModel m = snapped_model(on_dense_grid);
  FlattenOptions opts;
  opts.compact = true;
  const FlatPoseModel flat(m, opts);
  for (const auto& e : flat.entries()) {
    INFO(e.name << ": " << e.stats.not_compact << e.stats.not_dense);
    REQUIRE(e.forest->dense);
    CHECK(e.stats.dense);
    const FlatForestView v = e.forest->view();
    REQUIRE(v.dense());
    REQUIRE(v.validate());
    // Bytes a node: (12 a split + 8 a leaf) / 2 with one joint; (12 + 4) / 2 and the vote table
    // with more.
    const double per_node = static_cast<double>(e.forest->bytes()) / v.num_nodes;
    if (v.num_joints == 1)
      CHECK(per_node <= 10.01);
    else
      CHECK(per_node <= 8.01 + 8.0 * v.num_joints / 2.0 + 0.01);
    // The same forest: the dequantised one is the one flattened, node for node.
    const Forest dq = dequantised_forest(*e.forest);
    REQUIRE(dq.nodes.size() == v.num_nodes);
  }
  // Offsets all on a coarse grid (multiples of 16 mm here) take the smallest step that holds
  // them (1 mm), not the largest that divides them (16 mm: beyond the int8 range's 1000 mm).
  {
    Forest coarse = m.wrist;
    for (ForestNode& n : coarse.nodes)
      if (!n.is_leaf())
        for (int c = 0; c < 3; ++c) {
          n.delta1[c] = 16.f * std::nearbyint(n.delta1[c] / 16.f) + 0.0f;
          n.delta2[c] = 16.f * std::nearbyint(n.delta2[c] / 16.f) + 0.0f;
        }
    FlattenStats st;
    const FlatForest fc = flatten_forest(coarse.view(), "coarse", &st, opts);
    REQUIRE(fc.dense);
    CHECK(fc.offset_step == 1.f);
    REQUIRE(fc.view().validate());
    const Forest dq = dequantised_forest(fc);
    REQUIRE(dq.nodes.size() == coarse.nodes.size());
    for (std::size_t i = 0; i < dq.nodes.size(); ++i)
      if (!coarse.nodes[i].is_leaf())
        REQUIRE(std::memcmp(dq.nodes[i].delta2, coarse.nodes[i].delta2, 12) == 0);
  }
  // The 1 mm offsets on the flat forests of the bundled (1/64 mm) model stay 8-byte units.
  {
    FlattenStats st;
    const FlatForest old =
        flatten_forest(on_compact_grid(default_model().model().wrist).view(), "wrist", &st, opts);
    CHECK(old.compact);
    CHECK_FALSE(old.dense);
    CHECK(st.not_dense.find("+-127") != std::string::npos);
  }
  const AlignedVector<std::uint8_t> img = write_ptm(m, flat);
  Model rt;
  INFO(rt.error());
  REQUIRE(rt.load(img.data(), img.size()));
  const PoseComparison c = compare_pipelines(m.view(), rt.view(), 6, 31);
  CHECK(c.found >= 4);
  CHECK(c.within(0.f));
  // Every backend's leaves are the training layout's, on a frame's points.
  const auto frames = prepared_frames(2);
  std::size_t compared = 0;
  const FlatForestView fv = flat.entries()[0].forest->view();  // the wrist
  const ForestView tv = m.wrist.view();
  for (const PreparedFrame& f : frames) {
    const FeatureContext ctx = f.ctx();
    std::vector<Eigen::Vector3f> p;
    std::vector<Eigen::Matrix3f> R;
    f.wrist_points(5, p, R);
    const int n = static_cast<int>(p.size());
    std::vector<std::uint32_t> batch(static_cast<std::size_t>(n) * fv.num_trees);
    for (const Traversal how :
         {Traversal::kAuto, Traversal::kLanes, Traversal::kSimd4, Traversal::kSimdScalar}) {
      evaluate_batch(fv, ctx, p.data(), R.data(), 1, n, batch.data(), how);
      for (int i = 0; i < n; ++i)
        for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
          const std::uint32_t a = batch[static_cast<std::size_t>(i) * fv.num_trees + t];
          REQUIRE(a == fv.evaluate_tree(t, ctx, p[i], R[i]));
          const LeafVote va = fv.vote(a, 0), vb = tv.leaf(tv.evaluate_tree(t, ctx, p[i], R[i]))[0];
          REQUIRE(std::memcmp(&va, &vb, sizeof(LeafVote)) == 0);
          ++compared;
        }
    }
  }
  CHECK(compared > 1000);
  // The same image claiming schema version 2 or 4 is refused, naming what it needs.
  CHECK_THAT(error_as_version(img, 3, 2), Catch::Contains("needs version 3"));
  CHECK_THAT(error_as_version(img, 3, 4), Catch::Contains("not supported"));
  // A classification forest (every vote (0, 0, 0) or (100, 0, 0), as the gesture forest's): its
  // votes as one u16 each, the same votes, 2 bytes a vote instead of 8; hostile tables refused.
  {
    PoseModel mc = m;
    for (std::size_t j = 0; j < mc.mcp.leaves.size(); ++j) {
      LeafVote& lv = mc.mcp.leaves[j];
      lv.offset[0] = j % 3 == 0 ? kGestureUnit : 0.0f;
      lv.offset[1] = lv.offset[2] = 0.0f;
    }
    const FlatPoseModel fc(mc, opts);
    const FlatForest& cf = *fc.mcp();
    REQUIRE(cf.dense);
    REQUIRE(cf.class_votes.size() == cf.num_leaves() * 5);
    CHECK(cf.votes.empty());
    CHECK(cf.class_unit == kGestureUnit);
    CHECK(cf.bytes() * 2 < flat.mcp()->bytes());
    const FlatForestView cv = cf.view();
    REQUIRE(cv.validate());
    const Forest dq = dequantised_forest(cf);
    REQUIRE(dq.leaves.size() == cf.num_leaves() * 5);
    std::size_t ones = 0;
    for (const LeafVote& lv : dq.leaves) ones += lv.offset[0] == kGestureUnit ? 1 : 0;
    CHECK(ones > 0);
    CHECK(ones < dq.leaves.size());
    const AlignedVector<std::uint8_t> ic = write_ptm(mc, fc);
    Model rc;
    INFO(rc.error());
    REQUIRE(rc.load(ic.data(), ic.size()));
    REQUIRE(rc.view().mcp.flat->class_votes != nullptr);
    CHECK(compare_pipelines(mc.view(), rc.view(), 4, 33).within(0.f));
    FlatForestView bad = cv;
    bad.class_unit = 0.f;
    CHECK_THAT(bad.check(), Catch::Contains("class_unit"));
    bad = cv;
    bad.votes = flat.mcp()->votes.data();
    CHECK_THAT(bad.check(), Catch::Contains("two vote tables"));
  }
  // --no-dense: the same forests in 8-byte units, the same poses.
  FlattenOptions units = opts;
  units.dense = false;
  const FlatPoseModel flat_units(m, units);
  for (const auto& e : flat_units.entries()) CHECK(e.forest->compact);
  const AlignedVector<std::uint8_t> img_units = write_ptm(m, flat_units);
  CHECK(img_units.size() > img.size() + img.size() / 20);
  Model ru;
  REQUIRE(ru.load(img_units.data(), img_units.size()));
  CHECK(compare_pipelines(rt.view(), ru.view(), 4, 32).within(0.f));
}
