// A terminal progress bar with rate and ETA for host tools. Debian ships no C++ progress-bar
// library, so this small one is ours. It draws only when stderr is a terminal (or when forced)
// and is safe to tick from several threads.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace palmtree::platform {

class Progress {
 public:
  Progress(std::string label, std::uint64_t total, bool enabled);
  // Enabled iff stderr is a terminal.
  Progress(std::string label, std::uint64_t total);
  ~Progress();
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;

  void tick(std::uint64_t n = 1);
  void finish();
  std::uint64_t done() const { return done_.load(); }

 private:
  void draw(bool final);
  std::string label_;
  std::uint64_t total_;
  bool enabled_;
  bool finished_ = false;
  std::atomic<std::uint64_t> done_{0};
  std::chrono::steady_clock::time_point start_, last_draw_;
  std::mutex mu_;
};

}  // namespace palmtree::platform
