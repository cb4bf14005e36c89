// The finger stages' free-space check (FingerCheck): the violation measure of a bone against a
// depth frame, the mode of the votes that keep it in view, and the pipeline's use of it.
#include <palmtree/features.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

constexpr int kW = 160, kH = 120;

// A frame: a wall at `wall` mm over the left half of the image (u < kW / 2), nothing (depth 0)
// on the right half; the mask marks the hand pixels (none unless set).
struct WallScene {
  Intrinsics K{120.f, 120.f, 80.f, 60.f, kW, kH};
  std::vector<float> depth = std::vector<float>(kW * kH, 0.f);
  std::vector<std::uint8_t> mask = std::vector<std::uint8_t>(kW * kH, 0);
  explicit WallScene(float wall) {
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW / 2; ++u) depth[static_cast<std::size_t>(v) * kW + u] = wall;
  }
  FeatureContext ctx() const {
    return FeatureContext::full(DepthView{depth.data(), K}, nullptr, mask.data());
  }
  // The camera-frame point at pixel (u, v) and depth z.
  Eigen::Vector3f at(float u, float v, float z) const { return K.backproject(u, v, z); }
};

}  // namespace

TEST_CASE("finger check: a bone in front of the surface the camera sees violates free space",
          "[pipeline][finger_check]") {
  const WallScene s(500.f);
  const FeatureContext ctx = s.ctx();
  FingerCheck fc;
  fc.radius_mm = 4.f;  // 1 px at 500 mm: the samples' own pixels decide here
  // On the wall, 10 mm in front of it (within tolerance) and behind it (hidden): consistent.
  CHECK(free_space_violation(ctx, s.at(20, 60, 500), s.at(40, 60, 500), fc) == 0.f);
  CHECK(free_space_violation(ctx, s.at(20, 60, 490), s.at(40, 60, 490), fc) == 0.f);
  CHECK(free_space_violation(ctx, s.at(20, 60, 600), s.at(40, 60, 640), fc) == 0.f);
  // 50 mm in front of the wall: the camera would see the bone, not the wall behind it. Each of
  // the samples (the parent end excluded) is beyond tolerance by 50 - 15 = 35 mm.
  const float v = free_space_violation(ctx, s.at(20, 60, 450), s.at(40, 60, 450), fc);
  CHECK(v == Approx(fc.samples_per_bone * (50.f - fc.tolerance_mm)).epsilon(1e-3));
  // Over the empty half (no depth, not hand): nothing is there, so every sample violates, clipped.
  CHECK(free_space_violation(ctx, s.at(100, 60, 450), s.at(120, 60, 450), fc) ==
        Approx(fc.samples_per_bone * fc.cap_mm));
  // Half over the wall, half over the empty side: only the samples over empty space count.
  const float half = free_space_violation(ctx, s.at(60, 60, 500), s.at(100, 60, 500), fc);
  CHECK(half > 0.f);
  CHECK(half < fc.samples_per_bone * fc.cap_mm);
  // Samples off the image or behind the camera are skipped; non-finite input gives 0.
  CHECK(free_space_violation(ctx, s.at(20, 60, 450), s.at(-400, 60, 450), fc) <
        fc.samples_per_bone * (50.f - fc.tolerance_mm));
  CHECK(free_space_violation(ctx, Eigen::Vector3f(0, 0, -100), Eigen::Vector3f(0, 0, -50), fc) ==
        0.f);
  CHECK(free_space_violation(ctx, Eigen::Vector3f(0, 0, NAN), Eigen::Vector3f(0, 0, NAN), fc) ==
        0.f);
  // Without depth in the context nothing is known.
  FeatureContext no_depth = ctx;
  no_depth.depth = nullptr;
  CHECK(free_space_violation(no_depth, s.at(100, 60, 450), s.at(120, 60, 450), fc) == 0.f);
}

