// Per-pixel surface normals of the hand by PCA over a metric neighbourhood (paper section
// 3.3), computed from integral images so the per-pixel cost does not depend on the radius.
// See docs/normals.md for the design, the discontinuity rule and measured figures.
//
// Conventions (DESIGN.md): camera frame x right, y down, z forward, mm; normals are unit
// vectors turned toward the camera (n . p < 0). Silhouette pixels get the 2D silhouette normal
// in the image plane (z = 0), pointing outward from the hand.
#pragma once

#include <palmtree/arena.h>
#include <palmtree/types.h>

#include <algorithm>
#include <cstdint>

namespace palmtree {

struct PcaNormalParams {
  // Metric neighbourhood radius (mm): the points within this distance, i.e. a disc of radius
  // R = radius * f / z pixels at depth z, approximated by the square box of the same area
  // (pca_half_window()). Accepted range [2, 30]; the paper uses 10 and finds 5-15 comparable.
  // On synthetic hands 5 mm errs least (fingers are 15-20 mm wide; see docs/normals.md).
  float radius_mm = 5.f;
  // Depth discontinuity: two 4-neighbouring hand pixels whose depths differ by more than this
  // (mm), and by as much from the neighbouring steps, lie on different surfaces (e.g. a finger
  // in front of the palm). Windows never reach across such a step (see normals.md). 0
  // disables the rule (plain mask-restricted windows). 5 mm: see docs/normals.md.
  float max_depth_jump_mm = 5.f;
  // Fewer valid points than this in the window (or a degenerate covariance) -> no normal.
  // At least 3.
  int min_neighbours = 4;
  // Depth sensors err along the viewing ray, not isotropically. Plain PCA (total least squares
  // with isotropic noise) then tilts normals toward the camera: the ray-direction noise adds
  // sigma^2 r r^T to the covariance. The plane is fitted under the noise covariance
  // W = I + k r r^T (r = the pixel's unit ray): the normal is W^-1/2 times the smallest
  // eigenvector of W^-1/2 C W^-1/2 (the maximum-likelihood plane under that noise). k is the
  // ratio of along-ray to isotropic noise variance; 0 = plain PCA. Range [0, 1e4].
  float ray_noise_ratio = 30.f;
  // The portable scalar kernels instead of SIMD (simd.h): the same normals bit for bit; for
  // tests and benchmarks.
  bool scalar_kernels = false;
  // The largest box half-window (pixels) in either direction: windows are clamped to
  // (2 max + 1)^2 pixels. It sizes the rolling integral image (2 max + 4 rows of the frame's
  // width, 10 doubles a pixel: 0.92 MB at 16 and 320 pixels). At 16 and radius 5 mm it clamps
  // only nearer than f / 3.6 mm (67 mm at f 241, 132 mm at f 475), inside the segmenter's
  // 100 mm minimum at 320 x 240. Range [2, 255].
  int max_half_window = 16;
};

// The box half-window (pixels, before the depth-step limit) for a metric radius at depth z
// with focal length f: the (2h + 1)^2 box has the area of the disc of radius R = radius f / z
// pixels, h = (sqrt(pi) R - 1) / 2 rounded, i.e. floor(sqrt(pi) / 2 * R); at least 2 (a 5 x 5
// box, 25 points), so that far hands (R < 2.3 px, e.g. r 5 mm beyond 530 mm at f 241) still
// get a stable fit. (Rounding R itself gave boxes 1.3-1.8 times the disc's area, reaching
// 1.4 R in the corners.)
inline int pca_half_window(float radius_mm, float f, float z) {
  return std::max(2, static_cast<int>(0.88622693f * (radius_mm * f / z)));
}

// Counters of the last compute().
struct NormalStats {
  int mask_pixels = 0;  // hand pixels (mask != 0 with valid depth)
  int edge_pixels = 0;  // silhouette pixels among them
  int jump_pixels = 0;  // pixels next to a depth discontinuity (not silhouette)
  int normals = 0;      // hand pixels that got a normal (== compute()'s return value)
  int missing = 0;      // mask_pixels - normals
};

// Silhouette (edge) pixel: a hand pixel (mask != 0) with at least one 4-neighbour off the mask
// that is not a single-pixel hole; neighbours outside the image count as off the mask. A
// single-pixel hole is an off-mask pixel inside the image whose four 4-neighbours are all on
// the mask (a sensor dropout, not a contour). compute() applies this to its hand pixels
// (mask != 0 and a valid depth).
inline bool is_single_hole(const std::uint8_t* mask, int width, int height, int u, int v) {
  if (u <= 0 || v <= 0 || u >= width - 1 || v >= height - 1) return false;
  const std::size_t i = static_cast<std::size_t>(v) * width + u;
  return !mask[i] && mask[i - 1] && mask[i + 1] && mask[i - width] && mask[i + width];
}
inline bool is_silhouette(const std::uint8_t* mask, int width, int height, int u, int v) {
  const std::size_t i = static_cast<std::size_t>(v) * width + u;
  if (!mask[i]) return false;
  if (u == 0 || v == 0 || u == width - 1 || v == height - 1) return true;
  return (!mask[i - 1] && !is_single_hole(mask, width, height, u - 1, v)) ||
         (!mask[i + 1] && !is_single_hole(mask, width, height, u + 1, v)) ||
         (!mask[i - width] && !is_single_hole(mask, width, height, u, v - 1)) ||
         (!mask[i + width] && !is_single_hole(mask, width, height, u, v + 1));
}

// Outward 2D silhouette normal at (u, v) from the first moment of the mask over the 5x5 window
// (n = -sum m(q) (q - p), normalised; out-of-image pixels are off the mask). Writes (nx, ny, 0).
// Returns false (and writes zeros) when the direction is undefined (e.g. an isolated pixel).
bool silhouette_normal(const std::uint8_t* mask, int width, int height, int u, int v,
                       float n_out[3]);

// mask_out[i] = 1 where the depth is a valid measurement (finite and > 0), else 0.
// Until segmentation exists this is the hand mask.
void mask_from_valid_depth(const DepthView& depth, std::uint8_t* mask_out);

class PcaNormals {
 public:
  // Sizes every buffer for frames up to max_width x max_height. Returns false on bad params
  // or sizes (then compute() returns -1).
  bool init(int max_width, int max_height, const PcaNormalParams& p = {});
  // Changes the parameters without reallocating. Returns false (and keeps the old ones) when
  // they are out of range.
  bool set_params(const PcaNormalParams& p);

