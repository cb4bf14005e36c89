// Helpers shared by the pose commands (train, estimate, eval).
#pragma once

#include <palmtree/codegen/flatten.h>
#include <palmtree/model.h>
#include <palmtree/stream.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <array>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "command.h"

namespace palmtree::cli {

// The bundled default pose model: the runtime's flatbuffer model (codegen of default.ptpm).
inline std::string default_pose_model() { return models_dir() + "/default.ptm"; }

// A pose model file for the commands (.ptm or .ptpm): train/pose_model.h.
using train::PoseModelFile;

// The runtime settings the pose commands (estimate, eval, profile) can turn off: the second
// wrist hypothesis and the finger stages' free-space check (docs/pipeline.md), applied to a
// copy of the model's view.
struct RuntimeSwitches {
  bool no_wrist_retry = false;
  bool no_finger_check = false;
  bool no_second_pip = false;
  bool no_hand_check = false;
  bool no_palm_flip = false;
  bool no_depth_repair = false;
  int projector_side = 0;
  float gesture_tau = -1.f;
  int gesture_points = 0;
  int refine_passes = -1;      // -1: not given (the view's)
  float mcp_bandwidth = -1.f;  // -1: not given
  void add_flags(CLI::App& sub) {
    sub.add_option("--mcp-bandwidth", mcp_bandwidth,
                   "MCP stage: mean-shift bandwidth as a factor of the model's (0.5-4; default "
                   "1)");
    sub.add_option("--refine-passes", refine_passes,
                   "Palm refinement: passes of the six refine forests (1-4; default 2)");
    sub.add_option("--gesture-points", gesture_points,
                   "Gesture forest: hand points classified per frame (default: the model's, 128)");
    sub.add_option("--gesture-tau", gesture_tau,
                   "Gesture fusion: the finger joints' template distance scale, mm (0: the "
                   "gesture forest alone; default 12)");
    sub.add_flag("--no-hand-check", no_hand_check,
                 "Do not use the model's learned hand localisation (the arm-end rule alone)");
    sub.add_flag("--no-wrist-retry", no_wrist_retry,
                 "Never try the second wrist hypothesis (one chain of stages per frame)");
    sub.add_flag("--no-palm-flip", no_palm_flip,
                 "Skip the palm's direction check (a palm read along the forearm, run again on "
                 "the hand's side; docs/pipeline.md)");
    sub.add_flag("--no-finger-check", no_finger_check,
                 "Skip the finger check: the free-space check and the second PIP hypothesis "
                 "(docs/pipeline.md)");
    sub.add_flag("--no-second-pip", no_second_pip,
                 "Keep the free-space check, never try a finger's second PIP hypothesis");
    sub.add_flag("--no-depth-repair", no_depth_repair,
                 "Do not undo flying pixels and projector shadows before segmentation "
                 "(docs/pipeline.md, \"Depth repair\")");
    sub.add_option("--projector-side", projector_side,
                   "Depth repair: a structured-light sensor's projector side, for the shadow "
                   "fill: 1 at +x of the camera, -1 at -x, 0 unknown or none (no fill; default)")
        ->check(CLI::Range(-1, 1));
  }
  void apply(PoseModelView& view) const {
    if (no_wrist_retry) view.wrist_retry.enabled = false;
    if (no_finger_check) view.finger_check.enabled = false;
    if (no_second_pip) view.finger_check.second_pip = false;
    if (no_depth_repair) view.depth_repair.enabled = false;
    view.depth_repair.shadow_side = projector_side;
    if (no_hand_check) view.hand_check.enabled = false;
    if (no_palm_flip) view.palm_flip.enabled = false;
    if (gesture_points < 0 || gesture_points > 65536)
      throw train::Error("--gesture-points must be in [1, 65536]");
    if (gesture_points > 0) view.gesture_s.max_points = gesture_points;
    if (refine_passes != -1 &&
        (refine_passes < 1 || refine_passes > PoseModelView::kMaxRefinePasses))
      throw train::Error("--refine-passes must be in [1, " +
                         std::to_string(PoseModelView::kMaxRefinePasses) + "]");
    if (refine_passes > 0) view.refine_passes = refine_passes;
    if (mcp_bandwidth != -1.f && !(mcp_bandwidth >= PoseModelView::kMinMcpBandwidthFactor &&
                                   mcp_bandwidth <= PoseModelView::kMaxMcpBandwidthFactor))
      throw train::Error("--mcp-bandwidth must be in [0.5, 4]");
    if (mcp_bandwidth != -1.f) view.mcp_bandwidth_factor = mcp_bandwidth;
    if (gesture_tau == 0.f) view.gesture_fusion.enabled = false;
    if (gesture_tau > 0.f) view.gesture_fusion.tau_mm = gesture_tau;
    if (gesture_tau < 0.f && gesture_tau != -1.f)
      throw train::Error("--gesture-tau must be >= 0 mm");
  }
};

// The frames of `--dataset DIR` (repeatable; each an MSRA-layout folder or P0..P8 tree, an NYU
// folder with joint_data.mat or a HANDS2017 folder / Training_Annotation.txt) followed by
// `--synth N --seed S` synthetic frames: both may be given, for one set mixing real and synthetic
// frames (the datasets' frames first, in the order given, then the synthetic ones).
struct FrameSet {
  std::vector<std::unique_ptr<train::AnyDataset>> datasets;
  std::vector<std::size_t> start;  // global index of each dataset's first frame
  std::unique_ptr<train::SynthGenerator> synth;
  std::size_t real = 0;  // frames from the datasets (after --limit)
  std::size_t count = 0;
  train::Frame frame(std::size_t i) const {
    if (i >= real) return synth->render(static_cast<std::uint64_t>(i - real));
    std::size_t k = datasets.size() - 1;
    while (start[k] > i) --k;
    return datasets[k]->load(i - start[k]);
  }
  // "120 frames: 100 from DIR (nyu), 20 synthetic".
  std::string describe(const std::vector<std::string>& names) const {
    std::string s = std::to_string(count) + " frames:";
    for (std::size_t k = 0; k < datasets.size(); ++k) {
      const std::size_t end = k + 1 < datasets.size() ? start[k + 1] : real;
      s += (k ? ", " : " ") + std::to_string(end > start[k] ? end - start[k] : 0) + " from " +
           names[k] + " (" + train::dataset_kind_name(datasets[k]->kind()) + ")";
    }
    if (synth) s += (datasets.empty() ? " " : ", ") + std::to_string(count - real) + " synthetic";
    return s;
  }
};

// `limit` > 0 caps the datasets' frames (or, without datasets, the synthetic ones); `camera`
// (--intrinsics fx,fy,cx,cy) replaces the camera of NYU and HANDS2017 folders.
inline FrameSet open_frames(const std::vector<std::string>& datasets, int synth_frames,
                            std::uint64_t seed, const train::SynthConfig& cfg, int limit = 0,
                            const std::optional<std::array<float, 4>>& camera = std::nullopt) {
  FrameSet s;
  if (datasets.empty() && synth_frames <= 0) throw train::Error("need --dataset DIR or --synth N");
  if (synth_frames < 0) throw train::Error("--synth must be >= 0");
  if (camera && datasets.empty())
    throw train::Error("--intrinsics is for --dataset folders (NYU, HANDS2017)");
  for (const auto& d : datasets) {
    auto ds = std::make_unique<train::AnyDataset>(d, camera);
    if (ds->size() == 0) throw train::Error("no frames in " + d);
    s.start.push_back(s.real);
    s.real += ds->size();
    s.datasets.push_back(std::move(ds));
  }
  if (limit > 0 && !datasets.empty() && static_cast<std::size_t>(limit) < s.real)
    s.real = static_cast<std::size_t>(limit);
  // Datasets cut off entirely by --limit are dropped.
  while (!s.start.empty() && s.start.back() >= s.real && s.real > 0) {
    s.start.pop_back();
    s.datasets.pop_back();
  }
  std::size_t n_synth = synth_frames > 0 ? static_cast<std::size_t>(synth_frames) : 0;
  if (limit > 0 && datasets.empty() && static_cast<std::size_t>(limit) < n_synth)
    n_synth = static_cast<std::size_t>(limit);
  if (n_synth > 0) s.synth = std::make_unique<train::SynthGenerator>(cfg, seed);
  s.count = s.real + n_synth;
  if (s.count == 0) throw train::Error("no frames");
  return s;
}

// A found hand's gesture (models with the gesture forest): "gesture" (kGestureNames) and
// "gesture_p" (its probability), added to an estimate's JSON object.
template <class Json>
void gesture_json(const PoseResult& r, Json& j) {
  if (!r.found || r.gesture < 0 || r.gesture >= kNumGestures) return;
  j["gesture"] = kGestureNames[static_cast<std::size_t>(r.gesture)];
  j["gesture_p"] = r.gesture_p;
}

// The stream options of run and profile (stream.h).
inline HandSide parse_hand_side(const std::string& s) {
  if (s == "auto") return HandSide::kAuto;
  if (s == "right") return HandSide::kRight;
  if (s == "left") return HandSide::kLeft;
  throw train::Error("--hand must be right, left or auto, not '" + s + "'");
}

inline SmoothFilter parse_smooth_filter(const std::string& s) {
  if (s == "oneeuro") return SmoothFilter::kOneEuro;
  if (s == "none") return SmoothFilter::kNone;
  throw train::Error("--filter must be oneeuro or none, not '" + s + "'");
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