TEST_CASE("finger check: missing depth on the hand is unknown, and the radius finds a finger",
          "[pipeline][finger_check]") {
  WallScene s(500.f);
  FingerCheck fc;
  fc.radius_mm = 4.f;
  // A hole of missing depth on the hand (mask set, depth 0) in the empty half: no violation.
  for (int v = 50; v <= 70; ++v)
    for (int u = 90; u <= 130; ++u) s.mask[static_cast<std::size_t>(v) * kW + u] = 1;
  CHECK(free_space_violation(s.ctx(), s.at(100, 60, 450), s.at(120, 60, 450), fc) == 0.f);
  // A thin finger (1 px wide column at u = 100, 450 mm) in the empty half: a bone along it
  // whose pixels miss the column by 2 px is still seen against it with a radius of 2 px or more.
  WallScene t(500.f);
  for (int v = 0; v < kH; ++v) t.depth[static_cast<std::size_t>(v) * kW + 100] = 450.f;
  FingerCheck wide;
  wide.radius_mm = 2.f * 450.f / t.K.fx;  // 2 px at 450 mm
  CHECK(free_space_violation(t.ctx(), t.at(98, 40, 450), t.at(98, 80, 450), wide) == 0.f);
  CHECK(free_space_violation(t.ctx(), t.at(98, 40, 450), t.at(98, 80, 450), fc) > 0.f);
}

TEST_CASE("finger check: the estimate moves to the mode of the votes that stay in view",
          "[pipeline][finger_check]") {
  const WallScene s(500.f);
  const FeatureContext ctx = s.ctx();
  FingerCheck fc;
  fc.radius_mm = 4.f;
  const Eigen::Vector3f parent = s.at(60, 60, 500);
  // Two clusters of votes: 12 heavy ones in free space (over the empty half), 6 light ones on
  // the wall. The stage's own mode is the heavy cluster.
  std::vector<Vote> storage;
  const Eigen::Vector3f bad = s.at(110, 60, 500), good = s.at(30, 60, 505);
  for (int i = 0; i < 12; ++i)
    storage.push_back({bad + Eigen::Vector3f(0.3f * static_cast<float>(i % 3), 0, 0), 2.f});
  for (int i = 0; i < 6; ++i)
    storage.push_back({good + Eigen::Vector3f(0, 0.3f * static_cast<float>(i % 2), 0), 1.f});
  storage.push_back({good, NAN});  // ignored
  VoteBuffer votes(storage.data(), static_cast<int>(storage.size()));
  votes.count = static_cast<int>(storage.size());
  const StageSettings st{64, 8.f, 22.f};
  JointEstimate est;
  est.pos = bad;
  est.confidence = 0.8f;
  est.valid = true;
  REQUIRE(free_space_violation(ctx, parent, est.pos, fc) > 0.f);
  CHECK(keep_in_view(ctx, parent, votes, st, fc, est));
  CHECK((est.pos - good).norm() < 1.f);
  CHECK(est.confidence == Approx(6.f / 30.f).epsilon(0.05));  // its support over all the weight
  CHECK(free_space_violation(ctx, parent, est.pos, fc) == 0.f);

  // An estimate in view, a disabled check or an invalid estimate: unchanged.
  JointEstimate in_view = est;
  CHECK_FALSE(keep_in_view(ctx, parent, votes, st, fc, in_view));
  CHECK(in_view.pos == est.pos);
  FingerCheck off = fc;
  off.enabled = false;
  JointEstimate e2;
  e2.pos = bad;
  e2.valid = true;
  CHECK_FALSE(keep_in_view(ctx, parent, votes, st, off, e2));
  CHECK(e2.pos == bad);
  e2.valid = false;
  CHECK_FALSE(keep_in_view(ctx, parent, votes, st, fc, e2));
  // No vote in view: the estimate is kept.
  std::vector<Vote> all_bad(8, Vote{bad, 1.f});
  VoteBuffer only_bad(all_bad.data(), 8);
  only_bad.count = 8;
  JointEstimate e3;
  e3.pos = bad;
  e3.valid = true;
  e3.confidence = 0.5f;
  CHECK_FALSE(keep_in_view(ctx, parent, only_bad, st, fc, e3));
  CHECK(e3.pos == bad);
  CHECK(e3.confidence == 0.5f);
}

