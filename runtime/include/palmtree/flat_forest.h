// The flattened runtime layout of an FCRF regression forest (what codegen writes into .ptm
// model files and generated arrays) and its evaluation. See docs/model-format.md.
//
// Layout (all arrays 16-byte aligned, little-endian, used in place from the model image):
//  * nodes: 8-byte FlatNode, all trees' nodes, tree t in [tree_begin[t], tree_begin[t + 1]), in
//    pre-order: a split's LEFT child is the next node, its RIGHT child is `right_offset()`
//    nodes further on (relative, 29 bits, so trees may exceed 64 k nodes). Go left iff
//    feature value < threshold.
//  * features: one entry per split node (in pre-order of the splits), in one of two encodings:
//    - exact (FlatFeatureF32, 32 bytes): the two probe offsets and the threshold as float32,
//      bit-identical to the trained forest;
//    - quantised (FlatFeature, 16 bytes): the offsets as int16 steps of `offset_step` mm
//      (delta = q * offset_step), the threshold float32.
//    Exactly one of `features` / `features_f32` is set.
//  * leaves: a leaf node's `index` points into the deduplicated leaf table; leaf l's votes are
//    leaves[l * num_joints + k] (LeafVote of forest.h: offset o~ in mm, weight in [0, 1]).
//
// The compact encoding (added 24 Dec 2026; `units` set, nodes / features / leaves unset): one
// array of 8-byte units (4 x u16) in pre-order, every split of the forest of one feature kind
// (`kind`):
//  * a split is 2 units: u[0] = the right child's offset in units (3 .. 0x7FFF; bit 15 clear),
//    u[1] = the threshold as int16 steps of `threshold_step`, u[2..4] = delta1 and u[5..7] =
//    delta2 as int16 steps of `offset_step`. Its left child is the unit 2 further on.
//  * a leaf is 1 unit, u[0] bit 15 set. With one joint the vote is inline: u[0] = 0x8000 |
//    round(weight * 32767), u[1..3] = the offset as int16 steps of `vote_step`. With more, u[1]
//    = 0 and u[2..3] = a little-endian u32 index into `votes` (num_joints CompactVotes a leaf).
//  So a one-joint forest takes (16 + 8) / 2 = 12 bytes a node. tree_begin counts units, and the
//  leaf "index" the traversals return is the leaf's unit (read it with vote()).
//
// The dense encoding (added 25 Dec 2026; `words` set, nodes / features / leaves / units unset):
// the compact encoding with int8 probe offsets in 4-byte words, for a forest of one feature kind
// whose offsets are within +-127 steps of a power-of-two step (the trainer's 1 mm grid):
//  * a split is 3 words: w[0] = the right child's distance in words (4 .. 2^28; bit 31 clear),
//    w[1] = the threshold as int16 steps of `threshold_step` (bits 0-15), then delta1 x and y
//    as int8 steps of `offset_step` (bits 16-23, 24-31); w[2] = delta1 z, delta2 x, y, z as
//    int8 (bits 0-7, ..., 24-31). Its left child is the word 3 further on.
//  * a leaf has bit 31 of w[0] set. With one joint it is 2 words, the vote inline: w[0] =
//    0x80000000 | round(weight * 32767) << 16 | the offset's x, w[1] = its y | z << 16 (int16
//    steps of `vote_step`). With more, 1 word: w[0] = 0x80000000 | an index into `votes`.
//  So a one-joint forest takes (12 + 8) / 2 = 10 bytes a node and the 5-joint MCP forest
//  (12 + 4 + 40) / 2 = 28. tree_begin counts words; the leaf "index" is the leaf's word.
//  A dense forest of several joints whose every vote is (0, 0, 0) or (class_unit, 0, 0) (the
//  classification forests: gestures) may instead have `class_votes`, one u16 a joint: bit 15
//  the offset (class_unit along x, else 0), bits 0-14 the weight * 32767 (2 bytes a vote).
// Features are evaluated by features.h's rules (same probes, same miss values); only the probe
// offsets are the dequantised ones.
//
// Call validate() (or check()) once after loading; evaluation assumes a validated view and
// then never indexes out of range.
#pragma once

#include <palmtree/features.h>
#include <palmtree/forest.h>
#include <palmtree/meanshift.h>
#include <palmtree/traversal.h>

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>

