// Streams (stream.h, Estimator::track): the filter maths, bones, mirroring, the tracker on the
// synthetic source (smooth motion, a forced jump, lost and found, threads), and bad input.
#include <palmtree/estimator.h>
#include <palmtree/platform/source.h>
#include <palmtree/platform/synth_source.h>
#include <palmtree/stream.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "fixtures.h"

using namespace palmtree;

namespace {

std::unique_ptr<platform::SynthSource> open_synth(const std::string& spec) {
  auto s = std::make_unique<platform::SynthSource>(
      platform::synth_options_from_spec(platform::parse_source_spec(spec)));
  REQUIRE(s->open().ok());
  return s;
}

struct StreamFrame {
  train::Frame frame;
  platform::SynthTruth truth;
  std::int64_t ts = 0;
};

std::vector<StreamFrame> synth_stream(const std::string& spec, int n) {
  auto s = open_synth(spec);
  std::vector<StreamFrame> out(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    out[static_cast<std::size_t>(i)].frame =
        s->render(static_cast<std::uint64_t>(i), &out[static_cast<std::size_t>(i)].truth);
    out[static_cast<std::size_t>(i)].ts = static_cast<std::int64_t>(i) * 33333;
  }
  return out;
}

double mean_error(const Joints& a, const Joints& b) {
  double e = 0;
  for (int j = 0; j < kNumJoints; ++j) e += (a[j] - b[j]).norm();
  return e / kNumJoints;
}

// (The estimator keeps a pointer to the view: `view` must outlive it.)
void create_stream(Estimator& est, const StreamConfig& sc, int threads = 2,
                   const PoseModelView* view = nullptr) {
  EstimatorConfig cfg;
  cfg.threads = threads;
  cfg.stream = true;
  REQUIRE(est.create(view != nullptr ? *view : test::default_model().view(), cfg) == Status::kOk);
  REQUIRE(est.set_stream(sc) == Status::kOk);
}

}  // namespace

TEST_CASE("stream: One Euro step response is the first-order low-pass at min_cutoff", "[stream]") {
  OneEuroParams p;
  p.min_cutoff = 2.f;
  p.beta = 0.f;  // a fixed cutoff: the exact exponential approach
  OneEuroFilter3 f;
  const float dt = 0.01f;
  CHECK(f.filter(Eigen::Vector3f::Zero(), dt, p).norm() == 0.f);  // the first sample passes
  const float a = one_euro_alpha(2.f, dt);
  CHECK(a == Approx(1.f / (1.f + 1.f / (2.f * 3.14159265f * 2.f) / dt)));
  float expect = 0.f;
  for (int i = 0; i < 50; ++i) {
    const Eigen::Vector3f y = f.filter(Eigen::Vector3f(100.f, 0.f, 0.f), dt, p);
    expect += a * (100.f - expect);
    REQUIRE(y.x() == Approx(expect).margin(1e-3));
  }
  CHECK(expect > 90.f);  // 50 steps of 10 ms at 2 Hz: mostly there, never past it
  CHECK(expect < 100.f);
}

