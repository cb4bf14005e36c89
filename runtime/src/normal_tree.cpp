#include <palmtree/crc32c.h>
#include <palmtree/normal_tree.h>
#include <palmtree/normals.h>
#include <palmtree/simd.h>

#include <cmath>
#include <cstring>

#include "normal_tree_kernel.h"

namespace palmtree {
namespace {

using ntree::kHeaderBytes;
using ntree::kLeafBytes;
using ntree::kNodeBytes;
using ntree::kTreeEntryBytes;

std::uint32_t rd_u32(const std::uint8_t* p) {
  std::uint32_t v;
  std::memcpy(&v, p, 4);
  return v;
}
float rd_f32(const std::uint8_t* p) {
  float v;
  std::memcpy(&v, p, 4);
  return v;
}
NormalTreeNode rd_node(const std::uint8_t* p) {
  NormalTreeNode n;
  std::memcpy(&n, p, sizeof n);
  return n;
}

NormalTreeCheck fail(NormalTreeStatus s, const char* msg, std::uint32_t index = 0) {
  return NormalTreeCheck{s, msg, index};
}

// Walks one tree in pre-order and checks that node `i` starts a subtree of depth
// <= max_depth - d whose right children sit right after their left subtrees. Returns the
// index one past the subtree, or 0 on error (0 can never be a valid end). Recursion is
// bounded by max_depth <= kMaxDepth.
std::uint32_t walk(const std::uint8_t* nodes, std::uint32_t count, std::uint32_t i, std::uint32_t d,
                   std::uint32_t max_depth, NormalTreeCheck* err) {
  const NormalTreeNode n = rd_node(nodes + static_cast<std::size_t>(i) * kNodeBytes);
  if (n.is_leaf()) return i + 1;
  if (d >= max_depth) {
    *err = fail(NormalTreeStatus::kBadStructure, "tree deeper than the header's max_depth", i);
    return 0;
  }
  if (i + 1 >= count) {
    *err = fail(NormalTreeStatus::kBadStructure, "split node's left child is past the tree end", i);
    return 0;
  }
  if (n.child <= i + 1 || n.child >= count) {
    *err = fail(NormalTreeStatus::kBadStructure,
                "split node's right child index out of range or not forward", i);
    return 0;
  }
  const std::uint32_t end_left = walk(nodes, count, i + 1, d + 1, max_depth, err);
  if (end_left == 0) return 0;
  if (end_left != n.child) {
    *err = fail(NormalTreeStatus::kBadStructure,
                "split node's right child does not follow its left subtree", i);
    return 0;
  }
  return walk(nodes, count, n.child, d + 1, max_depth, err);
}

}  // namespace

NormalTreeCheck verify_normal_tree(const void* data, std::size_t size, NormalTreeInfo* info) {
  if (data == nullptr) return fail(NormalTreeStatus::kNullBuffer, "model buffer is null");
  const auto* b = static_cast<const std::uint8_t*>(data);
  if (size < kHeaderBytes)
    return fail(NormalTreeStatus::kTruncated, "model shorter than the 48-byte header");
  if (std::memcmp(b, ntree::kMagic, 4) != 0)
    return fail(NormalTreeStatus::kBadMagic, "magic is not 'PTNT' (not a normal tree model)");
  if (rd_u32(b + 4) != ntree::kFormatVersion)
    return fail(NormalTreeStatus::kBadVersion, "format version is not 1");
  const std::uint32_t total = rd_u32(b + 8);
  if (total > size)
    return fail(NormalTreeStatus::kTruncated, "model shorter than its header's total length");
  if (total != size)
    return fail(NormalTreeStatus::kBadLength, "header's total length differs from the buffer size");
  if (crc32c(b + 16, size - 16) != rd_u32(b + 12))
    return fail(NormalTreeStatus::kBadChecksum, "CRC-32C mismatch (corrupt model)");

  NormalTreeInfo in;
  if (rd_u32(b + 16) != 0) return fail(NormalTreeStatus::kBadHeader, "flags are not 0");
  in.radius_mm = rd_f32(b + 20);
  in.background_mm = rd_f32(b + 24);
  in.max_depth = rd_u32(b + 28);
  in.theta_levels = rd_u32(b + 32);
  in.tree_count = rd_u32(b + 36);
  in.node_count = rd_u32(b + 40);
  in.leaf_count = rd_u32(b + 44);
  if (!(in.radius_mm > 0.0f && in.radius_mm <= ntree::kMaxRadiusMm))
    return fail(NormalTreeStatus::kBadHeader, "radius_mm not in (0, 100]");
  if (!(in.background_mm > 0.0f && in.background_mm <= ntree::kMaxBackgroundMm))
    return fail(NormalTreeStatus::kBadHeader, "background_mm not in (0, 100000]");
  if (in.max_depth < 1 || in.max_depth > ntree::kMaxDepth)
    return fail(NormalTreeStatus::kBadHeader, "max_depth not in [1, 32]");
  if (in.theta_levels > in.max_depth)
    return fail(NormalTreeStatus::kBadHeader, "theta_levels greater than max_depth");
  if (in.tree_count < 1 || in.tree_count > ntree::kMaxTrees)
    return fail(NormalTreeStatus::kBadHeader, "tree_count not in [1, 64]");
  if (in.node_count < 1 || in.node_count > ntree::kMaxNodes)
    return fail(NormalTreeStatus::kBadHeader, "node_count not in [1, 2^24]");
  if (in.leaf_count < 1 || in.leaf_count > in.node_count)
    return fail(NormalTreeStatus::kBadHeader, "leaf_count not in [1, node_count]");
  const std::uint64_t expect = kHeaderBytes + std::uint64_t{kTreeEntryBytes} * in.tree_count +
                               std::uint64_t{kNodeBytes} * in.node_count +
                               std::uint64_t{kLeafBytes} * in.leaf_count;
  if (expect != size)
    return fail(NormalTreeStatus::kBadLength, "total length does not match the header's counts");

  const std::uint8_t* table = b + kHeaderBytes;
  const std::uint8_t* nodes = table + kTreeEntryBytes * in.tree_count;
  const std::uint8_t* leaves = nodes + kNodeBytes * in.node_count;

  // Tree table: contiguous, non-empty, covering all nodes.
  std::uint64_t next = 0;
  for (std::uint32_t t = 0; t < in.tree_count; ++t) {
    const std::uint32_t first = rd_u32(table + kTreeEntryBytes * t);
    const std::uint32_t count = rd_u32(table + kTreeEntryBytes * t + 4);
    if (first != next)
      return fail(NormalTreeStatus::kBadTreeTable,
                  "tree's first_node does not follow the previous tree", t);
    if (count < 1 || count > in.node_count - first)
      return fail(NormalTreeStatus::kBadTreeTable, "tree's node_count empty or past the node array",
                  t);
    next = std::uint64_t{first} + count;
  }
  if (next != in.node_count)
    return fail(NormalTreeStatus::kBadTreeTable, "trees do not cover the node array");

  // Nodes, one by one.
  const std::int32_t r2max = ntree::kOffsetSteps * ntree::kOffsetSteps;
  for (std::uint32_t i = 0; i < in.node_count; ++i) {
    const NormalTreeNode n = rd_node(nodes + kNodeBytes * static_cast<std::size_t>(i));
    if (n.is_leaf()) {
      if (n.leaf() >= in.leaf_count)
        return fail(NormalTreeStatus::kBadNode, "leaf index out of range", i);
      std::uint32_t tbits;
      std::memcpy(&tbits, &n.threshold, 4);
      if (tbits != 0 || n.off[0] != 0 || n.off[1] != 0 || n.off[2] != 0 || n.off[3] != 0)
        return fail(NormalTreeStatus::kBadNode, "leaf node's threshold/offsets are not 0", i);
    } else {
      if (!std::isfinite(n.threshold) || std::fabs(n.threshold) > ntree::kMaxThreshold)
        return fail(NormalTreeStatus::kBadNode, "threshold not finite or beyond 1e6", i);
      for (int k = 0; k < 4; k += 2) {
        const std::int32_t x = n.off[k], y = n.off[k + 1];
        if (x < -ntree::kOffsetSteps || y < -ntree::kOffsetSteps || x * x + y * y > r2max)
          return fail(NormalTreeStatus::kBadNode, "probe offset outside the radius disc", i);
      }
    }
  }

  // Structure, tree by tree.
  for (std::uint32_t t = 0; t < in.tree_count; ++t) {
    const std::uint32_t first = rd_u32(table + kTreeEntryBytes * t);
    const std::uint32_t count = rd_u32(table + kTreeEntryBytes * t + 4);
    NormalTreeCheck err;
    const std::uint32_t end =
        walk(nodes + kNodeBytes * static_cast<std::size_t>(first), count, 0, 0, in.max_depth, &err);
    if (end == 0) {
      err.index += first;
      return err;
    }
    if (end != count)
      return fail(NormalTreeStatus::kBadStructure, "tree has nodes not reachable from its root", t);
  }

  // Leaves: finite unit vectors.
  for (std::uint32_t l = 0; l < in.leaf_count; ++l) {
    const float x = rd_f32(leaves + kLeafBytes * l);
    const float y = rd_f32(leaves + kLeafBytes * l + 4);
    const float z = rd_f32(leaves + kLeafBytes * l + 8);
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z))
      return fail(NormalTreeStatus::kBadLeaf, "leaf normal not finite", l);
    const float n2 = x * x + y * y + z * z;
    if (std::fabs(n2 - 1.0f) > 1e-4f)
      return fail(NormalTreeStatus::kBadLeaf, "leaf normal not unit length", l);
  }
  if (info) *info = in;
  return NormalTreeCheck{};
}

