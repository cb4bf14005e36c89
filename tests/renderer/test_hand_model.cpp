// Hand model: shapes, limits, kinematics, gestures.
#include <palmtree/train/hand_model.h>
#include <catch2/catch.hpp>

#include <set>
#include <string>

using namespace palmtree;
using namespace palmtree::train;

namespace {

float bone_length(const Joints& j, int child) { return (j[child] - j[kJointParent[child]]).norm(); }

}  // namespace

TEST_CASE("sampled shapes are adult-sized and differ", "[renderer][shape]") {
  Rng rng(1234);
  float lo = 1e9f, hi = 0.0f;
  std::set<float> lengths;
  for (int i = 0; i < 500; ++i) {
    const HandShape s = sample_shape(rng);
    const float L = s.hand_length();
    CHECK(L >= 165.0f - 1e-2f);
    CHECK(L <= 205.0f + 1e-2f);
    lo = std::min(lo, L);
    hi = std::max(hi, L);
    lengths.insert(L);
    // Palm breadth at the knuckles (outer surfaces) of a plausible adult hand.
    const float breadth =
        (s.palm_centre[0].x() + s.palm_radius[0]) - (s.palm_centre[1].x() - s.palm_radius[1]);
    CHECK(breadth > 60.0f);
    CHECK(breadth < 110.0f);
    for (const auto& f : s.fingers)
      for (float r : f.radius) CHECK((r > 3.0f && r < 20.0f));
  }
  CHECK(hi - lo > 25.0f);  // the population is spread, not one hand
  CHECK(lengths.size() > 450);
  CHECK(default_shape().hand_length() == Approx(189.0f));
}

TEST_CASE("hand-local frame: wrist at origin, +y to the middle MCP, thumb on +x",
          "[renderer][fk]") {
  const HandShape s = default_shape();
  Rng rng(5);
  for (int i = 0; i < 50; ++i) {
    const HandPose p = sample_pose(rng);
    const Joints j = joints_local(s, p);
    CHECK(j[kWrist].norm() == 0.0f);
    const Eigen::Vector3f y = j[kMiddleMcp].normalized();
    CHECK(y.y() == Approx(1.0f).margin(1e-6));
    CHECK(j[kThumbMcp].x() > 0.0f);   // CMC on the radial side
    CHECK(j[kLittleMcp].x() < 0.0f);  // little finger on the ulnar side
  }
  // Flat hand: fingertips beyond the MCPs along +y; flexed fingers bend toward +z (palmar).
  HandPose flat;
  Joints j = joints_local(s, flat);
  for (int f = 0; f < 4; ++f) CHECK(j[finger_joint(f, 3)].y() > j[finger_joint(f, 0)].y() + 60.0f);
  HandPose bent;
  bent.finger[kIndex] = {0.0f, 60.0f, 0.0f, 0.0f};
  j = joints_local(s, bent);
  CHECK(j[kIndexTip].z() > j[kIndexMcp].z() + 40.0f);
  // Abduction > 0 spreads index toward +x and little toward -x.
  HandPose spread;
  spread.finger[kIndex][0] = 20.0f;
  spread.finger[kLittle][0] = 20.0f;
  const Joints js = joints_local(s, spread), j0 = joints_local(s, flat);
  CHECK(js[kIndexTip].x() > j0[kIndexTip].x() + 10.0f);
  CHECK(js[kLittleTip].x() < j0[kLittleTip].x() - 10.0f);
}

TEST_CASE("bone lengths are constant across poses of one shape", "[renderer][fk]") {
  Rng rng(99);
  for (int k = 0; k < 5; ++k) {
    const HandShape s = sample_shape(rng);
    const Joints rest = joints_local(s, HandPose{});
    for (int i = 0; i < 40; ++i) {
      HandPose p = sample_pose(rng);
      if (i % 2) p = gesture_pose(static_cast<Gesture>(i % kNumGestures), s, &rng);
      const Joints j = joints_local(s, p);
      for (int c = 1; c < kNumJoints; ++c)
        CHECK(bone_length(j, c) == Approx(bone_length(rest, c)).margin(1e-3));
      for (int f = 0; f < kNumFingers; ++f)
        for (int b = 0; b < 3; ++b)
          CHECK(bone_length(j, finger_joint(f, b + 1)) ==
                Approx(s.fingers[f].length[b]).margin(1e-3));
    }
  }
}