TEST_CASE("stream: One Euro ramp lags less with a higher beta and its parameters have limits",
          "[stream]") {
  const auto lag = [](float beta, float min_cutoff) {
    OneEuroParams p;
    p.min_cutoff = min_cutoff;
    p.beta = beta;
    OneEuroFilter3 f;
    float last = 0;
    for (int i = 0; i <= 90; ++i) {
      const float x = 10.f * static_cast<float>(i);  // 300 mm/s at 30 fps
      last = x - f.filter(Eigen::Vector3f(x, 0, 0), 1.f / 30.f, p).x();
    }
    return last;
  };
  const float slow = lag(0.f, 1.f), fast = lag(0.05f, 1.f);
  // The cutoff on another point's speed (the palm's, for finger joints): at rest it stays at
  // min_cutoff whatever this point does; moving, it opens as with its own speed.
  const auto lag_other = [](float other_speed) {
    OneEuroParams p;
    p.min_cutoff = 1.f;
    p.beta = 0.05f;
    OneEuroFilter3 f;
    float last = 0;
    for (int i = 0; i <= 90; ++i) {
      const float x = 10.f * static_cast<float>(i);
      last = x - f.filter(Eigen::Vector3f(x, 0, 0), 1.f / 30.f, p, other_speed, 0.f).x();
    }
    return last;
  };
  CHECK(lag_other(0.f) == Approx(slow).epsilon(1e-4));
  CHECK(lag_other(300.f) < slow * 0.2f);  // 16 Hz at 300 mm/s
  CHECK(slow > 30.f);                     // a 1 Hz low-pass trails a 300 mm/s ramp by some 40 mm
  CHECK(fast < slow * 0.5f);              // the speed term opens the cutoff
  CHECK(lag(0.f, 1000.f) < 0.1f);         // a 1 kHz cutoff at 30 fps follows at once
  CHECK(lag(0.f, 1e-6f) > 800.f);         // a near-zero cutoff barely moves
  OneEuroParams bad;
  bad.min_cutoff = 0.f;
  CHECK_FALSE(bad.valid());
  bad = OneEuroParams{};
  bad.beta = -1.f;
  CHECK_FALSE(bad.valid());
  bad = OneEuroParams{};
  bad.d_cutoff = std::nanf("");
  CHECK_FALSE(bad.valid());
  CHECK(OneEuroParams{}.valid());
  // A non-positive dt is taken as 1/30 s, never a division by zero.
  OneEuroFilter3 f;
  f.filter(Eigen::Vector3f::Zero(), 0.f, OneEuroParams{});
  CHECK(f.filter(Eigen::Vector3f(1, 2, 3), 0.f, OneEuroParams{}).allFinite());
}

TEST_CASE(
    "stream: bone regularisation pulls finger bones to the stream's lengths and keeps "
    "their directions",
    "[stream]") {
  Joints j = zeroed_joints();
  for (int f = 0; f < kNumFingers; ++f)
    for (int l = 0; l < 4; ++l)
      j[finger_joint(f, l)] = Eigen::Vector3f(10.f * f, -50.f - 30.f * l, 400.f);
  BoneModel bones;
  for (int k = 0; k < 5; ++k) bones.update(j, 100);
  CHECK(bones.frames == 5);
  CHECK(bones.length[kIndexPip] == Approx(30.f));
  Joints longer = j;
  for (int f = 0; f < kNumFingers; ++f)
    for (int l = 1; l < 4; ++l) longer[finger_joint(f, l)].y() = -50.f - 40.f * l;  // 40 mm bones
  Joints r = longer;
  regularise_bones(bones, 1.f, &r);
  for (int f = 0; f < kNumFingers; ++f)
    for (int l = 1; l < 4; ++l) {
      CHECK(bone_length(r, finger_joint(f, l)) == Approx(30.f));
      CHECK(r[finger_joint(f, l)].x() == Approx(10.f * f));
    }
  r = longer;
  regularise_bones(bones, 0.5f, &r);
  CHECK(bone_length(r, kIndexTip) == Approx(35.f));
  CHECK(r[kWrist] == longer[kWrist]);
  CHECK(r[kIndexMcp] == longer[kIndexMcp]);
  r = longer;
  regularise_bones(bones, 0.f, &r);
  CHECK(r[kIndexTip] == longer[kIndexTip]);
}

