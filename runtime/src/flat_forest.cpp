#include <palmtree/flat_forest.h>
#include <palmtree/simd.h>

#include "traversal_kernel.h"

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

namespace palmtree {

namespace {

bool aligned(const void* p, std::size_t a) { return reinterpret_cast<std::uintptr_t>(p) % a == 0; }

bool finite_bounded(float v, float bound) { return std::isfinite(v) && std::fabs(v) <= bound; }

bool offset_magnitude_ok(float v) { return v == 0.0f || std::fabs(v) >= flat::kMinOffsetMm; }

// The value of a feature whose two probes are already projected: exactly features.h's
// normal_difference / depth_difference after their probe_pixel calls.
inline float normal_value(const FeatureContext& c, const ProbePixel& a, const ProbePixel& b) {
  const float* na = c.normals + static_cast<std::ptrdiff_t>(c.normal_stride) * a.index;
  const float* nb = c.normals + static_cast<std::ptrdiff_t>(c.normal_stride) * b.index;
  const float aa = na[0] * na[0] + na[1] * na[1] + na[2] * na[2];
  const float bb = nb[0] * nb[0] + nb[1] * nb[1] + nb[2] * nb[2];
  bool hit = a.inside && b.inside && aa >= 0.25f && bb >= 0.25f;
  if (c.mask != nullptr) hit = hit && c.mask[a.index] != 0 && c.mask[b.index] != 0;
  const float dot = na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2];
  return hit ? dot : kNormalMiss;
}

inline float depth_value(const FeatureContext& c, float pz, const ProbePixel& a,
                         const ProbePixel& b) {
  const float da = c.depth[a.index];
  const float db = c.depth[b.index];
  bool hit_a = a.inside && da > 0.0f;
  bool hit_b = b.inside && db > 0.0f;
  if (c.mask != nullptr) {
    hit_a = hit_a && c.mask[a.index] != 0;
    hit_b = hit_b && c.mask[b.index] != 0;
  }
  const float bg = pz + kDepthBackgroundOffset;
  return (hit_a ? da : bg) - (hit_b ? db : bg);
}

inline void prefetch(const void* p) { __builtin_prefetch(p, 0, 3); }

// The probe offsets of feature j in either encoding, as the floats features.h gets.
struct QuantisedFeatures {
  const FlatFeature* f;
  float step;
  const void* at(std::uint32_t j) const { return f + j; }
  void offsets(std::uint32_t j, float* d1, float* d2, float* thr) const {
    const FlatFeature& ft = f[j];
    for (int c = 0; c < 3; ++c) {
      d1[c] = static_cast<float>(ft.d1[c]) * step;
      d2[c] = static_cast<float>(ft.d2[c]) * step;
    }
    *thr = ft.threshold;
  }
};
struct ExactFeatures {
  const FlatFeatureF32* f;
  const void* at(std::uint32_t j) const { return f + j; }
  void offsets(std::uint32_t j, float* d1, float* d2, float* thr) const {
    const FlatFeatureF32& ft = f[j];
    for (int c = 0; c < 3; ++c) {
      d1[c] = ft.d1[c];
      d2[c] = ft.d2[c];
    }
    *thr = ft.threshold;
  }
};

// Lock-step traversal of up to flat::kLanes lanes. Lane l starts at node cur[l] with point
// *pt[l] and frame *fr[l]; on return cur[l] holds the leaf index it reached. Each round runs
// three passes over the pending lanes so that the memory accesses of one lane overlap with
// the others': (1) read the node, finish leaves, prefetch the feature; (2) project the probes
// and prefetch the probed pixels; (3) read them, decide, step, prefetch the next node.
template <class Features>
void run_lanes_with(const FlatForestView& f, const Features& features, const FeatureContext& ctx,
                    const Eigen::Vector3f* const* pt, const Eigen::Matrix3f* const* fr,
                    std::uint32_t* cur, int count) {
  std::uint32_t pending = count >= 32 ? ~0u : ((1u << count) - 1u);
  std::uint32_t feat[flat::kLanes];
  std::uint8_t kind[flat::kLanes];
  ProbePixel pa[flat::kLanes], pb[flat::kLanes];
  float thr[flat::kLanes];
  float dir[flat::kLanes][3];          // the normal direction feature: delta2
  Eigen::Vector3f rdir[flat::kLanes];  // and R delta2
  const bool has_mask = ctx.mask != nullptr;
  while (pending != 0) {
    for (std::uint32_t m = pending; m != 0; m &= m - 1) {
      const int l = __builtin_ctz(m);
      const FlatNode n = f.nodes[cur[l]];
      if (n.is_leaf()) {
        cur[l] = n.index;
        pending &= ~(1u << l);
        continue;
      }
      feat[l] = n.index;
      kind[l] = static_cast<std::uint8_t>(n.kind());
      prefetch(features.at(n.index));
    }
    for (std::uint32_t m = pending; m != 0; m &= m - 1) {
      const int l = __builtin_ctz(m);
      float d1[3], d2[3];
      features.offsets(feat[l], d1, d2, &thr[l]);
      const Eigen::Vector3f& p = *pt[l];
      const Eigen::Matrix3f& R = *fr[l];
      // The same expressions as features.h's normal_difference / depth_difference /
      // normal_direction (whose q2 is not read).
      const Eigen::Vector3f q1 = probe_point(p, R, d1);
      const Eigen::Vector3f q2 = probe_point(p, R, d2);
      pa[l] = probe_pixel(ctx, q1);
      pb[l] = probe_pixel(ctx, q2);
      if (kind[l] == static_cast<std::uint8_t>(FeatureKind::kNormalDirection)) {
        for (int c = 0; c < 3; ++c) dir[l][c] = d2[c];
        rdir[l] = rotate_offset(R, d2);
      }
      if (kind[l] == static_cast<std::uint8_t>(FeatureKind::kDepthDifference)) {
        prefetch(ctx.depth + pa[l].index);
        prefetch(ctx.depth + pb[l].index);
      } else {
        prefetch(ctx.normals + static_cast<std::ptrdiff_t>(ctx.normal_stride) * pa[l].index);
        prefetch(ctx.normals + static_cast<std::ptrdiff_t>(ctx.normal_stride) * pb[l].index);
      }
      if (has_mask) {
        prefetch(ctx.mask + pa[l].index);
        prefetch(ctx.mask + pb[l].index);
      }
    }
    for (std::uint32_t m = pending; m != 0; m &= m - 1) {
      const int l = __builtin_ctz(m);
      const float v = kind[l] == static_cast<std::uint8_t>(FeatureKind::kDepthDifference)
                          ? depth_value(ctx, pt[l]->z(), pa[l], pb[l])
                      : kind[l] == static_cast<std::uint8_t>(FeatureKind::kNormalDirection)
                          ? normal_direction_value(ctx, pa[l], rdir[l], dir[l])
                          : normal_value(ctx, pa[l], pb[l]);
      const std::uint32_t i = cur[l];
      // Branch-free child select: left (i + 1) or right (i + offset).
      const std::uint32_t go_right = v < thr[l] ? 0u : 1u;
      const std::uint32_t off = f.nodes[i].right_offset();
      const std::uint32_t next = i + 1u + go_right * (off - 1u);
      cur[l] = next;
      prefetch(&f.nodes[next]);
    }
  }
}

std::uint32_t walk_compact(const FlatForestView& f, std::uint32_t t, const FeatureContext& ctx,
                           const Eigen::Vector3f& p, const Eigen::Matrix3f& R);
std::uint32_t walk_dense(const FlatForestView& f, std::uint32_t t, const FeatureContext& ctx,
                         const Eigen::Vector3f& p, const Eigen::Matrix3f& R);

void run_lanes(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f* const* pt,
               const Eigen::Matrix3f* const* fr, std::uint32_t* cur, int count) {
  if (f.compact() || f.dense()) {
    // Compact and dense forests: one lane after the other (the lock-step lanes read FlatNodes;
    // callers with probe texels take the SIMD kernel, which reads units and words).
    for (int l = 0; l < count; ++l) {
      std::uint32_t t = 0;
      while (t + 1 < f.num_trees && f.tree_begin[t + 1] <= cur[l]) ++t;
      cur[l] = f.dense() ? walk_dense(f, t, ctx, *pt[l], *fr[l])
                         : walk_compact(f, t, ctx, *pt[l], *fr[l]);
    }
    return;
  }
  if (f.exact())
    run_lanes_with(f, ExactFeatures{f.features_f32}, ctx, pt, fr, cur, count);
  else
    run_lanes_with(f, QuantisedFeatures{f.features, f.offset_step}, ctx, pt, fr, cur, count);
}

// ---- SIMD lock-step traversal over probe texels (traversal_kernel.h) -----------------------
static_assert(kTkLeafBit == flat::kLeafBit && kTkKindMask == flat::kKindMask &&
              kTkOffsetMask == flat::kOffsetMask);
static_assert(kTkDepthKind == static_cast<std::uint32_t>(FeatureKind::kDepthDifference)
                                  << flat::kKindShift);
static_assert(kTkDirectionKind == static_cast<std::uint32_t>(FeatureKind::kNormalDirection)
                                      << flat::kKindShift);
static_assert(kTkNormalMiss == kNormalMiss && kTkMinProbeDepth == kMinProbeDepth &&
              kTkBackground == kDepthBackgroundOffset);
static_assert(sizeof(FlatNode) == 8 && sizeof(Eigen::Vector3f) == 12 &&
              sizeof(Eigen::Matrix3f) == 36 && !Eigen::Matrix3f::IsRowMajor);

TraversalInput traversal_input(const FlatForestView& f, const FeatureContext& ctx,
                               const Eigen::Vector3f* p, const Eigen::Matrix3f* R, int r_stride,
                               int n, std::uint32_t* leaf_out) {
  TraversalInput in{};
  in.nodes = reinterpret_cast<const std::uint32_t*>(f.nodes);
  in.tree_begin = f.tree_begin;
  in.trees = f.num_trees;
  in.features = f.exact() ? reinterpret_cast<const float*>(f.features_f32)
                          : reinterpret_cast<const float*>(f.features);
  in.num_features = f.num_features;
  in.offset_step = f.offset_step;
  in.units = f.units;
  in.words = f.words;
  in.threshold_step = f.threshold_step;
  in.kind_bits = static_cast<std::uint32_t>(f.kind) << flat::kKindShift;
  in.p = p->data();
  in.R = R->data();
  in.r_stride = r_stride;
  in.n = n;
  in.fx = ctx.K.fx;
  in.fy = ctx.K.fy;
  in.cx = ctx.K.cx;
  in.cy = ctx.K.cy;
  in.u0 = ctx.u0;
  in.v0 = ctx.v0;
  in.width = ctx.width;
  in.height = ctx.height;
  in.texels = ctx.texels;
  in.leaf_out = leaf_out;
  return in;
}

template <class B>
void run_simd(const TraversalInput& in, int encoding) {
  if (encoding == kTkDense)
    run_traversal<B, kTkDense>(in);
  else if (encoding == kTkCompact)
    run_traversal<B, kTkCompact>(in);
  else if (encoding == kTkQuantised)
    run_traversal<B, kTkQuantised>(in);
  else
    run_traversal<B, kTkExact>(in);
}

int encoding_of(const FlatForestView& f) {
  return f.dense() ? kTkDense : f.compact() ? kTkCompact : f.exact() ? kTkExact : kTkQuantised;
}

// One pixel down tree t, the encoding fixed at compile time (no per-node dispatch).
template <class Features>
std::uint32_t walk(const FlatForestView& f, const Features& features, std::uint32_t t,
                   const FeatureContext& ctx, const Eigen::Vector3f& p, const Eigen::Matrix3f& R) {
  std::uint32_t i = f.tree_begin[t];
  for (;;) {
    const FlatNode n = f.nodes[i];
    if (n.is_leaf()) return n.index;
    float d1[3], d2[3], thr;
    features.offsets(n.index, d1, d2, &thr);
    const float v = evaluate_feature(ctx, static_cast<FeatureKind>(n.kind()), p, R, d1, d2);
    i = v < thr ? i + 1 : i + n.right_offset();
  }
}

// One pixel down tree t of a compact() forest: returns the leaf's unit.
std::uint32_t walk_compact(const FlatForestView& f, std::uint32_t t, const FeatureContext& ctx,
                           const Eigen::Vector3f& p, const Eigen::Matrix3f& R) {
  std::uint32_t i = f.tree_begin[t];
  for (;;) {
    const std::uint16_t* u = f.units + 4 * static_cast<std::size_t>(i);
    if ((u[0] & flat::kUnitLeaf) != 0) return i;
    float d1[3], d2[3];
    for (int c = 0; c < 3; ++c) {
      d1[c] = static_cast<float>(static_cast<std::int16_t>(u[2 + c])) * f.offset_step;
      d2[c] = static_cast<float>(static_cast<std::int16_t>(u[5 + c])) * f.offset_step;
    }
    const float thr = static_cast<float>(static_cast<std::int16_t>(u[1])) * f.threshold_step;
    const float v = evaluate_feature(ctx, f.kind, p, R, d1, d2);
    i = v < thr ? i + 2 : i + u[0];
  }
}

// The int8 at bits [shift, shift + 8) of w.
inline float byte_at(std::uint32_t w, int shift) {
  return static_cast<float>(static_cast<std::int8_t>(static_cast<std::uint8_t>(w >> shift)));
}

// One pixel down tree t of a dense() forest: returns the leaf's word.
std::uint32_t walk_dense(const FlatForestView& f, std::uint32_t t, const FeatureContext& ctx,
                         const Eigen::Vector3f& p, const Eigen::Matrix3f& R) {
  std::uint32_t i = f.tree_begin[t];
  for (;;) {
    const std::uint32_t* w = f.words + i;
    if ((w[0] & flat::kWordLeaf) != 0) return i;
    const float s = f.offset_step;
    const float d1[3] = {byte_at(w[1], 16) * s, byte_at(w[1], 24) * s, byte_at(w[2], 0) * s};
    const float d2[3] = {byte_at(w[2], 8) * s, byte_at(w[2], 16) * s, byte_at(w[2], 24) * s};
    const float thr =
        static_cast<float>(static_cast<std::int16_t>(w[1] & 0xFFFF)) * f.threshold_step;
    const float v = evaluate_feature(ctx, f.kind, p, R, d1, d2);
    i = v < thr ? i + 3 : i + w[0];
  }
}

int push_votes(const FlatForestView& f, std::uint32_t leaf, const Eigen::Vector3f& p,
               const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight,
               float min_weight) {
  int pushed = 0;
  for (std::uint32_t k = 0; k < f.num_joints; ++k) {
    const LeafVote lv = f.vote(leaf, k);
    if (!(lv.weight > min_weight)) continue;
    const Eigen::Vector3f o(lv.offset[0], lv.offset[1], lv.offset[2]);
    if (per_joint[k].push(p + R * o, point_weight * lv.weight)) ++pushed;
  }
  return pushed;
}

}  // namespace

