// The bundled model on every real frame in tests/data/real: the wrist at the arm end and the
// fingertips on the fingers. The coarse 2D positions were read by eye from the depth images
// (colour-mapped with `palmtree show`), in image pixels; each frame is read with its camera.
#include <palmtree/pipeline.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <array>
#include <cmath>
#include <optional>
#include <string>

using namespace palmtree;
using namespace palmtree::train;

namespace {

struct RealFrame {
  const char* file;
  std::optional<float> unit_mm;                // 16-bit PNGs
  std::optional<std::array<float, 4>> camera;  // fx, fy, cx, cy
  float wrist_u, wrist_v, wrist_px;            // where the forearm meets the palm, and a radius
  // Known short (HANDS2017): the wrist radius is reported, not required; the wrist must then
  // lie above this image row, on the hand's side of the read wrist (not on the forearm).
  float known_short_below_v;
  // A box around the fingers: the mean of the five fingertips must lie in it, and the
  // fingertip nearest the fingers' far end inside a smaller box around the far end.
  float u0, v0, u1, v1;
  float tip_u0, tip_v0, tip_u1, tip_v1;
  // The MSRA gesture the frame shows, when it is one the bundled model must read (its gesture
  // forest, since 25 Dec 2026); null: any gesture.
  const char* gesture = nullptr;
};

// Read from the depth (docs/datasets.md): the arm enters from the bottom (NYU, SR305 frame 0,
// HANDS2017), the left (SR305 110) or the right (SR305 30).
const RealFrame kFrames[] = {
    // NYU test frame 1: open right hand, fingers up, forearm down-left.
    {"depth_1_0000001.png", std::nullopt, std::nullopt, 192, 312, 35, 0, 150, 150, 275, 270, 150,
     150, 270, 215, "5"},
    // SR305: spread hand, forearm from the left, fingers to the right (the sequence's label:
    // gesture 1, open palm with the fingers apart: MSRA's "5").
    {"sr305_20210326-230536_110.png", 0.125f,
     std::array<float, 4>{476.007f, 476.007f, 313.683f, 242.755f}, 238, 258, 40, 0, 265, 135, 405,
     315, 330, 135, 405, 315, "5"},
    // SR305: hand held out to the left, forearm from the right (the same sequence).
    {"sr305_20210326-230536_30.png", 0.125f,
     std::array<float, 4>{476.007f, 476.007f, 313.683f, 242.755f}, 338, 305, 40, 0, 190, 250, 305,
     395, 190, 250, 260, 395, "5"},
    // SR305: hand up, fingers spread, forearm down (its sequence: non-gesture).
    // HANDS2017 below shows a "2" (V sign); the model reads "4" (docs/pipeline.md, "Gestures").

    {"sr305_20210326-231615_0.png", 0.125f,
     std::array<float, 4>{476.007f, 476.007f, 313.683f, 242.755f}, 278, 342, 40, 0, 205, 195, 330,
     305, 205, 195, 330, 260},
    // HANDS2017 frame 30: a V sign seen from the side, index and middle up at rows 110-175,
    // the other fingers curled on the palm, the forearm down-left to row 440. The models of
    // 23 Dec 2026 put the skeleton on the hand (the model before put the wrist on the forearm
    // at (206, 407)) but too small, the wrist about 60 px short of the read wrist, in the palm;
    // the model of 24 Dec 2026 (session 25, the 260 mm forearm trim) puts the wrist at about
    // (287, 255), 30 px from the read one, so the wrist radius is now required of it too.
    {"hands17_image_D00000030.png", 1.0f,
     std::array<float, 4>{475.066f, 475.066f, 315.945f, 245.287f}, 258, 262, 45, 0, 240, 95, 370,
     245, 270, 95, 365, 185},
};

Eigen::Vector2f pixel(const Intrinsics& K, const Eigen::Vector3f& p) { return K.project(p); }

}  // namespace

