// The second wrist hypothesis (WristRetry): the alternative mode of the wrist votes, the retry
// rule, and the pipeline's use of it on the bundled model.
#include <palmtree/pipeline.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

// n votes spread over a small ball (radius ~4 mm) around c, weight w each.
void cluster(std::vector<Vote>& v, const Eigen::Vector3f& c, int n, float w) {
  for (int i = 0; i < n; ++i) {
    const float a = 0.7f * static_cast<float>(i), b = 1.3f * static_cast<float>(i);
    v.push_back({c + Eigen::Vector3f(4.f * std::cos(a), 4.f * std::sin(a), 3.f * std::sin(b)), w});
  }
}

bool same_joints(const PoseResult& a, const PoseResult& b) {
  return std::memcmp(a.joints.data(), b.joints.data(), sizeof a.joints) == 0 &&
         std::memcmp(a.confidence.data(), b.confidence.data(), sizeof a.confidence) == 0;
}

}  // namespace

TEST_CASE("wrist retry: the alternative wrist is the strongest mode away from the first",
          "[pipeline][wrist_retry]") {
  const Eigen::Vector3f a(-140.f, 90.f, 770.f), b(-90.f, 70.f, 772.f), c(-130.f, 20.f, 770.f);
  std::vector<Vote> v;
  cluster(v, a, 60, 1.f);  // the wrist stage's mode
  cluster(v, b, 40, 1.f);  // the strongest far mode
  cluster(v, c, 25, 1.f);  // a weaker far mode
  v.push_back({b, 0.f});   // ignored: zero, negative and non-finite weights
  v.push_back({c, -3.f});
  v.push_back({c, std::numeric_limits<float>::quiet_NaN()});
  StageSettings s;
  s.bandwidth_mm = 15.f;

  std::vector<Vote> w = v;
  VoteBuffer buf(w.data(), static_cast<int>(w.size()));
  buf.count = static_cast<int>(w.size());
  const JointEstimate alt = alternative_wrist(buf, a, s, 3.f);
  REQUIRE(alt.valid);
  CHECK((alt.pos - b).norm() < 2.f);
  // Its support over all 125 usable votes: the 40 votes of b at most (kernel peak 1).
  CHECK(alt.confidence > 0.2f);
  CHECK(alt.confidence <= 40.f / 125.f + 1e-4f);

  // The 50 mm between a and b is within 4 bandwidths: then the only far mode is c.
  w = v;
  buf = VoteBuffer(w.data(), static_cast<int>(w.size()));
  buf.count = static_cast<int>(w.size());
  const JointEstimate alt4 = alternative_wrist(buf, a, s, 4.f);
  REQUIRE(alt4.valid);
  CHECK((alt4.pos - c).norm() < 2.f);

  // No vote far enough, no votes, a separation of zero or not finite: no alternative.
  std::vector<Vote> one;
  cluster(one, a, 30, 1.f);
  VoteBuffer near(one.data(), static_cast<int>(one.size()));
  near.count = static_cast<int>(one.size());
  CHECK_FALSE(alternative_wrist(near, a, s, 3.f).valid);
  VoteBuffer none(one.data(), static_cast<int>(one.size()));
  CHECK_FALSE(alternative_wrist(none, a, s, 3.f).valid);
  near.count = static_cast<int>(one.size());
  CHECK_FALSE(alternative_wrist(near, b, s, 0.f).valid);
  CHECK_FALSE(alternative_wrist(near, b, s, std::numeric_limits<float>::infinity()).valid);
  CHECK(alternative_wrist(near, b, s, 3.f).valid);  // the same votes seen from b: a is far
}

TEST_CASE("wrist retry: retries below the threshold, takes the second pose only when better",
          "[pipeline][wrist_retry]") {
  WristRetry r;
  CHECK(r.enabled);
  CHECK(r.wants(r.retry_below - 0.01f));
  CHECK_FALSE(r.wants(r.retry_below));
  CHECK(r.prefers(0.40f, 0.40f + r.margin + 0.01f));
  CHECK_FALSE(r.prefers(0.40f, 0.40f + r.margin));
  CHECK_FALSE(r.prefers(0.40f, 0.30f));
  r.enabled = false;
  CHECK_FALSE(r.wants(0.f));
}

