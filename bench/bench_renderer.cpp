// Synthetic renderer throughput: frames/s at 320x240 (and 640x480) on one thread, with and
// without noise and clutter. Median of several runs; wall-clock and thread CPU time (the CPU
// figure is the fairer one on a shared machine).
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

void run(const char* name, const SynthConfig& cfg, int frames, int runs) {
  const SynthGenerator gen(cfg, 2016);
  std::vector<double> wall, cpu;
  std::size_t checksum = 0;
  for (int r = 0; r < runs; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    const double c0 = thread_cpu_seconds();
    for (int i = 0; i < frames; ++i) {
      const Frame f = gen.render(static_cast<std::uint64_t>(r) * frames + i);
      checksum += static_cast<std::size_t>(f.depth[f.depth.size() / 2]);
    }
    const double c1 = thread_cpu_seconds();
    const double w = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    wall.push_back(frames / w);
    cpu.push_back(frames / (c1 - c0));
  }
  std::printf("%-36s %9.1f %9.1f   (checksum %zu)\n", name, median(wall), median(cpu), checksum);
}

}  // namespace

int main(int argc, char** argv) {
  const int frames = argc > 1 ? std::max(1, std::atoi(argv[1])) : 100;
  const int runs = 5;
  std::printf("palmtree synthetic renderer, 1 thread, %d frames x %d runs, median frames/s\n",
              frames, runs);
  std::printf("%-36s %9s %9s\n", "config", "wall", "cpu");
  SynthConfig c;
  run("320x240 noise (default)", c, frames, runs);
  c.noise = false;
  run("320x240 exact", c, frames, runs);
  c.noise = true;
  c.clutter = true;
  run("320x240 noise + clutter", c, frames, runs);
  c.noise = false;
  run("320x240 exact + clutter", c, frames, runs);
  c = SynthConfig{};
  c.poses = SynthConfig::Poses::kRandom;
  run("320x240 noise, random poses only", c, frames, runs);
  c.poses = SynthConfig::Poses::kGestures;
  run("320x240 noise, gestures only", c, frames, runs);
  c = SynthConfig{};
  c.K = Intrinsics::nyu();
  run("640x480 noise (NYU intrinsics)", c, frames / 2 + 1, runs);
  c = SynthConfig{};
  c.noise = false;
  c.surface = HandSurface::kEllipsoid;
  run("320x240 exact, ellipsoid surface", c, frames, runs);
  c = SynthConfig{};
  apply_family("random", c);
  run("320x240 family random", c, frames, runs);
  c = SynthConfig{};
  apply_family("cross", c);
  run("320x240 family cross", c, frames, runs);
  return 0;
}