NormalTreeCheck NormalTree::load(const void* data, std::size_t size) {
  nodes_ = nullptr;
  leaves_ = nullptr;
  trees_ = nullptr;
  info_ = NormalTreeInfo{};
  if (data != nullptr && reinterpret_cast<std::uintptr_t>(data) % 4 != 0)
    return fail(NormalTreeStatus::kMisaligned, "model buffer not 4-byte aligned");
  NormalTreeInfo in;
  const NormalTreeCheck c = verify_normal_tree(data, size, &in);
  if (!c.ok()) return c;
  const auto* b = static_cast<const std::uint8_t*>(data);
  trees_ = reinterpret_cast<const std::uint32_t*>(b + kHeaderBytes);
  nodes_ =
      reinterpret_cast<const NormalTreeNode*>(b + kHeaderBytes + kTreeEntryBytes * in.tree_count);
  leaves_ = reinterpret_cast<const float*>(b + kHeaderBytes + kTreeEntryBytes * in.tree_count +
                                           kNodeBytes * in.node_count);
  info_ = in;
  step_mm_ = in.radius_mm / static_cast<float>(ntree::kOffsetSteps);
  return c;
}

bool NormalTree::init(int max_w, int max_h, const NormalTreeParams& params) {
  if (!loaded() || max_w < 1 || max_h < 1 || max_w > 8192 || max_h > 8192) return false;
  max_w_ = max_w;
  max_h_ = max_h;
  params_ = params;
  const std::size_t npix = static_cast<std::size_t>(max_w) * static_cast<std::size_t>(max_h);
  probe_.assign(npix + 1, 0.0f);
  const bool lists = params.traversal != Traversal::kLanes;
  const std::size_t nl = lists ? npix : 0;
  pu_.assign(nl, 0);
  pv_.assign(nl, 0);
  psx_.assign(nl, 0.0f);
  psy_.assign(nl, 0.0f);
  where_.assign(nl, 0u);
  leaf_.assign(nl, 0u);
  return true;
}

