// Host learner for the frame conditioned regression forests (FCRF, paper sec. 4) and the
// owning forest container with its binary blob format.
//
// A training sample is an input point p of some frame (a FeatureContext), its local frame R
// and the offsets to the K joints of the stage in that local frame, o~_k = R^T (joint_k - p).
// Splits use one feature kind (normal or depth difference, features.h) with random probe
// offsets; the objective is the reduction of the offsets' sum of squared deviations, i.e. the
// sum over the K joints of the trace of the covariance times the count (a unimodal Gaussian
// per node, as in Shotton et al.). Leaves store, per joint, the mean-shift mode of their
// offsets (Gaussian kernel) and a weight: the fraction of the leaf's offsets within one
// bandwidth of that mode.
//
// Data parallel and deterministic (docs/training.md): trees grow a level at a time. Every node
// draws its candidate features from its own seed (seed, tree, path from the root). Every
// choice about samples (bagging copies, the split-search subsample, the threshold pivots, the
// leaf subsample) is made on hashes of the samples' global ids, never on their positions.
// Split statistics are integers (offsets in 1/64 mm steps) summed over the ranks of a Comm,
// and each leaf's samples are gathered, in key order, to one rank for its mean shift. So the
// forest, and serialize()'s bytes, are identical for any number of ranks and threads, given
// the same samples and ids.
#pragma once

