// Runtime latency and throughput: the whole pipeline (palmtree::Estimator) on 320 x 240
// synthetic frames, 1 thread against 2 threads side by side in one run -- splitting each frame
// over the threads (latency) and pipelining frames (throughput) -- as medians of several runs.
//
//   bench_runtime [--frames 60] [--runs 5] [--model M] [--threads 2]
#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <memory>
#include <string>
#include <vector>

using namespace palmtree;

namespace {

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Config {
  const char* name;
  int threads;
  Parallelism mode;
  int slots;  // kAcrossFrames: frames in flight (0: default_slots(threads))
  Estimator est;
  std::vector<double> p50_ms, fps, cpu_ms;     // per run
  std::vector<std::vector<double>> stage_p50;  // per stage, per run
};

// CPU time of the whole process (every thread), seconds.
double cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

// One pass over the frames; latency p50 from the per-frame totals, fps from the wall time.
void run_once(Config& c, const std::vector<train::Frame>& frames) {
  c.est.profiler().clear();
  Estimate e;
  const double c0 = cpu_seconds();
  const auto t0 = std::chrono::steady_clock::now();
  if (c.mode == Parallelism::kWithinFrame) {
    for (const auto& f : frames) c.est.estimate(f.view(), &e);
  } else {
    std::size_t next = 0;
    while (next < frames.size() || c.est.in_flight() > 0) {
      while (next < frames.size() && c.est.in_flight() < c.est.slots()) {
        c.est.submit(frames[next].view(), next);
        ++next;
      }
      c.est.collect(&e);
    }
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  c.fps.push_back(static_cast<double>(frames.size()) / s);
  c.cpu_ms.push_back(1000.0 * (cpu_seconds() - c0) / static_cast<double>(frames.size()));
  c.p50_ms.push_back(c.est.profiler().total().p50);
  c.stage_p50.resize(kNumStages);
  for (int k = 0; k < kNumStages; ++k) c.stage_p50[k].push_back(c.est.profiler().stage(k).p50);
}

// The bundled models: $PALMTREE_MODELS_DIR or the source tree's models/.
std::string models_dir() {
  if (const char* env = std::getenv("PALMTREE_MODELS_DIR")) return env;
  std::string here = __FILE__;  // .../bench/bench_runtime.cpp
  const std::size_t slash = here.find_last_of('/');
  here = slash == std::string::npos ? std::string(".") : here.substr(0, slash);
  return here + "/../models";
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Runtime latency and throughput, 1 thread vs N threads"};
  int frames_n = 60, runs = 5, threads = 2;
  std::uint64_t seed = 31;
  std::string model_path = models_dir() + "/default.ptm";
  app.add_option("--frames", frames_n, "Synthetic 320x240 frames per run");
  app.add_option("--runs", runs, "Runs (the figures are medians over them)");
  app.add_option("--threads", threads, "Threads of the multi-threaded rows");
  app.add_option("--seed", seed, "Seed of the synthetic frames");
  app.add_option("--model", model_path, "Pose model (.ptm or .ptpm; default: models/default.ptm)");
  CLI11_PARSE(app, argc, argv);

  const train::PoseModelFile model(model_path);
  const train::SynthGenerator gen(train::SynthConfig{}, seed);
  std::vector<train::Frame> frames;
  for (int i = 0; i < frames_n; ++i) frames.push_back(gen.render(static_cast<std::uint64_t>(i)));

  char fewer[48], more[48], dflt[48];
  std::snprintf(fewer, sizeof fewer, "pipelined, %d slots", threads);
  std::snprintf(more, sizeof more, "pipelined, %d slots", threads + 1);
  std::snprintf(dflt, sizeof dflt, "pipelined (default %d)", default_slots(threads));
  Config cfgs[5] = {{"1 thread", 1, Parallelism::kWithinFrame, 0, {}, {}, {}, {}, {}},
                    {"split frame", threads, Parallelism::kWithinFrame, 0, {}, {}, {}, {}, {}},
                    {fewer, threads, Parallelism::kAcrossFrames, threads, {}, {}, {}, {}, {}},
                    {more, threads, Parallelism::kAcrossFrames, threads + 1, {}, {}, {}, {}, {}},
                    {dflt, threads, Parallelism::kAcrossFrames, 0, {}, {}, {}, {}, {}}};
  for (Config& c : cfgs) {
    EstimatorConfig ec;
    ec.threads = c.threads;
    ec.parallelism = c.mode;
    ec.slots = c.slots;
    ec.profile_frames = frames_n;
    if (c.est.create(model.view(), ec) != Status::kOk) {
      std::fprintf(stderr, "bench_runtime: %s\n", c.est.error());
      return 1;
    }
  }
  // Warm-up pass, then the runs interleaved so a change of machine load hits every row.
  for (Config& c : cfgs) {
    run_once(c, frames);
    c.p50_ms.clear();
    c.fps.clear();
    c.cpu_ms.clear();
    c.stage_p50.clear();
  }
  for (int r = 0; r < runs; ++r)
    for (Config& c : cfgs) run_once(c, frames);

  std::printf("whole pipeline, %d synthetic 320x240 frames (seed %llu), model %s\n", frames_n,
              static_cast<unsigned long long>(seed), model_path.c_str());
  std::printf(
      "medians of %d runs; latency = per-frame wall time (p50 over the run's frames), "
      "fps = frames / wall time of the run\n\n",
      runs);
  const double base_lat = median(cfgs[0].p50_ms), base_fps = median(cfgs[0].fps);
  std::printf("%-24s %8s %12s %10s %10s %10s %10s %16s\n", "row", "threads", "latency ms", "fps",
              "speed-up", "lat. gain", "cpu ms", "per-run speed-up");
  for (Config& c : cfgs) {
    const double lat = median(c.p50_ms), fps = median(c.fps);
    // The speed-up of each run against the 1-thread row of the same run (interleaved).
    double lo = 1e30, hi = 0;
    for (std::size_t r = 0; r < c.fps.size() && r < cfgs[0].fps.size(); ++r) {
      const double x = c.fps[r] / cfgs[0].fps[r];
      lo = std::min(lo, x);
      hi = std::max(hi, x);
    }
    std::printf("%-24s %8d %12.2f %10.1f %9.2fx %9.2fx %10.2f %8.2f-%.2fx\n", c.name, c.threads,
                lat, fps, fps / base_fps, base_lat / lat, median(c.cpu_ms), lo, hi);
  }
  const double split = median(cfgs[1].p50_ms) / base_lat, pipe = median(cfgs[4].fps) / base_fps;
  std::printf("target: split frame p50 at most 0.6x of 1 thread: %.2fx, %s\n", split,
              split <= 0.6 ? "met" : "NOT met");
  std::printf(
      "target: pipelined (default slots) at least 1.85x the frames/s of 1 thread: %.2fx, %s\n",
      pipe, pipe >= 1.85 ? "met" : "NOT met");
  std::printf("\nper-stage p50 ms (%s vs %s, %d threads)\n%-10s %10s %12s\n", cfgs[0].name,
              cfgs[1].name, threads, "stage", "1 thread", "split frame");
  for (int k = 0; k < kNumStages; ++k)
    std::printf("%-10s %10.3f %12.3f\n", kStageNames[k], median(cfgs[0].stage_p50[k]),
                median(cfgs[1].stage_p50[k]));
  std::printf("\nmemory (Estimator::bytes_needed, max 320x240, profiler ring of 1024 frames)\n");
  std::printf("%-24s %14s %10s\n", "row", "memory_bytes", "MiB");
  std::size_t one_thread = 0;
  for (const Config& c : cfgs) {
    EstimatorConfig ec;
    ec.threads = c.threads;
    ec.parallelism = c.mode;
    ec.slots = c.slots;
    ec.profile_frames = 1024;
    const std::size_t bytes = Estimator::bytes_needed(model.view(), ec);
    if (c.threads == 1) one_thread = bytes;
    std::printf("%-24s %14zu %10.2f\n", c.name, bytes, static_cast<double>(bytes) / (1 << 20));
  }
  std::printf("target: at most 4 MiB (4194304 bytes) at 320x240 with 1 thread: %zu bytes, %s\n",
              one_thread, one_thread <= (std::size_t{4} << 20) ? "met" : "NOT met");
  return 0;
}
