// Surface normals by regression tree (paper 3.4): a von Mises regression forest (1 tree by
// default) over depth-difference features, predicting the polar angle theta (first levels) and
// the azimuth phi (later levels) of the normal; each leaf holds the resulting unit normal.
//
// Spherical parametrisation (camera frame x right, y down, z forward; normals toward the
// camera): theta = angle between n and -z (0 = facing the camera, pi/2 = in the image plane),
// phi = atan2(n.y, n.x), so n = (sin theta cos phi, sin theta sin phi, -cos theta).
//
// Model file ".ptn" (little-endian, see docs/normal_tree.md): verified on load, used in place
// (no copy, no heap). Evaluation never reads outside the image: probes are clamped and tested.
#pragma once

#include <palmtree/arena.h>
#include <palmtree/traversal.h>
#include <palmtree/types.h>

#include <bit>
#include <cstddef>
#include <cstdint>

namespace palmtree {

static_assert(std::endian::native == std::endian::little,
              "the .ptn model is read in place and is little-endian");

namespace ntree {
inline constexpr char kMagic[4] = {'P', 'T', 'N', 'T'};
inline constexpr std::uint32_t kFormatVersion = 1;
inline constexpr std::size_t kHeaderBytes = 48;    // fixed header, then the tree table
inline constexpr std::size_t kTreeEntryBytes = 8;  // {u32 first_node, u32 node_count}
inline constexpr std::size_t kNodeBytes = 12;
inline constexpr std::size_t kLeafBytes = 12;   // 3 x f32 unit normal
inline constexpr std::uint32_t kMaxDepth = 32;  // bound on split levels on any path
inline constexpr std::uint32_t kMaxTrees = 64;
inline constexpr std::uint32_t kMaxNodes = 1u << 24;  // per file
inline constexpr std::uint32_t kLeafFlag = 0x80000000u;
inline constexpr int kOffsetSteps = 127;  // offsets are int8 steps of radius / 127 mm
inline constexpr float kMaxRadiusMm = 100.0f;
inline constexpr float kMaxBackgroundMm = 100000.0f;
inline constexpr float kMaxThreshold = 1.0e6f;  // |threshold| bound (mm)
inline constexpr float kMinCentreDepthMm = 1.0f;
inline constexpr float kMaxPixelOffset = 2048.0f;  // pixel offsets never exceed this
}  // namespace ntree

// One node as stored in the file (12 bytes, pre-order: the left child is the next node).
struct NormalTreeNode {
  float threshold;      // split: go left iff feature < threshold; leaf: 0
  std::int8_t off[4];   // split: probe offsets u = (off[0], off[1]), v = (off[2], off[3]) in
                        // steps of radius/127 mm (|u|, |v| <= 127); leaf: 0
  std::uint32_t child;  // split: index of the right child within the tree (> this + 1);
                        // leaf: kLeafFlag | leaf index
  bool is_leaf() const { return (child & ntree::kLeafFlag) != 0; }
  std::uint32_t leaf() const { return child & ~ntree::kLeafFlag; }
};
static_assert(sizeof(NormalTreeNode) == ntree::kNodeBytes);

// What the split features read: a depth image (mm) with a mask; everything off the image,
// off the mask or without a valid depth (not in (0, background)) reads as `background`.
struct NormalTreeImage {
  const float* depth = nullptr;
  const std::uint8_t* mask = nullptr;
  int width = 0;
  int height = 0;
  float background = 10000.0f;

