// The synthetic live source: the renderer (train/renderer.h) as a DepthSource, a hand moving
// smoothly through poses and viewpoints, paced like a camera or as fast as it can render.
//
//   synth[?fps=30&seed=1&w=320&h=240&clutter=0|1&noise=0|1&speed=realtime|fast&period=1.0
//         &poses=mixed|gestures|random&frames=N&unit=1&fx=..&fy=..&cx=..&cy=..]
//
// Motion: keyframe k is SynthGenerator(seed).sample(k) (a random articulation or gesture and a
// random viewpoint); frame i lies between keyframes k = i / F and k + 1 with F = period * fps
// frames per keyframe, pose and viewpoint interpolated with a smoothstep (the hand slows into
// each keyframe, so there are no velocity jumps). The hand shape (and, with clutter=1, the
// static background: wall, table, torso) is keyframe 0's for the whole sequence. Frame i is a
// pure function of (seed, i): two sources with the same spec deliver the same frames.
//
// Timing: speed=realtime (default) behaves like a camera: frame i is due at start + i / fps;
// next() waits for the next due frame, and a consumer that falls behind gets the newest due
// frame (the skipped ones count as drops). speed=fast renders the next frame on every next().
// Timestamps are i * 1e6 / fps microseconds in both modes (the synthetic clock), sequence = i.
// frames=N ends the stream (kEnd) after frame N - 1; 0 = endless.
//
// Samples are depth / unit rounded to uint16 (default unit 1 mm). Rendering allocates per frame
// (it is a host-side test source, not part of the fixed-memory runtime).
#pragma once

#include <palmtree/platform/source.h>
#include <palmtree/train/renderer.h>

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>

namespace palmtree::platform {

struct SynthOptions {
  std::uint64_t seed = 1;
  int width = 320;
  int height = 240;
  double fps = 30.0;      // frame rate of the synthetic clock (and of the pacing)
  bool realtime = true;   // false: speed=fast
  double period_s = 1.0;  // seconds from one keyframe to the next
  bool clutter = false;
  bool noise = true;
  train::SynthConfig::Poses poses = train::SynthConfig::Poses::kMixed;
  std::uint64_t frames = 0;  // 0 = endless
  float unit_mm = 1.0f;
  bool has_intrinsics = false;  // fx fy cx cy given; otherwise the MSRA camera scaled to w
  Intrinsics K{};
};

// From a parsed "synth" spec; throws SourceError naming the spec on an unknown key or a bad value.
SynthOptions synth_options_from_spec(const SourceSpec& spec);

class SynthSource final : public DepthSource {
 public:
  explicit SynthSource(SynthOptions opts);
  ~SynthSource() override;

  SourceStatus open() override;
  SourceStatus start() override;
  SourceStatus next(RawDepthFrame& frame, int timeout_ms) override;
  void stop() override;
  void close() override;

  SourceInfo info() const override { return info_; }
  SourceStats stats() const override { return stats_; }
  std::string description() const override;

  const SynthOptions& options() const { return opts_; }
  // Frames per keyframe segment (period * fps, at least 1).
  std::uint64_t frames_per_keyframe() const { return per_key_; }
  // The parameters of frame i (pose, viewpoint, shape, clutter, noise seed). open() first.
  train::SynthSample sample(std::uint64_t i) const;
  // Frame i rendered in float mm with its ground truth (joints, labels). open() first.
  train::Frame render(std::uint64_t i) const;
  // Ground truth of the frame the last successful next() delivered (camera frame, mm), and
  // that frame's index.
  const Joints& last_joints() const { return last_joints_; }
  std::uint64_t last_index() const { return last_index_; }

 private:
  using Clock = std::chrono::steady_clock;
  train::SynthSample keyframe(std::uint64_t k) const;

  SynthOptions opts_;
  std::unique_ptr<train::SynthGenerator> gen_;
  train::SynthSample first_;  // keyframe 0: shape, clutter and sensor of the whole sequence
  std::uint64_t per_key_ = 1;
  bool open_ = false;
  bool started_ = false;
  Clock::time_point t0_;
  std::uint64_t next_index_ = 0;  // the next frame to deliver (at least)
  std::uint64_t last_index_ = 0;
  Joints last_joints_{};
  SourceInfo info_;
  SourceStats stats_;
};

// Installs the synth factory in make_source() (source.h); idempotent. The palmtree CLI calls it
// at startup, so every subcommand that takes --source accepts "synth".
void register_synth_source();

}  // namespace palmtree::platform