  // normals_out: 3 floats per pixel (row-major), zero off the mask; edge_out (optional, may be
  // null): 1 on silhouette pixels, 0 elsewhere. Only pixels with mask != 0 and a valid depth
  // are hand pixels. Returns the number of hand pixels that got a normal, or -1 when the frame
  // is larger than the init size, a pointer is null or the intrinsics are invalid.
  // Never allocates. Equivalent to prepare() then compute_rows(0, height) (and stats()).
  // stride: floats per pixel of normals_out, 3 or 4 (a probe texel's first three: the
  // fourth is zeroed).
  int compute(const DepthView& depth, const std::uint8_t* mask, float* normals_out,
              std::uint8_t* edge_out = nullptr, int stride = 3);

  // A frame in row ranges (results identical to compute(), bit for bit, for any split):
  //   if (!pca.prepare(depth, mask)) ...;                // flags, steps, distances
  //   pca.compute_rows(0, h / 2, normals, edge);         // } disjoint row ranges of the same
  //   pca.compute_rows(h / 2, h, normals, edge);         // } output buffers, one after the other
  // prepare() returns false on the same bad input as compute() (-1). compute_rows() writes
  // only rows [y0, y1) of normals_out and edge_out (zeroing them first) and reads `depth` and
  // `mask` (which must stay alive and unchanged until the last compute_rows of the frame). It
  // returns the number of normals given in those rows (-1 if not prepared or the range is not
  // within [0, height]). The integral image of the moments is built as it goes, in a ring of
  // 2 max_half_window + 4 rows from the hand box's top row (so the sums, and the normals, are
  // the same whichever rows a call starts at); calls share that ring and must not overlap.
  // stats() holds the counts of prepare() (mask, edge, jump pixels); normals/missing are set
  // by compute() only.
  // rows (optional, [row0, row1)): the caller's promise that the mask is zero outside these
  // rows (a segmenter's box); the frame-wide pass then reads only them. The same results.
  bool prepare(const DepthView& depth, const std::uint8_t* mask, int row0 = 0, int row1 = -1);
  // After prepare(): the rows [*v0, *v1) of the hand pixels' box (empty without hand pixels).
  // compute_rows over just those rows writes every normal (for a caller that keeps the other
  // rows of its buffers zero itself).
  void box_rows(int* v0, int* v1) const {
    *v0 = fr_.v0;
    *v1 = fr_.bw > 0 ? fr_.v0 + fr_.bh : fr_.v0;
  }
  // After prepare(): the columns [*u0, *u1) of the hand pixels' box.
  void box_cols(int* u0, int* u1) const {
    *u0 = fr_.u0;
    *u1 = fr_.u0 + fr_.bw;
  }
  // zeroed: the caller's buffers are already zero in these rows, so nothing is cleared first
  // (the same results; a caller that knows which pixels it wrote last clears only those).
  int compute_rows(int y0, int y1, float* normals_out, std::uint8_t* edge_out = nullptr,
                   int stride = 3, bool zeroed = false);

