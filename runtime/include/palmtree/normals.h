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

#include <cstdint>

namespace palmtree {

struct PcaNormalParams {
  // Metric neighbourhood radius (mm): the box half-window at depth z is radius * f / z pixels.
  // Accepted range [2, 30]; the paper uses 10 and finds 5-15 comparable.
  float radius_mm = 10.f;
  // Depth discontinuity: two 4-neighbouring hand pixels whose depths differ by more than this
  // (mm) lie on different surfaces (e.g. a finger in front of the palm). Windows never reach
  // across such a step (see normals.md). 0 disables the rule (plain mask-restricted windows).
  float max_depth_jump_mm = 10.f;
  // Fewer valid points than this in the window (or a degenerate covariance) -> no normal.
  // At least 3.
  int min_neighbours = 4;
};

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
  // Never allocates.
  int compute(const DepthView& depth, const std::uint8_t* mask, float* normals_out,
              std::uint8_t* edge_out = nullptr);

  const NormalStats& stats() const { return stats_; }
  const PcaNormalParams& params() const { return params_; }

  // Number of moment channels in the integral image: count, x, y, z, xx, xy, xz, yy, yz, zz.
  static constexpr int kChannels = 10;

 private:
  static bool valid(const PcaNormalParams& p);

  PcaNormalParams params_{};
  int max_w_ = 0, max_h_ = 0;
  bool ready_ = false;
  NormalStats stats_{};
  Buffer<std::uint8_t> flags_;  // per pixel: kHand | kEdge | kJump
  Buffer<std::uint8_t> dist_;   // Chebyshev distance to the nearest jump pixel (<= 255)
  Buffer<double> integral_;     // (bw + 1) x (bh + 1) x kChannels over the mask's box
  Buffer<double> row_;          // one row of prefix sums (bw x kChannels)
};

}  // namespace palmtree