namespace palmtree {

namespace flat {
inline constexpr std::uint32_t kLeafBit = 1u << 31;  // FlatNode::link: leaf
inline constexpr std::uint32_t kKindShift = 29;      // FlatNode::link bits 29-30: FeatureKind
inline constexpr std::uint32_t kKindMask = 3u << kKindShift;
inline constexpr std::uint32_t kOffsetMask = (1u << kKindShift) - 1;  // right-child offset
inline constexpr std::uint32_t kMaxNodes = 1u << 28;                  // per forest
inline constexpr std::uint32_t kMaxDepth = 64;  // split levels on any root-to-leaf path
inline constexpr std::uint32_t kMaxTrees = 64;
inline constexpr std::uint32_t kMaxJoints = 64;
inline constexpr int kOffsetSteps = 32767;      // |q| <= this
inline constexpr float kMaxOffsetMm = 1000.0f;  // |delta component| = |q| * step <= this
// A nonzero |delta component| (and offset_step) is at least this, 2^-60 mm: its square stays a
// normal float, so the normal direction's |delta2| is the same where subnormals flush to zero
// (armv7 NEON) and where they do not.
inline constexpr float kMinOffsetMm = 0x1p-60f;
inline constexpr float kMaxThreshold = 1.0e6f;  // |threshold|
inline constexpr float kMaxVoteMm = 10000.0f;   // |leaf offset component|
inline constexpr std::size_t kAlign = 16;       // every array's alignment
inline constexpr int kLanes = 16;               // lock-step lanes (point, tree) per batch
// The compact encoding (see the top of this file).
inline constexpr std::uint16_t kUnitLeaf = 0x8000;       // u[0] bit 15: a leaf unit
inline constexpr std::uint32_t kUnitMaxOffset = 0x7FFF;  // a split's right-child offset, units
inline constexpr float kInlineWeightSteps = 32767.0f;    // one-joint leaf: weight * this
inline constexpr float kTableWeightSteps = 32767.0f;     // CompactVote::weight / this
// The dense encoding (see the top of this file).
inline constexpr std::uint32_t kWordLeaf = 1u << 31;           // w[0] bit 31: a leaf
inline constexpr int kByteOffsetSteps = 127;                   // |int8 offset| <= this
inline constexpr std::uint32_t kWordMaxIndex = kWordLeaf - 1;  // a table leaf's vote index
}  // namespace flat

struct FlatNode {
  std::uint32_t index;  // split: feature index; leaf: leaf index (deduplicated table)
  std::uint32_t link;   // split: kind << 29 | right-child offset (>= 2); leaf: kLeafBit
  bool is_leaf() const { return (link & flat::kLeafBit) != 0; }
  std::uint32_t right_offset() const { return link & flat::kOffsetMask; }
  std::uint32_t kind() const { return (link & flat::kKindMask) >> flat::kKindShift; }
};
static_assert(sizeof(FlatNode) == 8);

struct alignas(16) FlatFeature {
  std::int16_t d1[3];  // probe offsets, steps of offset_step mm, local frame
  std::int16_t d2[3];
  float threshold;  // go left iff f < threshold
};
static_assert(sizeof(FlatFeature) == 16);

struct alignas(16) FlatFeatureF32 {
  float d1[3];  // probe offsets, mm, local frame
  float d2[3];
  float threshold;         // go left iff f < threshold
  std::uint32_t reserved;  // 0
};
static_assert(sizeof(FlatFeatureF32) == 32);

// A vote of the compact encoding's table (forests of several joints): 8 bytes.
struct CompactVote {
  std::int16_t offset[3];  // steps of vote_step mm, local frame
  std::uint16_t weight;    // weight * 32767
};
static_assert(sizeof(CompactVote) == 8);

struct FlatForestView {
  const FlatNode* nodes = nullptr;
  std::uint32_t num_nodes = 0;
  const std::uint32_t* tree_begin = nullptr;  // num_trees + 1 entries, [0] = 0, [T] = num_nodes
  std::uint32_t num_trees = 0;
  const FlatFeature* features = nullptr;         // quantised encoding, or
  const FlatFeatureF32* features_f32 = nullptr;  // exact encoding
  std::uint32_t num_features = 0;
  const LeafVote* leaves = nullptr;  // num_leaves * num_joints
  std::uint32_t num_leaves = 0;
  std::uint32_t num_joints = 0;
  float offset_step = 0.0f;  // mm per quantisation step (quantised encoding; 0 when exact)
  // The compact encoding (nodes, features and leaves null): num_units 8-byte units; tree_begin
  // counts units; num_nodes counts the nodes (splits and leaves); num_leaves the leaf units
  // (one joint) or the `votes` table's leaves (several joints).
  const std::uint16_t* units = nullptr;
  std::uint32_t num_units = 0;
  FeatureKind kind = FeatureKind::kNormalDifference;  // every split's
  float threshold_step = 0.0f;                        // mm (depth) or 1 (normals) per step
  float vote_step = 0.0f;                             // mm per step of a vote offset
  const CompactVote* votes = nullptr;                 // num_leaves * num_joints (joints > 1)
  // The dense encoding (nodes, features, leaves and units null; kind, the steps, votes and the
  // counts as in the compact one): num_words 4-byte words; tree_begin counts words.
  const std::uint32_t* words = nullptr;
  std::uint32_t num_words = 0;
  // Dense forests of several joints: the class-vote table instead of `votes` (num_leaves *
  // num_joints u16) and its one offset, mm along x.
  const std::uint16_t* class_votes = nullptr;
  float class_unit = 0.0f;
  bool exact() const { return features_f32 != nullptr; }
  bool compact() const { return units != nullptr; }
  bool dense() const { return words != nullptr; }