TEST_CASE("finger check: on the bundled model it changes finger joints only, and says so",
          "[pipeline][finger_check]") {
  // Three pipelines on the same frames: the whole check (all), the free-space check alone
  // (free), none (off). One chain each: the palm is then shared.
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  PoseModelView all = model.view(), free = model.view(), off = model.view();
  all.wrist_retry.enabled = free.wrist_retry.enabled = off.wrist_retry.enabled = false;
  free.finger_check.second_pip = false;
  off.finger_check.enabled = false;
  PosePipeline p_all, p_free, p_off;
  REQUIRE(p_all.init(all, 320, 240));
  REQUIRE(p_free.init(free, 320, 240));
  REQUIRE(p_off.init(off, 320, 240));
  SynthGenerator gen(SynthConfig{}, 1000);
#ifdef PALMTREE_EMULATED  // under qemu 16: on the host 1 frame moves (33), 3 fingers switch (41
                          // two, 46)
  const int first = 31, frames = 16;
#else
  const int first = 0, frames = 60;  // 5 frames move, 13 fingers switch
#endif
  auto same = [](const Eigen::Vector3f& x, const Eigen::Vector3f& y) {
    return std::memcmp(&x, &y, sizeof x) == 0;
  };
  int moved_frames = 0, switched = 0;
  for (int i = first; i < first + frames; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult a = p_all.estimate(f.view()), c = p_free.estimate(f.view()),
                     b = p_off.estimate(f.view());
    REQUIRE(a.found == b.found);
    REQUIRE(c.found == b.found);
    if (!a.found) continue;
    // Never a palm joint.
    for (int j = 0; j < kNumJoints; ++j) {
      if (j != 0 && (j - 1) % 4 != 0) continue;
      CHECK(same(a.joints[j], b.joints[j]));
      CHECK(same(c.joints[j], b.joints[j]));
    }
    // The free-space check: joints moved only when its count is positive, none with it off.
    bool moved = false;
    for (int j = 0; j < kNumJoints; ++j) moved = moved || !same(c.joints[j], b.joints[j]);
    moved_frames += moved;
    CHECK(b.finger_moves + b.finger_switches == 0);
    CHECK(c.finger_switches == 0);
    CHECK((c.finger_moves > 0) == moved);
    CHECK(c.finger_moves <= 15);
    // The second PIP hypothesis: only the fingers it switched differ from the free-space check
    // alone, all three of their joints replaced.
    int fingers_changed = 0;
    for (int k = 0; k < kNumFingers; ++k) {
      bool changed = false;
      for (int l = 1; l <= 3; ++l)
        changed = changed || !same(a.joints[finger_joint(k, l)], c.joints[finger_joint(k, l)]);
      fingers_changed += changed;
    }
    CHECK(fingers_changed == a.finger_switches);
    switched += a.finger_switches;
  }
  INFO("frames moved " << moved_frames << ", fingers switched " << switched);
  // Some frames have a finger in free space or a better second chain, most do not.
  CHECK(moved_frames > 0);
  CHECK(moved_frames < frames / 2);
  CHECK(switched > 0);
  CHECK(switched < frames);
}