namespace detail {
#if defined(PALMTREE_HAVE_AVX2_KERNEL)
bool cpu_has_avx2() {
  static const bool has = __builtin_cpu_supports("avx2") != 0;
  return has;
}
#endif
}  // namespace detail

const char* simd_traversal_name() {
#if defined(PALMTREE_HAVE_AVX2_KERNEL) && !defined(PALMTREE_SIMD_SCALAR)
  if (detail::cpu_has_avx2()) return "avx2";
#endif
  return simd::kNativeName;
}

namespace {

bool step_ok(float step, float max_mm) {
  return std::isfinite(step) && step >= flat::kMinOffsetMm &&
         step * static_cast<float>(flat::kOffsetSteps) <= max_mm;
}

// The checks the compact and the dense encodings share, before their trees (array, count: their
// units or words).
const char* check_packed_header(const FlatForestView& f, const void* array, std::uint32_t count,
                                bool dense) {
  if (f.nodes != nullptr || f.features != nullptr || f.features_f32 != nullptr ||
      f.leaves != nullptr || (f.units != nullptr && f.words != nullptr) ||
      (f.votes != nullptr && f.class_votes != nullptr))
    return "forest: compact units or dense words together with nodes, features, leaves or each "
           "other (or two vote tables)";
  if (f.tree_begin == nullptr) return "forest: an array is missing";
  if (!aligned(array, flat::kAlign) || !aligned(f.tree_begin, 4) ||
      (f.votes != nullptr && !aligned(f.votes, flat::kAlign)) ||
      (f.class_votes != nullptr && !aligned(f.class_votes, flat::kAlign)))
    return "forest: an array is not aligned (units, words and votes 16 bytes)";
  if (f.num_trees == 0 || f.num_trees > flat::kMaxTrees) return "forest: tree count not in [1, 64]";
  if (f.num_joints == 0 || f.num_joints > flat::kMaxJoints)
    return "forest: joint count not in [1, 64]";
  if (count == 0 || count > flat::kMaxNodes)
    return dense ? "forest: word count not in [1, 2^28]" : "forest: unit count not in [1, 2^28]";
  const auto k = static_cast<std::uint32_t>(f.kind);
  if (k != static_cast<std::uint32_t>(FeatureKind::kNormalDifference) &&
      k != static_cast<std::uint32_t>(FeatureKind::kDepthDifference) &&
      k != static_cast<std::uint32_t>(FeatureKind::kNormalDirection))
    return "forest: unknown feature kind";
  if (dense) {
    if (!(std::isfinite(f.offset_step) && f.offset_step >= flat::kMinOffsetMm &&
          f.offset_step * static_cast<float>(flat::kByteOffsetSteps) <= flat::kMaxOffsetMm))
      return "forest: offset_step not in [2^-60, 1000 / 127] mm";
  } else if (!step_ok(f.offset_step, flat::kMaxOffsetMm)) {
    return "forest: offset_step not in [2^-60, 1000 / 32767] mm";
  }
  if (!step_ok(f.threshold_step, flat::kMaxThreshold))
    return "forest: threshold_step not in [2^-60, 1e6 / 32767]";
  if (!step_ok(f.vote_step, flat::kMaxVoteMm))
    return "forest: vote_step not in [2^-60, 10000 / 32767] mm";
  const bool table = f.num_joints > 1;
  if (table != (f.votes != nullptr || f.class_votes != nullptr))
    return "forest: vote table present iff joints > 1";
  if (f.class_votes != nullptr && (!dense || !(std::isfinite(f.class_unit) && f.class_unit > 0.0f &&
                                               f.class_unit <= flat::kMaxVoteMm)))
    return "forest: class votes without dense words or with class_unit not in (0, 10000] mm";
  if (table && (f.num_leaves == 0 || f.num_leaves > count))
    return dense ? "forest: leaf count not in [1, words]" : "forest: leaf count not in [1, units]";
  if (f.tree_begin[0] != 0 || f.tree_begin[f.num_trees] != count)
    return dense ? "forest: tree_begin must start at 0 and end at the word count"
                 : "forest: tree_begin must start at 0 and end at the unit count";
  return nullptr;
}

// One node of a compact (8-byte units) or dense (4-byte words) forest at unit or word i of a
// tree ending at e: its checks, its size and (a split) its right child's distance.
struct PackedNode {
  const char* error = nullptr;
  bool leaf = false;
  std::uint32_t size = 0, right = 0;
};

// Reads only within the tree: a node's checks stop at the first that fails.
PackedNode compact_node(const FlatForestView& f, std::uint32_t i, std::uint32_t e) {
  PackedNode n;
  const std::uint16_t* u = f.units + 4 * static_cast<std::size_t>(i);
  n.leaf = (u[0] & flat::kUnitLeaf) != 0;
  n.size = n.leaf ? 1 : 2;
  auto fail = [&](const char* why) {
    n.error = why;
    return n;
  };
  if (n.leaf) {
    if (f.num_joints > 1) {
      if (u[0] != flat::kUnitLeaf || u[1] != 0)
        return fail("forest: leaf unit with reserved bits set");
      const std::uint32_t l =
          static_cast<std::uint32_t>(u[2]) | (static_cast<std::uint32_t>(u[3]) << 16);
      if (l >= f.num_leaves) return fail("forest: leaf index out of range");
    } else {
      for (int c = 1; c < 4; ++c)
        if (u[c] == 0x8000) return fail("forest: leaf vote offset -32768 (outside +-32767 steps)");
    }
    return n;
  }
  n.right = u[0];
  if (e - i < 4) return fail("forest: split too near the end of its tree");
  if (n.right < 3) return fail("forest: right child not forward (offset < 3 units)");
  for (int c = 2; c < 8; ++c)
    if (u[c] == 0x8000) return fail("forest: feature offset -32768 (outside +-32767 steps)");
  return n;
}

PackedNode dense_node(const FlatForestView& f, std::uint32_t i, std::uint32_t e) {
  PackedNode n;
  const std::uint32_t* w = f.words + i;
  n.leaf = (w[0] & flat::kWordLeaf) != 0;
  auto fail = [&](const char* why) {
    n.error = why;
    return n;
  };
  if (n.leaf) {
    n.size = f.num_joints > 1 ? 1 : 2;
    if (f.num_joints > 1) {
      if ((w[0] & flat::kWordMaxIndex) >= f.num_leaves)
        return fail("forest: leaf index out of range");
    } else {
      if (e - i < 2) return fail("forest: leaf past the end of its tree");
      if ((w[0] & 0xFFFF) == 0x8000 || (w[1] & 0xFFFF) == 0x8000 || (w[1] >> 16) == 0x8000)
        return fail("forest: leaf vote offset -32768 (outside +-32767 steps)");
    }
    return n;
  }
  n.size = 3;
  n.right = w[0];
  if (e - i < 5) return fail("forest: split too near the end of its tree");
  if (n.right < 4) return fail("forest: right child not forward (offset < 4 words)");
  for (int c = 16; c < 64; c += 8)
    if (((c < 32 ? w[1] >> c : w[2] >> (c - 32)) & 0xFF) == 0x80)
      return fail("forest: feature offset -128 (outside +-127 steps)");
  return n;
}

// FlatForestView::check for the compact and dense encodings: every tree walked in pre-order
// with an explicit stack (every unit or word reached once, the right child exactly after its
// left subtree), the counts the view states, the vote table.
const char* check_packed(const FlatForestView& f, std::uint32_t& at) {
  const bool dense = f.dense();
  const std::uint32_t count = dense ? f.num_words : f.num_units;
  if (const char* why =
          check_packed_header(f, dense ? static_cast<const void*>(f.words) : f.units, count, dense))
    return why;
  const bool table = f.num_joints > 1;
  std::uint32_t nodes = 0, leaves = 0;
  for (std::uint32_t t = 0; t < f.num_trees; ++t) {
    const std::uint32_t b = f.tree_begin[t];
    const std::uint32_t e = f.tree_begin[t + 1];
    at = t;
    if (!(b < e) || e > count) return "forest: tree_begin not strictly increasing";
    std::uint32_t stack[flat::kMaxDepth];
    std::uint32_t depth = 0;
    std::uint32_t i = b;
    for (;;) {
      at = i;
      const PackedNode n = dense ? dense_node(f, i, e) : compact_node(f, i, e);
      if (n.error != nullptr) return n.error;
      ++nodes;
      if (n.leaf) {
        ++leaves;
        if (depth == 0) {
          if (i + n.size != e)
            return dense ? "forest: words after the end of a tree (unreachable)"
                         : "forest: units after the end of a tree (unreachable)";
          break;
        }
        const std::uint32_t r = stack[--depth];
        if (r != i + n.size) return "forest: right child does not follow its left subtree";
        i = r;
        continue;
      }
      if (n.right >= e - i) return "forest: right child beyond the end of its tree";
      if (depth >= flat::kMaxDepth) return "forest: tree deeper than 64 levels";
      stack[depth++] = i + n.right;
      i += n.size;  // left child; before e since right > size and i + right < e
    }
  }
  if (nodes != f.num_nodes) return "forest: node count differs from the trees' nodes";
  if (!table && leaves != f.num_leaves) return "forest: leaf count differs from the trees'";
  if (f.votes != nullptr) {
    const std::size_t nv = static_cast<std::size_t>(f.num_leaves) * f.num_joints;
    for (std::size_t j = 0; j < nv; ++j) {
      at = static_cast<std::uint32_t>(j / f.num_joints);
      for (int c = 0; c < 3; ++c)
        if (f.votes[j].offset[c] == -32768)
          return "forest: leaf vote offset -32768 (outside +-32767 steps)";
    }
  }
  at = 0;
  return nullptr;
}

}  // namespace