TEST_CASE("stream: the motion history's palm and joint speeds over their windows", "[stream]") {
  // A hand whose MCPs' centroid moves along x at v mm/s, a flickering wrist (two positions 30
  // mm apart, frame by frame), a still index tip about the palm except for one frame's spike,
  // and a middle tip moving about the palm at 90 mm/s.
  const auto hand = [](float x, int i) {
    Joints j = zeroed_joints();
    for (int f = 0; f < kNumFingers; ++f)
      j[finger_joint(f, 0)] = Eigen::Vector3f(x + 20.f * static_cast<float>(f), 0.f, 400.f);
    j[kWrist] = Eigen::Vector3f(x, i % 2 == 0 ? -80.f : -50.f, 400.f);
    j[finger_joint(0, 3)] = Eigen::Vector3f(x, 90.f, 400.f);
    j[finger_joint(1, 3)] = Eigen::Vector3f(x + 20.f, 90.f + 3.f * static_cast<float>(i), 400.f);
    return j;
  };
  for (const float fps : {30.f, 60.f}) {
    for (const float v : {0.f, 300.f}) {
      MotionHistory m;
      CHECK(m.palm_speed(0.667f) == 0.f);
      Joints last{};
      for (int i = 0; i < 60; ++i) {
        last = hand(v * static_cast<float>(i) / fps, i * 30 / static_cast<int>(fps));
        m.push(last, 1.f / fps);
      }
      CHECK(m.palm_speed(0.667f) == Approx(v).margin(1e-2));  // (the wrist is not in it)
      CHECK(m.palm_speed(0.667f, 5) == Approx(v).margin(1e-2));
      CHECK(m.joint_speed(finger_joint(0, 3), 0.167f, 3) == Approx(0.f).margin(1e-2));
      // 3 mm a frame at 30 fps (at 60 fps every other frame moves 3 mm: the same mean speed).
      CHECK(m.joint_speed(finger_joint(1, 3), 0.167f, 3) == Approx(90.f).epsilon(0.05));
      // One frame's spike of the index tip: the least of the three windows ignores it.
      last[finger_joint(0, 3)].y() += 40.f;
      m.push(last, 1.f / fps);
      CHECK(m.joint_speed(finger_joint(0, 3), 0.167f, 1) > 100.f);
      CHECK(m.joint_speed(finger_joint(0, 3), 0.167f, 3) < 1.f);
    }
  }
  // A palm that flickers between two places at random: over one window it seems to move, the
  // least of five windows sees it still.
  MotionHistory flick;
  std::uint32_t r = 12345;
  for (int i = 0; i < 60; ++i) {
    r = r * 1103515245u + 12345u;
    flick.push(hand((r >> 16) % 2 == 0 ? 0.f : 30.f, 0), 1.f / 30.f);
  }
  CHECK(flick.palm_speed(0.667f, 5) < 1.f);
  // Before a second frame, and after reset: no speed.
  MotionHistory m;
  m.push(hand(0.f, 0), 1.f / 30.f);
  CHECK(m.palm_speed(0.667f) == 0.f);
  CHECK(m.joint_speed(kWrist, 0.167f, 3) == 0.f);
  m.push(hand(10.f, 1), 1.f / 30.f);
  CHECK(m.palm_speed(0.667f) == Approx(300.f).margin(1e-2));
  m.reset();
  m.push(hand(20.f, 2), 0.f);  // (a non-positive dt is 1/30 s)
  CHECK(m.palm_speed(0.667f) == 0.f);
}

TEST_CASE("stream: a mirrored right hand estimated as left gives the mirrored joints", "[stream]") {
  // cx = (w - 1) / 2: the mirrored camera is the same camera, so the left path sees exactly
  // the original pixels.
  train::SynthConfig c;
  c.K.cx = 159.5f;
  train::SynthGenerator gen(c, 91);
  const train::Frame f = gen.render(std::uint64_t{3});
  std::vector<float> m(f.depth.size());
  mirror_depth(f.depth.data(), f.width(), f.height(), m.data());
  std::vector<float> back(f.depth.size());
  mirror_depth(m.data(), f.width(), f.height(), back.data());
  CHECK(back == f.depth);
  CHECK(mirrored(f.K) == f.K);

  StreamConfig sc;
  sc.track = false;
  sc.filter = SmoothFilter::kNone;
  sc.hand = HandSide::kRight;
  // The depth repair's shadow fill on, for a projector at +x: the mirrored frame's projector is
  // on the camera's other side (the fill is not mirror-symmetric; everything else is).
  PoseModelView plus_side = test::default_model().view(), minus_side = plus_side;
  plus_side.depth_repair.shadow_side = 1;
  minus_side.depth_repair.shadow_side = -1;
  Estimator right, left;
  create_stream(right, sc, 2, &plus_side);
  sc.hand = HandSide::kLeft;
  create_stream(left, sc, 2, &minus_side);
  StreamEstimate r, l;
  REQUIRE(right.track(f.view(), 0, &r) == Status::kOk);
  REQUIRE(left.track(DepthView{m.data(), f.K}, 0, &l) == Status::kOk);
  REQUIRE(r.num_hands == 1);
  REQUIRE(l.num_hands == 1);
  CHECK(l.hand[0].side == HandSide::kLeft);
  for (int j = 0; j < kNumJoints; ++j) {
    CHECK(l.hand[0].joints[j].x() == -r.hand[0].joints[j].x());
    CHECK(l.hand[0].joints[j].y() == r.hand[0].joints[j].y());
    CHECK(l.hand[0].joints[j].z() == r.hand[0].joints[j].z());
  }
}

