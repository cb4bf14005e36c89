// palmtree run: the live app. Reads a depth source (V4L2 camera, libcamera, replay, synthetic),
// estimates the hand pose of every frame and prints one JSON line per frame (or, on a terminal,
// a live summary); Ctrl-C stops cleanly and prints a latency table (p50/p95/p99 per stage).
//
// Estimation runs on palmtree::Estimator (runtime/include/palmtree/estimator.h): --threads N
// spreads each frame's work over N threads (the joints do not depend on N). The source keeps
// handing out its newest frame, so a slow consumer drops frames instead of queueing them.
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
#include <fstream>
#include <iterator>
#include <memory>
#include <nlohmann/json.hpp>
#include <thread>
#include <vector>

#include "pose_common.h"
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
};

// The frame being estimated: its depth in mm, what the source said about it, its estimate.
struct Slot {
  std::vector<float> depth;
  Intrinsics K{};
  std::int64_t timestamp_us = 0;
  std::uint32_t sequence = 0;
  std::uint64_t index = 0;  // frames estimated before this one
  bool has_truth = false;
  Joints truth{};
  Clock::time_point received;
  PoseResult result;
  bool busy = false;  // holds a frame that has not been printed yet
};

// The model: a runtime .ptm (palmtree::Model, verified and used in place, as on the device) or a
// training-side .ptpm (train::LoadedPoseModel). Throws train::Error naming the file.
class RunModel {
 public:
  explicit RunModel(const std::string& path) {
    if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".ptm") == 0) {
      std::ifstream f(path, std::ios::binary);
      if (!f) throw train::Error(path + ": cannot open");
      const std::vector<char> data((std::istreambuf_iterator<char>(f)),
                                   std::istreambuf_iterator<char>());
      bytes_.resize(data.size() + ptm::kAlign);
      const auto base = reinterpret_cast<std::uintptr_t>(bytes_.data());
      const std::size_t off = (ptm::kAlign - base % ptm::kAlign) % ptm::kAlign;
      std::copy(data.begin(), data.end(), bytes_.begin() + static_cast<std::ptrdiff_t>(off));
      model_ = std::make_unique<Model>();
      if (!model_->load(bytes_.data() + off, data.size()))
        throw train::Error(path + ": " + model_->error());
    } else {
      ptpm_ = std::make_unique<train::LoadedPoseModel>(path);
    }
  }
  const PoseModelView& view() const { return model_ ? model_->view() : ptpm_->view(); }

 private:
  std::vector<std::uint8_t> bytes_;
  std::unique_ptr<Model> model_;
  std::unique_ptr<train::LoadedPoseModel> ptpm_;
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
  std::uint64_t frames = 0, found = 0;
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
  if (t.error_frames > 0)
    std::fprintf(out, "mean joint error against the synthetic truth: %.1f mm over %llu frames\n",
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

nlohmann::json frame_json(const Slot& s, double latency_us, double error_mm) {
  const PoseResult& r = s.result;
  nlohmann::json j;
  j["frame"] = s.index;
  j["sequence"] = s.sequence;
  j["timestamp_us"] = s.timestamp_us;
  j["found"] = r.found;
  nlohmann::json joints = nlohmann::json::array();
  for (const auto& p : r.joints) joints.push_back({p.x(), p.y(), p.z()});
  j["joints"] = joints;
  j["confidence"] = r.mean_confidence();
  j["hand_points"] = r.hand_points;
  nlohmann::json st;
  for (int k = 0; k < kNumStages; ++k) st[kStageNames[k]] = std::lround(r.stage_us[k]);
  j["stage_us"] = st;
  j["total_us"] = std::lround(r.total_us);
  j["latency_us"] = std::lround(latency_us);
  if (error_mm >= 0) j["truth_error_mm"] = error_mm;
  gesture_json(r, j);
  return j;
}

int run_live(const RunArgs& a) {
  using platform::SourceCode;
  if (a.threads < 1 || a.threads > ThreadPool::kMaxThreads)
    throw train::Error("--threads must be in [1, " + std::to_string(ThreadPool::kMaxThreads) + "]");
  if (a.timeout_ms <= 0) throw train::Error("--timeout-ms must be > 0");
  auto src = platform::make_source(a.source);  // spec errors first, before the model loads
  const std::string model_path = a.model.empty() ? default_pose_model() : a.model;
  const RunModel model(model_path);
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
  Estimator est;
  if (est.create(model.view(), cfg) != Status::kOk)
    throw train::Error(model_path + ": the estimator cannot be created for " +
                       std::to_string(info.width) + "x" + std::to_string(info.height) + ": " +
                       est.error());
  std::vector<std::unique_ptr<Slot>> slots;
  slots.push_back(std::make_unique<Slot>());
  slots[0]->depth.assign(static_cast<std::size_t>(info.width) * info.height, 0.f);
  Estimate estimate;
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
    if (sl.result.found) platform::draw_joints(img, sl.K, sl.result.joints);
    platform::write_png(a.show, img);
  };

  // Estimates slot i's frame.
  const auto submit = [&](std::size_t i) {
    Slot& sl = *slots[i];
    const Status st = est.estimate(DepthView{sl.depth.data(), sl.K}, &estimate);
    PoseResult& r = sl.result;
    r = PoseResult{};
    r.found = st == Status::kOk;
    r.joints = estimate.joints;
    r.confidence = estimate.confidence;
    r.stage_us = estimate.stage_us;
    r.total_us = estimate.total_us;
    r.hand_points = estimate.hand_points;
    r.hand_scale = estimate.hand_scale;
    r.gesture = estimate.gesture;
    r.gesture_p = estimate.gesture_p;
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
    const PoseResult& r = sl.result;
    double err = -1.0;
    if (sl.has_truth && r.found) {
      double e = 0.0;
      for (int j = 0; j < kNumJoints; ++j) e += (r.joints[j] - sl.truth[j]).norm();
      err = e / kNumJoints;
      tally.error_sum += err;
      ++tally.error_frames;
    }
    if (tally.frames == 0) tally.first = now;
    tally.last = now;
    ++tally.frames;
    if (r.found) {
      ++tally.found;
      tally.confidence_sum += r.mean_confidence();
      for (int k = 0; k < kNumStages; ++k) tally.stage[k].push_back(r.stage_us[k]);
    }
    tally.total.push_back(r.total_us);
    tally.latency.push_back(static_cast<float>(latency_us));
    if (json) {
      std::printf("%s\n", frame_json(sl, latency_us, err).dump().c_str());
      std::fflush(stdout);
    } else if (now - last_live > std::chrono::milliseconds(250)) {
      last_live = now;
      const double secs = std::chrono::duration<double>(tally.last - tally.first).count();
      std::printf("\rframes %6llu  %5.1f fps  total %6.2f ms  hand %3.0f%%  confidence %.2f  %s",
                  static_cast<unsigned long long>(tally.frames),
                  secs > 0 ? static_cast<double>(tally.frames - 1) / secs : 0.0,
                  r.total_us / 1000.0,
                  100.0 * static_cast<double>(tally.found) / static_cast<double>(tally.frames),
                  r.mean_confidence(), r.found ? "       " : "no hand");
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
  std::uint64_t errors = 0;
  int consecutive_errors = 0;
  int waited_ms = 0;
  int rc = 0;
  std::string reason = "interrupted";
  std::size_t last_slot = 0;
  for (;;) {
    if (stop.requested()) break;
    if (a.frames != 0 && submitted >= a.frames) {
      reason = "frame limit reached";
      break;
    }
    const int slice = std::min(200, a.timeout_ms - waited_ms);
    const auto t_call = Clock::now();
    s = src->next(frame, slice);
    if (s.ok()) {
      waited_ms = 0;
      consecutive_errors = 0;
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
      if (synth) sl.truth = synth->last_joints();
      submit(i);
      last_slot = i;
      ++submitted;
      continue;
    }
    if (s.code == SourceCode::kTimeout) {
      waited_ms += std::max(
          1, static_cast<int>(
                 std::chrono::duration_cast<std::chrono::milliseconds>(Clock::now() - t_call)
                     .count()));
      if (waited_ms >= a.timeout_ms) {
        waited_ms = 0;
        if (!a.quiet)
          std::fprintf(stderr, "palmtree run: warning: no frame for %d ms (stalled)\n",
                       a.timeout_ms);
      }
      continue;
    }
    if (s.code == SourceCode::kEnd) {
      reason = "source ended";
      break;
    }
    if (s.code == SourceCode::kDisconnected) {
      std::fprintf(stderr, "palmtree run: warning: %s\n", s.message.c_str());
      bool back = false;
      const auto until = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                            std::chrono::duration<double>(a.reconnect_s));
      while (a.reconnect_s > 0.0 && !stop.requested() && Clock::now() < until) {
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
        const platform::SourceStatus r = src->reopen();
        if (r.ok()) {
          back = true;
          break;
        }
        if (r.code != SourceCode::kDisconnected) {
          std::fprintf(stderr, "palmtree run: error: %s\n", r.message.c_str());
          break;
        }
      }
      if (!back) {
        reason = "device disconnected";
        rc = 3;
        break;
      }
      const platform::SourceInfo again = src->info();
      if (again.width != info.width || again.height != info.height) {
        std::fprintf(stderr, "palmtree run: error: the device came back with another format\n");
        reason = "format changed";
        rc = 1;
        break;
      }
      if (!a.quiet) std::fprintf(stderr, "palmtree run: reconnected\n");
      continue;
    }
    ++errors;
    std::fprintf(stderr, "palmtree run: warning: %s\n", s.message.c_str());
    if (++consecutive_errors >= 5) {
      reason = "repeated errors";
      rc = 1;
      break;
    }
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
  errors += estimator_errors;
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
      return [a] { return run_live(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