namespace {
constexpr int kLanes = 16;
// The trees' summed leaves -> their mean direction (both traversal paths).
void normalise_tree_sum(float* n) {
  const float x = n[0], y = n[1], z = n[2];
  const float len = std::sqrt(x * x + y * y + z * z);
  if (len > 1e-6f) {
    n[0] = x / len;
    n[1] = y / len;
    n[2] = z / len;
  } else {  // opposite leaves cancelled: fall back to facing the camera
    n[0] = 0.0f;
    n[1] = 0.0f;
    n[2] = -1.0f;
  }
}
// A hand pixel is a mask pixel with a measured depth, as in the PCA normals.
inline bool hand_depth(float z) { return z > 0.0f && z < 1e30f; }

// The probe values P(q) precomputed over a box (crop coordinates): the same values as
// NormalTreeImage::probe. p[0] holds the background and the box starts at p[1], so an
// out-of-box probe just reads p[0]: one load, no branch.
struct BoxImage {
  const float* p;
  int width, height;
  float probe(int u, int v) const {
    const std::size_t in =
        static_cast<std::size_t>(static_cast<unsigned>(u) < static_cast<unsigned>(width)) &
        static_cast<std::size_t>(static_cast<unsigned>(v) < static_cast<unsigned>(height));
    const std::size_t i = (static_cast<std::size_t>(v) * static_cast<std::size_t>(width) +
                           static_cast<std::size_t>(u) + 1) &
                          (std::size_t{0} - in);
    return p[i];
  }
};
}  // namespace