#include <palmtree/features.h>
#include <palmtree/forest.h>
#include <palmtree/train/comm.h>
#include <palmtree/train/frame.h>

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace palmtree::train {

struct ForestSample {
  std::uint32_t context = 0;  // index into ForestTrainSet::contexts
  Eigen::Vector3f p = Eigen::Vector3f::Zero();
  Eigen::Matrix3f R = Eigen::Matrix3f::Identity();
};

struct ForestTrainSet {
  // Non-owning views of each training frame's buffers (depth, normals, mask): the caller
  // keeps the buffers alive while training. Crops (u0, v0, width, height) save memory.
  std::vector<FeatureContext> contexts;
  std::vector<ForestSample> samples;
  int num_joints = 1;
  std::vector<float> targets;  // samples.size() * num_joints * 3, o~ (mm), joint-major per sample
  // Each sample's global id, unique over every rank's set (empty: the sample's index, for one
  // rank only). The trainer's random choices about a sample hash its id.
  std::vector<std::uint64_t> ids;

  std::uint32_t add_context(const FeatureContext& c) {
    contexts.push_back(c);
    return static_cast<std::uint32_t>(contexts.size() - 1);
  }
  // Adds a sample given the joints in camera coordinates (num_joints of them): the targets are
  // rotated into the local frame, o~ = R^T (joint - p).
  void add(std::uint32_t context, const Eigen::Vector3f& p, const Eigen::Matrix3f& R,
           const Eigen::Vector3f* joints);
  // Adds a sample with offsets already in the local frame (num_joints * 3 floats).
  void add_local(std::uint32_t context, const Eigen::Vector3f& p, const Eigen::Matrix3f& R,
                 const float* local_offsets);
  std::size_t size() const { return samples.size(); }
};

// The probe-offset storage grid: 1/64 mm (int16 steps cover +-512 mm). The forest blob and the
// flat layout store offsets as int16 steps of it.
inline constexpr float kOffsetGridMm = 1.0f / 64.0f;
// A coarser grid for the .ptm's dense encoding (10-byte nodes; runtime flat_forest.h): 1 mm, a
// multiple of the storage grid, so that the offset range's +-100 mm are int8 steps. Not the
// pose stages' default: on 8,000 frames it cost 0.8 and 1.7 mm of cross-model error over two
// seeds (docs/model-format.md, "The dense encoding"); the gesture forest's default (train-gesture).
inline constexpr float kCompactOffsetGridMm = 1.0f;

// The compact grids (the .ptm's compact encoding stores values on them exactly: int16 steps of
// a power of two; runtime/include/palmtree/flat_forest.h): split thresholds of the normal
// features (values in [-1, 1], 2 for a miss) on 2^-13, of the depth difference on 2^-4 mm,
// leaf vote offsets on 2^-5 mm (+-1 m), vote weights on k / 32767.
inline constexpr float kNormalThresholdGrid = 0x1p-13f;
inline constexpr float kDepthThresholdGridMm = 0x1p-4f;
inline constexpr float kVoteGridMm = 0x1p-5f;
inline constexpr float kWeightGridSteps = 32767.0f;
// v on `grid`: the nearest multiple (exact in float for a power-of-two grid), within 32767
// steps (clamped beyond), +0 for zero.
float snap_to_grid(float v, float grid);

struct ForestTrainParams {
  int num_trees = 3;
  int max_depth = 20;               // root has depth 0; nodes at max_depth become leaves
  int min_samples_leaf = 20;        // nodes with fewer than 2x this many samples become leaves
  int candidate_features = 300;     // random (delta1, delta2) pairs tried per node
  int thresholds_per_feature = 10;  // thresholds drawn from the node's feature values
  float offset_range = 100.0f;      // mm: probe offsets uniform in [-r, r]^3 (local frame)
  // Probe offsets are drawn on a grid of this step (mm; 0: continuous). On a power-of-two grid
  // of at least kOffsetGridMm every offset is q * kOffsetGridMm exactly with |q| <= 32767, so the
  // forest blob and the flat layout store it as int16 without loss (docs/fcrf.md); on the
  // 1 mm grid (kCompactOffsetGridMm) with offset_range <= 127 mm also as int8 steps (the dense
  // encoding).
  float offset_grid = kOffsetGridMm;
  // Thresholds and leaf votes on the compact grids above (exact in the compact encoding).
  bool compact_grid = true;
  float zero_delta_fraction = 0.25f;  // probability that delta1 = 0 (probe at p itself)
  float mixed_depth_fraction = 0.5f;  // kMixed, kDirectionDepth: share of depth candidates
  int max_split_samples = 2048;       // split search on at most this many random node samples
  float sample_fraction = 1.0f;       // per tree, a random subset of this fraction of samples
  // Bagging (Breiman 1996): each tree trains on sample_fraction * N samples drawn with
  // replacement (a bootstrap replicate; about 63 % of the samples distinct at fraction 1),
  // instead of a subset without replacement.
  bool bootstrap = false;
  float leaf_bandwidth = 15.0f;  // mm, Gaussian sigma of the leaf mean shift
  int max_leaf_samples = 512;    // leaf mean shift on at most this many offsets
  int num_threads = 0;           // 0: std::thread::hardware_concurrency()
  std::uint64_t seed = 1;
};

struct ForestTrainStats {
  std::size_t nodes = 0;
  std::size_t leaves = 0;
  int depth_reached = 0;
  double feature_evaluations = 0.0;  // split search + partitioning
  double seconds = 0.0;              // wall clock
  int threads = 1;
  int ranks = 1;
  std::uint64_t allreduce_calls = 0, allreduce_bytes = 0;  // this rank's, over its Comm's life
};

// Called with (samples settled in leaves so far, total over all trees); from worker threads,
// serialised by a lock; keep it quick.
using ForestProgress = std::function<void(std::size_t done, std::size_t total)>;

// An owning forest: the arrays of ForestView (see runtime forest.h for the layout).
struct Forest {
  std::vector<ForestNode> nodes;
  std::vector<std::uint32_t> tree_begin;  // num_trees + 1
  std::vector<LeafVote> leaves;           // num_leaves * num_joints
  std::uint32_t num_joints = 0;

  std::uint32_t num_trees() const {
    return tree_begin.empty() ? 0 : static_cast<std::uint32_t>(tree_begin.size() - 1);
  }
  std::uint32_t num_leaves() const {
    return num_joints ? static_cast<std::uint32_t>(leaves.size() / num_joints) : 0;
  }
  ForestView view() const;

  // Blob, all fields little-endian:
  //   char[4] "PTFR", u32 version (1), u32 num_trees, u32 num_nodes, u32 num_leaves,
  //   u32 num_joints, u32 tree_begin[num_trees + 1],
  //   num_nodes x 36-byte node {f32 delta1[3], f32 delta2[3], f32 threshold, u32 right,
  //                             u8 kind, u8 pad[3] = 0},
  //   num_leaves * num_joints x 16-byte vote {f32 offset[3], f32 weight}.
  // Nothing follows. deserialize() checks sizes and ForestView::validate(), throws Error.
  std::vector<std::uint8_t> serialize() const;
  static Forest deserialize(const std::uint8_t* data, std::size_t size);
  void save(const std::string& path) const;
  static Forest load(const std::string& path);
};

// A split node's six offsets as kOffsetGridMm steps: true when every one is q * kOffsetGridMm
// bit for bit with |q| <= 32767 (then q holds them: delta1, delta2); false for a leaf or an
// offset off the grid. The forest blob and the flat layout store such nodes as int16.
bool offsets_on_grid(const ForestNode& n, std::int16_t q[6]);

// The one class offset U of a classification forest's votes (several joints, every vote
// (+0, +0, +0) or (U, +0, +0) with 0 < U <= flat::kMaxVoteMm (10000 mm), as the gesture forest's):
// U, else 0. Such votes are stored as class votes, 2 bytes each (the forest blob; the .ptm's dense
// encoding).
float class_vote_unit(const LeafVote* votes, std::size_t n, std::uint32_t joints);

// Trains a forest. Throws Error on inconsistent input (no samples, bad context index, a
// context unusable for the feature kind, wrong target count, non-finite targets).
// With SplitFeatures::kMixed each candidate split is a depth difference with probability
// params.mixed_depth_fraction, else a normal difference; the contexts must allow both. With
// SplitFeatures::kDirection every split is a normal direction (features.h); with
// kDirectionDepth each candidate is a depth difference with probability
// params.mixed_depth_fraction, else a normal direction.
// With a Comm of several ranks, every rank calls it with its own shard of the samples (ids
// set) and the same params, and gets the same forest.
// The forest's leaf votes on the compact grids (kVoteGridMm, kWeightGridSteps).
void snap_leaves(Forest& f);

// Merges sibling leaves whose votes lie within max_mm of each other (for every joint: the
// distance between the two offsets), bottom up, so that a split whose children were merged can
// be merged in turn: the split and its two leaves become one leaf whose vote per joint is the
// two offsets' mean weighted by their weights (the plain mean when both weigh 0) and whose
// weight is the two weights' mean. A leaf merged k levels up lies within k max_mm of each vote
// it replaces. The votes stay on the compact grids when `compact` (snap_leaves' rule).
// Returns the number of splits removed (each removes one split and one leaf). For a byte
// budget on a model file (palmtree-codegen --max-bytes); max_mm 0 merges only equal votes.
std::size_t merge_similar_leaves(Forest& f, float max_mm, bool compact = true);

Forest train_forest(const ForestTrainSet& set, SplitFeatures features,
                    const ForestTrainParams& params, const ForestProgress& progress = {},
                    ForestTrainStats* stats = nullptr, Comm* comm = nullptr);
inline Forest train_forest(const ForestTrainSet& set, FeatureKind kind,
                           const ForestTrainParams& params, const ForestProgress& progress = {},
                           ForestTrainStats* stats = nullptr) {
  return train_forest(set, split_features(kind), params, progress, stats);
}

}  // namespace palmtree::train