const char* FlatForestView::check(std::uint32_t* where) const {
  std::uint32_t dummy = 0;
  std::uint32_t& at = where != nullptr ? *where : dummy;
  at = 0;
  if (words != nullptr || units != nullptr) return check_packed(*this, at);
  if (votes != nullptr || class_votes != nullptr || num_units != 0 || num_words != 0)
    return "forest: compact or dense fields without units or words";
  if (nodes == nullptr || tree_begin == nullptr || leaves == nullptr)
    return "forest: an array is missing";
  if (features != nullptr && features_f32 != nullptr)
    return "forest: both feature tables (quantised and exact) are set";
  if (features == nullptr && features_f32 == nullptr && num_features != 0)
    return "forest: the feature table is missing";
  const void* ftab = features != nullptr ? static_cast<const void*>(features)
                                         : static_cast<const void*>(features_f32);
  if (!aligned(nodes, 8) || (ftab != nullptr && !aligned(ftab, flat::kAlign)) ||
      !aligned(leaves, flat::kAlign) || !aligned(tree_begin, 4))
    return "forest: an array is not aligned (nodes 8, features and leaves 16 bytes)";
  if (num_trees == 0 || num_trees > flat::kMaxTrees) return "forest: tree count not in [1, 64]";
  if (num_joints == 0 || num_joints > flat::kMaxJoints) return "forest: joint count not in [1, 64]";
  if (num_nodes == 0 || num_nodes > flat::kMaxNodes) return "forest: node count not in [1, 2^28]";
  if (num_leaves == 0 || num_leaves > num_nodes) return "forest: leaf count not in [1, nodes]";
  if (num_features > num_nodes) return "forest: more features than nodes";
  if (exact()) {
    if (offset_step != 0.0f) return "forest: offset_step must be 0 with exact features";
  } else if (features != nullptr &&
             (!std::isfinite(offset_step) || !(offset_step >= flat::kMinOffsetMm) ||
              offset_step * static_cast<float>(flat::kOffsetSteps) > flat::kMaxOffsetMm)) {
    return "forest: offset_step not in [2^-60, 1000 / 32767] mm";
  }
  if (tree_begin[0] != 0 || tree_begin[num_trees] != num_nodes)
    return "forest: tree_begin must start at 0 and end at the node count";
  for (std::uint32_t t = 0; t < num_trees; ++t) {
    const std::uint32_t b = tree_begin[t];
    const std::uint32_t e = tree_begin[t + 1];
    at = t;
    if (!(b < e) || e > num_nodes) return "forest: tree_begin not strictly increasing";
    // Pre-order walk with an explicit stack of pending right children: every node is reached
    // exactly once, the right child follows its left subtree exactly, the tree ends at e.
    std::uint32_t stack[flat::kMaxDepth];
    std::uint32_t depth = 0;
    std::uint32_t i = b;
    for (;;) {
      at = i;
      const FlatNode& n = nodes[i];
      if (n.is_leaf()) {
        if (n.link != flat::kLeafBit) return "forest: leaf node with reserved bits set";
        if (n.index >= num_leaves) return "forest: leaf index out of range";
        if (depth == 0) {
          if (i + 1 != e) return "forest: nodes after the end of a tree (unreachable)";
          break;
        }
        const std::uint32_t r = stack[--depth];
        if (r != i + 1) return "forest: right child does not follow its left subtree";
        i = r;
        continue;
      }
      const std::uint32_t k = n.kind();
      if (k != static_cast<std::uint32_t>(FeatureKind::kNormalDifference) &&
          k != static_cast<std::uint32_t>(FeatureKind::kDepthDifference) &&
          k != static_cast<std::uint32_t>(FeatureKind::kNormalDirection))
        return "forest: unknown feature kind";
      const std::uint32_t off = n.right_offset();
      if (off < 2) return "forest: right child not forward (offset < 2)";
      if (off >= e - i) return "forest: right child beyond the end of its tree";
      if (n.index >= num_features) return "forest: feature index out of range";
      if (depth >= flat::kMaxDepth) return "forest: tree deeper than 64 levels";
      stack[depth++] = i + off;
      ++i;  // left child; i + 1 < e since off >= 2 and i + off < e
    }
  }
  for (std::uint32_t j = 0; j < num_features; ++j) {
    at = j;
    float thr;
    if (exact()) {
      const FlatFeatureF32& ft = features_f32[j];
      for (int c = 0; c < 3; ++c) {
        if (!finite_bounded(ft.d1[c], flat::kMaxOffsetMm) ||
            !finite_bounded(ft.d2[c], flat::kMaxOffsetMm))
          return "forest: feature offset not finite or beyond 1000 mm";
        if (!offset_magnitude_ok(ft.d1[c]) || !offset_magnitude_ok(ft.d2[c]))
          return "forest: feature offset neither 0 nor at least 2^-60 mm";
      }
      if (ft.reserved != 0) return "forest: feature reserved word not 0";
      thr = ft.threshold;
    } else {
      const FlatFeature& ft = features[j];
      for (int c = 0; c < 3; ++c)
        if (ft.d1[c] < -flat::kOffsetSteps || ft.d2[c] < -flat::kOffsetSteps)
          return "forest: feature offset -32768 (outside +-32767 steps)";
      thr = ft.threshold;
    }
    if (!finite_bounded(thr, flat::kMaxThreshold))
      return "forest: feature threshold not finite or beyond 1e6";
  }
  const std::size_t nv = static_cast<std::size_t>(num_leaves) * num_joints;
  for (std::size_t j = 0; j < nv; ++j) {
    at = static_cast<std::uint32_t>(j / num_joints);
    const LeafVote& v = leaves[j];
    for (int c = 0; c < 3; ++c)
      if (!finite_bounded(v.offset[c], flat::kMaxVoteMm))
        return "forest: leaf vote offset not finite or beyond 10 m";
    if (!std::isfinite(v.weight) || v.weight < 0.0f || v.weight > 1.0f)
      return "forest: leaf vote weight not in [0, 1]";
  }
  at = 0;
  return nullptr;
}