template <class Image>
void NormalTree::predict_batch(const Image& im, const NormalTreePixel* px, int n,
                               float* out) const {
  float acc[kLanes][3] = {};
  for (std::uint32_t t = 0; t < info_.tree_count; ++t) {
    const NormalTreeNode* nodes = nodes_ + trees_[2 * t];
    std::uint32_t idx[kLanes] = {};
    // Every path has at most max_depth splits (verified), so max_depth steps reach the leaves.
    // Leaves stay put; their zero offsets probe the pixel itself, so every lane can run the
    // same branch-free step.
    for (std::uint32_t step = 0; step < info_.max_depth; ++step) {
      std::uint32_t active = 0;
      for (int l = 0; l < n; ++l) {
        const NormalTreeNode& nd = nodes[idx[l]];
        const std::uint32_t leaf = nd.child >> 31;
        const float f = normal_tree_feature(im, px[l], nd.off);
        // Mask selects (not ?:) so the compiler emits no data-dependent branch.
        const std::uint32_t left = 0u - static_cast<std::uint32_t>(f < nd.threshold);
        const std::uint32_t next = ((idx[l] + 1) & left) | (nd.child & ~left);
        const std::uint32_t stay = 0u - leaf;
        idx[l] = (idx[l] & stay) | (next & ~stay);
        active |= leaf ^ 1u;
      }
      if (!active) break;
    }
    for (int l = 0; l < n; ++l) {
      const float* leaf = leaves_ + 3 * static_cast<std::size_t>(nodes[idx[l]].leaf());
      acc[l][0] += leaf[0];
      acc[l][1] += leaf[1];
      acc[l][2] += leaf[2];
    }
  }
  for (int l = 0; l < n; ++l) {
    out[3 * l] = acc[l][0];
    out[3 * l + 1] = acc[l][1];
    out[3 * l + 2] = acc[l][2];
    if (info_.tree_count > 1) normalise_tree_sum(out + 3 * l);
  }
}

bool NormalTree::predict(const DepthView& depth, const std::uint8_t* mask, int u, int v,
                         float out[3]) const {
  if (!loaded() || depth.depth == nullptr || mask == nullptr) return false;
  const NormalTreeImage im{depth.depth, mask, depth.width(), depth.height(), info_.background_mm};
  NormalTreePixel px;
  if (!normal_tree_pixel(im, depth.K.fx, depth.K.fy, step_mm_, u, v, &px)) return false;
  predict_batch(im, &px, 1, out);
  return true;
}

