// The learned wrist cut (PoseModelView::wrist_cut_mm): the mask ends a fixed distance past the
// wrist the hand classifier finds, and the model files carry the setting.
#include <palmtree/codegen/flatten.h>
#include <palmtree/model.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;
using namespace palmtree::codegen;

namespace {

// The 3D point of pixel i of frame f.
Eigen::Vector3f point_of(const Frame& f, std::size_t i) {
  const int w = f.width();
  return f.K.backproject(static_cast<float>(static_cast<int>(i) % w),
                         static_cast<float>(static_cast<int>(i) / w), f.depth[i]);
}

}  // namespace

TEST_CASE("learned wrist cut: the mask ends wrist_cut_mm past the wrist the classifier finds",
          "[pipeline][wristcut]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  REQUIRE(model.view().has_hand_class());
  // The bundled model's setting, or one with the cut on (a model trained before it).
  PoseModelView cut = model.view();
  if (!(cut.wrist_cut_mm > 0.f)) {
    cut.wrist_cut_mm = 25.f;
    cut.segment.hand_length = 260.f;
  }
  PoseModelView whole = cut;
  whole.wrist_cut_mm = 0.f;
  REQUIRE(cut.validate());
  REQUIRE(whole.validate());
  FramePrep a, b;
  REQUIRE(a.init(320, 240, cut));
  REQUIRE(b.init(320, 240, whole));
  SynthConfig sc;
  REQUIRE(apply_family("random", sc));
  const SynthGenerator gen(sc, 6161);
  int frames = 0, cuts = 0, near = 0, long_arms = 0, long_cut = 0;
  std::vector<float> err;
  for (std::uint64_t i = 0; i < 60; ++i) {
    const Frame f = gen.render(i);
    if (f.width() != 320 || f.height() != 240) continue;
    const bool fa = a.run(f.view()), fb = b.run(f.view());
    REQUIRE(fa == fb);
    REQUIRE(b.wrist_depth_mm() < 0.f);  // no cut without the setting
    if (!fa) continue;
    ++frames;
    int forearm = 0;
    for (std::size_t p = 0; p < f.depth.size(); ++p)
      forearm += b.mask()[p] && f.labels[p] == part::kForearm ? 1 : 0;
    const Eigen::Vector3f axis = a.segment().axis;
    const bool made = a.wrist_depth_mm() >= 0.f;
    // The cut mask is the whole one less the pixels more than wrist_cut_mm past the wrist.
    const float plane = a.wrist_plane_mm() - cut.wrist_cut_mm;
    int kept = 0, dropped = 0, wrong = 0;
    for (std::size_t p = 0; p < f.depth.size(); ++p) {
      if (a.mask()[p] && !b.mask()[p]) ++wrong;  // never a pixel the whole mask lacks
      if (!b.mask()[p]) continue;
      if (!made) {
        wrong += a.mask()[p] ? 0 : 1;
        continue;
      }
      const float s = point_of(f, p).dot(axis);
      if (a.mask()[p]) {
        ++kept;
        wrong += s < plane - 1e-2f ? 1 : 0;
      } else {
        ++dropped;
        wrong += s >= plane + 1e-2f ? 1 : 0;
      }
    }
    INFO("frame " << i);
    CHECK(wrong == 0);
    CHECK(a.segment().pixels == (made ? kept : b.segment().pixels));
    if (forearm >= 400) {
      ++long_arms;
      long_cut += made ? 1 : 0;
    }
    if (!made) continue;
    ++cuts;
    CHECK(a.wrist_depth_mm() >= kWristCutMinMm);
    CHECK(dropped > 0);
    // The wrist found against the true wrist, along the axis.
    const float e = a.wrist_plane_mm() - f.joints[kWrist].dot(axis);
    err.push_back(e);
    near += std::abs(e) <= 40.f ? 1 : 0;
  }
  REQUIRE(frames >= 50);
  INFO(cuts << " cuts on " << frames << " frames; " << long_cut << " of " << long_arms
            << " with 400 forearm pixels or more; " << near << " within 40 mm");
  CHECK(long_arms >= 15);
  CHECK(long_cut >= long_arms * 7 / 10);
  CHECK(near >= cuts * 3 / 4);
}

TEST_CASE("learned wrist cut: the .ptpm and .ptm files carry it", "[pipeline][wristcut]") {
  const PoseModel base = PoseModel::load(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  REQUIRE(base.hand_class.num_trees() > 0);
  PoseModel m = PoseModel::deserialize(base.serialize().data(), base.serialize().size(), "mem");
  m.wrist_cut_mm = 30.f;
  const std::vector<std::uint8_t> bytes = m.serialize();
  const PoseModel back = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
  CHECK(back.wrist_cut_mm == 30.f);
  CHECK(back.view().validate());
  // Without it: 0, and no byte for it.
  PoseModel off = back;
  off.wrist_cut_mm = 0.f;
  CHECK(off.serialize().size() + 4 == bytes.size());
  CHECK(
      PoseModel::deserialize(off.serialize().data(), off.serialize().size(), "mem").wrist_cut_mm ==
      0.f);
  // The runtime file.
  const FlatPoseModel flat(m);
  const AlignedVector<std::uint8_t> ptm = write_ptm(m, flat, Intrinsics::msra());
  Model rt;
  REQUIRE(rt.load(ptm.data(), ptm.size()));
  CHECK(rt.view().wrist_cut_mm == 30.f);
  // A cut without a hand classifier, or out of range, is refused in either file.
  PoseModel no_class = back;
  no_class.hand_class = Forest{};
  CHECK_FALSE(no_class.view().validate());
  const std::vector<std::uint8_t> nb = no_class.serialize();
  CHECK_THROWS_WITH(PoseModel::deserialize(nb.data(), nb.size(), "mem"),
                    Catch::Contains("wrist_cut"));
  const FlatPoseModel flat_nc(no_class);
  const AlignedVector<std::uint8_t> ptm_nc = write_ptm(no_class, flat_nc, Intrinsics::msra());
  Model rt_nc;
  CHECK_FALSE(rt_nc.load(ptm_nc.data(), ptm_nc.size()));
  CHECK_THAT(rt_nc.error(), Catch::Contains("wrist_cut"));
  PoseModel far = back;
  far.wrist_cut_mm = 600.f;
  const std::vector<std::uint8_t> fbytes = far.serialize();
  CHECK_THROWS_WITH(PoseModel::deserialize(fbytes.data(), fbytes.size(), "mem"),
                    Catch::Contains("wrist_cut"));
  PoseModelView fv = back.view();
  fv.wrist_cut_mm = 600.f;
  CHECK_FALSE(fv.validate());
}
