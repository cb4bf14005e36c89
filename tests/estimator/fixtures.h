// Shared fixtures of the estimator tests: the bundled model and frames rendered up front.
#pragma once

#include <palmtree/estimator.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <cstring>
#include <memory>
#include <string>
#include <vector>

namespace palmtree::test {

inline const train::LoadedPoseModel& default_model() {
  static std::unique_ptr<train::LoadedPoseModel> m =
      std::make_unique<train::LoadedPoseModel>(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  return *m;
}

// A frame of the given size that shows no hand: `kind` 0 all zero, 1 a wall beyond the
// segmenter's depth band, 2 a few isolated speckles.
inline train::Frame empty_frame(int w, int h, int kind) {
  train::Frame f;
  Intrinsics K;
  K.width = w;
  K.height = h;
  K.cx = w / 2.f;
  K.cy = h / 2.f;
  f.resize(K);
  if (kind == 1) std::fill(f.depth.begin(), f.depth.end(), 4000.f);
  if (kind == 2)
    for (std::size_t i = 7; i < f.depth.size(); i += 997) f.depth[i] = 350.f;
  return f;
}

// Synthetic hands at 320 x 240 (seed 2024) and at an odd size (317 x 233).
inline std::vector<train::Frame> hand_frames(int n, int w = 320, int h = 240,
                                             std::uint64_t seed = 2024) {
  train::SynthConfig cfg;
  cfg.K.width = w;
  cfg.K.height = h;
  cfg.K.cx = w / 2.f;
  cfg.K.cy = h / 2.f;
  train::SynthGenerator gen(cfg, seed);
  std::vector<train::Frame> out;
  for (int i = 0; i < n; ++i) out.push_back(gen.render(static_cast<std::uint64_t>(i)));
  return out;
}

// Bitwise equality of joints and confidences.
inline bool same_pose(const Estimate& a, const Estimate& b) {
  return a.status == b.status &&
         std::memcmp(a.joints.data(), b.joints.data(), sizeof a.joints) == 0 &&
         std::memcmp(a.confidence.data(), b.confidence.data(), sizeof a.confidence) == 0 &&
         a.hand_points == b.hand_points;
}

}  // namespace palmtree::test