TEST_CASE("wrist retry: the pipeline reports the more confident chain, and off is one chain",
          "[pipeline][wrist_retry]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  PoseModelView off = model.view(), always = model.view(), never = model.view();
  off.wrist_retry.enabled = false;
  always.wrist_retry.retry_below = 2.f;  // every frame tries the second wrist
  always.wrist_retry.margin = 0.f;
  never.wrist_retry.retry_below = 0.f;  // enabled, but no confidence is below 0
  PosePipeline p_off, p_always, p_never;
  REQUIRE(p_off.init(off, 320, 240));
  REQUIRE(p_always.init(always, 320, 240));
  REQUIRE(p_never.init(never, 320, 240));
  SynthGenerator gen(SynthConfig{}, 4711);
#ifdef PALMTREE_EMULATED
  const int frames = 4;
#else
  const int frames = 12;
#endif
  int tried = 0, taken = 0;
  for (int i = 0; i < frames; ++i) {
    INFO("frame " << i);
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult a = p_off.estimate(f.view());
    const PoseResult b = p_always.estimate(f.view());
    const PoseResult c = p_never.estimate(f.view());
    REQUIRE(a.found);
    CHECK(a.wrist_chains == 1);
    CHECK_FALSE(a.wrist_alternative);
    CHECK(c.wrist_chains == 1);
    CHECK(same_joints(a, c));  // the first chain is the same whether a retry may follow
    tried += b.wrist_chains == 2;
    if (b.wrist_alternative) {
      ++taken;
      CHECK(b.mean_confidence() > a.mean_confidence());
      CHECK_FALSE(same_joints(a, b));
    } else {
      CHECK(same_joints(a, b));
    }
    CHECK(b.mean_confidence() >= a.mean_confidence());
    // The second chain's time is counted in the stages after the wrist.
    if (b.wrist_chains == 2) CHECK(b.stage_us[kStageMcp] > 0.f);
  }
  // A frame whose wrist votes have no far mode does not retry; most have one.
  CHECK(tried >= frames / 2);
  INFO("taken " << taken << " of " << tried);
  CHECK(taken < tried);  // on synthetic hands the first wrist is mostly right
}

TEST_CASE("wrist retry: a second chain whose palm reads far less stops after it, the first kept",
          "[pipeline][wrist_retry]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  PoseModelView stop = model.view(), full = model.view(), off = model.view();
  REQUIRE(stop.wrist_retry.palm_stop > 0.f);  // the default stops
  full.wrist_retry.palm_stop = -1.f;          // every second chain to the end, as before
  off.wrist_retry.enabled = false;
  PosePipeline p_stop, p_full, p_off;
  REQUIRE(p_stop.init(stop, 320, 240));
  REQUIRE(p_full.init(full, 320, 240));
  REQUIRE(p_off.init(off, 320, 240));
  // Cross-family tuning frames (seed 778; not a reported set): about a third retry.
  SynthConfig cc;
  REQUIRE(apply_family("cross", cc));
  SynthGenerator gen(cc, 778);
#ifdef PALMTREE_EMULATED
  const int frames = 12;
#else
  const int frames = 40;
#endif
  int stopped = 0, whole = 0;
  for (int i = 0; i < frames; ++i) {
    INFO("frame " << i);
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult a = p_stop.estimate(f.view());
    const PoseResult b = p_full.estimate(f.view());
    const PoseResult c = p_off.estimate(f.view());
    if (!a.found) continue;
    CHECK_FALSE(b.wrist_stopped);
    CHECK(a.wrist_chains == b.wrist_chains);  // the same frames retry
    if (a.wrist_stopped) {
      ++stopped;
      CHECK(a.wrist_chains == 2);
      CHECK_FALSE(a.wrist_alternative);
      CHECK(same_joints(a, c));  // the first chain's pose
    } else {
      whole += a.wrist_chains == 2;
      CHECK(same_joints(a, b));  // a chain that went on gives what it gave before
    }
  }
  INFO("stopped " << stopped << ", second chains to the end " << whole);
#ifndef PALMTREE_EMULATED
  CHECK(stopped >= 2);
  CHECK(whole >= 2);
#endif
}

