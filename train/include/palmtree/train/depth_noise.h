// Depth noise of a frame, measured on its own surfaces: for every (2h+1) x (2h+1) window that
// lies wholly on the mask, the residual of the least-squares quadratic z = a + b u + c v +
// d u^2 + e u v + f v^2 over the window's depths. A quadratic absorbs a smooth surface's slope
// and curvature at this scale, so the residual is the sensor's pixel-to-pixel noise
// (quantisation included). Per window: var = RSS / (n - 6). The estimate is robust (windows
// across a depth step or holding an outlier are a minority): sd = sqrt(median(var) / m), where
// m = (1 - 2 / (9 dof))^3 is the median of chi^2_dof / dof (Wilson-Hilferty), so that iid
// Gaussian noise of sd s reads s.
//
// Noise correlated over more than the window (low-frequency wobble of a real sensor) is
// partly absorbed by the quadratic and not counted. Used to calibrate the renderer's sensor
// model against real frames (docs/renderer.md, `palmtree noise`).
#pragma once

#include <palmtree/types.h>

#include <cstddef>
#include <cstdint>
#include <vector>

namespace palmtree::train {

struct DepthNoiseParams {
  int half = 2;               // window half-size h (1-4): (2h + 1)^2 pixels
  float max_range_mm = 30.f;  // windows whose depths span more than this are skipped (steps)
  float bin_mm = 100.f;       // depth bins of the per-depth table
  int min_bin_windows = 50;   // bins with fewer windows are not reported
};

struct DepthNoiseBin {
  float z_lo = 0, z_hi = 0;  // mm
  std::size_t windows = 0;
  double sd_mm = 0;
};

struct DepthNoiseEstimate {
  std::size_t windows = 0;  // windows measured (0: nothing measurable, sd_mm = 0)
  double median_depth_mm = 0;
  double sd_mm = 0;
  std::vector<DepthNoiseBin> bins;  // by window-centre depth, ascending
  bool ok() const { return windows > 0; }
};

// mask: W x H, non-zero = measure there (null: every valid pixel). Pixels with depth <= 0 or
// non-finite never count. Throws train::Error for bad parameters.
DepthNoiseEstimate estimate_depth_noise(const DepthView& depth, const std::uint8_t* mask,
                                        const DepthNoiseParams& p = {});

}  // namespace palmtree::train
