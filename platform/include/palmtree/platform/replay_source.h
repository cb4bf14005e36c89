// Replay of recorded depth as a DepthSource: a .ptrec recording (recording.h), an MSRA-15 gesture
// folder (NNNNNN_depth.bin, float mm) or a folder of 16-bit grey PNGs (sorted by file name).
//
// Units: .ptrec frames keep their recorded unit; PNG samples are taken as `unit_mm` mm each
// (default 1 mm); MSRA float depths are quantised to uint16 in steps of `unit_mm` (default
// 0.125 mm, so up to 8191.875 mm; rounded to nearest, larger values clip to 65535, negative or
// non-finite depths become 0).
//
// Timing: kRecorded sleeps so frames come out at their timestamp deltas (folders: 1/fps apart);
// a consumer that falls behind re-anchors the clock instead of getting a burst. kFast delivers as
// fast as next() is called. Every frame is delivered (no newest-only dropping). With loop the
// replay restarts at the end with timestamps and sequence numbers continuing upward; without it
// next() returns kEnd. A damaged .ptrec frame gives kError for that frame and the replay goes on.
// Folder replays allocate inside the decoders per frame; .ptrec replay does not after the first.
#pragma once

#include <palmtree/platform/recording.h>
#include <palmtree/platform/source.h>

#include <chrono>
#include <memory>
#include <string>
#include <vector>

namespace palmtree::platform {

enum class ReplaySpeed { kRecorded, kFast };

struct ReplayOptions {
  std::string path;
  ReplaySpeed speed = ReplaySpeed::kRecorded;
  bool loop = false;
  bool has_unit = false;  // unit_mm given (PNG: unit of the samples; MSRA: quantisation step)
  float unit_mm = 1.0f;
  double fps = 30.0;  // frame rate of folder replays (timestamps i / fps)
  bool has_intrinsics = false;
  Intrinsics K{};  // overrides the recording's / folder's intrinsics
};

// From a parsed "replay:" spec; speed=loop means recorded speed with loop. Throws SourceError.
ReplayOptions replay_options_from_spec(const SourceSpec& spec);

class ReplaySource final : public DepthSource {
 public:
  enum class Kind { kNone, kPtrec, kMsra, kPng };

  explicit ReplaySource(ReplayOptions opts);
  ~ReplaySource() override;

  SourceStatus open() override;
  SourceStatus start() override;
  SourceStatus next(RawDepthFrame& frame, int timeout_ms) override;
  void stop() override {}
  void close() override;

  SourceInfo info() const override { return info_; }
  SourceStats stats() const override { return stats_; }
  std::string description() const override;

  Kind kind() const { return kind_; }
  std::size_t size() const { return count_; }  // frames per pass
  // Problems found when opening a .ptrec (RecordingReader::report()), empty otherwise.
  const std::string& issues() const { return issues_; }

 private:
  using Clock = std::chrono::steady_clock;
  SourceStatus load(std::size_t i, std::int64_t& ts, std::uint32_t& seq, std::string& err);
  SourceStatus error(const std::string& msg);

  ReplayOptions opts_;
  Kind kind_ = Kind::kNone;
  std::unique_ptr<RecordingReader> rec_;
  std::vector<std::string> files_;  // MSRA depth files or PNG files, in order
  std::size_t count_ = 0;
  SourceInfo info_;
  SourceStats stats_;
  std::string issues_;
  bool started_ = false;

  // Replay position and clock.
  std::size_t index_ = 0;
  std::uint64_t loops_ = 0;
  std::int64_t ts_offset_ = 0;
  std::int64_t seq_offset_ = 0;
  std::int64_t first_ts_ = 0, last_ts_ = 0;
  std::uint32_t first_seq_ = 0, last_seq_ = 0;
  bool have_pending_ = false;  // pending_ holds frame index_ (loaded, waiting for its time)
  RawDepthFrame pending_;
  bool anchored_ = false;
  Clock::time_point wall_anchor_;
  std::int64_t ts_anchor_ = 0;
};

}  // namespace palmtree::platform
