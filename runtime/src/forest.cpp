#include <palmtree/forest.h>

#include <cmath>

namespace palmtree {

bool ForestView::validate() const {
  if (nodes == nullptr || tree_begin == nullptr || leaves == nullptr) return false;
  if (num_trees == 0 || num_nodes == 0 || num_leaves == 0 || num_joints == 0) return false;
  if (num_joints > 64) return false;
  if (tree_begin[0] != 0 || tree_begin[num_trees] != num_nodes) return false;
  for (std::uint32_t t = 0; t < num_trees; ++t) {
    const std::uint32_t b = tree_begin[t];
    const std::uint32_t e = tree_begin[t + 1];
    if (!(b < e)) return false;
    for (std::uint32_t i = b; i < e; ++i) {
      const ForestNode& n = nodes[i];
      if (n.is_leaf()) {
        if (n.right >= num_leaves) return false;
        continue;
      }
      if (n.kind != static_cast<std::uint8_t>(FeatureKind::kNormalDifference) &&
          n.kind != static_cast<std::uint8_t>(FeatureKind::kDepthDifference) &&
          n.kind != static_cast<std::uint8_t>(FeatureKind::kNormalDirection)) {
        return false;
      }
      if (i + 1 >= e || n.right <= i + 1 || n.right >= e) return false;
      for (int c = 0; c < 3; ++c) {
        if (!std::isfinite(n.delta1[c]) || !std::isfinite(n.delta2[c])) return false;
        // Nonzero offsets of at least 2^-60 mm (flat_forest.h, flat::kMinOffsetMm).
        for (const float d : {n.delta1[c], n.delta2[c]})
          if (d != 0.0f && !(std::fabs(d) >= 0x1p-60f)) return false;
      }
      if (std::isnan(n.threshold)) return false;
    }
  }
  const std::size_t nv = static_cast<std::size_t>(num_leaves) * num_joints;
  for (std::size_t i = 0; i < nv; ++i) {
    const LeafVote& v = leaves[i];
    if (!std::isfinite(v.offset[0]) || !std::isfinite(v.offset[1]) || !std::isfinite(v.offset[2]) ||
        !std::isfinite(v.weight) || v.weight < 0.0f) {
      return false;
    }
  }
  return true;
}

int add_votes(const ForestView& forest, const FeatureContext& ctx, const Eigen::Vector3f& p,
              const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight,
              float min_weight) {
  int pushed = 0;
  for (std::uint32_t t = 0; t < forest.num_trees; ++t) {
    const LeafVote* lv = forest.leaf(forest.evaluate_tree(t, ctx, p, R));
    for (std::uint32_t k = 0; k < forest.num_joints; ++k) {
      if (!(lv[k].weight > min_weight)) continue;
      const Eigen::Vector3f o(lv[k].offset[0], lv[k].offset[1], lv[k].offset[2]);
      if (per_joint[k].push(p + R * o, point_weight * lv[k].weight)) ++pushed;
    }
  }
  return pushed;
}

}  // namespace palmtree
