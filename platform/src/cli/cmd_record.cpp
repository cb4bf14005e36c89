// palmtree record: record any depth source (V4L2 camera, libcamera, replay, synthetic) into a
// .ptrec file.
// Stops after --frames / --seconds, at the end of a replay, or on Ctrl-C (SIGINT/SIGTERM); the
// file is always finalised (frame count in the header) and a summary is printed.
#include <palmtree/platform/recording.h>
#include <palmtree/platform/source.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <thread>

#include "command.h"
#include "source_loop.h"
#include "stop_signals.h"

namespace palmtree::cli {
namespace {

struct RecordArgs {
  std::string source, out;
  std::uint64_t frames = 0;
  double seconds = 0.0;
  int timeout_ms = 1000;
  double reconnect_s = 0.0;
  bool quiet = false;
};

// Exit codes: 0 done (limit reached, source ended, or interrupted), 1 error, 3 the device
// disconnected and did not come back.
int run_record(const RecordArgs& a) {
  using Clock = std::chrono::steady_clock;
  using platform::SourceCode;
  if (a.timeout_ms <= 0) throw platform::SourceError("--timeout-ms must be > 0");
  auto src = platform::make_source(a.source);
  platform::SourceStatus s = src->open();
  if (s.ok()) s = src->start();
  if (!s.ok()) {
    std::fprintf(stderr, "palmtree record: error: %s\n", s.message.c_str());
    return 1;
  }
  const platform::SourceInfo info = src->info();
  platform::RecordingInfo ri;
  ri.width = info.width;
  ri.height = info.height;
  ri.unit_mm = info.unit_mm;
  ri.has_intrinsics = info.has_intrinsics;
  ri.K = info.K;
  platform::RecordingWriter writer(a.out, ri);
  if (!a.quiet)
    std::fprintf(stderr, "recording %s -> %s\n", src->description().c_str(), a.out.c_str());

  StopSignals stop;  // Ctrl-C ends the loop, not the process

  platform::RawDepthFrame frame;
  frame.reserve(info.width, info.height);
  const auto t0 = Clock::now();
  const auto deadline =
      t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(a.seconds));
  SourceLoop loop("palmtree record", a.timeout_ms, a.reconnect_s, a.quiet, /*same_unit=*/true);
  int rc = 0;
  std::string reason = "interrupted";
  for (;;) {
    if (stop.requested()) break;
    if (a.frames != 0 && writer.frames() >= a.frames) {
      reason = "frame limit reached";
      break;
    }
    const auto now = Clock::now();
    if (a.seconds > 0.0 && now >= deadline) {
      reason = "time limit reached";
      break;
    }
    // Wait in slices of <= 200 ms so Ctrl-C and --seconds are honoured promptly; a timeout is
    // counted once --timeout-ms passed without a frame.
    int slice = loop.slice();
    if (a.seconds > 0.0) {
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - now).count();
      slice = static_cast<int>(std::clamp<long long>(left, 1, slice));
    }
    const auto t_call = Clock::now();
    s = src->next(frame, slice);
    if (s.ok()) {
      loop.frame();
      writer.write(frame);
      continue;
    }
    if (!loop.handle(*src, s, t_call, info, stop, &reason, &rc)) break;
  }
  stop.restore();
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  const platform::SourceStats st = src->stats();
  src->stop();
  src->close();
  writer.close();
  std::printf(
      "recorded %llu frames (%dx%d, unit %g mm) to %s in %.2f s (%.1f fps): drops %llu, "
      "timeouts %llu, errors %llu, reconnects %llu; stopped: %s\n",
      static_cast<unsigned long long>(writer.frames()), info.width, info.height,
      static_cast<double>(info.unit_mm), a.out.c_str(), secs,
      secs > 0 ? static_cast<double>(writer.frames()) / secs : 0.0,
      static_cast<unsigned long long>(st.drops), static_cast<unsigned long long>(loop.timeouts()),
      static_cast<unsigned long long>(loop.errors()),
      static_cast<unsigned long long>(loop.reconnects()), reason.c_str());
  return rc;
}

const Registrar reg_record(
    "record", "Record a depth source (V4L2 camera, replay) into a .ptrec file",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<RecordArgs>();
      sub.add_option("--source", a->source,
                     "Source spec: v4l2:/dev/video0[?unit=MM&width=W&height=H&fps=F], "
                     "replay:PATH[?speed=recorded|fast|loop] (see docs/sources.md)")
          ->required();
      sub.add_option("--out", a->out, "Output recording (.ptrec)")->required();
      sub.add_option("--frames", a->frames, "Stop after N frames (0 = no limit)");
      sub.add_option("--seconds", a->seconds, "Stop after S seconds (0 = no limit)")
          ->check(CLI::NonNegativeNumber);
      sub.add_option("--timeout-ms", a->timeout_ms,
                     "Wait this long for a frame before counting a timeout")
          ->capture_default_str();
      sub.add_option("--reconnect", a->reconnect_s,
                     "After a disconnect keep reopening the device for up to S seconds "
                     "(0 = stop recording)")
          ->check(CLI::NonNegativeNumber);
      sub.add_flag("--quiet", a->quiet, "Print only the summary");
      return [a] { return run_record(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
