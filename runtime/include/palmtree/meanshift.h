// Weighted mean shift over 3D votes (Shotton et al. style aggregation of forest votes).
//
// No heap: votes live in caller-provided buffers (VoteBuffer wraps one), the search itself uses
// a fixed array of at most kMaxMeanShiftSeeds seeds on the stack. Deterministic: the result
// depends only on the votes' order and values.
#pragma once

#include <Eigen/Core>
#include <cstdint>

namespace palmtree {

struct Vote {
  Eigen::Vector3f pos;  // camera frame, mm
  float weight;         // >= 0; non-positive or non-finite votes are ignored
};

// A non-owning, fixed-capacity vote list. push() drops votes once full (counted in dropped).
struct VoteBuffer {
  Vote* data = nullptr;
  int capacity = 0;
  int count = 0;
  int dropped = 0;

  VoteBuffer() = default;
  VoteBuffer(Vote* storage, int cap) : data(storage), capacity(cap) {}
  void clear() {
    count = 0;
    dropped = 0;
  }
  bool push(const Eigen::Vector3f& pos, float weight) {
    if (count >= capacity) {
      ++dropped;
      return false;
    }
    data[count++] = Vote{pos, weight};
    return true;
  }
};

inline constexpr int kMaxMeanShiftSeeds = 32;

struct MeanShiftParams {
  float bandwidth = 20.0f;   // mm: Gaussian sigma, or the flat kernel's radius
  bool flat_kernel = false;  // false: exp(-d^2 / (2 h^2)); true: 1 if d < h else 0
  int num_seeds = 8;         // clamped to [1, kMaxMeanShiftSeeds]
  int max_iterations = 30;   // per seed
  float tolerance = 0.05f;   // mm: stop when a step is shorter
  // The portable scalar kernels instead of SIMD (simd.h): the same results bit for bit; for
  // tests and benchmarks.
  bool scalar_kernels = false;
};

struct MeanShiftResult {
  Eigen::Vector3f mode = Eigen::Vector3f::Zero();
  float support = 0.0f;       // sum of w K(|v - mode|) at the mode (kernel peak 1)
  float total_weight = 0.0f;  // sum of the usable weights
  int iterations = 0;         // iterations of the winning seed
  bool valid = false;         // false when no vote has a positive finite weight
  // Fraction of the total weight supporting the mode, in [0, 1]: a confidence.
  float confidence() const { return total_weight > 0.0f ? support / total_weight : 0.0f; }
};

// Seeds: the weighted mean of all votes, then the top-weighted votes (half of the remaining
// seeds), then the heaviest vote of each of the remaining equal-size strata of the array (so
// equal weights give evenly spread seeds). Each seed climbs to a density maximum; the seed
// whose mode has the largest support wins (ties: the earlier seed).
MeanShiftResult mean_shift(const Vote* votes, int n, const MeanShiftParams& params);

// One climb from `seed` (the same kernels and stopping rule as mean_shift's seeds): the mode
// the density rises to from there, with its support. Invalid when no vote is within the
// kernel's reach of the path (or none is usable). For tracking: the mode nearest a prior.
MeanShiftResult mean_shift_from(const Vote* votes, int n, const Eigen::Vector3f& seed,
                                const MeanShiftParams& params);

}  // namespace palmtree
