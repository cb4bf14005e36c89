// palmtree run: the live app. Reads a depth source (V4L2 camera, libcamera, replay, synthetic),
// estimates the hand pose of every frame and prints one JSON line per frame (or, on a terminal,
// a live summary); Ctrl-C stops cleanly and prints a latency table (p50/p95/p99 per stage).
//
// Estimation runs on palmtree::Estimator's stream mode (estimator.h, stream.h): each frame is
// seeded from the last one's hands (--no-track: per-frame estimates), the joints are smoothed
// by a One Euro filter (--filter none: raw), left hands are estimated mirrored (--hand), and
// --hands 2 tracks two hands. --threads N spreads each frame's work over N threads (the joints
// do not depend on N). The source keeps handing out its newest frame, so a slow consumer drops
// frames instead of queueing them.
#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/platform/draw.h>
#include <palmtree/platform/source.h>
#include <palmtree/platform/synth_source.h>
#include <unistd.h>
#ifdef PALMTREE_HAVE_LIBCAMERA
#include <palmtree/platform/libcamera_source.h>
#endif

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <thread>
#include <vector>

#include "pose_common.h"
#include "source_loop.h"
#include "stop_signals.h"

namespace palmtree::cli {
namespace {

using Clock = std::chrono::steady_clock;

struct RunArgs {
  std::string source, model, show;
  int threads = 1;
  bool json = false;
  std::uint64_t frames = 0;
  double reconnect_s = 0.0;
  int timeout_ms = 1000;
  bool quiet = false;
  bool no_track = false;
  std::string filter = "oneeuro", hand = "auto";
  float min_cutoff = OneEuroParams{}.min_cutoff, beta = OneEuroParams{}.beta;
  float d_cutoff = OneEuroParams{}.d_cutoff;
  int hands = 1;
  float finger_prior_mm = StreamConfig{}.finger_prior_mm;
  float finger_speed_share = StreamConfig{}.finger_speed_share;
  float palm_window_s = StreamConfig{}.palm_window_s;
  float wrist_sigma_mm = StreamConfig{}.wrist_sigma_mm;
  float wrist_damp = StreamConfig{}.wrist_damp;
  float wrist_damp_mm = StreamConfig{}.wrist_damp_mm;
  float contest_margin = StreamConfig{}.contest_margin;
  float hold_mm = StreamConfig{}.hold_mm;
  float finger_hold_mm = StreamConfig{}.finger_hold_mm;
  int max_reestimates = StreamConfig{}.max_reestimates;
};

// The frame being estimated: its depth in mm, what the source said about it, its estimate.
struct Slot {
  std::vector<float> depth;
  Intrinsics K{};
  std::int64_t timestamp_us = 0;
  std::uint32_t sequence = 0;
  std::uint64_t index = 0;  // frames estimated before this one
  bool has_truth = false;
  platform::SynthTruth truth{};
  Clock::time_point received;
  StreamEstimate result;
  bool busy = false;  // holds a frame that has not been printed yet
};

double percentile(std::vector<float> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = p / 100.0 * static_cast<double>(v.size() - 1);
  const std::size_t lo = static_cast<std::size_t>(pos);
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  const double f = pos - static_cast<double>(lo);
  return v[lo] * (1.0 - f) + v[hi] * f;
}

// What has been printed so far, for the live summary and the final table.
struct Tally {
  std::uint64_t frames = 0, found = 0, tracked = 0, reestimated = 0, held = 0, fingers_held = 0,
                left = 0, lost = 0;
  std::array<std::vector<float>, kNumStages> stage;  // over frames with a hand
  std::vector<float> total, latency;                 // over every frame
  double confidence_sum = 0.0;
  double error_sum = 0.0;
  std::uint64_t error_frames = 0;
  Clock::time_point first, last;
};

void print_table(std::FILE* out, const Tally& t, double seconds, const platform::SourceStats& st) {
  std::fprintf(
      out, "frames %llu, hand found in %llu, %.2f s, %.1f fps; drops %llu, timeouts %llu\n",
      static_cast<unsigned long long>(t.frames), static_cast<unsigned long long>(t.found), seconds,
      seconds > 0 ? static_cast<double>(t.frames) / seconds : 0.0,
      static_cast<unsigned long long>(st.drops), static_cast<unsigned long long>(st.timeouts));
  std::fprintf(
      out,
      "hands tracked from the last frame %llu, reported left %llu, joints "
      "re-estimated %llu, poses held %llu, fingers held %llu, tracks lost %llu\n",
      static_cast<unsigned long long>(t.tracked), static_cast<unsigned long long>(t.left),
      static_cast<unsigned long long>(t.reestimated), static_cast<unsigned long long>(t.held),
      static_cast<unsigned long long>(t.fingers_held), static_cast<unsigned long long>(t.lost));
  if (t.error_frames > 0)
    std::fprintf(out, "mean joint error against the synthetic truth: %.1f mm over %llu hands\n",
                 t.error_sum / static_cast<double>(t.error_frames),
                 static_cast<unsigned long long>(t.error_frames));
  std::fprintf(out, "%-10s %10s %10s %10s   (microseconds)\n", "stage", "p50", "p95", "p99");
  for (int s = 0; s < kNumStages; ++s)
    std::fprintf(out, "%-10s %10.0f %10.0f %10.0f\n", kStageNames[s], percentile(t.stage[s], 50),
                 percentile(t.stage[s], 95), percentile(t.stage[s], 99));
  std::fprintf(out, "%-10s %10.0f %10.0f %10.0f\n", "total", percentile(t.total, 50),
               percentile(t.total, 95), percentile(t.total, 99));
  std::fprintf(out, "%-10s %10.0f %10.0f %10.0f   (frame received -> estimate printed)\n",
               "latency", percentile(t.latency, 50), percentile(t.latency, 95),
               percentile(t.latency, 99));
}

nlohmann::json joints_json(const Joints& js) {
  nlohmann::json a = nlohmann::json::array();
  for (const auto& p : js) a.push_back({p.x(), p.y(), p.z()});
  return a;
}

double mean_error(const Joints& a, const Joints& b) {
  double e = 0.0;
  for (int j = 0; j < kNumJoints; ++j) e += (a[j] - b[j]).norm();
  return e / kNumJoints;
}

// The truth hand of each estimated hand: the assignment (each truth hand used once) with the
// smallest summed mean joint error. -1: none.
std::array<int, kMaxHands> match_truth(const StreamEstimate& r, const platform::SynthTruth& t) {
  std::array<int, kMaxHands> m{-1, -1};
  const auto err = [&](int k, int q) {
    return mean_error(r.hand[static_cast<std::size_t>(k)].joints,
                      t.joints[static_cast<std::size_t>(q)]);
  };
  if (r.num_hands == 0 || t.hands == 0) return m;
  if (r.num_hands == 1) {
    m[0] = (t.hands == 1 || err(0, 0) <= err(0, 1)) ? 0 : 1;
  } else if (t.hands == 1) {
    if (err(0, 0) <= err(1, 0))
      m[0] = 0;
    else
      m[1] = 0;
  } else {
    const bool straight = err(0, 0) + err(1, 1) <= err(0, 1) + err(1, 0);
    m[0] = straight ? 0 : 1;
    m[1] = straight ? 1 : 0;
  }
  return m;
}

// One hand's fields: the estimate, its track and side, and its truth error (synthetic source).
void hand_json(const StreamHand& h, const platform::SynthTruth* truth, int truth_index,
               nlohmann::json& j) {
  j["joints"] = joints_json(h.joints);
  j["joints_raw"] = joints_json(h.joints_raw);
  j["confidence"] = h.mean_confidence();
  j["hand"] = h.side == HandSide::kLeft ? "left" : "right";
  j["hand_p"] = h.side_p;
  j["track_id"] = h.track_id;
  j["tracked"] = h.tracked;
  j["reestimated"] = h.reestimated;
  j["held"] = h.held;
  j["fingers_held"] = h.fingers_held;
  j["wrist_chains"] = h.wrist_chains;
  j["wrist_tracked"] = h.wrist_tracked;
  j["hand_points"] = h.hand_points;
  if (h.gesture >= 0 && h.gesture < kNumGestures) {
    j["gesture"] = kGestureNames[static_cast<std::size_t>(h.gesture)];
    j["gesture_p"] = h.gesture_p;
  }
  if (truth != nullptr && truth_index >= 0) {
    const Joints& t = truth->joints[static_cast<std::size_t>(truth_index)];
    j["truth_error_mm"] = mean_error(h.joints, t);
    j["truth_error_raw_mm"] = mean_error(h.joints_raw, t);
    j["truth_joints"] = joints_json(t);
    j["truth_hand"] = truth->left[static_cast<std::size_t>(truth_index)] ? "left" : "right";
  }
}

// One frame: with --hands 1 the hand's fields at the top level (as before, plus the stream's);
// with --hands 2 a "hands" array of them. "lost": the frame has no hand for a track (with
// "lost_ids", the tracks lost on it).
nlohmann::json frame_json(const Slot& s, double latency_us, int hands) {
  const StreamEstimate& r = s.result;
  nlohmann::json j;
  j["frame"] = s.index;
  j["sequence"] = s.sequence;
  j["timestamp_us"] = s.timestamp_us;
  j["found"] = r.num_hands > 0;
  const platform::SynthTruth* truth = s.has_truth ? &s.truth : nullptr;
  const auto m = truth != nullptr ? match_truth(r, s.truth) : std::array<int, kMaxHands>{-1, -1};
  if (hands == 1) {
    if (r.num_hands > 0) {
      hand_json(r.hand[0], truth, m[0], j);
    } else {
      j["joints"] = joints_json(zeroed_joints());
      j["confidence"] = 0.0;
      j["hand_points"] = 0;
    }
    j["lost"] = r.num_hands == 0;
  } else {
    nlohmann::json a = nlohmann::json::array();
    for (int k = 0; k < r.num_hands; ++k) {
      nlohmann::json h;
      hand_json(r.hand[static_cast<std::size_t>(k)], truth, m[static_cast<std::size_t>(k)], h);
      a.push_back(h);
    }
    j["hands"] = a;
    j["lost"] = r.num_hands < hands;
  }
  if (r.num_lost > 0) {
    nlohmann::json ids = nlohmann::json::array();
    for (int k = 0; k < r.num_lost; ++k) ids.push_back(r.lost_ids[k]);
    j["lost_ids"] = ids;
  }
  if (truth != nullptr) j["truth_hands"] = truth->hands;
  nlohmann::json st;
  for (int k = 0; k < kNumStages; ++k) st[kStageNames[k]] = std::lround(r.stage_us[k]);
  j["stage_us"] = st;
  j["total_us"] = std::lround(r.total_us);
  j["pose_runs"] = r.pose_runs;
  j["latency_us"] = std::lround(latency_us);
  return j;
}

int run_live(const RunArgs& a) {
  using platform::SourceCode;
  if (a.threads < 1 || a.threads > ThreadPool::kMaxThreads)
    throw train::Error("--threads must be in [1, " + std::to_string(ThreadPool::kMaxThreads) + "]");
  if (a.timeout_ms <= 0) throw train::Error("--timeout-ms must be > 0");
  StreamConfig stream;
  stream.track = !a.no_track;
  stream.filter = parse_smooth_filter(a.filter);
  stream.hand = parse_hand_side(a.hand);
  if (a.hands != 1 && a.hands != 2) throw train::Error("--hands must be 1 or 2");
  stream.hands = a.hands;
  if (!(a.min_cutoff > 0.f && a.min_cutoff <= 1000.f))
    throw train::Error("--min-cutoff must be in (0, 1000] Hz");
  if (!(a.beta >= 0.f && a.beta <= 100.f)) throw train::Error("--beta must be in [0, 100]");
  if (!(a.d_cutoff > 0.f && a.d_cutoff <= 1000.f))
    throw train::Error("--d-cutoff must be in (0, 1000] Hz");
  stream.euro.min_cutoff = a.min_cutoff;
  stream.euro.beta = a.beta;
  stream.euro.d_cutoff = a.d_cutoff;
  stream.finger_prior_mm = a.finger_prior_mm;
  stream.finger_speed_share = a.finger_speed_share;
  stream.palm_window_s = a.palm_window_s;
  stream.wrist_sigma_mm = a.wrist_sigma_mm;
  stream.wrist_damp = a.wrist_damp;
  stream.wrist_damp_mm = a.wrist_damp_mm;
  stream.contest_margin = a.contest_margin;
  stream.hold_mm = a.hold_mm;
  stream.finger_hold_mm = a.finger_hold_mm;
  stream.max_reestimates = a.max_reestimates;
  if (const char* why = stream.check(); why[0] != '\0') throw train::Error(why);
  auto src = platform::make_source(a.source);  // spec errors first, before the model loads
  const std::string model_path = a.model.empty() ? default_pose_model() : a.model;
  const train::PoseModelFile model(model_path);
  auto* synth = dynamic_cast<platform::SynthSource*>(src.get());
  platform::SourceStatus s = src->open();
  if (s.ok()) s = src->start();
  if (!s.ok()) {
    std::fprintf(stderr, "palmtree run: error: %s\n", s.message.c_str());
    return s.code == SourceCode::kDisconnected ? 3 : 1;
  }
  const platform::SourceInfo info = src->info();

  EstimatorConfig cfg;
  cfg.max_width = info.width;
  cfg.max_height = info.height;
  cfg.threads = a.threads;
  cfg.parallelism = Parallelism::kWithinFrame;
  cfg.profile_frames = 0;  // run keeps its own statistics
  cfg.stream = true;
  Estimator est;
  if (est.create(model.view(), cfg) != Status::kOk)
    throw train::Error(model_path + ": the estimator cannot be created for " +
                       std::to_string(info.width) + "x" + std::to_string(info.height) + ": " +
                       est.error());
  if (est.set_stream(stream) != Status::kOk) throw train::Error(est.error());
  std::vector<std::unique_ptr<Slot>> slots;
  slots.push_back(std::make_unique<Slot>());
  slots[0]->depth.assign(static_cast<std::size_t>(info.width) * info.height, 0.f);
  std::uint64_t estimator_errors = 0;

  const bool tty = ::isatty(1) != 0;
  const bool json = a.json || !tty;
  std::FILE* report = json ? stderr : stdout;
  if (!a.quiet)
    std::fprintf(stderr, "palmtree run: %s, model %s, %d thread%s\n", src->description().c_str(),
                 model_path.c_str(), a.threads, a.threads == 1 ? "" : "s");

  StopSignals stop;  // Ctrl-C ends the loop, not the process

  Tally tally;
  for (auto& v : tally.stage) v.reserve(4096);
  tally.total.reserve(4096);
  tally.latency.reserve(4096);
  Clock::time_point last_live{}, last_show{};

  const auto write_show = [&](const Slot& sl) {
    platform::RgbImage img = platform::colour_depth(DepthView{sl.depth.data(), sl.K});
    for (int k = 0; k < sl.result.num_hands; ++k)
      platform::draw_joints(img, sl.K, sl.result.hand[static_cast<std::size_t>(k)].joints);
    platform::write_png(a.show, img);
  };

  // Estimates slot i's frame.
  const auto submit = [&](std::size_t i) {
    Slot& sl = *slots[i];
    const Status st = est.track(DepthView{sl.depth.data(), sl.K}, sl.timestamp_us, &sl.result);
    if (st != Status::kOk && st != Status::kNoHand) {
      ++estimator_errors;
      std::fprintf(stderr, "palmtree run: warning: frame %llu: %s (%s)\n",
                   static_cast<unsigned long long>(sl.index), status_name(st), est.error());
    }
    sl.busy = true;
  };
  // Prints slot i's estimate and frees the slot.
  const auto collect = [&](std::size_t i) {
    Slot& sl = *slots[i];
    if (!sl.busy) return;
    const auto now = Clock::now();
    const double latency_us = std::chrono::duration<double, std::micro>(now - sl.received).count();
    const StreamEstimate& r = sl.result;
    const bool found = r.num_hands > 0;
    if (sl.has_truth) {
      const auto m = match_truth(r, sl.truth);
      for (int k = 0; k < r.num_hands; ++k) {
        if (m[static_cast<std::size_t>(k)] < 0) continue;
        tally.error_sum +=
            mean_error(r.hand[static_cast<std::size_t>(k)].joints,
                       sl.truth.joints[static_cast<std::size_t>(m[static_cast<std::size_t>(k)])]);
        ++tally.error_frames;
      }
    }
    if (tally.frames == 0) tally.first = now;
    tally.last = now;
    ++tally.frames;
    tally.lost += static_cast<std::uint64_t>(r.num_lost);
    const float conf = found ? r.hand[0].mean_confidence() : 0.f;
    if (found) {
      ++tally.found;
      tally.confidence_sum += conf;
      for (int k = 0; k < kNumStages; ++k) tally.stage[k].push_back(r.stage_us[k]);
      for (int k = 0; k < r.num_hands; ++k) {
        const StreamHand& h = r.hand[static_cast<std::size_t>(k)];
        tally.tracked += h.tracked;
        tally.left += h.side == HandSide::kLeft;
        tally.reestimated += static_cast<std::uint64_t>(h.reestimated);
        tally.held += h.held;
        tally.fingers_held += static_cast<std::uint64_t>(h.fingers_held);
      }
    }
    tally.total.push_back(r.total_us);
    tally.latency.push_back(static_cast<float>(latency_us));
    if (json) {
      std::printf("%s\n", frame_json(sl, latency_us, a.hands).dump().c_str());
      std::fflush(stdout);
    } else if (now - last_live > std::chrono::milliseconds(250)) {
      last_live = now;
      const double secs = std::chrono::duration<double>(tally.last - tally.first).count();
      std::printf(
          "\rframes %6llu  %5.1f fps  total %6.2f ms  hand %3.0f%%  confidence %.2f  %s",
          static_cast<unsigned long long>(tally.frames),
          secs > 0 ? static_cast<double>(tally.frames - 1) / secs : 0.0, r.total_us / 1000.0,
          100.0 * static_cast<double>(tally.found) / static_cast<double>(tally.frames), conf,
          found ? (r.hand[0].side == HandSide::kLeft ? "left   " : "right  ") : "no hand");
      std::fflush(stdout);
    }
    if (!a.show.empty() && now - last_show > std::chrono::milliseconds(500)) {
      write_show(sl);
      last_show = now;
    }
    sl.busy = false;
  };

  platform::RawDepthFrame frame;
  frame.reserve(info.width, info.height);
  const auto t0 = Clock::now();
  std::uint64_t submitted = 0;
  SourceLoop loop("palmtree run", a.timeout_ms, a.reconnect_s, a.quiet, /*same_unit=*/false);
  int rc = 0;
  std::string reason = "interrupted";
  std::size_t last_slot = 0;
  for (;;) {
    if (stop.requested()) break;
    if (a.frames != 0 && submitted >= a.frames) {
      reason = "frame limit reached";
      break;
    }
    const auto t_call = Clock::now();
    s = src->next(frame, loop.slice());
    if (s.ok()) {
      loop.frame();
      if (frame.width != info.width || frame.height != info.height) {
        std::fprintf(stderr, "palmtree run: error: the source changed its frame size to %dx%d\n",
                     frame.width, frame.height);
        reason = "format changed";
        rc = 1;
        break;
      }
      const std::size_t i = static_cast<std::size_t>(submitted % slots.size());
      collect(i);
      Slot& sl = *slots[i];
      sl.received = Clock::now();
      platform::to_millimetres(frame, sl.depth);
      sl.K = info.K;
      sl.K.width = frame.width;
      sl.K.height = frame.height;
      sl.timestamp_us = frame.timestamp_us;
      sl.sequence = frame.sequence;
      sl.index = submitted;
      sl.has_truth = synth != nullptr;
      if (synth) sl.truth = synth->last_truth();
      submit(i);
      last_slot = i;
      ++submitted;
      continue;
    }
    if (!loop.handle(*src, s, t_call, info, stop, &reason, &rc)) break;
  }
  // Print what is still in flight, oldest first.
  for (std::uint64_t k = 0; k < slots.size(); ++k)
    collect(static_cast<std::size_t>((submitted + k) % slots.size()));
  stop.restore();
  if (!a.show.empty() && submitted > 0) write_show(*slots[last_slot]);
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  const platform::SourceStats st = src->stats();
  src->stop();
  src->close();
  if (!json) std::printf("\n");
  std::fprintf(report, "palmtree run: stopped: %s\n", reason.c_str());
  print_table(report, tally, secs, st);
  const std::uint64_t errors = loop.errors() + estimator_errors;
  if (st.disconnects > 0 || st.reconnects > 0 || errors > 0)
    std::fprintf(report, "disconnects %llu, reconnects %llu, errors %llu\n",
                 static_cast<unsigned long long>(st.disconnects),
                 static_cast<unsigned long long>(st.reconnects),
                 static_cast<unsigned long long>(errors));
  return rc;
}

const Registrar reg_run(
    "run", "Estimate the hand pose of every frame of a live source (camera, replay, synthetic)",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<RunArgs>();
      sub.add_option("--source", a->source,
                     "Source spec: v4l2:/dev/video0[?unit=0.125], libcamera:ID, replay:PATH, "
                     "synth[?fps=30&seed=1&w=320&h=240&clutter=1] (see docs/device.md)")
          ->required();
      sub.add_option("--model", a->model, "Pose model (.ptm or .ptpm); default: the bundled one");
      sub.add_option("--threads", a->threads,
                     "Threads per frame (palmtree::Estimator; the joints do not depend on it)")
          ->capture_default_str();
      sub.add_flag("--json", a->json,
                   "One JSON line per frame (the default when stdout is not a terminal)");
      sub.add_option("--show", a->show,
                     "Keep this PNG updated with the newest frame and its joints (twice a second)");
      sub.add_option("--frames", a->frames, "Stop after N frames (0 = until the source ends)");
      sub.add_option("--timeout-ms", a->timeout_ms, "Warn when no frame comes for this long")
          ->capture_default_str();
      sub.add_option("--reconnect", a->reconnect_s,
                     "After a disconnect keep reopening the device for up to S seconds (0 = stop)")
          ->check(CLI::NonNegativeNumber);
      sub.add_flag("--quiet", a->quiet, "No start line and no stall warnings");
      sub.add_flag("--no-track", a->no_track,
                   "Per-frame estimates: no frame is seeded from the last one");
      sub.add_option("--filter", a->filter, "Joint smoothing: oneeuro or none")
          ->capture_default_str();
      sub.add_option("--min-cutoff", a->min_cutoff,
                     "One Euro: the cutoff at rest, Hz (lower: steadier, more lag)")
          ->capture_default_str();
      sub.add_option("--beta", a->beta,
                     "One Euro: the cutoff's rise per mm/s of speed (higher: less lag)")
          ->capture_default_str();
      sub.add_option("--d-cutoff", a->d_cutoff, "One Euro: the speed estimate's cutoff, Hz")
          ->capture_default_str();
      sub.add_option("--hand", a->hand,
                     "right, left (estimated mirrored) or auto (decided per hand)")
          ->capture_default_str();
      sub.add_option("--hands", a->hands, "Hands per frame, 1 or 2, each with its own track")
          ->capture_default_str();
      sub.add_option("--wrist-sigma", a->wrist_sigma_mm,
                     "Tracking: the last wrist's motion prior, mm (0: the frame's own wrist "
                     "unless it jumps; then a chain from each)")
          ->capture_default_str();
      sub.add_option("--wrist-damp", a->wrist_damp,
                     "Tracking: a wrist near the last one is pulled this share of the way back "
                     "to it (0: off; 0-1)")
          ->capture_default_str();
      sub.add_option("--wrist-damp-mm", a->wrist_damp_mm,
                     "Tracking: the distance from the last wrist within which --wrist-damp acts")
          ->capture_default_str();
      sub.add_option("--contest-margin", a->contest_margin,
                     "Tracking: when the last wrist and the frame's own disagree, the mean "
                     "confidence by which the frame's own chain must win")
          ->capture_default_str();
      sub.add_option("--finger-speed-share", a->finger_speed_share,
                     "One Euro: a finger joint's cutoff speed is the palm's plus this share of "
                     "its own about the palm (with --palm-window 0: this share of its own, the "
                     "rest the palm joints')")
          ->capture_default_str();
      sub.add_option("--palm-window", a->palm_window_s,
                     "One Euro: seconds over which the palm's speed is measured (0: each "
                     "joint's own low-passed speed, the published filter)")
          ->capture_default_str();
      sub.add_option("--finger-prior", a->finger_prior_mm,
                     "Tracking: mm of distance from the last frame's finger that cost one "
                     "hypothesis margin (0: off)")
          ->capture_default_str();
      sub.add_option("--hold-mm", a->hold_mm,
                     "Tracking: a frame whose joints moved on average more than this (plus twice "
                     "the track's usual step) keeps the last pose, at most 2 frames in a row "
                     "(0: off)")
          ->capture_default_str();
      sub.add_option("--finger-hold-mm", a->finger_hold_mm,
                     "Tracking: a finger whose joints moved on average more than this about its "
                     "MCP (plus twice its usual step) keeps its last offsets from the MCP, at "
                     "most 2 frames in a row (0: off)")
          ->capture_default_str();
      sub.add_option("--max-reestimates", a->max_reestimates,
                     "Tracking: frames in a row a joint that jumped (speed, bone length) may take "
                     "the last frame's bone; then it is taken as estimated (0-255)")
          ->capture_default_str();
      return [a] { return run_live(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
