// The synthetic live source: spec parsing, determinism, smooth motion between keyframes,
// sample conversion, pacing (drops, timeouts), the end of a finite sequence, clutter, factory.
#include <palmtree/platform/synth_source.h>

#include <catch2/catch.hpp>
#include <chrono>
#include <cmath>
#include <thread>
#include "../test_util.h"

using palmtree::test::contains;

using namespace palmtree;
using namespace palmtree::platform;

namespace {

SynthSource make(const std::string& spec) {
  return SynthSource(synth_options_from_spec(parse_source_spec(spec)));
}

std::string options_error(const std::string& spec) {
  try {
    (void)synth_options_from_spec(parse_source_spec(spec));
  } catch (const SourceError& e) {
    return e.what();
  }
  return "";
}

float max_joint_step(const Joints& a, const Joints& b) {
  float m = 0.f;
  for (int j = 0; j < kNumJoints; ++j) m = std::max(m, (a[j] - b[j]).norm());
  return m;
}

int hand_pixels(const train::Frame& f) {
  int n = 0;
  for (std::uint8_t l : f.labels) n += part::is_hand(l) ? 1 : 0;
  return n;
}

}  // namespace

TEST_CASE("synth: spec options and errors", "[synth]") {
  const SynthOptions d = synth_options_from_spec(parse_source_spec("synth"));
  CHECK(d.seed == 1);
  CHECK(d.width == 320);
  CHECK(d.height == 240);
  CHECK(d.fps == 30.0);
  CHECK(d.realtime);
  CHECK_FALSE(d.clutter);
  CHECK(d.frames == 0);

  const SynthOptions o = synth_options_from_spec(
      parse_source_spec("synth?fps=60&seed=9&w=160&h=120&clutter=1&speed=fast&frames=5&unit=0.5"));
  CHECK(o.fps == 60.0);
  CHECK(o.seed == 9);
  CHECK(o.width == 160);
  CHECK(o.height == 120);
  CHECK(o.clutter);
  CHECK_FALSE(o.realtime);
  CHECK(o.frames == 5);
  CHECK(o.unit_mm == 0.5f);

  CHECK(contains(options_error("synth?colour=1"), "unknown parameter 'colour'"));
  CHECK(contains(options_error("synth?speed=slow"), "speed=slow"));
  CHECK(contains(options_error("synth?clutter=maybe"), "clutter=maybe"));
  CHECK(contains(options_error("synth?w=8"), "out of range"));
  CHECK(contains(options_error("synth?fps=abc"), "not a number"));
  CHECK(contains(options_error("synth:wave"), "no target"));
  CHECK(contains(options_error("synth?w=100&width=100"), "not both"));
  CHECK(contains(options_error("synth?fx=200"), "fx, fy, cx, cy"));
}

TEST_CASE("synth: frames are deterministic in (seed, index)", "[synth]") {
  SynthSource a = make("synth?speed=fast&seed=3");
  SynthSource b = make("synth?speed=fast&seed=3");
  SynthSource c = make("synth?speed=fast&seed=4");
  REQUIRE(a.open().ok());
  REQUIRE(b.open().ok());
  REQUIRE(c.open().ok());
  REQUIRE(a.start().ok());
  REQUIRE(b.start().ok());
  REQUIRE(c.start().ok());
  RawDepthFrame fa, fb, fc;
  for (int i = 0; i < 3; ++i) {
    REQUIRE(a.next(fa, 0).ok());
    REQUIRE(b.next(fb, 0).ok());
    REQUIRE(c.next(fc, 0).ok());
    CHECK(fa.sequence == static_cast<std::uint32_t>(i));
    CHECK(fa.timestamp_us == std::llround(i * 1e6 / 30.0));
    CHECK(std::equal(fa.samples().begin(), fa.samples().end(), fb.samples().begin()));
    CHECK_FALSE(std::equal(fa.samples().begin(), fa.samples().end(), fc.samples().begin()));
  }
  CHECK(a.stats().frames == 3);
  CHECK(a.stats().drops == 0);
}

TEST_CASE("synth: the hand moves smoothly between keyframes and stays in view", "[synth]") {
  SynthSource s = make("synth?speed=fast&seed=5&fps=30&period=1");
  REQUIRE(s.open().ok());
  const std::uint64_t F = s.frames_per_keyframe();
  REQUIRE(F == 30);
  // At a keyframe the pose is the keyframe's; in between it moves in small steps, and over a
  // whole segment it moves a lot more than in any one step.
  float max_step = 0.f;
  float span = 0.f;
  const Joints start = s.render(0).joints;
  train::Frame prev = s.render(0);
  for (std::uint64_t i = 1; i <= 2 * F; ++i) {
    const train::Frame f = s.render(i);
    max_step = std::max(max_step, max_joint_step(prev.joints, f.joints));
    span = std::max(span, max_joint_step(start, f.joints));
    if (i % 6 == 0) CHECK(hand_pixels(f) > 300);
    prev = f;
  }
  INFO("largest per-frame joint step " << max_step << " mm, largest move " << span << " mm");
  CHECK(max_step < 25.f);
  CHECK(span > 4.f * max_step);
  // The shape stays the keyframe-0 shape: the wrist-to-middle-MCP length is constant.
  const auto bone = [&](std::uint64_t i) {
    const Joints j = s.render(i).joints;
    return (j[kMiddleMcp] - j[kWrist]).norm();
  };
  CHECK(bone(0) == Approx(bone(F + 7)).margin(0.5));
  CHECK(bone(0) == Approx(bone(2 * F + 3)).margin(0.5));
  // Smoothstep: the first step out of a keyframe is smaller than a step in mid-segment.
  const float first = max_joint_step(s.render(F).joints, s.render(F + 1).joints);
  const float mid = max_joint_step(s.render(F + F / 2).joints, s.render(F + F / 2 + 1).joints);
  CHECK(first < mid);
}