  float probe(int u, int v) const {
    if (static_cast<unsigned>(u) >= static_cast<unsigned>(width) ||
        static_cast<unsigned>(v) >= static_cast<unsigned>(height))
      return background;
    const std::size_t i =
        static_cast<std::size_t>(v) * static_cast<std::size_t>(width) + static_cast<std::size_t>(u);
    const float d = depth[i];
    return (mask[i] != 0 && d > 0.0f && d < background) ? d : background;
  }
};

// A pixel ready for feature evaluation: its position and the pixel size of one offset step
// at its depth (fx * step_mm / d, fy * step_mm / d, as in Shotton et al.'s u / d(x)), in
// [-2048/127, 2048/127].
struct NormalTreePixel {
  int u = 0;
  int v = 0;
  float sx = 0.0f;
  float sy = 0.0f;
};

// Fills `px` for pixel (u, v) of `im`; false (no prediction) when its depth is not valid.
// Shared by training and evaluation so both compute bit-identical features.
inline bool normal_tree_pixel(const NormalTreeImage& im, float fx, float fy, float step_mm, int u,
                              int v, NormalTreePixel* px) {
  if (static_cast<unsigned>(u) >= static_cast<unsigned>(im.width) ||
      static_cast<unsigned>(v) >= static_cast<unsigned>(im.height))
    return false;
  const float d = im.depth[static_cast<std::size_t>(v) * static_cast<std::size_t>(im.width) +
                           static_cast<std::size_t>(u)];
  if (!(d >= ntree::kMinCentreDepthMm && d < im.background)) return false;
  // Pixels per step, clamped to +-kMaxPixelOffset / 127 (NaN -> the negative bound), so every
  // pixel offset q * s (|q| <= 127) lies within +-kMaxPixelOffset.
  constexpr float kMaxScale = ntree::kMaxPixelOffset / static_cast<float>(ntree::kOffsetSteps);
  auto clamp_scale = [](float s) {
    s = s > kMaxScale ? kMaxScale : s;
    return s >= -kMaxScale ? s : -kMaxScale;
  };
  px->u = u;
  px->v = v;
  px->sx = clamp_scale(fx * step_mm / d);
  px->sy = clamp_scale(fy * step_mm / d);
  return true;
}

// Rounds a pixel offset o, |o| <= kMaxPixelOffset (guaranteed by normal_tree_pixel's clamped
// scales), to the nearest integer: floor(o + 0.5).
inline int normal_tree_round(float o) { return static_cast<int>(o + 4096.5f) - 4096; }

// The split feature f = P(x + u s) - P(x + v s) for offsets off[0..3] (steps). `Image` is
// NormalTreeImage or anything with the same probe() values (the runtime's cropped probe image).
template <class Image>
inline float normal_tree_feature(const Image& im, const NormalTreePixel& px,
                                 const std::int8_t* off) {
  const float a = im.probe(px.u + normal_tree_round(static_cast<float>(off[0]) * px.sx),
                           px.v + normal_tree_round(static_cast<float>(off[1]) * px.sy));
  const float b = im.probe(px.u + normal_tree_round(static_cast<float>(off[2]) * px.sx),
                           px.v + normal_tree_round(static_cast<float>(off[3]) * px.sy));
  return a - b;
}

enum class NormalTreeStatus : std::uint8_t {
  kOk = 0,
  kNullBuffer,
  kMisaligned,
  kTruncated,
  kBadMagic,
  kBadVersion,
  kBadLength,
  kBadChecksum,
  kBadHeader,
  kBadTreeTable,
  kBadNode,
  kBadStructure,
  kBadLeaf,
  kNotLoaded,
};

// Outcome of verification: a status, a static message naming the field, and the index of the
// offending tree/node/leaf when there is one (else 0).
struct NormalTreeCheck {
  NormalTreeStatus status = NormalTreeStatus::kOk;
  const char* message = "ok";
  std::uint32_t index = 0;
  bool ok() const { return status == NormalTreeStatus::kOk; }
};

// Parsed header values of a verified model.
struct NormalTreeInfo {
  float radius_mm = 0.0f;
  float background_mm = 0.0f;
  std::uint32_t max_depth = 0;
  std::uint32_t theta_levels = 0;
  std::uint32_t tree_count = 0;
  std::uint32_t node_count = 0;
  std::uint32_t leaf_count = 0;
};

// Verifies a whole .ptn buffer: length, CRC-32C, header ranges, tree table, every node
// (finite bounded thresholds, offsets in the disc, zeroed leaf fields, leaf indices in range),
// the pre-order structure of every tree (right child forward, after exactly the left subtree,
// every node reached once, depth <= max_depth) and unit finite leaves. Never reads outside
// [data, data + size). Needs no alignment.
NormalTreeCheck verify_normal_tree(const void* data, std::size_t size,
                                   NormalTreeInfo* info = nullptr);

// Evaluation settings (radius, depth and tree count come from the model). `traversal` picks
// the kernel compute() runs (traversal.h; every choice gives the same normals): kAuto and kSimd
// the SIMD kernel with lane refill (8 AVX2 lanes where the CPU has them, else SSE2 / NEON),
// kSimd4 its 4-lane backend, kSimdScalar its scalar reference, kLanes the 16-lane scalar loop.
struct NormalTreeParams {
  Traversal traversal = Traversal::kAuto;
};

class NormalTree {
 public:
  // Verifies `data` (a .ptn file image of `size` bytes) and uses it in place: the buffer must
  // be 4-byte aligned and outlive the tree. On failure the tree stays unloaded.
  NormalTreeCheck load(const void* data, std::size_t size);
  bool loaded() const { return nodes_ != nullptr; }
  const NormalTreeInfo& info() const { return info_; }