TEST_CASE(
    "stream: tracked frames follow the truth on smooth motion and each is seeded from the last",
    "[stream]") {
#ifdef PALMTREE_EMULATED
  const int n = 12;
#else
  const int n = 60;
#endif
  const auto frames = synth_stream("synth?seed=21", n);
  Estimator est;
  create_stream(est, StreamConfig{});
  double err = 0;
  int tracked = 0, found = 0, ids = 0, held = 0;
  for (const auto& s : frames) {
    StreamEstimate e;
    const Status st = est.track(s.frame.view(), s.ts, &e);
    REQUIRE(st == Status::kOk);
    REQUIRE(e.num_hands == 1);
    ++found;
    tracked += e.hand[0].tracked;
    held += e.hand[0].held;
    ids = std::max(ids, e.hand[0].track_id);
    err += mean_error(e.hand[0].joints, s.truth.joints[0]);
    CHECK(e.hand[0].side == HandSide::kRight);
  }
  CHECK(found == n);
  CHECK(tracked == n - 1);  // every frame after the first
  CHECK(ids == 1);          // one track all along
  CHECK(held <= n / 10);    // the outlier hold seldom fires on smooth motion
  CHECK(err / n < 20.0);
}

TEST_CASE("stream: a joint that jumps implausibly far in one frame is re-estimated", "[stream]") {
  auto frames = synth_stream("synth?seed=22&motion=static", 6);
  // Frame 5: the same hand 160 mm to the side, a jump no hand makes in 33 ms.
  auto s = open_synth("synth?seed=22&motion=static");
  train::SynthSample moved = s->sample(5);
  moved.view.position.x() += 160.f;
  train::SynthGenerator gen(train::SynthConfig{}, 22);
  frames[5].frame = gen.render(moved);
  StreamConfig sc;
  sc.filter = SmoothFilter::kNone;
  sc.hold_mm = 0.f;  // the re-estimation alone (the hold, tested below, would keep the pose)
  Estimator est;
  create_stream(est, sc);
  StreamEstimate e;
  for (int i = 0; i < 5; ++i) {
    REQUIRE(est.track(frames[static_cast<std::size_t>(i)].frame.view(),
                      frames[static_cast<std::size_t>(i)].ts, &e) == Status::kOk);
    CHECK(e.hand[0].reestimated < 10);
  }
  const Joints before = e.hand[0].joints_raw;
  REQUIRE(est.track(frames[5].frame.view(), frames[5].ts, &e) == Status::kOk);
  REQUIRE(e.num_hands == 1);
  CHECK(e.hand[0].reestimated >= 10);
  // The re-estimated joints keep the last frame's bones from their new parents.
  int kept = 0;
  for (int j = 1; j < kNumJoints; ++j) {
    const int p = kJointParent[j];
    const Eigen::Vector3f was = before[j] - before[p];
    const Eigen::Vector3f now = e.hand[0].joints_raw[j] - e.hand[0].joints_raw[p];
    kept += (was - now).norm() < 1e-3f;
  }
  CHECK(kept >= 10);
}

TEST_CASE("stream: a joint is re-estimated at most max_reestimates frames in a row", "[stream]") {
  // Bone bounds so tight that every finger bone is out of them on almost every frame: each such
  // joint takes the last frame's bone from its parent (the same vector, to the bit), but not on
  // more than max_reestimates frames in a row. Without the bound it would carry one bone on.
#ifdef PALMTREE_EMULATED
  const int n = 10;
#else
  const int n = 24;
#endif
  const auto frames = synth_stream("synth?seed=23", n);
  const auto longest_carry = [&](int max_reestimates) {
    StreamConfig sc;
    sc.filter = SmoothFilter::kNone;
    sc.hold_mm = 0.f;
    sc.finger_hold_mm = 0.f;
    sc.bone_frames = 1;
    sc.bone_min = 0.999f;
    sc.bone_max = 1.001f;
    sc.max_reestimates = max_reestimates;
    Estimator est;
    create_stream(est, sc);
    std::array<int, kNumJoints> run{};
    int longest = 0, total = 0;
    Joints last{};
    for (int i = 0; i < n; ++i) {
      StreamEstimate e;
      const auto& f = frames[static_cast<std::size_t>(i)];
      REQUIRE(est.track(f.frame.view(), f.ts, &e) == Status::kOk);
      REQUIRE(e.num_hands == 1);
      const Joints& raw = e.hand[0].joints_raw;
      total += e.hand[0].reestimated;
      for (int j = 1; i > 0 && j < kNumJoints; ++j) {
        const int p = kJointParent[j];
        const bool carried = ((raw[j] - raw[p]) - (last[j] - last[p])).norm() < 1e-4f;
        run[j] = carried ? run[j] + 1 : 0;
        longest = std::max(longest, run[j]);
      }
      last = raw;
    }
    CHECK((total > 0) == (max_reestimates > 0));
    return longest;
  };
  CHECK(longest_carry(2) <= 2);
  CHECK(longest_carry(255) > 2);
  CHECK(longest_carry(0) == 0);
}