TEST_CASE("synth: samples are the rendered depth in the chosen unit", "[synth]") {
  SynthSource s = make("synth?speed=fast&seed=2&w=160&h=120&unit=0.5");
  REQUIRE(s.open().ok());
  REQUIRE(s.start().ok());
  CHECK(s.info().width == 160);
  CHECK(s.info().height == 120);
  CHECK(s.info().unit_mm == 0.5f);
  CHECK(s.info().has_intrinsics);
  CHECK(s.info().K.fx == Approx(241.42f / 2));
  RawDepthFrame f;
  REQUIRE(s.next(f, 0).ok());
  REQUIRE(f.width == 160);
  REQUIRE(f.height == 120);
  const train::Frame ref = s.render(0);
  int hand = 0;
  for (std::size_t p = 0; p < f.pixels(); ++p) {
    const float d = ref.depth[p];
    if (d <= 0.f) {
      REQUIRE(f.storage[p] == 0);
    } else {
      REQUIRE(std::abs(f.storage[p] * 0.5f - d) <= 0.25f + 1e-3f);
      ++hand;
    }
  }
  CHECK(hand > 200);
  // The truth of the delivered frame is the rendered one.
  CHECK(max_joint_step(s.last_joints(), ref.joints) < 1e-4f);
  CHECK(s.last_index() == 0);
}

TEST_CASE("synth: a finite sequence ends", "[synth]") {
  SynthSource s = make("synth?speed=fast&frames=3&w=64&h=48");
  REQUIRE(s.open().ok());
  REQUIRE(s.start().ok());
  RawDepthFrame f;
  for (int i = 0; i < 3; ++i) REQUIRE(s.next(f, 0).ok());
  const SourceStatus e = s.next(f, 0);
  CHECK(e.code == SourceCode::kEnd);
  CHECK(f.sequence == 2);
  CHECK(s.next(f, 0).code == SourceCode::kEnd);
}

TEST_CASE("synth: realtime pacing drops frames for a slow consumer and times out early",
          "[synth]") {
  SECTION("slow consumer gets the newest frame") {
    SynthSource s = make("synth?fps=100&w=64&h=48");
    REQUIRE(s.open().ok());
    REQUIRE(s.start().ok());
    RawDepthFrame f;
    REQUIRE(s.next(f, 1000).ok());
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    REQUIRE(s.next(f, 1000).ok());
    // At least 300 ms passed: frame >= 30 is due, and the ones in between were skipped.
    CHECK(f.sequence >= 30);
    CHECK(s.stats().drops == f.sequence - 1);
    CHECK(s.stats().frames == 2);
  }
  SECTION("a frame not due within the timeout gives kTimeout") {
    SynthSource s = make("synth?fps=0.5&w=64&h=48");
    REQUIRE(s.open().ok());
    REQUIRE(s.start().ok());
    RawDepthFrame f;
    REQUIRE(s.next(f, 0).ok());  // frame 0 is due at once
    CHECK(s.next(f, 0).code == SourceCode::kTimeout);
    CHECK(s.next(f, 10).code == SourceCode::kTimeout);
    CHECK(s.stats().timeouts == 2);
    CHECK(f.sequence == 0);
  }
  SECTION("next before start is an error") {
    SynthSource s = make("synth");
    RawDepthFrame f;
    CHECK(s.next(f, 0).code == SourceCode::kError);
  }
}

TEST_CASE("synth: clutter is a static background behind the hand", "[synth]") {
  SynthSource s = make("synth?speed=fast&seed=11&clutter=1&period=0.5");
  REQUIRE(s.open().ok());
  for (std::uint64_t i : {0, 7, 15, 22, 30}) {
    const train::Frame f = s.render(i);
    float hand_far = 0.f;
    for (std::size_t p = 0; p < f.labels.size(); ++p)
      if (part::is_hand(f.labels[p])) hand_far = std::max(hand_far, f.depth[p]);
    int clutter = 0, in_front = 0;
    for (std::size_t p = 0; p < f.labels.size(); ++p) {
      if (f.labels[p] != part::kClutter) continue;
      ++clutter;
      in_front += f.depth[p] < hand_far ? 1 : 0;
    }
    INFO("frame " << i << ": " << clutter << " clutter pixels, " << in_front << " nearer");
    CHECK(hand_pixels(f) > 300);
    CHECK(clutter > 1000);
    // Only the sensor's isolated speckles (at most 11 a frame) may be nearer than the hand.
    CHECK(in_front <= 11);
  }
}

TEST_CASE("synth: make_source builds it once the factory is registered", "[synth]") {
  register_synth_source();
  auto src = make_source("synth?speed=fast&w=64&h=48&seed=7");
  REQUIRE(src);
  REQUIRE(src->open().ok());
  REQUIRE(src->start().ok());
  RawDepthFrame f;
  REQUIRE(src->next(f, 0).ok());
  CHECK(f.width == 64);
  CHECK(contains(src->description(), "synth seed 7 64x48"));
  CHECK_THROWS_AS(make_source("synth?bogus=1"), SourceError);
  // Back to the library default (no synth factory) for the other tests of this binary.
  register_source_factory(SourceKind::kSynth, {});
  CHECK_THROWS_AS(make_source("synth"), SourceError);
}