int NormalTree::compute(const DepthView& depth, const std::uint8_t* mask, float* normals_out,
                        std::uint8_t* edge_out, int stride) {
  if (!loaded() || max_w_ <= 0 || depth.depth == nullptr || mask == nullptr ||
      normals_out == nullptr || (stride != 3 && stride != 4))
    return -1;
  const std::size_t S = static_cast<std::size_t>(stride);
  const int w = depth.width(), h = depth.height();
  if (w <= 0 || h <= 0 || w > max_w_ || h > max_h_) return -1;
  const std::size_t npix = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
  std::memset(normals_out, 0, npix * S * sizeof(float));
  if (edge_out) std::memset(edge_out, 0, npix);
  const float* Z = depth.depth;
  const float bg = info_.background_mm;

  // 1. Bounding box of the mask pixels that can be probed (P(q) != background): per row, the
  // first and last non-zero byte (rows without any are skipped word by word).
  const NormalTreeImage ref{Z, mask, w, h, bg};
  int u0 = w, u1 = -1, v0 = h, v1 = -1;
  for (int v = 0; v < h; ++v) {
    const std::uint8_t* row = mask + static_cast<std::size_t>(v) * w;
    int a = 0;
    while (a + 8 <= w) {
      std::uint64_t word;
      std::memcpy(&word, row + a, 8);
      if (word != 0) break;
      a += 8;
    }
    while (a < w && row[a] == 0) ++a;
    if (a == w) continue;
    int b = w - 1;
    while (row[b] == 0) --b;
    u0 = a < u0 ? a : u0;
    u1 = b > u1 ? b : u1;
    v0 = v < v0 ? v : v0;
    v1 = v;
  }
  if (u1 < 0) return 0;
  // 2. P(q) over the box (NormalTreeImage::probe's rule, row by row).
  const int bw = u1 - u0 + 1, bh = v1 - v0 + 1;
  probe_[0] = bg;
  for (int v = 0; v < bh; ++v) {
    const std::size_t src = static_cast<std::size_t>(v0 + v) * static_cast<std::size_t>(w) +
                            static_cast<std::size_t>(u0);
    const float* zr = Z + src;
    const std::uint8_t* mr = mask + src;
    float* out = probe_.data() + 1 + static_cast<std::size_t>(v) * static_cast<std::size_t>(bw);
    for (int u = 0; u < bw; ++u) {
      const float d = zr[u];
      out[u] = (mr[u] != 0 && d > 0.0f && d < bg) ? d : bg;
    }
  }
  const BoxImage box{probe_.data(), bw, bh};

  const bool simd = params_.traversal != Traversal::kLanes &&
                    static_cast<std::int64_t>(bw) * bh < (std::int64_t{1} << 24);
  // 3. Per hand pixel: silhouette normal, or the tree's (in batches of kLanes, or listed for
  // the SIMD kernel).
  NormalTreePixel px[kLanes];
  std::size_t where[kLanes];
  float out[kLanes * 3];
  int n = 0, count = 0, listed = 0;
  auto flush = [&]() {
    predict_batch(box, px, n, out);
    for (int l = 0; l < n; ++l)
      std::memcpy(normals_out + S * where[l], out + 3 * l, 3 * sizeof(float));
    count += n;
    n = 0;
  };
  auto hand = [&](std::size_t j) { return mask[j] != 0 && hand_depth(Z[j]); };
  // Off-hand neighbour q of a hand pixel not on the border (so q is inside the image).
  auto contour = [&](std::size_t q, int qu, int qv) {
    if (hand(q)) return false;
    if (qu <= 0 || qv <= 0 || qu >= w - 1 || qv >= h - 1) return true;
    return !(hand(q - 1) && hand(q + 1) && hand(q - w) && hand(q + w));
  };
  for (int v = v0; v <= v1; ++v) {
    for (int u = u0; u <= u1; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * w + u;
      if (!hand(i)) continue;
      // Silhouette pixels are treated as the PCA normals treat them (in-plane outward normal):
      // the image border, or an off-hand 4-neighbour that is not a single-pixel hole.
      const bool edge = u == 0 || v == 0 || u == w - 1 || v == h - 1 || contour(i - 1, u - 1, v) ||
                        contour(i + 1, u + 1, v) || contour(i - w, u, v - 1) ||
                        contour(i + w, u, v + 1);
      if (edge) {
        if (edge_out) edge_out[i] = 1;
        if (silhouette_normal(mask, w, h, u, v, normals_out + S * i)) ++count;
        continue;
      }
      if (!normal_tree_pixel(ref, depth.K.fx, depth.K.fy, step_mm_, u, v, &px[n])) continue;
      px[n].u -= u0;  // box coordinates
      px[n].v -= v0;
      if (simd) {
        pu_[static_cast<std::size_t>(listed)] = px[n].u;
        pv_[static_cast<std::size_t>(listed)] = px[n].v;
        psx_[static_cast<std::size_t>(listed)] = px[n].sx;
        psy_[static_cast<std::size_t>(listed)] = px[n].sy;
        where_[static_cast<std::size_t>(listed++)] = static_cast<std::uint32_t>(i);
        continue;
      }
      where[n++] = i;
      if (n == kLanes) flush();
    }
  }
  if (n > 0) flush();
  if (listed > 0) count += predict_listed(box.p, bw, bh, listed, normals_out, S);
  return count;
}

