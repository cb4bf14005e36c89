// Flat, non-owning view of a trained FCRF regression forest and its evaluation.
//
// Layout (the same arrays the host blob in train/forest_train.h stores):
//  * nodes: all trees' nodes, tree t occupying [tree_begin[t], tree_begin[t + 1]) in pre-order:
//    a split node's LEFT child is the next node, its RIGHT child is node `right` (an absolute
//    index into `nodes`, always > the node's own index and < tree_begin[t + 1]).
//    Go left iff feature value < threshold (so a probe miss, kNormalMiss = 2.0, goes right
//    for any threshold <= 2).
//  * leaves: leaf node's `right` is its leaf index l; leaf l's votes are
//    leaves[l * num_joints + k], k = 0 .. num_joints - 1: the offset o~ (mm, in the input
//    point's local frame) from the point to joint k, and its weight (in [0, 1]).
// A vote for joint k from point p with frame R is at p + R o~.
//
// Call validate() once after loading; evaluate() and friends assume a validated view and then
// never index out of range.
#pragma once

#include <palmtree/features.h>
#include <palmtree/meanshift.h>

#include <Eigen/Core>
#include <cstdint>

namespace palmtree {

inline constexpr std::uint8_t kLeafNode = 0xFF;

struct ForestNode {
  float delta1[3];  // probe offsets, mm, local frame
  float delta2[3];
  float threshold;      // left iff f < threshold
  std::uint32_t right;  // split: absolute index of the right child; leaf: leaf index
  std::uint8_t kind;    // FeatureKind of a split, kLeafNode for a leaf
  std::uint8_t pad[3];
  bool is_leaf() const { return kind == kLeafNode; }
};
static_assert(sizeof(ForestNode) == 36);

struct LeafVote {
  float offset[3];  // mm, local frame
  float weight;     // fraction of the leaf's training offsets near this mode, [0, 1]
};
static_assert(sizeof(LeafVote) == 16);

struct ForestView {
  const ForestNode* nodes = nullptr;
  std::uint32_t num_nodes = 0;
  const std::uint32_t* tree_begin = nullptr;  // num_trees + 1 entries, tree_begin[0] = 0
  std::uint32_t num_trees = 0;
  const LeafVote* leaves = nullptr;  // num_leaves * num_joints entries
  std::uint32_t num_leaves = 0;
  std::uint32_t num_joints = 0;

  // Structural check: sizes, tree ranges, child indices (i < right < tree end, a split is never
  // a tree's last node), leaf indices < num_leaves, known feature kinds, finite values.
  bool validate() const;

  // Leaf index reached in tree t by point p with frame R.
  std::uint32_t evaluate_tree(std::uint32_t t, const FeatureContext& ctx, const Eigen::Vector3f& p,
                              const Eigen::Matrix3f& R) const {
    std::uint32_t i = tree_begin[t];
    while (!nodes[i].is_leaf()) {
      const ForestNode& n = nodes[i];
      const float f =
          evaluate_feature(ctx, static_cast<FeatureKind>(n.kind), p, R, n.delta1, n.delta2);
      i = f < n.threshold ? i + 1 : n.right;
    }
    return nodes[i].right;
  }
  // leaf_out[t] = evaluate_tree(t, ...) for every tree (num_trees entries).
  void evaluate(const FeatureContext& ctx, const Eigen::Vector3f& p, const Eigen::Matrix3f& R,
                std::uint32_t* leaf_out) const {
    for (std::uint32_t t = 0; t < num_trees; ++t) leaf_out[t] = evaluate_tree(t, ctx, p, R);
  }
  const LeafVote* leaf(std::uint32_t l) const {
    return leaves + static_cast<std::size_t>(l) * num_joints;
  }
};

// Evaluates all trees for point p with frame R and pushes, for every joint k with leaf weight
// > min_weight, the vote (p + R o~, point_weight * weight) into per_joint[k] (an array of
// num_joints buffers). Returns the number of votes pushed (dropped ones excluded).
int add_votes(const ForestView& forest, const FeatureContext& ctx, const Eigen::Vector3f& p,
              const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight = 1.0f,
              float min_weight = 0.0f);

}  // namespace palmtree
