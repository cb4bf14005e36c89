// palmtree profile: per-stage wall time of the runtime Estimator over a dataset or synthetic
// frames: p50/p95/p99 per stage and for the whole frame, and frames per second. --source SPEC
// profiles a stream (Estimator::track: tracked, --no-track for per-frame) on the source's
// frames, read in full before timing.
#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/platform/source.h>
#include <palmtree/train/metrics.h>

#include <algorithm>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>

#include "pose_common.h"

namespace palmtree::cli {
namespace {

struct ProfileArgs {
  std::string dataset, model, json;
  int synth = 0, threads = 2, limit = 1000, repeat = 1, slots = 0;
  std::uint64_t seed = 1000;
  bool pipelined = false;
  RuntimeSwitches switches;
  std::string source, hand = "auto", filter = "oneeuro";
  bool no_track = false;
  int hands = 1;
};

// Up to `limit` frames of a source (a stream), in mm, with their timestamps.
struct StreamFrames {
  std::vector<train::Frame> frames;
  std::vector<std::int64_t> timestamps;
};
StreamFrames read_source(const std::string& spec, int limit) {
  auto src = platform::make_source(spec);
  platform::SourceStatus s = src->open();
  if (s.ok()) s = src->start();
  if (!s.ok()) throw train::Error(s.message);
  const platform::SourceInfo info = src->info();
  StreamFrames out;
  platform::RawDepthFrame raw;
  raw.reserve(info.width, info.height);
  int timeouts = 0;
  while (static_cast<int>(out.frames.size()) < limit) {
    s = src->next(raw, 1000);
    if (s.code == platform::SourceCode::kEnd) break;
    if (s.code == platform::SourceCode::kTimeout && ++timeouts < 5) continue;
    if (!s.ok()) throw train::Error(s.message);
    train::Frame f;
    Intrinsics K = info.K;
    K.width = raw.width;
    K.height = raw.height;
    f.resize(K);
    platform::to_millimetres(raw, f.depth);
    f.source = spec + " frame " + std::to_string(out.frames.size());
    out.frames.push_back(std::move(f));
    out.timestamps.push_back(raw.timestamp_us);
  }
  src->stop();
  src->close();
  if (out.frames.empty()) throw train::Error(spec + ": no frames");
  return out;
}

int run_profile(const ProfileArgs& a) {
  if (a.threads < 1 || a.threads > ThreadPool::kMaxThreads)
    throw train::Error("--threads must be in [1, " + std::to_string(ThreadPool::kMaxThreads) + "]");
  if (a.repeat < 1) throw train::Error("--repeat must be at least 1");
  const bool stream = !a.source.empty();
  if (stream && a.pipelined) throw train::Error("--source profiles a stream: not with --pipelined");
  StreamConfig sc;
  sc.track = !a.no_track;
  sc.hand = parse_hand_side(a.hand);
  sc.filter = parse_smooth_filter(a.filter);
  sc.hands = a.hands;
  if (const char* why = sc.check(); why[0] != '\0') throw train::Error(why);
  // Every frame is loaded before timing, so the figures are the runtime's alone.
  std::vector<train::Frame> frames;
  std::vector<std::int64_t> stamps;
  if (stream) {
    StreamFrames sf = read_source(a.source, a.limit);
    frames = std::move(sf.frames);
    stamps = std::move(sf.timestamps);
  } else {
    std::vector<std::string> datasets;
    if (!a.dataset.empty()) datasets.push_back(a.dataset);
    FrameSet fs = open_frames(datasets, a.synth, a.seed, train::SynthConfig{}, a.limit);
    frames.reserve(fs.count);
    for (std::size_t i = 0; i < fs.count; ++i) frames.push_back(fs.frame(i));
  }
  int max_w = 1, max_h = 1;
  for (const auto& f : frames) {
    max_w = std::max(max_w, f.width());
    max_h = std::max(max_h, f.height());
  }
  const std::string model_path = a.model.empty() ? models_dir() + "/default.ptm" : a.model;
  const train::PoseModelFile model(model_path);

  EstimatorConfig cfg;
  cfg.max_width = max_w;
  cfg.max_height = max_h;
  cfg.threads = a.threads;
  cfg.parallelism = a.pipelined ? Parallelism::kAcrossFrames : Parallelism::kWithinFrame;
  cfg.slots = a.pipelined ? a.slots : 0;
  const std::size_t total = frames.size() * static_cast<std::size_t>(a.repeat);
  cfg.profile_frames = static_cast<int>(std::min<std::size_t>(total, 1u << 22));
  cfg.stream = stream;
  PoseModelView view = model.view();  // outlives est (declared first)
  a.switches.apply(view);
  Estimator est;
  if (est.create(view, cfg) != Status::kOk) throw train::Error(model_path + ": " + est.error());
  if (stream && est.set_stream(sc) != Status::kOk) throw train::Error(est.error());

  int no_hand = 0, retried = 0, stopped = 0;
  Estimate e;
  auto count = [&](Status st) {
    no_hand += st == Status::kNoHand;
    retried += e.wrist_chains > 1;
    stopped += e.wrist_stopped ? 1 : 0;
  };
  StreamEstimate se;
  int tracked = 0, runs = 0;
  for (int r = 0; r < a.repeat; ++r) {
    if (stream) {
      est.reset_stream();
      for (std::size_t i = 0; i < frames.size(); ++i) {
        const Status st = est.track(frames[i].view(), stamps[i], &se);
        if (st != Status::kOk && st != Status::kNoHand)
          throw train::Error(frames[i].source + ": " + est.error());
        no_hand += st == Status::kNoHand;
        runs += se.pose_runs;
        for (int k = 0; k < se.num_hands; ++k)
          tracked += se.hand[static_cast<std::size_t>(k)].tracked;
      }
      continue;
    }
    if (!a.pipelined) {
      for (const auto& f : frames) count(est.estimate(f.view(), &e));
      continue;
    }
    std::size_t next = 0;
    while (next < frames.size() || est.in_flight() > 0) {
      while (next < frames.size() && est.in_flight() < est.slots()) {
        if (est.submit(frames[next].view(), next) != Status::kOk)
          throw train::Error(frames[next].source + ": " + est.error());
        ++next;
      }
      count(est.collect(&e));
    }
  }
  const Profiler& p = est.profiler();
  std::printf("%d frames x %d, %d thread%s (%s), model %s\n", static_cast<int>(frames.size()),
              a.repeat, a.threads, a.threads == 1 ? "" : "s",
              stream        ? (a.no_track ? "a stream, per-frame" : "a stream, tracked")
              : a.pipelined ? "frames pipelined"
                            : "within each frame",
              model_path.c_str());
  if (stream)
    std::printf(
        "stream: %d hands seeded from the last frame, %d pipeline runs (hands x sides), "
        "--hand %s, --hands %d\n",
        tracked, runs, a.hand.c_str(), a.hands);
  if (no_hand)
    std::printf("frames without a hand: %d (their stages after normals are 0)\n", no_hand);
  if (!stream)
    std::printf(
        "second wrist hypothesis tried on %d of %zu frames (stopped after the palm on %d)%s\n",
        retried, total, stopped, view.wrist_retry.enabled ? "" : " (--no-wrist-retry)");
  std::printf("%-10s %9s %9s %9s\n", "stage", "p50 ms", "p95 ms", "p99 ms");
  nlohmann::json stages = nlohmann::json::object();
  for (int s = 0; s < kNumStages; ++s) {
    const Percentiles q = p.stage(s);
    std::printf("%-10s %9.3f %9.3f %9.3f\n", kStageNames[s], q.p50, q.p95, q.p99);
    stages[kStageNames[s]] = {{"p50", q.p50}, {"p95", q.p95}, {"p99", q.p99}};
  }
  const Percentiles t = p.total();
  std::printf("%-10s %9.3f %9.3f %9.3f\n", "frame", t.p50, t.p95, t.p99);
  std::printf("fps %.1f\n", p.fps());
  // Splitting frames over threads: the same frames on one thread, for the split's speed-up and
  // efficiency (p50 on 1 thread / p50 on N, and that over N).
  double split_p50_1 = 0.0;
  if (!stream && !a.pipelined && a.threads > 1) {
    EstimatorConfig one = cfg;
    one.threads = 1;
    Estimator e1;
    if (e1.create(view, one) != Status::kOk) throw train::Error(model_path + ": " + e1.error());
    Estimate r1;
    for (int r = 0; r < a.repeat; ++r)
      for (const auto& f : frames) e1.estimate(f.view(), &r1);
    split_p50_1 = e1.profiler().total().p50;
    const double speedup = t.p50 > 0 ? split_p50_1 / t.p50 : 0.0;
    std::printf(
        "split over %d threads: p50 %.3f ms against %.3f ms on 1 thread (same frames, "
        "run after): %.2fx, efficiency %.0f %% (%.2f of 1 thread's latency)\n",
        a.threads, t.p50, split_p50_1, speedup, 100.0 * speedup / a.threads,
        split_p50_1 > 0 ? t.p50 / split_p50_1 : 0.0);
  }
  // The run's memory: its config's block (Estimator::bytes_needed), profiler ring included.
  const std::size_t memory = Estimator::bytes_needed(view, cfg);
  EstimatorConfig bare = cfg;
  bare.profile_frames = 0;
  const std::size_t memory_bare = Estimator::bytes_needed(view, bare);
  std::printf(
      "memory %zu bytes (%.2f MiB) at max %dx%d, %d thread%s; %zu bytes (%.2f MiB) "
      "without the profiler ring of %d frames\n",
      memory, static_cast<double>(memory) / (1 << 20), max_w, max_h, a.threads,
      a.threads == 1 ? "" : "s", memory_bare, static_cast<double>(memory_bare) / (1 << 20),
      cfg.profile_frames);
  if (!a.json.empty()) {
    nlohmann::json j;
    j["threads"] = a.threads;
    j["frames"] = p.frames();
    j["fps"] = p.fps();
    j["total_ms"] = {{"p50", t.p50}, {"p95", t.p95}, {"p99", t.p99}};
    j["stages"] = stages;
    j["wrist_retried"] = retried;
    j["wrist_stopped"] = stopped;
    if (split_p50_1 > 0) {
      const double speedup = t.p50 > 0 ? split_p50_1 / t.p50 : 0.0;
      j["split"] = {{"p50_1_thread_ms", split_p50_1},
                    {"speedup", speedup},
                    {"efficiency", speedup / a.threads},
                    {"latency_ratio", t.p50 / split_p50_1}};
    }
    j["memory_bytes"] = memory;
    j["memory_bytes_without_profiler"] = memory_bare;
    j["max_width"] = max_w;
    j["max_height"] = max_h;
    if (stream) {
      j["stream"] = {{"tracked", !a.no_track},
                     {"hand", a.hand},
                     {"hands", a.hands},
                     {"seeded_hands", tracked},
                     {"pipeline_runs", runs}};
    }
    train::write_text_file(a.json, j.dump(2));
  }
  return 0;
}

Registrar reg_profile(
    "profile", "Per-stage p50/p95/p99 and frames per second of the runtime", [](CLI::App& sub) {
      auto a = std::make_shared<ProfileArgs>();
      sub.add_option("--dataset", a->dataset, "MSRA-layout folder or P0..P8 tree");
      sub.add_option("--synth", a->synth, "Profile N synthetic frames instead");
      sub.add_option("--seed", a->seed, "Seed of the synthetic frames (default 1000)");
      sub.add_option("--limit", a->limit, "At most this many frames (default 1000)");
      sub.add_option("--repeat", a->repeat, "Passes over the frames (default 1)");
      sub.add_option("--threads", a->threads, "Runtime threads (default 2)");
      sub.add_flag("--pipelined", a->pipelined,
                   "Pipeline frames over the threads (throughput) instead of "
                   "splitting each frame (latency)");
      sub.add_option("--slots", a->slots,
                     "With --pipelined: frames in flight, threads .. 64 (default: "
                     "threads + 2, which keeps the threads busy)");
      sub.add_option("--model", a->model,
                     "Pose model (.ptm or .ptpm); default: the bundled default.ptm");
      a->switches.add_flags(sub);
      sub.add_option("--source", a->source,
                     "Profile a stream from this source spec (e.g. "
                     "'synth?speed=fast&frames=300'), tracked (Estimator::track)");
      sub.add_flag("--no-track", a->no_track, "With --source: per-frame estimates");
      sub.add_option("--hand", a->hand, "With --source: right, left or auto")
          ->capture_default_str();
      sub.add_option("--hands", a->hands, "With --source: 1 or 2")->capture_default_str();
      sub.add_option("--filter", a->filter, "With --source: oneeuro or none")
          ->capture_default_str();
      sub.add_option("--json", a->json,
                     "Write threads, frames, fps, total_ms and stages (ms) as JSON");
      return [a] { return run_profile(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