  // Semantic check: pointers set (one feature encoding) and 16-byte aligned (nodes: 8), sizes
  // and counts within the
  // limits above, tree ranges, every tree a well-formed pre-order tree (right child forward,
  // exactly after the left subtree, in range, depth <= kMaxDepth), known feature kinds,
  // feature and leaf indices in range, offsets, thresholds and votes finite and bounded.
  // Returns nullptr when valid, else a static message naming the field; *where (optional)
  // receives the offending node / feature / leaf / tree index.
  const char* check(std::uint32_t* where = nullptr) const;
  bool validate() const { return check() == nullptr; }

  // Vote k of the leaf a traversal returned (any encoding).
  LeafVote vote(std::uint32_t l, std::uint32_t k) const {
    LeafVote v;
    std::uint32_t t = 0;  // the vote table's leaf
    if (dense()) {
      const std::uint32_t* w = words + l;
      if (num_joints == 1) {
        const auto i16 = [](std::uint32_t x) {
          return static_cast<float>(static_cast<std::int16_t>(x & 0xFFFF));
        };
        v.offset[0] = i16(w[0]) * vote_step;
        v.offset[1] = i16(w[1]) * vote_step;
        v.offset[2] = i16(w[1] >> 16) * vote_step;
        v.weight = static_cast<float>((w[0] >> 16) & 0x7FFF) / flat::kInlineWeightSteps;
        return v;
      }
      t = w[0] & flat::kWordMaxIndex;
      if (class_votes != nullptr) {
        const std::uint16_t q = class_votes[static_cast<std::size_t>(t) * num_joints + k];
        v.offset[0] = (q & 0x8000) != 0 ? class_unit : 0.0f;
        v.offset[1] = v.offset[2] = 0.0f;
        v.weight = static_cast<float>(q & 0x7FFF) / flat::kTableWeightSteps;
        return v;
      }
    } else if (!compact()) {
      return leaves[static_cast<std::size_t>(l) * num_joints + k];
    } else {
      const std::uint16_t* u = units + 4 * static_cast<std::size_t>(l);
      if (num_joints == 1) {
        for (int c = 0; c < 3; ++c)
          v.offset[c] = static_cast<float>(static_cast<std::int16_t>(u[1 + c])) * vote_step;
        v.weight = static_cast<float>(u[0] & 0x7FFF) / flat::kInlineWeightSteps;
        return v;
      }
      t = static_cast<std::uint32_t>(u[2]) | (static_cast<std::uint32_t>(u[3]) << 16);
    }
    const CompactVote& q = votes[static_cast<std::size_t>(t) * num_joints + k];
    for (int c = 0; c < 3; ++c) v.offset[c] = static_cast<float>(q.offset[c]) * vote_step;
    v.weight = static_cast<float>(q.weight) / flat::kTableWeightSteps;
    return v;
  }
  // Leaf l's votes (the uncompressed encodings only: compact() and dense() forests have no
  // LeafVote table).
  const LeafVote* leaf(std::uint32_t l) const {
    return leaves + static_cast<std::size_t>(l) * num_joints;
  }
  float dequantise(std::int16_t q) const { return static_cast<float>(q) * offset_step; }

  // Leaf index reached in tree t (one point at a time; the reference the lock-step paths
  // match exactly).
  std::uint32_t evaluate_tree(std::uint32_t t, const FeatureContext& ctx, const Eigen::Vector3f& p,
                              const Eigen::Matrix3f& R) const;
};

// Evaluates all trees for point p with frame R (one after the other) and pushes, for every
// joint k with leaf weight > min_weight, the vote (p + R o~, point_weight * weight) into
// per_joint[k]. Same semantics and vote order as forest.h's add_votes. Returns the votes pushed.
int add_votes(const FlatForestView& forest, const FeatureContext& ctx, const Eigen::Vector3f& p,
              const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight = 1.f,
              float min_weight = 0.f);

// How evaluate_batch runs: see palmtree/traversal.h (every choice gives the same leaves).

// Leaf indices of n points: leaf_out[i * num_trees + t]. Point i has frame R[i * r_stride]
// (r_stride 0: one shared frame). Points and trees go through the forest together (see
// Traversal). Results identical to evaluate_tree.
void evaluate_batch(const FlatForestView& forest, const FeatureContext& ctx,
                    const Eigen::Vector3f* p, const Eigen::Matrix3f* R, int r_stride, int n,
                    std::uint32_t* leaf_out, Traversal how = Traversal::kAuto);

// add_votes for n points (frames as in evaluate_batch), evaluated in lock-step batches; the
// votes are pushed in the order of n successive add_votes calls, so the result is identical.
int add_votes_batch(const FlatForestView& forest, const FeatureContext& ctx,
                    const Eigen::Vector3f* p, const Eigen::Matrix3f* R, int r_stride, int n,
                    VoteBuffer* per_joint, float point_weight = 1.f, float min_weight = 0.f,
                    Traversal how = Traversal::kAuto);

}  // namespace palmtree