TEST_CASE("wrist retry: on the real NYU frame the bundled model keeps the hand's wrist",
          "[pipeline][wrist_retry]") {
  const LoadedFrame lf =
      load_frame_labelled(std::string(PALMTREE_TEST_DATA_DIR) + "/real/depth_1_0000001.png");
  REQUIRE(lf.keypoints);
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  PosePipeline pipe;
  REQUIRE(pipe.init(model.view(), lf.frame.width(), lf.frame.height()));
  const PoseResult r = pipe.estimate(lf.frame.view());
  REQUIRE(r.found);
  const KeypointErrors e = keypoint_errors(*lf.keypoints, r.joints);
  int n = 0;
  for (std::size_t i = 0; i < lf.keypoints->size(); ++i) {
    const int m = lf.keypoints->to_msra[i];
    n += m > 0 && (m - 1) % 4 == 3;
  }
  REQUIRE(n == 5);
  INFO("fingertips " << e.fingertips_mm << " mm, chains " << r.wrist_chains);
  // The FCRF issue's target for this frame: fingertips within 20 mm (docs/pipeline.md).
  CHECK(e.fingertips_mm < 20.0);
}

namespace {
double mean_joint_error(const Joints& a, const Joints& b) {
  double e = 0;
  for (int j = 0; j < kNumJoints; ++j) e += (a[j] - b[j]).norm();
  return e / kNumJoints;
}
}  // namespace

TEST_CASE("palm flip: a palm read along the forearm runs again on the hand's side, else unchanged",
          "[pipeline][wrist_retry]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  REQUIRE(model.view().has_hand_class());
  PoseModelView on = model.view(), off = model.view();
  REQUIRE(on.palm_flip.enabled);
  off.palm_flip.enabled = false;
  PosePipeline p_on, p_off;
  REQUIRE(p_on.init(on, 320, 240));
  REQUIRE(p_off.init(off, 320, 240));
  // A tuning frame (cross family, seed 777, frame 41; not a reported set): a fist seen from its
  // back, whose palm the stages put along the forearm (191 mm off on average).
  SynthConfig cc;
  REQUIRE(apply_family("cross", cc));
  const Frame f = SynthGenerator(cc, 777).render(41);
  const PoseResult a = p_off.estimate(f.view());
  const PoseResult b = p_on.estimate(f.view());
  REQUIRE(a.found);
  REQUIRE(b.found);
  CHECK_FALSE(a.palm_flip_tried);
  if (b.palm_flipped) {
    CHECK(b.mean_confidence() > a.mean_confidence());
    CHECK(mean_joint_error(b.joints, f.joints) < mean_joint_error(a.joints, f.joints));
  }
#ifndef PALMTREE_EMULATED
  // (On x86-64, the reference. Under qemu, aarch64's float paths take another chain on this
  // frame, 100 mm off, whose mirror does not read as more hand: the check does not run.)
  CHECK(mean_joint_error(a.joints, f.joints) > 100.0);
  CHECK(b.palm_flip_tried);
  CHECK(b.palm_flipped);
  CHECK(mean_joint_error(b.joints, f.joints) < 30.0);
#endif
  // Frames whose palm points the right way: the check does not run again, the same joints.
  SynthGenerator gen(SynthConfig{}, 4711);
#ifdef PALMTREE_EMULATED
  const int frames = 3;
#else
  const int frames = 10;
#endif
  for (int i = 0; i < frames; ++i) {
    INFO("frame " << i);
    const Frame g = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult x = p_off.estimate(g.view()), y = p_on.estimate(g.view());
    CHECK_FALSE(y.palm_flip_tried);
    CHECK(same_joints(x, y));
  }
}