  const NormalStats& stats() const { return stats_; }
  const PcaNormalParams& params() const { return params_; }

  // Number of moment channels in the integral image: count, x, y, z, xx, xy, xz, yy, yz, zz.
  static constexpr int kChannels = 10;
  // Pixels per lock-step batch of the PCA kernel (two 4-lane SIMD groups, simd.h).
  static constexpr int kBatch = 8;

 private:
  static bool valid(const PcaNormalParams& p);
  // The PCA normal of a hand pixel that is neither silhouette nor jump pixel (box-relative
  // x, y); false if there is none. It runs pca_batch() on one lane: every pixel's normal comes
  // from the same code whichever way it is reached, so the bits are the same.
  bool pca_normal(int u, int v, float n[3]) const;
  // PCA normals of n <= kBatch pixels (frame coordinates us[i], vs[i]) in lock-step:
  // out = 3 floats per lane, ok = whether the lane got a normal.
  void pca_batch(const int* us, const int* vs, int n, float* out, bool* ok) const;

  PcaNormalParams params_{};
  int max_w_ = 0, max_h_ = 0;
  bool ready_ = false;
  NormalStats stats_{};
  // The prepared frame (valid after prepare() returned true).
  struct Frame {
    const float* depth = nullptr;
    const std::uint8_t* mask = nullptr;
    int w = 0, h = 0;
    Intrinsics K{};
    int u0 = 0, v0 = 0, bw = 0, bh = 0;  // the hand's bounding box (bw = 0: no hand pixel)
    bool any_jump = false;
    double cx = 0, cy = 0, cz = 0;  // centre the moments are taken about
  } fr_{};
  bool prepared_ = false;
  // Builds the integral image's rows up to box row y (y in [0, bh]; row y sums box rows < y).
  void integrate_to(int y);
  // Box row y's integral image row (it must be in the ring: built and not yet overwritten).
  const double* ring_row(int y) const;
  Buffer<std::uint8_t> flags_;  // per pixel: kHand | kEdge | kJump
  // The rows of flags_ the last prepare() may have set (the rest is zero), at width flags_w_.
  int flags_v0_ = 0, flags_v1_ = 0, flags_w_ = 0;
  Buffer<std::uint8_t> dist_;  // Chebyshev distance to the nearest jump pixel (<= 255)
  // The integral image over the mask's box, ring_rows_ rows of (max width + 1) x kChannels:
  // box row y at slot y % ring_rows_; rows [0, built_) have been computed.
  Buffer<double> ring_;
  int ring_rows_ = 0;
  int built_ = 0;
};

}  // namespace palmtree