std::uint32_t FlatForestView::evaluate_tree(std::uint32_t t, const FeatureContext& ctx,
                                            const Eigen::Vector3f& p,
                                            const Eigen::Matrix3f& R) const {
  if (dense()) return walk_dense(*this, t, ctx, p, R);
  if (compact()) return walk_compact(*this, t, ctx, p, R);
  if (exact()) return walk(*this, ExactFeatures{features_f32}, t, ctx, p, R);
  return walk(*this, QuantisedFeatures{features, offset_step}, t, ctx, p, R);
}

// One pixel: its trees one after the other (measured faster than lock-step lanes over a point's
// 2-3 trees, bench_forest), with the encoding dispatched once per call.
int add_votes(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f& p,
              const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight,
              float min_weight) {
  int pushed = 0;
  if (f.dense()) {
    for (std::uint32_t t = 0; t < f.num_trees; ++t)
      pushed +=
          push_votes(f, walk_dense(f, t, ctx, p, R), p, R, per_joint, point_weight, min_weight);
  } else if (f.compact()) {
    for (std::uint32_t t = 0; t < f.num_trees; ++t)
      pushed +=
          push_votes(f, walk_compact(f, t, ctx, p, R), p, R, per_joint, point_weight, min_weight);
  } else if (f.exact()) {
    const ExactFeatures fs{f.features_f32};
    for (std::uint32_t t = 0; t < f.num_trees; ++t)
      pushed += push_votes(f, walk(f, fs, t, ctx, p, R), p, R, per_joint, point_weight, min_weight);
  } else {
    const QuantisedFeatures fs{f.features, f.offset_step};
    for (std::uint32_t t = 0; t < f.num_trees; ++t)
      pushed += push_votes(f, walk(f, fs, t, ctx, p, R), p, R, per_joint, point_weight, min_weight);
  }
  return pushed;
}