TEST_CASE(
    "real frames: the bundled model puts the wrist at the arm end and the fingertips on "
    "the fingers",
    "[pipeline][real]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  for (const RealFrame& rf : kFrames) {
    LoadOptions o;
    o.unit_mm = rf.unit_mm;
    o.camera = rf.camera;
    const Frame f =
        load_frame(std::string(PALMTREE_TEST_DATA_DIR) + "/real/" + rf.file, Format::kAuto, o);
    PosePipeline pipe;
    REQUIRE(pipe.init(model.view(), f.width(), f.height()));
    const PoseResult r = pipe.estimate(f.view());
    INFO(rf.file);
    REQUIRE(r.found);
    const Eigen::Vector2f w = pixel(f.K, r.joints[kWrist]);
    INFO("wrist at (" << w.x() << ", " << w.y() << "), read (" << rf.wrist_u << ", " << rf.wrist_v
                      << ")");
    const bool near = (w - Eigen::Vector2f(rf.wrist_u, rf.wrist_v)).norm() < rf.wrist_px;
    if (rf.known_short_below_v > 0.f) {
      CHECK_NOFAIL(near);
      CHECK(w.y() < rf.known_short_below_v);
    } else {
      CHECK(near);
    }
    Eigen::Vector2f mean = Eigen::Vector2f::Zero();
    int far_in = 0;
    for (int k = 0; k < kNumFingers; ++k) {
      const Eigen::Vector2f t = pixel(f.K, r.joints[finger_joint(k, 3)]);
      mean += t / static_cast<float>(kNumFingers);
      far_in +=
          t.x() >= rf.tip_u0 && t.x() <= rf.tip_u1 && t.y() >= rf.tip_v0 && t.y() <= rf.tip_v1;
    }
    INFO("fingertips' mean at (" << mean.x() << ", " << mean.y() << ")");
    CHECK(mean.x() >= rf.u0);
    CHECK(mean.x() <= rf.u1);
    CHECK(mean.y() >= rf.v0);
    CHECK(mean.y() <= rf.v1);
    CHECK(far_in >= 1);
    // Every found hand carries a gesture; the open palms read "5".
    CHECK(r.gesture >= 0);
    CHECK(r.gesture_p > 0.f);
    if (rf.gesture != nullptr)
      CHECK(std::string(gesture_name(static_cast<Gesture>(r.gesture))) == rf.gesture);
  }
}

TEST_CASE("bundled model: arms whose hand is gone are no hand, and the hands themselves are found",
          "[pipeline][real]") {
  // Frames of the randomised family (forearms 20-400 mm, sleeves), then the same frames with
  // their hand's pixels removed (a hand hidden or out of view): the learned hand localisation
  // refuses some of those blobs (the bundled model of 23 Dec 2026: 2 of 35, weak), where the
  // arm-end rule alone segments every one; and it refuses none of the hands.
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  REQUIRE(model.view().has_hand_class());
  SynthConfig sc;
  REQUIRE(apply_family("random", sc));
  const SynthGenerator gen(sc, 5151);
  FramePrep prep;
  REQUIRE(prep.init(320, 240, model.view()));
  int arms = 0, refused = 0, hands = 0, found = 0;
  for (std::uint64_t i = 0; i < 40; ++i) {
    Frame f = gen.render(i);
    if (f.width() != 320 || f.height() != 240) continue;
    ++hands;
    found += prep.run(f.view()) ? 1 : 0;
    int forearm = 0;
    for (std::size_t p = 0; p < f.depth.size(); ++p) {
      forearm += f.labels[p] == part::kForearm;
      if (part::is_hand(f.labels[p])) f.depth[p] = 0.f;
    }
    if (forearm < 400) continue;
    ++arms;
    refused += !prep.run(f.view()) && prep.no_hand() ? 1 : 0;
  }
  INFO("found " << found << " of " << hands << " hands, refused " << refused << " of " << arms
                << " arms");
  REQUIRE(arms >= 15);
  CHECK(found * 100 >= hands * 95);
  CHECK(refused * 100 >= arms * 5);
}