TEST_CASE("stream: a frame whose pose jumps is held, at most max_holds frames in a row",
          "[stream]") {
  // Frames 0-4 still; from frame 5 on the same hand 160 mm to the side.
  auto frames = synth_stream("synth?seed=22&motion=static", 9);
  auto s = open_synth("synth?seed=22&motion=static");
  train::SynthGenerator gen(train::SynthConfig{}, 22);
  for (int i = 5; i < 9; ++i) {
    train::SynthSample moved = s->sample(static_cast<std::uint64_t>(i));
    moved.view.position.x() += 160.f;
    frames[static_cast<std::size_t>(i)].frame = gen.render(moved);
  }
  StreamConfig sc;
  sc.filter = SmoothFilter::kNone;
  REQUIRE(sc.hold_mm > 0.f);
  REQUIRE(sc.max_holds == 2);
  Estimator est;
  create_stream(est, sc);
  StreamEstimate e;
  for (int i = 0; i < 5; ++i) {
    REQUIRE(est.track(frames[static_cast<std::size_t>(i)].frame.view(),
                      frames[static_cast<std::size_t>(i)].ts, &e) == Status::kOk);
    CHECK_FALSE(e.hand[0].held);
  }
  const Joints before = e.hand[0].joints_raw;
  for (int i = 5; i < 9; ++i) {
    REQUIRE(est.track(frames[static_cast<std::size_t>(i)].frame.view(),
                      frames[static_cast<std::size_t>(i)].ts, &e) == Status::kOk);
    REQUIRE(e.num_hands == 1);
    const double moved = mean_error(e.hand[0].joints_raw, before);
    if (i < 7) {
      // Held: the last pose, exactly.
      CHECK(e.hand[0].held);
      CHECK(moved == 0.0);
    } else {
      // Then taken: the hand did move.
      CHECK_FALSE(e.hand[0].held);
      CHECK(moved > 100.0);
      CHECK(mean_error(e.hand[0].joints_raw, frames[static_cast<std::size_t>(i)].frame.joints) <
            40.0);
    }
  }
  // Off: the jump is taken at once.
  sc.hold_mm = 0.f;
  Estimator off;
  create_stream(off, sc);
  for (int i = 0; i < 6; ++i)
    REQUIRE(off.track(frames[static_cast<std::size_t>(i)].frame.view(),
                      frames[static_cast<std::size_t>(i)].ts, &e) == Status::kOk);
  CHECK_FALSE(e.hand[0].held);
  CHECK(mean_error(e.hand[0].joints_raw, before) > 100.0);
}

