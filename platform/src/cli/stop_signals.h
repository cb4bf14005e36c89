// SIGINT and SIGTERM as a stop request for the commands that loop over a live source (run,
// record): while a StopSignals is installed the signals set a flag instead of ending the
// process, and without SA_RESTART, so a blocking read returns early; restore() (or the
// destructor) puts the previous handlers back.
#pragma once

#include <csignal>

namespace palmtree::cli {

class StopSignals {
 public:
  StopSignals() {
    flag_ = 0;
    struct sigaction sa {};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = 0;  // no SA_RESTART: blocking calls return early
    sigaction(SIGINT, &sa, &old_int_);
    sigaction(SIGTERM, &sa, &old_term_);
  }
  ~StopSignals() { restore(); }
  StopSignals(const StopSignals&) = delete;
  StopSignals& operator=(const StopSignals&) = delete;

  bool requested() const { return flag_ != 0; }
  void restore() {
    if (!installed_) return;
    sigaction(SIGINT, &old_int_, nullptr);
    sigaction(SIGTERM, &old_term_, nullptr);
    installed_ = false;
  }

 private:
  static void on_signal(int) { flag_ = 1; }
  static inline volatile std::sig_atomic_t flag_ = 0;
  struct sigaction old_int_ {};
  struct sigaction old_term_ {};
  bool installed_ = true;
};

}  // namespace palmtree::cli