  // Mirrors the PCA normals: fixes the largest frame and allocates the scratch once (the probe
  // image, max_w x max_h + 1 floats, and 24 bytes per pixel of pixel lists for the SIMD
  // kernel); false if the sizes are not in [1, 8192] or no model is loaded.
  bool init(int max_w, int max_h, const NormalTreeParams& params = {});

  // Same contract as PcaNormals::compute: hand pixels are mask pixels with a measured depth
  // (finite, > 0); silhouette pixels (the image border, or a 4-neighbour that is not a hand
  // pixel and not a single-pixel hole, as PcaNormals decides) get
  // the in-plane silhouette_normal() of normals.h, like the PCA normals, and are marked in
  // edge_out (optional, 1 byte per pixel); every other hand pixel whose depth is in
  // [1, background) mm gets the tree's unit normal. normals_out (stride floats per pixel, 3 or
  // 4: a probe texel's first three, the fourth zeroed) is zero elsewhere. Returns the number of
  // pixels given a normal, or -1 if not initialised, a pointer is null, the stride is not 3 or
  // 4 or the frame is larger than init's. No allocation.
  int compute(const DepthView& depth, const std::uint8_t* mask, float* normals_out,
              std::uint8_t* edge_out = nullptr, int stride = 3);

  // Predicts the normal of one pixel, averaged over the trees (re-normalised). False (and
  // out untouched) when the pixel is outside the image or its depth is not valid.
  bool predict(const DepthView& depth, const std::uint8_t* mask, int u, int v, float out[3]) const;

 private:
  // The SIMD kernel over the listed pixels (pu_ ...), tree by tree; returns n.
  int predict_listed(const float* probe, int bw, int bh, int n, float* normals_out,
                     std::size_t stride);
  template <class Image>
  void predict_batch(const Image& im, const NormalTreePixel* px, int n, float* out) const;

  const NormalTreeNode* nodes_ = nullptr;
  const float* leaves_ = nullptr;
  const std::uint32_t* trees_ = nullptr;  // 2 per tree: first node, node count
  NormalTreeInfo info_{};
  float step_mm_ = 0.0f;
  int max_w_ = 0;
  int max_h_ = 0;
  NormalTreeParams params_{};
  // P(q) over the mask's bounding box of the current frame (background elsewhere).
  Buffer<float> probe_;
  // The frame's tree pixels (SIMD kernel): box coordinates, step scales, image index, leaf.
  Buffer<std::int32_t> pu_, pv_;
  Buffer<float> psx_, psy_;
  Buffer<std::uint32_t> where_, leaf_;
};

}  // namespace palmtree