TEST_CASE("stream: a finger that flips for a frame keeps its last offsets from its MCP",
          "[stream]") {
  // Frames 0-5 still; on frame 4 the index finger curls into the palm, a flip no finger makes
  // and undoes within 33 ms.
  auto frames = synth_stream("synth?seed=22&motion=static", 6);
  auto s = open_synth("synth?seed=22&motion=static");
  train::SynthGenerator gen(train::SynthConfig{}, 22);
  train::SynthSample curled = s->sample(4);
  curled.pose.finger[0][1] = 85.f;
  curled.pose.finger[0][2] = 95.f;
  curled.pose.finger[0][3] = 60.f;
  frames[4].frame = gen.render(curled);
  const int m = finger_joint(0, 0);
  auto offsets = [&](const Joints& j) {
    std::array<Eigen::Vector3f, 3> o;
    for (int q = 1; q < 4; ++q) o[static_cast<std::size_t>(q - 1)] = j[m + q] - j[m];
    return o;
  };
  auto moved = [&](const Joints& a, const Joints& b) {
    const auto oa = offsets(a), ob = offsets(b);
    double d = 0;
    for (int q = 0; q < 3; ++q)
      d += (oa[static_cast<std::size_t>(q)] - ob[static_cast<std::size_t>(q)]).norm();
    return d / 3;
  };
  StreamConfig sc;
  sc.filter = SmoothFilter::kNone;
  REQUIRE(sc.finger_hold_mm > 0.f);
  // Off: the curled frame's index finger moves well past the hold's threshold.
  StreamConfig off = sc;
  off.finger_hold_mm = 0.f;
  Estimator est_off;
  create_stream(est_off, off);
  StreamEstimate e;
  Joints before{};
  for (int i = 0; i < 5; ++i) {
    if (i == 4) before = e.hand[0].joints_raw;
    REQUIRE(est_off.track(frames[static_cast<std::size_t>(i)].frame.view(),
                          frames[static_cast<std::size_t>(i)].ts, &e) == Status::kOk);
    CHECK(e.hand[0].fingers_held == 0);
  }
  const double moved_off = moved(e.hand[0].joints_raw, before);
  INFO("index finger moved " << moved_off << " mm about its MCP without the hold");
  REQUIRE(moved_off > 2 * sc.finger_hold_mm);
  // On: held on the curled frame, exactly the last offsets.
  Estimator est;
  create_stream(est, sc);
  for (int i = 0; i < 6; ++i) {
    if (i == 4) before = e.hand[0].joints_raw;
    REQUIRE(est.track(frames[static_cast<std::size_t>(i)].frame.view(),
                      frames[static_cast<std::size_t>(i)].ts, &e) == Status::kOk);
    if (i == 4) {
      CHECK(e.hand[0].fingers_held >= 1);
      CHECK(moved(e.hand[0].joints_raw, before) < 1e-3);
    }
  }
  // The next frame (the finger as before) is taken as it comes.
  CHECK(e.hand[0].fingers_held == 0);
}

TEST_CASE("stream: a hand that leaves is reported lost and found again the frame it is back",
          "[stream]") {
  const auto hand = synth_stream("synth?seed=23", 10);
  const train::Frame none = test::empty_frame(320, 240, 0);
  Estimator est;
  create_stream(est, StreamConfig{});
  StreamEstimate e;
  std::int64_t ts = 0;
  for (int i = 0; i < 5; ++i)
    REQUIRE(est.track(hand[static_cast<std::size_t>(i)].frame.view(), ts += 33333, &e) ==
            Status::kOk);
  const int id = e.hand[0].track_id;
  CHECK(est.track(none.view(), ts += 33333, &e) == Status::kNoHand);
  CHECK(e.num_hands == 0);
  REQUIRE(e.num_lost == 1);
  CHECK(e.lost_ids[0] == id);
  CHECK(est.track(none.view(), ts += 33333, &e) == Status::kNoHand);
  CHECK(e.num_lost == 0);  // lost once, not on every frame
  REQUIRE(est.track(hand[5].frame.view(), ts += 33333, &e) == Status::kOk);
  REQUIRE(e.num_hands == 1);
  CHECK_FALSE(e.hand[0].tracked);       // a full search found it
  CHECK(e.hand[0].track_id == id + 1);  // a new track
  CHECK(mean_error(e.hand[0].joints, hand[5].truth.joints[0]) < 40.0);
}

TEST_CASE("stream: the same hands for any thread count with two hands and both sides", "[stream]") {
  const auto frames = synth_stream("synth?seed=24&hands=2", 12);
  StreamConfig sc;
  sc.hands = 2;
  Estimator one, two;
  create_stream(one, sc, 1);
  create_stream(two, sc, 2);
  int hands = 0;
  for (const auto& s : frames) {
    StreamEstimate a, b;
    const Status sa = one.track(s.frame.view(), s.ts, &a);
    const Status sb = two.track(s.frame.view(), s.ts, &b);
    REQUIRE(sa == sb);
    REQUIRE(a.num_hands == b.num_hands);
    for (int k = 0; k < a.num_hands; ++k) {
      CHECK(std::memcmp(a.hand[k].joints.data(), b.hand[k].joints.data(), sizeof(Joints)) == 0);
      CHECK(a.hand[k].track_id == b.hand[k].track_id);
      CHECK(a.hand[k].side == b.hand[k].side);
    }
    hands += a.num_hands;
  }
  CHECK(hands >= 20);  // two hands on most frames
}

