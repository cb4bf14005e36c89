#include <palmtree/codegen/flatten.h>
#include <palmtree/crc32c.h>
#include <palmtree/model.h>
#include <palmtree/palmtree_generated.h>
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <string>
#include <unordered_map>

namespace palmtree::codegen {

using namespace palmtree::train;

namespace {

[[noreturn]] void fail(const std::string& name, const std::string& what) {
  throw Error(name + ": " + what);
}

std::string at_node(std::uint32_t t, std::uint32_t i) {
  return " (tree " + std::to_string(t) + ", node " + std::to_string(i) + ")";
}

// The smallest power of two s (at least 2^-60) with max_abs <= 32767 s.
float pow2_step(float max_abs) {
  float s = flat::kMinOffsetMm;
  while (s * static_cast<float>(flat::kOffsetSteps) < max_abs) s *= 2.0f;
  return s;
}

std::int16_t to_steps(float v, float step) {
  const long q = std::lround(v / step);
  return static_cast<std::int16_t>(std::clamp<long>(q, -flat::kOffsetSteps, flat::kOffsetSteps));
}

// The dense encoding's offset step for a quantised forest: offset_step * 2^j for the smallest j
// that puts every offset within +-127 steps; true when 2^j divides every offset's int16 steps
// (a forest without splits, or with only zero offsets: j = 0).
bool dense_step(const FlatForest& f, int* shift) {
  int max_q = 0, divides = 15;  // 2^divides divides every offset
  for (const FlatFeature& ft : f.features)
    for (int c = 0; c < 6; ++c) {
      const int q = c < 3 ? ft.d1[c] : ft.d2[c - 3];
      max_q = std::max(max_q, std::abs(q));
      while (divides > 0 && q % (1 << divides) != 0) --divides;
    }
  int j = 0;
  while ((max_q >> j) > flat::kByteOffsetSteps) ++j;
  *shift = j;
  return j <= divides;
}

std::uint32_t u16(std::int16_t q) { return static_cast<std::uint16_t>(q); }

// The int8 of q / 2^shift (exact: dense_step checked it), at bit `at` of a word.
std::uint32_t byte_at(std::int16_t q, int shift, int at) {
  return static_cast<std::uint32_t>(static_cast<std::uint8_t>(static_cast<std::int8_t>(q >> shift)))
         << at;
}

// Rewrites a quantised flat forest in the compact encoding, or in the dense one when `dense`
// and its offsets allow (flat_forest.h); returns "" or why it cannot be compact.
std::string make_compact(FlatForest& f, FlattenStats& st, bool lossy, bool dense) {
  if (f.exact) return "its offsets are not on an int16 grid (exact encoding)";
  const std::size_t n = f.nodes.size();
  bool have_kind = false;
  std::uint32_t kind = 0;
  float max_thr = 0.0f, max_vote = 0.0f;
  for (const FlatNode& nd : f.nodes) {
    if (nd.is_leaf()) continue;
    if (have_kind && nd.kind() != kind) return "its splits are of more than one feature kind";
    have_kind = true;
    kind = nd.kind();
    max_thr = std::max(max_thr, std::fabs(f.features[nd.index].threshold));
  }
  for (const LeafVote& lv : f.leaves)
    for (int c = 0; c < 3; ++c) max_vote = std::max(max_vote, std::fabs(lv.offset[c]));
  const float ts = pow2_step(max_thr), vs = pow2_step(max_vote);
  if (ts * static_cast<float>(flat::kOffsetSteps) > flat::kMaxThreshold)
    return "a threshold is beyond the compact range";
  if (vs * static_cast<float>(flat::kOffsetSteps) > flat::kMaxVoteMm)
    return "a leaf vote is beyond the compact range";
  if (!lossy) {
    // Exact only: every threshold, vote offset and weight must come back bit for bit (as the
    // trainer's compact grids give them, forest_train.h).
    for (const FlatFeature& ft : f.features)
      if (static_cast<float>(to_steps(ft.threshold, ts)) * ts != ft.threshold)
        return "its thresholds are off the compact grid (trained before 24 Dec 2026?; "
               "--quantise allows a lossy compact encoding)";
    for (const LeafVote& lv : f.leaves) {
      for (int c = 0; c < 3; ++c)
        if (static_cast<float>(to_steps(lv.offset[c], vs)) * vs != lv.offset[c])
          return "its leaf votes are off the compact grid (--quantise allows a lossy compact "
                 "encoding)";
      if (static_cast<float>(std::lround(lv.weight * flat::kInlineWeightSteps)) /
              flat::kInlineWeightSteps !=
          lv.weight)
        return "its leaf weights are off the k / 32767 grid (--quantise allows a lossy "
               "compact encoding)";
    }
  }
  int shift = 0;
  if (dense && !dense_step(f, &shift)) {
    st.not_dense = "its offsets are beyond +-127 steps of every power-of-two step";
    dense = false;
  }
  const bool table = f.num_joints > 1;
  // Each node's unit or word: a split takes 2 units or 3 words, a leaf 1 unit, or 2 words (one
  // joint) or 1.
  const std::uint32_t split_size = dense ? 3u : 2u, leaf_size = dense && !table ? 2u : 1u;
  std::vector<std::uint32_t> pos(n + 1, 0);
  for (std::size_t i = 0; i < n; ++i)
    pos[i + 1] = pos[i] + (f.nodes[i].is_leaf() ? leaf_size : split_size);
  if (pos[n] > flat::kMaxNodes) return "more than 2^28 units";
  AlignedVector<std::uint16_t> units(dense ? 0 : 4 * static_cast<std::size_t>(pos[n]), 0);
  AlignedVector<std::uint32_t> words(dense ? pos[n] : 0, 0);
  float thr_err = 0.0f, vote_err = 0.0f;
  auto vote_q = [&](float v) {
    const std::int16_t q = to_steps(v, vs);
    vote_err = std::max(vote_err, std::fabs(static_cast<float>(q) * vs - v));
    return q;
  };
  for (std::size_t i = 0; i < n; ++i) {
    const FlatNode& nd = f.nodes[i];
    std::uint16_t* u = dense ? nullptr : units.data() + 4 * static_cast<std::size_t>(pos[i]);
    std::uint32_t* w = dense ? words.data() + pos[i] : nullptr;
    if (nd.is_leaf()) {
      if (table) {
        if (dense) {
          w[0] = flat::kWordLeaf | nd.index;  // index < 2^28 (kMaxNodes)
        } else {
          u[0] = flat::kUnitLeaf;
          u[2] = static_cast<std::uint16_t>(nd.index & 0xFFFF);
          u[3] = static_cast<std::uint16_t>(nd.index >> 16);
        }
      } else {
        const LeafVote& lv = f.leaves[nd.index];
        const auto wq =
            static_cast<std::uint16_t>(std::lround(lv.weight * flat::kInlineWeightSteps));
        const std::int16_t q[3] = {vote_q(lv.offset[0]), vote_q(lv.offset[1]),
                                   vote_q(lv.offset[2])};
        if (dense) {
          w[0] = flat::kWordLeaf | static_cast<std::uint32_t>(wq) << 16 | u16(q[0]);
          w[1] = u16(q[1]) | u16(q[2]) << 16;
        } else {
          u[0] = static_cast<std::uint16_t>(flat::kUnitLeaf | wq);
          for (int c = 0; c < 3; ++c) u[1 + c] = static_cast<std::uint16_t>(q[c]);
        }
      }
      continue;
    }
    const std::uint32_t off = pos[i + nd.right_offset()] - pos[i];
    if (!dense && off > flat::kUnitMaxOffset)
      return "a right child lies " + std::to_string(off) + " units on (more than 0x7FFF)";
    const FlatFeature& ft = f.features[nd.index];
    const std::int16_t tq = to_steps(ft.threshold, ts);
    thr_err = std::max(thr_err, std::fabs(static_cast<float>(tq) * ts - ft.threshold));
    if (dense) {
      w[0] = off;
      w[1] = u16(tq) | byte_at(ft.d1[0], shift, 16) | byte_at(ft.d1[1], shift, 24);
      w[2] = byte_at(ft.d1[2], shift, 0) | byte_at(ft.d2[0], shift, 8) |
             byte_at(ft.d2[1], shift, 16) | byte_at(ft.d2[2], shift, 24);
    } else {
      u[0] = static_cast<std::uint16_t>(off);
      u[1] = static_cast<std::uint16_t>(tq);
      for (int c = 0; c < 3; ++c) {
        u[2 + c] = static_cast<std::uint16_t>(ft.d1[c]);
        u[5 + c] = static_cast<std::uint16_t>(ft.d2[c]);
      }
    }
  }
  AlignedVector<CompactVote> votes;
  AlignedVector<std::uint16_t> class_votes;
  // A classification forest (the gesture forest's votes): dense, its votes as one u16 each.
  const float class_unit =
      dense ? class_vote_unit(f.leaves.data(), f.leaves.size(), f.num_joints) : 0.0f;
  const bool classes = class_unit > 0.0f;
  if (classes) {
    class_votes.resize(f.leaves.size());
    for (std::size_t j = 0; j < f.leaves.size(); ++j)
      class_votes[j] =
          static_cast<std::uint16_t>((f.leaves[j].offset[0] > 0.0f ? 0x8000 : 0) |
                                     std::lround(f.leaves[j].weight * flat::kTableWeightSteps));
  } else if (table) {
    votes.resize(f.leaves.size());
    for (std::size_t j = 0; j < f.leaves.size(); ++j) {
      const LeafVote& lv = f.leaves[j];
      for (int c = 0; c < 3; ++c) votes[j].offset[c] = vote_q(lv.offset[c]);
      votes[j].weight =
          static_cast<std::uint16_t>(std::lround(lv.weight * flat::kTableWeightSteps));
    }
  }
  std::uint32_t leaf_nodes = 0;
  for (const FlatNode& nd : f.nodes) leaf_nodes += nd.is_leaf() ? 1u : 0u;
  f.compact_leaves = table ? f.num_leaves() : leaf_nodes;
  f.compact_nodes = static_cast<std::uint32_t>(n);
  for (auto& b : f.tree_begin) b = pos[b];
  f.units = std::move(units);
  f.words = std::move(words);
  f.votes = std::move(votes);
  f.class_votes = std::move(class_votes);
  f.class_unit = classes ? class_unit : 0.0f;
  f.kind = static_cast<FeatureKind>(kind);
  f.threshold_step = ts;
  f.vote_step = vs;
  if (dense) f.offset_step *= static_cast<float>(1 << shift);
  st.offset_step = f.offset_step;
  f.compact = !dense;
  f.dense = dense;
  f.nodes.clear();
  f.features.clear();
  f.leaves.clear();
  st.compact = true;
  st.dense = dense;
  st.max_threshold_error = thr_err;
  st.max_vote_error_mm = vote_err;
  return "";
}

}  // namespace

FlatForestView FlatForest::view() const {
  FlatForestView v;
  if (compact || dense) {
    v.tree_begin = tree_begin.data();
    v.num_trees = num_trees();
    if (dense) {
      v.words = words.data();
      v.num_words = static_cast<std::uint32_t>(words.size());
    } else {
      v.units = units.data();
      v.num_units = static_cast<std::uint32_t>(units.size() / 4);
    }
    v.num_nodes = compact_nodes;
    v.num_leaves = compact_leaves;
    v.num_joints = num_joints;
    v.offset_step = offset_step;
    v.kind = kind;
    v.threshold_step = threshold_step;
    v.vote_step = vote_step;
    v.votes = votes.empty() ? nullptr : votes.data();
    v.class_votes = class_votes.empty() ? nullptr : class_votes.data();
    v.class_unit = class_unit;
    return v;
  }
  v.nodes = nodes.data();
  v.num_nodes = static_cast<std::uint32_t>(nodes.size());
  v.tree_begin = tree_begin.data();
  v.num_trees = num_trees();
  if (exact) {
    v.features_f32 = features_f32.empty() ? nullptr : features_f32.data();
    v.num_features = static_cast<std::uint32_t>(features_f32.size());
  } else {
    v.features = features.empty() ? nullptr : features.data();
    v.num_features = static_cast<std::uint32_t>(features.size());
  }
  v.leaves = leaves.data();
  v.num_leaves = num_leaves();
  v.num_joints = num_joints;
  v.offset_step = offset_step;
  return v;
}

std::size_t FlatForest::bytes() const {
  if (compact || dense)
    return units.size() * sizeof(std::uint16_t) + words.size() * sizeof(std::uint32_t) +
           votes.size() * sizeof(CompactVote) + class_votes.size() * sizeof(std::uint16_t) +
           tree_begin.size() * sizeof(std::uint32_t);
  return nodes.size() * sizeof(FlatNode) + features.size() * sizeof(FlatFeature) +
         features_f32.size() * sizeof(FlatFeatureF32) + leaves.size() * sizeof(LeafVote) +
         tree_begin.size() * sizeof(std::uint32_t);
}

FlatForest flatten_forest(const ForestView& in, const std::string& name, FlattenStats* stats,
                          const FlattenOptions& opts) {
  if (!in.validate()) fail(name, "the input forest does not validate (ForestView::validate)");
  if (in.num_trees > flat::kMaxTrees)
    fail(name, std::to_string(in.num_trees) + " trees exceed the limit of " +
                   std::to_string(flat::kMaxTrees));
  if (in.num_joints > flat::kMaxJoints)
    fail(name, std::to_string(in.num_joints) + " joints exceed the limit of " +
                   std::to_string(flat::kMaxJoints));
  if (in.num_nodes > flat::kMaxNodes)
    fail(name, std::to_string(in.num_nodes) + " nodes exceed the limit of " +
                   std::to_string(flat::kMaxNodes) + " per forest");

  FlattenStats st;
  st.nodes = in.num_nodes;
  st.leaves_in = in.num_leaves;
  // The offset step from the largest offset component.
  float max_abs = 0.0f;
  for (std::uint32_t i = 0; i < in.num_nodes; ++i) {
    const ForestNode& n = in.nodes[i];
    if (n.is_leaf()) continue;
    for (int c = 0; c < 3; ++c) {
      max_abs = std::max({max_abs, std::fabs(n.delta1[c]), std::fabs(n.delta2[c])});
    }
  }
  if (max_abs > flat::kMaxOffsetMm)
    fail(name, "probe offset " + std::to_string(max_abs) + " mm exceeds the limit of " +
                   std::to_string(flat::kMaxOffsetMm) + " mm");
  // Offsets all on the training grid (forest_train.h, kOffsetGridMm): the int16 layout on
  // that grid is exact, so it is used unless the caller asks for the lossy one.
  bool on_grid = !opts.quantise;
  for (std::uint32_t i = 0; on_grid && i < in.num_nodes; ++i) {
    std::int16_t q[6];
    on_grid = in.nodes[i].is_leaf() || offsets_on_grid(in.nodes[i], q);
  }
  const float step = on_grid          ? kOffsetGridMm
                     : max_abs > 0.0f ? max_abs / static_cast<float>(flat::kOffsetSteps)
                                      : 1.0f / flat::kOffsetSteps;
  const bool exact = !opts.quantise && !on_grid;
  st.offset_step = exact ? 0.0f : step;
  st.max_offset_abs = max_abs;

  FlatForest out;
  out.num_joints = in.num_joints;
  out.exact = exact;
  out.offset_step = exact ? 0.0f : step;
  out.nodes.resize(in.num_nodes);
  out.tree_begin.assign(in.tree_begin, in.tree_begin + in.num_trees + 1);

  const std::size_t vote_bytes = sizeof(LeafVote) * in.num_joints;
  std::unordered_map<std::string, std::uint32_t> leaf_ids;
  auto quantise = [&](float d, std::uint32_t t, std::uint32_t i) -> std::int16_t {
    const long q = std::lround(d / step);
    if (q < -flat::kOffsetSteps || q > flat::kOffsetSteps)
      fail(name, "offset quantisation out of range" + at_node(t, i));
    const float err = std::fabs(static_cast<float>(q) * step - d);
    // |err| <= step / 2 plus the rounding of the float product q * step (2^-22 |d|).
    if (err > 0.5f * step + 2.4e-7f * std::fabs(d) + 1e-9f)
      fail(name, "offset quantisation error " + std::to_string(err) + " mm above the bound" +
                     at_node(t, i));
    st.max_offset_error_mm = std::max(st.max_offset_error_mm, err);
    return static_cast<std::int16_t>(q);
  };

  for (std::uint32_t t = 0; t < in.num_trees; ++t) {
    const std::uint32_t b = in.tree_begin[t], e = in.tree_begin[t + 1];
    // Depth by a pre-order walk (the ForestView is pre-order already: left child next).
    std::vector<std::uint32_t> right_stack;
    std::uint32_t depth_at = 0;
    std::vector<std::uint32_t> depth(e - b, 0);
    for (std::uint32_t i = b; i < e; ++i) {
      const ForestNode& n = in.nodes[i];
      const std::uint32_t d = depth[i - b];
      depth_at = std::max(depth_at, d);
      FlatNode& o = out.nodes[i];
      if (n.is_leaf()) {
        const LeafVote* lv = in.leaf(n.right);
        for (std::uint32_t k = 0; k < in.num_joints; ++k) {
          for (int c = 0; c < 3; ++c)
            if (!(std::fabs(lv[k].offset[c]) <= flat::kMaxVoteMm))
              fail(name, "leaf vote offset beyond " + std::to_string(flat::kMaxVoteMm) + " mm" +
                             at_node(t, i));
          if (!(lv[k].weight >= 0.0f && lv[k].weight <= 1.0f))
            fail(name, "leaf vote weight not in [0, 1]" + at_node(t, i));
        }
        std::string key(reinterpret_cast<const char*>(lv), vote_bytes);
        auto [it, inserted] =
            leaf_ids.try_emplace(std::move(key), static_cast<std::uint32_t>(leaf_ids.size()));
        if (inserted) out.leaves.insert(out.leaves.end(), lv, lv + in.num_joints);
        o.index = it->second;
        o.link = flat::kLeafBit;
        continue;
      }
      if (d >= flat::kMaxDepth)
        fail(name, "tree deeper than the limit of " + std::to_string(flat::kMaxDepth) +
                       " split levels" + at_node(t, i));
      if (!(std::fabs(n.threshold) <= flat::kMaxThreshold))
        fail(name, "threshold " + std::to_string(n.threshold) + " beyond the limit of 1e6" +
                       at_node(t, i));
      const std::uint32_t off = n.right - i;
      if (off > flat::kOffsetMask) fail(name, "right-child offset too large" + at_node(t, i));
      depth[i + 1 - b] = d + 1;
      depth[n.right - b] = d + 1;
      o.link = (static_cast<std::uint32_t>(n.kind) << flat::kKindShift) | off;
      if (exact) {
        FlatFeatureF32 f{};
        for (int c = 0; c < 3; ++c) {
          f.d1[c] = n.delta1[c];
          f.d2[c] = n.delta2[c];
        }
        f.threshold = n.threshold;
        o.index = static_cast<std::uint32_t>(out.features_f32.size());
        out.features_f32.push_back(f);
      } else {
        FlatFeature f{};
        for (int c = 0; c < 3; ++c) {
          f.d1[c] = quantise(n.delta1[c], t, i);
          f.d2[c] = quantise(n.delta2[c], t, i);
        }
        f.threshold = n.threshold;
        o.index = static_cast<std::uint32_t>(out.features.size());
        out.features.push_back(f);
      }
      ++st.splits;
    }
    st.max_depth = std::max(st.max_depth, depth_at);
  }
  st.leaves_out = out.num_leaves();
  std::uint32_t where = 0;
  if (const char* why = out.view().check(&where))
    fail(name, std::string("flattened forest fails its check: ") + why + " (index " +
                   std::to_string(where) + ")");
  if (opts.compact) {
    st.not_compact = make_compact(out, st, opts.quantise, opts.dense);
    if (const char* why = out.view().check(&where))
      fail(name, std::string("compact forest fails its check: ") + why + " (index " +
                     std::to_string(where) + ")");
  }
  if (stats != nullptr) *stats = st;
  return out;
}

namespace {

// dequantised_forest of a compact or dense forest: the units or words read in order
// (pre-order; a split is 2 units or 3 words, a leaf 1 unit or 1-2 words).
Forest dequantised_compact(const FlatForest& f) {
  const FlatForestView v = f.view();
  Forest out;
  out.num_joints = f.num_joints;
  const std::size_t nu = f.dense ? f.words.size() : f.units.size() / 4;
  auto is_leaf = [&](std::uint32_t u) {
    return f.dense ? (f.words[u] & flat::kWordLeaf) != 0
                   : (f.units[4 * static_cast<std::size_t>(u)] & flat::kUnitLeaf) != 0;
  };
  const std::uint32_t split_size = f.dense ? 3 : 2,
                      leaf_size = f.dense && f.num_joints == 1 ? 2 : 1;
  std::vector<std::uint32_t> node_of(nu + 1, 0);
  std::vector<std::uint32_t> unit_of;
  for (std::uint32_t u = 0; u < nu;) {
    node_of[u] = static_cast<std::uint32_t>(unit_of.size());
    unit_of.push_back(u);
    u += is_leaf(u) ? leaf_size : split_size;
  }
  node_of[nu] = static_cast<std::uint32_t>(unit_of.size());
  for (std::uint32_t b : f.tree_begin) out.tree_begin.push_back(node_of[b]);
  out.nodes.resize(unit_of.size());
  for (std::size_t i = 0; i < unit_of.size(); ++i) {
    const std::uint32_t u = unit_of[i];
    ForestNode& o = out.nodes[i];
    std::memset(&o, 0, sizeof(o));
    if (is_leaf(u)) {
      o.kind = kLeafNode;
      o.right = static_cast<std::uint32_t>(out.leaves.size() / f.num_joints);
      for (std::uint32_t k = 0; k < f.num_joints; ++k) out.leaves.push_back(v.vote(u, k));
      continue;
    }
    std::uint32_t right = 0;
    std::int32_t q[7];  // delta1, delta2 in steps, the threshold in steps
    if (f.dense) {
      const std::uint32_t* w = f.words.data() + u;
      const int at[6][2] = {{1, 16}, {1, 24}, {2, 0}, {2, 8}, {2, 16}, {2, 24}};
      for (int c = 0; c < 6; ++c)
        q[c] = static_cast<std::int8_t>(static_cast<std::uint8_t>(w[at[c][0]] >> at[c][1]));
      q[6] = static_cast<std::int16_t>(w[1] & 0xFFFF);
      right = w[0];
    } else {
      const std::uint16_t* w = f.units.data() + 4 * static_cast<std::size_t>(u);
      for (int c = 0; c < 6; ++c) q[c] = static_cast<std::int16_t>(w[2 + c]);
      q[6] = static_cast<std::int16_t>(w[1]);
      right = w[0];
    }
    for (int c = 0; c < 3; ++c) {
      o.delta1[c] = static_cast<float>(q[c]) * f.offset_step;
      o.delta2[c] = static_cast<float>(q[3 + c]) * f.offset_step;
    }
    o.threshold = static_cast<float>(q[6]) * f.threshold_step;
    o.right = node_of[u + right];
    o.kind = static_cast<std::uint8_t>(f.kind);
  }
  return out;
}

}  // namespace

Forest dequantised_forest(const FlatForest& f) {
  if (f.compact || f.dense) return dequantised_compact(f);
  const FlatForestView v = f.view();
  Forest out;
  out.num_joints = f.num_joints;
  out.tree_begin.assign(f.tree_begin.begin(), f.tree_begin.end());
  out.leaves.assign(f.leaves.begin(), f.leaves.end());
  out.nodes.resize(f.nodes.size());
  for (std::size_t i = 0; i < f.nodes.size(); ++i) {
    const FlatNode& n = f.nodes[i];
    ForestNode& o = out.nodes[i];
    std::memset(&o, 0, sizeof(o));
    if (n.is_leaf()) {
      o.kind = kLeafNode;
      o.right = n.index;
      continue;
    }
    if (f.exact) {
      const FlatFeatureF32& ft = f.features_f32[n.index];
      for (int c = 0; c < 3; ++c) {
        o.delta1[c] = ft.d1[c];
        o.delta2[c] = ft.d2[c];
      }
      o.threshold = ft.threshold;
    } else {
      const FlatFeature& ft = f.features[n.index];
      for (int c = 0; c < 3; ++c) {
        o.delta1[c] = v.dequantise(ft.d1[c]);
        o.delta2[c] = v.dequantise(ft.d2[c]);
      }
      o.threshold = ft.threshold;
    }
    o.right = static_cast<std::uint32_t>(i) + n.right_offset();
    o.kind = static_cast<std::uint8_t>(n.kind());
  }
  return out;
}

FlatPoseModel::FlatPoseModel(const PoseModel& m, const FlattenOptions& opts) : view_(m.view()) {
  int slot = 0;
  auto one = [&](const Forest& f, FlatForest& out, StageForest& sf, const std::string& name) {
    if (f.num_trees() == 0) {
      sf = StageForest{};
      return;
    }
    FlattenStats st;
    out = flatten_forest(f.view(), name + " forest", &st, opts);
    views_[static_cast<std::size_t>(slot)] = out.view();
    sf = StageForest(&views_[static_cast<std::size_t>(slot)]);
    ++slot;
    entries_.push_back({name, &out, st});
  };
  one(m.wrist, wrist_, view_.wrist, "wrist");
  one(m.mcp, mcp_, view_.mcp, "mcp");
  for (int k = 0; k < 5; ++k) {
    const std::string d = std::to_string(k);
    one(m.pip[k], pip_[k], view_.pip[k], "pip" + d);
    one(m.dip[k], dip_[k], view_.dip[k], "dip" + d);
    one(m.tip[k], tip_[k], view_.tip[k], "tip" + d);
    one(m.finger[k], finger_[k], view_.finger[k], "finger" + d);
  }
  for (int j = 0; j < 6; ++j)
    one(m.refine[j], refine_[j], view_.refine[j], "refine" + std::to_string(j));
  for (int k = 0; k < 5; ++k)
    one(m.tip_refine[k], tip_refine_[k], view_.tip_refine[k], "tip_refine" + std::to_string(k));
  one(m.scale, scale_, view_.scale, "scale");
  one(m.hand_class, hand_class_, view_.hand_class, "hand_class");
  one(m.gesture, gesture_, view_.gesture, "gesture");
  view_.scale_norm = m.scale_norm;
}

namespace {

flatbuffers::Offset<fb::Forest> write_forest(flatbuffers::FlatBufferBuilder& b,
                                             const FlatForest* f) {
  if (f == nullptr) return fb::CreateForest(b);
  if (f->compact || f->dense) {
    b.ForceVectorAlignment(f->tree_begin.size(), sizeof(std::uint32_t), flat::kAlign);
    const auto tb = b.CreateVector(f->tree_begin.data(), f->tree_begin.size());
    flatbuffers::Offset<flatbuffers::Vector<std::uint16_t>> units = 0;
    flatbuffers::Offset<flatbuffers::Vector<std::uint32_t>> words = 0;
    if (f->dense) {
      b.ForceVectorAlignment(f->words.size(), sizeof(std::uint32_t), flat::kAlign);
      words = b.CreateVector(f->words.data(), f->words.size());
    } else {
      b.ForceVectorAlignment(f->units.size(), sizeof(std::uint16_t), flat::kAlign);
      units = b.CreateVector(f->units.data(), f->units.size());
    }
    flatbuffers::Offset<flatbuffers::Vector<const fb::VoteQ*>> votes = 0;
    if (!f->votes.empty()) {
      b.ForceVectorAlignment(f->votes.size(), sizeof(CompactVote), flat::kAlign);
      votes = b.CreateVectorOfStructs(reinterpret_cast<const fb::VoteQ*>(f->votes.data()),
                                      f->votes.size());
    }
    flatbuffers::Offset<flatbuffers::Vector<std::uint16_t>> class_votes = 0;
    if (!f->class_votes.empty()) {
      b.ForceVectorAlignment(f->class_votes.size(), sizeof(std::uint16_t), flat::kAlign);
      class_votes = b.CreateVector(f->class_votes.data(), f->class_votes.size());
    }
    return fb::CreateForest(b, f->num_joints, f->offset_step, tb, 0, 0, 0, 0, units,
                            static_cast<std::uint8_t>(f->kind), f->threshold_step, f->vote_step,
                            f->compact_nodes, f->compact_leaves, votes, words, class_votes,
                            f->class_unit);
  }
  // Every array 16-byte aligned (structs of 16 bytes are by their own alignment).
  b.ForceVectorAlignment(f->tree_begin.size(), sizeof(std::uint32_t), flat::kAlign);
  const auto tb = b.CreateVector(f->tree_begin.data(), f->tree_begin.size());
  b.ForceVectorAlignment(f->nodes.size(), sizeof(FlatNode), flat::kAlign);
  const auto nodes =
      b.CreateVectorOfStructs(reinterpret_cast<const fb::Node*>(f->nodes.data()), f->nodes.size());
  flatbuffers::Offset<flatbuffers::Vector<const fb::FeatureQ*>> fq = 0;
  flatbuffers::Offset<flatbuffers::Vector<const fb::FeatureF32*>> ff = 0;
  if (f->exact) {
    if (!f->features_f32.empty())
      ff = b.CreateVectorOfStructs(reinterpret_cast<const fb::FeatureF32*>(f->features_f32.data()),
                                   f->features_f32.size());
  } else if (!f->features.empty()) {
    fq = b.CreateVectorOfStructs(reinterpret_cast<const fb::FeatureQ*>(f->features.data()),
                                 f->features.size());
  }
  const auto leaves = b.CreateVectorOfStructs(reinterpret_cast<const fb::Vote*>(f->leaves.data()),
                                              f->leaves.size());
  return fb::CreateForest(b, f->num_joints, f->offset_step, tb, nodes, fq, ff, leaves);
}

fb::StageSettings settings(const StageSettings& s) {
  return fb::StageSettings(s.max_points, s.bandwidth_mm, s.radius_mm);
}

}  // namespace

AlignedVector<std::uint8_t> write_ptm(const PoseModel& m, const FlatPoseModel& flat,
                                      const Intrinsics& K) {
  flatbuffers::FlatBufferBuilder b(1 << 20);
  bool any_compact = false, any_dense = false;
  for (const auto& e : flat.entries()) {
    any_compact = any_compact || e.forest->compact;
    any_dense = any_dense || e.forest->dense;
  }
  const auto wrist = write_forest(b, flat.wrist());
  const auto mcp = write_forest(b, flat.mcp());
  std::vector<flatbuffers::Offset<fb::Forest>> pip, dip, tip, finger;
  for (int k = 0; k < 5; ++k) {
    pip.push_back(write_forest(b, flat.pip(k)));
    dip.push_back(write_forest(b, flat.dip(k)));
    tip.push_back(write_forest(b, flat.tip(k)));
    finger.push_back(write_forest(b, flat.finger(k)));
  }
  const auto pipv = b.CreateVector(pip), dipv = b.CreateVector(dip), tipv = b.CreateVector(tip),
             fingerv = b.CreateVector(finger);
  // The refinement's fields only when the model has it (a model without it: the same bytes as
  // before the fields existed).
  flatbuffers::Offset<flatbuffers::Vector<flatbuffers::Offset<fb::Forest>>> refinev = 0;
  if (flat.refine(0) != nullptr) {
    std::vector<flatbuffers::Offset<fb::Forest>> refine;
    for (int j = 0; j < 6; ++j) refine.push_back(write_forest(b, flat.refine(j)));
    refinev = b.CreateVector(refine);
  }
  flatbuffers::Offset<flatbuffers::Vector<flatbuffers::Offset<fb::Forest>>> tiprefinev = 0;
  if (flat.tip_refine(0) != nullptr) {
    std::vector<flatbuffers::Offset<fb::Forest>> tips;
    for (int k = 0; k < 5; ++k) tips.push_back(write_forest(b, flat.tip_refine(k)));
    tiprefinev = b.CreateVector(tips);
  }
  flatbuffers::Offset<fb::Forest> scalef = 0;  // only with scale normalisation (same bytes)
  if (flat.scale() != nullptr) scalef = write_forest(b, flat.scale());
  flatbuffers::Offset<fb::Forest> classf = 0;
  if (flat.hand_class() != nullptr) classf = write_forest(b, flat.hand_class());
  // The gestures' fields only when the model has them (same bytes without).
  flatbuffers::Offset<fb::Forest> gesturef = 0;
  flatbuffers::Offset<flatbuffers::Vector<const fb::Vec3*>> gesturet = 0;
  if (flat.gesture() != nullptr) {
    gesturef = write_forest(b, flat.gesture());
    std::vector<fb::Vec3> t;
    for (const auto& g : m.gesture_template)
      for (const auto& p : g) t.emplace_back(p.x(), p.y(), p.z());
    gesturet = b.CreateVectorOfStructs(t);
  }
  flatbuffers::Offset<flatbuffers::Vector<std::uint8_t>> nt = 0;
  if (!m.normal_tree.empty()) {
    b.ForceVectorAlignment(m.normal_tree.size(), 1, ptm::kAlign);
    nt = b.CreateVector(m.normal_tree.data(), m.normal_tree.size());
  }
  std::vector<fb::Vec3> palm, fallback;
  for (const auto& p : m.palm_template) palm.emplace_back(p.x(), p.y(), p.z());
  for (const auto& f : m.fallback)
    for (const auto& p : f) fallback.emplace_back(p.x(), p.y(), p.z());
  const auto palmv = b.CreateVectorOfStructs(palm);
  const auto fallbackv = b.CreateVectorOfStructs(fallback);
  const auto anglev = b.CreateVector(m.finger_angle.data(), m.finger_angle.size());
  const auto info = b.CreateString(m.info);
  const fb::PcaParams pca(m.pca.radius_mm, m.pca.max_depth_jump_mm, m.pca.min_neighbours);
  const SegmentParams& s = m.segment;
  const fb::SegmentParams seg(s.min_depth, s.max_depth, s.max_jump, s.band, s.min_area,
                              s.min_pixels, s.trim_forearm, s.hand_length, s.end_slice,
                              s.border_margin);
  const fb::StageSettings ws = settings(m.wrist_s), ms = settings(m.mcp_s), ps = settings(m.pip_s),
                          ds = settings(m.dip_s), ts = settings(m.tip_s), fs = settings(m.finger_s),
                          rs = settings(m.refine_s), gs = settings(m.gesture_s);
  const fb::CameraIntrinsics cam(K.fx, K.fy, K.cx, K.cy, K.width, K.height);
  const auto root = fb::CreateModel(
      b,
      any_dense     ? ptm::kSchemaVersionDense
      : any_compact ? ptm::kSchemaVersionCompact
                    : ptm::kSchemaVersion,
      static_cast<std::uint8_t>(m.feature), static_cast<std::uint8_t>(m.normal_method),
      static_cast<std::uint8_t>(m.finger_mode), &pca, &seg, &ws, &ms, &ps, &ds, &ts, &fs, palmv,
      anglev, fallbackv, m.pip_lateral_limit, &cam, wrist, mcp, pipv, dipv, tipv, fingerv, nt, info,
      refinev.IsNull() && tiprefinev.IsNull() ? nullptr : &rs, refinev, tiprefinev, m.scale_norm,
      scalef, classf, gesturef.IsNull() ? nullptr : &gs, gesturet, gesturef, m.wrist_cut_mm);
  b.Finish(root, fb::ModelIdentifier());
  const std::size_t n = b.GetSize();
  if (n % ptm::kAlign != 0) throw Error("ptm: flatbuffer size not a multiple of 16 (internal)");
  AlignedVector<std::uint8_t> out(ptm::kHeaderBytes + n, 0);
  std::memcpy(out.data(), ptm::kMagic, 4);
  const std::uint32_t version = ptm::kHeaderVersion;
  const auto off = static_cast<std::uint32_t>(ptm::kHeaderBytes);
  std::memcpy(out.data() + 4, &version, 4);
  std::memcpy(out.data() + 20, &off, 4);
  std::memcpy(out.data() + ptm::kHeaderBytes, b.GetBufferPointer(), n);
  seal_ptm(out);
  return out;
}

void seal_ptm(AlignedVector<std::uint8_t>& image) {
  if (image.size() < ptm::kHeaderBytes) throw Error("ptm: image shorter than its header");
  const std::uint64_t len = image.size();
  std::memcpy(image.data() + 8, &len, 8);
  const std::uint32_t crc =
      crc32c(image.data() + ptm::kHeaderBytes, image.size() - ptm::kHeaderBytes);
  std::memcpy(image.data() + 16, &crc, 4);
}

PoseComparison compare_pipelines(const PoseModelView& a, const PoseModelView& b, int frames,
                                 std::uint64_t seed) {
  const SynthConfig cfg;
  PosePipeline pa, pb;
  if (!pa.init(a, cfg.K.width, cfg.K.height)) throw Error("compare: model a does not initialise");
  if (!pb.init(b, cfg.K.width, cfg.K.height)) throw Error("compare: model b does not initialise");
  const SynthGenerator gen(cfg, seed);
  PoseComparison c;
  double sum = 0.0;
  for (int i = 0; i < frames; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult ra = pa.estimate(f.view());
    const PoseResult rb = pb.estimate(f.view());
    ++c.frames;
    if (ra.found != rb.found) {
      ++c.found_mismatch;
      continue;
    }
    if (!ra.found) continue;
    ++c.found;
    for (int j = 0; j < kNumJoints; ++j) {
      const float d = (ra.joints[j] - rb.joints[j]).norm();
      sum += d;
      if (d > c.max_move_mm || c.worst_frame < 0) {
        c.max_move_mm = std::max(c.max_move_mm, d);
        c.worst_frame = i;
        c.worst_joint = j;
      }
    }
  }
  c.mean_move_mm = c.found > 0 ? static_cast<float>(sum / (21.0 * c.found)) : 0.f;
  return c;
}

}  // namespace palmtree::codegen
