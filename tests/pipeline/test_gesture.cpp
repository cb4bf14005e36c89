// Gestures (PoseModelView::gesture, FingerMode::kClassify, train_gestures): the gesture forest
// and templates trained on the bundled model's palms, the classify finger mode, the model
// files that carry them and the C API's gesture.
#include <palmtree/codegen/flatten.h>
#include <palmtree/model.h>
#include <palmtree/palmtree.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/hand_model.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <cmath>
#include <memory>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;
using namespace palmtree::codegen;

namespace {

// Gesture poses in a narrow band of views.
SynthConfig gesture_views() {
  SynthConfig s;
  s.poses = SynthConfig::Poses::kGestures;
  s.yaw_min = -30;
  s.yaw_max = 30;
  s.pitch_min = 0;
  s.pitch_max = 40;
  s.dist_min = 300;
  s.dist_max = 450;
  return s;
}

// The bundled model with a small gesture forest trained on 340 gesture frames (once).
const PoseModel& gesture_model() {
  static const std::unique_ptr<PoseModel> m = [] {
    auto p = std::make_unique<PoseModel>(
        PoseModel::load(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm"));
    const SynthGenerator gen(gesture_views(), 41);
    GestureTrainConfig gc;
    gc.forest.num_trees = 1;
    gc.forest.max_depth = 14;
    gc.forest.min_samples_leaf = 10;
    gc.forest.candidate_features = 100;
    gc.samples = 48;
    gc.threads = 2;
    gc.seed = 5;
    const FrameSource src{340, [&](std::size_t i) { return gen.render(i); }};
    const GestureTrainStats st = train_gestures(*p, gc, src);
    CHECK(st.labelled == 340);
    CHECK(st.used > 300);
    CHECK(st.samples > 300u * 40u);
    return p;
  }();
  return *m;
}

}  // namespace

TEST_CASE("gesture names: the runtime's are the renderer's and MSRA's folders", "[gesture]") {
  for (int g = 0; g < kNumGestures; ++g) {
    CHECK(gesture_name(static_cast<Gesture>(g)) == kGestureNames[static_cast<std::size_t>(g)]);
    CHECK(gesture_index(kGestureNames[static_cast<std::size_t>(g)]) == g);
    CHECK(std::string(palmtree_gesture_name(g)) == kGestureNames[static_cast<std::size_t>(g)]);
  }
  CHECK(gesture_index("P0") == -1);
  CHECK(gesture_index("") == -1);
  CHECK(palmtree_gesture_name(-1) == nullptr);
  CHECK(palmtree_gesture_name(kNumGestures) == nullptr);
  // The renderer labels its frames.
  const SynthGenerator gen(gesture_views(), 3);
  for (std::uint64_t i = 0; i < 5; ++i) CHECK(gen.render(i).gesture == gen.sample(i).gesture);
  SynthConfig random = gesture_views();
  random.poses = SynthConfig::Poses::kRandom;
  CHECK(SynthGenerator(random, 3).render(0).gesture == -1);
}

TEST_CASE(
    "the gesture forest classifies the gestures it was trained on, and its templates are the "
    "gestures'",
    "[gesture]") {
  const PoseModel& pm = gesture_model();
  REQUIRE(pm.gesture.num_joints == kNumGestures);
  const LoadedPoseModel lm{PoseModel(pm)};
  const PoseModelView& v = lm.view();
  REQUIRE(v.has_gesture());
  PosePipeline pipe;
  REQUIRE(pipe.init(v, 320, 240));
  // Training frames: nearly all right. Frames it never saw (narrow views): most (chance: 1 in
  // 17).
  const SynthGenerator train_gen(gesture_views(), 41), held_gen(gesture_views(), 42);
  int train_ok = 0, held_ok = 0, found = 0;
  constexpr int kFrames = 68;
  for (int i = 0; i < kFrames; ++i) {
    const Frame f = train_gen.render(static_cast<std::uint64_t>(i));
    const PoseResult r = pipe.estimate(f.view());
    train_ok += r.gesture == f.gesture ? 1 : 0;
    const Frame h = held_gen.render(static_cast<std::uint64_t>(i));
    const PoseResult q = pipe.estimate(h.view());
    held_ok += q.gesture == h.gesture ? 1 : 0;
    if (q.found) {
      ++found;
      CHECK(q.gesture >= 0);
      CHECK(q.gesture_p > 0.f);
      CHECK(q.gesture_p <= 1.f);
    }
  }
  std::printf("gesture forest: %d / %d training frames, %d / %d held-out frames right\n", train_ok,
              kFrames, held_ok, kFrames);
  CHECK(found > kFrames * 9 / 10);
  // (With the fusion: 68 and 65 of 68 on x86-64, 23 Dec 2026.)
  CHECK(train_ok > kFrames * 3 / 4);
  CHECK(held_ok > kFrames * 2 / 3);
  // Templates (palm frame, +y toward the middle MCP): "5", the open hand, and "1", the index
  // finger up, both have the index tip far up; "1" has its middle finger folded.
  const auto& t5 = pm.gesture_template[4];
  const auto& t1 = pm.gesture_template[0];  // "1": the index finger up, the others folded
  CHECK(t5[3 * kIndex + 2].y() > 120.f);
  CHECK(t1[3 * kIndex + 2].y() > 120.f);
  CHECK(t1[3 * kMiddle + 2].y() < t5[3 * kMiddle + 2].y() - 40.f);
}

TEST_CASE("finger mode classify: the fingers are the gesture's template on the palm", "[gesture]") {
  PoseModel pm = gesture_model();
  pm.finger_mode = FingerMode::kClassify;
  for (int k = 0; k < 5; ++k) pm.pip[k] = pm.dip[k] = pm.tip[k] = pm.finger[k] = Forest{};
  const LoadedPoseModel lm{PoseModel(pm)};
  const PoseModelView& v = lm.view();
  REQUIRE(v.validate());
  PosePipeline pipe;
  REQUIRE(pipe.init(v, 320, 240));
  const SynthGenerator gen(gesture_views(), 42);
  const Frame f = gen.render(2);
  const PoseResult r = pipe.estimate(f.view());
  REQUIRE(r.found);
  REQUIRE(r.gesture >= 0);
  // The palm as the pipeline fitted it (its MCPs are the fitted template's): the fingers are
  // the template placed on it, with the gesture's probability as confidence.
  JointEstimate mcp[5];
  for (int k = 0; k < 5; ++k) mcp[k] = {r.joints[finger_joint(k, 0)], 1.f, true};
  const PalmPose palm = fit_palm(v, r.joints[kWrist], mcp);
  Joints expect = r.joints;
  std::array<float, kNumJoints> conf{};
  template_fingers(v, palm, GestureEstimate{r.gesture, r.gesture_p}, expect, conf.data());
  for (int k = 0; k < 5; ++k)
    for (int l = 1; l <= 3; ++l) {
      // (The palm refitted from the reported wrist and MCPs: within a few mm of the pipeline's.)
      CHECK((expect[finger_joint(k, l)] - r.joints[finger_joint(k, l)]).norm() < 4.f);
      CHECK(r.confidence[finger_joint(k, l)] == Approx(r.gesture_p));
    }
  // Without a gesture: the open hand with confidence 0.
  template_fingers(v, palm, GestureEstimate{}, expect, conf.data());
  CHECK(conf[finger_joint(kIndex, 3)] == 0.f);
  // A classify model without its gesture forest does not validate, nor load.
  PoseModel bad = pm;
  bad.gesture = Forest{};
  CHECK_FALSE(bad.view().validate());
  const auto bytes = bad.serialize();
  CHECK_THROWS_AS(PoseModel::deserialize(bytes.data(), bytes.size(), "bad.ptpm"), Error);
}

TEST_CASE("gesture models round-trip through .ptpm and .ptm, and older files load without them",
          "[gesture]") {
  const PoseModel& pm = gesture_model();
  const auto bytes = pm.serialize();
  const PoseModel back = PoseModel::deserialize(bytes.data(), bytes.size(), "g.ptpm");
  CHECK(back.serialize() == bytes);
  CHECK(back.gesture.num_trees() == pm.gesture.num_trees());
  CHECK((back.gesture_template[7][5] - pm.gesture_template[7][5]).norm() == 0.f);
  // A model without gestures writes none of their fields (the bytes of a file from before them:
  // a version-4 file's extras byte without bit 2) and loads without them.
  PoseModel plain = pm;
  plain.gesture = Forest{};
  const auto pb = plain.serialize();
  const PoseModel plain_back = PoseModel::deserialize(pb.data(), pb.size(), "plain.ptpm");
  CHECK(plain_back.gesture.num_trees() == 0);
  CHECK(pb.size() < bytes.size());
  CHECK(!LoadedPoseModel(PoseModel(plain_back)).view().has_gesture());

  // .ptm: the flat forests give the training-side forests' gestures.
  const FlatPoseModel flat(pm);
  const AlignedVector<std::uint8_t> image = write_ptm(pm, flat);
  Model model;
  REQUIRE(model.load(image.data(), image.size()));
  REQUIRE(model.view().has_gesture());
  const LoadedPoseModel lm{PoseModel(pm)};
  PosePipeline a, b;
  REQUIRE(a.init(lm.view(), 320, 240));
  REQUIRE(b.init(model.view(), 320, 240));
  const SynthGenerator gen(gesture_views(), 43);
  for (std::uint64_t i = 0; i < 6; ++i) {
    const Frame f = gen.render(i);
    const PoseResult ra = a.estimate(f.view()), rb = b.estimate(f.view());
    CHECK(ra.gesture == rb.gesture);
    CHECK(std::abs(ra.gesture_p - rb.gesture_p) < 1e-3f);
  }

  // The C API reports the gesture of the last frame.
  palmtree_estimator* est = nullptr;
  palmtree_config cfg;
  palmtree_config_default(&cfg);
  cfg.threads = 1;
  REQUIRE(palmtree_create(image.data(), image.size(), &cfg, nullptr, 0, &est) == PALMTREE_OK);
  const Frame f = gen.render(1);
  const PoseResult ref = a.estimate(f.view());
  REQUIRE(palmtree_estimate(est, f.depth.data(), nullptr) == PALMTREE_OK);
  int g = -2;
  float p = -1.f;
  CHECK(palmtree_get_gesture(est, &g, &p) == PALMTREE_OK);
  CHECK(g == ref.gesture);
  CHECK(p == Approx(ref.gesture_p).margin(1e-3));
  CHECK(palmtree_get_gesture(nullptr, &g, &p) == PALMTREE_BAD_ARGUMENT);
  palmtree_destroy(est);

  // A corrupt template count is refused, naming the field.
  PoseModel odd = pm;
  odd.gesture_template[0][0] = Eigen::Vector3f(1e9f, 0.f, 0.f);
  const auto ob = odd.serialize();
  try {
    (void)PoseModel::deserialize(ob.data(), ob.size(), "odd.ptpm");
    FAIL("loaded a template joint 1e9 mm away");
  } catch (const Error& e) {
    CHECK(std::string(e.what()).find("gesture_template") != std::string::npos);
  }
}

TEST_CASE("gesture fusion: the fingers' template distance decides between close forest scores",
          "[gesture]") {
  const PoseModel& pm = gesture_model();
  const LoadedPoseModel lm{PoseModel(pm)};
  PoseModelView v = lm.view();
  // A palm turned and scaled in the camera frame, and fingers exactly on gesture 11's ("L")
  // template placed on it.
  PalmPose palm;
  palm.wrist = Eigen::Vector3f(10.f, -20.f, 400.f);
  palm.scale = 1.1f;
  palm.frame = palm_frame(palm.wrist, palm.wrist + Eigen::Vector3f(0.3f, -1.f, 0.1f),
                          Eigen::Vector3f(0.1f, 0.f, -1.f));
  Joints joints;
  for (auto& j : joints) j.setZero();
  std::array<float, kNumJoints> conf{};
  template_fingers(v, palm, GestureEstimate{11, 1.f, {}}, joints, conf.data());
  // The forest slightly prefers "5".
  GestureEstimate g;
  g.probs.fill(0.02f);
  g.probs[4] = 0.3f;
  g.probs[11] = 0.25f;
  g.gesture = 4;
  g.p = 0.3f;
  GestureEstimate fused = g;
  fuse_gesture(v, palm, joints, fused);
  CHECK(fused.gesture == 11);
  CHECK(fused.p == fused.probs[11]);
  float sum = 0.f;
  for (float p : fused.probs) sum += p;
  CHECK(sum == Approx(1.f).margin(1e-4));
  // Off, or in the classify finger mode: the forest's answer stands.
  v.gesture_fusion.enabled = false;
  GestureEstimate off = g;
  fuse_gesture(v, palm, joints, off);
  CHECK(off.gesture == 4);
  CHECK(off.p == 0.3f);
  v.gesture_fusion.enabled = true;
  v.finger_mode = FingerMode::kClassify;
  off = g;
  fuse_gesture(v, palm, joints, off);
  CHECK(off.gesture == 4);
  // An invalid estimate stays invalid.
  v.finger_mode = FingerMode::kProgressive;
  GestureEstimate none;
  fuse_gesture(v, palm, joints, none);
  CHECK(none.gesture == -1);
}
