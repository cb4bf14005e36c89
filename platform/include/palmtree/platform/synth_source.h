// The synthetic live source: the renderer (train/renderer.h) as a DepthSource, a hand moving
// smoothly through poses and viewpoints, paced like a camera or as fast as it can render.
//
//   synth[?fps=30&seed=1&w=320&h=240&clutter=0|1&noise=0|1&speed=realtime|fast&period=1.0
//         &poses=mixed|gestures|random&frames=N&unit=1&fx=..&fy=..&cx=..&cy=..
//         &motion=moving|static|fingers&hand=right|left&hands=1|2&leave=0|1]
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
// Streams (docs/device.md):
//  * motion=static: keyframe 0's pose and viewpoint held for every frame, fresh sensor noise on
//    each (the jitter benchmark's hand).
//  * hand=left: every frame mirrored left to right (depth, labels and joints), so the hand is a
//    left one; the truth joints are mirrored exactly through the camera (x -> -x + (w - 1 - 2 cx)
//    z / fx, the pixel mapping u -> w - 1 - u at the same depth).
//  * hands=2: a second hand (its own shape and motion, from the seed's second stream) rendered
//    mirrored, so a right hand and a left hand; the first is shifted left and the second right
//    by a quarter of their depth, and the two are composited by depth. The first hand's
//    clutter is the scene's.
//  * leave=1: the hands leave the view for one second (frames [2 fps, 3 fps)) and come back;
//    those frames show only the background.
// The truth of each delivered frame (last_truth()): the hands in view, their joints and sides.
//
// Samples are depth / unit rounded to uint16 (default unit 1 mm). Rendering allocates per frame
// (it is a host-side test source, not part of the fixed-memory runtime).
#pragma once

#include <palmtree/platform/source.h>
#include <palmtree/train/renderer.h>

#include <array>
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
  bool still = false;         // motion=static
  bool fingers_only = false;  // motion=fingers: keyframe 0's viewpoint, the articulation moves
  bool left = false;          // hand=left
  int hands = 1;              // 1 or 2
  bool leave = false;         // leave=1
};

// The hands of one synthetic frame: how many are in view, and each one's joints and side.
struct SynthTruth {
  int hands = 0;
  std::array<Joints, 2> joints{};
  std::array<bool, 2> left{};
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
  // Frame i rendered in float mm with its ground truth (joints, labels; the joints are the
  // first hand's). open() first. truth (optional): every hand's.
  train::Frame render(std::uint64_t i, SynthTruth* truth = nullptr) const;
  // Whether frame i shows the hands (false during leave=1's second away).
  bool present(std::uint64_t i) const;
  // Ground truth of the frame the last successful next() delivered (camera frame, mm), and
  // that frame's index.
  const Joints& last_joints() const { return last_joints_; }
  const SynthTruth& last_truth() const { return last_truth_; }
  std::uint64_t last_index() const { return last_index_; }

 private:
  using Clock = std::chrono::steady_clock;
  train::SynthSample keyframe(std::uint64_t k, int hand) const;
  train::SynthSample sample_hand(std::uint64_t i, int hand) const;

  SynthOptions opts_;
  std::unique_ptr<train::SynthGenerator> gen_, gen2_;  // the first and second hand's
  train::SynthSample first_;   // keyframe 0: shape, clutter and sensor of the whole sequence
  train::SynthSample first2_;  // the second hand's keyframe 0 (hands=2)
  std::uint64_t per_key_ = 1;
  bool open_ = false;
  bool started_ = false;
  Clock::time_point t0_;
  std::uint64_t next_index_ = 0;  // the next frame to deliver (at least)
  std::uint64_t last_index_ = 0;
  Joints last_joints_{};
  SynthTruth last_truth_{};
  SourceInfo info_;
  SourceStats stats_;
};

// Installs the synth factory in make_source() (source.h); idempotent. The palmtree CLI calls it
// at startup, so every subcommand that takes --source accepts "synth".
void register_synth_source();

}  // namespace palmtree::platform