int NormalTree::predict_listed(const float* probe, int bw, int bh, int n, float* normals_out,
                               std::size_t stride) {
  detail::NormalTreeInput in{};
  in.probe = probe;
  in.width = bw;
  in.height = bh;
  in.u = pu_.data();
  in.v = pv_.data();
  in.sx = psx_.data();
  in.sy = psy_.data();
  in.n = n;
  in.leaf_out = leaf_.data();
  const std::size_t nn = static_cast<std::size_t>(n);
  for (std::uint32_t t = 0; t < info_.tree_count; ++t) {
    in.nodes = reinterpret_cast<const std::uint32_t*>(nodes_ + trees_[2 * t]);
    switch (params_.traversal) {
      case Traversal::kSimdScalar:
        run_normal_tree<simd::Scalar>(in);
        break;
      case Traversal::kSimd4:
        run_normal_tree<simd::Native>(in);
        break;
      default:
#if defined(PALMTREE_HAVE_AVX2_KERNEL) && !defined(PALMTREE_SIMD_SCALAR)
        if (detail::cpu_has_avx2()) {
          detail::run_normal_tree_avx2(in);
          break;
        }
#endif
        run_normal_tree<simd::Native>(in);
        break;
    }
    // Sum the trees' leaves in tree order, as predict_batch.
    for (std::size_t k = 0; k < nn; ++k) {
      const float* leaf = leaves_ + 3 * static_cast<std::size_t>(leaf_[k]);
      float* o = normals_out + stride * static_cast<std::size_t>(where_[k]);
      if (t == 0) {  // 0 + leaf, as predict_batch's sums (a -0 leaf gives +0)
        o[0] = 0.0f + leaf[0];
        o[1] = 0.0f + leaf[1];
        o[2] = 0.0f + leaf[2];
      } else {
        o[0] += leaf[0];
        o[1] += leaf[1];
        o[2] += leaf[2];
      }
    }
  }
  if (info_.tree_count > 1)
    for (std::size_t k = 0; k < nn; ++k)
      normalise_tree_sum(normals_out + stride * static_cast<std::size_t>(where_[k]));
  return n;
}

}  // namespace palmtree
