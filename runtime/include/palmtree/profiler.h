// Per-stage wall time of every frame, in a fixed-size ring (see docs/runtime.md, "Profiler").
//
// init() sizes the ring (and the scratch the percentiles sort in) once; record() never
// allocates. Percentiles are nearest-rank (the smallest value with at least p % of the
// frames at or below it) over the frames still in the ring.
#pragma once

#include <palmtree/arena.h>
#include <palmtree/types.h>

#include <cstdint>

namespace palmtree {

struct Percentiles {
  float p50 = 0, p95 = 0, p99 = 0;  // milliseconds
};

class Profiler {
 public:
  // Ring of `capacity` frames (0 disables recording). False when capacity < 0 or > 1 << 24.
  bool init(int capacity);
  void clear();

  // One frame: stage wall times (kNumStages, microseconds), the whole frame's time, and the
  // time the frame completed (seconds on any monotonic clock; used for fps).
  void record(const float* stage_us, float total_us, double done_s);

  int capacity() const { return capacity_; }
  int frames() const {
    return count_ < static_cast<std::uint64_t>(capacity_) ? static_cast<int>(count_) : capacity_;
  }
  std::uint64_t recorded() const { return count_; }  // every frame since init/clear

  // Over the frames in the ring, in ms. stage in [0, kNumStages); an empty ring gives zeros.
  Percentiles stage(int s) const;
  Percentiles total() const;
  // Frames per second over the ring: (frames - 1) / (last done - first done); with fewer than
  // two frames (or no time between them) 1000 / mean total ms.
  double fps() const;
  // Mean of the whole-frame times in the ring, ms.
  double mean_total_ms() const;

 private:
  Percentiles column(int c) const;  // c: stage, or kNumStages for the total
  static constexpr int kColumns = kNumStages + 1;
  int capacity_ = 0;
  std::uint64_t count_ = 0;
  Buffer<float> us_;           // capacity x kColumns
  Buffer<double> done_;        // capacity
  mutable Buffer<float> tmp_;  // capacity: the percentiles' sort scratch
};

}  // namespace palmtree