void evaluate_batch(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f* p,
                    const Eigen::Matrix3f* R, int r_stride, int n, std::uint32_t* leaf_out,
                    Traversal how) {
  if (n <= 0) return;
  if (how == Traversal::kAuto) how = ctx.texels != nullptr ? Traversal::kSimd : Traversal::kLanes;
  // The SIMD kernels compute pixel indices in float arithmetic: exact below 2^24 pixels.
  const bool simd_ok = ctx.texels != nullptr && ctx.width > 0 && ctx.height > 0 &&
                       static_cast<std::int64_t>(ctx.width) * ctx.height < (std::int64_t{1} << 24);
  if (!simd_ok) how = Traversal::kLanes;
  if (how != Traversal::kLanes) {
    const TraversalInput in = traversal_input(f, ctx, p, R, r_stride, n, leaf_out);
    const int q = encoding_of(f);
#if defined(PALMTREE_HAVE_AVX2_KERNEL) && !defined(PALMTREE_SIMD_SCALAR)
    if (how == Traversal::kSimd && detail::cpu_has_avx2()) return detail::run_traversal_avx2(in, q);
#endif
    if (how == Traversal::kSimdScalar) return run_simd<simd::Scalar>(in, q);
    return run_simd<simd::Native>(in, q);  // kSimd without AVX2, kSimd4
  }
  const Eigen::Vector3f* pt[flat::kLanes];
  const Eigen::Matrix3f* fr[flat::kLanes];
  std::uint32_t cur[flat::kLanes];
  const std::size_t total = static_cast<std::size_t>(n) * f.num_trees;
  for (std::size_t first = 0; first < total; first += flat::kLanes) {
    const int count = static_cast<int>(total - first < static_cast<std::size_t>(flat::kLanes)
                                           ? total - first
                                           : static_cast<std::size_t>(flat::kLanes));
    for (int l = 0; l < count; ++l) {
      const std::size_t lane = first + static_cast<std::size_t>(l);
      const std::size_t i = lane / f.num_trees;
      const std::uint32_t t = static_cast<std::uint32_t>(lane % f.num_trees);
      pt[l] = p + i;
      fr[l] = R + i * static_cast<std::size_t>(r_stride);
      cur[l] = f.tree_begin[t];
    }
    run_lanes(f, ctx, pt, fr, cur, count);
    for (int l = 0; l < count; ++l) leaf_out[first + static_cast<std::size_t>(l)] = cur[l];
  }
}