TEST_CASE("random poses and gestures respect the joint limits", "[renderer][limits]") {
  const JointLimits& L = joint_limits();
  Rng rng(7);
  int curled = 0, open = 0;
  for (int i = 0; i < 2000; ++i) {
    const HandPose p = sample_pose(rng);
    REQUIRE(within_limits(p));
    for (int f = 0; f < 4; ++f) {
      CHECK(std::fabs(p.finger[f][3] - L.dip_ratio * p.finger[f][2]) <= L.dip_slack + 1e-3f);
      curled += p.finger[f][2] > 80.0f;
      open += p.finger[f][2] < 10.0f;
    }
  }
  // Continuous and varied: both extremes occur often.
  CHECK(curled > 800);
  CHECK(open > 800);
  const HandShape s = default_shape();
  for (int g = 0; g < kNumGestures; ++g) {
    CHECK(within_limits(gesture_pose(static_cast<Gesture>(g), s)));
    CHECK(within_limits(gesture_pose(static_cast<Gesture>(g), s, &rng)));
  }
  // clamp_to_limits projects far-out poses inside.
  HandPose wild;
  for (auto& f : wild.finger)
    for (auto& a : f) a = 500.0f;
  wild.wrist_flex = -400.0f;
  CHECK_FALSE(within_limits(wild));
  const HandPose c = clamp_to_limits(wild);
  CHECK(within_limits(c));
  CHECK(c.finger[kIndex][1] == L.mcp.hi);
  CHECK(c.finger[kIndex][2] == L.pip.hi);
  CHECK(c.wrist_flex == L.wrist_flex.lo);
}

TEST_CASE("gesture presets: 17 MSRA names, contacts solved", "[renderer][gestures]") {
  std::set<std::string> names;
  for (int g = 0; g < kNumGestures; ++g)
    names.insert(std::string(gesture_name(static_cast<Gesture>(g))));
  CHECK(names.size() == 17);
  for (const char* n : {"1", "5", "9", "I", "IP", "L", "MP", "RP", "T", "TIP", "Y"})
    CHECK(names.count(n));
  Rng rng(3);
  for (int k = 0; k < 10; ++k) {
    const HandShape s = sample_shape(rng);
    // Thumb tip meets the named fingertip.
    const std::pair<Gesture, int> touches[] = {{Gesture::k6, kLittle}, {Gesture::k7, kRing},
                                               {Gesture::k8, kMiddle}, {Gesture::k9, kIndex},
                                               {Gesture::kIP, kIndex}, {Gesture::kMP, kMiddle},
                                               {Gesture::kRP, kRing},  {Gesture::kTIP, kIndex}};
    for (auto [g, f] : touches) {
      const Joints j = joints_local(s, gesture_pose(g, s));
      CHECK((j[kThumbTip] - j[finger_joint(f, 3)]).norm() < 22.0f);
    }
    // Open hand: all tips far apart from the thumb tip; fist "T": fingertips near the palm.
    const Joints five = joints_local(s, gesture_pose(Gesture::k5, s));
    for (int f = 0; f < 4; ++f) CHECK((five[kThumbTip] - five[finger_joint(f, 3)]).norm() > 40.0f);
    const Joints t = joints_local(s, gesture_pose(Gesture::kT, s));
    for (int f = 0; f < 4; ++f) CHECK(t[finger_joint(f, 3)].y() < t[finger_joint(f, 0)].y());
  }
}

TEST_CASE("poses interpolate linearly", "[renderer][fk]") {
  Rng rng(11);
  const HandPose a = sample_pose(rng), b = sample_pose(rng);
  const HandPose m = lerp(a, b, 0.5f);
  CHECK(m.finger[kRing][2] == Approx(0.5f * (a.finger[kRing][2] + b.finger[kRing][2])));
  CHECK(lerp(a, b, 0.0f).finger[kThumb][1] == a.finger[kThumb][1]);
  CHECK(lerp(a, b, 1.0f).wrist_flex == Approx(b.wrist_flex));
  // Small steps move the joints a little (continuity of the kinematics).
  const HandShape s = default_shape();
  Joints prev = joints_local(s, a);
  for (int i = 1; i <= 50; ++i) {
    const Joints j = joints_local(s, lerp(a, b, i / 50.0f));
    for (int k = 0; k < kNumJoints; ++k) CHECK((j[k] - prev[k]).norm() < 12.0f);
    prev = j;
  }
}

TEST_CASE("rng is deterministic and roughly normal", "[renderer][rng]") {
  Rng a(42, 3), b(42, 3), c(42, 4);
  bool differs = false;
  for (int i = 0; i < 100; ++i) {
    const std::uint64_t x = a.next();
    CHECK(x == b.next());
    differs |= x != c.next();
  }
  CHECK(differs);
  double s = 0, s2 = 0;
  const int n = 20000;
  for (int i = 0; i < n; ++i) {
    const double x = a.normal();
    s += x;
    s2 += x * x;
  }
  CHECK(std::fabs(s / n) < 0.05);
  CHECK(s2 / n == Approx(1.0).epsilon(0.05));
}
