// Helpers shared by the pose commands (train, estimate, eval).
#pragma once

#include <palmtree/model.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/flatten.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <cstdio>
#include <memory>
#include <string>

#include "command.h"

namespace palmtree::cli {

// The bundled default pose model: the runtime's flatbuffer model (codegen of default.ptpm).
inline std::string default_pose_model() { return models_dir() + "/default.ptm"; }

// A pose model file for the commands: a runtime .ptm (verified by palmtree::Model, used in
// place: what the device runs) or a training-side .ptpm (train::LoadedPoseModel). Throws
// train::Error naming the file and the reason.
class PoseModelFile {
 public:
  explicit PoseModelFile(const std::string& path) : path_(path) {
    if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".ptm") == 0) {
      bytes_ = train::read_aligned_file(path);
      model_ = std::make_unique<Model>();
      if (!model_->load(bytes_.data(), bytes_.size()))
        throw train::Error(path + ": " + model_->error());
    } else {
      ptpm_ = std::make_unique<train::LoadedPoseModel>(path);
    }
  }
  const PoseModelView& view() const { return model_ ? model_->view() : ptpm_->view(); }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  train::AlignedVector<std::uint8_t> bytes_;
  std::unique_ptr<Model> model_;
  std::unique_ptr<train::LoadedPoseModel> ptpm_;
};

// The runtime settings the pose commands (estimate, eval, profile) can turn off: the second
// wrist hypothesis and the finger stages' free-space check (docs/pipeline.md), applied to a
// copy of the model's view.
struct RuntimeSwitches {
  bool no_wrist_retry = false;
  bool no_finger_check = false;
  bool no_second_pip = false;
  void add_flags(CLI::App& sub) {
    sub.add_flag("--no-wrist-retry", no_wrist_retry,
                 "Never try the second wrist hypothesis (one chain of stages per frame)");
    sub.add_flag("--no-finger-check", no_finger_check,
                 "Skip the finger check: the free-space check and the second PIP hypothesis "
                 "(docs/pipeline.md)");
    sub.add_flag("--no-second-pip", no_second_pip,
                 "Keep the free-space check, never try a finger's second PIP hypothesis");
  }
  void apply(PoseModelView& view) const {
    if (no_wrist_retry) view.wrist_retry.enabled = false;
    if (no_finger_check) view.finger_check.enabled = false;
    if (no_second_pip) view.finger_check.second_pip = false;
  }
};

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

inline SplitFeatures parse_feature(const std::string& s) {
  if (s == "normal") return SplitFeatures::kNormal;
  if (s == "depth") return SplitFeatures::kDepth;
  if (s == "mixed") return SplitFeatures::kMixed;
  if (s == "direction") return SplitFeatures::kDirection;
  if (s == "direction-depth") return SplitFeatures::kDirectionDepth;
  throw train::Error("--feature must be normal, depth, mixed, direction or direction-depth, not '" +
                     s + "'");
}

}  // namespace palmtree::cli