int add_votes_batch(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f* p,
                    const Eigen::Matrix3f* R, int r_stride, int n, VoteBuffer* per_joint,
                    float point_weight, float min_weight, Traversal how) {
  // Points per chunk: as many as 1024 (point, tree) leaf indices on the stack hold, so a
  // chunk keeps every lock-step lane busy (1024 points with one tree, 16 with 64).
  constexpr int kLeaves = 1024;
  static_assert(kLeaves >= flat::kMaxTrees);
  std::uint32_t leaves[kLeaves];
  const int chunk = kLeaves / static_cast<int>(f.num_trees > 0 ? f.num_trees : 1);
  int pushed = 0;
  for (int i0 = 0; i0 < n; i0 += chunk) {
    const int m = n - i0 < chunk ? n - i0 : chunk;
    const Eigen::Matrix3f* Ri = R + static_cast<std::size_t>(i0) * r_stride;
    evaluate_batch(f, ctx, p + i0, Ri, r_stride, m, leaves, how);
    for (int i = 0; i < m; ++i) {
      const Eigen::Matrix3f& Rp = Ri[static_cast<std::size_t>(i) * r_stride];
      for (std::uint32_t t = 0; t < f.num_trees; ++t)
        pushed += push_votes(f, leaves[static_cast<std::size_t>(i) * f.num_trees + t], p[i0 + i],
                             Rp, per_joint, point_weight, min_weight);
    }
  }
  return pushed;
}

}  // namespace palmtree
