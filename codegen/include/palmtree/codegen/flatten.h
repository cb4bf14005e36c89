// Flattener: a trained forest (ForestView, 36-byte float nodes) -> the runtime's flat layout
// (flat_forest.h: 8-byte pre-order nodes, 16-byte quantised features, deduplicated leaves).
//
// Encodings: exact (default): offsets float32 in 32-byte features, bit-identical to the
// trained forest (bound 0: poses are identical). Quantised (FlattenOptions::quantise): each
// forest gets one offset step s = max |delta component| / 32767 (mm), every
// probe offset component becomes round(delta / s), so |dequantised - delta| <= s / 2 per
// component, plus the float rounding of q * s (2^-22 |delta|, under 0.03 um at 100 mm):
// reported in FlattenStats::max_offset_error_mm and checked for every offset. Thresholds and leaf
// votes stay float32 (bit-exact). Feature kinds, tree structure and leaf order of the votes are
// preserved, so the flat forest evaluates exactly like the input forest with the dequantised
// offsets (dequantised_forest() builds that forest, for tests).
//
// Limits (flat::kMaxNodes nodes, kMaxDepth split levels, kMaxTrees trees, kMaxJoints joints,
// |offset| <= kMaxOffsetMm, |threshold| <= kMaxThreshold, |vote| <= kMaxVoteMm, weight in [0, 1])
// are checked: a forest beyond one throws Error naming the limit, the tree and the node; nothing
// is ever truncated or clamped.
#pragma once

#include <palmtree/flat_forest.h>
#include <palmtree/forest.h>
#include <palmtree/train/aligned.h>
#include <palmtree/train/forest_train.h>
#include <palmtree/train/pose_model.h>

#include <array>

#include <cstdint>
#include <string>
#include <vector>

// The codegen library (codegen/: this flattener, the .ptm writer, the equivalence check; its
// CLI palmtree-codegen, the platform commands and the tests link it). It works on the
// trainer's types, named here.
namespace palmtree::codegen {

using train::AlignedVector;
using train::Error;
using train::Forest;
using train::PoseModel;

// An owning flat forest (the arrays of FlatForestView).
struct FlatForest {
  AlignedVector<FlatNode> nodes;
  AlignedVector<std::uint32_t> tree_begin;     // num_trees + 1
  AlignedVector<FlatFeature> features;         // quantised encoding, or
  AlignedVector<FlatFeatureF32> features_f32;  // exact encoding
  bool exact = true;
  AlignedVector<LeafVote> leaves;  // num_leaves * num_joints, deduplicated
  std::uint32_t num_joints = 0;
  float offset_step = 0.0f;
  // The compact encoding (flat_forest.h; nodes, features and leaves empty, tree_begin in units).
  bool compact = false;
  AlignedVector<std::uint16_t> units;  // 4 per unit
  AlignedVector<CompactVote> votes;    // joints > 1
  FeatureKind kind = FeatureKind::kNormalDifference;
  float threshold_step = 0.0f;
  float vote_step = 0.0f;
  std::uint32_t compact_nodes = 0;   // splits and leaves
  std::uint32_t compact_leaves = 0;  // leaf units (one joint) or table leaves
  // The dense encoding (flat_forest.h; as compact, with words instead of units, tree_begin in
  // words, offset_step the int8 offsets' step).
  bool dense = false;
  AlignedVector<std::uint32_t> words;
  AlignedVector<std::uint16_t> class_votes;  // instead of votes: a classification forest
  float class_unit = 0.0f;

  std::uint32_t num_trees() const {
    return tree_begin.empty() ? 0 : static_cast<std::uint32_t>(tree_begin.size() - 1);
  }
  std::uint32_t num_leaves() const {
    if (compact || dense) return compact_leaves;
    return num_joints ? static_cast<std::uint32_t>(leaves.size() / num_joints) : 0;
  }
  FlatForestView view() const;
  // Bytes of the arrays (nodes + features + leaves + tree table).
  std::size_t bytes() const;
};

struct FlattenOptions {
  // int16 offsets (16-byte features) instead of exact float32 (32 bytes), rounded to a step of
  // max |offset| / 32767. Without it a forest whose offsets all lie on the training grid
  // (kOffsetGridMm, as trained since 17 Dec 2026) is still written with int16 features, on
  // that grid: exact; any other forest with float32 features.
  bool quantise = false;
  // The compact encoding (12-byte nodes on one-joint forests, flat_forest.h): thresholds as
  // int16 steps of a power of two (max |threshold| / 32767 rounded up), leaf votes as int16 steps
  // of a power of two, weights in 15 (inline) or 16 (table) bits. Lossy: codegen's
  // equivalence check bounds the joints' moves. A forest it cannot encode (splits of two kinds,
  // offsets off the int16 grid, a right child beyond 0x7FFF units) keeps the other encoding
  // (FlattenStats::compact says which).
  bool compact = false;
  // With compact: the dense encoding (10-byte nodes on one-joint forests) for a forest whose
  // offsets are all within +-127 steps of a power-of-two step (as the trainer's 1 mm grid gives
  // them, since 25 Dec 2026); other forests keep 8-byte units (FlattenStats::dense says which).
  bool dense = true;
};

struct FlattenStats {
  std::uint32_t nodes = 0;
  std::uint32_t splits = 0;
  std::uint32_t leaves_in = 0;       // leaves of the input forest
  std::uint32_t leaves_out = 0;      // after deduplication
  std::uint32_t max_depth = 0;       // split levels on the longest path
  float offset_step = 0.0f;          // mm (0: exact encoding)
  float max_offset_abs = 0.0f;       // mm, largest |delta component| of the input
  float max_offset_error_mm = 0.0f;  // measured max |dequantised - delta| (0 when exact)
  bool compact = false;              // written in the compact encoding (or the dense one)
  std::string not_compact;           // why not, when FlattenOptions::compact asked for it
  bool dense = false;                // written in the dense encoding
  std::string not_dense;             // why not, when compact but FlattenOptions::dense asked
  float max_threshold_error = 0.0f;  // compact: max |dequantised - threshold|
  float max_vote_error_mm = 0.0f;    // compact: max |dequantised - vote offset component|
};

// Flattens a validated ForestView (throws Error if it does not validate or exceeds a limit).
// `name` prefixes error messages (e.g. "mcp forest").
FlatForest flatten_forest(const ForestView& forest, const std::string& name = "forest",
                          FlattenStats* stats = nullptr, const FlattenOptions& opts = {});

// The training-side forest with the flat forest's structure and the dequantised offsets: it
// evaluates bit-identically to the flat forest (tests use it to check the runtime layout).
Forest dequantised_forest(const FlatForest& f);

// Every forest of a pose model flattened, with a PoseModelView whose stage forests are the flat
// ones (the other fields as PoseModel::view()). Valid while `m` lives (the normal tree image is
// the model's). Throws Error (naming the stage) if a forest cannot be flattened.
class FlatPoseModel {
 public:
  explicit FlatPoseModel(const PoseModel& m, const FlattenOptions& opts = {});
  FlatPoseModel(const FlatPoseModel&) = delete;
  FlatPoseModel& operator=(const FlatPoseModel&) = delete;
  const PoseModelView& view() const { return view_; }

