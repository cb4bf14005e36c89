#include <palmtree/profiler.h>

#include <algorithm>

namespace palmtree {

bool Profiler::init(int capacity) {
  if (capacity < 0 || capacity > (1 << 24)) return false;
  capacity_ = capacity;
  count_ = 0;
  us_.assign(static_cast<std::size_t>(capacity) * kColumns, 0.f);
  done_.assign(static_cast<std::size_t>(capacity), 0.0);
  tmp_.assign(static_cast<std::size_t>(capacity), 0.f);
  return true;
}

void Profiler::clear() { count_ = 0; }

void Profiler::record(const float* stage_us, float total_us, double done_s) {
  if (capacity_ == 0) return;
  const std::size_t slot = static_cast<std::size_t>(count_ % static_cast<std::uint64_t>(capacity_));
  float* row = &us_[slot * kColumns];
  for (int s = 0; s < kNumStages; ++s) row[s] = stage_us != nullptr ? stage_us[s] : 0.f;
  row[kNumStages] = total_us;
  done_[slot] = done_s;
  ++count_;
}

Percentiles Profiler::column(int c) const {
  Percentiles p;
  const int n = frames();
  if (n == 0) return p;
  for (int i = 0; i < n; ++i) tmp_[i] = us_[static_cast<std::size_t>(i) * kColumns + c];
  std::sort(tmp_.begin(), tmp_.begin() + n);
  auto rank = [&](int pct) {
    // Nearest rank: ceil(pct / 100 * n), 1-based.
    int r = static_cast<int>((static_cast<long long>(pct) * n + 99) / 100);
    r = std::clamp(r, 1, n);
    return tmp_[r - 1] / 1000.f;
  };
  p.p50 = rank(50);
  p.p95 = rank(95);
  p.p99 = rank(99);
  return p;
}

Percentiles Profiler::stage(int s) const {
  if (s < 0 || s >= kNumStages) return {};
  return column(s);
}

Percentiles Profiler::total() const { return column(kNumStages); }

double Profiler::mean_total_ms() const {
  const int n = frames();
  if (n == 0) return 0.0;
  double sum = 0;
  for (int i = 0; i < n; ++i) sum += us_[static_cast<std::size_t>(i) * kColumns + kNumStages];
  return sum / n / 1000.0;
}

double Profiler::fps() const {
  const int n = frames();
  if (n == 0) return 0.0;
  if (n >= 2) {
    // The ring's oldest and newest frames.
    const std::size_t newest =
        static_cast<std::size_t>((count_ - 1) % static_cast<std::uint64_t>(capacity_));
    const std::size_t oldest =
        count_ <= static_cast<std::uint64_t>(capacity_)
            ? 0
            : static_cast<std::size_t>(count_ % static_cast<std::uint64_t>(capacity_));
    const double span = done_[newest] - done_[oldest];
    if (span > 0.0) return (n - 1) / span;
  }
  const double mean = mean_total_ms();
  return mean > 0.0 ? 1000.0 / mean : 0.0;
}

}  // namespace palmtree