TEST_CASE("stream: bad input gets a clear error", "[stream]") {
  Estimator est;
  EstimatorConfig cfg;
  cfg.threads = 1;
  REQUIRE(est.create(test::default_model().view(), cfg) == Status::kOk);
  const auto frames = test::hand_frames(1);
  StreamEstimate e;
  CHECK(est.track(frames[0].view(), 0, &e) == Status::kBadArgument);  // no stream buffers
  CHECK(std::string(est.error()).find("EstimatorConfig::stream") != std::string::npos);

  cfg.stream = true;
  REQUIRE(est.create(test::default_model().view(), cfg) == Status::kOk);
  // Each setting out of range is refused, named in the error (beta's message names the One
  // Euro parameters together).
  const auto refused = [&](auto spoil, const char* name) {
    INFO(name);
    StreamConfig sc;
    spoil(sc);
    CHECK(est.set_stream(sc) == Status::kBadArgument);
    CHECK(std::string(est.error()).find(name) != std::string::npos);
  };
  refused([](StreamConfig& c) { c.euro.min_cutoff = 0.f; }, "min_cutoff");
  refused([](StreamConfig& c) { c.hands = 3; }, "hands");
  refused([](StreamConfig& c) { c.euro.beta = 1e9f; }, "beta");
  refused([](StreamConfig& c) { c.wrist_damp = 1.5f; }, "wrist_damp");
  refused([](StreamConfig& c) { c.palm_window_s = -1.f; }, "palm_window_s");
  refused([](StreamConfig& c) { c.palm_windows = 33; }, "palm_windows");
  refused([](StreamConfig& c) { c.joint_windows = 0; }, "joint_windows");
  refused([](StreamConfig& c) { c.max_reestimates = 256; }, "max_reestimates");
  REQUIRE(est.set_stream(StreamConfig{}) == Status::kOk);
  CHECK(est.track(frames[0].view(), 0, nullptr) == Status::kBadArgument);

  // The frame size changes mid-stream: refused, named, until the stream is reset.
  REQUIRE(est.track(frames[0].view(), 0, &e) == Status::kOk);
  const auto smaller = test::hand_frames(1, 317, 233, 77);
  CHECK(est.track(smaller[0].view(), 33333, &e) == Status::kBadFrame);
  const std::string msg = est.error();
  CHECK(msg.find("changed mid-stream from 320x240 to 317x233") != std::string::npos);
  CHECK(e.num_hands == 0);
  est.reset_stream();
  CHECK(est.track(smaller[0].view(), 66666, &e) == Status::kOk);
}

TEST_CASE("stream: the synthetic source's left and two-hand and static and leave options",
          "[stream]") {
  const auto right = synth_stream("synth?seed=25", 2);
  const auto left = synth_stream("synth?seed=25&hand=left", 2);
  // The left frame is the right one mirrored, and so is its truth (through the camera).
  const int w = right[1].frame.width();
  CHECK(left[1].frame.depth[5 * w + 7] == right[1].frame.depth[5 * w + (w - 1 - 7)]);
  const Intrinsics& K = right[1].frame.K;
  const Eigen::Vector3f& p = right[1].truth.joints[0][kIndexTip];
  const Eigen::Vector3f& q = left[1].truth.joints[0][kIndexTip];
  CHECK(K.project(q).x() == Approx(static_cast<float>(w - 1) - K.project(p).x()).margin(1e-3));
  CHECK(left[1].truth.left[0]);
  const auto two = synth_stream("synth?seed=25&hands=2", 1);
  CHECK(two[0].truth.hands == 2);
  CHECK(two[0].truth.left[1]);
  CHECK(two[0].truth.joints[0][kWrist].x() < two[0].truth.joints[1][kWrist].x());
  const auto still = synth_stream("synth?seed=25&motion=static", 3);
  CHECK(still[0].truth.joints[0][kIndexTip] == still[2].truth.joints[0][kIndexTip]);
  CHECK(still[0].frame.depth != still[2].frame.depth);  // fresh noise
  auto s = open_synth("synth?seed=25&leave=1&fps=10");
  CHECK(s->present(19));
  CHECK_FALSE(s->present(20));
  CHECK_FALSE(s->present(29));
  CHECK(s->present(30));
  CHECK_THROWS(open_synth("synth?motion=wobbly"));
  CHECK_THROWS(open_synth("synth?hands=3"));
  CHECK_THROWS(open_synth("synth?hand=left&hands=2"));
}
