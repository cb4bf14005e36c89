// Scale normalisation (PoseModelView::scale_norm, FeatureContext::scale): the stages in units of
// the hand's scale, the hand-scale forest; the learned hand localisation (hand_class); and the
// model files that carry them.
#include <palmtree/codegen/flatten.h>
#include <palmtree/features.h>
#include <palmtree/model.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;
using namespace palmtree::codegen;

namespace {

// Hands of every size from 140 to 235 mm, in a narrow band of views (a tiny model learns them).
SynthConfig sized_views() {
  SynthConfig s;
  s.yaw_min = -30;
  s.yaw_max = 30;
  s.pitch_min = -10;
  s.pitch_max = 30;
  s.dist_min = 300;
  s.dist_max = 450;
  s.hand_length_min = 140;
  s.hand_length_max = 235;
  s.forearm_min = 20;  // forearms from a crop at the wrist to one leaving the image
  s.forearm_max = 400;
  return s;
}

// A tiny scale-normalised model with the learned hand localisation, trained once per process.
const LoadedPoseModel& scale_model() {
  static std::unique_ptr<LoadedPoseModel> m = [] {
    PoseTrainConfig c;
    c.forest.num_trees = 1;
    c.forest.max_depth = 8;
    c.forest.candidate_features = 40;
    c.forest.min_samples_leaf = 5;
    c.wrist_samples = 24;
    c.mcp_samples = 32;
    c.finger_samples = 12;
    c.threads = 2;
    c.seed = 5;
    c.feature = SplitFeatures::kDirection;
    c.scale_norm = true;
    c.hand_class = true;
    SynthGenerator gen(sized_views(), 21);
    FrameSource src{120, [&](std::size_t i) { return gen.render(i); }};
    return std::make_unique<LoadedPoseModel>(train_pose_model(c, src));
  }();
  return *m;
}

// A frame's hand points, normals and mask, and the same scene scaled by 2 about the camera
// centre: depths and points doubled, normals and pixels unchanged. A power of two keeps every
// product exact, so the scaled stages must give exactly twice the estimates.
struct ScaledPair {
  std::vector<float> depth, depth2, normals;
  std::vector<std::uint8_t> mask;
  std::vector<HandPoint> pts, pts2;
  Intrinsics K{};
  FeatureContext ctx(bool doubled) const {
    FeatureContext c = FeatureContext::full(DepthView{(doubled ? depth2 : depth).data(), K},
                                            normals.data(), mask.data());
    c.scale = doubled ? 2.f : 1.f;
    return c;
  }
};

ScaledPair scaled_pair(const PoseModelView& v, const Frame& f) {
  FramePrep prep;
  REQUIRE(prep.init(f.width(), f.height(), v));
  REQUIRE(prep.run(f.view()));
  ScaledPair s;
  s.K = f.K;
  const std::size_t px = static_cast<std::size_t>(f.width()) * f.height();
  s.depth.assign(f.depth.begin(), f.depth.end());
  s.depth2.resize(px);
  for (std::size_t i = 0; i < px; ++i) s.depth2[i] = 2.f * s.depth[i];
  s.normals.resize(3 * px);
  prep.copy_normals(s.normals.data(), px);
  s.mask.assign(prep.mask(), prep.mask() + px);
  s.pts.assign(prep.points(), prep.points() + prep.num_points());
  s.pts2 = s.pts;
  for (HandPoint& h : s.pts2) h.p *= 2.f;
  return s;
}

void check_doubled(const JointEstimate& a, const JointEstimate& b) {
  REQUIRE(a.valid == b.valid);
  if (!a.valid) return;
  CHECK((2.f * a.pos - b.pos).norm() <= 1e-4f * (1.f + a.pos.norm()));
  CHECK(std::abs(a.confidence - b.confidence) <= 1e-5f);
}

}  // namespace

