// Helpers shared by the pose commands (train, estimate, eval).
#pragma once

#include <palmtree/train/datasets.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <cstdio>
#include <string>

#include "command.h"

namespace palmtree::cli {

// The bundled default pose model.
inline std::string default_pose_model() { return models_dir() + "/default.ptpm"; }

// The frames of `--dataset DIR` (an MSRA-layout folder or P0..P8 tree) or `--synth N --seed S`.
struct FrameSet {
  std::unique_ptr<train::Dataset> dataset;
  std::unique_ptr<train::SynthGenerator> synth;
  std::size_t count = 0;
  train::Frame frame(std::size_t i) const {
    return dataset ? dataset->load(i) : synth->render(static_cast<std::uint64_t>(i));
  }
};

inline FrameSet open_frames(const std::string& dataset, int synth_frames, std::uint64_t seed,
                            const train::SynthConfig& cfg, int limit = 0) {
  FrameSet s;
  if (!dataset.empty() && synth_frames > 0)
    throw train::Error("give either --dataset or --synth, not both");
  if (!dataset.empty()) {
    s.dataset = std::make_unique<train::Dataset>(dataset);
    s.count = s.dataset->size();
  } else if (synth_frames > 0) {
    s.synth = std::make_unique<train::SynthGenerator>(cfg, seed);
    s.count = static_cast<std::size_t>(synth_frames);
  } else {
    throw train::Error("need --dataset DIR or --synth N");
  }
  if (limit > 0 && static_cast<std::size_t>(limit) < s.count)
    s.count = static_cast<std::size_t>(limit);
  if (s.count == 0) throw train::Error("no frames in " + dataset);
  return s;
}

inline FeatureKind parse_feature(const std::string& s) {
  if (s == "normal") return FeatureKind::kNormalDifference;
  if (s == "depth") return FeatureKind::kDepthDifference;
  throw train::Error("--feature must be normal or depth, not '" + s + "'");
}

}  // namespace palmtree::cli