TEST_CASE("finger check: the second mode of a stage's votes", "[pipeline][finger_check]") {
  std::vector<Vote> storage(64);
  VoteBuffer votes(storage.data(), static_cast<int>(storage.size()));
  const Eigen::Vector3f a(0.f, 0.f, 500.f), b(40.f, 0.f, 500.f);
  for (int i = 0; i < 20; ++i) votes.push(a + Eigen::Vector3f(0.1f * i, 0.f, 0.f), 1.f);
  for (int i = 0; i < 10; ++i) votes.push(b + Eigen::Vector3f(0.f, 0.1f * i, 0.f), 1.f);
  votes.push(Eigen::Vector3f(200.f, 0.f, 500.f), 0.f);  // weightless: ignored
  const JointEstimate second = second_mode(votes, a, 5.f, 20.f);
  REQUIRE(second.valid);
  CHECK((second.pos - b).norm() < 1.f);
  // Its confidence: its support over the weight of all the votes (the first mode's as well).
  CHECK(second.confidence == Approx(10.f / 30.f).epsilon(0.05));
  // A minimum support above the far votes' share (10 of 30) leaves it invalid; below, the same.
  votes.clear();
  for (int i = 0; i < 20; ++i) votes.push(a + Eigen::Vector3f(0.1f * i, 0.f, 0.f), 1.f);
  for (int i = 0; i < 10; ++i) votes.push(b + Eigen::Vector3f(0.f, 0.1f * i, 0.f), 1.f);
  std::vector<Vote> copy(storage);
  VoteBuffer again(copy.data(), votes.capacity);
  again.count = votes.count;
  CHECK_FALSE(second_mode(votes, a, 5.f, 20.f, 0.4f).valid);
  const JointEstimate low = second_mode(again, a, 5.f, 20.f, 0.3f);
  REQUIRE(low.valid);
  CHECK((low.pos - second.pos).norm() < 1e-4f);
  // Nothing beyond the separation: invalid.
  votes.clear();
  for (int i = 0; i < 20; ++i) votes.push(a + Eigen::Vector3f(0.1f * i, 0.f, 0.f), 1.f);
  CHECK_FALSE(second_mode(votes, a, 5.f, 20.f).valid);
  // The wrist's alternative is the same mode, with the separation in bandwidths.
  votes.clear();
  for (int i = 0; i < 20; ++i) votes.push(a + Eigen::Vector3f(0.1f * i, 0.f, 0.f), 1.f);
  for (int i = 0; i < 10; ++i) votes.push(b + Eigen::Vector3f(0.f, 0.1f * i, 0.f), 1.f);
  StageSettings s;
  s.bandwidth_mm = 5.f;
  const JointEstimate w = alternative_wrist(votes, a, s, 4.f);
  REQUIRE(w.valid);
  CHECK((w.pos - second.pos).norm() < 1e-4f);
}