TEST_CASE("scale normalisation: stages, hand-scale forest and model files", "[pipeline][scale]") {
  const LoadedPoseModel& model = scale_model();
  const PoseModel& m = model.model();
  const PoseModelView& v = model.view();
  REQUIRE(m.scale_norm);
  REQUIRE(m.scale.num_trees() == 1);
  REQUIRE(v.validate());

  SECTION("a scene twice as large about the camera gives exactly twice the estimates") {
    SynthGenerator gen(sized_views(), 77);
    int checked = 0;
    for (std::uint64_t i = 0; i < 4; ++i) {
      const Frame f = gen.render(i);
      const ScaledPair s = scaled_pair(v, f);
      StageScratch sc;
      sc.reserve(5, v.max_points() * 2, v.max_points());
      const int n = static_cast<int>(s.pts.size());
      JointEstimate w1, w2;
      run_wrist_stage(v.wrist, s.ctx(false), s.pts.data(), n, v.wrist_s, sc, &w1);
      run_wrist_stage(v.wrist, s.ctx(true), s.pts2.data(), n, v.wrist_s, sc, &w2);
      check_doubled(w1, w2);
      if (!w1.valid) continue;
      JointEstimate m1[5], m2[5];
      run_mcp_stage(v.mcp, s.ctx(false), s.pts.data(), n, w1.pos, v.mcp_s, sc, m1);
      run_mcp_stage(v.mcp, s.ctx(true), s.pts2.data(), n, w2.pos, v.mcp_s, sc, m2);
      for (int k = 0; k < 5; ++k) check_doubled(m1[k], m2[k]);
      const Eigen::Matrix3f R = Eigen::Matrix3f::Identity();
      JointEstimate p1, p2;
      run_shared_frame_stage(v.pip[1], s.ctx(false), s.pts.data(), n, m1[1].pos, R, v.pip_s, sc,
                             &p1);
      run_shared_frame_stage(v.pip[1], s.ctx(true), s.pts2.data(), n, m2[1].pos, R, v.pip_s, sc,
                             &p2);
      check_doubled(p1, p2);
      ++checked;
    }
    CHECK(checked >= 3);
  }

  SECTION("the hand-scale forest tells large hands from small ones") {
    // Frames of one seed, sorted by their hand's true length: the estimated scale of the
    // longest third is larger on average than that of the shortest third.
    SynthGenerator gen(sized_views(), 4040);
    std::vector<std::pair<float, float>> length_scale;
    FramePrep prep;
    REQUIRE(prep.init(320, 240, v));
    StageScratch sc;
    sc.reserve(5, v.max_points() * 2, v.max_points());
    for (std::uint64_t i = 0; i < 30; ++i) {
      const SynthSample smp = gen.sample(i);
      const Frame f = gen.render(smp);
      if (!prep.run(f.view())) continue;
      const float s = hand_scale(v, prep.context(f.view()), prep.points(), prep.num_points(), sc);
      CHECK(s >= kHandScaleMin);
      CHECK(s <= kHandScaleMax);
      length_scale.emplace_back(smp.shape.hand_length(), s);
    }
    REQUIRE(length_scale.size() >= 24);
    std::sort(length_scale.begin(), length_scale.end());
    const std::size_t third = length_scale.size() / 3;
    double small = 0, large = 0;
    for (std::size_t i = 0; i < third; ++i) {
      small += length_scale[i].second;
      large += length_scale[length_scale.size() - 1 - i].second;
    }
    CHECK(large / third > small / third + 0.05);
    // A model without scale normalisation reports 1.
    PoseModelView plain = v;
    plain.scale_norm = false;
    const Frame f = gen.render(std::uint64_t{0});
    REQUIRE(prep.run(f.view()));
    CHECK(hand_scale(plain, prep.context(f.view()), prep.points(), prep.num_points(), sc) == 1.f);
  }

  SECTION("the learned hand localisation scores hands above forearms and refuses an arm") {
    REQUIRE(v.has_hand_class());
    REQUIRE(v.hand_class.only_kind(FeatureKind::kDepthDifference));
    // Over frames of the family: the classifier's score of the true hand pixels against that
    // of the true forearm pixels.
    SynthGenerator gen(sized_views(), 606);
    FramePrep prep;
    REQUIRE(prep.init(320, 240, v));
    double hand_sum = 0, arm_sum = 0;
    int frames = 0;
    for (std::uint64_t i = 0; i < 20; ++i) {
      const Frame f = gen.render(i);
      std::vector<std::uint8_t> hand(f.depth.size(), 0), arm(f.depth.size(), 0);
      SegmentResult hs, as;
      hs.found = as.found = true;
      hs.u_min = as.u_min = hs.v_min = as.v_min = 0;
      hs.u_max = as.u_max = f.width() - 1;
      hs.v_max = as.v_max = f.height() - 1;
      for (std::size_t p = 0; p < hand.size(); ++p) {
        if (!(f.depth[p] > 0.f)) continue;
        hand[p] = part::is_hand(f.labels[p]);
        arm[p] = f.labels[p] == part::kForearm;
        hs.pixels += hand[p];
        as.pixels += arm[p];
      }
      if (hs.pixels < 50 || as.pixels < 50) continue;
      // The axis toward the hand end, as the segmentation's for the right end.
      const Eigen::Vector3f axis = (f.joints[kMiddleMcp] - f.joints[kWrist]).normalized();
      const float sh = prep.score_hand(f.view(), hand.data(), hs, axis);
      const float sa = prep.score_hand(f.view(), arm.data(), as, axis);
      REQUIRE(sh >= 0.f);
      REQUIRE(sa >= 0.f);
      hand_sum += sh;
      arm_sum += sa;
      ++frames;
    }
    REQUIRE(frames >= 8);
    UNSCOPED_INFO("hand " << hand_sum / frames << " arm " << arm_sum / frames);
    CHECK(hand_sum / frames > arm_sum / frames + 0.2);

    // Arms without their hand (the hand's pixels removed, as if it were hidden or out of
    // view): mostly no hand with the forest, where the arm-end rule alone segments every one.
    int refused = 0, arms = 0;
    double arm_score = 0;
    PoseModelView off = v;
    off.hand_check.enabled = false;
    FramePrep plain;
    REQUIRE(plain.init(320, 240, off));
    for (std::uint64_t i = 0; i < 12; ++i) {
      Frame f = gen.render(100 + i);
      int forearm = 0;
      for (std::size_t p = 0; p < f.depth.size(); ++p) {
        forearm += f.labels[p] == part::kForearm;
        if (part::is_hand(f.labels[p])) f.depth[p] = 0.f;
      }
      if (forearm < 300 || !plain.run(f.view())) continue;
      ++arms;
      const bool found = prep.run(f.view());
      CHECK(found != prep.no_hand());
      refused += prep.no_hand() ? 1 : 0;
      arm_score += prep.hand_score();
    }
    REQUIRE(arms >= 5);
    // And the hands themselves stay found: the frames with their hands.
    int found = 0;
    double hand_score = 0;
    for (std::uint64_t i = 0; i < 12; ++i) {
      found += prep.run(gen.render(100 + i).view()) ? 1 : 0;
      hand_score += prep.hand_score();
    }
    UNSCOPED_INFO("refused " << refused << " of " << arms << ", arm score " << arm_score / arms
                             << ", hand score " << hand_score / 12);
    // A tiny forest (depth 8, 120 frames): its scores part (the bundled model refuses most
    // such arms: test_real_frames.cpp).
    CHECK(arm_score / arms < hand_score / 12 - 0.15);
    CHECK(found >= 10);

    // In-plane rotations do not change the scores: the classifier's frame turns with the blob's
    // axis (the MSRA camera's principal point is the image centre, so a 180 degree turn of the
    // image is one of the scene about the camera axis).
    double diff = 0;
    int turned = 0;
    for (std::uint64_t i = 0; i < 8; ++i) {
      const Frame f = gen.render(200 + i);
      if (!prep.run(f.view())) continue;
      const float s0 = prep.hand_score();
      const Frame g = rotate_frame_90(f, 2);
      if (!prep.run(g.view())) continue;
      diff += std::abs(prep.hand_score() - s0);
      ++turned;
    }
    REQUIRE(turned >= 5);
    CHECK(diff / turned < 0.05);

    // A split that reads normals makes the view and the .ptm invalid.
    PoseModel bad = PoseModel::deserialize(m.serialize().data(), m.serialize().size(), "mem");
    for (ForestNode& n : bad.hand_class.nodes)
      if (!n.is_leaf()) {
        n.kind = static_cast<std::uint8_t>(FeatureKind::kNormalDirection);
        break;
      }
    CHECK_FALSE(bad.view().validate());
  }

  SECTION("the .ptpm and .ptm files keep it, and a model without it keeps its old bytes") {
    const std::vector<std::uint8_t> bytes = m.serialize();
    std::uint32_t version = 0;
    std::memcpy(&version, bytes.data() + 4, 4);
    CHECK(version == 4);
    const PoseModel back = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
    CHECK(back.scale_norm);
    CHECK(back.scale.serialize() == m.scale.serialize());
    CHECK(back.hand_class.serialize() == m.hand_class.serialize());
    // Either alone is version 4 too.
    {
      PoseModel only_class = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
      only_class.scale_norm = false;
      only_class.scale = Forest{};
      const auto b = only_class.serialize();
      const PoseModel r = PoseModel::deserialize(b.data(), b.size(), "mem");
      CHECK_FALSE(r.scale_norm);
      CHECK(r.hand_class.serialize() == m.hand_class.serialize());
    }
    // Without both: version 3, and no extra forest.
    PoseModel plain = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
    plain.scale_norm = false;
    plain.scale = Forest{};
    plain.hand_class = Forest{};
    const std::vector<std::uint8_t> plain_bytes = plain.serialize();
    std::memcpy(&version, plain_bytes.data() + 4, 4);
    CHECK(version == 3);
    CHECK(plain_bytes.size() < bytes.size());
    // The view needs the forest when scale_norm is on, and refuses it when off.
    PoseModelView missing = v;
    missing.scale = StageForest{};
    CHECK_FALSE(missing.validate());
    PoseModelView stray = v;
    stray.scale_norm = false;
    CHECK_FALSE(stray.validate());
    PoseModelView wrong = v;
    wrong.scale = wrong.mcp;  // 5 joints where the stage needs 1
    CHECK_FALSE(wrong.validate());

    // The runtime file: the same poses as the trained model.
    const FlatPoseModel flat(m);
    const AlignedVector<std::uint8_t> ptm = write_ptm(m, flat, Intrinsics::msra());
    Model rt;
    REQUIRE(rt.load(ptm.data(), ptm.size()));
    REQUIRE(rt.view().scale_norm);
    REQUIRE_FALSE(rt.view().scale.empty());
    REQUIRE(rt.view().has_hand_class());
    PosePipeline a, b;
    REQUIRE(a.init(v, 320, 240));
    REQUIRE(b.init(rt.view(), 320, 240));
    SynthGenerator gen(sized_views(), 31);
    int frames = 0;
    for (std::uint64_t i = 0; i < 4; ++i) {
      const Frame f = gen.render(i);
      const PoseResult ra = a.estimate(f.view()), rb = b.estimate(f.view());
      REQUIRE(ra.found == rb.found);
      if (!ra.found) continue;
      ++frames;
      for (int j = 0; j < kNumJoints; ++j) CHECK((ra.joints[j] - rb.joints[j]).norm() < 1e-3f);
    }
    CHECK(frames >= 3);
  }
}
