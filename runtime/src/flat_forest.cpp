#include <palmtree/flat_forest.h>
#include <palmtree/simd.h>

#include <cmath>
#include <cstdint>
#include <cstring>

namespace palmtree {

namespace {

bool aligned(const void* p, std::size_t a) { return reinterpret_cast<std::uintptr_t>(p) % a == 0; }

bool finite_bounded(float v, float bound) { return std::isfinite(v) && std::fabs(v) <= bound; }

// The value of a feature whose two probes are already projected: exactly features.h's
// normal_difference / depth_difference after their probe_pixel calls.
inline float normal_value(const FeatureContext& c, const ProbePixel& a, const ProbePixel& b) {
  const float* na = c.normals + 3 * a.index;
  const float* nb = c.normals + 3 * b.index;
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
      // The same expressions as features.h's normal_difference / depth_difference.
      const Eigen::Vector3f q1 = probe_point(p, R, d1);
      const Eigen::Vector3f q2 = probe_point(p, R, d2);
      pa[l] = probe_pixel(ctx, q1);
      pb[l] = probe_pixel(ctx, q2);
      if (kind[l] == static_cast<std::uint8_t>(FeatureKind::kDepthDifference)) {
        prefetch(ctx.depth + pa[l].index);
        prefetch(ctx.depth + pb[l].index);
      } else {
        prefetch(ctx.normals + 3 * pa[l].index);
        prefetch(ctx.normals + 3 * pb[l].index);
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

void run_lanes(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f* const* pt,
               const Eigen::Matrix3f* const* fr, std::uint32_t* cur, int count) {
  if (f.exact())
    run_lanes_with(f, ExactFeatures{f.features_f32}, ctx, pt, fr, cur, count);
  else
    run_lanes_with(f, QuantisedFeatures{f.features, f.offset_step}, ctx, pt, fr, cur, count);
}

// ---- SIMD lock-step traversal over probe texels -------------------------------------------
// kGroups x 4 (point, tree) jobs ride in the four lanes of kGroups vectors of a backend. Each
// step runs three passes over the groups, so that one group's memory accesses overlap with
// the others' arithmetic: (1) read the lanes' nodes (scalar; a lane at a leaf writes its
// result and takes the next job, so lanes stay busy) and prefetch their features; (2) gather
// the features (one or two 16-byte loads per lane, transposed), compute both probes of every
// lane with vector arithmetic in exactly features.h's order, prefetch the probed texels; (3)
// gather one 16-byte texel per probe, decide, step, prefetch the next nodes. Idle lanes (no
// jobs left) compute on feature 0 and are ignored. Every operation is one the SIMD header
// gives bit for bit on every backend, so the leaves equal evaluate_tree's.
inline constexpr int kGroups = 4;  // measured: 2 groups 1.5x slower, 8 no faster (bench_forest)

template <class B>
struct SimdGroup {
  alignas(16) float st[12][4];        // per lane: p (3), then R row-major (9)
  alignas(16) std::int32_t cur[4];    // node index
  alignas(16) std::int32_t link[4];   // the current node's link word (kind, right offset)
  alignas(16) std::int32_t alive[4];  // -1: the lane holds a job, 0: idle
  alignas(16) std::int32_t at_a[4];   // byte offsets of the probed texels
  alignas(16) std::int32_t at_b[4];
  std::size_t job[4];
  const float* fp[4];
  typename B::m4 in_a, in_b;
  typename B::f4 thr;
  std::int32_t kinds;  // OR of the four link words: any depth-difference split among them?
};

template <class B, bool kQuantised>
void run_simd(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f* p,
              const Eigen::Matrix3f* R, int r_stride, int n, std::uint32_t* leaf_out) {
  using f4 = typename B::f4;
  using i4 = typename B::i4;
  using m4 = typename B::m4;
  using Group = SimdGroup<B>;
  const std::uint32_t trees = f.num_trees;
  const std::size_t total = static_cast<std::size_t>(n) * trees;
  std::size_t next = 0;  // the next job: point next_i, tree next_t
  std::size_t next_i = 0;
  std::uint32_t next_t = 0;
  int alive_lanes = 0;
  // Idle lanes and lanes at a leaf read feature 0, or this record when there is none.
  alignas(16) static constexpr float kNoFeature[8] = {};
  const float* ftab = kQuantised ? reinterpret_cast<const float*>(f.features)
                                 : reinterpret_cast<const float*>(f.features_f32);
  constexpr std::size_t kStride = kQuantised ? 4 : 8;  // floats per feature record
  const float* feat0 = f.num_features > 0 ? ftab : kNoFeature;
  Group groups[kGroups];
  // Lane l of g takes the next job, or goes idle (stays where it is, never steps again).
  auto assign = [&](Group& g, int l) {
    if (next >= total) {
      if (g.alive[l] != 0) --alive_lanes;
      g.alive[l] = 0;
      return false;
    }
    if (g.alive[l] == 0) ++alive_lanes;
    g.alive[l] = -1;
    const std::size_t i = next_i;
    g.job[l] = next++;
    g.cur[l] = static_cast<std::int32_t>(f.tree_begin[next_t]);
    if (++next_t == trees) {
      next_t = 0;
      ++next_i;
    }
    const Eigen::Vector3f& pp = p[i];
    const Eigen::Matrix3f& RR = R[i * static_cast<std::size_t>(r_stride)];
    for (int c = 0; c < 3; ++c) g.st[c][l] = pp[c];
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) g.st[3 + 3 * r + c][l] = RR(r, c);
    return true;
  };
  for (Group& g : groups) {
    for (auto& row : g.st)
      for (float& x : row) x = 0.f;
    for (int l = 0; l < 4; ++l) {
      g.cur[l] = g.link[l] = g.alive[l] = g.at_a[l] = g.at_b[l] = 0;
      g.job[l] = 0;
      g.fp[l] = feat0;
    }
    g.kinds = 0;
    for (int l = 0; l < 4; ++l) assign(g, l);
  }

  const f4 fx = B::set1(ctx.K.fx), fy = B::set1(ctx.K.fy), cx = B::set1(ctx.K.cx),
           cy = B::set1(ctx.K.cy), u0 = B::set1(static_cast<float>(ctx.u0)),
           v0 = B::set1(static_cast<float>(ctx.v0)), half = B::set1(0.5f),
           wd = B::set1(static_cast<float>(ctx.width)),
           ht = B::set1(static_cast<float>(ctx.height)), zero = B::set1(0.f), one = B::set1(1.f),
           min_depth = B::set1(kMinProbeDepth), quarter = B::set1(0.25f),
           miss = B::set1(kNormalMiss), bg_off = B::set1(kDepthBackgroundOffset),
           step = B::set1(f.offset_step);
  alignas(16) static constexpr std::int32_t kOnes[4] = {1, 1, 1, 1};
  const i4 ones = B::load_i(kOnes);
  const i4 offset_mask = B::set1_i(static_cast<std::int32_t>(flat::kOffsetMask));
  const i4 kind_mask = B::set1_i(static_cast<std::int32_t>(flat::kKindMask));
  const i4 depth_kind = B::set1_i(static_cast<std::int32_t>(
      static_cast<std::uint32_t>(FeatureKind::kDepthDifference) << flat::kKindShift));
  const char* tex = reinterpret_cast<const char*>(ctx.texels);

  while (alive_lanes > 0) {
    // (1) nodes; a lane at a leaf finishes its job and takes the next one.
    for (Group& g : groups) {
      std::uint32_t kinds = 0;
      auto lane = [&](int l) {
        FlatNode nd = f.nodes[g.cur[l]];
        if (nd.is_leaf()) [[unlikely]] {
          bool live = g.alive[l] != 0;
          while (live && nd.is_leaf()) {
            leaf_out[g.job[l]] = nd.index;
            live = assign(g, l);
            nd = f.nodes[g.cur[l]];
          }
          if (!live || nd.is_leaf()) {
            g.fp[l] = feat0;
            g.link[l] = 0;
            return;
          }
        }
        g.fp[l] = ftab + kStride * nd.index;
        g.link[l] = static_cast<std::int32_t>(nd.link);
        kinds |= nd.link;
      };
      lane(0);
      lane(1);
      lane(2);
      lane(3);
      g.kinds = static_cast<std::int32_t>(kinds & flat::kKindMask);
    }
    if (alive_lanes == 0) break;

    // (2) features and probes.
    for (Group& g : groups) {
      f4 d1x, d1y, d1z, d2x, d2y, d2z, thr;
      if constexpr (kQuantised) {
        f4 w0, w1, w2, w3;
        B::gather4(g.fp[0], g.fp[1], g.fp[2], g.fp[3], w0, w1, w2, w3);
        auto lo = [&](f4 w) {
          return B::mul(B::to_float(B::template sra<16>(B::template shl<16>(B::as_int(w)))), step);
        };
        auto hi = [&](f4 w) {
          return B::mul(B::to_float(B::template sra<16>(B::as_int(w))), step);
        };
        d1x = lo(w0);
        d1y = hi(w0);
        d1z = lo(w1);
        d2x = hi(w1);
        d2y = lo(w2);
        d2z = hi(w2);
        thr = w3;
      } else {
        f4 unused;
        B::gather4(g.fp[0], g.fp[1], g.fp[2], g.fp[3], d1x, d1y, d1z, d2x);
        B::gather4(g.fp[0] + 4, g.fp[1] + 4, g.fp[2] + 4, g.fp[3] + 4, d2y, d2z, thr, unused);
      }
      g.thr = thr;
      const f4 px = B::load(g.st[0]), py = B::load(g.st[1]), pz = B::load(g.st[2]);
      const f4 r00 = B::load(g.st[3]), r01 = B::load(g.st[4]), r02 = B::load(g.st[5]);
      const f4 r10 = B::load(g.st[6]), r11 = B::load(g.st[7]), r12 = B::load(g.st[8]);
      const f4 r20 = B::load(g.st[9]), r21 = B::load(g.st[10]), r22 = B::load(g.st[11]);
      // features.h's probe_point and probe_pixel, lane by lane. Lanes not in front of the
      // camera compute with depth 1 and are then selected away, as the scalar code's iz = 0.
      auto probe = [&](f4 dx, f4 dy, f4 dz, m4& inside, std::int32_t* at) {
        const f4 qx = B::add(px, B::add(B::mul(r00, dx), B::add(B::mul(r01, dy), B::mul(r02, dz))));
        const f4 qy = B::add(py, B::add(B::mul(r10, dx), B::add(B::mul(r11, dy), B::mul(r12, dz))));
        const f4 qz = B::add(pz, B::add(B::mul(r20, dx), B::add(B::mul(r21, dy), B::mul(r22, dz))));
        const m4 front = B::ge(qz, min_depth);
        const f4 iz = B::div(one, B::max(qz, min_depth));
        const f4 fu = B::add(B::sub(B::add(B::mul(B::mul(fx, qx), iz), cx), u0), half);
        const f4 fv = B::add(B::sub(B::add(B::mul(B::mul(fy, qy), iz), cy), v0), half);
        inside = B::mand(B::mand(front, B::mand(B::ge(fu, zero), B::ge(fv, zero))),
                         B::mand(B::lt(fu, wd), B::lt(fv, ht)));
        // Pixel index iv * width + iu in float arithmetic, exact below 2^24 pixels (checked
        // by the caller), then the texel's byte offset (16 bytes a texel).
        const f4 iu = B::to_float(B::trunc(B::keep(inside, fu)));
        const f4 iv = B::to_float(B::trunc(B::keep(inside, fv)));
        B::store_i(at, B::template shl<4>(B::trunc(B::add(B::mul(iv, wd), iu))));
      };
      probe(d1x, d1y, d1z, g.in_a, g.at_a);
      probe(d2x, d2y, d2z, g.in_b, g.at_b);
    }

    // (3) texels, decisions, steps.
    for (Group& g : groups) {
      f4 ax, ay, az, ad, bx, by, bz, bd;
      B::gather4(reinterpret_cast<const float*>(tex + g.at_a[0]),
                 reinterpret_cast<const float*>(tex + g.at_a[1]),
                 reinterpret_cast<const float*>(tex + g.at_a[2]),
                 reinterpret_cast<const float*>(tex + g.at_a[3]), ax, ay, az, ad);
      B::gather4(reinterpret_cast<const float*>(tex + g.at_b[0]),
                 reinterpret_cast<const float*>(tex + g.at_b[1]),
                 reinterpret_cast<const float*>(tex + g.at_b[2]),
                 reinterpret_cast<const float*>(tex + g.at_b[3]), bx, by, bz, bd);
      // features.h's normal_difference on texels (the mask is folded into them).
      const f4 aa = B::add(B::add(B::mul(ax, ax), B::mul(ay, ay)), B::mul(az, az));
      const f4 bb = B::add(B::add(B::mul(bx, bx), B::mul(by, by)), B::mul(bz, bz));
      const m4 hit =
          B::mand(B::mand(g.in_a, g.in_b), B::mand(B::ge(aa, quarter), B::ge(bb, quarter)));
      const f4 dot = B::add(B::add(B::mul(ax, bx), B::mul(ay, by)), B::mul(az, bz));
      f4 v = B::select(hit, dot, miss);
      const i4 link = B::load_i(g.link);
      if (g.kinds != 0) {
        // depth_difference: misses read the background p.z + 1000 mm.
        const f4 bg = B::add(B::load(g.st[2]), bg_off);
        const f4 da = B::select(B::mand(g.in_a, B::gt(ad, zero)), ad, bg);
        const f4 db = B::select(B::mand(g.in_b, B::gt(bd, zero)), bd, bg);
        v = B::select(B::ieq(B::iand(link, kind_mask), depth_kind), B::sub(da, db), v);
      }
      // Left child i + 1 when v < threshold, else i + offset; idle lanes stay.
      const i4 stride = B::select_i(B::lt(v, g.thr), ones, B::iand(link, offset_mask));
      B::store_i(g.cur, B::iadd(B::load_i(g.cur), B::iand(stride, B::load_i(g.alive))));
    }
  }
}

template <class B>
void run_simd_any(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f* p,
                  const Eigen::Matrix3f* R, int r_stride, int n, std::uint32_t* leaf_out) {
  if (f.exact())
    run_simd<B, false>(f, ctx, p, R, r_stride, n, leaf_out);
  else
    run_simd<B, true>(f, ctx, p, R, r_stride, n, leaf_out);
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

int push_votes(const FlatForestView& f, std::uint32_t leaf, const Eigen::Vector3f& p,
               const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight,
               float min_weight) {
  int pushed = 0;
  const LeafVote* lv = f.leaf(leaf);
  for (std::uint32_t k = 0; k < f.num_joints; ++k) {
    if (!(lv[k].weight > min_weight)) continue;
    const Eigen::Vector3f o(lv[k].offset[0], lv[k].offset[1], lv[k].offset[2]);
    if (per_joint[k].push(p + R * o, point_weight * lv[k].weight)) ++pushed;
  }
  return pushed;
}

}  // namespace

const char* FlatForestView::check(std::uint32_t* where) const {
  std::uint32_t dummy = 0;
  std::uint32_t& at = where != nullptr ? *where : dummy;
  at = 0;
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
             (!std::isfinite(offset_step) || !(offset_step > 0.0f) ||
              offset_step * static_cast<float>(flat::kOffsetSteps) > flat::kMaxOffsetMm)) {
    return "forest: offset_step not in (0, 1000 / 32767] mm";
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
          k != static_cast<std::uint32_t>(FeatureKind::kDepthDifference))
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
      for (int c = 0; c < 3; ++c)
        if (!finite_bounded(ft.d1[c], flat::kMaxOffsetMm) ||
            !finite_bounded(ft.d2[c], flat::kMaxOffsetMm))
          return "forest: feature offset not finite or beyond 1000 mm";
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
  if (exact()) return walk(*this, ExactFeatures{features_f32}, t, ctx, p, R);
  return walk(*this, QuantisedFeatures{features, offset_step}, t, ctx, p, R);
}

// One pixel: its trees one after the other (measured faster than lock-step lanes over a point's
// 2-3 trees, bench_forest), with the encoding dispatched once per call.
int add_votes(const FlatForestView& f, const FeatureContext& ctx, const Eigen::Vector3f& p,
              const Eigen::Matrix3f& R, VoteBuffer* per_joint, float point_weight,
              float min_weight) {
  int pushed = 0;
  if (f.exact()) {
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
  // The SIMD kernel computes pixel indices in float arithmetic: exact below 2^24 pixels.
  const bool simd_ok = ctx.texels != nullptr &&
                       static_cast<std::int64_t>(ctx.width) * ctx.height < (std::int64_t{1} << 24);
  if (!simd_ok && how != Traversal::kLanes) how = Traversal::kLanes;
  if (how == Traversal::kSimd)
    return run_simd_any<simd::Native>(f, ctx, p, R, r_stride, n, leaf_out);
  if (how == Traversal::kSimdScalar)
    return run_simd_any<simd::Scalar>(f, ctx, p, R, r_stride, n, leaf_out);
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
