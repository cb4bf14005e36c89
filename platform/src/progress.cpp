#include <palmtree/platform/progress.h>
#include <unistd.h>

#include <cstdio>

namespace palmtree::platform {

Progress::Progress(std::string label, std::uint64_t total, bool enabled)
    : label_(std::move(label)),
      total_(total),
      enabled_(enabled),
      start_(std::chrono::steady_clock::now()),
      last_draw_(start_) {}

Progress::Progress(std::string label, std::uint64_t total)
    : Progress(std::move(label), total, isatty(STDERR_FILENO) != 0) {}

Progress::~Progress() { finish(); }

void Progress::tick(std::uint64_t n) {
  done_.fetch_add(n);
  if (!enabled_) return;
  const auto now = std::chrono::steady_clock::now();
  std::lock_guard<std::mutex> lock(mu_);
  if (now - last_draw_ < std::chrono::milliseconds(100) && done_.load() < total_) return;
  last_draw_ = now;
  draw(false);
}

void Progress::finish() {
  std::lock_guard<std::mutex> lock(mu_);
  if (finished_) return;
  finished_ = true;
  if (enabled_) draw(true);
}

void Progress::draw(bool final) {
  const std::uint64_t d = done_.load();
  const double secs =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  const double frac = total_ ? static_cast<double>(d) / static_cast<double>(total_) : 1.0;
  const int width = 30;
  const int filled = static_cast<int>(frac * width + 0.5);
  char bar[width + 1];
  for (int i = 0; i < width; ++i) bar[i] = i < filled ? '#' : '.';
  bar[width] = 0;
  const double rate = secs > 0 ? static_cast<double>(d) / secs : 0.0;
  const double eta = rate > 0 && d < total_ ? static_cast<double>(total_ - d) / rate : 0.0;
  std::fprintf(stderr, "\r%s [%s] %llu/%llu  %.1f/s  %s %.0fs ", label_.c_str(), bar,
               static_cast<unsigned long long>(d), static_cast<unsigned long long>(total_), rate,
               final ? "took" : "eta", final ? secs : eta);
  if (final) std::fputc('\n', stderr);
  std::fflush(stderr);
}

}  // namespace palmtree::platform
