// What the commands that loop over a live source (run, record) do when the source's next()
// does not give a frame: a stall counted once per --timeout-ms without a frame, the end of the
// source, a disconnect (reopened every 100 ms for --reconnect seconds; the device must come back
// with the same frame size, and for record the same unit), and errors (five in a row stop).
#pragma once

#include <palmtree/platform/source.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <string>
#include <thread>

#include "stop_signals.h"

namespace palmtree::cli {

class SourceLoop {
 public:
  using Clock = std::chrono::steady_clock;
  // cmd: "palmtree run" etc., for the messages; same_unit: a source that comes back must keep
  // its unit too.
  SourceLoop(const char* cmd, int timeout_ms, double reconnect_s, bool quiet, bool same_unit)
      : cmd_(cmd),
        timeout_ms_(timeout_ms),
        reconnect_s_(reconnect_s),
        quiet_(quiet),
        same_unit_(same_unit) {}

  // How long the next call to next() may wait: at most 200 ms, so that Ctrl-C is honoured
  // promptly, and no more than what is left of --timeout-ms.
  int slice() const { return std::min(200, timeout_ms_ - waited_ms_); }
  // next() gave a frame.
  void frame() {
    waited_ms_ = 0;
    consecutive_errors_ = 0;
  }
  // next() gave status s (not kOk) after it was called at t_call. True: go on with the loop;
  // false: stop, with *reason and *rc (0, 1 or 3: disconnected) set.
  bool handle(platform::DepthSource& src, const platform::SourceStatus& s, Clock::time_point t_call,
              const platform::SourceInfo& info, const StopSignals& stop, std::string* reason,
              int* rc) {
    using platform::SourceCode;
    if (s.code == SourceCode::kTimeout) {
      waited_ms_ += std::max(
          1, static_cast<int>(
                 std::chrono::duration_cast<std::chrono::milliseconds>(Clock::now() - t_call)
                     .count()));
      if (waited_ms_ >= timeout_ms_) {
        ++timeouts_;
        waited_ms_ = 0;
        if (!quiet_)
          std::fprintf(stderr, "%s: warning: no frame for %d ms (stalled)\n", cmd_, timeout_ms_);
      }
      return true;
    }
    if (s.code == SourceCode::kEnd) {
      *reason = "source ended";
      return false;
    }
    if (s.code == SourceCode::kDisconnected) {
      std::fprintf(stderr, "%s: warning: %s\n", cmd_, s.message.c_str());
      bool back = false;
      const auto until = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                            std::chrono::duration<double>(reconnect_s_));
      while (reconnect_s_ > 0.0 && !stop.requested() && Clock::now() < until) {
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
        const platform::SourceStatus r = src.reopen();
        if (r.ok()) {
          back = true;
          break;
        }
        if (r.code != SourceCode::kDisconnected) {
          std::fprintf(stderr, "%s: error: %s\n", cmd_, r.message.c_str());
          break;
        }
      }
      if (!back) {
        *reason = "device disconnected";
        *rc = 3;
        return false;
      }
      const platform::SourceInfo again = src.info();
      if (again.width != info.width || again.height != info.height ||
          (same_unit_ && again.unit_mm != info.unit_mm)) {
        std::fprintf(stderr, "%s: error: the device came back with another format\n", cmd_);
        *reason = "format changed";
        *rc = 1;
        return false;
      }
      ++reconnects_;
      if (!quiet_) std::fprintf(stderr, "%s: reconnected\n", cmd_);
      return true;
    }
    ++errors_;
    std::fprintf(stderr, "%s: warning: %s\n", cmd_, s.message.c_str());
    if (++consecutive_errors_ >= 5) {
      *reason = "repeated errors";
      *rc = 1;
      return false;
    }
    return true;
  }

  std::uint64_t timeouts() const { return timeouts_; }
  std::uint64_t errors() const { return errors_; }
  std::uint64_t reconnects() const { return reconnects_; }
  int waited_ms() const { return waited_ms_; }

 private:
  const char* cmd_;
  int timeout_ms_;
  double reconnect_s_;
  bool quiet_, same_unit_;
  int waited_ms_ = 0;  // time spent waiting for the current frame
  int consecutive_errors_ = 0;
  std::uint64_t timeouts_ = 0, errors_ = 0, reconnects_ = 0;
};

}  // namespace palmtree::cli