  struct Entry {
    std::string name;  // "wrist", "mcp", "pip0", ...
    const FlatForest* forest;
    FlattenStats stats;
  };
  // The non-empty forests in file order (wrist, mcp, then per finger pip, dip, tip, finger,
  // then the refinements': palm, fingertips).
  const std::vector<Entry>& entries() const { return entries_; }
  // A stage's flat forest, nullptr when the stage has none (finger: 0..4).
  const FlatForest* wrist() const { return nonempty(wrist_); }
  const FlatForest* mcp() const { return nonempty(mcp_); }
  const FlatForest* pip(int k) const { return nonempty(pip_[static_cast<std::size_t>(k)]); }
  const FlatForest* dip(int k) const { return nonempty(dip_[static_cast<std::size_t>(k)]); }
  const FlatForest* tip(int k) const { return nonempty(tip_[static_cast<std::size_t>(k)]); }
  const FlatForest* finger(int k) const { return nonempty(finger_[static_cast<std::size_t>(k)]); }
  const FlatForest* refine(int j) const { return nonempty(refine_[static_cast<std::size_t>(j)]); }
  const FlatForest* tip_refine(int k) const {
    return nonempty(tip_refine_[static_cast<std::size_t>(k)]);
  }
  const FlatForest* scale() const { return nonempty(scale_); }
  const FlatForest* hand_class() const { return nonempty(hand_class_); }
  const FlatForest* gesture() const { return nonempty(gesture_); }

 private:
  static const FlatForest* nonempty(const FlatForest& f) {
    return f.num_trees() > 0 ? &f : nullptr;
  }
  FlatForest wrist_, mcp_;
  std::array<FlatForest, 5> pip_, dip_, tip_, finger_;
  std::array<FlatForest, 6> refine_;
  std::array<FlatForest, 5> tip_refine_;
  FlatForest scale_, hand_class_, gesture_;
  std::array<FlatForestView, 36> views_{};
  std::vector<Entry> entries_;
  PoseModelView view_;
};

// ---- .ptm files (models/palmtree.fbs, runtime/include/palmtree/model.h) ---------------------

// The .ptm image (32-byte header + flatbuffer) of pose model `m` with the forests of `flat`
// (flattened from m) and default intrinsics K. 16-byte aligned, ready for Model::load.
AlignedVector<std::uint8_t> write_ptm(const PoseModel& m, const FlatPoseModel& flat,
                                      const Intrinsics& K = Intrinsics::msra());
// Rewrites the header's length and CRC-32C for the image's current bytes (tests patch images
// and re-seal them to reach the checks behind the checksum).
void seal_ptm(AlignedVector<std::uint8_t>& image);

// ---- the equivalence check (codegen and tests) ---------------------------------------------

struct PoseComparison {
  int frames = 0;            // frames rendered
  int found = 0;             // frames where both pipelines found a hand
  int found_mismatch = 0;    // frames where only one did (counts as an unbounded move)
  float max_move_mm = 0.f;   // largest distance of a joint between the two pipelines
  float mean_move_mm = 0.f;  // over every joint of the found frames
  int worst_frame = -1;
  int worst_joint = -1;
  bool within(float bound_mm) const { return found_mismatch == 0 && max_move_mm <= bound_mm; }
};

// Runs PosePipeline with model a and with model b on `frames` synthetic frames (SynthGenerator
// with the default SynthConfig and `seed`, 320 x 240) and compares the 21 joints.
PoseComparison compare_pipelines(const PoseModelView& a, const PoseModelView& b, int frames,
                                 std::uint64_t seed);

}  // namespace palmtree::codegen
