// Capture program for the V4L2 end-to-end tests: opens a v4l2 spec through palmtree's real
// syscall seam (run it under LD_PRELOAD=fake_v4l2_preload), reads frames, checks their content
// against the fake device's pattern and prints one line per event:
//   frame seq=S ts=T content=ok|bad
//   timeout | disconnected | reopen=<code> | error: ... | end
//   stats frames=F drops=D timeouts=T disconnects=X reconnects=R
// Usage: v4l2_probe SPEC FRAMES [REOPEN_ATTEMPTS=0] [TIMEOUT_MS=500]
#include <palmtree/platform/source.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <thread>

#include "fake_v4l2_device.h"

using namespace palmtree::platform;

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: v4l2_probe SPEC FRAMES [REOPEN_ATTEMPTS] [TIMEOUT_MS]\n");
    return 2;
  }
  const int want = std::atoi(argv[2]);
  const int reopen_attempts = argc > 3 ? std::atoi(argv[3]) : 0;
  const int timeout_ms = argc > 4 ? std::atoi(argv[4]) : 500;
  std::unique_ptr<DepthSource> src;
  try {
    src = make_source(argv[1]);
  } catch (const std::exception& e) {
    std::printf("error: %s\n", e.what());
    return 4;
  }
  SourceStatus s = src->open();
  if (s.ok()) s = src->start();
  if (!s.ok()) {
    std::printf("open=%s: %s\n", to_string(s.code), s.message.c_str());
    return 4;
  }
  std::printf("opened %s\n", src->description().c_str());
  RawDepthFrame f;
  const SourceInfo info = src->info();
  f.reserve(info.width, info.height);
  int got = 0, timeouts = 0, rc = 0;
  while (got < want) {
    s = src->next(f, timeout_ms);
    if (s.ok()) {
      bool ok = f.width == info.width && f.height == info.height;
      for (int y = 0; ok && y < f.height; ++y)
        for (int x = 0; ok && x < f.width; ++x)
          ok = f.at(x, y) == fakev4l2::sample(f.sequence, static_cast<std::uint32_t>(x),
                                              static_cast<std::uint32_t>(y),
                                              static_cast<std::uint32_t>(f.width),
                                              static_cast<std::uint32_t>(f.height));
      ok = ok && f.timestamp_us == fakev4l2::frame_timestamp_us(f.sequence);
      std::printf("frame seq=%u ts=%lld content=%s\n", f.sequence,
                  static_cast<long long>(f.timestamp_us), ok ? "ok" : "bad");
      ++got;
    } else if (s.code == SourceCode::kTimeout) {
      std::printf("timeout\n");
      if (++timeouts > 5) {
        rc = 5;
        break;
      }
    } else if (s.code == SourceCode::kDisconnected) {
      std::printf("disconnected: %s\n", s.message.c_str());
      bool back = false;
      for (int a = 0; a < reopen_attempts && !back; ++a) {
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
        SourceStatus r = src->reopen();
        std::printf("reopen=%s\n", to_string(r.code));
        back = r.ok();
      }
      if (!back) {
        rc = 3;
        break;
      }
    } else {
      std::printf("%s: %s\n", to_string(s.code), s.message.c_str());
      rc = 4;
      break;
    }
  }
  const SourceStats st = src->stats();
  std::printf("stats frames=%llu drops=%llu timeouts=%llu disconnects=%llu reconnects=%llu\n",
              static_cast<unsigned long long>(st.frames), static_cast<unsigned long long>(st.drops),
              static_cast<unsigned long long>(st.timeouts),
              static_cast<unsigned long long>(st.disconnects),
              static_cast<unsigned long long>(st.reconnects));
  std::fflush(stdout);
  return rc;
}