TEST_CASE("finger check: a finger chain that lies on the hand's points explains them",
          "[pipeline][finger_check]") {
  // A palm (wrist at the origin, MCPs 80 mm up the y axis) and a finger's points running on up
  // the y axis from the middle MCP, 90 mm long, at 500 mm.
  PalmPose palm;
  palm.wrist = Eigen::Vector3f(0.f, 0.f, 500.f);
  for (int k = 0; k < kNumFingers; ++k)
    palm.mcp[k] = Eigen::Vector3f(-30.f + 15.f * static_cast<float>(k), 80.f, 500.f);
  const Eigen::Vector3f mcp = palm.mcp[2];
  std::vector<HandPoint> pts;
  auto add = [&](const Eigen::Vector3f& p) {
    HandPoint h{};
    h.p = p;
    h.n = Eigen::Vector3f(0.f, 0.f, -1.f);
    pts.push_back(h);
  };
  for (int i = 1; i <= 90; ++i) add(mcp + Eigen::Vector3f(0.f, static_cast<float>(i), 0.f));
  // As many points on the palm: no chain explains those.
  for (int i = 0; i < 90; ++i)
    add(palm.wrist + (mcp - palm.wrist) * (static_cast<float>(i) / 90.f));
  const FeatureContext none{};  // no depth: no free-space violation
  FingerCheck fc;
  const Eigen::Vector3f along[3] = {mcp + Eigen::Vector3f(0.f, 40.f, 0.f),
                                    mcp + Eigen::Vector3f(0.f, 65.f, 0.f),
                                    mcp + Eigen::Vector3f(0.f, 90.f, 0.f)};
  // Curled toward the camera: only the points near its first bone's root.
  const Eigen::Vector3f curled[3] = {mcp + Eigen::Vector3f(0.f, 30.f, -25.f),
                                     mcp + Eigen::Vector3f(0.f, 15.f, -50.f),
                                     mcp + Eigen::Vector3f(0.f, -5.f, -55.f)};
  const int n = static_cast<int>(pts.size());
  const float on = finger_explained(none, pts.data(), n, palm, mcp, along, fc);
  const float off = finger_explained(none, pts.data(), n, palm, mcp, curled, fc);
  // The finger's points beyond the palm's radius (90 - 12 of them) over all 180.
  CHECK(on == Approx(78.f / 180.f).epsilon(0.03));
  CHECK(off < 0.15f);
  CHECK(on > off + fc.second_margin);
  // A sample of the points gives about the same fraction.
  fc.explain_points = 45;
  CHECK(finger_explained(none, pts.data(), n, palm, mcp, along, fc) == Approx(on).margin(0.05));
  CHECK(finger_explained(none, pts.data(), 0, palm, mcp, along, fc) == 0.f);
  // Another finger (index 0) already lying on those points: with the pose, the chain of finger
  // 2 explains none of them; finger 2's own joints in the pose are not counted against it.
  fc.explain_points = FingerCheck{}.explain_points;
  Joints pose{};
  for (auto& q : pose) q = Eigen::Vector3f(500.f, 500.f, 500.f);  // far from everything
  pose[finger_joint(0, 0)] = mcp;
  for (int l = 0; l < 3; ++l) pose[finger_joint(0, l + 1)] = along[l];
  CHECK(finger_explained(none, pts.data(), n, palm, mcp, along, fc, &pose, 2) == 0.f);
  for (int l = 0; l < 3; ++l) pose[finger_joint(2, l + 1)] = along[l];
  pose[finger_joint(2, 0)] = mcp;
  CHECK(finger_explained(none, pts.data(), n, palm, mcp, along, fc, &pose, 0) == 0.f);
  for (auto& q : pose) q = Eigen::Vector3f(500.f, 500.f, 500.f);
  for (int l = 0; l < 3; ++l) pose[finger_joint(2, l + 1)] = along[l];
  CHECK(finger_explained(none, pts.data(), n, palm, mcp, along, fc, &pose, 2) == Approx(on));
}

TEST_CASE("finger check: the chain in front of the wall pays for its free-space violation",
          "[pipeline][finger_check]") {
  const WallScene s(500.f);
  const FeatureContext ctx = s.ctx();
  PalmPose palm;
  palm.wrist = s.at(20, 100, 500);
  for (int k = 0; k < kNumFingers; ++k) palm.mcp[k] = s.at(20, 80, 500);
  const Eigen::Vector3f mcp = palm.mcp[0];
  FingerCheck fc;
  const Eigen::Vector3f on_wall[3] = {s.at(20, 60, 500), s.at(20, 45, 500), s.at(20, 30, 500)};
  const Eigen::Vector3f in_front[3] = {s.at(20, 60, 420), s.at(20, 45, 420), s.at(20, 30, 420)};
  HandPoint h{};
  h.p = s.at(20, 10, 500);  // explained by neither
  const float a = finger_explained(ctx, &h, 1, palm, mcp, on_wall, fc);
  const float b = finger_explained(ctx, &h, 1, palm, mcp, in_front, fc);
  CHECK(a == 0.f);
  const float v = free_space_violation(ctx, mcp, in_front[0], fc) +
                  free_space_violation(ctx, in_front[0], in_front[1], fc) +
                  free_space_violation(ctx, in_front[1], in_front[2], fc);
  REQUIRE(v > 0.f);
  CHECK(b == Approx(-fc.violation_weight * v));
}
